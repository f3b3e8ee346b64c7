"""Changing a motion's frame rate and trimming it."""

from __future__ import annotations

import numpy as np

from . import quat
from .motion import Motion

__all__ = ["resample", "trim", "resample_times", "resample_frames"]


def resample_frames(num_frames: int, src_fps: float, dst_fps: float) -> int:
    """How many frames :func:`resample_times` (and :func:`resample`) makes, without making them."""
    if num_frames == 0:
        return 0
    return int(np.floor((num_frames - 1) * dst_fps / src_fps + 1e-9)) + 1


def resample_times(num_frames: int, src_fps: float, dst_fps: float) -> np.ndarray:
    """Fractional source frame indices ``(N,)`` of the frames of a ``dst_fps`` resampling.

    ``N = floor((num_frames - 1) * dst_fps / src_fps) + 1``: the new frames cover the same
    time span and never extrapolate past the last source frame.
    """
    return np.arange(resample_frames(num_frames, src_fps, dst_fps)) * (src_fps / dst_fps)


def _sample(motion: Motion, s: np.ndarray) -> Motion:
    f = motion.num_frames
    i0 = np.clip(np.floor(s).astype(np.int64), 0, max(f - 2, 0))
    i1 = np.minimum(i0 + 1, f - 1)
    frac = (s - i0).astype(np.float32)
    rot = quat.slerp(motion.rotations[i0], motion.rotations[i1], frac[:, None])
    lerp = lambda a: a[i0] + (a[i1] - a[i0]) * frac.reshape((-1,) + (1,) * (a.ndim - 1))
    return motion.copy(
        rotations=rot.astype(np.float32),
        root_positions=lerp(motion.root_positions),
        translations=None if motion.translations is None else lerp(motion.translations),
    )


def resample(motion: Motion, fps: float) -> Motion:
    """``motion`` at a new frame rate: SLERP for rotations, linear for positions.

    Returns a Motion with ``fps`` and ``floor((F - 1) * fps / motion.fps) + 1`` frames.
    Same rate returns a copy.
    """
    if not (fps > 0 and np.isfinite(fps)):
        raise ValueError(f"fps must be positive, got {fps}")
    if abs(fps - motion.fps) < 1e-9 or motion.num_frames < 2:
        out = motion.copy()
        out.fps = float(fps)
        return out
    out = _sample(motion, resample_times(motion.num_frames, motion.fps, fps))
    out.fps = float(fps)
    return out


def trim(motion: Motion, start: int = 0, stop: int | None = None) -> Motion:
    """Frames ``start:stop`` of ``motion`` (e.g. to drop a recording's T-pose blend-in)."""
    if start < 0 or start > motion.num_frames:
        raise ValueError(f"trim start {start} is outside 0..{motion.num_frames}")
    return motion.slice(start, stop)
