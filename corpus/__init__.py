"""gdance corpus: from motion-capture recordings to a searchable grain corpus.

The public API (every name is listed in docs/api.md)::

    import corpus
    take = corpus.read_bvh("tests/data/cmu_salsa/61_03.bvh", fps=60)   # Motion
    c = corpus.open("default")                                           # Corpus, read whole
    z = c.latents("8")                                                   # (N, 16) float32
    grains = c.grain_features("8", [0, 1, 2])                            # Grains (3, 8, J, 4)
    codes = corpus.encode(c, grains, "8")                                # (3, 16) float32
    back = corpus.decode(c, codes, "8")                                  # Grains (3, 8, J, 4)
    found = corpus.nearest(c, codes[0], k=8, scale="8")                  # SearchResult
    poses = corpus.grains_to_motion(back, c.skeleton)                    # Motion, grains end to end

Importing this package is light: numpy only. Names that need torch or FAISS
(:class:`GrainModel`, :class:`GrainIndex`, :func:`load_model`) are loaded on first use, and the
helpers import them only when called, so ``gdance check`` never pays for torch.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from . import quat
from .bvh import format_bvh, parse_bvh, read_bvh, write_bvh
from .catalog import Catalog
from .errors import BVHError, CorpusError, GdanceError
from .fk import figure_height, fk_motion, forward_kinematics
from .grains import (
    Features,
    Grains,
    cut_grains,
    integrate_root,
    motion_features,
    prepare_take,
)
from .lazy import lazy_names
from .motion import EndSite, Motion, Skeleton
from .store import Corpus, add_takes, build_corpus, load_scale_sources, read_catalog

if TYPE_CHECKING:  # heavy: only for type checkers
    from .index import GrainIndex, SearchResult
    from .model import GrainModel

__all__ = [
    "BVHError",
    "Catalog",
    "Corpus",
    "CorpusError",
    "EndSite",
    "Features",
    "GdanceError",
    "GrainIndex",
    "GrainModel",
    "Grains",
    "Motion",
    "SearchResult",
    "Skeleton",
    "add_takes",
    "build_corpus",
    "cut_grains",
    "decode",
    "encode",
    "figure_height",
    "fk_motion",
    "format_bvh",
    "forward_kinematics",
    "grains_to_motion",
    "integrate_root",
    "load_model",
    "load_scale_sources",
    "motion_features",
    "nearest",
    "open",
    "parse_bvh",
    "prepare_take",
    "read_bvh",
    "read_catalog",
    "write_bvh",
]

#: Heavy names, imported on first attribute access: name -> (module, attribute).
_LAZY = {
    "GrainModel": ("corpus.model", "GrainModel"),
    "load_model": ("corpus.model", "load_model"),
    "GrainIndex": ("corpus.index", "GrainIndex"),
    "SearchResult": ("corpus.index", "SearchResult"),
}


__getattr__, __dir__ = lazy_names(__name__, globals(), _LAZY)
def open(path_or_default: str | os.PathLike = "default") -> Corpus:
    """Read a corpus file whole into memory (``"default"``: the embedded CMU salsa corpus).

    Same as :meth:`Corpus.open`. The corpus holds every take's per-frame features at its
    ``fps`` (50 for the default), and per grain scale (``"8"``, ``"64"``: grain length in
    frames) the grains' latent codes ``(N, D)`` and descriptors ``(N, K)``. Raises
    :class:`CorpusError` naming the file when it is missing, corrupt or of a newer format.
    Opening does not import torch; :meth:`Corpus.model` and :meth:`Corpus.index` do, lazily
    (:meth:`Corpus.decoder` does not).
    """
    return Corpus.open(path_or_default)


def encode(corpus: Corpus, grains: Grains, scale: str | int | None = None) -> np.ndarray:
    """Latent codes ``(N, D)`` float32 of ``grains`` (``(N, L, J, 4)``, ``L`` = the scale's length)
    by the model of ``scale`` (default: the corpus's first scale). Deterministic; imports torch."""
    return corpus.model(scale).encode(grains)


def decode(corpus: Corpus, z: np.ndarray, scale: str | int | None = None) -> Grains:
    """Grains decoded from latent codes ``z`` ``(N, D)`` (or one ``(D,)``) by the model of ``scale``.

    Returns :class:`Grains` with ``rotations`` ``(N, L, J, 4)`` unit quaternions (w, x, y, z),
    heading-free root; ``root_height`` ``(N, L)`` in file units; ``root_velocity`` ``(N, L, 3)``
    units/s in the dancer's heading frame; ``yaw_rate`` ``(N, L)`` rad/s. Decodes as a render
    does, with numpy (:meth:`Corpus.decoder`); imports no torch.
    """
    return corpus.decoder(scale).decode(z)


def nearest(corpus: Corpus, queries: np.ndarray, k: int = 8, scale: str | int | None = None,
            space: str = "latent") -> SearchResult:
    """The ``k`` grains of ``scale`` nearest each query, nearest first.

    ``queries`` : ``(D,)`` or ``(Q, D)`` latent codes (``space="latent"``) or standardized
    descriptors (``space="descriptor"``). Returns a :class:`SearchResult` whose ``ids`` and
    ``distances`` (Euclidean) are ``(k,)`` or ``(Q, k)``. Uses the corpus's cached index
    (FAISS when installed and the scale is large, exact search otherwise).
    """
    return corpus.index(scale, space=space).search(queries, k)


def grains_to_motion(grains: Grains, skeleton: Skeleton, ids: Sequence[int] | None = None,
                     name: str = "grains") -> Motion:
    """Grains end to end as one :class:`Motion` (``len(ids) * L`` frames at ``grains.fps``).

    Each grain starts at the origin facing +Z (its root velocities and yaw rates integrated
    from there, height from ``root_height``), so consecutive grains jump back to the origin:
    this is for looking at grains (contact sheets, files), not a mix. ``ids`` picks and
    orders grains (default all). Root positions in file units.
    """
    sel = np.arange(len(grains)) if ids is None else np.asarray(ids, dtype=np.int64)
    n, length = sel.size, grains.length
    pos, head = integrate_root(grains.root_velocity[sel], grains.yaw_rate[sel], grains.fps)  # (n, L, 3), (n, L)
    pos[..., 1] = grains.root_height[sel]
    rot = grains.rotations[sel].astype(np.float64).copy()
    rot[..., 0, :] = quat.multiply(quat.from_yaw(head), rot[..., 0, :])
    j = skeleton.num_joints
    return Motion(skeleton, float(grains.fps), pos.reshape(n * length, 3).astype(np.float32),
                  rot.reshape(n * length, j, 4).astype(np.float32), name=name)
