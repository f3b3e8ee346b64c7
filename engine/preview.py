"""Stick-figure previews of a motion: MP4 and GIF videos, PNG contact sheets.

Everything heavy is done once, vectorized, before the first frame is drawn: forward
kinematics of every frame, the orthographic projection of every point to the screen plane,
the bone segments and their floor shadows, and the camera path. The matplotlib figure is
built once; each video frame only moves the line data and the axes limits, draws with Agg and
hands the RGBA buffer to ffmpeg (MP4) or Pillow (GIF).

World conventions: Y is up and the floor is ``y = 0`` (BVH files, the CMU takes). The view
is orthographic, looking at the dancers from ``azimuth`` degrees around Y (0 = from +Z, the
front of a dancer facing +Z) and ``elevation`` degrees above the floor.

A skeleton may hold several dancers (a rendered gdance BVH: a static shared root with one
subtree per dancer); :func:`find_dancers` splits it.
"""

from __future__ import annotations

import math
import os
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from corpus.errors import GdanceError
from corpus.fk import end_site_positions, figure_height, forward_kinematics
from corpus.motion import Motion, Skeleton

__all__ = [
    "DANCER_COLORS",
    "Dancer",
    "PreviewResult",
    "bone_segments",
    "figure_points",
    "find_dancers",
    "frame_camera",
    "output_format",
    "preview",
    "project",
    "render_contact_sheet",
    "render_video",
    "screen_axes",
]

#: One colour per dancer, in order (repeats after six): blue, red, green, orange, purple, teal.
DANCER_COLORS = ("#1f5fa8", "#d1344b", "#23935a", "#e07b12", "#7a4cb3", "#138d9c")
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
_DPI = 100


# --- dancers ------------------------------------------------------------------------------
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


# --- geometry -----------------------------------------------------------------------------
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
class _Drawing:
    """How one dancer is drawn: point-index pairs of ``bones`` (full width) and ``fine``
    bones (fingers, thin), and ``head``: the points whose mean is the centre of the head
    circle (empty for no circle). Indices are into :func:`figure_points`' point axis."""

    bones: np.ndarray
    fine: np.ndarray
    head: np.ndarray


def _drawing(skeleton: Skeleton, dancer: Dancer) -> _Drawing:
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
    return _Drawing(pairs[~hidden & ~fine], pairs[fine], head)


