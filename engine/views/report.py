"""Quality numbers of a rendered motion, their verdicts, and the self-contained HTML report.

Four questions a choreographer asks of a render, each answered by small pure functions
(all vectorized over frames x joints) and compared with the same measure over the corpus's
own takes, so every number has a reference and a verdict (:func:`verdicts`):

* **Seams** -- does the mix pop where grains overlap? :func:`joint_speeds` (world positions
  by forward kinematics, figure heights per second) and their :func:`speed_percentiles`. A
  seam pop is a speed no recording reaches: p99.9 beyond :data:`LIMIT` x the corpus's is
  ``TOO FAST``.
* **Foot skating** -- does a planted foot slide? :func:`foot_skating`: the horizontal speed
  of each foot joint (:func:`foot_joints`) on the frames where it is at floor height (the
  lowest height the foot reaches without being below the floor, plus
  :data:`CONTACT_TOLERANCE` figure heights). A mean beyond :data:`LIMIT` x the corpus's is
  ``SKATES``.
* **Floor** -- does the body sink into the floor? :func:`floor_penetration`: the frames where
  any joint is below the floor (height 0) by more than :data:`PENETRATION_TOLERANCE` figure
  heights; such a joint is in the floor, never in contact with it. The recordings never
  are: any such frame is ``BELOW FLOOR``.
* **Novelty** -- is it new movement or a replay? The rendered motion is cut into grains the
  way the corpus was (:func:`~engine.views.encoding.encode_motion`) and :func:`nearest_distances`
  gives each grain's latent distance to its nearest corpus grain: ~0 for a replay of a take
  (``REPLAY``, under :data:`REPLAY_HOPS` hops); a median beyond :data:`LIMIT` x the distance at
  which the corpus's grains lie from the other takes' is ``TOO FAR`` from anything recorded.
  By default both the render and the corpus are encoded with the plain encoder (no
  encode-time refinement): 20-50x faster, and a replay is still exactly 0 because both sides
  are encoded the same way (``refine_steps=None`` uses the stored, refined latents instead).

The corpus's own figures are computed once per corpus file and kept beside it
(:func:`corpus_reference`; ``.NAME.h5.report-v1-HASH.npz``, keyed by the file's SHA-256, or in
the user cache folder when the corpus folder is read-only).

A rendered BVH or ``.npz`` does not record which grains were looked up or decoded, so the
lookup/decode shares are only reported when the caller passes them (``stats``).
"""

from __future__ import annotations

import base64
import hashlib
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
    "LIMIT",
    "PENETRATION_TOLERANCE",
    "PERCENTILES",
    "REPLAY_HOPS",
    "CorpusReference",
    "FloorStats",
    "Report",
    "SkateStats",
    "Verdict",
    "build_report",
    "corpus_reference",
    "floor_penetration",
    "foot_joints",
    "foot_skating",
    "joint_speeds",
    "nearest_distances",
    "report_html",
    "report_json",
    "speed_percentiles",
    "summary_lines",
    "verdicts",
    "write_report",
]

#: A foot is "at floor height" while it is within this many figure heights of the lowest
#: height it reaches (0.025 of the 1.22 m CMU figure = 3 cm: an ankle joint with the heel
#: down, not a lifted foot).
CONTACT_TOLERANCE = 0.025
#: A joint lower than this many figure heights below the floor (height 0) is in the floor
#: (0.01 of the CMU figure = 1.2 cm: rounding and mixing, not a body through the boards).
PENETRATION_TOLERANCE = 0.01
#: A render's joint speed p99.9, foot skating mean and novelty median may reach this many
#: times the corpus's own figure before the verdict says so.
LIMIT = 1.5
#: A median novelty under this many hops (the median latent distance between consecutive
#: grains of a corpus take) is a replay of recorded movement.
REPLAY_HOPS = 0.1
#: Percentiles of joint speed the report lists.
PERCENTILES = (50.0, 90.0, 99.0, 99.9, 100.0)
#: Version of what the reference file beside a corpus holds (a new one is computed when it changes).
REFERENCE_VERSION = 1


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


