"""The corpus file: one HDF5 file holding every take, grain, latent code, descriptor and model.

Layout, units and the format-version policy are in ``docs/corpus-format.md``; in short::

    /                 attrs: format, format_version, fps, trim_start, up_axis, figure_height, writer
    /skeleton/        names, parents, offsets, channels, end_site_parents, end_site_offsets
    /takes/           name, source_file, source_sha256, source_fps, frame_offset, frame_count,
                      floor, constant_rotations
    /frames/          animated_joints, rotations, root_height, root_velocity, yaw_rate,
                      root_position, root_heading              (gzip, all takes end to end)
    /descriptor_joints
    /scales/<name>/   attrs: length, hop, latent_dim, model_sha256, model_config
                      take, start, latents, descriptors (+ names, units), descriptor_mean,
                      descriptor_std, model (safetensors bytes)

Design rules:

* **Data, never code.** Model weights are the model's safetensors blob stored as bytes;
  nothing in a corpus is ever unpickled. A blob that is not safetensors (a pickle, a
  ``torch.save`` zip) is refused when the corpus is opened.
* **Integrity.** Every dataset is chunked with a Fletcher-32 checksum and the file's
  metadata is checksummed (HDF5 1.10 object headers), so flipped or overwritten bytes raise
  :class:`~corpus.errors.CorpusError` when the file is read, instead of giving wrong numbers.
  Strings are fixed-length (stored inside the checksummed chunks, not in a global heap).
* **Atomic writes.** Files are written beside the target and moved into place
  (:mod:`corpus.atomic`); ``kill -9`` leaves the previous file intact.
* **Whole reads.** :meth:`Corpus.open` reads every table into memory at once (row-wise reads
  of compressed chunks are 20-40x slower) and closes the file.
* **Cheap catalog.** :func:`read_catalog` reads only attributes and the small take tables,
  with h5py alone (no torch, no FAISS), for ``gdance check``.
* **Reproducible.** No timestamps (``track_times=False``), fixed write order, deterministic
  gzip: the same inputs and models give a byte-identical file.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Iterator, Sequence

import numpy as np

from . import quat
from .atomic import atomic_path
from .catalog import DESCRIPTOR_NAMES, Catalog, ScaleInfo, TakeInfo
from .errors import CorpusError
from .grains import DEFAULT_TRIM_START, Features, Grains, canonical_hemisphere, grain_starts
from .motion import EndSite, Motion, Skeleton

if TYPE_CHECKING:  # heavy imports only for type checkers
    from .index import GrainIndex
    from .model import GrainModel

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "DEFAULT_CORPUS",
    "DEFAULT_FPS",
    "resolve_corpus",
    "read_catalog",
    "read_info",
    "take_name",
    "Take",
    "Scale",
    "ScaleSource",
    "Corpus",
    "build_corpus",
    "add_takes",
    "load_corpus_models",
    "load_scale_sources",
    "expand_inputs",
    "write_corpus",
]

FORMAT_NAME = "gdance-corpus"
#: Version this code writes and the newest it reads (see docs/corpus-format.md).
FORMAT_VERSION = 1
#: The embedded default corpus (package data). The string "default" names it everywhere.
DEFAULT_CORPUS = Path(__file__).parent / "data" / "default.h5"
DEFAULT_FPS = 50.0
#: A joint whose rotation stays within this angle of its first frame over a whole take is
#: stored once per take instead of per frame.
CONSTANT_TOLERANCE_DEG = 1e-3
_LIBVER = ("v110", "v110")  # readable by HDF5 >= 1.10; checksummed metadata
_CHUNK_BYTES = 1 << 20
_GZIP_LEVEL = 6


# ----------------------------------------------------------------------------------------
# Names and paths
# ----------------------------------------------------------------------------------------

def resolve_corpus(path_or_default: str | os.PathLike) -> Path:
    """The corpus file meant by a command-line or score value: ``"default"`` is the embedded one."""
    if str(path_or_default) == "default":
        return DEFAULT_CORPUS
    return Path(path_or_default)


def take_name(path: str | os.PathLike) -> str:
    """Take name of a recording: its file stem without a trailing ``_scaled`` (``61_03``)."""
    stem = Path(path).stem
    return stem[: -len("_scaled")] if stem.endswith("_scaled") and len(stem) > len("_scaled") else stem


# ----------------------------------------------------------------------------------------
# In-memory records
# ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Take:
    """One recording in the corpus.

    ``frames`` at the corpus fps after the trim; ``frame_offset`` is its first row in the
    frame tables; ``floor`` (file units) is the lowest any joint or end site reaches (what
    the ``root_height`` descriptor is measured from).
    """

    name: str
    source_file: str
    source_sha256: str
    source_fps: float
    frames: int
    frame_offset: int
    floor: float


@dataclass
class Scale:
    """One grain scale: every grain's place, latent code and descriptors, and its model.

    Grains are ordered by take, then start frame. ``take`` ``(N,)`` indexes
    :attr:`Corpus.takes`; ``start`` ``(N,)`` is the first frame within the take;
    ``latents`` ``(N, D)``; ``descriptors`` ``(N, K)`` raw values in
    :data:`corpus.descriptors.DESCRIPTOR_UNITS`; ``descriptor_mean``/``descriptor_std``
    ``(K,)`` standardize them for matching. ``model_blob`` is the model's safetensors file.
    """

    name: str
    length: int
    hop: int
    take: np.ndarray
    start: np.ndarray
    latents: np.ndarray
    descriptors: np.ndarray
    descriptor_mean: np.ndarray
    descriptor_std: np.ndarray
    model_blob: bytes
    model_sha256: str
    model_config: str

    @property
    def latent_dim(self) -> int:
        return int(self.latents.shape[1])

    def __len__(self) -> int:
        return int(self.take.shape[0])


@dataclass
class ScaleSource:
    """What a build needs for one scale: a model (encoder) and the bytes to embed.

    ``model`` needs ``encode(grains) -> (N, D)``, ``config.name``, ``config.grain_length``,
    ``config.fps``, ``config.hop`` and ``skeleton`` (a :class:`corpus.model.GrainModel`).
    ``blob`` is the model's safetensors file as bytes (``model.to_bytes()`` if omitted);
    ``hop`` overrides ``config.hop``.
    """

    model: Any
    blob: bytes | None = None
    hop: int | None = None

    @property
    def name(self) -> str:
        return str(self.model.config.name)

    def model_bytes(self) -> bytes:
        if self.blob is None:
            self.blob = self.model.to_bytes()
        return self.blob


# ----------------------------------------------------------------------------------------
# The corpus object
# ----------------------------------------------------------------------------------------

@dataclass
class Corpus:
    """A corpus held in memory. Open one with :meth:`Corpus.open`.

    Attributes
    ----------
    path : file it was read from (``None`` for one being built).
    fps : frame rate of every take and grain.
    skeleton : the skeleton every take shares.
    takes : list of :class:`Take`, in file order (``Scale.take`` indexes it).
    scales : dict of :class:`Scale` by name, in file order (shortest grains first).
    trim_start : source frames dropped from the start of every recording before resampling.
    animated_joints : ``(A,)`` joints stored per frame; the others are constant per take.
    descriptor_joints : ``(P,)`` joints the descriptors are computed over.
    """

    fps: float
    skeleton: Skeleton
    takes: list[Take]
    trim_start: int
    animated_joints: np.ndarray
    constant_rotations: np.ndarray     # (T, J, 4)
    rotations: np.ndarray              # (F, A, 4) heading-free, animated joints only
    root_height: np.ndarray            # (F,)
    root_velocity: np.ndarray          # (F, 3) heading frame, units/s
    yaw_rate: np.ndarray               # (F,) rad/s
    root_position: np.ndarray          # (F, 3) world, file units
    root_heading: np.ndarray           # (F,) rad
    descriptor_joints: np.ndarray
    scales: dict[str, Scale] = field(default_factory=dict)
    path: Path | None = None
    format_version: int = FORMAT_VERSION
    _full_rotations: np.ndarray | None = field(default=None, repr=False)
    _models: dict = field(default_factory=dict, repr=False)
    _indexes: dict = field(default_factory=dict, repr=False)
    _standardized: dict = field(default_factory=dict, repr=False)

    # --- opening ------------------------------------------------------------------------
    @classmethod
    def open(cls, path_or_default: str | os.PathLike) -> "Corpus":
        """Read a corpus file whole (``"default"``: the embedded corpus).

        Raises :class:`CorpusError` with the file name for a missing, non-HDF5, corrupt,
        truncated or newer-format file, and for a model blob that is not safetensors.
        """
        return _read_corpus(resolve_corpus(path_or_default))

    # --- takes ----------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def take_names(self) -> list[str]:
        return [t.name for t in self.takes]

    def take_index(self, take: str | int) -> int:
        """Index of a take given its name (``"61_03"``, ``"61_03_scaled"``) or index."""
        if isinstance(take, (int, np.integer)):
            if not 0 <= int(take) < len(self.takes):
                raise CorpusError(f"take index {take} out of range 0..{len(self.takes) - 1}", path=self._src)
            return int(take)
        names = self.take_names
        for candidate in (str(take), take_name(str(take) + ".bvh")):
            if candidate in names:
                return names.index(candidate)
        raise CorpusError(f"no take named {take!r} (takes: {', '.join(names)})", path=self._src)

    def _frame_slice(self, t: int) -> slice:
        tk = self.takes[t]
        return slice(tk.frame_offset, tk.frame_offset + tk.frames)

    def full_rotations(self) -> np.ndarray:
        """``(F, J, 4)`` heading-free rotations of every joint, all takes end to end (cached)."""
        if self._full_rotations is None:
            j = self.skeleton.num_joints
            full = np.empty((self.num_frames, j, 4), dtype=np.float32)
            for t, tk in enumerate(self.takes):
                full[self._frame_slice(t)] = self.constant_rotations[t]
            full[:, self.animated_joints] = self.rotations
            self._full_rotations = full
        return self._full_rotations

    def features(self, take: str | int) -> Features:
        """Per-frame features of a take (what its grains are cut from); arrays are copies."""
        t = self.take_index(take)
        sl = self._frame_slice(t)
        return Features(self.full_rotations()[sl].copy(), self.root_height[sl].copy(),
                        self.root_velocity[sl].copy(), self.yaw_rate[sl].copy(), float(self.fps))

    def motion(self, take: str | int) -> Motion:
        """A take as a :class:`Motion` at the corpus fps, placed and facing as recorded."""
        t = self.take_index(take)
        sl = self._frame_slice(t)
        rot = self.full_rotations()[sl].astype(np.float64)
        rot[:, 0] = quat.multiply(quat.from_yaw(self.root_heading[sl].astype(np.float64)), rot[:, 0])
        return Motion(self.skeleton, float(self.fps), self.root_position[sl].copy(), rot.astype(np.float32),
                      name=self.takes[t].name)

    # --- scales -------------------------------------------------------------------------
    def scale(self, name: str | int | None = None) -> Scale:
        """A scale by name (``"8"``; an int is taken as its name); ``None``: the first."""
        if not self.scales:
            raise CorpusError("the corpus has no grain scales", path=self._src)
        if name is None:
            return next(iter(self.scales.values()))
        key = str(name)
        if key not in self.scales:
            raise CorpusError(f"no grain scale {key!r} in the corpus (scales: {', '.join(self.scales)})",
                              path=self._src)
        return self.scales[key]

    def latents(self, scale: str | int | None = None) -> np.ndarray:
        """``(N, D)`` float32 latent codes of a scale's grains."""
        return self.scale(scale).latents

    def descriptors(self, scale: str | int | None = None) -> np.ndarray:
        """``(N, K)`` float32 raw descriptors (names/units: :data:`~corpus.catalog.DESCRIPTOR_NAMES`)."""
        return self.scale(scale).descriptors

    def standardized_descriptors(self, scale: str | int | None = None,
                                 values: np.ndarray | None = None) -> np.ndarray:
        """Descriptors standardized with the scale's stored mean and std (``values``: other rows)."""
        s = self.scale(scale)
        if values is None:
            if s.name not in self._standardized:
                self._standardized[s.name] = ((s.descriptors - s.descriptor_mean) / s.descriptor_std).astype(np.float32)
            return self._standardized[s.name]
        v = np.asarray(values, dtype=np.float64)
        return ((v - s.descriptor_mean) / s.descriptor_std).astype(np.float32)

    def grain_takes(self, scale: str | int | None, ids: np.ndarray) -> np.ndarray:
        """``(n,)`` take index of each grain id."""
        return self.scale(scale).take[np.asarray(ids, dtype=np.int64)]

    def grain_times(self, scale: str | int | None, ids: np.ndarray) -> np.ndarray:
        """``(n,)`` start time of each grain within its take, seconds (after the trim)."""
        return self.scale(scale).start[np.asarray(ids, dtype=np.int64)] / float(self.fps)

    def grain_at(self, scale: str | int | None, take: str | int, time: float) -> int:
        """Id of the grain of ``take`` whose start is nearest to ``time`` seconds."""
        s = self.scale(scale)
        t = self.take_index(take)
        rows = np.nonzero(s.take == t)[0]
        dur = self.takes[t].frames / self.fps
        if rows.size == 0:
            raise CorpusError(f"take {self.takes[t].name!r} ({dur:.2f} s) is shorter than one grain of scale "
                              f"{s.name!r} ({s.length} frames)", path=self._src)
        if not 0 <= time <= dur:
            raise CorpusError(f"time {time:g} s is outside take {self.takes[t].name!r} (0..{dur:.2f} s)",
                              path=self._src)
        return int(rows[np.argmin(np.abs(s.start[rows] / self.fps - time))])

    def grain_features(self, scale: str | int | None, grain_ids: np.ndarray | Sequence[int],
                       canonical: bool = True, animated_only: bool = False,
                       shifts: np.ndarray | Sequence[int] | None = None) -> Grains:
        """The source frames of grains as :class:`~corpus.grains.Grains` (what was encoded).

        ``starts`` are each grain's first frame within its take. ``canonical=False`` skips the
        per-grain sign normalization the encoder needs (:func:`~corpus.grains.canonical_hemisphere`);
        the stored frames are already continuous within a take, and the mixer picks signs
        itself, so rendering saves that pass over every frame. ``animated_only=True`` returns
        rotations ``(N, L, A, 4)`` of the :attr:`animated_joints` only (the renderer mixes
        only those). ``shifts`` ``(N,)``: read each grain's frames that many frames later in its
        take (the renderer plays a followed take from the event's own frame); the shifted
        grain must stay inside its take.
        """
        s = self.scale(scale)
        ids = np.asarray(grain_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= len(s)):
            raise CorpusError(f"grain ids must be in 0..{len(s) - 1} for scale {s.name!r}", path=self._src)
        offsets = np.array([t.frame_offset for t in self.takes], dtype=np.int64)
        start = s.start[ids].astype(np.int64)
        if shifts is not None:
            start = start + np.asarray(shifts, dtype=np.int64).reshape(-1)
            frames = np.array([t.frames for t in self.takes], dtype=np.int64)[s.take[ids]]
            if start.size and (start.min() < 0 or np.any(start + s.length > frames)):
                raise CorpusError(f"shifted grains of scale {s.name!r} leave their takes", path=self._src)
        first = offsets[s.take[ids]] + start
        idx = first[:, None] + np.arange(s.length)
        rot = self.rotations[idx] if animated_only else self.full_rotations()[idx]
        return Grains(
            rotations=(canonical_hemisphere(rot) if canonical else rot).astype(np.float32, copy=False),
            root_height=self.root_height[idx],
            root_velocity=self.root_velocity[idx],
            yaw_rate=self.yaw_rate[idx],
            starts=start,
            fps=float(self.fps),
        )

    def model(self, scale: str | int | None = None) -> "GrainModel":
        """The scale's model, loaded from its embedded safetensors blob (imports torch)."""
        s = self.scale(scale)
        if s.name not in self._models:
            _check_model_blob(s.model_blob, s.model_sha256, s.name, self._src)
            from .model import GrainModel

            self._models[s.name] = GrainModel.from_bytes(s.model_blob, source=f"{self._src}:/scales/{s.name}/model")
        return self._models[s.name]

    def index(self, scale: str | int | None = None, space: str = "latent", kind: str = "auto") -> "GrainIndex":
        """A :class:`~corpus.index.GrainIndex` over a scale's latents or standardized descriptors (cached)."""
        if space not in ("latent", "descriptor"):
            raise CorpusError(f"unknown search space {space!r}; choose latent or descriptor")
        s = self.scale(scale)
        key = (s.name, space, kind)
        if key not in self._indexes:
            from .index import GrainIndex

            vec = s.latents if space == "latent" else self.standardized_descriptors(s.name)
            self._indexes[key] = GrainIndex(vec, takes=s.take, kind=kind)
        return self._indexes[key]

    def catalog(self) -> Catalog:
        """The :class:`~corpus.catalog.Catalog` of this corpus."""
        return Catalog(
            fps=float(self.fps),
            scales={n: ScaleInfo(n, s.length, s.hop, s.latent_dim, len(s)) for n, s in self.scales.items()},
            takes={t.name: TakeInfo(t.name, t.frames, float(self.fps)) for t in self.takes},
            descriptors=DESCRIPTOR_NAMES,
            source=self._src or "",
        )

    @property
    def _src(self) -> str | None:
        return None if self.path is None else str(self.path)

    def __repr__(self) -> str:
        sc = ", ".join(f"{n}: {len(s)} grains" for n, s in self.scales.items())
        return f"Corpus({self._src!r}, {len(self.takes)} takes, {self.num_frames} frames at {self.fps:g} fps, {sc})"


