"""Quaternion math on numpy arrays.

Conventions (shared by the whole project):

* A quaternion is the last axis of an array, shape ``(..., 4)``, in order **w, x, y, z**.
* Rotations act on column vectors: ``rotate(q, v)`` is ``R(q) @ v``; ``multiply(a, b)``
  is the rotation "first ``b``, then ``a``" (``R(a) @ R(b)``).
* Euler angles are in **radians**, shape ``(..., 3)``, given in the order the axes are
  named: ``from_euler(angles, "ZXY")`` is ``Rz(angles[..., 0]) @ Rx(angles[..., 1]) @
  Ry(angles[..., 2])``. This is how BVH channel lists read: ``Zrotation Xrotation
  Yrotation`` means exactly this product.

Every function is vectorized over the leading axes and keeps the input float dtype
(float32 stays float32).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ORDERS",
    "AXIS_INDEX",
    "as_float",
    "identity",
    "normalize",
    "multiply",
    "conjugate",
    "inverse",
    "rotate",
    "from_axis_angle",
    "to_axis_angle",
    "from_euler",
    "to_euler",
    "to_euler_continuous",
    "to_euler_continuous_block",
    "EulerCarry",
    "unwrap_block",
    "euler_alternative",
    "to_matrix",
    "from_matrix",
    "angle",
    "angle_between",
    "make_continuous",
    "slerp",
    "from_yaw",
    "yaw",
]

#: The six Tait-Bryan orders BVH files use.
ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")

#: Coordinate index of each axis letter (``"X"`` -> 0) in vectors and Euler orders.
AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def as_float(a) -> np.ndarray:
    """``a`` as an array of floats: a floating-point array as it is (no copy), anything else as float64."""
    a = np.asarray(a)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    return a


def identity(shape: tuple[int, ...] = (), dtype=np.float32) -> np.ndarray:
    """Identity quaternions of the given leading ``shape``: array ``shape + (4,)``."""
    q = np.zeros(tuple(shape) + (4,), dtype=dtype)
    q[..., 0] = 1
    return q


def normalize(q: np.ndarray) -> np.ndarray:
    """Scale quaternions to unit length. Zero quaternions become the identity."""
    q = as_float(q)
    n = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    out = np.where(n > 0, q / np.where(n > 0, n, 1), identity((), q.dtype))
    return out.astype(q.dtype, copy=False)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``). Broadcasts."""
    a = as_float(a)
    b = as_float(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    # Written into one result array (no moveaxis/stack): small calls -- a live block, one
    # pose -- spent most of their time there.
    out = np.empty(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]) + (4,), np.result_type(a, b))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)``; the inverse of a unit quaternion."""
    q = as_float(q)
    return q * np.array([1, -1, -1, -1], dtype=q.dtype)


def inverse(q: np.ndarray) -> np.ndarray:
    """Inverse of any non-zero quaternion."""
    q = as_float(q)
    return conjugate(q) / np.sum(q * q, axis=-1, keepdims=True)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` ``(..., 3)`` by unit quaternions ``q`` ``(..., 4)``. Broadcasts."""
    q = as_float(q)
    v = as_float(v)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    a, b, c = v[..., 0], v[..., 1], v[..., 2]
    # v' = v + 2w (u x v) + 2 u x (u x v), with the cross products written out: fewer
    # operations than q v q*, and about 2.7x faster than np.cross on small trailing axes.
    tx = 2.0 * (y * c - z * b)
    ty = 2.0 * (z * a - x * c)
    tz = 2.0 * (x * b - y * a)
    out = np.empty(np.broadcast_shapes(q.shape[:-1], v.shape[:-1]) + (3,), np.result_type(tx, a))
    out[..., 0] = a + w * tx + (y * tz - z * ty)
    out[..., 1] = b + w * ty + (z * tx - x * tz)
    out[..., 2] = c + w * tz + (x * ty - y * tx)
    return out


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions from unit ``axis`` ``(..., 3)`` and ``angle`` ``(...)`` in radians."""
    axis = as_float(axis)
    angle = np.asarray(angle, dtype=axis.dtype)
    half = 0.5 * angle
    return np.concatenate([np.cos(half)[..., None], axis * np.sin(half)[..., None]], axis=-1)


def to_axis_angle(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis ``(..., 3)`` and angle ``(...)`` in radians in ``[0, pi]`` of unit quaternions."""
    q = as_float(q)
    q = np.where(q[..., :1] < 0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1)
    ang = 2.0 * np.arctan2(s, q[..., 0])
    axis = np.where(s[..., None] > 1e-12, q[..., 1:] / np.maximum(s, 1e-30)[..., None], [1.0, 0.0, 0.0])
    return axis.astype(q.dtype, copy=False), ang


