"""The scheduler's phase accumulator and jitter."""

import numpy as np
import pytest

from engine.rendering.scheduler import (
    SchedulerState,
    apply_jitter,
    jitter_delays,
    onsets_from_density,
    onsets_in_block,
)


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


def test_jitter_delays_onsets_by_up_to_the_interval_and_is_seeded():
    ons = onsets_from_density(np.full(500, 10.0), 50)
    a = apply_jitter(ons, np.full(len(ons), 1.0), 50, 500, np.random.default_rng(1))
    b = apply_jitter(ons, np.full(len(ons), 1.0), 50, 500, np.random.default_rng(1))
    c = apply_jitter(ons, np.full(len(ons), 1.0), 50, 500, np.random.default_rng(2))
    assert np.array_equal(a.frames, b.frames) and not np.array_equal(a.frames, c.frames)
    delays = ons.frames[:len(a)] + jitter_delays(ons, np.full(len(ons), 1.0), 50, np.random.default_rng(1))[:len(a)]
    assert np.array_equal(np.sort(delays[delays < 500]), a.frames)
    moved = jitter_delays(ons, np.full(len(ons), 1.0), 50, np.random.default_rng(1))
    assert moved.min() >= 0 and moved.max() <= 5 and moved.max() >= 4  # never earlier; up to one interval
    assert len(np.unique(moved)) >= 5
    assert np.all(np.diff(a.frames) >= 0)
    same = apply_jitter(ons, np.zeros(len(ons)), 50, 500, np.random.default_rng(1))
    assert same is ons


def test_onsets_in_blocks_equal_one_call_for_any_partition():
    rng = np.random.default_rng(5)
    d = np.abs(rng.normal(12, 8, 2000))
    d[300:400] = 0.0
    whole = onsets_from_density(d, 60)
    for sizes in ([1], [7], list(rng.integers(1, 90, 200))):
        st = SchedulerState()
        frames, iv, a, i = [], [], 0, 0
        while a < d.size:
            n = int(sizes[min(i, len(sizes) - 1)])
            ons = onsets_in_block(d[a:a + n], 60, a, st)
            frames.append(ons.frames)
            iv.append(ons.interval)
            a += n
            i += 1
        assert np.array_equal(np.concatenate(frames), whole.frames)
        assert np.array_equal(np.concatenate(iv), whole.interval)


def test_jitter_draws_nothing_for_events_without_jitter():
    ons = onsets_from_density(np.full(100, 10.0), 50)
    j = np.zeros(len(ons))
    j[3] = 1.0
    g = np.random.default_rng(1)
    jitter_delays(ons, j, 50, g)
    h = np.random.default_rng(1)
    h.random(1)
    assert g.random() == h.random()  # exactly one draw was made