# ----------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------

def _h5():
    import h5py

    return h5py


def _open_h5(path: Path):
    """Open ``path`` read-only, turning every way that can fail into one CorpusError."""
    h5py = _h5()
    if not path.exists():
        hint = " (build it: gdance corpus build ... -o FILE.h5; see docs/corpus.md)" if path == DEFAULT_CORPUS else ""
        raise CorpusError(f"corpus file not found{hint}", path=str(path))
    if path.is_dir():
        raise CorpusError("is a directory, not a corpus file", path=str(path))
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as e:
        raise CorpusError(f"cannot read: {e.strerror}", path=str(path)) from None
    if head != b"\x89HDF\r\n\x1a\n":
        raise CorpusError("not a corpus file (not HDF5: wrong signature)", path=str(path))
    try:
        f = h5py.File(path, "r", locking=False)
    except Exception as e:  # h5py raises OSError/RuntimeError with HDF5's message
        raise CorpusError(f"damaged or truncated corpus file ({_damage(e)})", path=str(path)) from None
    try:
        _check_format(f, path)
    except CorpusError:
        f.close()
        raise
    except Exception as e:
        f.close()
        raise CorpusError(f"damaged corpus file ({_damage(e)})", path=str(path)) from None
    return f


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _attr(obj, name: str, path: Path, kind: type | None = None):
    try:
        v = obj.attrs[name]
    except KeyError:
        raise CorpusError(f"missing attribute {name!r} on {obj.name}", path=str(path)) from None
    except Exception as e:
        raise CorpusError(f"unreadable attribute {name!r} on {obj.name} ({_first_line(e)})", path=str(path)) from None
    if isinstance(v, (bytes, np.bytes_)):
        v = bytes(v).decode("utf-8")
    elif isinstance(v, np.ndarray) and v.dtype.kind == "S":
        v = [bytes(x).decode("utf-8") for x in v]
    if kind is not None:
        try:
            v = kind(v)
        except (TypeError, ValueError):
            raise CorpusError(f"attribute {name!r} on {obj.name} has an invalid value {v!r}", path=str(path)) from None
    return v