# --- feet and floor -----------------------------------------------------------------------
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
    horizontal speed of each foot, ``contact`` ``(F - 1, K)`` bool; ``floor`` (file units):
    the height contact is measured from.
    """

    contact_fraction: float
    mean: float
    p95: float
    max: float
    floor: float
    speed: np.ndarray = field(repr=False)
    contact: np.ndarray = field(repr=False)


def foot_skating(positions: np.ndarray, feet: np.ndarray, fps: float, height: float = 1.0,
                 floor: float | None = None, tolerance: float = CONTACT_TOLERANCE, up_axis: int = 1,
                 ground: float = 0.0, penetration: float = PENETRATION_TOLERANCE) -> SkateStats:
    """Horizontal speed of the feet while they are at floor height.

    Parameters
    ----------
    positions : ``(F, J, 3)`` world joint positions, file units.
    feet : ``(K,)`` indices of the foot joints (:func:`foot_joints`).
    fps : frames per second. height : figure height (file units): speeds are in heights/s.
    floor : height contact is measured from, file units (default: the lowest height any foot
        reaches while not below the floor).
    tolerance : contact band above ``floor``, in figure heights.
    ground, penetration : a foot lower than ``ground - penetration`` figure heights is in the
        floor (:func:`floor_penetration`): never in contact, and not the floor's height.
    """
    p = np.asarray(positions, dtype=np.float64)[:, np.asarray(feet, dtype=np.int64)]  # (F, K, 3)
    if p.shape[1] == 0:
        raise GdanceError("no foot joints (no joint name contains 'foot' or 'toe')")
    up = p[..., up_axis]
    above = up >= ground - penetration * height
    if floor is None:
        floor = float(up[above].min()) if above.any() else float(ground)
    near = above & (up <= float(floor) + tolerance * height)
    contact = near[1:] & near[:-1]  # (F - 1, K)
    horiz = np.delete(np.diff(p, axis=0), up_axis, axis=-1)
    speed = np.linalg.norm(horiz, axis=-1) * (fps / height)
    return _skate_stats(speed, contact, float(floor))


def _skate_stats(speed: np.ndarray, contact: np.ndarray, floor: float) -> SkateStats:
    on = speed[contact]
    if on.size == 0:
        return SkateStats(float(contact.mean()) if contact.size else 0.0, 0.0, 0.0, 0.0, floor, speed, contact)
    return SkateStats(float(contact.mean()), float(on.mean()), float(np.percentile(on, 95)), float(on.max()),
                      floor, speed, contact)


@dataclass(frozen=True)
class FloorStats:
    """Floor penetration of one motion: ``frames`` with any joint more than the tolerance
    below the floor, their ``fraction`` of all frames, ``depth`` the deepest a joint goes
    (figure heights below the floor; 0 when none goes below), ``joints`` the names of the
    joints that do (most frames first) and ``below`` ``(F,)`` bool per frame."""

    frames: int
    fraction: float
    depth: float
    joints: list[str]
    below: np.ndarray = field(repr=False)


def floor_penetration(positions: np.ndarray, height: float = 1.0, names: Sequence[str] | None = None,
                      floor: float = 0.0, tolerance: float = PENETRATION_TOLERANCE, up_axis: int = 1) -> FloorStats:
    """Frames where a joint of ``positions`` ``(F, J, 3)`` (file units) is below the floor
    (height ``floor``, file units) by more than ``tolerance`` figure heights (``height``
    file units). ``names``: joint names for :attr:`FloorStats.joints` (default: indices)."""
    p = np.asarray(positions, dtype=np.float64)
    if p.shape[0] == 0:
        return FloorStats(0, 0.0, 0.0, [], np.zeros(0, bool))
    depth = (float(floor) - p[..., up_axis]) / height  # (F, J), > 0 below the floor
    under = depth > tolerance
    below = under.any(axis=1)
    per_joint = under.sum(axis=0)
    order = np.argsort(-per_joint, kind="stable")
    joints = [str(names[j]) if names is not None else str(int(j)) for j in order if per_joint[j] > 0]
    n = int(below.sum())
    return FloorStats(n, n / p.shape[0], float(depth.max()) if n else 0.0, joints, below)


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


def _between_takes(latents: np.ndarray, takes: np.ndarray, most: int = 20_000) -> np.ndarray:
    """Distance from each grain (at most ``most`` of them, evenly spaced) to the nearest grain
    of another take: how far recorded movement lies from the rest of the corpus. Empty for a
    corpus of one take."""
    z = np.asarray(latents, dtype=np.float64)
    takes = np.asarray(takes)
    if z.shape[0] == 0 or np.unique(takes).size < 2:
        return np.zeros(0)
    q = np.arange(len(z)) if len(z) <= most else np.linspace(0, len(z) - 1, most).astype(np.int64)
    zz = np.einsum("nd,nd->n", z, z)
    out = np.empty(len(q))
    for i in range(0, len(q), 1024):
        qi = q[i:i + 1024]
        d2 = zz[qi, None] - 2 * z[qi] @ z.T + zz[None]
        d2[takes[qi][:, None] == takes[None]] = np.inf
        out[i:i + 1024] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


def _hop(latents: np.ndarray, takes: np.ndarray) -> float:
    """Median latent distance between consecutive grains of a take (one hop of real movement)."""
    same = takes[1:] == takes[:-1]
    step = np.linalg.norm(np.diff(np.asarray(latents, dtype=np.float64), axis=0), axis=1)[same]
    return float(np.median(step)) if step.size else 0.0


# --- the corpus's own figures -------------------------------------------------------------
@dataclass
class CorpusReference:
    """What the report compares a render with: the same measures over the corpus's takes.

    ``speed``: :func:`speed_percentiles` of every joint speed of every take; ``speeds`` the
    values; ``skating``: :class:`SkateStats` over every take (``None`` without foot joints;
    ``floor`` NaN); ``floor``: :class:`FloorStats` over every take. For one ``scale``, in the
    ``encoding`` the report uses (``"plain"``: the encoder alone; ``"refined"``: the corpus's
    stored latents): ``latents`` ``(N, D)``, ``hop`` (median distance between consecutive
    grains of a take) and ``between_takes`` (median distance of a grain to the nearest grain of
    another take; NaN for a corpus of one take).
    """

    speed: dict[float, float]
    speeds: np.ndarray = field(repr=False)
    skating: SkateStats | None = None
    floor: FloorStats | None = None
    scale: str = ""
    encoding: str = "plain"
    latents: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32), repr=False)
    hop: float = 0.0
    between_takes: float = float("nan")


def _positions(motion: Motion) -> np.ndarray:
    return fk_motion(motion.copy(rotations=motion.rotations.astype(np.float64),
                                 root_positions=motion.root_positions.astype(np.float64)))


def _motion_reference(corpus: Corpus) -> tuple:
    """(speed percentiles, speeds, skating, floor) over every take of ``corpus``."""
    height = figure_height(corpus.skeleton)
    feet = foot_joints(corpus.skeleton.names)
    speeds, sk_speed, sk_contact, below, depth, joints = [], [], [], [], 0.0, []
    for t in range(len(corpus.takes)):
        pos = _positions(corpus.motion(t))
        speeds.append(joint_speeds(pos, corpus.fps, height).ravel())
        if feet.size:
            sk = foot_skating(pos, feet, corpus.fps, height)
            sk_speed.append(sk.speed.ravel())
            sk_contact.append(sk.contact.ravel())
        fl = floor_penetration(pos, height, corpus.skeleton.names)
        below.append(fl.below)
        depth = max(depth, fl.depth)
        joints += [j for j in fl.joints if j not in joints]
    all_speeds = np.concatenate(speeds) if speeds else np.zeros(0)
    skating = _skate_stats(np.concatenate(sk_speed), np.concatenate(sk_contact), float("nan")) if sk_speed else None
    b = np.concatenate(below) if below else np.zeros(0, bool)
    floor = FloorStats(int(b.sum()), float(b.mean()) if b.size else 0.0, depth, joints, b)
    return speed_percentiles(all_speeds), all_speeds, skating, floor


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _reference_paths(corpus: Corpus) -> list[Path]:
    """Where the reference file of ``corpus`` may be: beside it, then in the user cache folder."""
    if corpus.path is None or not Path(corpus.path).is_file():
        return []
    path = Path(corpus.path)
    sha = corpus.cached(("report.sha256",), lambda: _file_sha256(path))
    name = f"{path.name}.report-v{REFERENCE_VERSION}-{sha[:16]}.npz"
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gdance"
    return [path.parent / f".{name}", cache / name]


def _reference_arrays(corpus: Corpus) -> dict[str, np.ndarray]:
    """The arrays of the reference file (empty when there is none or it cannot be read)."""
    for p in _reference_paths(corpus):
        try:
            with np.load(p, allow_pickle=False) as f:
                return {k: f[k] for k in f.files}
        except (OSError, ValueError, KeyError, EOFError):
            continue
    return {}


def _store_reference(corpus: Corpus, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as the reference file (beside the corpus, else the user cache; stale
    reference files of the same corpus name beside it are removed). Never fails: without a
    writable place the figures are simply computed again next time."""
    from corpus.atomic import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    for p in _reference_paths(corpus):
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(p, buf.getvalue())
        except OSError:
            continue
        stem = p.name.split(".report-")[0]
        for old in p.parent.glob(f"{stem}.report-v*.npz"):
            if old != p:
                try:
                    old.unlink()
                except OSError:
                    pass
        return


