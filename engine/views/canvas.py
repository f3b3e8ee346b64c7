"""Drawing on a bare matplotlib Agg canvas: figures, legends, floor grids and the strokes of
each dancer's bones, with the options a preview shares (format, size, frame range)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from corpus.errors import GdanceError
from corpus.fk import figure_height
from corpus.motion import Motion, Skeleton
from engine.views.figures import (
    BACKGROUND,
    DEFAULT_SIZE,
    DPI,
    FORMATS,
    HEAD_RADIUS,
    SHADOW_COLOR,
    TEXT_COLOR,
    Dancer,
    dancer_color,
    figure_points,
    find_dancers,
    nice_step,
    polylines,
    screen_axes,
    stick_figure,
)

__all__ = ["check_angles", "DancerTrack", "PreviewResult", "TextStamp", "canvas_rgba", "dancer_tracks", "draw_legend", "floor_grid", "frame_range", "ink_top", "legend_line_height", "legend_lines", "measure_legend", "new_figure", "output_format", "output_size", "stroke_artists"]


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


def frame_range(motion: Motion, start: float | None, end: float | None) -> tuple[int, int]:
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


def output_size(fmt: str, width: int | None, height: int | None) -> tuple[int, int | None]:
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


def new_figure(width: int, height: int):
    # A bare Figure on an Agg canvas: no pyplot, no global backend state, no GUI.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / DPI, height / DPI), dpi=DPI, facecolor=BACKGROUND)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_facecolor(BACKGROUND)
    return fig, canvas, ax


def canvas_rgba(canvas, width: int, height: int) -> np.ndarray:
    buf = np.asarray(canvas.buffer_rgba())
    if buf.shape[:2] != (height, width):  # pragma: no cover - matplotlib rounding guard
        raise RuntimeError(f"canvas is {buf.shape[1]}x{buf.shape[0]}, expected {width}x{height}")
    return buf


def _pixels():
    from matplotlib.transforms import IdentityTransform

    return IdentityTransform()


def legend_line_height(size: float) -> float:
    """Pixels from one legend line's top to the next for a font of ``size`` points."""
    return 1.55 * size * DPI / 72


def draw_legend(fig, canvas, dancers: list[Dancer], x_px: float, y_px: float, size: float, title: str = "",
                right_px: float | None = None, max_lines: int | None = None) -> list:
    """Title then the dancers' names in their colours, in rows from pixel (x, y) (top-left
    of the first item, pixels from the bottom-left corner). A name that does not fit before
    ``right_px`` (default the canvas's width less a small margin) starts a new line under the
    first name, so a large ensemble is named in full over several lines. Only where that
    would take more than ``max_lines`` lines (a tiny frame) does the last name give way to
    ``+ N more``. Returns the Text artists; :func:`legend_lines` counts the lines they take."""
    renderer = canvas.get_renderer()
    gap = 1.2 * size * DPI / 72
    limit = (fig.bbox.width - 0.5 * size * DPI / 72) if right_px is None else float(right_px)
    line_h = legend_line_height(size)
    x, y = x_px, y_px
    indent = x_px
    out = []
    if title:
        t = fig.text(x, y, title, transform=_pixels(), color=TEXT_COLOR, fontsize=size, va="top", ha="left", zorder=10)
        x += t.get_window_extent(renderer).width + gap
        # Later lines line up under the first name, unless the title takes most of the width.
        indent = x if x - x_px < 0.4 * (limit - x_px) else x_px
        out.append(t)
    lines = 1
    for k, d in enumerate(dancers):
        t = fig.text(x, y, "\u25cf " + d.name, transform=_pixels(), color=dancer_color(k), fontsize=size,
                     fontweight="bold", va="top", ha="left", zorder=10)
        width = t.get_window_extent(renderer).width
        if x + width > limit and x > indent:  # the next line (a name wider than a line stays on its own)
            if max_lines is not None and lines >= max_lines:
                t.remove()
                last = out.pop() if len(out) > (1 if title else 0) else None
                if last is not None:
                    last.remove()
                more = len(dancers) - k + (last is not None)
                at = last.get_position() if last is not None else (x, y)
                out.append(fig.text(at[0], at[1], f"+ {more} more", transform=_pixels(), color=TEXT_COLOR,
                                    fontsize=size, va="top", ha="left", zorder=10))
                break
            x, y = indent, y - line_h
            lines += 1
            t.set_position((x, y))
        x += width + gap
        out.append(t)
    return out


def legend_lines(labels: list, size: float) -> int:
    """How many lines the legend ``labels`` (from :func:`draw_legend`) take."""
    if not labels:
        return 0
    ys = [t.get_position()[1] for t in labels]
    return int(round((max(ys) - min(ys)) / legend_line_height(size))) + 1


def measure_legend(width: int, dancers: list[Dancer], x_px: float, size: float, title: str = "",
                   right_px: float | None = None, max_lines: int | None = None) -> int:
    """Lines the legend of ``dancers`` takes on a canvas ``width`` pixels wide (drawn on a
    throwaway canvas, so a layout can make room before its own figure exists)."""
    fig, canvas, _ = new_figure(width, 100)
    return legend_lines(draw_legend(fig, canvas, dancers, x_px, 90, size, title, right_px, max_lines), size)