def _check_format(f, path: Path) -> int:
    fmt = f.attrs.get("format")
    if fmt is not None and isinstance(fmt, (bytes, np.bytes_)):
        fmt = bytes(fmt).decode("utf-8", "replace")
    if fmt != FORMAT_NAME:
        raise CorpusError("an HDF5 file, but not a gdance corpus (no 'format' attribute "
                          f"equal to {FORMAT_NAME!r})", path=str(path))
    version = _attr(f, "format_version", path, int)
    if version > FORMAT_VERSION:
        raise CorpusError(f"corpus format version {version} is newer than this gdance reads "
                          f"(up to {FORMAT_VERSION}); upgrade gdance", path=str(path))
    if version < 1:
        raise CorpusError(f"invalid corpus format version {version}", path=str(path))
    return version


def _damage(e: BaseException) -> str:
    """HDF5's reason for a failed read, in words a user can act on."""
    msg = _first_line(e)
    m = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", msg)
    if m:
        return f"truncated: {int(m.group(1)):,} of {int(m.group(2)):,} bytes"
    if "filter returned failure" in msg:
        return "checksum mismatch: overwritten or corrupted bytes"
    if "checksum" in msg:
        return "metadata checksum mismatch: overwritten or corrupted bytes"
    return msg


def _read(f, name: str, path: Path) -> np.ndarray:
    try:
        ds = f[name]
    except KeyError as e:
        if "not found" in str(e) or "doesn't exist" in str(e):
            raise CorpusError(f"missing dataset /{name}", path=str(path)) from None
        raise CorpusError(f"damaged corpus file at /{name} ({_damage(e)})", path=str(path)) from None
    except Exception as e:
        raise CorpusError(f"damaged corpus file at /{name} ({_damage(e)})", path=str(path)) from None
    try:
        return ds[()]
    except Exception as e:
        raise CorpusError(f"damaged dataset /{name} ({_damage(e)})", path=str(path)) from None