def _axis_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    half = 0.5 * angle
    q = np.zeros(angle.shape + (4,), dtype=angle.dtype)
    q[..., 0] = np.cos(half)
    q[..., 1 + axis] = np.sin(half)
    return q


def _check_order(order: str) -> str:
    order = order.upper()
    if order not in ORDERS:
        raise ValueError(f"rotation order must be one of {', '.join(ORDERS)}, not {order!r}")
    return order


def from_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """Quaternions from Euler ``angles`` ``(..., 3)`` in radians.

    ``order`` names the axes in the order of ``angles``; the rotation is the product of
    the axis rotations in that order, e.g. ``"ZXY"`` gives ``Rz @ Rx @ Ry``.
    """
    order = _check_order(order)
    angles = as_float(angles)
    i, j, k = (AXIS_INDEX[c] for c in order)
    p = 1.0 if (j - i) % 3 == 1 else -1.0  # e_i e_j = p e_k for quaternion units
    half = 0.5 * angles
    c = np.cos(half)
    s = np.sin(half)
    c1, c2, c3 = c[..., 0], c[..., 1], c[..., 2]
    s1, s2, s3 = s[..., 0], s[..., 1], s[..., 2]
    # Expanded product (c1 + s1 e_i)(c2 + s2 e_j)(c3 + s3 e_k): one pass, no temporaries per axis.
    q = np.empty(angles.shape[:-1] + (4,), dtype=angles.dtype)
    q[..., 0] = c1 * c2 * c3 - p * (s1 * s2 * s3)
    q[..., 1 + i] = s1 * c2 * c3 + p * (c1 * s2 * s3)
    q[..., 1 + j] = c1 * s2 * c3 - p * (s1 * c2 * s3)
    q[..., 1 + k] = c1 * c2 * s3 + p * (s1 * s2 * c3)
    return q


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    q = as_float(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (w >= 0) of rotation matrices ``(..., 3, 3)``.

    Uses the numerically stable branch per element (Shepperd's method), vectorized.
    """
    m = as_float(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    cands = np.stack(
        [
            np.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    # The candidate whose "1 + ..." diagonal term is largest is the well-conditioned one.
    diag = np.stack([1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def _order_indices(order: str) -> tuple[int, int, int, float]:
    i, j, k = (AXIS_INDEX[c] for c in _check_order(order))
    return i, j, k, (1.0 if (j - i) % 3 == 1 else -1.0)  # +1 for even permutations (XYZ, YZX, ZXY)


def _rows_first(m: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` as ``(3, 3, ...)`` (a view): ``m[r, c]`` is one entry of all."""
    return np.moveaxis(m, (-2, -1), (0, 1))


def _unit_matrix_rows_first(q: np.ndarray) -> np.ndarray:
    """``_rows_first(to_matrix(normalize(q)))`` of quaternions ``q (..., 4)`` in float64, the
    same bits, with every entry a contiguous ``(...)`` array.

    The Euler conversion reads the entries one by one: computed component by component on
    contiguous arrays (and only the quaternion components copied, never the whole ``(..., 4)``
    array) it runs about twice as fast as the ``(..., 4)`` layout's strided reads and stacks.
    """
    w, x, y, z = (q[..., k].astype(np.float64) for k in range(4))
    n = np.sqrt(w * w + x * x + y * y + z * z)  # np.sum(q * q, axis=-1): numpy adds 4 values left to right
    if np.all(n > 0):
        w, x, y, z = w / n, x / n, y / n, z / n
    else:  # zero quaternions: normalize's identity
        w, x, y, z = np.moveaxis(normalize(q.astype(np.float64)), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.empty((3, 3) + w.shape)
    m[0, 0], m[0, 1], m[0, 2] = 1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)  # as to_matrix
    m[1, 0], m[1, 1], m[1, 2] = 2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)
    m[2, 0], m[2, 1], m[2, 2] = 2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)
    return m