def ink_top(rgba: np.ndarray) -> int:
    """First row of ``rgba`` that is not all background (0 if none)."""
    bg = np.array([int(BACKGROUND[i: i + 2], 16) for i in (1, 3, 5)], dtype=np.int16)
    rows = np.nonzero((np.abs(rgba[..., :3].astype(np.int16) - bg).max(axis=-1) > 40).any(axis=1))[0]
    return int(rows[0]) if rows.size else 0


class TextStamp:
    """Writes fixed-width text into frames by pasting pre-rendered glyph cells.

    Drawing text is the slowest thing Agg does here (about 3 ms for a short line), and the
    clock changes every frame; its characters come from a small set, so each is drawn
    once in a monospace font and frames get numpy copies of the cells.
    """

    def __init__(self, chars: str, size: float, color: str):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.chars = chars
        probe_fig = Figure(figsize=(4, 1), dpi=DPI)
        probe = probe_fig.text(0, 0, "0" * 20, fontsize=size, family="DejaVu Sans Mono")
        advance = probe.get_window_extent(FigureCanvasAgg(probe_fig).get_renderer()).width / 20
        self.cell = cell = max(1, int(round(advance)))
        line = int(math.ceil(2.2 * size * DPI / 72))
        w, h = 2 * cell * (len(chars) + 1), line
        fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI, facecolor=BACKGROUND)
        canvas = FigureCanvasAgg(fig)
        base = int(round(0.3 * line))  # baseline, pixels from the bottom
        for k, c in enumerate(chars):
            fig.text(2 * cell * k + 2, base, c, transform=_pixels(), fontsize=size, family="DejaVu Sans Mono",
                     color=color, va="baseline", ha="left")
        canvas.draw()
        buf = canvas_rgba(canvas, w, h)
        self.tiles = np.stack([buf[:, 2 * cell * k + 1: 2 * cell * k + 1 + cell] for k in range(len(chars))])
        self.index = {c: k for k, c in enumerate(chars)}
        self.height = h
        self.ink_top = ink_top(buf)

    def render(self, text: str) -> np.ndarray:
        """``(height, cell * len(text), 4)`` RGBA image of ``text``."""
        k = np.array([self.index[c] for c in text])
        return self.tiles[k].transpose(1, 0, 2, 3).reshape(self.height, -1, 4)


def _figure_scale(skeleton: Skeleton, pts: np.ndarray) -> float:
    """Body height in file units (rest pose; the motion's vertical span if that is 0)."""
    h = figure_height(skeleton)
    return h if h > 0 else (float(np.ptp(pts[..., 1])) or 1.0)


@dataclass
class DancerTrack:
    """One dancer's strokes over time: ``(F, 3B, 2)`` NaN-separated polylines (see
    :func:`polylines`) for bones, fine bones and the floor shadow, and ``(F, K, 2)`` head
    centres (``None`` without a head circle; ``K`` is 1 in a video, the poses in a sheet)."""

    bones: np.ndarray
    fine: np.ndarray
    shadow: np.ndarray
    head: np.ndarray | None


def dancer_tracks(motion: Motion, azimuth: float, elevation: float
            ) -> tuple[list[Dancer], list[DancerTrack], np.ndarray, float]:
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
        dr = stick_figure(skel, d)
        head = xy[:, dr.head].mean(axis=1, keepdims=True) if dr.head.size else None
        allb = np.concatenate([dr.bones, dr.fine])
        tracks.append(DancerTrack(polylines(xy, dr.bones), polylines(xy, dr.fine), polylines(fxy, allb), head))
        used = np.unique(allb)
        keep += [xy[:, used], fxy[:, used]]
        if head is not None:
            keep.append(head + head_r * np.array([[1, 1], [-1, -1]], dtype=xy.dtype))
    keep_xy = np.concatenate(keep, axis=1) if keep and sum(k.shape[1] for k in keep) else xy
    return dancers, tracks, keep_xy, fig_h


def floor_grid(xlim: np.ndarray, ylim: np.ndarray, azimuth: float, elevation: float, fig_h: float) -> np.ndarray:
    """``(3G, 2)`` NaN-separated screen polyline of a floor grid (lines ``y = 0`` every
    nice step near 0.7 body heights) covering every window the camera shows."""
    ax2 = screen_axes(azimuth, elevation)[:2][:, [0, 2]]  # floor (x, z) -> screen, (2, 2)
    x_lo, x_hi, y_lo, y_hi = xlim[:, 0].min(), xlim[:, 1].max(), ylim[:, 0].min(), ylim[:, 1].max()
    corners = np.array([[x_lo, y_lo], [x_hi, y_lo], [x_lo, y_hi], [x_hi, y_hi]])
    step = nice_step(0.7 * fig_h)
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
    return polylines(seg.reshape(1, -1, 2), np.arange(2 * len(seg)).reshape(-1, 2))[0]


def stroke_artists(ax, tracks: list[DancerTrack], f: int, lw: float) -> list[tuple]:
    """Line2D artists of every dancer at frame ``f``: (shadow, bones, fine, head) each."""
    from matplotlib.lines import Line2D

    out = []
    for k, t in enumerate(tracks):
        color = dancer_color(k)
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


def check_angles(azimuth: float, elevation: float) -> None:
    """Refuse a view angle that is not finite or an elevation outside (-90, 90) degrees."""
    if not math.isfinite(azimuth):
        raise GdanceError(f"--azimuth must be a finite number of degrees, got {azimuth}")
    if not (math.isfinite(elevation) and -90 < elevation < 90):
        raise GdanceError(f"--elevation must be between -90 and 90 degrees, got {elevation}")