def _polylines(xy: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``(F, 3B, 2)``: the ``B`` segments of ``pairs`` in ``xy`` ``(F, P, 2)``, each followed
    by a NaN row, so one Line2D draws them all as separate strokes."""
    seg = xy[:, pairs]  # (F, B, 2, 2)
    nan = np.full(seg.shape[:2] + (1, 2), np.nan, dtype=seg.dtype)
    return np.ascontiguousarray(np.concatenate([seg, nan], axis=2).reshape(xy.shape[0], -1, 2))


def _nice_step(x: float) -> float:
    """The 1-2-5 series value nearest ``x`` from below (grid spacing)."""
    e = 10.0 ** math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * e <= x:
            return m * e
    return e  # pragma: no cover


# --- camera -------------------------------------------------------------------------------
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


# --- options ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PreviewResult:
    """What a preview wrote: ``frames`` images (video) or poses (contact sheet)."""

    path: Path
    format: str
    width: int
    height: int
    frames: int
    fps: float | None


def output_format(path: str | os.PathLike) -> str:
    """``"mp4"``, ``"gif"`` or ``"png"`` from the output file's extension, else GdanceError."""
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise GdanceError("output must end in .mp4, .gif or .png (found "
                          f"'{Path(path).suffix or 'no extension'}')", str(path))
    return fmt


def _frame_range(motion: Motion, start: float | None, end: float | None) -> tuple[int, int]:
    """Source frames ``[i0, i1)`` covering ``start..end`` seconds (both ends included)."""
    f, fps = motion.num_frames, motion.fps
    if f == 0:
        raise GdanceError("the motion has no frames", motion.name or None)
    last = (f - 1) / fps
    s = 0.0 if start is None else float(start)
    e = last if end is None else float(end)
    if not (math.isfinite(s) and math.isfinite(e)):
        raise GdanceError("--start and --end must be finite numbers of seconds")
    if s < 0 or s > last:
        raise GdanceError(f"--start {s:g} s is outside the motion (0 to {last:.3f} s)")
    if e < s:
        raise GdanceError(f"--end {e:g} s is before --start {s:g} s")
    if e > last + 0.5 / fps:
        raise GdanceError(f"--end {e:g} s is past the end of the motion ({last:.3f} s)")
    i0 = int(math.ceil(s * fps - 1e-6))
    i1 = min(int(math.floor(e * fps + 1e-6)) + 1, f)
    return i0, max(i1, i0 + 1)


def _size(fmt: str, width: int | None, height: int | None) -> tuple[int, int | None]:
    dw, dh = DEFAULT_SIZE[fmt]
    w = dw if width is None else int(width)
    h = dh if height is None else int(height)
    if fmt != "png" and width is not None and height is None:
        h = int(round(w * dh / dw))
    if fmt != "png" and height is not None and width is None:
        w = int(round(h * dw / dh))
    for v, flag in ((w, "--width"), (h, "--height")):
        if v is not None and not 64 <= v <= 8192:
            raise GdanceError(f"{flag} must be between 64 and 8192 pixels, got {v}")
    if fmt == "mp4":  # H.264 in yuv420p needs even sizes
        w, h = w - w % 2, h - h % 2
    return w, h


# --- drawing helpers ----------------------------------------------------------------------
def _new_figure(width: int, height: int):
    # A bare Figure on an Agg canvas: no pyplot, no global backend state, no GUI.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI, facecolor=BACKGROUND)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_facecolor(BACKGROUND)
    return fig, canvas, ax


def _rgba(canvas, width: int, height: int) -> np.ndarray:
    buf = np.asarray(canvas.buffer_rgba())
    if buf.shape[:2] != (height, width):  # pragma: no cover - matplotlib rounding guard
        raise RuntimeError(f"canvas is {buf.shape[1]}x{buf.shape[0]}, expected {width}x{height}")
    return buf


def _pixels():
    from matplotlib.transforms import IdentityTransform

    return IdentityTransform()


def _legend(fig, canvas, dancers: list[Dancer], x_px: float, y_px: float, size: float, title: str = "") -> list:
    """Title then the dancers' names in their colours, in a row from pixel (x, y) (top-left
    of the first item); returns the Text artists."""
    renderer = canvas.get_renderer()
    x = x_px
    items = ([(title, TEXT_COLOR, "normal")] if title else []) + [
        ("\u25cf " + d.name, DANCER_COLORS[k % len(DANCER_COLORS)], "bold") for k, d in enumerate(dancers)]
    out = []
    for text, color, weight in items:
        t = fig.text(x, y_px, text, transform=_pixels(), color=color, fontsize=size, fontweight=weight,
                     va="top", ha="left", zorder=10)
        x += t.get_window_extent(renderer).width + 1.2 * size * _DPI / 72
        out.append(t)
    return out


def _ink_top(rgba: np.ndarray) -> int:
    """First row of ``rgba`` that is not all background (0 if none)."""
    bg = np.array([int(BACKGROUND[i: i + 2], 16) for i in (1, 3, 5)], dtype=np.int16)
    rows = np.nonzero((np.abs(rgba[..., :3].astype(np.int16) - bg).max(axis=-1) > 40).any(axis=1))[0]
    return int(rows[0]) if rows.size else 0


class _Stamp:
    """Writes fixed-width text into frames by pasting pre-rendered glyph cells.

    Drawing text is the slowest thing Agg does here (about 3 ms for a short line), and the
    clock changes every frame; its characters come from a small set, so each is drawn
    once in a monospace font and frames get numpy copies of the cells.
    """

    def __init__(self, chars: str, size: float, color: str):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.chars = chars
        probe_fig = Figure(figsize=(4, 1), dpi=_DPI)
        probe = probe_fig.text(0, 0, "0" * 20, fontsize=size, family="DejaVu Sans Mono")
        advance = probe.get_window_extent(FigureCanvasAgg(probe_fig).get_renderer()).width / 20
        self.cell = cell = max(1, int(round(advance)))
        line = int(math.ceil(2.2 * size * _DPI / 72))
        w, h = 2 * cell * (len(chars) + 1), line
        fig = Figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI, facecolor=BACKGROUND)
        canvas = FigureCanvasAgg(fig)
        base = int(round(0.3 * line))  # baseline, pixels from the bottom
        for k, c in enumerate(chars):
            fig.text(2 * cell * k + 2, base, c, transform=_pixels(), fontsize=size, family="DejaVu Sans Mono",
                     color=color, va="baseline", ha="left")
        canvas.draw()
        buf = _rgba(canvas, w, h)
        self.tiles = np.stack([buf[:, 2 * cell * k + 1: 2 * cell * k + 1 + cell] for k in range(len(chars))])
        self.index = {c: k for k, c in enumerate(chars)}
        self.height = h
        self.ink_top = _ink_top(buf)

    def render(self, text: str) -> np.ndarray:
        """``(height, cell * len(text), 4)`` RGBA image of ``text``."""
        k = np.array([self.index[c] for c in text])
        return self.tiles[k].transpose(1, 0, 2, 3).reshape(self.height, -1, 4)


