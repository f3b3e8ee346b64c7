"""Quality numbers of a rendered motion, and the self-contained HTML report that shows them.

Three questions a choreographer asks of a render, each answered by small pure functions
(all vectorized over frames x joints) and compared with the same measure over the corpus's
own takes, so every number has a reference:

* **Seams** -- does the mix pop where grains overlap? :func:`joint_speeds` (world positions
  by forward kinematics, figure heights per second) and their :func:`speed_percentiles`. A
  seam pop is a speed no recording reaches.
* **Foot skating** -- does a planted foot slide? :func:`foot_skating`: the horizontal speed
  of each foot joint (:func:`foot_joints`) on the frames where it is at floor height (the
  lowest height the foot reaches, plus :data:`CONTACT_TOLERANCE` figure heights).
* **Novelty** -- is it new movement or a replay? The rendered motion is cut into grains the
  way the corpus was (:func:`~engine.views.encoding.encode_motion`) and :func:`nearest_distances` gives each
  grain's latent distance to its nearest corpus grain: ~0 for a replay of a take.

A rendered BVH or ``.npz`` does not record which grains were looked up or decoded, so the
lookup/decode shares are only reported when the caller passes them (``stats``).
"""

from __future__ import annotations

import base64
import html
import io
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from corpus.errors import GdanceError
from corpus.fk import figure_height, fk_motion
from corpus.motion import Motion
from engine.rendering.output import read_render
from engine.views.encoding import encode_motion

if TYPE_CHECKING:
    from corpus.store import Corpus

__all__ = [
    "CONTACT_TOLERANCE",
    "PERCENTILES",
    "Report",
    "SkateStats",
    "build_report",
    "foot_joints",
    "foot_skating",
    "joint_speeds",
    "nearest_distances",
    "report_html",
    "speed_percentiles",
    "write_report",
]

#: A foot is "at floor height" while it is within this many figure heights of the lowest
#: height it reaches (0.025 of the 1.22 m CMU figure = 3 cm: an ankle joint with the heel
#: down, not a lifted foot).
CONTACT_TOLERANCE = 0.025
#: Percentiles of joint speed the report lists.
PERCENTILES = (50.0, 90.0, 99.0, 99.9, 100.0)


# --- seams --------------------------------------------------------------------------------
def joint_speeds(positions: np.ndarray, fps: float, height: float = 1.0) -> np.ndarray:
    """``(F - 1, J)`` speed of every joint between consecutive frames, in figure heights
    per second, from world positions ``(F, J, 3)`` (file units) at ``fps``."""
    p = np.asarray(positions, dtype=np.float64)
    if p.shape[0] < 2:
        return np.zeros((0,) + p.shape[1:-1])
    return np.linalg.norm(np.diff(p, axis=0), axis=-1) * (fps / height)


def speed_percentiles(speeds: np.ndarray, q: Sequence[float] = PERCENTILES) -> dict[float, float]:
    """Percentiles ``q`` (0..100) of all the values in ``speeds``; zeros for no values."""
    s = np.asarray(speeds, dtype=np.float64).ravel()
    if s.size == 0:
        return {float(p): 0.0 for p in q}
    return {float(p): float(v) for p, v in zip(q, np.percentile(s, q))}


# --- feet ---------------------------------------------------------------------------------
def foot_joints(names: Sequence[str]) -> np.ndarray:
    """Indices of the foot joints of a skeleton, found by name (any ``dancer:`` prefix and
    case ignored): ``lFoot``/``rFoot`` (and ``leftFoot``...) -- any name containing ``foot``;
    failing that, names containing ``toe``. Empty if neither exists."""
    bare = [n.rsplit(":", 1)[-1].lower() for n in names]
    for word in ("foot", "toe"):
        idx = [i for i, n in enumerate(bare) if word in n]
        if idx:
            return np.array(idx, dtype=np.int64)
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class SkateStats:
    """Foot skating of one motion: horizontal foot speed (figure heights per second) on the
    frame steps where the foot is at floor height at both ends.

    ``contact_fraction``: share of (step, foot) pairs in contact; ``mean``/``p95``/``max``
    of the speed over those pairs (0 when there are none); ``speed`` ``(F - 1, K)``
    horizontal speed of each foot, ``contact`` ``(F - 1, K)`` bool; ``floor`` (file units).
    """

    contact_fraction: float
    mean: float
    p95: float
    max: float
    floor: float
    speed: np.ndarray = field(repr=False)
    contact: np.ndarray = field(repr=False)


