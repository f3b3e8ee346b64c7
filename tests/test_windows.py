"""Grain windows: shapes, floors, overlap-add sums, parameter errors."""

import numpy as np
import pytest

from engine.score.windows import DEFAULT_FLOOR, WINDOWS, WindowError, check_window, window, window_params

NAMES = sorted(WINDOWS)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("length", [1, 2, 7, 8, 64, 128])
def test_shape_range_symmetry(name, length):
    w = window(name, length)
    assert w.shape == (length,) and w.dtype == np.float32
    assert np.all(w > 0) and np.all(w <= 1)
    np.testing.assert_allclose(w, w[::-1], atol=1e-7)
    assert w[length // 2] == w.max()  # peak (or flat top) at the centre


@pytest.mark.parametrize("name", [n for n in NAMES if n != "rectangle"])
def test_floor_is_the_minimum_weight_of_the_ends(name):
    w = window(name, 32)
    assert w.min() >= DEFAULT_FLOOR - 1e-7
    assert w[0] == w.min()
    bare = window(name, 32, floor=0.0)
    assert 0 < bare[0] < 0.2  # no zero at the ends even without a floor (half-sample grid)
    np.testing.assert_allclose(window(name, 32, floor=0.3), 0.3 + 0.7 * bare, atol=1e-6)
    np.testing.assert_array_equal(window(name, 32, floor=1.0), np.ones(32, np.float32))


def test_hann_end_frames_are_not_zero_unlike_bisig():
    w = window("hann", 8, floor=0.0)
    assert w[0] > 0.03  # sin^2(pi / 16) = 0.038; numpy.hanning(8)[0] is 0
    assert np.hanning(8)[0] == 0


@pytest.mark.parametrize("length", [8, 32, 64])
def test_hann_overlap_adds_to_constant(length):
    w = window("hann", length, floor=0.0).astype(np.float64)
    half = w.reshape(2, -1).sum(axis=0)
    np.testing.assert_allclose(half, 1.0, atol=1e-6)  # hop L/2
    quarter = w.reshape(4, -1).sum(axis=0)
    np.testing.assert_allclose(quarter, 2.0, atol=1e-6)  # hop L/4
    f = 0.05
    wf = window("hann", length, floor=f).astype(np.float64)
    np.testing.assert_allclose(wf.reshape(2, -1).sum(axis=0), 1.0 + f, atol=1e-6)


def test_triangle_overlap_adds_to_one_at_half_hop():
    w = window("triangle", 16, floor=0.0).astype(np.float64)
    np.testing.assert_allclose(w.reshape(2, -1).sum(axis=0), 1.0, atol=1e-6)


def test_tukey_limits():
    np.testing.assert_allclose(window("tukey", 32, alpha=1.0, floor=0.0), window("hann", 32, floor=0.0), atol=1e-6)
    np.testing.assert_array_equal(window("tukey", 32, alpha=0.0, floor=0.0), np.ones(32, np.float32))
    w = window("tukey", 40, alpha=0.5, floor=0.0)
    assert np.all(w[10:30] == 1.0) and w[9] < 1.0  # flat over the middle half


def test_gaussian_sigma_widens():
    narrow, wide = window("gaussian", 32, sigma=0.2), window("gaussian", 32, sigma=0.8)
    assert narrow[0] < wide[0] and narrow.sum() < wide.sum()


def test_defaults_and_params():
    assert check_window("tukey") == {"alpha": 0.5, "floor": DEFAULT_FLOOR}
    assert check_window("gaussian", sigma=1) == {"sigma": 1.0, "floor": DEFAULT_FLOOR}
    assert check_window("rectangle") == {}
    assert set(window_params("hann")) == {"floor"}


@pytest.mark.parametrize("call, message", [
    (lambda: window("hanning", 8), "unknown window 'hanning' (known: hann"),
    (lambda: window("hann", 8, flor=0.1), "window 'hann' has no parameter 'flor' (it takes floor)"),
    (lambda: window("rectangle", 8, floor=0.1), "it takes no parameters"),
    (lambda: window("hann", 8, floor=1.5), "window 'hann': floor must be in [0, 1], got 1.5"),
    (lambda: window("hann", 8, floor=-0.1), "floor must be in [0, 1]"),
    (lambda: window("tukey", 8, alpha=2), "alpha must be in [0, 1], got 2"),
    (lambda: window("gaussian", 8, sigma=0), "sigma must be in (0, inf), got 0"),
    (lambda: window("gaussian", 8, sigma=float("nan")), "sigma must be in (0, inf)"),
    (lambda: window("hann", 8, floor="a"), "floor must be a number, got 'a'"),
    (lambda: window("hann", 8, floor=True), "floor must be a number"),
    (lambda: window("hann", 0), "length must be a whole number >= 1, got 0"),
    (lambda: window("hann", 2.5), "length must be a whole number >= 1, got 2.5"),
])
def test_errors_name_window_and_parameter(call, message):
    with pytest.raises(WindowError) as e:
        call()
    assert message in str(e.value)
    assert isinstance(e.value, ValueError)
