"""The in-memory records of a corpus: one take, one grain scale, and what a build needs per scale."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Take", "Scale", "ScaleSource"]


@dataclass(frozen=True)
class Take:
    """One recording in the corpus.

    ``frames`` at the corpus fps after the trim; ``frame_offset`` is its first row in the
    frame tables; ``floor`` (file units) is the lowest any joint or end site reaches (what
    the ``root_height`` descriptor is measured from). ``repairs`` ``(R, 2)`` int32 lists the
    values the build's glitch cleaning replaced, as ``(source frame, joint)`` with joint
    ``-1`` for the root position (:func:`corpus.glitches.repaired_pairs`); empty when the
    take was clean or kept as recorded; ``cleaned`` whether the build looked for glitches
    (``False`` for a take kept as recorded and for files older than the repair tables).
    ``performer``: who danced it (:mod:`corpus.store.performers`), ``""`` when unknown.
    """

    name: str
    source_file: str
    source_sha256: str
    source_fps: float
    frames: int
    frame_offset: int
    floor: float
    repairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int32), compare=False)
    cleaned: bool = False
    performer: str = ""

    @property
    def repaired_frames(self) -> np.ndarray:
        """``(n,)`` sorted source frames where anything was repaired."""
        return np.unique(np.asarray(self.repairs).reshape(-1, 2)[:, 0]).astype(np.int64)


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