def _first_angle_given_last(m: np.ndarray, order: str, c: np.ndarray) -> np.ndarray:
    """First Euler angle of rotation matrices ``m`` (:func:`_rows_first` layout, ``(3, 3, ...)``)
    when the last one is ``c``.

    From column j of R Rk(-c) = Ri(a) Rj(b), which is Ri(a) e_j = cos a e_j + s sin a e_k:
    exact for any ``c`` at gimbal lock (where only a combination of a and c is defined).
    """
    i, j, k, s = _order_indices(order)
    sc, cc = np.sin(c), np.cos(c)
    return np.arctan2(sc * m[k, i] + s * cc * m[k, j], s * sc * m[j, i] + cc * m[j, j])


def to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """Euler angles ``(..., 3)`` in radians of unit quaternions, inverse of :func:`from_euler`.

    The middle angle lies in ``[-pi/2, pi/2]``, the outer two in ``[-pi, pi]``; this is the
    principal solution (the other one is :func:`euler_alternative`). At gimbal lock (middle
    angle at +-pi/2, where only the sum or difference of the outer angles is defined) the last
    angle is set to 0 and the first carries the whole rotation about the shared axis.

    Computed in float64 whatever the input dtype (the result keeps the input's float dtype)
    and accurate next to gimbal lock too: the middle angle comes from ``atan2`` rather than
    ``arcsin`` (which loses half the digits there), and the last angle is solved given the
    first, so the three angles reproduce the rotation to rounding even where the outer
    angles themselves are ill-determined.
    """
    q = as_float(q)
    return _euler_from_matrix(to_matrix(normalize(q.astype(np.float64, copy=False))), order).astype(q.dtype, copy=False)


def _euler_from_matrix(m: np.ndarray, order: str) -> np.ndarray:
    """Principal Euler angles ``(..., 3)`` (float64) of rotation matrices ``(..., 3, 3)``."""
    return np.stack(_euler_angles(_rows_first(m), order), axis=-1)