def foot_skating(positions: np.ndarray, feet: np.ndarray, fps: float, height: float = 1.0,
                 floor: float | None = None, tolerance: float = CONTACT_TOLERANCE, up_axis: int = 1) -> SkateStats:
    """Horizontal speed of the feet while they are at floor height.

    Parameters
    ----------
    positions : ``(F, J, 3)`` world joint positions, file units.
    feet : ``(K,)`` indices of the foot joints (:func:`foot_joints`).
    fps : frames per second. height : figure height (file units): speeds are in heights/s.
    floor : floor height, file units (default: the lowest height any foot reaches).
    tolerance : contact band above the floor, in figure heights.
    """
    p = np.asarray(positions, dtype=np.float64)[:, np.asarray(feet, dtype=np.int64)]  # (F, K, 3)
    if p.shape[1] == 0:
        raise GdanceError("no foot joints (no joint name contains 'foot' or 'toe')")
    up = p[..., up_axis]
    floor = float(up.min()) if floor is None else float(floor)
    near = up <= floor + tolerance * height
    contact = near[1:] & near[:-1]  # (F - 1, K)
    horiz = np.delete(np.diff(p, axis=0), up_axis, axis=-1)
    speed = np.linalg.norm(horiz, axis=-1) * (fps / height)
    on = speed[contact]
    if on.size == 0:
        return SkateStats(0.0, 0.0, 0.0, 0.0, floor, speed, contact)
    return SkateStats(float(contact.mean()), float(on.mean()), float(np.percentile(on, 95)), float(on.max()),
                      floor, speed, contact)


# --- novelty ------------------------------------------------------------------------------
def nearest_distances(queries: np.ndarray, corpus_latents: np.ndarray | None = None, *, index=None) -> np.ndarray:
    """``(Q,)`` Euclidean distance of each latent ``queries (Q, D)`` to its nearest corpus
    grain: through a :class:`corpus.index.GrainIndex` (``index``) or exactly against
    ``corpus_latents (N, D)``."""
    q = np.asarray(queries, dtype=np.float32)
    if q.shape[0] == 0:
        return np.zeros(0)
    if index is not None:
        return np.asarray(index.search(q, k=1).distances[:, 0], dtype=np.float64)
    c = np.asarray(corpus_latents, dtype=np.float64)
    # |q - c|^2 = |q|^2 - 2 q.c + |c|^2, in blocks so a long render never builds a huge matrix.
    cc = np.einsum("nd,nd->n", c, c)
    out = np.empty(len(q))
    for i in range(0, len(q), 1024):
        b = q[i:i + 1024].astype(np.float64)
        d2 = np.einsum("qd,qd->q", b, b)[:, None] - 2 * b @ c.T + cc[None]
        out[i:i + 1024] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


@dataclass
class DancerReport:
    """The numbers of one dancer (see :func:`build_report`)."""

    name: str
    frames: int
    fps: float
    speed: dict[float, float]
    skating: SkateStats
    novelty: np.ndarray          # (G,) latent distance of each rendered grain to its nearest corpus grain
    grain_times: np.ndarray      # (G,) seconds
    latents: np.ndarray          # (G, D)
    foot_names: list[str]
    speeds: np.ndarray = field(repr=False)  # (F - 1, J)


@dataclass
class Report:
    """Everything :func:`report_html` shows. ``corpus_speed``/``corpus_skating`` are the
    same measures over the corpus's takes; ``novelty_reference`` is the median latent
    distance between consecutive grains of a corpus take (one hop of real movement)."""

    source: str
    corpus_name: str
    scale: str
    height: float
    dancers: list[DancerReport]
    corpus_speed: dict[float, float]
    corpus_speeds: np.ndarray = field(repr=False)
    corpus_skating: SkateStats | None = None
    novelty_reference: float = 0.0
    stats: dict | None = None