def _figure_scale(skeleton: Skeleton, pts: np.ndarray) -> float:
    """Body height in file units (rest pose; the motion's vertical span if that is 0)."""
    h = figure_height(skeleton)
    return h if h > 0 else (float(np.ptp(pts[..., 1])) or 1.0)


@dataclass
class _DancerTrack:
    """One dancer's strokes over time: ``(F, 3B, 2)`` NaN-separated polylines (see
    :func:`_polylines`) for bones, fine bones and the floor shadow, and ``(F, K, 2)`` head
    centres (``None`` without a head circle; ``K`` is 1 in a video, the poses in a sheet)."""

    bones: np.ndarray
    fine: np.ndarray
    shadow: np.ndarray
    head: np.ndarray | None


def _tracks(motion: Motion, azimuth: float, elevation: float
            ) -> tuple[list[Dancer], list[_DancerTrack], np.ndarray, float]:
    """Dancers, their strokes, ``(F, N, 2)`` every drawn point (to keep in view; head
    circles as two opposite corners of their bounding box) and the body height."""
    skel = motion.skeleton
    dancers = find_dancers(skel, motion.name)
    pts = figure_points(motion)  # (F, P, 3)
    axes = screen_axes(azimuth, elevation)[:2].T.astype(pts.dtype)
    xy = pts @ axes
    floor = pts.copy()
    floor[..., 1] = 0.0
    fxy = floor @ axes
    fig_h = _figure_scale(skel, pts)
    head_r = HEAD_RADIUS * fig_h
    tracks, keep = [], []
    for d in dancers:
        dr = _drawing(skel, d)
        head = xy[:, dr.head].mean(axis=1, keepdims=True) if dr.head.size else None
        allb = np.concatenate([dr.bones, dr.fine])
        tracks.append(_DancerTrack(_polylines(xy, dr.bones), _polylines(xy, dr.fine), _polylines(fxy, allb), head))
        used = np.unique(allb)
        keep += [xy[:, used], fxy[:, used]]
        if head is not None:
            keep.append(head + head_r * np.array([[1, 1], [-1, -1]], dtype=xy.dtype))
    keep_xy = np.concatenate(keep, axis=1) if keep and sum(k.shape[1] for k in keep) else xy
    return dancers, tracks, keep_xy, fig_h


