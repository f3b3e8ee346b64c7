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
    legend_line_height,
    measure_legend,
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
    dancer_color,
    polylines,
)

__all__ = ["render_contact_sheet"]


def render_contact_sheet(
    motion: Motion,
    path: str | os.PathLike,
    *,
    every: int | None = None,
    columns: int | None = None,
    start: float | None = None,
    end: float | None = None,
    width: int | None = None,
    height: int | None = None,
    azimuth: float = DEFAULT_AZIMUTH,
    elevation: float | None = None,
    stage: bool = True,
) -> PreviewResult:
    """A PNG of poses every ``every`` frames, side by side in rows (the paper's Fig. 3, 6).

    Each cell shows every dancer at one moment, centred on the group; cells are as wide as
    the widest moment, so poses never overlap. The time of each pose is written under it.
    Under the rows, ``stage`` draws the stage seen from above: every dancer's hip path over
    the whole range, with a dot at each pose of the sheet (so travel and formations show,
    which the centred cells hide).

    Parameters
    ----------
    every : frames between poses (of the motion's frame rate); default so that about 24
        poses cover the range.
    columns : poses per row; default 8, and for an ensemble (three dancers or more) as many
        as keep each body at least ``ENSEMBLE_BODY_PX`` pixels tall (at least 2); never more
        than there are poses.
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
    if columns is not None and columns < 1:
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
    margin = 0.15 * fig_h
    if columns is None:
        columns = 8
        if len(dancers) >= 3:  # an ensemble's cell is as wide as the group: fewer, larger cells
            fit = ((w - 2) * fig_h / ENSEMBLE_BODY_PX - 2 * margin) / cell_w
            columns = int(np.clip(math.floor(fit), 2, 8))
    cols = min(columns, s)
    rows = math.ceil(s / cols)
    # Layout in world units: cell (r, c) spans x in [c, c + 1] * cell_w and y in
    # [-(r + 1), -r] * row_h; every pose is shifted into its cell.
    title_px = 40.0
    content_w = cols * cell_w + 2 * margin
    content_h = rows * row_h + 2 * margin
    floor = _hip_paths(motion, dancers, i0, i1) if stage else None
    hips, facing = (None, None) if floor is None else floor
    px = (w - 2) / content_w  # pixels per world unit
    legend_font = 11.0
    title = (f"{motion.name + '   ' if motion.name and len(dancers) > 1 else ''}every {every} frames "
             f"({every / motion.fps:.2f} s), {idx[0] / motion.fps:.2f}-{idx[-1] / motion.fps:.2f} s")
    # A legend of many dancers wraps onto more lines; the band above the rows grows with it.
    title_px += (measure_legend(w, dancers, 12, legend_font, title) - 1) * legend_line_height(legend_font)
    strip = None
    if hips is not None:
        strip = _stage_layout(hips, cols * cell_w, row_h, fig_h, px)
        content_h += strip["height"] + strip["gap"]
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
    if strip is not None:
        _draw_stage(ax, strip, hips, facing, idx - i0, -rows * row_h - strip["gap"], [d.name for d in dancers],
                    font, lw, px)
    draw_legend(fig, canvas, dancers, 12, h - 10, legend_font, title=title)
    canvas.draw()
    rgb = canvas_rgba(canvas, w, h)[..., :3]

    from PIL import Image

    from corpus.atomic import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(rgb).save(tmp, format="PNG")
    return PreviewResult(Path(path), "png", w, h, int(s), None)


#: The top view of an ensemble (three dancers or more) is scaled so that the two dancers that
#: stand closest at the first moment are at least this many pixels apart, and is at least
#: ENSEMBLE_STAGE_MIN_PX tall (at most ENSEMBLE_STAGE_MAX_PX), so every disc and label reads.
ENSEMBLE_STAGE_SPACING_PX = 64.0
#: With the default ``columns``, an ensemble's poses get as many columns as keep a body this
#: many pixels tall.
ENSEMBLE_BODY_PX = 110.0
ENSEMBLE_STAGE_MIN_PX = 340.0
ENSEMBLE_STAGE_MAX_PX = 900.0


def _hip_paths(motion: Motion, dancers, i0: int, i1: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(D, F, 2)`` every dancer's hip (its root joint) on the floor plane, (x, z), frames
    i0..i1-1, and ``(D, F, 2)`` the unit direction it faces there (its root's +Z on the floor)."""
    from corpus import quat
    from corpus.fk import forward_kinematics

    clip = motion.slice(i0, i1)
    t = clip.translations if clip.translations is not None else clip.skeleton.offsets
    pos, world = forward_kinematics(clip.skeleton.parents, clip.rotations, t, clip.root_positions)
    if not dancers:
        return None
    roots = np.array([d.joints[0] for d in dancers])
    hips = pos[:, roots][..., [0, 2]].transpose(1, 0, 2).astype(np.float64)
    fwd = quat.rotate(world[:, roots], np.array([0.0, 0.0, 1.0], dtype=world.dtype))[..., [0, 2]]
    fwd = fwd.transpose(1, 0, 2).astype(np.float64)
    norm = np.linalg.norm(fwd, axis=-1, keepdims=True)
    fwd = np.where(norm > 1e-6, fwd / np.maximum(norm, 1e-12), np.array([0.0, 1.0]))
    return hips, fwd


