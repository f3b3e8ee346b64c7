"""Latent navigation: random walks with a reflecting limit, offsets, interpolation."""

import numpy as np
import pytest

from engine.rendering.navigate import WALK_MODES, interpolate, offset_trajectory, random_walk, sample_trajectory
from engine.rendering.navigate import limited_walk, noise_gain, unit_directions


def _walk(seed=0, d=16, n=3000, step=0.3, limit=2.0, mode="position", **kw):
    return random_walk(np.linspace(-1, 1, d), n, step, np.random.default_rng(seed), limit=limit, mode=mode, **kw)


@pytest.mark.parametrize("mode", WALK_MODES)
@pytest.mark.parametrize("d, step, limit", [(16, 0.3, 2.0), (64, 0.5, 1.0), (2, 0.2, 0.5), (8, 1.5, 1.0)])
def test_walk_never_leaves_the_limit(mode, d, step, limit):
    start = np.linspace(-1, 1, d)
    path = random_walk(start, 4000, step, np.random.default_rng(1), limit=limit, mode=mode)
    r = np.linalg.norm(path - start, axis=1)
    assert r.max() <= limit * (1 + 1e-12)  # (the brief allows one step more; the clamp gives none)
    assert r.max() > 0.9 * limit  # it does get there, so the limit is what holds it
    np.testing.assert_array_equal(path[0], start)


@pytest.mark.parametrize("mode", WALK_MODES)
def test_same_seed_same_path(mode):
    a, b = _walk(5, mode=mode), _walk(5, mode=mode)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, _walk(6, mode=mode))
    free = random_walk(np.zeros(4), 50, 0.1, np.random.default_rng(2), mode=mode)
    assert free.tobytes() == random_walk(np.zeros(4), 50, 0.1, np.random.default_rng(2), mode=mode).tobytes()


@pytest.mark.parametrize("mode", WALK_MODES)
def test_mean_displacement_grows_with_step(mode):
    def mean_disp(step):
        paths = [_walk(s, n=200, step=step, limit=None, mode=mode) for s in range(20)]
        return np.mean([np.linalg.norm(p[-1] - p[0]) for p in paths])

    small, large = mean_disp(0.05), mean_disp(0.2)
    assert large > 2.5 * small  # 4x the step: about 4x the displacement (a linear process)


def test_position_steps_have_exactly_the_step_length():
    path = _walk(3, step=0.25, limit=None)
    np.testing.assert_allclose(np.linalg.norm(np.diff(path, axis=0), axis=1), 0.25, rtol=1e-12)
    limited = _walk(3, step=0.25, limit=1.0)
    assert np.linalg.norm(np.diff(limited, axis=0), axis=1).max() <= 0.25 * (1 + 1e-12)


@pytest.mark.parametrize("mode", ["velocity", "acceleration"])
def test_smooth_modes_move_step_on_average_and_keep_direction(mode):
    moves = np.diff(_walk(4, n=4000, step=0.3, limit=None, mode=mode), axis=0)[500:]  # up to speed
    rms = np.sqrt(np.mean(np.sum(moves ** 2, axis=1)))
    assert 0.2 < rms < 0.4
    def turn(m):
        u = m / np.linalg.norm(m, axis=1, keepdims=True)
        return np.mean(np.sum(u[1:] * u[:-1], axis=1))  # mean cosine between consecutive moves
    brownian = np.diff(_walk(4, n=4000, step=0.3, limit=None), axis=0)
    assert turn(moves) > 0.8 > 0.1 > abs(turn(brownian))


@pytest.mark.parametrize("mode", WALK_MODES)
def test_loop_and_vectorized_walks_agree_without_reflection(mode):
    """The sequential walk (used with a limit) and the vectorized one (without) are the same process."""
    start = np.zeros(8)
    free = random_walk(start, 500, 0.2, np.random.default_rng(9), mode=mode)
    noise = unit_directions(np.random.default_rng(9), 499, 8) * (0.2 * noise_gain(mode, 0.9))
    loop = limited_walk(start, noise, mode, 0.9, 1e9)
    np.testing.assert_allclose(loop, free, atol=1e-9)


def test_smoothing_zero_is_the_position_walk():
    a = _walk(2, mode="position")
    for mode in ("velocity", "acceleration"):
        np.testing.assert_allclose(_walk(2, mode=mode, smoothing=0.0), a, atol=1e-12)