def _floor_grid(xlim: np.ndarray, ylim: np.ndarray, azimuth: float, elevation: float, fig_h: float) -> np.ndarray:
    """``(3G, 2)`` NaN-separated screen polyline of a floor grid (lines ``y = 0`` every
    nice step near 0.7 body heights) covering every window the camera shows."""
    ax2 = screen_axes(azimuth, elevation)[:2][:, [0, 2]]  # floor (x, z) -> screen, (2, 2)
    x_lo, x_hi, y_lo, y_hi = xlim[:, 0].min(), xlim[:, 1].max(), ylim[:, 0].min(), ylim[:, 1].max()
    corners = np.array([[x_lo, y_lo], [x_hi, y_lo], [x_lo, y_hi], [x_hi, y_hi]])
    step = _nice_step(0.7 * fig_h)
    if abs(np.linalg.det(ax2)) < 0.03:  # floor seen edge-on: one floor line
        seg = np.array([[[x_lo, 0.0], [x_hi, 0.0]]])
    else:
        xz = corners @ np.linalg.inv(ax2).T  # floor points under the image corners
        lo = np.floor(xz.min(axis=0) / step) * step
        hi = np.ceil(xz.max(axis=0) / step) * step
        n = np.round((hi - lo) / step).astype(int) + 1
        if n.max() > 400:  # a grazing view: coarsen rather than draw thousands of lines
            step *= math.ceil(n.max() / 400)
            n = np.round((hi - lo) / step).astype(int) + 1
        xs = lo[0] + step * np.arange(n[0])
        zs = lo[1] + step * np.arange(n[1])
        seg_x = np.stack([np.stack([xs, np.full_like(xs, lo[1])], 1), np.stack([xs, np.full_like(xs, hi[1])], 1)], 1)
        seg_z = np.stack([np.stack([np.full_like(zs, lo[0]), zs], 1), np.stack([np.full_like(zs, hi[0]), zs], 1)], 1)
        seg = np.concatenate([seg_x, seg_z]) @ ax2.T
    return _polylines(seg.reshape(1, -1, 2), np.arange(2 * len(seg)).reshape(-1, 2))[0]


def _stroke_artists(ax, tracks: list[_DancerTrack], f: int, lw: float) -> list[tuple]:
    """Line2D artists of every dancer at frame ``f``: (shadow, bones, fine, head) each."""
    from matplotlib.lines import Line2D

    out = []
    for k, t in enumerate(tracks):
        color = DANCER_COLORS[k % len(DANCER_COLORS)]
        style = dict(solid_capstyle="round", solid_joinstyle="round")
        sh = Line2D(t.shadow[f, :, 0], t.shadow[f, :, 1], color=SHADOW_COLOR, lw=lw, zorder=2, **style)
        bo = Line2D(t.bones[f, :, 0], t.bones[f, :, 1], color=color, lw=lw, zorder=4 + 2 * k, **style)
        fi = Line2D(t.fine[f, :, 0], t.fine[f, :, 1], color=color, lw=0.45 * lw, zorder=4 + 2 * k, **style)
        he = None
        if t.head is not None:
            he = Line2D(t.head[f, :, 0], t.head[f, :, 1], ls="none", marker="o", markersize=1,
                        markerfacecolor=BACKGROUND, markeredgecolor=color, markeredgewidth=lw, zorder=5 + 2 * k)
        for a in (sh, bo, fi, he):
            if a is not None:
                ax.add_line(a)
        out.append((sh, bo, fi, he))
    return out


# --- video --------------------------------------------------------------------------------
def _clock_text(t: float, frame: int, digits: int) -> str:
    return f"{t:7.2f} s   frame {frame:>{digits}d}"


def _gif_delay_cs(fps: float) -> int:
    """GIF frame delay in centiseconds for ``fps`` (at least 2: browsers slow shorter ones)."""
    return max(2, int(round(100.0 / fps)))


