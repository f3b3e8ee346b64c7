"""Grains: short pose sequences cut from a motion, independent of where the dancer stands.

A take is first turned into per-frame *features* that do not depend on the dancer's place
or facing in the room:

* ``rotations`` ``(F, J, 4)``: local joint rotations, with the root's heading (yaw about
  the up axis Y) removed, so only the root's tilt and roll remain;
* ``root_height`` ``(F,)``: root height (file units, Y up);
* ``root_velocity`` ``(F, 3)``: root velocity in the dancer's own heading frame (units/s),
  x = side, y = vertical, z = forward;
* ``yaw_rate`` ``(F,)``: heading change in radians per second.

Velocities at frame ``t`` describe the step from ``t`` to ``t + 1`` (the last frame repeats
the previous step), so :func:`integrate_root` replays a grain exactly from any start point
and heading. Grains are windows of ``L`` consecutive feature frames, ``hop`` frames apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quat
from .motion import Motion
from .resample import resample

__all__ = [
    "Features",
    "Grains",
    "motion_features",
    "features_to_motion",
    "grain_starts",
    "cut_grains",
    "integrate_root",
    "canonical_hemisphere",
    "prepare_take",
    "DEFAULT_TRIM_START",
]

#: Source frames dropped from the start of every take: the CMU recordings blend in from a
#: near-T-pose over frames 0..~6 with jumps of up to 34 degrees (see the data README).
DEFAULT_TRIM_START = 8


@dataclass
class Features:
    """Per-frame, position- and heading-invariant features of one take (see module doc)."""

    rotations: np.ndarray      # (F, J, 4) float32
    root_height: np.ndarray    # (F,) float32
    root_velocity: np.ndarray  # (F, 3) float32, heading frame, units/s
    yaw_rate: np.ndarray       # (F,) float32, rad/s
    fps: float

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]


@dataclass
class Grains:
    """``N`` grains of ``L`` frames: the same fields as :class:`Features` with a leading grain axis."""

    rotations: np.ndarray      # (N, L, J, 4)
    root_height: np.ndarray    # (N, L)
    root_velocity: np.ndarray  # (N, L, 3)
    yaw_rate: np.ndarray       # (N, L)
    starts: np.ndarray         # (N,) first feature frame of each grain
    fps: float

    def __len__(self) -> int:
        return self.rotations.shape[0]

    @property
    def length(self) -> int:
        return self.rotations.shape[1]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def motion_features(motion: Motion) -> Features:
    """Heading-invariant per-frame features of ``motion`` (module doc has the definitions)."""
    f = motion.num_frames
    root = motion.rotations[:, 0].astype(np.float64)
    heading = quat.yaw(root)
    unyaw = quat.from_yaw(-heading)
    rot = motion.rotations.astype(np.float64).copy()
    rot[:, 0] = quat.multiply(unyaw, root)
    pos = motion.root_positions.astype(np.float64)
    if f >= 2:
        step = np.diff(pos, axis=0)
        step = np.concatenate([step, step[-1:]], axis=0)
        dyaw = _wrap(np.diff(heading))
        dyaw = np.concatenate([dyaw, dyaw[-1:]])
    else:
        step = np.zeros((f, 3))
        dyaw = np.zeros(f)
    vel = quat.rotate(unyaw, step) * motion.fps
    return Features(
        rotations=quat.make_continuous(rot, axis=0).astype(np.float32),
        root_height=pos[:, 1].astype(np.float32),
        root_velocity=vel.astype(np.float32),
        yaw_rate=(dyaw * motion.fps).astype(np.float32),
        fps=float(motion.fps),
    )


def integrate_root(
    root_velocity: np.ndarray,
    yaw_rate: np.ndarray,
    fps: float,
    start_position: np.ndarray | None = None,
    start_yaw: np.ndarray | float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Replay root velocities from a start point and heading.

    Parameters
    ----------
    root_velocity : ``(..., L, 3)`` heading-frame velocity (units/s) as in :class:`Features`.
    yaw_rate : ``(..., L)`` rad/s.
    fps : frames per second.
    start_position : ``(..., 3)`` world position at frame 0 (default origin). Its y is
        carried along; callers that know the height per frame overwrite y.
    start_yaw : ``(...)`` heading at frame 0, radians.

    Returns
    -------
    positions : ``(..., L, 3)`` world root positions; ``positions[..., 0, :] == start_position``.
    headings : ``(..., L)`` radians.
    """
    yaw_rate = np.asarray(yaw_rate, dtype=np.float64)
    vel = np.asarray(root_velocity, dtype=np.float64)
    lead = yaw_rate.shape[:-1]
    start_yaw = np.broadcast_to(np.asarray(start_yaw, dtype=np.float64), lead)
    # Heading at frame t = start + sum of the steps before t (exclusive cumulative sum).
    steps = yaw_rate / fps
    headings = start_yaw[..., None] + np.concatenate([np.zeros(lead + (1,)), np.cumsum(steps[..., :-1], axis=-1)], -1)
    world_step = quat.rotate(quat.from_yaw(headings), vel) / fps
    if start_position is None:
        start_position = np.zeros(lead + (3,))
    start_position = np.broadcast_to(np.asarray(start_position, dtype=np.float64), lead + (3,))
    disp = np.concatenate([np.zeros(lead + (1, 3)), np.cumsum(world_step[..., :-1, :], axis=-2)], -2)
    return start_position[..., None, :] + disp, headings


