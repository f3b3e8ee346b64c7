"""Building a corpus from recordings and one model per grain scale, and adding recordings to one.

A build reads every recording, stores each joint per frame only where some take animates
it, encodes the grains of every scale with that scale's model and computes their
descriptors; :func:`add_takes` encodes only the new takes with the corpus's own models.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from .. import quat
from ..catalog import DESCRIPTOR_NAMES
from ..errors import CorpusError
from ..grains import DEFAULT_TRIM_START, Features, grain_starts
from ..motion import Skeleton
from ..progress import progress_bar
from . import paths as store_paths
from .corpus import Corpus
from .paths import expand_inputs, resolve_corpus, take_name
from .records import Scale, ScaleSource, Take
from .write import write_corpus

__all__ = ["DEFAULT_FPS", "CONSTANT_TOLERANCE_DEG", "build_corpus", "add_takes", "check_add_target"]

#: Corpus frame rate when neither the build nor its models name one.
DEFAULT_FPS = 50.0
#: A joint whose rotation stays within this angle of its first frame over a whole take is
#: stored once per take instead of per frame.
CONSTANT_TOLERANCE_DEG = 1e-3


@dataclass
class _NewTake:
    take: Take
    features: Features
    root_position: np.ndarray
    root_heading: np.ndarray
    constants: np.ndarray  # (J, 4)


def _is_default(path: Path) -> bool:
    default = Path(store_paths.DEFAULT_CORPUS)
    try:
        return path.exists() and default.exists() and os.path.samefile(path, default)
    except OSError:
        return False


def check_add_target(path: str | os.PathLike, output: str | os.PathLike | None = None) -> None:
    """Refuse to write a corpus over the embedded default one or over a read-only file.

    ``path`` is the corpus that grows, ``output`` where the result goes (default: ``path``,
    rewritten in place). Raises :class:`CorpusError` that says to write a new corpus instead.
    """
    target = Path(path if output is None else output)
    if _is_default(target) or target.resolve() == Path(store_paths.DEFAULT_CORPUS).resolve():
        raise CorpusError("the embedded default corpus is never rewritten: write a new corpus with -o NEW.h5",
                          path=str(target))
    _check_not_read_only(target)


def _check_not_read_only(target: Path) -> None:
    from ..atomic import check_writable

    try:
        check_writable(target)
    except PermissionError:
        raise CorpusError("the corpus is read-only and is not replaced: write a new corpus with -o NEW.h5 "
                          "(or give it write permission)", path=str(target)) from None


def _load_take(path: Path, skeleton: Skeleton | None, source_fps: float | None, fps: float,
               trim_start: int, clean: bool = True, performer: str | None = None) -> tuple[Skeleton, _NewTake]:
    from ..bvh import BVHError, parse_bvh
    from ..descriptors import take_floor
    from ..grains import motion_features, prepare_take
    from ..layout import corpus_motion
    from ..limits import MAX_BVH_BYTES, read_limited
    from ..progress import note
    from .performers import performer_of

    try:
        data = read_limited(path, MAX_BVH_BYTES, "BVH file", BVHError, refuse_nul=True)
    except OSError as e:
        raise CorpusError(f"cannot read: {e.strerror}", path=str(path)) from None
    motion = parse_bvh(data, source=str(path), fps=source_fps, name=take_name(path))
    # The layout check train shares (corpus.layout): rotation-only joints, an upright rest pose.
    motion, notes = corpus_motion(motion, str(path))
    for n in notes:
        note(f"{path.name}: {n}")
    sk = motion.skeleton
    if skeleton is not None and not skeleton.same_hierarchy(sk):
        raise CorpusError(f"skeleton differs from the corpus skeleton ({_skeleton_difference(skeleton, sk)})",
                          path=str(path))
    if motion.num_frames - trim_start < 2:
        raise CorpusError(f"too short: {motion.num_frames} frames, {trim_start} of them trimmed", path=str(path))
    repairs = np.zeros((0, 2), np.int32)
    if clean:
        from ..glitches import clean_motion, repaired_pairs

        motion, glitches = clean_motion(motion, start=trim_start)
        repairs = repaired_pairs(glitches)
    prepared = prepare_take(motion, fps, trim_start)
    if prepared.num_frames < 2:
        raise CorpusError(f"too short at its frame rate: {motion.num_frames - trim_start} frames at {motion.fps:g} fps "
                          f"are {(motion.num_frames - trim_start) / motion.fps:.3g} s, less than two frames at "
                          f"{fps:g} fps (is --source-fps {motion.fps:g} right?)", path=str(path))
    feats = motion_features(prepared)
    heading = quat.yaw(prepared.rotations[:, 0].astype(np.float64)).astype(np.float32)
    take = Take(name=take_name(path), source_file=path.name, source_sha256=hashlib.sha256(data).hexdigest(),
                source_fps=float(motion.fps), frames=prepared.num_frames, frame_offset=0,
                floor=take_floor(prepared), repairs=repairs, cleaned=clean,
                performer=performer_of(path, take_name(path), performer))
    return (skeleton or sk), _NewTake(take, feats, prepared.root_positions.copy(), heading, feats.rotations[0].copy())


def _skeleton_difference(a: Skeleton, b: Skeleton) -> str:
    if a.num_joints != b.num_joints:
        return f"{b.num_joints} joints instead of {a.num_joints}"
    for j in range(a.num_joints):
        if a.names[j] != b.names[j]:
            return f"joint {j} is {b.names[j]!r} instead of {a.names[j]!r}"
        if a.parents[j] != b.parents[j]:
            return f"joint {a.names[j]!r} has a different parent"
        if not np.allclose(a.offsets[j], b.offsets[j], atol=1e-5):
            return f"joint {a.names[j]!r} has offset {b.offsets[j].tolist()} instead of {a.offsets[j].tolist()}"
    return "different hierarchy"


def _animated(rotations: np.ndarray) -> np.ndarray:
    """Joints of one take whose rotation leaves its first frame by more than the tolerance."""
    dev = quat.angle_between(rotations[:1], rotations).max(axis=0)
    return np.nonzero(np.degrees(dev) > CONSTANT_TOLERANCE_DEG)[0]


def _check_duplicates(new: list[_NewTake], existing: list[Take], paths: list[Path]) -> None:
    seen_names = {t.name: t.source_file for t in existing}
    seen_sha = {t.source_sha256: t.name for t in existing}
    for nt, p in zip(new, paths):
        t = nt.take
        if t.name in seen_names:
            raise CorpusError(f"duplicate take {t.name!r}: the corpus already has a take of that name "
                              f"(from {seen_names[t.name]})", path=str(p))
        if t.source_sha256 in seen_sha:
            raise CorpusError(f"duplicate take: same content as take {seen_sha[t.source_sha256]!r}", path=str(p))
        seen_names[t.name] = t.source_file
        seen_sha[t.source_sha256] = t.name


def _check_model(src: ScaleSource, skeleton: Skeleton, fps: float) -> None:
    cfg = src.model.config
    name = src.name
    if not name or "/" in name or name != name.strip():
        raise CorpusError(f"invalid scale name {name!r} (model config 'name')")
    if abs(float(cfg.fps) - fps) > 1e-6:
        raise CorpusError(f"model {name!r} works at {cfg.fps:g} fps but the corpus is {fps:g} fps "
                          f"(choose --fps {cfg.fps:g})")
    if not src.model.skeleton.same_hierarchy(skeleton):
        raise CorpusError(f"model {name!r} was trained on another skeleton "
                          f"({_skeleton_difference(skeleton, src.model.skeleton)})")
    from ..descriptors import MIN_GRAIN_LENGTH

    if int(cfg.grain_length) < MIN_GRAIN_LENGTH:
        raise CorpusError(f"model {name!r} has grains of {cfg.grain_length} frames; the corpus needs at "
                          f"least {MIN_GRAIN_LENGTH}")


def _encode_takes(model, feats: list[Features], length: int, hop: int, desc: str, progress: bool
                  ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    from ..grains import cut_grains

    starts, latents = [], []
    for f in progress_bar(feats, desc=desc, total=len(feats), unit="take", enabled=progress):
        st = grain_starts(f.num_frames, length, hop)
        starts.append(st)
        if st.size:
            z = np.asarray(model.encode(cut_grains(f, length, hop, st)), dtype=np.float32)
            if z.ndim != 2 or z.shape[0] != st.size:
                raise CorpusError(f"encoder returned shape {z.shape} for {st.size} grains")
            latents.append(z)
        else:
            latents.append(None)  # type: ignore[arg-type]
    dim = next((z.shape[1] for z in latents if z is not None), int(getattr(model.config, "latent_dim", 0)))
    latents = [np.zeros((0, dim), np.float32) if z is None else z for z in latents]
    return starts, latents


def _descriptor_stats(desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = desc.astype(np.float64)
    if len(d) == 0:
        return np.zeros(d.shape[1]), np.ones(d.shape[1])
    mean = d.mean(axis=0)
    std = d.std(axis=0)
    # A constant descriptor (a tiny corpus) standardizes to 0 instead of dividing by 0.
    return mean, np.where(std > 1e-12, std, 1.0)


def _assemble(corpus: Corpus, new: list[_NewTake]) -> tuple[Corpus, list[Features], np.ndarray]:
    """``corpus`` with ``new`` takes appended to the take and frame tables (scales untouched).

    Returns the new corpus, the new takes' compact features (non-animated joints replaced
    by their per-take constants: exactly what the store will give back), and whether the
    animated-joint set changed.
    """
    j = corpus.skeleton.num_joints
    animated = set(corpus.animated_joints.tolist()) | {0}
    for nt in new:
        animated |= set(_animated(nt.features.rotations).tolist())
    animated_arr = np.array(sorted(animated), dtype=np.int64)
    old_full = corpus.full_rotations() if corpus.num_frames else np.zeros((0, j, 4), np.float32)

    takes = list(corpus.takes)
    offset = corpus.num_frames
    compact_feats: list[Features] = []
    for nt in new:
        f = nt.features
        rot = np.broadcast_to(nt.constants, f.rotations.shape).copy()
        rot[:, animated_arr] = f.rotations[:, animated_arr]
        compact_feats.append(Features(rot, f.root_height, f.root_velocity, f.yaw_rate, f.fps))
        t = nt.take
        takes.append(Take(t.name, t.source_file, t.source_sha256, t.source_fps, t.frames, offset, t.floor,
                          t.repairs, t.cleaned, t.performer))
        offset += t.frames
    cat = lambda old, new_parts: np.concatenate([old] + new_parts, axis=0)  # noqa: E731
    full = cat(old_full, [f.rotations for f in compact_feats])
    out = Corpus(
        fps=corpus.fps, skeleton=corpus.skeleton, takes=takes, trim_start=corpus.trim_start,
        animated_joints=animated_arr,
        constant_rotations=cat(corpus.constant_rotations.reshape(-1, j, 4), [nt.constants[None] for nt in new]),
        rotations=np.ascontiguousarray(full[:, animated_arr]),
        root_height=cat(corpus.root_height, [f.root_height for f in compact_feats]),
        root_velocity=cat(corpus.root_velocity.reshape(-1, 3), [f.root_velocity for f in compact_feats]),
        yaw_rate=cat(corpus.yaw_rate, [f.yaw_rate for f in compact_feats]),
        root_position=cat(corpus.root_position.reshape(-1, 3), [nt.root_position for nt in new]),
        root_heading=cat(corpus.root_heading, [nt.root_heading for nt in new]),
        descriptor_joints=animated_arr, scales={}, path=None,
    )
    out.cached("full_rotations", lambda: full)  # the table full_rotations() would compute
    return out, compact_feats, animated_arr


def _empty_corpus(skeleton: Skeleton, fps: float, trim_start: int) -> Corpus:
    j = skeleton.num_joints
    z = lambda *s: np.zeros(s, np.float32)  # noqa: E731
    return Corpus(fps=float(fps), skeleton=skeleton, takes=[], trim_start=int(trim_start),
                  animated_joints=np.zeros(0, np.int64), constant_rotations=z(0, j, 4), rotations=z(0, 0, 4),
                  root_height=z(0), root_velocity=z(0, 3), yaw_rate=z(0), root_position=z(0, 3),
                  root_heading=z(0), descriptor_joints=np.zeros(0, np.int64))


def _scale_generator(corpus: Corpus, old: Corpus | None, sources: dict[str, ScaleSource],
                     new_feats: list[Features], first_new: int, progress: bool) -> Iterator[Scale]:
    """Each scale of ``corpus``: old grains kept, new takes encoded, descriptors completed."""
    from ..descriptors import body_parts, take_descriptors

    parts = body_parts(corpus.skeleton, corpus.descriptor_joints)
    recompute_all = old is None or not np.array_equal(old.descriptor_joints, corpus.descriptor_joints)
    for name, src in sources.items():
        cfg = src.model.config
        length = int(cfg.grain_length)
        prev = None if old is None else old.scales.get(name)
        hop = int(prev.hop if prev is not None else (src.hop or cfg.hop))
        starts, lat = _encode_takes(src.model, new_feats, length, hop, f"encode {name}", progress)
        new_take_idx = [np.full(len(s), first_new + i, np.int64) for i, s in enumerate(starts)]
        take = np.concatenate(([prev.take] if prev is not None else []) + new_take_idx).astype(np.int64)
        start = np.concatenate(([prev.start] if prev is not None else []) + starts).astype(np.int64)
        latents = np.concatenate(([prev.latents] if prev is not None else []) + lat).astype(np.float32)
        # Descriptors: cheap, vectorized per take; recomputed for every take when the set of
        # body joints changed (a new take animates a joint no earlier take did).
        todo = range(len(corpus.takes)) if recompute_all or prev is None else range(first_new, len(corpus.takes))
        desc_parts = [] if (recompute_all or prev is None) else [prev.descriptors]
        for t in progress_bar(todo, desc=f"descriptors {name}", total=len(todo), unit="take", enabled=progress):
            st = start[take == t]
            desc_parts.append(take_descriptors(corpus.motion(t), st, length, parts, corpus.takes[t].floor))
        desc = np.concatenate(desc_parts or [np.zeros((0, len(DESCRIPTOR_NAMES)), np.float32)]).astype(np.float32)
        mean, std = _descriptor_stats(desc)
        blob = src.model_bytes()
        config = prev.model_config if prev is not None else json.dumps(_config_dict(cfg), sort_keys=True)
        s = Scale(name=name, length=length, hop=hop, take=take, start=start, latents=latents, descriptors=desc,
                  descriptor_mean=mean, descriptor_std=std, model_blob=blob,
                  model_sha256=hashlib.sha256(blob).hexdigest(), model_config=config)
        corpus.scales[name] = s
        yield s


def _config_dict(cfg) -> dict:
    if hasattr(cfg, "to_dict"):
        return cfg.to_dict()
    return {k: v for k, v in vars(cfg).items() if not k.startswith("_")}


def build_corpus(
    inputs: Sequence[str | os.PathLike],
    output: str | os.PathLike,
    models: Sequence[ScaleSource | Any],
    fps: float | None = None,
    source_fps: float | None = None,
    trim_start: int = DEFAULT_TRIM_START,
    progress: bool = False,
    clean: bool = True,
    performer: str | None = None,
    quick: bool | str = False,
) -> Path:
    """Build a corpus file from BVH recordings and one model per grain scale.

    Parameters
    ----------
    inputs : BVH files and/or folders of them (see :func:`expand_inputs`).
    output : the ``.h5`` file to write (atomically).
    models : one :class:`ScaleSource` (or a model) per scale; the scale is named by the
        model's ``config.name``.
    fps : corpus frame rate (default: the models' fps, else :data:`DEFAULT_FPS`).
    source_fps : true frame rate of the recordings when their headers lie (CMU salsa: 60).
    trim_start : source frames dropped from the start of each recording (blend-in).
    progress : show tqdm progress bars on stderr.
    quick : ``True``: fit linear (PCA) models on the recordings themselves, one per default
        scale (:func:`corpus.store.quick_sources`), instead of ``models`` (which must be
        empty); ``"auto"``: the same when ``models`` were trained on another skeleton than
        the recordings' (with a note), else ``models``.
    clean : repair tracking glitches (:mod:`corpus.glitches`) before cutting grains; the
        take records which values were replaced (``Take.repairs``). ``False`` keeps every
        take as recorded.
    performer : who danced every recording given; default: each recording's own, from the
        ``takes.csv`` beside it or its name (:mod:`corpus.store.performers`).
    """
    # Before any work. (A build may write the embedded corpus's path: docs/corpus.md rebuilds it so.)
    _check_not_read_only(resolve_corpus(output))
    sources = [m if isinstance(m, ScaleSource) else ScaleSource(m) for m in models]
    if quick is True and sources:
        raise CorpusError("a quick build fits its own models: give models or quick, not both")
    if not sources and not quick:
        raise CorpusError("a corpus needs at least one model (one per grain scale)")
    if fps is None:
        fps = float(sources[0].model.config.fps) if sources else DEFAULT_FPS
    if not (fps > 0 and np.isfinite(fps)):
        raise CorpusError(f"fps must be a positive number, got {fps}")
    paths = expand_inputs(inputs)
    if not paths:
        raise CorpusError("no recordings given")
    skeleton, new = None, []
    for p in progress_bar(paths, desc="read", total=len(paths), unit="take", enabled=progress):
        skeleton, nt = _load_take(p, skeleton, source_fps, fps, trim_start, clean, performer)
        new.append(nt)
    _check_duplicates(new, [], paths)
    if quick == "auto" and sources and not all(s.model.skeleton.same_hierarchy(skeleton) for s in sources):
        from ..progress import note

        note("the models were trained on another skeleton: fitting quick linear models on these recordings "
             "instead (gdance train makes a full model)")
        quick = True
    if quick is True:
        from .sources import quick_sources

        sources = quick_sources([nt.features for nt in new], skeleton, fps,
                                {s.name: s.hop for s in sources if s.hop is not None})
    by_name = _ordered_sources(sources)
    for src in by_name.values():
        _check_model(src, skeleton, fps)
    base = _empty_corpus(skeleton, fps, trim_start)
    corpus, feats, _ = _assemble(base, new)
    corpus.scales = {n: None for n in by_name}  # type: ignore[misc]  # order for the writer
    return write_corpus(corpus, output, _scale_generator(corpus, None, by_name, feats, 0, progress))


def _ordered_sources(sources: list[ScaleSource]) -> dict[str, ScaleSource]:
    """Sources by scale name, shortest grains first; duplicate names are an error."""
    by_name: dict[str, ScaleSource] = {}
    for s in sources:
        if s.name in by_name:
            raise CorpusError(f"two models for grain scale {s.name!r}")
        by_name[s.name] = s
    order = sorted(by_name, key=lambda n: (int(by_name[n].model.config.grain_length), n))
    return {n: by_name[n] for n in order}


def add_takes(
    path: str | os.PathLike,
    inputs: Sequence[str | os.PathLike],
    source_fps: float | None = None,
    progress: bool = False,
    output: str | os.PathLike | None = None,
    clean: bool = True,
    performer: str | None = None,
) -> Path:
    """Add recordings to an existing corpus, encoding only the new takes.

    The corpus's own embedded models encode them; descriptors and their standardization
    statistics are updated. The whole file is rewritten beside the old one and moved into
    place (or written to ``output``), so an interruption leaves the old corpus intact.
    ``clean``: repair the new takes' tracking glitches, ``performer``: who danced them (as
    :func:`build_corpus`).
    """
    path = resolve_corpus(path)
    check_add_target(path, output)
    old = Corpus.open(path)
    paths = expand_inputs(inputs)
    if not paths:
        raise CorpusError("no recordings given")
    new = []
    for p in progress_bar(paths, desc="read", total=len(paths), unit="take", enabled=progress):
        _, nt = _load_take(p, old.skeleton, source_fps, old.fps, old.trim_start, clean, performer)
        new.append(nt)
    _check_duplicates(new, old.takes, paths)
    sources = {name: ScaleSource(old.model(name), blob=s.model_blob, hop=s.hop) for name, s in old.scales.items()}
    corpus, feats, _ = _assemble(old, new)
    corpus.scales = {n: None for n in sources}  # type: ignore[misc]
    target = path if output is None else Path(output)
    return write_corpus(corpus, target, _scale_generator(corpus, old, sources, feats, len(old.takes), progress))