def render_video(
    motion: Motion,
    path: str | os.PathLike,
    *,
    fps: float | None = None,
    start: float | None = None,
    end: float | None = None,
    width: int | None = None,
    height: int | None = None,
    azimuth: float = DEFAULT_AZIMUTH,
    elevation: float | None = None,
    progress: bool = True,
) -> PreviewResult:
    """Render ``motion`` as an MP4 (H.264 through ffmpeg) or GIF (Pillow) video.

    Parameters
    ----------
    motion : the motion, one or several dancers (see :func:`find_dancers`).
    path : output file, ``.mp4`` or ``.gif``; written atomically.
    fps : output frame rate; default the motion's. GIF delays are whole centiseconds of at
        least 2, so a GIF plays at ``100 / round(100 / fps)`` fps, at most 50 (60 -> 50).
    start, end : seconds of the motion to render, both included; default all of it.
    width, height : pixels; default 960x540 (MP4) or 640x360 (GIF). Given one, the other
        keeps 16:9. MP4 sizes are rounded down to even numbers.
    azimuth, elevation : view direction in degrees (default 20 and 20).
    progress : show a tqdm progress bar on stderr.
    """
    fmt = output_format(path)
    if fmt == "png":
        raise GdanceError("a .png output is a contact sheet: use render_contact_sheet", str(path))
    w, h = _size(fmt, width, height)
    elevation = DEFAULT_ELEVATION["video"] if elevation is None else float(elevation)
    _check_angles(azimuth, elevation)
    i0, i1 = _frame_range(motion, start, end)
    out_fps = motion.fps if fps is None else float(fps)
    if not (math.isfinite(out_fps) and out_fps > 0):
        raise GdanceError(f"--fps must be a positive number, got {out_fps:g}")
    if fmt == "gif":
        out_fps = 100.0 / _gif_delay_cs(out_fps)
    clip = motion.slice(i0, i1)
    if abs(out_fps - motion.fps) > 1e-9:
        from corpus.resample import resample

        clip = resample(clip, out_fps)
    n = clip.num_frames
    times = i0 / motion.fps + np.arange(n) / out_fps

    # Layout (pixels): a label band on top, the stage below it; the dancers stay inside the
    # stage less a margin that covers line width and head outline.
    px = h / 540.0
    band = int(round(max(22, 34 * px)))
    stage_h = h - band
    ml = mr = max(10.0, 20 * px)
    mb = mt = max(8.0, 14 * px)
    dancers, tracks, keep_xy, fig_h = _tracks(clip, azimuth, elevation)
    head_r = HEAD_RADIUS * fig_h
    safe_w, safe_h = w - ml - mr, stage_h - mb - mt
    center, half = frame_camera(keep_xy, safe_w / safe_h, out_fps, min_half_height=0.75 * fig_h)
    upp = 2 * half / safe_h  # world units per pixel, (F,)
    x0 = center[:, 0] - (safe_w / 2 + ml) * upp
    y0 = center[:, 1] - (safe_h / 2 + mb) * upp
    xlim = np.stack([x0, x0 + w * upp], axis=1)
    ylim = np.stack([y0, y0 + stage_h * upp], axis=1)

    fig, canvas, ax = _new_figure(w, h)
    ax.set_position((0, 0, 1, stage_h / h))
    lw = max(1.4, 2.6 * px)
    grid = _floor_grid(xlim, ylim, azimuth, elevation, fig_h)
    ax.plot(grid[:, 0], grid[:, 1], color=GRID_COLOR, lw=max(0.6, 0.9 * px), zorder=1)
    artists = _stroke_artists(ax, tracks, 0, lw)
    font = max(7.0, 11.0 * px)
    # The static labels are drawn once; their pixels are pasted into every frame, because
    # drawing text is the slowest thing Agg does here.
    labels = _legend(fig, canvas, dancers, ml * 0.6, h - 0.22 * band, font,
                     title=motion.name if len(dancers) > 1 and motion.name else "")
    ax.set_xlim(xlim[0])
    ax.set_ylim(ylim[0])
    canvas.draw()
    label_px = min(int(math.ceil(max(t.get_window_extent().x1 for t in labels))) + 2 if labels else 0, w)
    label_band = _rgba(canvas, w, h)[:band].copy()
    for t in labels:
        t.remove()
    src_frames = np.rint(times * motion.fps).astype(np.int64)
    digits = len(str(motion.num_frames - 1))
    clock = _Stamp("0123456789.-: sframe", font, TEXT_COLOR)
    clock_len = len(_clock_text(times[-1], src_frames[-1], digits))
    cx1 = int(round(w - mr * 0.6))
    cx0 = max(0, cx1 - clock.cell * clock_len)
    label_px = max(0, min(label_px, cx0 - 4))  # on a narrow frame the clock wins over the legend
    # Line the clock's ink up with the legend's.
    shift = (_ink_top(label_band) if labels else int(0.22 * band)) - clock.ink_top
    cy0, skip = max(0, shift), max(0, -shift)  # frame rows from cy0 take stamp rows from skip
    cy1 = min(band, cy0 + clock.height - skip)

    def draw(f: int) -> np.ndarray:
        units_px = stage_h / (ylim[f, 1] - ylim[f, 0])
        for t, (sh, bo, fi, he) in zip(tracks, artists):
            sh.set_data(t.shadow[f, :, 0], t.shadow[f, :, 1])
            bo.set_data(t.bones[f, :, 0], t.bones[f, :, 1])
            fi.set_data(t.fine[f, :, 0], t.fine[f, :, 1])
            if he is not None:
                he.set_data(t.head[f, :, 0], t.head[f, :, 1])
                he.set_markersize(2 * head_r * units_px * 72 / _DPI)
        ax.set_xlim(xlim[f])
        ax.set_ylim(ylim[f])
        canvas.draw()
        buf = _rgba(canvas, w, h)
        buf[:band, :label_px] = label_band[:, :label_px]
        stamp = clock.render(_clock_text(times[f], src_frames[f], digits).rjust(clock_len))
        buf[cy0:cy1, cx0:cx1] = stamp[skip: skip + cy1 - cy0, stamp.shape[1] - (cx1 - cx0):]
        return buf

    from tqdm import tqdm

    bar = tqdm(total=n, unit="frame", desc=f"preview {Path(path).name}", disable=not progress, leave=False)
    try:
        if fmt == "mp4":
            _write_mp4(path, draw, n, w, h, out_fps, bar)
        else:
            _write_gif(path, draw, n, _gif_delay_cs(out_fps), bar)
    finally:
        bar.close()
    return PreviewResult(Path(path), fmt, w, h, n, out_fps)


