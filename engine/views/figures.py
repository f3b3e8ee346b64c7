"""Where the stick figures are: the dancers of a skeleton, their points and bones projected to
the screen, and the camera that follows them.

World conventions: Y is up and the floor is ``y = 0`` (BVH files, the CMU takes). The view
is orthographic, looking at the dancers from ``azimuth`` degrees around Y (0 = from +Z, the
front of a dancer facing +Z) and ``elevation`` degrees above the floor.

A skeleton may hold several dancers (a rendered gdance BVH: a static shared root with one
subtree per dancer); :func:`find_dancers` splits it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from corpus.fk import end_site_positions, forward_kinematics
from corpus.motion import Motion, Skeleton

__all__ = ["BACKGROUND", "DANCER_COLORS", "dancer_color", "DEFAULT_AZIMUTH", "DEFAULT_ELEVATION", "DEFAULT_SIZE", "DIVIDER_COLOR", "DPI", "Dancer", "FORMATS", "GRID_COLOR", "HEAD_RADIUS", "SHADOW_COLOR", "TEXT_COLOR", "bone_segments", "figure_points", "find_dancers", "frame_camera", "nice_step", "polylines", "project", "screen_axes", "stick_figure"]


#: One colour per dancer, in order: blue, red, green, orange, purple, teal (a duet's two come
#: first), then fourteen more for ensembles, chosen so that any two of the twenty differ by
#: at least 21 in CIELAB (delta E 1976); the twenty-first dancer takes the first colour again.
DANCER_COLORS = ("#1f5fa8", "#d1344b", "#23935a", "#e07b12", "#7a4cb3", "#138d9c",
                 "#8c564b", "#e377c2", "#9a9a1a", "#0b2f6b", "#7d1128", "#5fb4e8", "#e8b400",
                 "#6cc24a", "#c77dff", "#ff7f66", "#0f5c3a", "#4d4d4d", "#3b3bd6", "#2bc4b4")
BACKGROUND = "#ffffff"
GRID_COLOR = "#dedede"
SHADOW_COLOR = "#d2d2d2"
DIVIDER_COLOR = "#ececec"
TEXT_COLOR = "#333333"
DEFAULT_AZIMUTH = 20.0
DEFAULT_ELEVATION = {"video": 20.0, "sheet": 0.0}
HEAD_RADIUS = 0.06  # head circle radius, in body heights
DEFAULT_SIZE = {"mp4": (960, 540), "gif": (640, 360), "png": (1600, None)}
FORMATS = {".mp4": "mp4", ".gif": "gif", ".png": "png"}
DPI = 100


def dancer_color(k: int) -> str:
    """The colour of the ``k``-th dancer (0-based) of a file: ``DANCER_COLORS`` in order."""
    return DANCER_COLORS[k % len(DANCER_COLORS)]


@dataclass(frozen=True)
class Dancer:
    """One dancer of a skeleton: ``joints`` are the indices of its subtree (root first)."""

    name: str
    joints: np.ndarray


def find_dancers(skeleton: Skeleton, default_name: str = "") -> list[Dancer]:
    """The dancers of a skeleton, in joint order.

    A dancer is the subtree rooted at a joint with position channels that has no ancestor
    with position channels (the root itself if it has them, so an ordinary take is one
    dancer, and files whose inner joints also carry positions stay one dancer). A skeleton
    without any position channels is one dancer rooted at joint 0. Joints outside every
    dancer subtree (a rendered file's static shared root) belong to none and are not drawn.

    A dancer's name is the prefix before ``:`` of its root joint's name (``"lead:hip"`` ->
    ``"lead"``); without a prefix it is ``default_name`` for a single dancer, else the root
    joint's name.

    TODO(lead): unify with the reader in engine/output.py once it exists.
    """
    parents = skeleton.parents
    n = skeleton.num_joints
    owner = np.full(n, -1, dtype=np.int64)  # dancer root index of each joint, -1 for none
    roots: list[int] = []
    for j in range(n):  # parents[j] < j, so one pass in order sees every parent first
        p = parents[j]
        if p >= 0 and owner[p] >= 0:
            owner[j] = owner[p]
        elif skeleton.has_position_channels(j):
            owner[j] = j
            roots.append(j)
    if not roots:
        owner[:] = 0
        roots = [0]
    dancers = []
    for r in roots:
        joint_name = skeleton.names[r]
        if ":" in joint_name:
            name = joint_name.split(":", 1)[0]
        elif len(roots) == 1 and default_name:
            name = default_name
        else:
            name = joint_name
        dancers.append(Dancer(name, np.nonzero(owner == r)[0]))
    return dancers


def screen_axes(azimuth: float, elevation: float) -> np.ndarray:
    """``(3, 3)`` rows: screen right, screen up and towards-the-camera, in world coordinates.

    Angles in degrees; ``azimuth`` turns the camera about world Y (0 looks from +Z towards
    -Z), ``elevation`` raises it above the floor.
    """
    a, e = math.radians(azimuth), math.radians(elevation)
    right = (math.cos(a), 0.0, -math.sin(a))
    up = (-math.sin(a) * math.sin(e), math.cos(e), -math.cos(a) * math.sin(e))
    toward = (math.sin(a) * math.cos(e), math.sin(e), math.cos(a) * math.cos(e))
    return np.array([right, up, toward])


def project(points: np.ndarray, azimuth: float, elevation: float) -> np.ndarray:
    """Orthographic screen coordinates ``(..., 2)`` (world units, x right, y up) of world
    points ``(..., 3)``."""
    return points @ screen_axes(azimuth, elevation)[:2].T.astype(points.dtype)


def figure_points(motion: Motion) -> np.ndarray:
    """``(F, J + E, 3)`` world positions of every joint followed by every end site."""
    t = motion.translations if motion.translations is not None else motion.skeleton.offsets
    pos, g = forward_kinematics(motion.skeleton.parents, motion.rotations, t, motion.root_positions)
    return np.concatenate([pos, end_site_positions(motion.skeleton, pos, g)], axis=1)


def bone_segments(skeleton: Skeleton, dancer: Dancer) -> np.ndarray:
    """``(B, 2)`` indices into :func:`figure_points`' point axis: one row (parent, child)
    per bone of ``dancer``, end sites included."""
    joints = set(dancer.joints.tolist())
    bones = [(int(skeleton.parents[j]), j) for j in dancer.joints[1:] if skeleton.parents[j] in joints]
    n = skeleton.num_joints
    bones += [(e.parent, n + k) for k, e in enumerate(skeleton.end_sites) if e.parent in joints]
    return np.array(bones, dtype=np.int64).reshape(-1, 2)


@dataclass(frozen=True)
class StickFigure:
    """How one dancer is drawn: point-index pairs of ``bones`` (full width) and ``fine``
    bones (fingers, thin), and ``head``: the points whose mean is the centre of the head
    circle (empty for no circle). Indices are into :func:`figure_points`' point axis."""

    bones: np.ndarray
    fine: np.ndarray
    head: np.ndarray


def stick_figure(skeleton: Skeleton, dancer: Dancer) -> StickFigure:
    """Split a dancer's bones for drawing.

    Bones below a joint with four or more children (a hand with its fingers) are fine.
    A joint named ``head`` (any case, any ``x:`` prefix) becomes a circle around its own
    subtree (eyes, end sites), whose bones are not drawn.
    """
    pairs = bone_segments(skeleton, dancer)
    n = skeleton.num_joints
    # Parent joint of every point (end sites included), to walk up from a bone's child.
    point_parent = np.concatenate([skeleton.parents, [e.parent for e in skeleton.end_sites]]).astype(np.int64)
    kids = np.bincount(skeleton.parents[1:], minlength=n)

    def below(flag_joint: np.ndarray) -> np.ndarray:
        """Per point: is any strict ancestor joint flagged?"""
        out = np.zeros(point_parent.size, dtype=bool)
        for j in range(point_parent.size):  # parents come first for joints; end sites last
            p = point_parent[j]
            out[j] = p >= 0 and (flag_joint[p] or out[p])
        return out

    heads = [j for j in dancer.joints if skeleton.names[j].rsplit(":", 1)[-1].lower() == "head"]
    head = np.zeros(0, dtype=np.int64)
    hidden = np.zeros(len(pairs), dtype=bool)
    if heads:
        flag = np.zeros(n, dtype=bool)
        flag[heads[0]] = True
        in_head = below(flag)
        sub = np.nonzero(in_head)[0]
        if sub.size:
            head = np.concatenate([[heads[0]], sub])
            hidden = in_head[pairs[:, 1]]
    fine = below(kids >= 4)[pairs[:, 1]] & ~hidden
    return StickFigure(pairs[~hidden & ~fine], pairs[fine], head)


def polylines(xy: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``(F, 3B, 2)``: the ``B`` segments of ``pairs`` in ``xy`` ``(F, P, 2)``, each followed
    by a NaN row, so one Line2D draws them all as separate strokes."""
    seg = xy[:, pairs]  # (F, B, 2, 2)
    nan = np.full(seg.shape[:2] + (1, 2), np.nan, dtype=seg.dtype)
    return np.ascontiguousarray(np.concatenate([seg, nan], axis=2).reshape(xy.shape[0], -1, 2))


def nice_step(x: float) -> float:
    """The 1-2-5 series value nearest ``x`` from below (grid spacing)."""
    e = 10.0 ** math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * e <= x:
            return m * e
    return e  # pragma: no cover


def _smooth(x: np.ndarray, radius: int) -> np.ndarray:
    """Gaussian smoothing along axis 0 with a kernel truncated at ``radius`` frames
    (sigma = radius / 3), edges padded with the end values."""
    if radius < 1 or x.shape[0] < 2:
        return x.copy()
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / (radius / 3.0)) ** 2)
    k /= k.sum()
    pad = np.pad(x, [(radius, radius)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    # Sum of shifted copies: (2r + 1) vectorized adds, no per-frame loop.
    out = np.zeros_like(x, dtype=np.float64)
    for i, w in enumerate(k):
        out += w * pad[i: i + x.shape[0]]
    return out


def frame_camera(
    xy: np.ndarray,
    aspect: float,
    fps: float,
    min_half_height: float,
    pan_s: float = 0.75,
    zoom_s: float = 1.5,
) -> tuple[np.ndarray, np.ndarray]:
    """A smoothed camera that keeps every point in view.

    Parameters
    ----------
    xy : ``(F, N, 2)`` screen positions (world units) of every point to keep in view.
    aspect : width / height of the window the points must stay in.
    fps : frames per second of ``xy``.
    min_half_height : the window is never less than ``2 * min_half_height`` tall (world
        units), so a still dancer is not blown up.
    pan_s, zoom_s : smoothing time of the window's centre and size, seconds (Gaussian
        kernels truncated at these half-widths).

    Returns
    -------
    center : ``(F, 2)`` window centre.
    half_height : ``(F,)`` half of the window height; half the width is ``aspect`` times it.

    Guarantee: every point of frame ``f`` lies inside window ``f``. The size is the
    Gaussian smoothing of a running maximum over the kernel's own support, which can never
    fall below the size frame ``f`` needs.
    """
    lo, hi = xy.min(axis=1).astype(np.float64), xy.max(axis=1).astype(np.float64)
    center = _smooth((lo + hi) / 2, int(round(pan_s * fps)))
    need = np.maximum(np.abs(hi - center), np.abs(lo - center))  # (F, 2) half extents
    need = np.maximum(need[:, 0] / aspect, need[:, 1])
    need = np.maximum(need, min_half_height)
    r = int(round(zoom_s * fps))
    if r >= 1 and need.shape[0] > 1:
        from scipy.ndimage import maximum_filter1d

        need = _smooth(maximum_filter1d(need, size=2 * r + 1, mode="nearest"), r)
    return center, need
