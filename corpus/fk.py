"""Forward kinematics: local rotations and offsets to world joint positions."""

from __future__ import annotations

import numpy as np

from . import quat
from .motion import Motion, Skeleton

__all__ = ["global_rotations", "forward_kinematics", "fk_motion", "end_site_positions", "figure_height"]


def _levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joints grouped by depth, so each level is one vectorized step."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [np.nonzero(depth == d)[0] for d in range(1, depth.max() + 1)] if len(parents) > 1 else []


def global_rotations(parents: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """World rotations ``(..., J, 4)`` from local rotations ``(..., J, 4)``."""
    g = np.array(rotations, copy=True)
    for lv in _levels(np.asarray(parents)):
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
    # Joint-major working copies (J, ..., 4): each level then gathers whole contiguous blocks
    # instead of strided rows, about 1.5x faster on long motions. Same arithmetic, same bits.
    rot = np.ascontiguousarray(np.moveaxis(rotations, -2, 0))
    if translations.ndim == 2:
        t = translations.reshape((j,) + (1,) * len(lead) + (3,))
    else:
        t = np.ascontiguousarray(np.moveaxis(np.broadcast_to(translations, lead + translations.shape[-2:]), -2, 0))
    pos = np.empty((j,) + lead + (3,), dtype=np.result_type(rotations, translations))
    pos[0] = np.broadcast_to(t[0], lead + (3,)) if root_positions is None else root_positions
    g = rot.copy()
    for lv in _levels(parents):
        p = parents[lv]
        pos[lv] = pos[p] + quat.rotate(g[p], np.broadcast_to(t[lv], (len(lv),) + lead + (3,)))
        g[lv] = quat.multiply(g[p], rot[lv])
    return np.ascontiguousarray(np.moveaxis(pos, 0, -2)), np.ascontiguousarray(np.moveaxis(g, 0, -2))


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