def _ffmpeg_exe() -> str:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise GdanceError("MP4 output needs imageio-ffmpeg: pip install 'gdance[preview]'") from None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as e:  # no binary for this platform
        raise GdanceError(f"no ffmpeg binary found: {e}") from None


def _write_mp4(path, draw, n: int, w: int, h: int, fps: float, bar) -> None:
    from corpus.atomic import atomic_path

    exe = _ffmpeg_exe()
    with atomic_path(path, suffix=".mp4") as tmp, tempfile.TemporaryFile() as log:
        # The temporary name ends in ".tmp", so the container is named explicitly (-f mp4).
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgba", "-s", f"{w}x{h}",
               "-r", f"{fps:.6g}", "-i", "-", "-an", "-c:v", "libx264", "-preset", "veryfast", "-crf", "20",
               "-pix_fmt", "yuv420p", "-movflags", "+faststart", "-f", "mp4", str(tmp)]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=log)
        try:
            for f in range(n):
                proc.stdin.write(draw(f).data)  # the RGBA buffer itself, no copy
                bar.update()
            proc.stdin.close()
        except BrokenPipeError:
            pass  # ffmpeg died; its exit status and log tell why
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        rc = proc.wait()
        if rc != 0:
            log.seek(0)
            msg = log.read().decode("utf-8", "replace").strip().splitlines()
            raise GdanceError(f"ffmpeg failed (exit {rc}): {msg[-1] if msg else 'no message'}", str(path))


def _write_gif(path, draw, n: int, delay_cs: int, bar) -> None:
    from PIL import Image

    from corpus.atomic import atomic_path

    frames = []
    palette = None
    for f in range(n):
        im = Image.fromarray(draw(f)[..., :3])
        if palette is None:
            # One palette for the whole clip, from the first frame (it shows every colour the
            # clip uses), so colours do not flicker between frames.
            palette = im.quantize(colors=96, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
            frames.append(palette)
        else:
            frames.append(im.quantize(palette=palette, dither=Image.Dither.NONE))
        bar.update()
    with atomic_path(path, suffix=".gif") as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=delay_cs * 10,
                       loop=0, optimize=False)


