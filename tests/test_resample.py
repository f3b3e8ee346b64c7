"""Frame-rate conversion (SLERP / linear) and trimming."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from corpus import fk_motion, figure_height, parse_bvh, quat
from corpus.resample import resample, resample_times, trim

from test_bvh import BANDAI


def test_resample_times_cover_the_same_span():
    s = resample_times(2242, 60, 50)
    assert len(s) == 1868  # floor(2241 * 50 / 60) + 1
    assert s[0] == 0 and s[-1] <= 2241
    np.testing.assert_allclose(np.diff(s), 1.2)
    assert len(resample_times(7, 60, 120)) == 13
    assert len(resample_times(1, 60, 50)) == 1 and len(resample_times(0, 60, 50)) == 0
    assert len(resample_times(61, 60, 30)) == 31  # exact multiples are not lost to rounding


def test_60_to_50_fps_is_exact_where_frames_coincide(salsa_take):
    m = salsa_take
    r = resample(m, 50)
    assert r.fps == 50 and r.num_frames == 1868
    assert r.rotations.dtype == np.float32 and r.root_positions.dtype == np.float32
    # every 5th new frame (0.1 s) is an original frame (every 6th)
    k = np.arange(0, r.num_frames, 5)
    src = k // 5 * 6
    assert float(quat.angle_between(r.rotations[k].astype(np.float64), m.rotations[src].astype(np.float64)).max()) < 1e-6
    np.testing.assert_allclose(r.root_positions[k], m.root_positions[src], atol=1e-6)
    h = figure_height(m.skeleton)
    assert np.abs(fk_motion(r)[k] - fk_motion(m)[src]).max() < 1e-6 * h


def test_in_between_frames_match_scipy_slerp(salsa_take):
    m = salsa_take.slice(0, 600)
    r = resample(m, 50)
    times = np.arange(m.num_frames) / 60.0
    new_times = np.arange(r.num_frames) / 50.0
    for j in m.animated_joints()[:6]:
        wxyz = m.rotations[:, j].astype(np.float64)
        ref = Slerp(times, Rotation.from_quat(wxyz[:, [1, 2, 3, 0]]))(new_times)
        ours = Rotation.from_quat(r.rotations[:, j].astype(np.float64)[:, [1, 2, 3, 0]])
        assert np.max((ref.inv() * ours).magnitude()) < 2e-6
    for axis in range(3):
        np.testing.assert_allclose(r.root_positions[:, axis], np.interp(new_times, times, m.root_positions[:, axis]),
                                   atol=1e-6)


def test_upsampling_keeps_every_original_frame(salsa_take):
    m = salsa_take.slice(100, 200)
    r = resample(m, 120)
    assert r.num_frames == 199
    np.testing.assert_allclose(r.rotations[::2], m.rotations, atol=1e-6)
    # in-between frames lie halfway (in angle) between their neighbours
    a = quat.angle_between(m.rotations[:-1].astype(np.float64), r.rotations[1::2].astype(np.float64))
    b = quat.angle_between(r.rotations[1::2].astype(np.float64), m.rotations[1:].astype(np.float64))
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_same_rate_is_a_copy(salsa_take):
    r = resample(salsa_take, 60.0)
    assert r is not salsa_take and r.rotations is not salsa_take.rotations
    np.testing.assert_array_equal(r.rotations, salsa_take.rotations)
    with pytest.raises(ValueError):
        resample(salsa_take, 0)


def test_position_channels_on_inner_joints_are_interpolated():
    m = parse_bvh(BANDAI, fps=30)
    r = resample(m, 60)
    assert r.num_frames == 5 and r.translations is not None
    np.testing.assert_allclose(r.translations[1], (m.translations[0] + m.translations[1]) / 2, atol=1e-5)
    np.testing.assert_allclose(r.translations[::2], m.translations, atol=1e-6)


def test_trim(salsa_take):
    t = trim(salsa_take, 8)
    assert t.num_frames == salsa_take.num_frames - 8
    np.testing.assert_array_equal(t.rotations[0], salsa_take.rotations[8])
    np.testing.assert_array_equal(trim(salsa_take, 8, 20).root_positions, salsa_take.root_positions[8:20])
    with pytest.raises(ValueError):
        trim(salsa_take, -1)
    with pytest.raises(ValueError):
        trim(salsa_take, salsa_take.num_frames + 1)