def _positions(motion: Motion) -> np.ndarray:
    return fk_motion(motion.copy(rotations=motion.rotations.astype(np.float64),
                                 root_positions=motion.root_positions.astype(np.float64)))


def build_report(path: str | os.PathLike, corpus: Corpus, scale: str | None = None,
                 stats: dict | None = None) -> Report:
    """Measure every dancer of the render at ``path`` against ``corpus`` (module doc)."""
    dancers = read_render(path)
    s = corpus.scale(scale)
    height = figure_height(corpus.skeleton)
    feet_c = foot_joints(corpus.skeleton.names)
    c_speeds, c_skate_speed, c_contact = [], [], []
    for t in range(len(corpus.takes)):
        pos = _positions(corpus.motion(t))
        c_speeds.append(joint_speeds(pos, corpus.fps, height).ravel())
        if feet_c.size:
            sk = foot_skating(pos, feet_c, corpus.fps, height)
            c_skate_speed.append(sk.speed.ravel())
            c_contact.append(sk.contact.ravel())
    corpus_speeds = np.concatenate(c_speeds)
    corpus_skating = None
    if c_contact:
        sp, ct = np.concatenate(c_skate_speed), np.concatenate(c_contact)
        on = sp[ct]
        corpus_skating = SkateStats(float(ct.mean()), float(on.mean()) if on.size else 0.0,
                                    float(np.percentile(on, 95)) if on.size else 0.0,
                                    float(on.max()) if on.size else 0.0, float("nan"), sp, ct)
    # One hop of real movement in latent space: distances between consecutive grains of a take.
    same = s.take[1:] == s.take[:-1]
    step = np.linalg.norm(np.diff(s.latents.astype(np.float64), axis=0), axis=1)[same]
    reference = float(np.median(step)) if step.size else 0.0
    index = corpus.index(s.name)
    out = []
    for name, m in dancers.items():
        pos = _positions(m)
        speeds = joint_speeds(pos, m.fps, height)
        feet = foot_joints(m.skeleton.names)
        if feet.size == 0:
            raise GdanceError(f"dancer {name!r} has no foot joints (no joint name contains 'foot' or 'toe')",
                              str(path))
        z, times = encode_motion(corpus, m, s.name)
        out.append(DancerReport(name, m.num_frames, float(m.fps), speed_percentiles(speeds),
                                foot_skating(pos, feet, m.fps, height), nearest_distances(z, index=index),
                                times, z, [m.skeleton.names[i] for i in feet], speeds))
    corpus_label = "default" if corpus.path is not None and Path(corpus.path).name == "default.h5" else str(corpus.path)
    return Report(str(path), corpus_label, s.name, height, out, speed_percentiles(corpus_speeds), corpus_speeds,
                  corpus_skating, reference, stats)


