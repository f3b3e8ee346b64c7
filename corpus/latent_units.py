"""The latent unit of a scale: how far one grain's move is in that scale's latent space.

Latent codes have no natural size: at scale 8 of the default corpus consecutive grains of a
take are 0.70 apart, at scale 64 they are 6.0 apart, and another model or corpus gives other
numbers. So a score's latent amounts (a walk's ``step`` and ``limit``, an ``offset``, a match
``radius``) are counted in **latent units** of their scale: the median latent distance between
consecutive grains of a take, one ``hop`` apart -- the distance recorded movement travels from
one grain to the next. A walk of ``step 1`` moves about as far per event as the recordings do
per grain.

The unit is a property of the corpus (its latents and take boundaries), computed in one
vectorized pass per scale and kept on the :class:`~corpus.store.Corpus`
(:meth:`~corpus.store.Corpus.cached`).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from .errors import CorpusError

if TYPE_CHECKING:
    from .store import Corpus

__all__ = ["latent_unit", "latent_units", "read_latent_units"]


def latent_unit(latents: np.ndarray, takes: np.ndarray, starts: np.ndarray | None = None,
                hop: int | None = None) -> float:
    """The median Euclidean distance between consecutive grains of a take.

    ``latents`` ``(N, D)`` in take order, then start order; ``takes`` ``(N,)`` each grain's take.
    With ``starts`` ``(N,)`` (start frames) and ``hop``, only pairs exactly ``hop`` frames apart
    count (all consecutive pairs of a take when there are none). Raises :class:`CorpusError`
    when no take has two grains.
    """
    z = np.asarray(latents, dtype=np.float64)
    t = np.asarray(takes)
    same = t[1:] == t[:-1]
    if starts is not None and hop is not None:
        one_hop = same & (np.diff(np.asarray(starts, dtype=np.int64)) == int(hop))
        if one_hop.any():
            same = one_hop
    if not same.any():
        raise CorpusError("no take has two grains at this scale: the latent unit is undefined")
    return float(_median(np.linalg.norm(np.diff(z, axis=0), axis=1)[same]))


def _median(x: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D float64 array, the same bits: the middle value, or the
    mean of the two middle ones (NaN if any value is NaN). Written out because ``np.median``'s
    NaN check imports ``numpy.ma``, 50 ms of every render's start-up."""
    n = x.size
    k = n // 2
    part = np.partition(x, [k - 1, k, n - 1] if n % 2 == 0 else [k, n - 1])
    if np.isnan(part[-1]):  # partition sorts NaN last
        return float("nan")
    return float(part[k]) if n % 2 else float(np.mean(part[k - 1:k + 1]))


def latent_units(corpus: Corpus) -> dict[str, float]:
    """``{scale name: latent unit}`` of every scale of ``corpus`` (:func:`latent_unit`; cached
    on the corpus)."""

    def compute() -> dict[str, float]:
        return {name: latent_unit(s.latents, s.take, s.start, s.hop) for name, s in corpus.scales.items()}

    return corpus.cached(("latent_units",), compute)


def read_latent_units(path_or_default: str | os.PathLike) -> dict[str, float]:
    """:func:`latent_units` of the corpus file at ``path_or_default`` (``"default"``: the embedded one)."""
    from .store import Corpus

    return latent_units(Corpus.open(path_or_default))
