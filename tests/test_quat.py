"""Quaternion math: conventions, Euler <-> quaternion for all six orders, SLERP, continuity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, assume, given, settings
from hypothesis import strategies as st

from corpus import quat

ORDERS = quat.ORDERS
FAST = settings(max_examples=150, deadline=None)

finite = st.floats(-1.0, 1.0, allow_nan=False)
quat_tuples = st.tuples(finite, finite, finite, finite).filter(lambda v: sum(x * x for x in v) > 1e-2)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
big_angle = st.floats(-20.0, 20.0, allow_nan=False)  # unwrapped files go far beyond +-180 degrees
orders = st.sampled_from(ORDERS)


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def axis_matrix(axis: str, a: float) -> np.ndarray:
    """Right-handed rotation matrix about a coordinate axis, written out independently."""
    c, s = np.cos(a), np.sin(a)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return float(np.max(quat.angle_between(np.asarray(a, np.float64), np.asarray(b, np.float64)))) < tol


# --- conventions ---------------------------------------------------------------------------
@FAST
@given(order=orders, a=big_angle, b=big_angle, c=big_angle)
def test_from_euler_is_the_product_of_axis_rotations_in_order(order, a, b, c):
    # BVH "Zrotation Xrotation Yrotation" means Rz @ Rx @ Ry acting on column vectors.
    expect = axis_matrix(order[0], a) @ axis_matrix(order[1], b) @ axis_matrix(order[2], c)
    q = quat.from_euler(np.array([a, b, c]), order)
    np.testing.assert_allclose(quat.to_matrix(q), expect, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)


@FAST
@given(q=quat_tuples, v=st.tuples(finite, finite, finite), p=quat_tuples)
def test_rotate_multiply_and_matrix_agree(q, v, p):
    q, p, v = unit(q), unit(p), np.array(v)
    np.testing.assert_allclose(quat.rotate(q, v), quat.to_matrix(q) @ v, atol=1e-12)
    # multiply(a, b) applies b first, then a
    np.testing.assert_allclose(quat.rotate(quat.multiply(q, p), v), quat.rotate(q, quat.rotate(p, v)), atol=1e-12)
    assert same_rotation(quat.from_matrix(quat.to_matrix(q)), q, 1e-7)


def test_float32_stays_float32():
    q = quat.from_euler(np.zeros((5, 3), np.float32), "ZXY")
    assert q.dtype == np.float32
    assert quat.to_euler(q, "ZXY").dtype == np.float32
    assert quat.slerp(q, q, np.float32(0.5)).dtype == np.float32
    assert quat.make_continuous(q).dtype == np.float32


# --- Euler <-> quaternion --------------------------------------------------------------------
@FAST
@given(order=orders, q=quat_tuples)
def test_to_euler_then_from_euler_gives_the_same_rotation(order, q):
    q = unit(q)
    e = quat.to_euler(q, order)
    assert -np.pi / 2 <= e[1] <= np.pi / 2
    assert np.all(np.abs(e[[0, 2]]) <= np.pi)
    assert same_rotation(quat.from_euler(e, order), q, 1e-9)
    # float32 in, float32 out, same rotation to float32 precision
    e32 = quat.to_euler(q.astype(np.float32), order)
    assert same_rotation(quat.from_euler(e32, order), q, 2e-6)


@FAST
@given(order=orders, a=angle, c=angle, sign=st.sampled_from([-1.0, 1.0]),
       delta=st.sampled_from([0.0, 1e-12, -1e-12, 1e-9, -1e-7, 1e-6, -1e-5, 1e-4, -1e-3]))
def test_to_euler_at_and_near_gimbal_lock(order, a, c, sign, delta):
    # Middle angle exactly at or a hair away from +-90 degrees, for even and odd orders.
    e = np.array([a, sign * (np.pi / 2) + delta, c])
    q = quat.from_euler(e, order)
    back = quat.to_euler(q, order)
    assert same_rotation(quat.from_euler(back, order), q, 1e-8)
    q32 = q.astype(np.float32)
    assert same_rotation(quat.from_euler(quat.to_euler(q32, order), order), q32, 2e-6)


@FAST
@given(order=orders, a=angle, b=st.floats(-1.5, 1.5), c=angle)
def test_from_euler_then_to_euler_gives_the_angles_back_away_from_gimbal_lock(order, a, b, c):
    assume(max(abs(a), abs(c)) < np.pi - 1e-6)  # +-pi is one angle with two names
    e = np.array([a, b, c])
    np.testing.assert_allclose(quat.to_euler(quat.from_euler(e, order), order), e, atol=1e-9)


@FAST
@given(order=orders, a=big_angle, b=big_angle, c=big_angle)
def test_euler_alternative_is_the_same_rotation(order, a, b, c):
    e = np.array([a, b, c])
    alt = quat.euler_alternative(e)
    assert same_rotation(quat.from_euler(alt, order), quat.from_euler(e, order), 1e-9)
    assert np.all(np.abs(alt) <= np.pi + 1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_to_euler_continuous_through_gimbal_lock_and_past_180(order):
    # A smooth path whose middle angle crosses +90 degrees and whose first angle runs past
    # 180 degrees twice: the principal angles jump there, the continuous ones must not.
    t = np.linspace(0.0, 1.0, 400)
    e = np.stack([np.radians(-170 + 500 * t), np.radians(60 + 60 * t), np.radians(30 * np.sin(6 * t))], axis=-1)
    q = quat.from_euler(e, order)
    principal = quat.to_euler(q, order)
    cont = quat.to_euler_continuous(q, order)
    assert np.degrees(np.abs(np.diff(principal, axis=0))).max() > 90  # the jumps to remove
    np.testing.assert_allclose(cont, e, atol=1e-9)  # the path itself comes back
    assert same_rotation(quat.from_euler(cont, order), q, 1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_to_euler_continuous_keeps_the_principal_solution_near_but_not_through_lock(order):
    # Middle angle approaches 90 degrees (to 89.9) and returns: no reason to leave the
    # principal solution (the reader of the file should see ordinary angles).
    t = np.linspace(-1.0, 1.0, 301)
    e = np.stack([np.radians(20 + 40 * t), np.radians(89.9 - 30 * t ** 2), np.radians(-10 * t)], axis=-1)
    q = quat.from_euler(e, order)
    cont = quat.to_euler_continuous(q, order)
    assert np.all(np.abs(cont[:, 1]) <= np.pi / 2)
    assert same_rotation(quat.from_euler(cont, order), q, 1e-9)


@FAST
@given(order=orders, qs=st.lists(quat_tuples, min_size=2, max_size=20))
@example(order="XZY", qs=[(0.0, 0.0, 0.0, 1.0), (0.0, 1.0, 1.0, 1e-9)])
@example(order="XYZ", qs=[(0.0, 0.0, 0.0, 1.0), (0.0, 1.0, 1e-6, 1.0)])
def test_to_euler_continuous_never_changes_a_rotation(order, qs):
    q = np.array([unit(v) for v in qs])
    e = quat.to_euler_continuous(q[:, None], order)  # (F, 1, 3): time along axis 0
    assert e.shape == (len(qs), 1, 3)
    # Exact to 1e-9 rad, except where the middle angle is within 1e-6 rad of +-90 degrees:
    # there the last angle is carried over from a neighbour (the docstring), which moves the
    # rotation by at most about pi * cos(middle) < 3.2e-6 rad.
    err = quat.angle_between(quat.from_euler(e[:, 0], order), q)
    near = np.cos(quat.to_euler(q, order)[:, 1]) < 1e-6
    assert np.all(err < np.where(near, 3.2e-6, 1e-9))
    assert np.all(np.abs(np.diff(e, axis=0)[..., [0, 2]]) <= np.pi + 1e-9)  # no 2 pi jumps


# --- SLERP -----------------------------------------------------------------------------------
def slerp_reference(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """q0 * (q0^-1 q1)^t via axis-angle, on the shortest arc: an independent formula."""
    d = quat.multiply(quat.conjugate(q0), q1)
    if d[0] < 0:
        d = -d
    axis, ang = quat.to_axis_angle(d)
    return quat.multiply(q0, quat.from_axis_angle(axis, t * ang))


@FAST
@given(q0=quat_tuples, q1=quat_tuples, t=st.floats(0.0, 1.0))
def test_slerp_matches_the_axis_angle_formula(q0, q1, t):
    q0, q1 = unit(q0), unit(q1)
    out = quat.slerp(q0, q1, t)
    assert same_rotation(out, slerp_reference(q0, q1, t), 1e-7)
    out32 = quat.slerp(q0.astype(np.float32), q1.astype(np.float32), np.float32(t))
    assert out32.dtype == np.float32
    if abs(np.dot(q0, q1)) > 1e-3:  # rotations 180 degrees apart have two shortest arcs
        assert same_rotation(out32, out, 2e-6)


@FAST
@given(q0=quat_tuples, q1=quat_tuples, dtype=st.sampled_from([np.float32, np.float64]))
def test_slerp_endpoints_unit_norm_and_monotone_angle(q0, q1, dtype):
    q0, q1 = unit(q0).astype(dtype), unit(q1).astype(dtype)
    tol = 1e-6 if dtype == np.float32 else 1e-12
    t = np.linspace(0, 1, 101).astype(dtype)
    out = quat.slerp(q0[None], q1[None], t)
    np.testing.assert_allclose(out[0], q0, atol=3 * tol)
    sign = 1.0 if np.dot(q0, q1) >= 0 else -1.0  # q1 is taken on q0's hemisphere
    np.testing.assert_allclose(out[-1], sign * q1, atol=3 * tol)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=tol)
    # constant-speed geodesic: the angle from q0 grows linearly, so monotonically, with t
    a = quat.angle_between(q0.astype(np.float64), out.astype(np.float64))
    total = float(quat.angle_between(q0.astype(np.float64), q1.astype(np.float64)))
    np.testing.assert_allclose(a, t * total, atol=1e-5 if dtype == np.float32 else 1e-9)
    assert np.all(np.diff(a) >= -(1e-5 if dtype == np.float32 else 1e-9))


@FAST
@given(q=quat_tuples, t=st.floats(-0.5, 1.5), dtype=st.sampled_from([np.float32, np.float64]))
def test_slerp_antipodal_pair_is_the_rotation_itself(q, t, dtype):
    q = unit(q).astype(dtype)
    out = quat.slerp(q, -q, t)  # -q is the same rotation: no spin through 360 degrees
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, q, atol=1e-6 if dtype == np.float32 else 1e-12)


@FAST
@given(q=quat_tuples, axis=st.tuples(finite, finite, finite).filter(lambda v: sum(x * x for x in v) > 1e-2),
       eps=st.sampled_from([0.0, 1e-9, 1e-7, 1e-5, 1e-3, 3e-2]), t=st.floats(0.0, 1.0),
       dtype=st.sampled_from([np.float32, np.float64]))
def test_slerp_near_identical_pairs(q, axis, eps, t, dtype):
    q0 = unit(q)
    q1 = quat.multiply(q0, quat.from_axis_angle(unit(axis), 2 * eps))
    out = quat.slerp(q0.astype(dtype), q1.astype(dtype), t)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(np.linalg.norm(out), 1.0, atol=1e-6 if dtype == np.float32 else 1e-12)
    ref = quat.multiply(q0, quat.from_axis_angle(unit(axis), 2 * eps * t))
    assert same_rotation(out, ref, 2e-6 if dtype == np.float32 else 1e-9)


def test_slerp_broadcasts_t_over_leading_axes(salsa_take):
    r = salsa_take.rotations[100:110]
    out = quat.slerp(r[:-1], r[1:], np.full((9, 1), 0.25, np.float32))
    assert out.shape == r[1:].shape
    for f in range(9):
        np.testing.assert_allclose(out[f], quat.slerp(r[f], r[f + 1], 0.25), atol=1e-7)
    one = quat.slerp(r[0, 0], r[1, 0], np.array([0.0, 1.0], np.float32))
    np.testing.assert_allclose(one, np.stack([r[0, 0], r[1, 0]]), atol=1e-6)


def test_slerp_large_inputs_take_the_blocked_path_with_the_same_result(salsa_take):
    r = salsa_take.rotations[:801]  # 800 x 43 pairs: above the block size of the fast path
    t = np.random.default_rng(5).random((800, 1)).astype(np.float32) * 1.4 - 0.2  # some extrapolation
    out = quat.slerp(r[:-1], r[1:], t)
    assert out.shape == (800, 43, 4) and out.dtype == np.float32
    small = np.stack([quat.slerp(r[f], r[f + 1], t[f]) for f in range(0, 800, 37)])
    np.testing.assert_allclose(out[::37], small, atol=1e-6)
    ref = quat.slerp(r[:-1].astype(np.float64), r[1:].astype(np.float64), t.astype(np.float64))
    np.testing.assert_allclose(out, ref, atol=2e-6)
    # broadcasting in the blocked path: one target pose for every frame, one amount per joint
    target = r[400]
    amount = np.linspace(0, 1, 43, dtype=np.float32)
    out = quat.slerp(r[:-1], target, amount)
    np.testing.assert_allclose(out[7], quat.slerp(r[7], target, amount), atol=1e-6)
    np.testing.assert_allclose(out[:, -1], np.where(np.sum(r[:-1, -1] * target[-1], -1, keepdims=True) < 0,
                                                    -target[-1], target[-1]), atol=1e-6)


# --- sign continuity ----------------------------------------------------------------------
@FAST
@given(qs=st.lists(quat_tuples, min_size=1, max_size=30), flips=st.lists(st.booleans(), min_size=30, max_size=30))
def test_make_continuous_never_changes_a_rotation(qs, flips):
    q = np.array([unit(v) for v in qs])
    q = q * np.where(np.array(flips[: len(qs)]), -1.0, 1.0)[:, None]
    out = quat.make_continuous(q)
    # each element is q or -q (the same rotation), the first one is untouched
    s = np.sum(out * q, axis=-1)
    np.testing.assert_allclose(np.abs(s), 1.0, atol=1e-12)
    np.testing.assert_array_equal(out, q * np.sign(s)[:, None])
    np.testing.assert_array_equal(out[0], q[0])
    assert np.all(np.sum(out[1:] * out[:-1], axis=-1) >= 0)


def test_make_continuous_on_real_data_along_any_axis(salsa_take):
    q = salsa_take.rotations[:300].copy()
    rng = np.random.default_rng(3)
    q[rng.random(q.shape[:2]) < 0.3] *= -1
    for axis, arr in ((0, q), (1, np.swapaxes(q, 0, 1))):
        out = quat.make_continuous(arr, axis=axis)
        moved = np.moveaxis(out, axis, 0)
        assert np.all(np.sum(moved[1:] * moved[:-1], axis=-1) >= 0)
        np.testing.assert_allclose(np.abs(np.sum(out * arr, axis=-1)), 1.0, atol=1e-6)
    # the reader already made the take continuous: undoing the random flips gives it back,
    # up to the sign each joint's first frame was given
    first = np.sign(np.sum(q[0] * salsa_take.rotations[0], axis=-1))
    np.testing.assert_array_equal(quat.make_continuous(q), salsa_take.rotations[:300] * first[None, :, None])


# --- heading ----------------------------------------------------------------------------
@FAST
@given(a=st.floats(-3.1, 3.1), up=st.sampled_from([0, 1, 2]))
def test_yaw_inverts_from_yaw(a, up):
    np.testing.assert_allclose(quat.yaw(quat.from_yaw(np.array(a), up), up), a, atol=1e-12)


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX"])
def test_euler_angles_of_blocks_continue_into_the_bits_of_one_conversion(order, salsa_take):
    # A real take, and a path spinning past 180 degrees and through gimbal lock with sign flips.
    t = np.linspace(0, 40, 1500)
    lock = np.where(np.arange(t.size) % 7 < 3, np.pi / 2, np.sin(t))
    q = quat.from_euler(np.stack([3 * t, lock, 2 * t], -1), order)
    q[::5] *= -1
    rng = np.random.default_rng(3)
    for seq in (salsa_take.rotations[:1200].astype(np.float64), q):
        whole = quat.to_euler_continuous(seq, order)
        for cuts in ([1], [2, 3, 700], sorted(rng.choice(np.arange(1, len(seq)), 12, replace=False))):
            parts, carry = [], None
            for a, b in zip([0, *cuts], [*cuts, len(seq)]):
                e, carry = quat.to_euler_continuous_block(seq[a:b], order, carry)
                parts.append(e)
            np.testing.assert_array_equal(np.concatenate(parts), whole)
    assert np.cos(quat.to_euler(q, order)[:, 1]).min() < 1e-6  # the lock was reached


def test_unwrapping_in_blocks_is_one_unwrap():
    p = np.random.default_rng(4).uniform(-np.pi, np.pi, (500, 3)).cumsum(0) % (2 * np.pi) - np.pi
    up1, c = quat.unwrap_block(p[:123])
    up2, _ = quat.unwrap_block(p[123:], p[122], c)
    np.testing.assert_array_equal(np.concatenate([up1, up2]), np.unwrap(p, axis=0))