def corpus_reference(corpus: Corpus, scale: str | None = None, refine: bool = False) -> CorpusReference:
    """The corpus's own figures for the report (:class:`CorpusReference`), at ``scale``.

    The latent part (``refine=False``: every corpus grain encoded with the plain encoder,
    seconds; and the between-takes distances) is read from the reference file beside the
    corpus when it is there and computed and written there otherwise; the motion part (joint
    speeds, skating and floor of every take: forward kinematics, a fraction of a second) is
    computed. Both are kept on the corpus object (:meth:`Corpus.cached`).
    """
    s = corpus.scale(scale)
    speed, speeds, skating, floor = corpus.cached(("report.motion",), lambda: _motion_reference(corpus))
    encoding = "refined" if refine else "plain"

    def latent_part() -> tuple[np.ndarray, np.ndarray]:
        key_z, key_b = f"latents.{encoding}.{s.name}", f"between.{encoding}.{s.name}"
        arrays = _reference_arrays(corpus)
        if key_b in arrays and (refine or key_z in arrays):
            return (s.latents if refine else arrays[key_z]), arrays[key_b]
        if refine:
            z = s.latents
        else:
            z = corpus.model(s.name).encode(corpus.grain_features(s.name, np.arange(len(s))), refine_steps=0)
            arrays[key_z] = np.asarray(z, np.float32)
        arrays[key_b] = _between_takes(z, s.take)
        _store_reference(corpus, arrays)
        return z, arrays[key_b]

    z, between = corpus.cached(("report.latents", s.name, encoding), latent_part)
    return CorpusReference(speed, speeds, skating, floor, s.name, encoding, np.asarray(z, np.float32),
                           _hop(z, s.take), float(np.median(between)) if between.size else float("nan"))