def test_walk_argument_errors():
    rng = np.random.default_rng(0)
    cases = [
        (lambda: random_walk(np.zeros(3), 0, 0.1, rng), "steps must be a whole number >= 1"),
        (lambda: random_walk(np.zeros(3), 5, -0.1, rng), "step must be a finite number >= 0"),
        (lambda: random_walk(np.zeros(3), 5, 0.1, rng, limit=0), "limit must be > 0"),
        (lambda: random_walk(np.zeros(3), 5, 0.1, rng, mode="jerk"), "mode must be one of position, velocity"),
        (lambda: random_walk(np.zeros(3), 5, 0.1, rng, smoothing=1.0), "smoothing must be in [0, 1)"),
        (lambda: random_walk(np.zeros((2, 3)), 5, 0.1, rng), "start must be a non-empty 1-D vector"),
        (lambda: random_walk(np.array([np.nan]), 5, 0.1, rng), "start must be finite"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError) as e:
            call()
        assert message in str(e.value)
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        random_walk(np.zeros(3), 5, 0.1, np.random.RandomState(0))
    assert random_walk(np.ones(3), 1, 0.1, rng).tolist() == [[1.0, 1.0, 1.0]]


# --- trajectories -------------------------------------------------------------------------
def test_interpolate_ends_are_exact_and_extrapolation_continues():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((6, 16)), rng.standard_normal((6, 16))
    assert np.array_equal(interpolate(a, b, 0.0), a)
    assert np.array_equal(interpolate(a, b, 1.0), b)
    t = np.array([0.0, 1.0, 0.5, 2.0, -1.0, 0.25])
    out = interpolate(a, b, t)
    assert out.shape == (6, 16)
    assert np.array_equal(out[0], a[0]) and np.array_equal(out[1], b[1])
    np.testing.assert_allclose(out[2], (a[2] + b[2]) / 2)
    np.testing.assert_allclose(out[3], b[3] + (b[3] - a[3]))  # beyond b, away from a
    np.testing.assert_allclose(out[4], a[4] - (b[4] - a[4]))  # beyond a, away from b
    pts = interpolate(a[0], b[0], np.linspace(0, 1, 5))  # two points, five events
    assert pts.shape == (5, 16) and np.array_equal(pts[0], a[0]) and np.array_equal(pts[-1], b[0])
    with pytest.raises(ValueError, match="same dimension"):
        interpolate(a, b[:, :3], 0.5)
    with pytest.raises(ValueError, match="event by event"):
        interpolate(a, b, np.zeros(4))


def test_offset_trajectory():
    tr = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(offset_trajectory(tr, 2.0), tr + 2.0)  # the paper's "2.0 in all dimensions"
    np.testing.assert_array_equal(offset_trajectory(tr, [1, 0, -1]), tr + [1, 0, -1])
    ramp = np.linspace(0, 1, 4)[:, None] * np.ones(3)
    np.testing.assert_array_equal(offset_trajectory(tr, ramp), tr + ramp)
    with pytest.raises(ValueError, match="offset must be a number or have shape"):
        offset_trajectory(tr, np.zeros(2))
    with pytest.raises(ValueError, match="trajectory must have shape"):
        offset_trajectory(np.zeros(3), 1.0)


def test_sample_trajectory():
    tr = np.random.default_rng(1).standard_normal((5, 4))
    assert np.array_equal(sample_trajectory(tr, np.arange(5)), tr)
    np.testing.assert_allclose(sample_trajectory(tr, 1.25), 0.75 * tr[1] + 0.25 * tr[2])
    np.testing.assert_array_equal(sample_trajectory(tr, [-3.0, 9.0]), tr[[0, 4]])
    assert sample_trajectory(tr, 2.0).shape == (4,)


def test_walk_step_and_limit_may_change_per_event():
    rng = np.random.default_rng(4)
    steps = np.concatenate([np.full(200, 0.05), np.full(200, 0.5)])
    limits = np.concatenate([np.full(200, 3.0), np.full(200, 1.0)])
    path = random_walk(np.zeros(8), 400, steps, rng, limit=limits)
    moves = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert moves[:199].max() <= 0.05 + 1e-9 and moves[250:].mean() > 0.3
    assert np.linalg.norm(path[200:], axis=1).max() <= 1.0 + 1e-9