# --- contact sheet ------------------------------------------------------------------------
def render_contact_sheet(
    motion: Motion,
    path: str | os.PathLike,
    *,
    every: int | None = None,
    columns: int = 8,
    start: float | None = None,
    end: float | None = None,
    width: int | None = None,
    height: int | None = None,
    azimuth: float = DEFAULT_AZIMUTH,
    elevation: float | None = None,
) -> PreviewResult:
    """A PNG of poses every ``every`` frames, side by side in rows (the paper's Fig. 3, 6).

    Each cell shows every dancer at one moment, centred on the group; cells are as wide as
    the widest moment, so poses never overlap. The time of each pose is written under it.

    Parameters
    ----------
    every : frames between poses (of the motion's frame rate); default so that about 24
        poses cover the range.
    columns : poses per row (default 8; fewer if there are fewer poses).
    start, end : seconds, both included.
    width : image width in pixels (default 1600). height: default what the rows need; if
        given, the poses are scaled to fit it.
    azimuth, elevation : view direction in degrees (default 20 and 0: a level view, where
        the floor is one line under each row).
    """
    fmt = output_format(path)
    if fmt != "png":
        raise GdanceError("a contact sheet is written as .png", str(path))
    w, h = _size(fmt, width, height)
    elevation = DEFAULT_ELEVATION["sheet"] if elevation is None else float(elevation)
    _check_angles(azimuth, elevation)
    i0, i1 = _frame_range(motion, start, end)
    if every is None:
        every = max(1, math.ceil((i1 - i0) / 24))
    if every < 1:
        raise GdanceError(f"--every must be at least 1 frame, got {every}")
    if columns < 1:
        raise GdanceError(f"--columns must be at least 1, got {columns}")
    idx = np.arange(i0, i1, every)
    if idx.size > 1000:
        raise GdanceError(f"{idx.size} poses is too many for one sheet (at most 1000): raise --every")
    sel = Motion(motion.skeleton, motion.fps, motion.root_positions[idx], motion.rotations[idx],
                 None if motion.translations is None else motion.translations[idx], name=motion.name)
    dancers, tracks, keep_xy, fig_h = _tracks(sel, azimuth, elevation)
    lo, hi = keep_xy.min(axis=1), keep_xy.max(axis=1)  # (S, 2) each pose's extent
    cx = (lo[:, 0] + hi[:, 0]) / 2
    pad = 0.12 * fig_h
    cell_w = float((hi[:, 0] - lo[:, 0]).max()) + 2 * pad
    label_h = 0.22 * fig_h
    top, bottom = float(hi[:, 1].max()) + pad, float(lo[:, 1].min()) - pad - label_h
    row_h = top - bottom
    s = idx.size
    cols = min(columns, s)
    rows = math.ceil(s / cols)
    # Layout in world units: cell (r, c) spans x in [c, c + 1] * cell_w and y in
    # [-(r + 1), -r] * row_h; every pose is shifted into its cell.
    margin = 0.15 * fig_h
    title_px = 40.0
    content_w = cols * cell_w + 2 * margin
    content_h = rows * row_h + 2 * margin
    px = (w - 2) / content_w  # pixels per world unit
    if h is None:
        h = int(math.ceil(content_h * px + title_px))
        if h > 20000:
            raise GdanceError(f"the sheet would be {h} pixels tall: raise --every or --columns")
    else:
        px = min(px, (h - title_px) / content_h)
    r_of, c_of = np.divmod(np.arange(s), cols)
    shift = np.stack([c_of * cell_w + cell_w / 2 - cx, -r_of * row_h - top], axis=1)[:, None, :]  # (S, 1, 2)

    def flat(a: np.ndarray) -> np.ndarray:  # (S, n, 2) shifted into cells, as one "frame"
        return (a + shift).reshape(1, -1, 2)

    sheet = [_DancerTrack(flat(t.bones), flat(t.fine), flat(t.shadow),
                          None if t.head is None else flat(t.head)) for t in tracks]

    fig, canvas, ax = _new_figure(w, h)
    # World extent of the whole image, the content centred horizontally under the title band.
    x_span, y_span = w / px, h / px
    x0 = -margin - (x_span - content_w) / 2
    y_top = margin + title_px / px
    ax.set_xlim(x0, x0 + x_span)
    ax.set_ylim(y_top - y_span, y_top)
    scale = min(1.0, max(0.45, px * fig_h / 170.0))
    lw = max(1.0, 2.2 * scale)
    # A faint floor line under each row, at the floor's height under the poses' roots.
    floor_y = float(np.median(tracks[0].shadow[..., 1][np.isfinite(tracks[0].shadow[..., 1])])) if tracks else 0.0
    ys = floor_y - np.arange(rows) * row_h - top
    base = np.stack([np.stack([np.full(rows, -margin / 2), ys], 1),
                     np.stack([np.full(rows, cols * cell_w + margin / 2), ys], 1)], 1)
    ax.plot(*_polylines(base.reshape(1, -1, 2), np.arange(2 * rows).reshape(-1, 2))[0].T, color=GRID_COLOR,
            lw=max(0.8, 1.2 * scale), zorder=1)
    if cols > 1:  # faint dividers, so neighbouring moments of a duet do not read as one
        xs = np.arange(1, cols) * cell_w
        r_top = -np.arange(rows) * row_h - 0.3 * pad
        r_bot = r_top - row_h + 1.0 * label_h + 0.4 * pad
        div = np.stack([np.stack(np.broadcast_arrays(xs[None, :], r_top[:, None]), -1),
                        np.stack(np.broadcast_arrays(xs[None, :], r_bot[:, None]), -1)], axis=2).reshape(-1, 2, 2)
        ax.plot(*_polylines(div.reshape(1, -1, 2), np.arange(2 * len(div)).reshape(-1, 2))[0].T,
                color=DIVIDER_COLOR, lw=max(0.6, 1.0 * scale), zorder=1)
    for _, _, _, he in _stroke_artists(ax, sheet, 0, lw):
        if he is not None:
            he.set_markersize(2 * HEAD_RADIUS * fig_h * px * 72 / _DPI)
    font = max(6.5, min(10.0, 9.0 * scale + 2))
    for k in range(s):
        ax.text(c_of[k] * cell_w + cell_w / 2, -r_of[k] * row_h - row_h + 0.45 * label_h,
                f"{idx[k] / motion.fps:.2f} s", color=TEXT_COLOR, fontsize=font, ha="center", va="center",
                zorder=10)
    title = (f"{motion.name + '   ' if motion.name and len(dancers) > 1 else ''}every {every} frames "
             f"({every / motion.fps:.2f} s), {idx[0] / motion.fps:.2f}-{idx[-1] / motion.fps:.2f} s")
    _legend(fig, canvas, dancers, 12, h - 10, 11.0, title=title)
    canvas.draw()
    rgb = _rgba(canvas, w, h)[..., :3]

    from PIL import Image

    from corpus.atomic import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(rgb).save(tmp, format="PNG")
    return PreviewResult(Path(path), "png", w, h, int(s), None)