def _strings(a: np.ndarray) -> list[str]:
    return [bytes(x).decode("utf-8") for x in np.asarray(a).reshape(-1)]


def _expect(cond: bool, what: str, path: Path) -> None:
    if not cond:
        raise CorpusError(f"inconsistent corpus file: {what}", path=str(path))


def read_catalog(path_or_default: str | os.PathLike) -> Catalog:
    """Scales, takes and descriptor names of a corpus file, read with h5py only (fast).

    Reads attributes and the take tables; no torch, no FAISS, no frame data.
    """
    path = resolve_corpus(path_or_default)
    f = _open_h5(path)
    try:
        fps = _attr(f, "fps", path, float)
        names = _strings(_read(f, "takes/name", path))
        counts = _read(f, "takes/frame_count", path)
        _expect(len(counts) == len(names), "takes/frame_count length differs from takes/name", path)
        scales = {}
        for sname in _scale_names(f, path):
            g = f["scales"][sname]
            try:
                n = int(g["take"].shape[0])
                d = int(g["latents"].shape[1])
            except Exception as e:
                raise CorpusError(f"corrupt scale {sname!r} ({_first_line(e)})", path=str(path)) from None
            scales[sname] = ScaleInfo(sname, _attr(g, "length", path, int), _attr(g, "hop", path, int), d, n)
        takes = {n: TakeInfo(n, int(c), fps) for n, c in zip(names, counts)}
        return Catalog(fps=fps, scales=scales, takes=takes, descriptors=DESCRIPTOR_NAMES, source=str(path))
    finally:
        f.close()