# --- verdicts -----------------------------------------------------------------------------
#: What each failing verdict says.
_FAIL = {"speed": "TOO FAST", "skating": "SKATES", "floor": "BELOW FLOOR", "novelty": "TOO FAR"}


@dataclass(frozen=True)
class Verdict:
    """One measure of one dancer against the corpus's own figure.

    ``measure``: ``speed`` (joint speed p99.9, heights/s), ``skating`` (mean horizontal foot
    speed at floor height, heights/s), ``floor`` (share of frames with a joint below the
    floor) or ``novelty`` (median latent distance to the nearest corpus grain). ``value`` the
    dancer's, ``reference`` the corpus's, ``limit`` the most ``value`` may be; ``status``
    ``OK``, ``REPLAY`` (novelty under :data:`REPLAY_HOPS` hops: recorded movement, not a
    fault) or the failure (``TOO FAST``, ``SKATES``, ``BELOW FLOOR``, ``TOO FAR``); ``text``
    one line that says all of it.
    """

    measure: str
    value: float
    reference: float
    limit: float
    status: str
    text: str

    @property
    def ok(self) -> bool:
        return self.status in ("OK", "REPLAY")


def _g(x: float) -> str:
    return f"{x:.3g}"


def verdicts(d: DancerReport, ref: CorpusReference) -> list[Verdict]:
    """The four verdicts of one dancer (:class:`Verdict`), in the order speed, skating, floor, novelty."""
    out = []
    v, r = d.speed[99.9], ref.speed[99.9]
    st = "OK" if v <= LIMIT * r else _FAIL["speed"]
    out.append(Verdict("speed", v, r, LIMIT * r, st,
                       f"joint speed p99.9 {_g(v)} heights/s: {st} (corpus {_g(r)}; limit {LIMIT:g}x)"))
    k = d.skating
    if ref.skating is not None:
        r = ref.skating.mean
        st = "OK" if k.mean <= LIMIT * r else _FAIL["skating"]
        out.append(Verdict("skating", k.mean, r, LIMIT * r, st,
                           f"foot skating {_g(k.mean)} heights/s mean at floor height ({k.contact_fraction:.0%} "
                           f"of steps): {st} (corpus {_g(r)}; limit {LIMIT:g}x)"))
    f, rf = d.floor, ref.floor
    r = rf.fraction if rf is not None else 0.0
    st = "OK" if f.fraction <= LIMIT * r else _FAIL["floor"]
    where = (f"{f.frames:,} frames below ({f.fraction:.1%}), deepest {_g(f.depth)} heights "
             f"({', '.join(f.joints[:3])}{', ...' if len(f.joints) > 3 else ''})" if f.frames else "no frame below")
    corpus_txt = f"{rf.frames:,} frames" if rf is not None and rf.frames else "none"
    out.append(Verdict("floor", f.fraction, r, LIMIT * r, st,
                       f"floor: {where}: {st} (corpus: {corpus_txt}; tolerance {PENETRATION_TOLERANCE:g} heights)"))
    n = float(np.median(d.novelty)) if d.novelty.size else 0.0
    hops = n / ref.hop if ref.hop else float("nan")
    r = ref.between_takes
    limit = LIMIT * r if np.isfinite(r) else float("inf")
    st = "REPLAY" if hops < REPLAY_HOPS else ("OK" if n <= limit else _FAIL["novelty"])
    out.append(Verdict("novelty", n, r, limit, st,
                       f"novelty median {_g(n)} ({_g(hops)} hops): {st} (corpus grains lie {_g(r)} from the "
                       f"other takes'; limit {LIMIT:g}x)"))
    return out


