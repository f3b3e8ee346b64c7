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

import numpy as np

__all__ = [
    "ORDERS",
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

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def _float(a) -> np.ndarray:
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
    q = _float(q)
    n = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    out = np.where(n > 0, q / np.where(n > 0, n, 1), identity((), q.dtype))
    return out.astype(q.dtype, copy=False)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``). Broadcasts."""
    a = _float(a)
    b = _float(b)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)``; the inverse of a unit quaternion."""
    q = _float(q)
    return q * np.array([1, -1, -1, -1], dtype=q.dtype)


def inverse(q: np.ndarray) -> np.ndarray:
    """Inverse of any non-zero quaternion."""
    q = _float(q)
    return conjugate(q) / np.sum(q * q, axis=-1, keepdims=True)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` ``(..., 3)`` by unit quaternions ``q`` ``(..., 4)``. Broadcasts."""
    q = _float(q)
    v = _float(v)
    w = q[..., :1]
    u = q[..., 1:]
    # v' = v + 2w (u x v) + 2 u x (u x v): fewer operations than q v q*.
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions from unit ``axis`` ``(..., 3)`` and ``angle`` ``(...)`` in radians."""
    axis = _float(axis)
    angle = np.asarray(angle, dtype=axis.dtype)
    half = 0.5 * angle
    return np.concatenate([np.cos(half)[..., None], axis * np.sin(half)[..., None]], axis=-1)


def to_axis_angle(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis ``(..., 3)`` and angle ``(...)`` in radians in ``[0, pi]`` of unit quaternions."""
    q = _float(q)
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
    angles = _float(angles)
    q = _axis_quat(_AXIS[order[0]], angles[..., 0])
    q = multiply(q, _axis_quat(_AXIS[order[1]], angles[..., 1]))
    return multiply(q, _axis_quat(_AXIS[order[2]], angles[..., 2]))


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    q = _float(q)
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
    m = _float(m)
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


def to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """Euler angles ``(..., 3)`` in radians of unit quaternions, inverse of :func:`from_euler`.

    The middle angle lies in ``[-pi/2, pi/2]``, the outer two in ``(-pi, pi]``. At gimbal
    lock (middle angle at +-pi/2) the last angle is set to 0 and the first carries the
    whole rotation about the shared axis.
    """
    order = _check_order(order)
    q = _float(q)
    m = to_matrix(normalize(q))
    i, j, k = (_AXIS[c] for c in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for even permutations (XYZ, YZX, ZXY)
    sin_b = np.clip(s * m[..., i, k], -1.0, 1.0)
    b = np.arcsin(sin_b)
    a = np.arctan2(-s * m[..., j, k], m[..., k, k])
    c = np.arctan2(-s * m[..., i, j], m[..., i, i])
    lock = np.abs(sin_b) > 1 - 1e-6
    if np.any(lock):
        # With c = 0 the product Ri(a) Rj(+-90deg) leaves a readable in the j column.
        a_lock = np.arctan2(m[..., k, j], m[..., j, j])
        a = np.where(lock, a_lock, a)
        c = np.where(lock, 0.0, c)
    return np.stack([a, b, c], axis=-1).astype(q.dtype, copy=False)


def angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, ``[0, pi]``, of unit quaternions ``(..., 4)``."""
    q = _float(q)
    w = np.clip(np.abs(q[..., 0]), 0.0, 1.0)
    v = np.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * np.arctan2(v, w)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle in radians ``[0, pi]`` between the rotations ``a`` and ``b``."""
    return angle(multiply(conjugate(a), b))


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions lie in one hemisphere.

    ``q`` and ``-q`` are the same rotation; interpolating or learning across a sign flip
    is not. The first element along ``axis`` keeps its sign; no rotation changes.
    """
    q = _float(q)
    q = np.moveaxis(q, axis, 0)
    if q.shape[0] < 2:
        return np.moveaxis(q.copy(), 0, axis)
    d = np.sum(q[1:] * q[:-1], axis=-1)
    flip = np.where(d < 0, -1, 1).astype(np.int8)
    sign = np.concatenate([np.ones((1,) + flip.shape[1:], np.int8), np.cumprod(flip, axis=0, dtype=np.int8)])
    out = q * sign[..., None].astype(q.dtype)
    return np.moveaxis(out, 0, axis)


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation from ``q0`` (t=0) to ``q1`` (t=1) along the shortest arc.

    ``q0``, ``q1``: unit quaternions ``(..., 4)``; ``t``: amount, broadcast against the
    leading axes (a scalar, or shape ``(...)``). ``q1`` is taken on ``q0``'s hemisphere, so an
    antipodal pair (``q1 == -q0``, the same rotation) interpolates to that rotation rather
    than spinning through 360 degrees. Near-identical pairs fall back to normalized linear
    interpolation, which is exact to float precision there and avoids 0/0.
    Values of ``t`` outside [0, 1] extrapolate along the same great circle.
    """
    q0 = _float(q0)
    q1 = _float(q1)
    dt = np.result_type(q0, q1)
    t = np.asarray(t, dtype=dt)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    sign = np.where(d < 0, dt.type(-1), dt.type(1))
    d = np.abs(d)
    q1 = q1 * sign
    near = d > 0.9995
    theta = np.arccos(np.minimum(d, 1))
    sin_t = np.sin(theta)
    safe = np.where(near, 1, sin_t)
    w0 = np.where(near, 1 - t, np.sin((1 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    out = w0 * q0 + w1 * q1
    # Renormalize: exact on the slerp branch up to rounding, required on the lerp branch.
    out = out / np.sqrt(np.sum(out * out, axis=-1, keepdims=True))
    return out.astype(dt, copy=False)


def from_yaw(yaw_angle: np.ndarray, up_axis: int = 1) -> np.ndarray:
    """Quaternions of a rotation by ``yaw_angle`` (radians) about the up axis (Y by default)."""
    yaw_angle = _float(yaw_angle)
    return _axis_quat(up_axis, yaw_angle)


def yaw(q: np.ndarray, up_axis: int = 1) -> np.ndarray:
    """Heading angle (radians) about the up axis (Y by default) of unit quaternions.

    The heading is that of the rotated forward axis (the axis after ``up`` in x, y, z order:
    +Z for Y up) projected onto the floor, so ``yaw(from_yaw(a)) == a`` and
    ``from_yaw(yaw(q))`` is the swing-free heading part of ``q``.
    """
    q = _float(q)
    a, b = (up_axis + 1) % 3, (up_axis + 2) % 3
    forward = np.zeros(3, dtype=q.dtype)
    forward[a] = 1
    f = rotate(q, forward)
    return np.arctan2(f[..., b], f[..., a])