def read_info(path_or_default: str | os.PathLike) -> dict[str, Any]:
    """A JSON-ready summary of a corpus file (h5py only, no frame data read).

    Keys: ``file``, ``format_version``, ``fps``, ``takes`` (count), ``frames``,
    ``duration_s``, ``size_bytes``, ``trim_start``, ``writer``, ``scales`` (per name:
    ``grains``, ``latent_dim``, ``grain_length``, ``hop``, ``model_sha256``) and
    ``take_list`` (per take: ``name``, ``frames``, ``source_file``, ``source_sha256``).
    """
    path = resolve_corpus(path_or_default)
    cat = read_catalog(path)
    f = _open_h5(path)
    try:
        version = _check_format(f, path)
        files = _strings(_read(f, "takes/source_file", path))
        shas = _strings(_read(f, "takes/source_sha256", path))
        scales = {}
        for name, s in cat.scales.items():
            scales[name] = {"grains": s.grains, "latent_dim": s.latent_dim, "grain_length": s.length,
                            "hop": s.hop, "model_sha256": _attr(f["scales"][name], "model_sha256", path, str)}
        frames = sum(t.frames for t in cat.takes.values())
        return {
            "file": str(path),
            "format_version": version,
            "fps": cat.fps,
            "takes": len(cat.takes),
            "frames": frames,
            "duration_s": frames / cat.fps,
            "size_bytes": path.stat().st_size,
            "trim_start": _attr(f, "trim_start", path, int),
            "writer": _attr(f, "writer", path, str),
            "scales": scales,
            "take_list": [{"name": t.name, "frames": t.frames, "source_file": fl, "source_sha256": sh}
                          for t, fl, sh in zip(cat.takes.values(), files, shas)],
        }
    finally:
        f.close()


def _scale_names(f, path: Path) -> list[str]:
    if "scales" not in f:
        raise CorpusError("missing group /scales", path=str(path))
    order = _attr(f["scales"], "order", path)
    order = [order] if isinstance(order, str) else list(order)
    _expect(sorted(order) == sorted(f["scales"].keys()), "/scales order attribute does not list its groups", path)
    return order


def _read_corpus(path: Path) -> Corpus:
    f = _open_h5(path)
    try:
        return _read_open(f, path)
    except CorpusError:
        raise
    except Exception as e:  # any other failure inside a damaged file: still one clear line
        raise CorpusError(f"damaged corpus file ({_damage(e)})", path=str(path)) from None
    finally:
        f.close()


def _read_open(f, path: Path) -> Corpus:
    version = _check_format(f, path)
    fps = _attr(f, "fps", path, float)
    _expect(fps > 0 and np.isfinite(fps), f"fps {fps}", path)
    trim = _attr(f, "trim_start", path, int)
    r = lambda name: _read(f, name, path)  # noqa: E731
    names = _strings(r("skeleton/names"))
    channels = tuple(tuple(c.split()) for c in _strings(r("skeleton/channels")))
    es_par = r("skeleton/end_site_parents")
    es_off = r("skeleton/end_site_offsets").reshape(-1, 3)
    try:
        skeleton = Skeleton(
            names=tuple(names), parents=r("skeleton/parents").astype(np.int64), offsets=r("skeleton/offsets"),
            channels=channels,
            end_sites=tuple(EndSite(int(p), tuple(float(v) for v in o)) for p, o in zip(es_par, es_off)),
        )
    except ValueError as e:
        raise CorpusError(f"invalid skeleton ({e})", path=str(path)) from None
    j = skeleton.num_joints

    t_names = _strings(r("takes/name"))
    t_files = _strings(r("takes/source_file"))
    t_sha = _strings(r("takes/source_sha256"))
    t_fps = r("takes/source_fps")
    t_off = r("takes/frame_offset")
    t_cnt = r("takes/frame_count")
    t_floor = r("takes/floor")
    const = r("takes/constant_rotations")
    nt = len(t_names)
    for arr, what in ((t_files, "source_file"), (t_sha, "source_sha256"), (t_fps, "source_fps"),
                      (t_off, "frame_offset"), (t_cnt, "frame_count"), (t_floor, "floor")):
        _expect(len(arr) == nt, f"takes/{what} has {len(arr)} rows for {nt} takes", path)
    _expect(const.shape == (nt, j, 4), f"takes/constant_rotations shape {const.shape}", path)
    _expect(len(set(t_names)) == nt, "duplicate take names", path)

    animated = r("frames/animated_joints").astype(np.int64)
    rot = r("frames/rotations")
    nf = rot.shape[0]
    _expect(rot.shape == (nf, len(animated), 4), f"frames/rotations shape {rot.shape}", path)
    _expect(animated.size == 0 or (animated.min() >= 0 and animated.max() < j), "frames/animated_joints out of range", path)
    cols = {}
    for name, shape in (("root_height", (nf,)), ("root_velocity", (nf, 3)), ("yaw_rate", (nf,)),
                        ("root_position", (nf, 3)), ("root_heading", (nf,))):
        cols[name] = r(f"frames/{name}")
        _expect(cols[name].shape == shape, f"frames/{name} shape {cols[name].shape}, expected {shape}", path)
    expected_off = np.concatenate([[0], np.cumsum(t_cnt)[:-1]]) if nt else np.zeros(0)
    _expect(np.array_equal(t_off, expected_off) and int(np.sum(t_cnt)) == nf,
            "take frame offsets/counts do not tile the frame tables", path)
    takes = [Take(n, fl, sh, float(sf), int(c), int(o), float(fo))
             for n, fl, sh, sf, c, o, fo in zip(t_names, t_files, t_sha, t_fps, t_cnt, t_off, t_floor)]
    desc_joints = r("descriptor_joints").astype(np.int64)

    scales: dict[str, Scale] = {}
    for sname in _scale_names(f, path):
        g = f["scales"][sname]
        pre = f"scales/{sname}"
        length = _attr(g, "length", path, int)
        hop = _attr(g, "hop", path, int)
        take = r(f"{pre}/take").astype(np.int64)
        start = r(f"{pre}/start").astype(np.int64)
        lat = r(f"{pre}/latents")
        desc = r(f"{pre}/descriptors")
        n = take.shape[0]
        _expect(length >= 1 and hop >= 1, f"scale {sname!r} length {length} / hop {hop}", path)
        _expect(start.shape == (n,) and lat.ndim == 2 and lat.shape[0] == n, f"scale {sname!r} table sizes", path)
        _expect(desc.shape == (n, len(DESCRIPTOR_NAMES)), f"scale {sname!r} descriptors shape {desc.shape}", path)
        dnames = _attr(g["descriptors"], "names", path)
        _expect(list(dnames) == list(DESCRIPTOR_NAMES), f"scale {sname!r} descriptor names {dnames}", path)
        if n:
            _expect(take.min() >= 0 and take.max() < nt, f"scale {sname!r} take index out of range", path)
            ends = start + length
            _expect(start.min() >= 0 and np.all(ends <= t_cnt[take]), f"scale {sname!r} grain past its take's end", path)
        blob = r(f"{pre}/model")
        _expect(blob.dtype == np.uint8 and blob.ndim == 1, f"scale {sname!r} model blob is not bytes", path)
        blob_bytes = blob.tobytes()
        sha = _attr(g, "model_sha256", path, str)
        _check_model_blob(blob_bytes, sha, sname, str(path))
        scales[sname] = Scale(
            name=sname, length=length, hop=hop, take=take, start=start,
            latents=np.ascontiguousarray(lat, dtype=np.float32),
            descriptors=np.ascontiguousarray(desc, dtype=np.float32),
            descriptor_mean=r(f"{pre}/descriptor_mean").astype(np.float64),
            descriptor_std=r(f"{pre}/descriptor_std").astype(np.float64),
            model_blob=blob_bytes, model_sha256=sha, model_config=_attr(g, "model_config", path, str),
        )
    return Corpus(fps=fps, skeleton=skeleton, takes=takes, trim_start=trim, animated_joints=animated,
                  constant_rotations=const.astype(np.float32), rotations=rot.astype(np.float32),
                  descriptor_joints=desc_joints, scales=scales, path=path, format_version=version,
                  **{k: v.astype(np.float32) for k, v in cols.items()})


