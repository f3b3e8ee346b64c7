"""The scheduler's phase accumulator and jitter."""

import numpy as np
import pytest

from engine.scheduler import apply_jitter, onsets_from_density


def test_constant_density_gives_evenly_spaced_onsets_from_frame_0():
    ons = onsets_from_density(np.full(100, 25.0), fps=50)
    assert ons.frames[0] == 0
    assert np.all(np.diff(ons.frames) == 2)
    assert len(ons) == 50
    assert np.allclose(ons.interval, 1 / 25)


def test_density_change_takes_effect_at_the_next_onset():
    d = np.concatenate([np.full(50, 10.0), np.full(50, 25.0)])  # 10/s for 1 s, then 25/s
    ons = onsets_from_density(d, fps=50)
    gaps = np.diff(ons.frames)
    assert set(gaps[ons.frames[1:] <= 50]) == {5}
    assert set(gaps[ons.frames[:-1] >= 50]) == {2}


def test_event_count_is_the_integral_of_density():
    t = np.arange(3000) / 50
    d = 5 + 20 * t / 60  # a ramp from 5/s to 25/s over a minute
    ons = onsets_from_density(d, fps=50)
    assert abs(len(ons) - np.sum(d) / 50) <= 1


def test_live_and_offline_accumulate_identically():
    rng = np.random.default_rng(3)
    d = rng.uniform(1, 40, 997)
    whole = onsets_from_density(d, 50).frames
    # a live engine adds one frame at a time: same float64 additions in the same order
    phase, frames, n = 0.0, [], 0
    for f, x in enumerate(d):
        while phase >= n - 1e-12:
            frames.append(f)
            n += 1
        phase += x / 50
    assert np.array_equal(whole, np.array(frames))


def test_zero_density_gives_no_events_and_bad_density_is_refused():
    assert len(onsets_from_density(np.zeros(10), 50)) == 1  # the event at frame 0 only
    with pytest.raises(ValueError):
        onsets_from_density(np.array([1.0, np.nan]), 50)
    with pytest.raises(ValueError):
        onsets_from_density(np.array([-1.0]), 50)


def test_jitter_moves_onsets_within_half_the_interval_and_is_seeded():
    ons = onsets_from_density(np.full(500, 10.0), 50)
    a = apply_jitter(ons, np.full(len(ons), 1.0), 50, 500, np.random.default_rng(1))
    b = apply_jitter(ons, np.full(len(ons), 1.0), 50, 500, np.random.default_rng(1))
    c = apply_jitter(ons, np.full(len(ons), 1.0), 50, 500, np.random.default_rng(2))
    assert np.array_equal(a.frames, b.frames) and not np.array_equal(a.frames, c.frames)
    moved = np.sort(a.frames) - ons.frames
    assert np.abs(moved).max() <= 3  # half of 5 frames, rounded
    assert np.all(np.diff(a.frames) >= 0)
    same = apply_jitter(ons, np.zeros(len(ons)), 50, 500, np.random.default_rng(1))
    assert same is ons
