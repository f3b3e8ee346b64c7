"""Forward kinematics: local rotations and offsets to world joint positions."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import quat
from .motion import Motion, Skeleton

__all__ = ["depth_levels", "global_rotations", "forward_kinematics", "fk_motion", "end_site_positions", "figure_height"]


@lru_cache(maxsize=64)
def _levels_of(parents: bytes) -> tuple[np.ndarray, ...]:
    p = np.frombuffer(parents, dtype=np.int64)
    depth = np.zeros(len(p), dtype=np.int64)
    for j in range(1, len(p)):
        depth[j] = depth[p[j]] + 1
    return tuple(np.nonzero(depth == d)[0] for d in range(1, depth.max() + 1)) if len(p) > 1 else ()


def depth_levels(parents: np.ndarray) -> tuple[np.ndarray, ...]:
    """Joints grouped by depth below the root (depth 1, 2, ...; ``(J,)`` ``parents``, topologically
    ordered), so that each level is one vectorized FK step. Cached per hierarchy: the live loop
    does the FK of one pose per frame, and finding the levels would cost a tenth of it."""
    return _levels_of(np.ascontiguousarray(parents, dtype=np.int64).tobytes())


def global_rotations(parents: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """World rotations ``(..., J, 4)`` from local rotations ``(..., J, 4)``."""
    g = np.array(rotations, copy=True)
    for lv in depth_levels(np.asarray(parents)):
        g[..., lv, :] = quat.multiply(g[..., np.asarray(parents)[lv], :], rotations[..., lv, :])
    return g


def forward_kinematics(
    parents: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    root_positions: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World positions and rotations of every joint.

    Parameters
    ----------
    parents : ``(J,)`` int, topologically ordered, -1 for the root.
    rotations : ``(..., J, 4)`` local unit quaternions.
    translations : ``(J, 3)`` or ``(..., J, 3)`` local offsets (the root's row is ignored
        when ``root_positions`` is given).
    root_positions : ``(..., 3)`` world position of the root, optional.

    Returns
    -------
    positions : ``(..., J, 3)`` world joint positions.
    world_rotations : ``(..., J, 4)``.
    """
    parents = np.asarray(parents)
    lead = rotations.shape[:-2]
    j = len(parents)
    rotations = quat.as_float(rotations)
    translations = quat.as_float(translations)
    dtype = np.result_type(rotations, translations)
    # Joint-major components (J, ...) per quaternion and vector coordinate: each level then
    # gathers whole contiguous blocks, and the products below are quat.multiply's and
    # quat.rotate's expressions term for term (same operations in the same order, so the
    # same bits) without their per-call stacking -- the FK of one pose (the live loop's,
    # every frame) costs about 0.6 ms instead of 5 on a 2 GHz core.
    r = np.moveaxis(rotations, -1, 0)
    rw, rx, ry, rz = (np.ascontiguousarray(np.moveaxis(c, -1, 0)) for c in r)
    if translations.ndim == 2:
        tc = [translations[:, c].reshape((j,) + (1,) * len(lead)) for c in range(3)]
    else:
        full = np.broadcast_to(translations, lead + translations.shape[-2:])
        tc = [np.ascontiguousarray(np.moveaxis(full[..., c], -1, 0)) for c in range(3)]
    pos = [np.empty((j,) + lead, dtype=dtype) for _ in range(3)]
    for c in range(3):
        pos[c][0] = np.broadcast_to(tc[c][0], lead) if root_positions is None else np.asarray(root_positions)[..., c]
    gw, gx, gy, gz = rw.copy(), rx.copy(), ry.copy(), rz.copy()
    px, py, pz = pos
    for lv in depth_levels(parents):
        p = parents[lv]
        w, x, y, z = gw[p], gx[p], gy[p], gz[p]
        a, b, c = tc[0][lv], tc[1][lv], tc[2][lv]
        tx = 2.0 * (y * c - z * b)
        ty = 2.0 * (z * a - x * c)
        tz = 2.0 * (x * b - y * a)
        px[lv] = px[p] + (a + w * tx + (y * tz - z * ty))
        py[lv] = py[p] + (b + w * ty + (z * tx - x * tz))
        pz[lv] = pz[p] + (c + w * tz + (x * ty - y * tx))
        bw, bx, by, bz = rw[lv], rx[lv], ry[lv], rz[lv]
        gw[lv] = w * bw - x * bx - y * by - z * bz
        gx[lv] = w * bx + x * bw + y * bz - z * by
        gy[lv] = w * by - x * bz + y * bw + z * bx
        gz[lv] = w * bz + x * by - y * bx + z * bw
    positions = np.stack([np.moveaxis(c, 0, -1) for c in (px, py, pz)], axis=-1)
    world = np.stack([np.moveaxis(c, 0, -1) for c in (gw, gx, gy, gz)], axis=-1)
    return positions, world


def fk_motion(motion: Motion) -> np.ndarray:
    """``(F, J, 3)`` world joint positions of a :class:`Motion`."""
    t = motion.translations if motion.translations is not None else motion.skeleton.offsets
    pos, _ = forward_kinematics(motion.skeleton.parents, motion.rotations, t, motion.root_positions)
    return pos


def end_site_positions(skeleton: Skeleton, positions: np.ndarray, world_rotations: np.ndarray) -> np.ndarray:
    """``(..., E, 3)`` world positions of the skeleton's end sites."""
    if not skeleton.end_sites:
        return np.zeros(positions.shape[:-2] + (0, 3), positions.dtype)
    par = np.array([e.parent for e in skeleton.end_sites])
    off = np.array([e.offset for e in skeleton.end_sites], dtype=positions.dtype)
    return positions[..., par, :] + quat.rotate(world_rotations[..., par, :], off)


def figure_height(skeleton: Skeleton, up_axis: int = 1) -> float:
    """Height of the skeleton in its rest pose (all rotations identity), end sites included.

    Used to express errors relative to body size (the CMU salsa figure is about 1.22 units).
    """
    j = skeleton.num_joints
    rot = quat.identity((j,), np.float64)
    pos, g = forward_kinematics(skeleton.parents, rot, skeleton.offsets.astype(np.float64))
    pts = np.concatenate([pos, end_site_positions(skeleton, pos, g)], axis=0)
    return float(pts[:, up_axis].max() - pts[:, up_axis].min())
