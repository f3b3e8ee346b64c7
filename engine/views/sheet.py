"""Contact sheets: a PNG grid of stick-figure poses sampled every few frames."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion
from engine.views.canvas import (
    DancerTrack,
    PreviewResult,
    canvas_rgba,
    check_angles,
    dancer_tracks,
    draw_legend,
    frame_range,
    new_figure,
    output_format,
    output_size,
    stroke_artists,
)
from engine.views.figures import (
    DEFAULT_AZIMUTH,
    DEFAULT_ELEVATION,
    DIVIDER_COLOR,
    DPI,
    GRID_COLOR,
    HEAD_RADIUS,
    TEXT_COLOR,
    polylines,
)

__all__ = ["render_contact_sheet"]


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
    w, h = output_size(fmt, width, height)
    elevation = DEFAULT_ELEVATION["sheet"] if elevation is None else float(elevation)
    check_angles(azimuth, elevation)
    i0, i1 = frame_range(motion, start, end)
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
    dancers, tracks, keep_xy, fig_h = dancer_tracks(sel, azimuth, elevation)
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

    sheet = [DancerTrack(flat(t.bones), flat(t.fine), flat(t.shadow),
                          None if t.head is None else flat(t.head)) for t in tracks]

    fig, canvas, ax = new_figure(w, h)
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
    ax.plot(*polylines(base.reshape(1, -1, 2), np.arange(2 * rows).reshape(-1, 2))[0].T, color=GRID_COLOR,
            lw=max(0.8, 1.2 * scale), zorder=1)
    if cols > 1:  # faint dividers, so neighbouring moments of a duet do not read as one
        xs = np.arange(1, cols) * cell_w
        r_top = -np.arange(rows) * row_h - 0.3 * pad
        r_bot = r_top - row_h + 1.0 * label_h + 0.4 * pad
        div = np.stack([np.stack(np.broadcast_arrays(xs[None, :], r_top[:, None]), -1),
                        np.stack(np.broadcast_arrays(xs[None, :], r_bot[:, None]), -1)], axis=2).reshape(-1, 2, 2)
        ax.plot(*polylines(div.reshape(1, -1, 2), np.arange(2 * len(div)).reshape(-1, 2))[0].T,
                color=DIVIDER_COLOR, lw=max(0.6, 1.0 * scale), zorder=1)
    for _, _, _, he in stroke_artists(ax, sheet, 0, lw):
        if he is not None:
            he.set_markersize(2 * HEAD_RADIUS * fig_h * px * 72 / DPI)
    font = max(6.5, min(10.0, 9.0 * scale + 2))
    for k in range(s):
        ax.text(c_of[k] * cell_w + cell_w / 2, -r_of[k] * row_h - row_h + 0.45 * label_h,
                f"{idx[k] / motion.fps:.2f} s", color=TEXT_COLOR, fontsize=font, ha="center", va="center",
                zorder=10)
    title = (f"{motion.name + '   ' if motion.name and len(dancers) > 1 else ''}every {every} frames "
             f"({every / motion.fps:.2f} s), {idx[0] / motion.fps:.2f}-{idx[-1] / motion.fps:.2f} s")
    draw_legend(fig, canvas, dancers, 12, h - 10, 11.0, title=title)
    canvas.draw()
    rgb = canvas_rgba(canvas, w, h)[..., :3]

    from PIL import Image

    from corpus.atomic import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(rgb).save(tmp, format="PNG")
    return PreviewResult(Path(path), "png", w, h, int(s), None)