def _euler_angles(m: np.ndarray, order: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three principal Euler angles ``(...)`` (float64) of rotation matrices ``m``
    (:func:`_rows_first` layout, ``(3, 3, ...)``)."""
    i, j, k, s = _order_indices(order)
    # R = Ri(a) Rj(b) Rk(c): R[i, k] = s sin b, R[i, i] = cos b cos c, R[i, j] = -s cos b sin c,
    # R[j, k] = -s sin a cos b, R[k, k] = cos a cos b.
    cos_b = np.hypot(m[i, i], m[i, j])
    b = np.arctan2(s * m[i, k], cos_b)
    a = np.arctan2(-s * m[j, k], m[k, k])
    # At gimbal lock (cos b at rounding level) a is 0/0: take c = 0 there.
    lock = cos_b < 1e-10
    if np.any(lock):
        a = np.where(lock, _first_angle_given_last(m, order, np.zeros_like(a)), a)
    # c from row j of Ri(-a) R = Rj(b) Rk(c), whose row j is (s sin c, cos c) in columns
    # (i, j): entries of size 1 whatever b is, so c absorbs any error in a near gimbal lock
    # and the three angles reproduce R to rounding (computing c from R[i, i] and R[i, j],
    # which are of size cos b, loses digits there).
    ca, sa = np.cos(a), np.sin(a)
    c = np.arctan2(s * ca * m[j, i] + sa * m[k, i], ca * m[j, j] + s * sa * m[k, j])
    if np.any(lock):
        c = np.where(lock, 0.0, c)
    return a, b, c


def _wrap(angles: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``[-pi, pi]``."""
    # rint rather than %: several times faster, and exact enough (one rounding of 2 pi k).
    return angles - (2 * np.pi) * np.rint(angles * (1 / (2 * np.pi)))


def euler_alternative(angles: np.ndarray) -> np.ndarray:
    """The other Euler solution of the same rotation: ``(a + pi, pi - b, c + pi)``, wrapped.

    For any Tait-Bryan order, ``from_euler(euler_alternative(e), order)`` is the rotation of
    ``from_euler(e, order)``; the middle angle of the alternative lies outside ``(-pi/2,
    pi/2)`` when that of ``e`` lies inside. ``angles``: ``(..., 3)`` radians.
    """
    angles = as_float(angles)
    alt = np.stack([angles[..., 0] + np.pi, np.pi - angles[..., 1], angles[..., 2] + np.pi], axis=-1)
    return _wrap(alt).astype(angles.dtype, copy=False)


def to_euler_continuous(q: np.ndarray, order: str, axis: int = 0) -> np.ndarray:
    """Euler angles (radians) of a sequence of rotations, continuous along ``axis`` (time).

    The first element gets the principal solution (:func:`to_euler`, middle angle in
    [-pi/2, pi/2]); each later one takes whichever of its two solutions (:func:`to_euler`,
    :func:`euler_alternative`) makes the shorter step (sum of squared angle changes, each
    taken modulo 2 pi). So a path that crosses gimbal lock keeps smooth angles (the middle
    angle goes past 90 degrees), and no step is longer than in any other Euler
    representation of the same rotations in this order, a source file's included.
    Where the middle angle is within about 1e-6 rad of +-90 degrees, the last angle is
    carried over from the nearest earlier element that is not, and the first angle takes
    the rest of the rotation: so a pose at exact gimbal lock keeps its neighbours' split
    between the two outer angles. Then every angle is unwrapped so no step jumps by 2 pi
    (angles may leave [-pi, pi]). The result describes the rotations of ``q`` (to float64
    rounding; within about pi x 1e-6 rad where an element's last angle was carried over at
    gimbal lock); only the representation changes.

    Vectorized: the solution of element k is the parity of the switches before it (a
    running XOR), valid because the two solutions form an involution with equal step
    lengths between either pair; the carried-over angle is a forward fill by index.
    """
    q = as_float(q)
    m = to_matrix(normalize(np.moveaxis(q, axis, 0).astype(np.float64)))
    e1 = _euler_from_matrix(m, order)
    n = e1.shape[0]
    if n < 2:
        return np.moveaxis(e1, 0, axis).astype(q.dtype, copy=False)
    near = np.cos(e1[..., 1]) < 1e-6
    if np.any(near[1:]):
        frame = np.arange(n).reshape((n,) + (1,) * (near.ndim - 1))
        src = np.maximum.accumulate(np.where(near, 0, frame), axis=0)  # latest frame not near lock
        c = np.where(near, np.take_along_axis(e1[..., 2], src, axis=0), e1[..., 2])
        e1[..., 0] = np.where(near, _first_angle_given_last(_rows_first(m), order, c), e1[..., 0])
        e1[..., 2] = c
    e2 = euler_alternative(e1)
    stay = np.sum(_wrap(e1[1:] - e1[:-1]) ** 2, axis=-1)
    switch = np.sum(_wrap(e2[1:] - e1[:-1]) ** 2, axis=-1)
    parity = np.logical_xor.accumulate(switch < stay, axis=0)
    e = e1.copy()
    e[1:] = np.where(parity[..., None], e2[1:], e1[1:])
    e = np.unwrap(e, axis=0)
    return np.moveaxis(e, 0, axis).astype(q.dtype, copy=False)


@dataclass
class EulerCarry:
    """What :func:`to_euler_continuous_block` carries from one block of a sequence to the next.

    Shapes ``S`` are the element shape (the sequence's shape without its time axis):
    ``e1 (S, 3)`` the last element's principal solution (after the gimbal-lock fill),
    ``parity (S,)`` whether it took the alternative solution, ``raw (S, 3)`` its chosen angles
    before unwrapping, ``correction (S, 3)`` the running unwrap correction (radians), ``last (S,)``
    the last angle of the latest element not at gimbal lock (else of the first element).
    """

    e1: np.ndarray
    parity: np.ndarray
    raw: np.ndarray
    correction: np.ndarray
    last: np.ndarray


def unwrap_block(p: np.ndarray, prev: np.ndarray | None = None,
                 correction: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``numpy.unwrap(p, axis=0)`` (period 2 pi) continued from an earlier block.

    ``p (n, ...)`` radians; ``prev (...)`` the earlier block's last raw value and ``correction
    (...)`` its running correction, or None for a sequence's first block. Returns the unwrapped
    block and the running correction at its last element. The blocks of a sequence unwrapped
    in turn equal one ``numpy.unwrap`` of the whole, bit for bit: numpy's steps, with the
    corrections summed by one sequential cumulative sum continued from the carried total.
    """
    p = np.asarray(p, dtype=np.float64)
    first = prev is None
    ext = p if first else np.concatenate([np.asarray(prev, np.float64)[None], p])
    dd = np.diff(ext, axis=0)
    # numpy.unwrap's correction, computed only at the steps it applies to (|step| >= pi, or
    # NaN): the same elementwise operations there, and 0 elsewhere, as numpy's copyto leaves
    # it; np.mod costs as much as all the rest and such steps are rare.
    ph = np.zeros_like(dd)
    big = ~(np.abs(dd) < np.pi)
    if big.any():
        d = dd[big]
        dmod = np.mod(d - (-np.pi), 2 * np.pi) + (-np.pi)
        np.copyto(dmod, np.pi, where=(dmod == -np.pi) & (d > 0))
        ph[big] = dmod - d
    start = np.zeros(p.shape[1:]) if first else np.asarray(correction, np.float64)
    total = np.cumsum(np.concatenate([start[None], ph]), axis=0)
    up = p.copy()
    if first:
        up[1:] = p[1:] + total[1:]
    else:
        up[:] = p + total[1:]
    return up, total[-1].copy()


def to_euler_continuous_block(q: np.ndarray, order: str,
                              carry: EulerCarry | None = None) -> tuple[np.ndarray, EulerCarry]:
    """:func:`to_euler_continuous` (``axis=0``) of one block of a longer sequence, continued from
    the previous block's :class:`EulerCarry` (None for the first block).

    ``q (n, ..., 4)``; returns float64 radians ``(n, ..., 3)`` and the carry for the next block.
    Converting a sequence block by block, in any partition, gives the bits of one
    :func:`to_euler_continuous` call on the whole -- except where the sequence's first element
    lies within about 1e-6 rad of gimbal lock and no other element of the first block does
    (the whole call then also re-splits the first element's outer angles when a later element
    is at the lock; a block cannot see that far ahead).
    """
    # The steps of to_euler_continuous, each angle its own contiguous (n, ...) array (the
    # (n, ..., 3) layout's strided reads, stacks and 3-wide sums cost about as much as the
    # arithmetic); every operation and its order as there, so the bits are the same.
    q = as_float(q)
    m = _unit_matrix_rows_first(q)
    a, b, c = _euler_angles(m, order)
    n = a.shape[0]
    first = carry is None
    if n == 0:
        if first:
            raise ValueError("the first block of a sequence needs at least one element")
        return np.stack([a, b, c], axis=-1), carry
    near = np.cos(b) < 1e-6
    frame = np.arange(n).reshape((n,) + (1,) * (near.ndim - 1))
    if first:
        src = np.maximum.accumulate(np.where(near, 0, frame), axis=0)  # latest frame not near lock
        filled = np.take_along_axis(c, src, axis=0)
    else:
        src = np.maximum.accumulate(np.where(near, -1, frame), axis=0)  # -1: none in this block yet
        filled = np.where(src >= 0, np.take_along_axis(c, np.maximum(src, 0), axis=0), carry.last)
    if np.any(near[1:] if first else near):
        c = np.where(near, filled, c)
        a = np.where(near, _first_angle_given_last(m, order, c), a)
    last = filled[-1]  # after the fill: a frame's own last angle unless it is near the lock
    e1 = (a, b, c)
    e2 = (_wrap(a + np.pi), _wrap(np.pi - b), _wrap(c + np.pi))  # euler_alternative
    if first:
        prev, cur1, cur2 = (x[:-1] for x in e1), (x[1:] for x in e1), (x[1:] for x in e2)
    else:
        prev = (np.concatenate([carry.e1[None, ..., d], x[:-1]]) for d, x in enumerate(e1))
        cur1, cur2 = e1, e2
    prev = tuple(prev)
    # squared steps summed over the three angles in order, as np.sum(..., axis=-1) adds them
    d1 = [_wrap(x - p) ** 2 for x, p in zip(cur1, prev)]
    d2 = [_wrap(x - p) ** 2 for x, p in zip(cur2, prev)]
    stay = d1[0] + d1[1] + d1[2]
    switch = d2[0] + d2[1] + d2[2]
    before = np.zeros(near.shape[1:], bool) if first else carry.parity
    parity = np.logical_xor.accumulate(np.concatenate([before[None], switch < stay]), axis=0)
    if not first:
        parity = parity[1:]
    e = np.stack([np.where(parity, y, x) for x, y in zip(e1, e2)], axis=-1)
    up, corr = unwrap_block(e, None if first else carry.raw, None if first else carry.correction)
    e1_last = np.stack([x[-1] for x in e1], axis=-1)
    return up, EulerCarry(e1_last, parity[-1].copy(), e[-1].copy(), corr, np.asarray(last).copy())


def angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, ``[0, pi]``, of unit quaternions ``(..., 4)``."""
    q = as_float(q)
    w = np.clip(np.abs(q[..., 0]), 0.0, 1.0)
    v = np.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * np.arctan2(v, w)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle in radians ``[0, pi]`` between the rotations ``a`` and ``b``."""
    return angle(multiply(conjugate(a), b))


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions lie in one hemisphere.

    ``q`` and ``-q`` are the same rotation; interpolating or learning across a sign flip
    is not. The first element along ``axis`` keeps its sign; no rotation changes, and
    afterwards no consecutive pair has a negative dot product. Returns a new array.
    """
    q = as_float(q)
    q = np.moveaxis(q, axis, 0)
    out = q.copy()
    if q.shape[0] >= 2:
        # Element k is negated when an odd number of sign changes precede it: a running XOR.
        flip = np.logical_xor.accumulate(np.einsum("...i,...i->...", q[1:], q[:-1]) < 0, axis=0)
        np.negative(out[1:], out=out[1:], where=flip[..., None])
    return np.moveaxis(out, 0, axis)


#: quaternion pairs per block in :func:`slerp`: its temporaries then stay in the L2 cache
_SLERP_BLOCK = 16384


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation from ``q0`` (t=0) to ``q1`` (t=1) along the shortest arc.

    ``q0``, ``q1``: unit quaternions ``(..., 4)``; ``t``: amount, broadcast against the
    leading axes (a scalar, or shape ``(...)``). Returns ``(..., 4)`` in the common float
    dtype of ``q0`` and ``q1`` (float32 stays float32, and is about twice as fast).

    ``q1`` is taken on ``q0``'s hemisphere, so an antipodal pair (``q1 == -q0``, the same
    rotation) gives that rotation rather than a spin through 360 degrees. Values of ``t``
    outside [0, 1] extrapolate along the same great circle. The result has unit norm up to
    rounding (about 1e-7 in float32); it is not renormalized.

    There is no branch for near-identical pairs: the half-angle is computed from the dot
    product clamped just below 1, so for pairs closer than that (about 3e-4 rad in float32)
    the weights are ``sin((1 - t) h) / sin h`` and ``sin(t h) / sin h`` for a tiny ``h``, which
    equal the linear weights ``1 - t`` and ``t`` to within ``h**2``: exact to float precision
    and free of 0/0, with no ``np.where``. Large inputs run in place, block by block along
    the first axis, on a few buffers that stay in cache; small ones (a frame of joints) take
    the same formula with the fewest numpy calls. See benchmarks/bench_motion.py for speed.
    """
    q0 = as_float(q0)
    q1 = as_float(q1)
    dt = np.result_type(q0, q1)
    t = np.asarray(t, dtype=dt)
    lead = np.broadcast_shapes(q0.shape[:-1], q1.shape[:-1], t.shape)
    if math.prod(lead) <= _SLERP_BLOCK:  # one frame, or a few: the fewest numpy calls
        return _slerp_small(q0.astype(dt, copy=False), q1.astype(dt, copy=False), t)
    q0 = np.broadcast_to(q0.astype(dt, copy=False), lead + (4,))
    q1 = np.broadcast_to(q1.astype(dt, copy=False), lead + (4,))
    t = np.broadcast_to(t, lead)
    out = np.empty(lead + (4,), dtype=dt)
    inner = math.prod(lead[1:])
    rows = max(1, _SLERP_BLOCK // max(inner, 1))
    shape = (min(rows, lead[0]),) + lead[1:]
    bufs = [np.empty(shape, dt) for _ in range(4)] + [np.empty(shape + (4,), dt)]
    for a in range(0, lead[0], rows):
        b = min(a + rows, lead[0])
        _slerp_block(q0[a:b], q1[a:b], t[a:b], out[a:b], *(x[: b - a] for x in bufs))
    return out


def _slerp_small(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """:func:`slerp` for small inputs (per-frame work): the same formula, plain broadcasting."""
    d = np.einsum("...i,...i->...", q0, q1)
    h = np.arccos(np.minimum(np.abs(d), 1 - np.finfo(q0.dtype).epsneg))
    th = t * h
    inv = 1 / np.sin(h)
    w0 = np.sin(h - th) * inv
    w1 = np.sin(th) * inv * np.copysign(1, d)
    return q0 * w0[..., None] + q1 * w1[..., None]


def _slerp_block(q0, q1, t, out, d, h, w0, w1, tmp) -> None:
    """One block of :func:`slerp`, written into ``out``; ``d h w0 w1 tmp`` are scratch."""
    np.multiply(q0, q1, out=tmp)
    np.add(tmp[..., 0], tmp[..., 1], out=d)
    d += tmp[..., 2]
    d += tmp[..., 3]  # d = q0 . q1
    np.abs(d, out=h)
    np.minimum(h, 1 - np.finfo(out.dtype).epsneg, out=h)
    np.arccos(h, out=h)  # half the rotation angle between q0 and q1, in (0, pi/2]
    np.multiply(t, h, out=w1)
    np.subtract(h, w1, out=w0)
    np.sin(h, out=h)
    np.reciprocal(h, out=h)
    np.sin(w1, out=w1)
    w1 *= h
    np.sin(w0, out=w0)
    w0 *= h
    np.copysign(1, d, out=d)
    w1 *= d  # q1 -> -q1 when the pair lies in opposite hemispheres
    np.multiply(q0, w0[..., None], out=out)
    np.multiply(q1, w1[..., None], out=tmp)
    out += tmp


def from_yaw(yaw_angle: np.ndarray, up_axis: int = 1) -> np.ndarray:
    """Quaternions of a rotation by ``yaw_angle`` (radians) about the up axis (Y by default)."""
    yaw_angle = as_float(yaw_angle)
    return _axis_quat(up_axis, yaw_angle)


def yaw(q: np.ndarray, up_axis: int = 1) -> np.ndarray:
    """Heading angle (radians) about the up axis (Y by default) of unit quaternions.

    The heading is that of the rotated forward axis (the axis after ``up`` in x, y, z order:
    +Z for Y up) projected onto the floor, so ``yaw(from_yaw(a)) == a`` and
    ``from_yaw(yaw(q))`` is the swing-free heading part of ``q``.
    """
    q = as_float(q)
    a, b = (up_axis + 1) % 3, (up_axis + 2) % 3
    forward = np.zeros(3, dtype=q.dtype)
    forward[a] = 1
    f = rotate(q, forward)
    return np.arctan2(f[..., b], f[..., a])