# --- HTML ---------------------------------------------------------------------------------
def _png_data_uri(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _figures(rep: Report, corpus: Corpus) -> list[tuple[str, str, str]]:
    """(title, caption, data URI) of each figure."""
    from matplotlib.figure import Figure

    from engine.views.figures import DANCER_COLORS

    figs = []
    # 1. Joint speed distribution vs the corpus.
    fig = Figure(figsize=(9, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    top = max(float(rep.corpus_speeds.max()), *(float(d.speeds.max()) if d.speeds.size else 0.0 for d in rep.dancers))
    bins = np.linspace(0, top * 1.02 + 1e-9, 80)
    ax.hist(rep.corpus_speeds, bins=bins, density=True, histtype="stepfilled", color="#cccccc",
            label="corpus takes")
    for k, d in enumerate(rep.dancers):
        ax.hist(d.speeds.ravel(), bins=bins, density=True, histtype="step", lw=1.6,
                color=DANCER_COLORS[k % len(DANCER_COLORS)], label=f"{d.name}")
    ax.axvline(rep.corpus_speed[99.9], color="#555555", ls="--", lw=1, label="corpus 99.9th percentile")
    ax.set_yscale("log")
    ax.set_xlabel("joint speed (figure heights per second)")
    ax.set_ylabel("density (log)")
    ax.legend(frameon=False)
    fig.tight_layout()
    figs.append(("Joint speeds", ("Distribution of every joint's frame-to-frame speed; a seam pop shows as "
                 "speeds to the right of anything the corpus reaches."), _png_data_uri(fig)))
    # 2. Foot speed over time with contact.
    fig = Figure(figsize=(9, 1.9 + 1.6 * len(rep.dancers)))
    for k, d in enumerate(rep.dancers):
        ax = fig.add_subplot(len(rep.dancers), 1, k + 1)
        t = (np.arange(d.skating.speed.shape[0]) + 0.5) / d.fps
        for f in range(d.skating.speed.shape[1]):
            col = ("#1f5fa8", "#d1344b", "#23935a", "#e07b12")[f % 4]
            ax.plot(t, d.skating.speed[:, f], lw=0.6, color=col, alpha=0.35)
            on = np.where(d.skating.contact[:, f], d.skating.speed[:, f], np.nan)
            ax.plot(t, on, lw=1.4, color=col, label=f"{d.foot_names[f]} at floor height")
        ax.set_ylabel("heights/s")
        ax.set_title(f"{d.name}: horizontal foot speed (bold: at floor height)", fontsize=10, loc="left")
        ax.legend(frameon=False, fontsize=8, loc="upper right")
    ax.set_xlabel("time (s)")
    fig.tight_layout()
    figs.append(("Foot skating", ("Horizontal speed of each foot; bold where the foot is within "
                 f"{CONTACT_TOLERANCE:g} figure heights of the floor, where it should be still."), _png_data_uri(fig)))
    # 3. Novelty over time.
    fig = Figure(figsize=(9, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    for k, d in enumerate(rep.dancers):
        ax.plot(d.grain_times, d.novelty, lw=1.2, color=DANCER_COLORS[k % len(DANCER_COLORS)], label=d.name)
    ax.axhline(rep.novelty_reference, color="#555555", ls="--", lw=1, label="one hop within a corpus take")
    ax.set_xlabel("grain start (s)")
    ax.set_ylabel("latent distance")
    ax.set_ylim(bottom=0)
    ax.legend(frameon=False)
    fig.tight_layout()
    figs.append(("Novelty", (f"Latent distance (scale {rep.scale}) of each rendered grain to its nearest corpus "
                 "grain: 0 is a replay of recorded movement."), _png_data_uri(fig)))
    # 4. Where in the corpus: the map with the render's grains.
    from engine.views.maps import draw_map

    fig = draw_map(corpus, rep.scale, method="pca", color="take",
                   render={d.name: d.latents for d in rep.dancers}, width=1000, height=720)
    figs.append(("Latent map", ("Every corpus grain (PCA of the latent codes, coloured by take, consecutive "
                 "grains joined) and the rendered grains on top, joined in time."), _png_data_uri(fig)))
    return figs


def _fmt(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}g}" if abs(x) < 1000 else f"{x:,.0f}"


def report_html(rep: Report, corpus: Corpus) -> str:
    """The report as one self-contained HTML page (figures embedded as base64 PNG)."""
    e = html.escape
    pct = [p for p in PERCENTILES]
    head = "".join(f"<th>{'max' if p == 100 else f'p{p:g}'}</th>" for p in pct)
    rows = [f"<tr><td>corpus takes</td>{''.join(f'<td>{_fmt(rep.corpus_speed[p])}</td>' for p in pct)}</tr>"]
    for d in rep.dancers:
        rows.append(f"<tr><td>{e(d.name)}</td>{''.join(f'<td>{_fmt(d.speed[p])}</td>' for p in pct)}</tr>")
    skate_rows = []
    if rep.corpus_skating is not None:
        c = rep.corpus_skating
        skate_rows.append(f"<tr><td>corpus takes</td><td>{c.contact_fraction:.0%}</td><td>{_fmt(c.mean)}</td>"
                          f"<td>{_fmt(c.p95)}</td><td>{_fmt(c.max)}</td></tr>")
    for d in rep.dancers:
        k = d.skating
        skate_rows.append(f"<tr><td>{e(d.name)}</td><td>{k.contact_fraction:.0%}</td><td>{_fmt(k.mean)}</td>"
                          f"<td>{_fmt(k.p95)}</td><td>{_fmt(k.max)}</td></tr>")
    nov_rows = []
    for d in rep.dancers:
        n = d.novelty
        vals = [np.median(n), np.percentile(n, 90), n.max()] if n.size else [0.0, 0.0, 0.0]
        nov_rows.append(f"<tr><td>{e(d.name)}</td><td>{n.size}</td>"
                        + "".join(f"<td>{_fmt(float(v))}</td>" for v in vals)
                        + f"<td>{_fmt(float(vals[0]) / rep.novelty_reference) if rep.novelty_reference else '-'}</td></tr>")
    if rep.stats:
        ev = max(1, int(rep.stats.get("lookups", 0)) + int(rep.stats.get("decodes", 0)))
        shares = (f"<p>{rep.stats.get('lookups', 0):,} lookups ({rep.stats.get('lookups', 0) / ev:.0%}), "
                  f"{rep.stats.get('decodes', 0):,} decodes ({rep.stats.get('decodes', 0) / ev:.0%}).</p>")
    else:
        shares = ("<p class=note>Not recorded: a rendered .bvh or .npz file does not say which grains were "
                  "looked up in the corpus and which were decoded by the model. <code>gdance render</code> prints "
                  "the counts when it renders.</p>")
    figs = "".join(f"<figure><h3>{e(t)}</h3><img alt=\"{e(t)}\" src=\"{uri}\"><figcaption>{e(c)}</figcaption></figure>"
                   for t, c, uri in _figures(rep, corpus))
    dancers = ", ".join(f"{e(d.name)} ({d.frames:,} frames at {d.fps:g} fps)" for d in rep.dancers)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>gdance report: {e(Path(rep.source).name)}</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 960px; margin: 2em auto; color: #222; padding: 0 1em; }}
table {{ border-collapse: collapse; margin: 0.5em 0 1em; }}
td, th {{ border-bottom: 1px solid #ddd; padding: 0.25em 0.8em; text-align: right; }}
td:first-child, th:first-child {{ text-align: left; }}
img {{ max-width: 100%; }} .note {{ color: #666; }} figcaption {{ color: #555; font-size: 0.9em; }}
</style></head><body>
<h1>Quality report: {e(Path(rep.source).name)}</h1>
<p>Corpus <code>{e(rep.corpus_name)}</code>, grain scale {e(rep.scale)}; dancers: {dancers}.
Speeds in figure heights per second (figure height {rep.height:.3g} file units).</p>
<h2>Seam smoothness: joint speed percentiles</h2>
<table id="speed"><tr><th></th>{head}</tr>{''.join(rows)}</table>
<h2>Foot skating: horizontal foot speed at floor height</h2>
<table id="skating"><tr><th></th><th>in contact</th><th>mean</th><th>p95</th><th>max</th></tr>{''.join(skate_rows)}</table>
<h2>Novelty: latent distance to the nearest corpus grain</h2>
<table id="novelty"><tr><th></th><th>grains</th><th>median</th><th>p90</th><th>max</th><th>median / hop</th></tr>{''.join(nov_rows)}</table>
<p class=note>"hop" = {_fmt(rep.novelty_reference)}, the median distance between consecutive grains of a corpus take.</p>
<h2>Lookup and decode shares</h2>
{shares}
{figs}
</body></html>
"""


def write_report(path: str | os.PathLike, rep: Report, corpus: Corpus) -> Path:
    """Write :func:`report_html` to ``path`` atomically."""
    from corpus.atomic import atomic_write_bytes

    atomic_write_bytes(path, report_html(rep, corpus).encode("utf-8"))
    return Path(path)