def features_to_motion(features: Features, template: Motion, start_position=None, start_yaw: float = 0.0) -> Motion:
    """Rebuild a :class:`Motion` (template's skeleton) from features, placed at a start point/heading.

    The root's height comes from ``root_height`` frame by frame; its horizontal path and
    heading are integrated from the velocities, so ``features_to_motion(motion_features(m), m,
    m.root_positions[0], yaw of m's first frame)`` reproduces ``m`` to float precision.
    """
    pos, head = integrate_root(features.root_velocity, features.yaw_rate, features.fps, start_position, start_yaw)
    pos[:, 1] = features.root_height
    rot = features.rotations.astype(np.float64).copy()
    rot[:, 0] = quat.multiply(quat.from_yaw(head), rot[:, 0])
    return Motion(template.skeleton, features.fps, pos.astype(np.float32), rot.astype(np.float32), name=template.name)


def grain_starts(num_frames: int, length: int, hop: int) -> np.ndarray:
    """Start frames of every complete grain: ``0, hop, 2 hop, ...`` while ``start + length <= num_frames``."""
    if length < 1 or hop < 1:
        raise ValueError(f"grain length and hop must be >= 1, got {length} and {hop}")
    if num_frames < length:
        return np.zeros(0, dtype=np.int64)
    return np.arange(0, num_frames - length + 1, hop, dtype=np.int64)


def cut_grains(features: Features, length: int, hop: int, starts: np.ndarray | None = None) -> Grains:
    """All grains of ``length`` frames, ``hop`` apart (or at the given ``starts``), as views copied once."""
    if starts is None:
        starts = grain_starts(features.num_frames, length, hop)
    idx = np.asarray(starts, dtype=np.int64)[:, None] + np.arange(length)
    return Grains(
        rotations=canonical_hemisphere(features.rotations[idx]),
        root_height=features.root_height[idx],
        root_velocity=features.root_velocity[idx],
        yaw_rate=features.yaw_rate[idx],
        starts=np.asarray(starts, dtype=np.int64),
        fps=features.fps,
    )


def canonical_hemisphere(rotations: np.ndarray) -> np.ndarray:
    """Sign-normalize grain quaternions ``(N, L, J, 4)`` for learning.

    Within each grain the sequence is made continuous along time; then each (grain, joint)
    sequence is flipped as a whole if its mean ``w`` is negative. Rotations are unchanged.
    """
    q = quat.make_continuous(rotations, axis=1)
    flip = np.where(q[..., 0].mean(axis=1, keepdims=True) < 0, -1, 1).astype(q.dtype)
    return q * flip[..., None]


def prepare_take(motion: Motion, fps: float, trim_start: int = DEFAULT_TRIM_START) -> Motion:
    """Trim a recording's blend-in (``trim_start`` source frames) and resample it to ``fps``."""
    m = motion.slice(min(trim_start, max(motion.num_frames - 1, 0)))
    return resample(m, fps)