# --- the report ---------------------------------------------------------------------------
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
    floor: FloorStats | None = None
    verdicts: list[Verdict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(v.ok for v in self.verdicts)


@dataclass
class Report:
    """Everything :func:`report_html` shows: the dancers' numbers and verdicts and the
    corpus's own figures (``reference``, :class:`CorpusReference`)."""

    source: str
    corpus_name: str
    scale: str
    height: float
    dancers: list[DancerReport]
    reference: CorpusReference
    stats: dict | None = None
    #: two dancers' relation against the corpus's recorded couples (:func:`duet_relation`), else None
    duet: dict | None = None

    @property
    def corpus_speed(self) -> dict[float, float]:
        return self.reference.speed

    @property
    def corpus_speeds(self) -> np.ndarray:
        return self.reference.speeds

    @property
    def corpus_skating(self) -> SkateStats | None:
        return self.reference.skating

    @property
    def novelty_reference(self) -> float:
        """One hop of real movement: the median latent distance between consecutive grains of a take."""
        return self.reference.hop

    @property
    def ok(self) -> bool:
        return all(d.ok for d in self.dancers)


def duet_relation(dancers: dict[str, Motion], corpus: Corpus, height: float) -> dict:
    """Hip distance and relative facing of a render's two dancers (:mod:`corpus.duet`) beside
    the same for the corpus's recorded couples (``recorded``: None when it holds none)."""
    from corpus import quat
    from corpus.duet import couple_relation, pair_relation, relation_summary

    (na, a), (nb, b) = dancers.items()
    yaw = lambda m: quat.yaw(m.rotations[:, 0].astype(np.float64))  # noqa: E731
    d, f = pair_relation(a.root_positions, yaw(a), b.root_positions, yaw(b))
    names, rd, rf = corpus.cached("report.couples", lambda: couple_relation(corpus))
    return {"dancers": [na, nb], "render": relation_summary(d, f, height),
            "recorded": relation_summary(rd, rf, height) if names else None, "recorded_couples": names}


def build_report(path: str | os.PathLike, corpus: Corpus, scale: str | None = None,
                 stats: dict | None = None, refine: bool = False) -> Report:
    """Measure every dancer of the render at ``path`` against ``corpus`` (module doc).

    ``refine``: encode the render's grains with the model's encode-time refinement and compare
    them with the corpus's stored latents (minutes for a long render) instead of the plain
    encoder on both sides (the default).
    """
    dancers = read_render(path)
    s = corpus.scale(scale)
    height = figure_height(corpus.skeleton)
    ref = corpus_reference(corpus, s.name, refine=refine)
    if refine:
        index = corpus.index(s.name)
    else:
        from corpus.index import GrainIndex

        index = corpus.cached(("report.index", s.name), lambda: GrainIndex(ref.latents, takes=s.take))
    out = []
    for name, m in dancers.items():
        feet = foot_joints(m.skeleton.names)
        if feet.size == 0:
            raise GdanceError(f"dancer {name!r} has no foot joints (no joint name contains 'foot' or 'toe')",
                              str(path))
        pos = _positions(m)
        speeds = joint_speeds(pos, m.fps, height)
        z, times = encode_motion(corpus, m, s.name, refine_steps=None if refine else 0)
        nov = nearest_distances(z, index=index)
        d = DancerReport(name, m.num_frames, float(m.fps), speed_percentiles(speeds),
                         foot_skating(pos, feet, m.fps, height), nov, times, z,
                         [m.skeleton.names[i] for i in feet], speeds,
                         floor_penetration(pos, height, m.skeleton.names))
        d.verdicts = verdicts(d, ref)
        out.append(d)
    corpus_label = "default" if corpus.path is not None and Path(corpus.path).name == "default.h5" else str(corpus.path)
    duet = duet_relation(dancers, corpus, height) if len(dancers) == 2 else None
    return Report(str(path), corpus_label, s.name, height, out, ref, stats, duet)


def summary_lines(rep: Report) -> list[str]:
    """What ``gdance report`` prints: a line per dancer with its overall verdict, then one per measure."""
    lines = []
    for d in rep.dancers:
        bad = [v.status for v in d.verdicts if not v.ok]
        lines.append(f"{d.name}: {'OK' if not bad else ', '.join(bad)}")
        lines += [f"  {v.text}" for v in d.verdicts]
    if rep.duet is not None:
        r, rec = rep.duet["render"], rep.duet["recorded"]
        a, b = rep.duet["dancers"]

        def both(key: str, unit: str, fmt: str = ".2f") -> str:
            mine = f"{r[key]:{fmt}}{unit}"
            return mine + ("" if rec is None else f" (recorded couples {rec[key]:{fmt}}{unit})")

        lines.append(f"duet {a} + {b}:" + ("" if rec is not None else
                                            " (the corpus holds no couple recorded together to compare with)"))
        lines.append(f"  hip distance median {both('distance_p50', ' heights')}, 10-90% "
                     f"{r['distance_p10']:.2f}..{r['distance_p90']:.2f}" + ("" if rec is None else
                     f" (recorded {rec['distance_p10']:.2f}..{rec['distance_p90']:.2f})"))
        lines.append(f"  relative facing median {both('facing_p50', ' deg', '.0f')}, face to face "
                     f"{both('face_to_face', '', '.0%')} of the frames")
    return lines


def _r(x: float, digits: int = 6) -> float | None:
    x = float(x)
    return round(x, digits) if np.isfinite(x) else None


def report_json(rep: Report) -> dict:
    """The report's numbers and verdicts as a JSON-ready dict (``gdance report --json``)."""
    ref = rep.reference

    def pct(p: dict[float, float]) -> dict[str, float]:
        return {("max" if q == 100 else f"p{q:g}"): _r(v) for q, v in p.items()}

    def skate(k: SkateStats | None) -> dict | None:
        return None if k is None else {"contact_fraction": _r(k.contact_fraction), "mean": _r(k.mean),
                                       "p95": _r(k.p95), "max": _r(k.max)}

    def floor(f: FloorStats | None) -> dict | None:
        return None if f is None else {"frames": f.frames, "fraction": _r(f.fraction), "depth": _r(f.depth),
                                       "joints": list(f.joints)}

    dancers = []
    for d in rep.dancers:
        n = d.novelty
        dancers.append({
            "name": d.name, "frames": d.frames, "fps": d.fps, "ok": d.ok,
            "joint_speed": pct(d.speed), "skating": skate(d.skating), "floor": floor(d.floor),
            "novelty": {"grains": int(n.size), "median": _r(np.median(n)) if n.size else 0.0,
                        "p90": _r(np.percentile(n, 90)) if n.size else 0.0, "max": _r(n.max()) if n.size else 0.0},
            "verdicts": [{"measure": v.measure, "value": _r(v.value), "reference": _r(v.reference),
                          "limit": _r(v.limit), "status": v.status, "ok": v.ok, "text": v.text}
                         for v in d.verdicts],
        })
    return {
        "source": rep.source, "corpus": rep.corpus_name, "scale": rep.scale, "figure_height": _r(rep.height),
        "ok": rep.ok, "limit": LIMIT, "penetration_tolerance": PENETRATION_TOLERANCE,
        "corpus_reference": {"joint_speed": pct(ref.speed), "skating": skate(ref.skating), "floor": floor(ref.floor),
                             "novelty_encoding": ref.encoding, "hop": _r(ref.hop),
                             "between_takes": _r(ref.between_takes)},
        "dancers": dancers,
        "stats": rep.stats,
        "duet": None if rep.duet is None else {
            **rep.duet, "render": {k: _r(v) for k, v in rep.duet["render"].items()},
            "recorded": None if rep.duet["recorded"] is None else {k: _r(v) for k, v in rep.duet["recorded"].items()}},
    }


# --- HTML ---------------------------------------------------------------------------------
def _png_data_uri(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _margins(fig, top: float = 0.15, bottom: float = 0.55, gap: float = 0.5) -> None:
    """Fixed margins in inches (what ``tight_layout`` finds for these figures, without the extra
    drawing pass it costs): room for the y labels on the left, titles on top, the x label below."""
    w, h = fig.get_size_inches()
    rows = len(fig.axes)
    fig.subplots_adjust(left=0.85 / w, right=1 - 0.15 / w, top=1 - top / h, bottom=bottom / h,
                        hspace=gap / max((h - top - bottom - gap * (rows - 1)) / max(rows, 1), 1e-3))


def _figures(rep: Report, corpus: Corpus) -> list[tuple[str, str, str]]:
    """(title, caption, data URI) of each figure."""
    from matplotlib.figure import Figure

    from engine.views.figures import DANCER_COLORS

    figs = []
    ref = rep.reference
    # 1. Joint speed distribution vs the corpus (histograms of counts: the bins are computed once).
    fig = Figure(figsize=(9, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    top = max(float(ref.speeds.max()) if ref.speeds.size else 0.0,
              *(float(d.speeds.max()) if d.speeds.size else 0.0 for d in rep.dancers))
    bins = np.linspace(0, top * 1.02 + 1e-9, 80)

    def density(x: np.ndarray) -> np.ndarray:
        h, _ = np.histogram(x, bins=bins)
        return h / max(1, x.size) / np.diff(bins)

    ax.stairs(density(ref.speeds), bins, fill=True, color="#cccccc", label="corpus takes")
    for k, d in enumerate(rep.dancers):
        ax.stairs(density(d.speeds.ravel()), bins, lw=1.6, color=DANCER_COLORS[k % len(DANCER_COLORS)],
                  label=f"{d.name}")
    ax.axvline(ref.speed[99.9], color="#555555", ls="--", lw=1, label="corpus 99.9th percentile")
    ax.set_yscale("log")
    ax.set_xlabel("joint speed (figure heights per second)")
    ax.set_ylabel("density (log)")
    ax.legend(frameon=False)
    _margins(fig)
    figs.append(("Joint speeds", ("Distribution of every joint's frame-to-frame speed; a seam pop shows as "
                 "speeds to the right of anything the corpus reaches."), _png_data_uri(fig)))
    # 2. Joint speed over time: where the pops are.
    n = len(rep.dancers)
    fig = Figure(figsize=(9, 1.2 + 1.5 * n))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    p999 = ref.speed[99.9]
    for k, (ax, d) in enumerate(zip(axes, rep.dancers)):
        fastest = d.speeds.max(axis=1) if d.speeds.size else np.zeros(0)
        t = (np.arange(fastest.size) + 1.0) / d.fps
        ax.plot(t, fastest, lw=0.7, color=DANCER_COLORS[k % len(DANCER_COLORS)])
        over = fastest > LIMIT * p999
        if over.any():
            ax.plot(t[over], fastest[over], "o", ms=3, color="#d1344b", label=f"beyond {LIMIT:g}x")
        ax.axhline(p999, color="#555555", ls="--", lw=1, label="corpus p99.9")
        ax.axhline(LIMIT * p999, color="#d1344b", ls=":", lw=1, label=f"limit ({LIMIT:g}x)")
        if d.floor is not None and d.floor.frames:
            below = d.floor.below
            ax.fill_between(np.arange(below.size) / d.fps, 0, 1, where=below, color="#e07b12", alpha=0.25,
                            transform=ax.get_xaxis_transform(), lw=0, label="a joint below the floor")
        ax.set_ylim(bottom=0)
        ax.set_ylabel("heights/s")
        ax.set_title(f"{d.name}: fastest joint per frame", fontsize=10, loc="left")
        ax.legend(frameon=False, fontsize=8, loc="upper right", ncol=4)
    axes[-1].set_xlabel("time (s)")
    _margins(fig, top=0.35, gap=0.65)
    figs.append(("Joint speed over time", ("The fastest joint's speed at every frame, against the corpus's 99.9th "
                 f"percentile (dashed) and the {LIMIT:g}x limit (dotted): a pop is a spike, red where it passes the "
                 "limit; frames where a joint is below the floor are shaded."), _png_data_uri(fig)))
    # 3. Foot speed over time with contact.
    fig = Figure(figsize=(9, 1.9 + 1.6 * n))
    for k, d in enumerate(rep.dancers):
        ax = fig.add_subplot(n, 1, k + 1)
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
    _margins(fig, top=0.35, gap=0.65)
    figs.append(("Foot skating", ("Horizontal speed of each foot; bold where the foot is within "
                 f"{CONTACT_TOLERANCE:g} figure heights of the floor, where it should be still."), _png_data_uri(fig)))
    # 4. Novelty over time.
    fig = Figure(figsize=(9, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    for k, d in enumerate(rep.dancers):
        ax.plot(d.grain_times, d.novelty, lw=1.2, color=DANCER_COLORS[k % len(DANCER_COLORS)], label=d.name)
    ax.axhline(ref.hop, color="#555555", ls="--", lw=1, label="one hop within a corpus take")
    if np.isfinite(ref.between_takes):
        ax.axhline(LIMIT * ref.between_takes, color="#d1344b", ls=":", lw=1,
                   label=f"limit ({LIMIT:g}x the corpus's distance between takes)")
    ax.set_xlabel("grain start (s)")
    ax.set_ylabel("latent distance")
    ax.set_ylim(0, 1.4 * max([LIMIT * ref.between_takes if np.isfinite(ref.between_takes) else 0.0, ref.hop]
                             + [float(d.novelty.max()) for d in rep.dancers if d.novelty.size]) + 1e-9)
    ax.legend(frameon=False, fontsize=8, ncol=3, loc="upper left")
    _margins(fig)
    figs.append(("Novelty", (f"Latent distance (scale {rep.scale}, {ref.encoding} encoder) of each rendered grain "
                 "to its nearest corpus grain: 0 is a replay of recorded movement."), _png_data_uri(fig)))
    # 5. Where in the corpus: the map with the render's grains.
    from engine.views.maps import draw_map

    fig = draw_map(corpus, rep.scale, method="pca", color="take", render={d.name: d.latents for d in rep.dancers},
                   width=1000, height=720, latents=ref.latents)
    figs.append(("Latent map", ("Every corpus grain (PCA of the latent codes, coloured by take, consecutive "
                 "grains joined) and the rendered grains on top, joined in time."), _png_data_uri(fig)))
    return figs


def _fmt(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}g}" if abs(x) < 1000 else f"{x:,.0f}"


def report_html(rep: Report, corpus: Corpus) -> str:
    """The report as one self-contained HTML page (figures embedded as base64 PNG)."""
    e = html.escape
    ref = rep.reference
    pct = [p for p in PERCENTILES]
    head = "".join(f"<th>{'max' if p == 100 else f'p{p:g}'}</th>" for p in pct)
    rows = [f"<tr><td>corpus takes</td>{''.join(f'<td>{_fmt(ref.speed[p])}</td>' for p in pct)}</tr>"]
    for d in rep.dancers:
        rows.append(f"<tr><td>{e(d.name)}</td>{''.join(f'<td>{_fmt(d.speed[p])}</td>' for p in pct)}</tr>")
    verdict_rows = []
    for d in rep.dancers:
        cells = "".join(f"<td class=\"{'ok' if v.ok else 'bad'}\">{e(v.text)}</td>" for v in d.verdicts)
        verdict_rows.append(f"<tr><td>{e(d.name)}</td>{cells}</tr>")
    measures = "".join(f"<th>{m}</th>" for m in ("seams", "foot skating", "floor", "novelty"))
    skate_rows = []
    if ref.skating is not None:
        c = ref.skating
        skate_rows.append(f"<tr><td>corpus takes</td><td>{c.contact_fraction:.0%}</td><td>{_fmt(c.mean)}</td>"
                          f"<td>{_fmt(c.p95)}</td><td>{_fmt(c.max)}</td></tr>")
    for d in rep.dancers:
        k = d.skating
        skate_rows.append(f"<tr><td>{e(d.name)}</td><td>{k.contact_fraction:.0%}</td><td>{_fmt(k.mean)}</td>"
                          f"<td>{_fmt(k.p95)}</td><td>{_fmt(k.max)}</td></tr>")
    floor_rows = []
    for label, f in [("corpus takes", ref.floor)] + [(d.name, d.floor) for d in rep.dancers]:
        if f is None:
            continue
        floor_rows.append(f"<tr><td>{e(label)}</td><td>{f.frames:,}</td><td>{f.fraction:.1%}</td>"
                          f"<td>{_fmt(f.depth)}</td><td>{e(', '.join(f.joints)) or '-'}</td></tr>")
    nov_rows = []
    for d in rep.dancers:
        n = d.novelty
        vals = [np.median(n), np.percentile(n, 90), n.max()] if n.size else [0.0, 0.0, 0.0]
        nov_rows.append(f"<tr><td>{e(d.name)}</td><td>{n.size}</td>"
                        + "".join(f"<td>{_fmt(float(v))}</td>" for v in vals)
                        + f"<td>{_fmt(float(vals[0]) / ref.hop) if ref.hop else '-'}</td></tr>")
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
    encoder = ("the plain encoder on both sides (no encode-time refinement)" if ref.encoding == "plain"
               else "the model's encode-time refinement, against the corpus's stored latents")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>gdance report: {e(Path(rep.source).name)}</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 960px; margin: 2em auto; color: #222; padding: 0 1em; }}
table {{ border-collapse: collapse; margin: 0.5em 0 1em; }}
td, th {{ border-bottom: 1px solid #ddd; padding: 0.25em 0.8em; text-align: right; }}
td:first-child, th:first-child {{ text-align: left; }}
#verdicts td {{ text-align: left; font-size: 0.9em; }} td.ok {{ color: #1d6b3a; }} td.bad {{ color: #b3142c; font-weight: bold; }}
img {{ max-width: 100%; }} .note {{ color: #666; }} figcaption {{ color: #555; font-size: 0.9em; }}
</style></head><body>
<h1>Quality report: {e(Path(rep.source).name)}</h1>
<p>Corpus <code>{e(rep.corpus_name)}</code>, grain scale {e(rep.scale)}; dancers: {dancers}.
Speeds in figure heights per second (figure height {rep.height:.3g} file units).</p>
<h2>Verdicts</h2>
<table id="verdicts"><tr><th></th>{measures}</tr>{''.join(verdict_rows)}</table>
<p class=note>Each measure against the corpus's own takes: joint speed p99.9 and foot skating may reach
{LIMIT:g}x the corpus's, no joint may go below the floor by more than {PENETRATION_TOLERANCE:g} figure heights
(the recordings never do), and the median novelty may reach {LIMIT:g}x the median distance of a corpus grain
to the nearest grain of another take; under {REPLAY_HOPS:g} hops it is a replay.</p>
<h2>Seam smoothness: joint speed percentiles</h2>
<table id="speed"><tr><th></th>{head}</tr>{''.join(rows)}</table>
<h2>Foot skating: horizontal foot speed at floor height</h2>
<table id="skating"><tr><th></th><th>in contact</th><th>mean</th><th>p95</th><th>max</th></tr>{''.join(skate_rows)}</table>
<h2>Floor: joints below it</h2>
<table id="floor"><tr><th></th><th>frames</th><th>share</th><th>deepest (heights)</th><th>joints</th></tr>{''.join(floor_rows)}</table>
<h2>Novelty: latent distance to the nearest corpus grain</h2>
<table id="novelty"><tr><th></th><th>grains</th><th>median</th><th>p90</th><th>max</th><th>median / hop</th></tr>{''.join(nov_rows)}</table>
<p class=note>Encoded with {encoder}. "hop" = {_fmt(ref.hop)}, the median distance between consecutive
grains of a corpus take; a corpus grain lies {_fmt(ref.between_takes)} (median) from the nearest grain of
another take.</p>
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
