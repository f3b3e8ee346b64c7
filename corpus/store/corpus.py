"""The :class:`Corpus` object: a corpus held in memory, and the tables it derives from its own.

Everything a corpus derives (every joint's rotations, joint positions, standardized
descriptors, models, search indexes) is computed once per corpus object and kept
(:meth:`Corpus.cached`): the tables of a corpus that has been read or built do not change.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Hashable, Sequence, TypeVar

import numpy as np

from .. import quat
from ..catalog import DESCRIPTOR_NAMES, Catalog, ScaleInfo, TakeInfo
from ..errors import CorpusError
from ..fk import figure_height, forward_kinematics
from ..grains import Features, Grains, canonical_hemisphere
from ..motion import Motion, Skeleton
from .fileformat import FORMAT_VERSION, check_model_blob
from .paths import resolve_corpus, take_name
from .read import read_corpus_tables
from .records import Scale, Take

if TYPE_CHECKING:  # heavy imports only for type checkers
    from ..index import GrainIndex
    from ..model import GrainModel
    from ..model.inference import NumpyDecoder

__all__ = ["Corpus"]

T = TypeVar("T")


@dataclass
class Corpus:
    """A corpus held in memory. Open one with :meth:`Corpus.open`.

    Attributes
    ----------
    path : file it was read from (``None`` for one being built); :attr:`source` is it as a string.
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
    _cache: dict = field(default_factory=dict, repr=False)

    # --- opening ------------------------------------------------------------------------
    @classmethod
    def open(cls, path_or_default: str | os.PathLike) -> "Corpus":
        """Read a corpus file whole (``"default"``: the embedded corpus).

        Raises :class:`CorpusError` with the file name for a missing, non-HDF5, corrupt,
        truncated or newer-format file, and for a model blob that is not safetensors.
        """
        return cls(**read_corpus_tables(resolve_corpus(path_or_default)))

    @property
    def source(self) -> str | None:
        """The file this corpus was read from, as a string (what its errors name); ``None`` for
        a corpus being built in memory."""
        return None if self.path is None else str(self.path)

    def cached(self, key: Hashable, compute: Callable[[], T]) -> T:
        """The value this corpus keeps under ``key``: ``compute()`` the first time, then the same object.

        For tables and objects derived from the corpus's own (every method here that says
        "cached" keeps its result this way); the corpus's tables must not change after the
        first call.
        """
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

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
                raise CorpusError(f"take index {take} out of range 0..{len(self.takes) - 1}", path=self.source)
            return int(take)
        names = self.take_names
        for candidate in (str(take), take_name(str(take) + ".bvh")):
            if candidate in names:
                return names.index(candidate)
        raise CorpusError(f"no take named {take!r} (takes: {', '.join(names)})", path=self.source)

    def _frame_slice(self, t: int) -> slice:
        tk = self.takes[t]
        return slice(tk.frame_offset, tk.frame_offset + tk.frames)

    def full_rotations(self) -> np.ndarray:
        """``(F, J, 4)`` heading-free rotations of every joint, all takes end to end (cached)."""

        def compute() -> np.ndarray:
            j = self.skeleton.num_joints
            full = np.empty((self.num_frames, j, 4), dtype=np.float32)
            for t, tk in enumerate(self.takes):
                full[self._frame_slice(t)] = self.constant_rotations[t]
            full[:, self.animated_joints] = self.rotations
            return full

        return self.cached("full_rotations", compute)

    def pose_positions(self) -> np.ndarray:
        """``(F, J, 3)`` float32 heading-free joint positions of every frame, in figure heights (cached).

        The root sits at (0, height, 0) facing +Z, so positions compare poses, not places
        (about 10 MB for the default corpus)."""

        def compute() -> np.ndarray:
            sk = self.skeleton
            root = np.zeros((self.num_frames, 3), np.float32)
            root[:, 1] = self.root_height
            pos, _ = forward_kinematics(sk.parents, self.full_rotations(), sk.offsets, root)
            return (pos / figure_height(sk)).astype(np.float32)

        return self.cached("pose_positions", compute)

    def animated_pose_positions(self) -> np.ndarray:
        """:meth:`pose_positions` of the :attr:`animated_joints` only, ``(F, A, 3)``, contiguous (cached:
        the renderer's join cost reads it for every block of a live performance)."""
        def compute() -> np.ndarray:
            anim = np.asarray(self.animated_joints, dtype=np.int64)
            if "pose_positions" in self._cache:
                return np.ascontiguousarray(self.pose_positions()[:, anim])
            # The FK of the animated joints and their ancestors only (about half the joints of
            # a mocap skeleton): a joint's position depends on its ancestors alone, computed
            # by the same operations, so these are pose_positions' bits.
            sk = self.skeleton
            parents = np.asarray(sk.parents, dtype=np.int64)
            need = np.zeros(sk.num_joints, bool)
            for a in anim:
                while a >= 0 and not need[a]:
                    need[a], a = True, parents[a]
            idx = np.flatnonzero(need)  # ascending: still topologically ordered, the root first
            local = np.full(sk.num_joints, -1, np.int64)
            local[idx] = np.arange(idx.size)
            sub_parents = np.where(parents[idx] >= 0, local[np.maximum(parents[idx], 0)], -1)
            root = np.zeros((self.num_frames, 3), np.float32)
            root[:, 1] = self.root_height
            pos, _ = forward_kinematics(sub_parents, self.full_rotations()[:, idx], sk.offsets[idx], root)
            return np.ascontiguousarray((pos[:, local[anim]] / figure_height(sk)).astype(np.float32))

        return self.cached("animated_pose_positions", compute)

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
            raise CorpusError("the corpus has no grain scales", path=self.source)
        if name is None:
            return next(iter(self.scales.values()))
        key = str(name)
        if key not in self.scales:
            raise CorpusError(f"no grain scale {key!r} in the corpus (scales: {', '.join(self.scales)})",
                              path=self.source)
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
            return self.cached(("standardized_descriptors", s.name),
                               lambda: ((s.descriptors - s.descriptor_mean) / s.descriptor_std).astype(np.float32))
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
                              f"{s.name!r} ({s.length} frames)", path=self.source)
        if not 0 <= time <= dur:
            raise CorpusError(f"time {time:g} s is outside take {self.takes[t].name!r} (0..{dur:.2f} s)",
                              path=self.source)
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
            raise CorpusError(f"grain ids must be in 0..{len(s) - 1} for scale {s.name!r}", path=self.source)
        offsets = np.array([t.frame_offset for t in self.takes], dtype=np.int64)
        start = s.start[ids].astype(np.int64)
        if shifts is not None:
            start = start + np.asarray(shifts, dtype=np.int64).reshape(-1)
            frames = np.array([t.frames for t in self.takes], dtype=np.int64)[s.take[ids]]
            if start.size and (start.min() < 0 or np.any(start + s.length > frames)):
                raise CorpusError(f"shifted grains of scale {s.name!r} leave their takes", path=self.source)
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
        """The scale's model, loaded from its embedded safetensors blob (imports torch; cached)."""
        s = self.scale(scale)

        def load() -> "GrainModel":
            check_model_blob(s.model_blob, s.model_sha256, s.name, self.source)
            from ..model import GrainModel

            return GrainModel.from_bytes(s.model_blob, source=f"{self.source}:/scales/{s.name}/model")

        return self.cached(("model", s.name), load)

    def decoder(self, scale: str | int | None = None) -> "NumpyDecoder":
        """The scale's model's decoder in numpy, from the same blob (no torch; cached): what a
        render decodes with (:class:`corpus.model.NumpyDecoder`, the same grains as
        :meth:`model` ``.decode`` to float32 rounding)."""
        s = self.scale(scale)

        def load() -> "NumpyDecoder":
            check_model_blob(s.model_blob, s.model_sha256, s.name, self.source)
            from ..model.inference import NumpyDecoder

            return NumpyDecoder.from_bytes(s.model_blob, source=f"{self.source}:/scales/{s.name}/model")

        return self.cached(("decoder", s.name), load)

    def index(self, scale: str | int | None = None, space: str = "latent", kind: str = "auto") -> "GrainIndex":
        """A :class:`~corpus.index.GrainIndex` over a scale's latents or standardized descriptors (cached)."""
        if space not in ("latent", "descriptor"):
            raise CorpusError(f"unknown search space {space!r}; choose latent or descriptor")
        s = self.scale(scale)

        def build() -> "GrainIndex":
            from ..index import GrainIndex

            vec = s.latents if space == "latent" else self.standardized_descriptors(s.name)
            return GrainIndex(vec, takes=s.take, kind=kind)

        return self.cached(("index", s.name, space, kind), build)

    def catalog(self) -> Catalog:
        """The :class:`~corpus.catalog.Catalog` of this corpus."""
        return Catalog(
            fps=float(self.fps),
            scales={n: ScaleInfo(n, s.length, s.hop, s.latent_dim, len(s)) for n, s in self.scales.items()},
            takes={t.name: TakeInfo(t.name, t.frames, float(self.fps)) for t in self.takes},
            descriptors=DESCRIPTOR_NAMES,
            source=self.source or "",
        )

    def __repr__(self) -> str:
        sc = ", ".join(f"{n}: {len(s)} grains" for n, s in self.scales.items())
        return f"Corpus({self.source!r}, {len(self.takes)} takes, {self.num_frames} frames at {self.fps:g} fps, {sc})"