def _stage_layout(hips: np.ndarray, width: float, row_h: float, fig_h: float, px: float) -> dict:
    """Where the top view goes: a box ``width`` wide under the rows, scaled to the paths
    (sheet world units; ``px`` pixels per unit). For three dancers or more the box is sized
    so they read one by one (see ``ENSEMBLE_STAGE_SPACING_PX``)."""
    lo, hi = hips.reshape(-1, 2).min(axis=0), hips.reshape(-1, 2).max(axis=0)
    pad = 0.5 * fig_h
    ensemble = hips.shape[0] >= 3
    if ensemble:
        pad = max(pad, 0.9 * fig_h)  # room for the name labels under the outer discs
    lo, hi = lo - pad, hi + pad
    span = np.maximum(hi - lo, 1e-6)
    height = float(np.clip(width * span[1] / span[0], 0.6 * row_h, 1.2 * row_h))
    if ensemble:
        first = hips[:, 0]
        gaps = np.linalg.norm(first[:, None] - first[None], axis=-1)
        closest = float(gaps[~np.eye(len(first), dtype=bool)].min())
        want = ENSEMBLE_STAGE_SPACING_PX / max(closest, 1e-3) * span[1]  # pixels tall
        want = np.clip(want, ENSEMBLE_STAGE_MIN_PX, ENSEMBLE_STAGE_MAX_PX)
        height = max(height, float(min(want / px, width * span[1] / span[0])))
    scale = min(width / span[0], height / span[1])
    return {"lo": lo, "hi": hi, "scale": scale, "width": width, "height": height, "gap": 0.35 * row_h,
            "fig_h": fig_h, "ensemble": ensemble}


def _draw_stage(ax, strip: dict, hips: np.ndarray, facing: np.ndarray, marks: np.ndarray, y_top: float,
                names: list[str], font: float, lw: float, px: float) -> None:
    """The top view: world x to the right, world z downwards (the audience at the bottom).
    Every dancer's hip path, a dot at each pose of the sheet and a mark at the first moment:
    an open circle, or for an ensemble a disc in the dancer's colour with a tick the way it
    faces and its name under it."""
    from engine.views.figures import nice_step

    s, lo, hi = strip["scale"], strip["lo"], strip["hi"]
    cx = strip["width"] / 2 - (lo[0] + hi[0]) / 2 * s
    cy = y_top - strip["height"] / 2 + (lo[1] + hi[1]) / 2 * s

    def to_sheet(xz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return cx + xz[..., 0] * s, cy - xz[..., 1] * s

    step = nice_step(max(hi - lo) / 6)
    for gx in np.arange(np.ceil(lo[0] / step), np.floor(hi[0] / step) + 1) * step:
        x, _ = to_sheet(np.array([gx, 0.0]))
        ax.plot([x, x], [cy - hi[1] * s, cy - lo[1] * s], color=GRID_COLOR, lw=0.6, zorder=1)
    for gz in np.arange(np.ceil(lo[1] / step), np.floor(hi[1] / step) + 1) * step:
        _, y = to_sheet(np.array([0.0, gz]))
        ax.plot([cx + lo[0] * s, cx + hi[0] * s], [y, y], color=GRID_COLOR, lw=0.6, zorder=1)
    ensemble = strip.get("ensemble", False)
    disc_px = 9.0  # disc radius of an ensemble's first-moment mark, pixels
    for k, path in enumerate(hips):
        color = dancer_color(k)
        x, y = to_sheet(path)
        ax.plot(x, y, color=color, lw=max(1.0, 0.7 * lw), alpha=0.8, zorder=3)
        m = np.clip(marks, 0, path.shape[0] - 1)
        ax.plot(x[m], y[m], "o", color=color, ms=max(2.5, 1.6 * lw), zorder=4)
        if not ensemble:
            ax.plot(x[:1], y[:1], "o", mfc="white", mec=color, ms=max(5.0, 3.0 * lw), mew=1.2, zorder=5)
            continue
        r = disc_px / px  # sheet units
        ax.plot(x[:1], y[:1], "o", color=color, mec="white", ms=2 * disc_px * 72 / DPI, mew=1.0, zorder=6)
        # The facing tick: from the disc's edge outwards, as long as the radius (z is drawn downwards).
        d = facing[k, 0] * np.array([1.0, -1.0])
        ax.plot([x[0] + d[0] * r, x[0] + d[0] * 2.1 * r], [y[0] + d[1] * r, y[0] + d[1] * 2.1 * r],
                color=color, lw=2.0, solid_capstyle="round", zorder=6)
        below = d[1] >= -0.5  # the name goes under the disc, or over it when the tick points down
        ax.text(x[0], y[0] + (-1.35 if below else 1.35) * r, names[k], color=color, fontsize=max(7.0, font - 0.5),
                fontweight="bold", ha="center", va="top" if below else "bottom", zorder=7)
    first = "disc: the first moment, tick: the way the dancer faces" if ensemble else "open circle: the first moment"
    # The caption sits just over the box (an ensemble's tall box would lift 5 % of it into the poses).
    ax.text(cx + lo[0] * s, y_top + (4.0 / px if ensemble else 0.05 * strip["height"]), f"stage from above (grid {step:g} units; "
            f"{first}, dots: the poses above)", color=TEXT_COLOR, fontsize=font,
            ha="left", va="bottom", zorder=10)