# --- entry point --------------------------------------------------------------------------
def _check_angles(azimuth: float, elevation: float) -> None:
    if not math.isfinite(azimuth):
        raise GdanceError(f"--azimuth must be a finite number of degrees, got {azimuth}")
    if not (math.isfinite(elevation) and -90 < elevation < 90):
        raise GdanceError(f"--elevation must be between -90 and 90 degrees, got {elevation}")


def preview(motion: Motion, path: str | os.PathLike, *, every: int | None = None, columns: int = 8,
            progress: bool = True, **view) -> PreviewResult:
    """Render ``motion`` to ``path``: a video for ``.mp4``/``.gif``, a contact sheet for
    ``.png``. ``view`` holds the options both share (``fps`` is for videos only): see
    :func:`render_video` and :func:`render_contact_sheet`."""
    fmt = output_format(path)
    parent = Path(path).parent
    if str(parent) and not parent.is_dir():
        raise GdanceError("the output folder does not exist", str(parent))
    if fmt == "png":
        if view.pop("fps", None) is not None:
            raise GdanceError("--fps applies to videos, not to a .png contact sheet")
        return render_contact_sheet(motion, path, every=every, columns=columns, **view)
    if every is not None:
        raise GdanceError("--every applies to a .png contact sheet, not to a video")
    return render_video(motion, path, progress=progress, **view)