def _check_model_blob(blob: bytes, sha256: str, scale: str, source: str | None) -> None:
    """Refuse anything but an intact safetensors blob (never unpickle, never run code)."""
    where = f"model of scale {scale!r}"
    if blob[:2] == b"PK" or (len(blob) >= 2 and blob[0] == 0x80 and blob[1] <= 5):
        kind = "a zip archive (torch.save)" if blob[:2] == b"PK" else "a pickle stream"
        raise CorpusError(f"{where} is {kind}, not safetensors; refusing to load it (a corpus holds data, "
                          "never code)", path=source)
    if len(blob) < 10:
        raise CorpusError(f"{where} is not a safetensors blob (too short)", path=source)
    (n,) = struct.unpack("<Q", blob[:8])
    if n == 0 or 8 + n > len(blob) or blob[8:9] != b"{":
        raise CorpusError(f"{where} is not a safetensors blob (bad header); refusing to load it", path=source)
    try:
        json.loads(blob[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CorpusError(f"{where} is not a safetensors blob (header is not JSON)", path=source) from None
    if hashlib.sha256(blob).hexdigest() != sha256:
        raise CorpusError(f"{where} does not match its sha256 (damaged or altered file)", path=source)


# ----------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------

def _put(g, name: str, data: np.ndarray, compress: bool = False):
    """A checksummed dataset; ``compress``: gzip + shuffle (for the frame tables)."""
    data = np.ascontiguousarray(data)
    if data.size == 0:
        return g.create_dataset(name, data=data, track_times=False)
    row = max(1, int(data.nbytes // max(data.shape[0], 1)))
    n = data.shape[0]
    # Equal chunks of at most ~1 MB: a partly filled last chunk would still take full space.
    pieces = -(-n // max(1, _CHUNK_BYTES // row))
    rows = -(-n // pieces)
    kw: dict[str, Any] = dict(chunks=(rows,) + data.shape[1:], fletcher32=True, track_times=False)
    if compress:
        kw.update(compression="gzip", compression_opts=_GZIP_LEVEL, shuffle=True)
    return g.create_dataset(name, data=data, **kw)


def _fixed_strings(values: Sequence[str]) -> np.ndarray:
    """Fixed-length UTF-8 byte strings (kept inside the checksummed chunk, unlike vlen strings)."""
    enc = [v.encode("utf-8") for v in values]
    width = max([len(e) for e in enc] + [1])
    return np.array(enc, dtype=f"S{width}")


def _set_attr(obj, name: str, value) -> None:
    if isinstance(value, str):
        obj.attrs[name] = np.bytes_(value.encode("utf-8"))
    elif isinstance(value, (list, tuple)) and value and isinstance(value[0], str):
        obj.attrs[name] = _fixed_strings(value)
    else:
        obj.attrs[name] = value


def _writer_version() -> str:
    try:
        from importlib.metadata import version

        return f"gdance {version('gdance')}"
    except Exception:
        return "gdance"


def _write_header(f, c: Corpus) -> None:
    """Everything but the scales, in a fixed order."""
    _set_attr(f, "format", FORMAT_NAME)
    f.attrs["format_version"] = np.int64(FORMAT_VERSION)
    f.attrs["fps"] = np.float64(c.fps)
    f.attrs["trim_start"] = np.int64(c.trim_start)
    f.attrs["up_axis"] = np.int64(1)
    from .fk import figure_height

    f.attrs["figure_height"] = np.float64(figure_height(c.skeleton))
    _set_attr(f, "writer", _writer_version())
    _set_attr(f, "descriptor_names", list(DESCRIPTOR_NAMES))

    sk = c.skeleton
    g = f.create_group("skeleton", track_order=False)
    _put(g, "names", _fixed_strings(sk.names))
    _put(g, "parents", sk.parents.astype(np.int32))
    _put(g, "offsets", sk.offsets.astype(np.float32))
    _put(g, "channels", _fixed_strings([" ".join(ch) for ch in sk.channels]))
    _put(g, "end_site_parents", np.array([e.parent for e in sk.end_sites], dtype=np.int32))
    _put(g, "end_site_offsets", np.array([e.offset for e in sk.end_sites], dtype=np.float32).reshape(-1, 3))

    g = f.create_group("takes")
    _put(g, "name", _fixed_strings([t.name for t in c.takes]))
    _put(g, "source_file", _fixed_strings([t.source_file for t in c.takes]))
    _put(g, "source_sha256", _fixed_strings([t.source_sha256 for t in c.takes]))
    _put(g, "source_fps", np.array([t.source_fps for t in c.takes], dtype=np.float64))
    _put(g, "frame_offset", np.array([t.frame_offset for t in c.takes], dtype=np.int64))
    _put(g, "frame_count", np.array([t.frames for t in c.takes], dtype=np.int64))
    _put(g, "floor", np.array([t.floor for t in c.takes], dtype=np.float32))
    _put(g, "constant_rotations", c.constant_rotations.astype(np.float32), compress=True)

    g = f.create_group("frames")
    _put(g, "animated_joints", c.animated_joints.astype(np.int32))
    _put(g, "rotations", c.rotations.astype(np.float32), compress=True)
    _put(g, "root_height", c.root_height.astype(np.float32), compress=True)
    _put(g, "root_velocity", c.root_velocity.astype(np.float32), compress=True)
    _put(g, "yaw_rate", c.yaw_rate.astype(np.float32), compress=True)
    _put(g, "root_position", c.root_position.astype(np.float32), compress=True)
    _put(g, "root_heading", c.root_heading.astype(np.float32), compress=True)
    _put(f, "descriptor_joints", c.descriptor_joints.astype(np.int32))
    sg = f.create_group("scales")
    sg.attrs["order"] = _fixed_strings(list(c.scales))


def _write_scale(f, s: Scale) -> None:
    from .descriptors import DESCRIPTOR_UNITS

    g = f["scales"].create_group(s.name)
    g.attrs["length"] = np.int64(s.length)
    g.attrs["hop"] = np.int64(s.hop)
    g.attrs["latent_dim"] = np.int64(s.latent_dim)
    _set_attr(g, "model_sha256", s.model_sha256)
    _set_attr(g, "model_config", s.model_config)
    _put(g, "take", s.take.astype(np.int32))
    _put(g, "start", s.start.astype(np.int32))
    _put(g, "latents", s.latents.astype(np.float32))
    d = _put(g, "descriptors", s.descriptors.astype(np.float32))
    _set_attr(d, "names", list(DESCRIPTOR_NAMES))
    _set_attr(d, "units", [DESCRIPTOR_UNITS[n] for n in DESCRIPTOR_NAMES])
    _put(g, "descriptor_mean", np.asarray(s.descriptor_mean, dtype=np.float64))
    _put(g, "descriptor_std", np.asarray(s.descriptor_std, dtype=np.float64))
    _put(g, "model", np.frombuffer(s.model_blob, dtype=np.uint8))


def write_corpus(corpus: Corpus, path: str | os.PathLike,
                 scales: Iterable[Scale] | None = None) -> Path:
    """Write ``corpus`` to ``path`` atomically and return the path.

    ``scales`` (default ``corpus.scales.values()``) may be a generator that computes each
    scale while the file is being written (the file grows as they arrive); the names in
    ``corpus.scales`` fix the order. Nothing replaces ``path`` unless every scale is written.
    """
    h5py = _h5()
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise CorpusError("output folder does not exist", path=str(path))
    scales = corpus.scales.values() if scales is None else scales
    with atomic_path(path, suffix=".h5") as tmp:
        with h5py.File(tmp, "w", libver=_LIBVER, track_order=False) as f:
            _write_header(f, corpus)
            for s in scales:
                _write_scale(f, s)
            missing = set(corpus.scales) - set(f["scales"].keys())
            if missing:
                raise CorpusError(f"scales {sorted(missing)} were not written", path=str(path))
    return path


# ----------------------------------------------------------------------------------------
# Building
# ----------------------------------------------------------------------------------------

@dataclass
class _NewTake:
    take: Take
    features: Features
    root_position: np.ndarray
    root_heading: np.ndarray
    constants: np.ndarray  # (J, 4)


def _progress(iterable, desc: str, total: int | None, enabled: bool):
    if not enabled:
        return iterable
    from tqdm import tqdm

    # disable=None: bars only when stderr is a terminal (not in logs or pipes).
    return tqdm(iterable, desc=desc, total=total, unit="take", file=sys.stderr, leave=False, dynamic_ncols=True,
                disable=None)


def expand_inputs(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """BVH files named directly or found in folders (``*.bvh``, sorted, recursive)."""
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() == ".bvh")
            if not found:
                raise CorpusError("no .bvh files in this folder", path=str(p))
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise CorpusError("file not found", path=str(p))
    return out


def _load_take(path: Path, skeleton: Skeleton | None, source_fps: float | None, fps: float,
               trim_start: int) -> tuple[Skeleton, _NewTake]:
    from .bvh import parse_bvh
    from .descriptors import take_floor
    from .grains import motion_features, prepare_take

    try:
        data = path.read_bytes()
    except OSError as e:
        raise CorpusError(f"cannot read: {e.strerror}", path=str(path)) from None
    motion = parse_bvh(data, source=str(path), fps=source_fps, name=take_name(path))
    sk = motion.skeleton
    if skeleton is not None and not skeleton.same_hierarchy(sk):
        raise CorpusError(f"skeleton differs from the corpus skeleton ({_skeleton_difference(skeleton, sk)})",
                          path=str(path))
    if motion.translations is not None:
        dev = np.abs(motion.translations[:, 1:] - sk.offsets[None, 1:]).max() if sk.num_joints > 1 else 0.0
        if dev > 1e-5:
            raise CorpusError("joints other than the root have animated position channels; the corpus stores "
                              "rotations and root motion only", path=str(path))
    if motion.num_frames - trim_start < 2:
        raise CorpusError(f"too short: {motion.num_frames} frames, {trim_start} of them trimmed", path=str(path))
    prepared = prepare_take(motion, fps, trim_start)
    feats = motion_features(prepared)
    heading = quat.yaw(prepared.rotations[:, 0].astype(np.float64)).astype(np.float32)
    take = Take(name=take_name(path), source_file=path.name, source_sha256=hashlib.sha256(data).hexdigest(),
                source_fps=float(motion.fps), frames=prepared.num_frames, frame_offset=0,
                floor=take_floor(prepared))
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
    from .descriptors import MIN_GRAIN_LENGTH

    if int(cfg.grain_length) < MIN_GRAIN_LENGTH:
        raise CorpusError(f"model {name!r} has grains of {cfg.grain_length} frames; the corpus needs at "
                          f"least {MIN_GRAIN_LENGTH}")


def _encode_takes(model, feats: list[Features], length: int, hop: int, desc: str, progress: bool
                  ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    from .grains import cut_grains

    starts, latents = [], []
    for f in _progress(feats, desc, len(feats), progress):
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
        takes.append(Take(t.name, t.source_file, t.source_sha256, t.source_fps, t.frames, offset, t.floor))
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
    out._full_rotations = full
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
    from .descriptors import body_parts, take_descriptors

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
        for t in _progress(todo, f"descriptors {name}", len(todo), progress):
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
    """
    sources = [m if isinstance(m, ScaleSource) else ScaleSource(m) for m in models]
    if not sources:
        raise CorpusError("a corpus needs at least one model (one per grain scale)")
    if fps is None:
        fps = float(sources[0].model.config.fps) if sources else DEFAULT_FPS
    if not (fps > 0 and np.isfinite(fps)):
        raise CorpusError(f"fps must be a positive number, got {fps}")
    paths = expand_inputs(inputs)
    if not paths:
        raise CorpusError("no recordings given")
    skeleton, new = None, []
    for p in _progress(paths, "read", len(paths), progress):
        skeleton, nt = _load_take(p, skeleton, source_fps, fps, trim_start)
        new.append(nt)
    _check_duplicates(new, [], paths)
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
) -> Path:
    """Add recordings to an existing corpus, encoding only the new takes.

    The corpus's own embedded models encode them; descriptors and their standardization
    statistics are updated. The whole file is rewritten beside the old one and moved into
    place (or written to ``output``), so an interruption leaves the old corpus intact.
    """
    path = resolve_corpus(path)
    old = Corpus.open(path)
    paths = expand_inputs(inputs)
    if not paths:
        raise CorpusError("no recordings given")
    new = []
    for p in _progress(paths, "read", len(paths), progress):
        _, nt = _load_take(p, old.skeleton, source_fps, old.fps, old.trim_start)
        new.append(nt)
    _check_duplicates(new, old.takes, paths)
    sources = {name: ScaleSource(old.model(name), blob=s.model_blob, hop=s.hop) for name, s in old.scales.items()}
    corpus, feats, _ = _assemble(old, new)
    corpus.scales = {n: None for n in sources}  # type: ignore[misc]
    target = path if output is None else Path(output)
    return write_corpus(corpus, target, _scale_generator(corpus, old, sources, feats, len(old.takes), progress))


def load_corpus_models(path_or_default: str | os.PathLike) -> dict[str, "GrainModel"]:
    """Every model embedded in a corpus file, by scale name (imports torch)."""
    c = Corpus.open(path_or_default)
    return {name: c.model(name) for name in c.scales}


def load_scale_sources(specs: Sequence[str], hops: dict[str, int] | None = None) -> list[ScaleSource]:
    """Models for a build from command-line values: ``"default"`` (every embedded default
    model) or a path to a model file; the file's bytes are embedded unchanged."""
    from .model import DEFAULT_MODELS, GrainModel

    hops = hops or {}
    out: list[ScaleSource] = []
    for spec in specs or ["default"]:
        if spec == "default":
            files = [p for p in DEFAULT_MODELS.values() if p.exists()]
            if not files:
                raise CorpusError("the default models are not there yet (corpus/data/models/*.safetensors; "
                                  "see docs/models.md), pass --model PATH")
        else:
            files = [Path(spec)]
        for p in files:
            try:
                blob = p.read_bytes()
            except FileNotFoundError:
                raise CorpusError("model file not found", path=str(p)) from None
            except OSError as e:
                raise CorpusError(f"cannot read model file: {e.strerror}", path=str(p)) from None
            _check_model_blob(blob, hashlib.sha256(blob).hexdigest(), p.stem, str(p))
            model = GrainModel.from_bytes(blob, source=str(p))
            out.append(ScaleSource(model, blob=blob, hop=hops.get(str(model.config.name))))
    unknown = set(hops) - {s.name for s in out}
    if unknown:
        raise CorpusError(f"--hop given for unknown scale(s) {', '.join(sorted(unknown))}")
    return out
