"""Pictures of a corpus's latent space: the grain map (paper Fig. 4) and dimension sweeps (Fig. 5).

* :func:`draw_map` / :func:`render_map`: every grain's latent code projected to 2-D (PCA,
  t-SNE or UMAP), one dot per grain, consecutive grains of a take joined by thin lines,
  coloured by take or by a descriptor; optionally the grains of a render on top, joined in
  time. A render does not record grain ids, so its motion is cut into grains and encoded
  with the corpus's model (:func:`engine.views.encoding.encode_motion`) and projected with the
  corpus.
* :func:`draw_vary` / :func:`render_vary`: the latent code of one grain, swept along single
  dimensions through negative and positive offsets, each offset decoded by the scale's model
  and shown as the stick figure of the decoded grain's middle frame; a row per dimension,
  the unchanged centre in red, the offsets in blue.

Projections are deterministic given ``seed`` (PCA has no randomness at all; its axes' signs
are fixed so the largest loading is positive).
"""

from __future__ import annotations

import io
import math
import os
import sys
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from corpus.catalog import DESCRIPTOR_NAMES
from corpus.errors import GdanceError

if TYPE_CHECKING:
    from corpus.store import Corpus

__all__ = [
    "CENTRE_COLOR",
    "METHODS",
    "OFFSET_COLOR",
    "draw_map",
    "draw_vary",
    "parse_dims",
    "pca_fit",
    "project_2d",
    "render_map",
    "render_vary",
    "sweep_latents",
]

METHODS = ("tsne", "umap", "pca")
CENTRE_COLOR = "#d1344b"
OFFSET_COLOR = "#1f5fa8"
_TAKE_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                "#bcbd22", "#17becf", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd")
_RENDER_COLORS = ("#111111", "#e6007e", "#6b4e00", "#00838f")


# --- projections --------------------------------------------------------------------------
def pca_fit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal axes of ``x (N, D)``: ``mean (D,)``, ``axes (2, D)`` (unit rows, sign fixed
    so each row's largest-magnitude loading is positive) and the share of variance each axis
    explains ``(2,)``."""
    x = np.asarray(x, dtype=np.float64)
    mean = x.mean(axis=0)
    _, sv, vt = np.linalg.svd(x - mean, full_matrices=False)
    axes = vt[:2]
    sign = np.sign(axes[np.arange(len(axes)), np.abs(axes).argmax(axis=1)])
    axes = axes * sign[:, None]
    var = sv ** 2
    share = var[:2] / var.sum() if var.sum() > 0 else np.zeros(2)
    if axes.shape[0] < 2:  # one-dimensional latents: a zero second axis
        axes = np.vstack([axes, np.zeros((2 - axes.shape[0], x.shape[1]))])
        share = np.concatenate([share, np.zeros(2 - share.size)])
    return mean, axes, share


def project_2d(corpus_x: np.ndarray, extra: Sequence[np.ndarray] = (), method: str = "pca", seed: int = 0,
               quiet: bool = False) -> tuple[np.ndarray, list[np.ndarray], str, str]:
    """2-D coordinates of ``corpus_x (N, D)`` and of each ``extra`` array ``(M_i, D)``.

    ``method``: ``pca`` (numpy SVD; extra points are projected on the corpus's axes),
    ``tsne`` (scikit-learn; corpus and extra points embedded together; without
    scikit-learn it falls back to PCA and says so on stderr) or ``umap`` (umap-learn,
    fitted on the corpus, extra points transformed; an error without umap-learn).
    Returns ``(xy (N, 2), [xy_i (M_i, 2)], method used, axis label)``.
    """
    if method not in METHODS:
        raise GdanceError(f"unknown projection {method!r}; choose {', '.join(METHODS)}")
    x = np.asarray(corpus_x, dtype=np.float64)
    extra = [np.asarray(e, dtype=np.float64).reshape(-1, x.shape[1]) for e in extra]
    if method == "tsne":
        try:
            from sklearn.manifold import TSNE
        except ImportError:
            if not quiet:
                print("t-SNE needs scikit-learn (pip install scikit-learn); using PCA instead", file=sys.stderr)
            method = "pca"
        else:
            allx = np.concatenate([x] + extra, axis=0)
            perplexity = float(min(30.0, max(2.0, (len(allx) - 1) / 3.0)))
            if not quiet:
                print(f"t-SNE of {len(allx):,} grains (this can take a minute)...", file=sys.stderr)
            y = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=int(seed)).fit_transform(allx)
            parts = np.split(y, np.cumsum([len(x)] + [len(e) for e in extra])[:-1])
            return parts[0], list(parts[1:]), "tsne", "t-SNE"
    if method == "umap":
        try:
            import umap
        except ImportError:
            raise GdanceError("--method umap needs umap-learn: pip install umap-learn (or use tsne or pca)") from None
        red = umap.UMAP(n_components=2, random_state=int(seed))
        y = red.fit_transform(x)
        return y, [red.transform(e) if len(e) else np.zeros((0, 2)) for e in extra], "umap", "UMAP"
    mean, axes, share = pca_fit(x)
    return ((x - mean) @ axes.T, [(e - mean) @ axes.T for e in extra], "pca",
            f"PC 1 ({share[0]:.0%} of variance) / PC 2 ({share[1]:.0%})")


def _save_png(fig, path: str | os.PathLike) -> None:
    from corpus.atomic import atomic_write_bytes

    parent = Path(path).parent
    if str(parent) and not parent.is_dir():
        raise GdanceError("the output folder does not exist", str(parent))
    if Path(path).suffix.lower() != ".png":
        raise GdanceError("the picture is written as .png", str(path))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(path, buf.getvalue())


# --- the map ------------------------------------------------------------------------------
def draw_map(corpus: Corpus, scale: str | None = None, *, method: str = "pca", color: str = "take",
             render: Mapping[str, np.ndarray] | None = None, seed: int = 0, width: int = 1400,
             height: int = 1000, quiet: bool = False, latents: np.ndarray | None = None):
    """A matplotlib Figure of the grain map (module doc).

    ``color``: ``take`` or a descriptor name (:data:`corpus.catalog.DESCRIPTOR_NAMES`).
    ``render``: dancer name -> latent codes ``(M, D)`` of a render's grains in time order,
    drawn on top. ``width``/``height`` in pixels (at 100 dpi). ``latents``: the corpus grains'
    codes in another encoding (the report's plain-encoder codes), one row per grain of the scale
    (default: the stored ones).
    """
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    s = corpus.scale(scale)
    if color != "take" and color not in DESCRIPTOR_NAMES:
        raise GdanceError(f"--color must be 'take' or a descriptor ({', '.join(DESCRIPTOR_NAMES)}), got {color!r}")
    if width < 400 or height < 300:
        raise GdanceError(f"the map needs at least 400x300 pixels, got {width}x{height}")
    render = dict(render or {})
    codes = s.latents if latents is None else np.asarray(latents)
    xy, extra, used, axis_label = project_2d(codes, list(render.values()), method, seed, quiet=quiet)
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    legend_w = 190 / width if color == "take" else 130 / width  # share of the width right of the map
    ax = fig.add_axes((0.03, 0.06, 0.97 - legend_w - 0.03, 0.86))
    same = s.take[1:] == s.take[:-1]
    seg = np.stack([xy[:-1][same], xy[1:][same]], axis=1)  # (S, 2, 2) consecutive grains of a take
    if color == "take":
        cols = np.array([_TAKE_COLORS[t % len(_TAKE_COLORS)] for t in range(len(corpus.takes))])
        ax.add_collection(LineCollection(seg, colors=cols[s.take[:-1][same]], linewidths=0.35, alpha=0.45, zorder=1))
        ax.scatter(xy[:, 0], xy[:, 1], s=5, c=cols[s.take], linewidths=0, alpha=0.85, zorder=2)
        handles = [ax.scatter([], [], s=30, c=cols[t], label=tk.name) for t, tk in enumerate(corpus.takes)
                   if np.any(s.take == t)]
    else:
        k = DESCRIPTOR_NAMES.index(color)
        vals = s.descriptors[:, k].astype(np.float64)
        ax.add_collection(LineCollection(seg, colors="#bbbbbb", linewidths=0.3, alpha=0.5, zorder=1))
        lo, hi = np.percentile(vals, [1, 99])
        sc = ax.scatter(xy[:, 0], xy[:, 1], s=5, c=vals, cmap="viridis", vmin=lo, vmax=hi, linewidths=0, zorder=2)
        cax = fig.add_axes((1 - 110 / width, 0.15, 18 / width, 0.68))
        cb = fig.colorbar(sc, cax=cax)
        cb.set_label(color.replace("_", " "))
        handles = []
    for i, (name, pts) in enumerate(zip(render, extra)):
        c = _RENDER_COLORS[i % len(_RENDER_COLORS)]
        ax.plot(pts[:, 0], pts[:, 1], "-", color=c, lw=1.1, alpha=0.9, zorder=4)
        ax.scatter(pts[:, 0], pts[:, 1], s=16, color=c, edgecolors="white", linewidths=0.5, zorder=5)
        if len(pts):
            ax.scatter(pts[:1, 0], pts[:1, 1], s=70, marker="^", color=c, edgecolors="white", zorder=6)
            ax.scatter(pts[-1:, 0], pts[-1:, 1], s=70, marker="s", color=c, edgecolors="white", zorder=6)
        handles.append(ax.plot([], [], "-o", color=c, ms=4, label=f"{name}: {len(pts)} grains")[0])
    allpts = np.concatenate([xy] + [e for e in extra if len(e)], axis=0)
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    pad = 0.04 * np.maximum(hi - lo, 1e-9)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_xticks([])
    ax.set_yticks([])
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.set_xlabel(axis_label, color="#555555")
    name = "default" if corpus.path is not None and Path(corpus.path).name == "default.h5" else Path(str(corpus.path)).name
    fig.text(0.03, 0.955, f"corpus {name} · scale {s.name} ({s.length}-frame grains) · {len(s):,} grains · "
             f"{ {'pca': 'PCA', 'tsne': 't-SNE', 'umap': 'UMAP'}[used]} of the {s.latent_dim}-D latent codes · "
             f"coloured by {color.replace('_', ' ')}", fontsize=min(12.0, width / 88), color="#222222")
    if render and color == "take":
        fig.text(1 - legend_w + 0.01, 0.07, "rendered grains,\njoined in time:\n▲ first, ■ last grain",
                 fontsize=9, color="#333333", va="bottom")
    if handles and color == "take":
        fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(1 - legend_w + 0.005, 0.92), frameon=False,
                   fontsize=9, markerscale=1.0)
    elif handles:  # the colour bar takes the right margin: the render's legend goes inside
        ax.legend(handles=handles, loc="lower right", fontsize=9, framealpha=0.85)
    return fig


def render_map(corpus: Corpus, path: str | os.PathLike, scale: str | None = None, *, method: str = "pca",
               color: str = "take", render_path: str | os.PathLike | None = None, seed: int = 0,
               width: int = 1400, height: int = 1000, quiet: bool = False) -> dict:
    """Write :func:`draw_map` as a PNG at ``path``; ``render_path`` (``.bvh``/``.npz``) is
    encoded and highlighted. Returns a summary (grains, rendered grains per dancer, method)."""
    from engine.rendering.output import read_render
    from engine.views.encoding import encode_motion

    s = corpus.scale(scale)
    render = {}
    if render_path is not None:
        for name, m in read_render(render_path).items():
            render[name] = encode_motion(corpus, m, s.name)[0]
    fig = draw_map(corpus, s.name, method=method, color=color, render=render, seed=seed, width=width,
                   height=height, quiet=quiet)
    _save_png(fig, path)
    return {"grains": len(s), "rendered": {n: len(z) for n, z in render.items()}, "width": width, "height": height}


# --- the sweep ----------------------------------------------------------------------------
def parse_dims(text: str, latent_dim: int) -> list[int]:
    """Latent dimensions from ``"0-3"``, ``"0,2,5"`` or ``"1"`` (ranges include both ends)."""
    dims: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(v) for v in part.split("-", 1))
                dims.extend(range(a, b + 1) if a <= b else [])
            else:
                dims.append(int(part))
        except ValueError:
            raise GdanceError(f"--dims expects dimensions like 0-3 or 0,2,5, got {text!r}") from None
    if not dims:
        raise GdanceError(f"--dims names no dimension: {text!r}")
    bad = [d for d in dims if not 0 <= d < latent_dim]
    if bad:
        raise GdanceError(f"--dims: dimension {bad[0]} is outside 0..{latent_dim - 1} (the latent size)")
    return list(dict.fromkeys(dims))


def sweep_latents(centre: np.ndarray, dims: Sequence[int], offsets: np.ndarray, step_size: np.ndarray) -> np.ndarray:
    """``(len(dims), len(offsets), D)`` copies of ``centre (D,)``, dimension ``dims[r]`` moved
    by ``offsets[c] * step_size[dims[r]]``."""
    centre = np.asarray(centre, dtype=np.float32)
    dims = np.asarray(dims, dtype=np.int64)
    z = np.broadcast_to(centre, (len(dims), len(offsets), centre.size)).copy()
    z[np.arange(len(dims)), :, dims] += np.asarray(offsets, np.float32)[None, :] * np.asarray(step_size, np.float32)[dims, None]
    return z


def draw_vary(corpus: Corpus, take: str, time: float, dims: Sequence[int], *, steps: int = 7,
              spread: float = 2.0, scale: str | None = None, azimuth: float = 20.0, width: int = 1400):
    """A matplotlib Figure of the dimension sweep (module doc).

    The centre is the code of the grain of ``take`` starting nearest ``time`` seconds.
    Offsets run evenly from ``-spread`` to ``+spread`` standard deviations of each
    dimension over the corpus's grains, in ``steps`` steps (odd, so the centre is one).
    """
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from corpus.fk import end_site_positions, figure_height, forward_kinematics
    from engine.views.figures import find_dancers, project, stick_figure

    s = corpus.scale(scale)
    if steps < 3 or steps % 2 == 0:
        raise GdanceError(f"--steps must be odd and at least 3 (the centre is the middle step), got {steps}")
    if not (math.isfinite(spread) and spread > 0):
        raise GdanceError(f"--spread must be a positive number, got {spread:g}")
    gid = corpus.grain_at(s.name, take, time)
    centre = s.latents[gid]
    offsets = np.linspace(-spread, spread, steps)
    std = s.latents.std(axis=0).astype(np.float64)
    z = sweep_latents(centre, dims, offsets, np.where(std > 0, std, 1.0))
    g = corpus.model(s.name).decode(z.reshape(-1, s.latent_dim))
    mid = g.length // 2
    sk = corpus.skeleton
    n = len(g)
    rot = g.rotations[:, mid].astype(np.float64)                       # (n, J, 4) heading-free
    root = np.zeros((n, 3))
    root[:, 1] = g.root_height[:, mid]
    pos, wr = forward_kinematics(sk.parents, rot, sk.offsets.astype(np.float64), root)
    pts = np.concatenate([pos, end_site_positions(sk, pos, wr)], axis=1)  # (n, P, 3)
    xy = project(pts, azimuth, 0.0)                                        # (n, P, 2)
    fig_h = figure_height(sk)
    dr = stick_figure(sk, find_dancers(sk)[0])
    # Lay the poses out in a grid: cell width = the widest pose, row height = the tallest.
    cx = (xy[..., 0].min(axis=1) + xy[..., 0].max(axis=1)) / 2
    pose_w = float((xy[..., 0].max(axis=1) - xy[..., 0].min(axis=1)).max())
    cell_w = pose_w + 0.2 * fig_h
    floor = float(xy[..., 1].min())
    row_h = float(xy[..., 1].max()) - floor + 0.35 * fig_h
    rows, cols = np.divmod(np.arange(n), steps)
    shift = np.stack([cols * cell_w - cx, -rows * row_h - floor], axis=1)[:, None, :]
    xy = xy + shift
    label_w = 0.9 * fig_h
    content_w = steps * cell_w + label_w + 0.2 * fig_h
    # From the offset labels over the first row to a margin under the last row's floor.
    content_h = len(dims) * row_h + 0.2 * fig_h
    # The title, wrapped to the width (at 100 dpi a character is about 0.8 * size pixels).
    size = max(7.5, min(11.0, width / 95))
    chars = max(20, int(0.96 * width / (0.8 * size)))
    tk = corpus.takes[int(s.take[gid])].name
    lines = [(t, size, "#222222") for t in textwrap.wrap(
        f"latent sweep · take {tk} @ {s.start[gid] / corpus.fps:.2f} s (grain {gid}) · scale {s.name}", chars)]
    lines += [(t, size * 0.85, "#555555") for t in textwrap.wrap(
        "middle frame of each decoded grain; offsets in standard deviations of the dimension over the corpus",
        int(chars / 0.85))]
    line_px = [1.9 * sz for _, sz, _ in lines]
    band = math.ceil(sum(line_px) + 14)
    height = math.ceil(width * content_h / content_w) + band
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, (height - band) / height))
    ax.set_axis_off()
    ax.set_aspect("equal")
    x0 = -cell_w / 2 - label_w
    ax.set_xlim(x0, x0 + content_w)
    y_top = row_h
    ax.set_ylim(y_top - content_h, y_top)
    is_centre = cols == steps // 2
    lw = max(1.0, min(2.4, 2.2 * width / (steps * 200)))
    for col, sel in ((OFFSET_COLOR, ~is_centre), (CENTRE_COLOR, is_centre)):
        segs = xy[sel][:, dr.bones]          # (k, B, 2, 2)
        fine = xy[sel][:, dr.fine]
        ax.add_collection(LineCollection(segs.reshape(-1, 2, 2), colors=col, linewidths=lw, capstyle="round"))
        ax.add_collection(LineCollection(fine.reshape(-1, 2, 2), colors=col, linewidths=lw * 0.4))
        if dr.head.size:
            hc = xy[sel][:, dr.head].mean(axis=1)
            r = 0.06 * fig_h
            t = np.linspace(0, 2 * np.pi, 33)
            circles = hc[:, None, :] + r * np.stack([np.cos(t), np.sin(t)], axis=1)[None]
            ax.add_collection(LineCollection(circles, colors=col, linewidths=lw))
    # Floor lines, row labels and offset labels.
    for r, d in enumerate(dims):
        y = -r * row_h
        ax.plot([-cell_w / 2, (steps - 0.5) * cell_w], [y, y], color="#dedede", lw=1, zorder=0)
        ax.text(-cell_w / 2 - 0.1 * fig_h, y + 0.45 * fig_h, f"dim {d}", ha="right", va="center", fontsize=12,
                color="#333333")
    for c, o in enumerate(offsets):
        ax.text(c * cell_w, row_h - 0.15 * fig_h, "centre" if c == steps // 2 else f"{o:+.2g} σ", ha="center",
                va="center", fontsize=10, color=CENTRE_COLOR if c == steps // 2 else "#333333")
    y = 8.0
    for (text, sz, col), px in zip(lines, line_px):
        fig.text(0.01, 1 - (y + px / 2) / height, text, fontsize=sz, color=col, va="center")
        y += px
    return fig


def render_vary(corpus: Corpus, path: str | os.PathLike, take: str, time: float, dims: str | Sequence[int], *,
                steps: int = 7, spread: float = 2.0, scale: str | None = None, width: int = 1400) -> dict:
    """Write :func:`draw_vary` as a PNG at ``path``; ``dims`` like ``"0-3"`` or a list."""
    s = corpus.scale(scale)
    dl = parse_dims(dims, s.latent_dim) if isinstance(dims, str) else list(dims)
    if width < 400:
        raise GdanceError(f"--width must be at least 400 pixels, got {width}")
    fig = draw_vary(corpus, take, time, dl, steps=steps, spread=spread, scale=s.name, width=width)
    _save_png(fig, path)
    w, h = fig.canvas.get_width_height() if fig.canvas is not None else (width, 0)
    return {"dims": dl, "steps": steps, "width": int(w), "height": int(h)}
