"""Nearest-neighbour search over grain vectors (latent codes or standardized descriptors).

:class:`GrainIndex` answers "which grains are closest to this vector?" with Euclidean
distance, optionally within a radius, excluding a set of grains (a taboo list) and
restricted to some takes, for one query or a batch.

How it searches (measured in ``benchmarks/bench_index.py``; see ``docs/corpus.md``):

* **exact** (the default up to ``exact_limit`` = N x D = 2,000,000 numbers, e.g. 125,000
  grains of 16 dimensions): numpy brute force with precomputed squared norms and
  ``argpartition``. For one query at these sizes it is as fast as FAISS ``IndexFlatL2``
  with one OpenMP thread, and it keeps taboo masks and tie-breaking under our control.
* **ivf** above that: FAISS ``IndexIVFScalarQuantizer`` (8-bit codes, ``nlist =
  round(2.5 sqrt(N))`` lists, ``nprobe = 64``, seeded k-means), whose candidates are re-ranked
  with the exact float vectors. At 3M grains on 2 cores this answers a k=8 query in
  0.33-0.48 ms (16-32 dimensions) with recall@8 0.985-0.972 on clip-structured latents, where
  ``IVFFlat`` with ``nlist = sqrt(N)``, ``nprobe = 32`` needs 0.66-1.02 ms for 0.976-0.954
  (``benchmarks/bench_index.py``; ``codes="flat"`` and ``nlist``/``nprobe`` select it).
* **hnsw** on request: FAISS ``IndexHNSWFlat`` (M 32, efConstruction 200, efSearch 64).
  Fast to query, slow to build (minutes at 300k grains on 2 cores).

Every answer is re-ranked with exact distances computed from the differences themselves
(so a stored vector queried against itself is at distance exactly 0), then sorted by
``(distance, grain id)``: equal distances are broken by the smaller grain id, and the same
index and query always give the same answer. FAISS runs on one OpenMP thread (two threads
are slower for single queries on a 2-core machine).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

__all__ = ["GrainIndex", "SearchResult", "recall_at_k", "EXACT_LIMIT", "DEFAULT_NPROBE"]

#: Largest N x D searched exactly by default (about 0.4 ms per single query on 2 cores).
EXACT_LIMIT = 2_000_000
DEFAULT_NPROBE = 64
#: IVF lists per sqrt(N).
NLIST_FACTOR = 2.5
HNSW_M = 32
HNSW_EF_CONSTRUCTION = 200
HNSW_EF_SEARCH = 64
#: Extra candidates fetched before the exact re-rank (protects against rounding in the
#: ``|x|^2 - 2 x.q + |q|^2`` expansion reordering near-ties).
_RERANK_MARGIN = 8
#: Upper bound on queries x rows held in memory at once by a batch brute-force search.
_BATCH_ELEMENTS = 4_000_000
_ID_MAX = np.iinfo(np.int64).max
#: Batches at least this large use FAISS IndexFlatL2 for the exact candidates (its per-query
#: heap beats numpy's argpartition over a Q x N matrix: 0.08 vs 0.18 s for 1,000 queries on
#: 10k x 16 grains).
_FLAT_BATCH_MIN = 16


@dataclass
class SearchResult:
    """Neighbours of each query, nearest first.

    ``ids`` ``(Q, k)`` int64 grain ids (``-1`` where fewer than ``k`` grains qualify);
    ``distances`` ``(Q, k)`` float32 Euclidean distances (``inf`` where ``ids`` is ``-1``).
    For a single 1-D query both are ``(k,)``.
    """

    ids: np.ndarray
    distances: np.ndarray

    def __iter__(self):
        yield self.ids
        yield self.distances


def recall_at_k(found: np.ndarray, truth: np.ndarray) -> float:
    """Mean fraction of the true ``k`` nearest neighbours that ``found`` contains.

    ``found``, ``truth``: ``(Q, k)`` grain ids (``-1`` entries of ``truth`` are ignored).
    """
    found = np.atleast_2d(found)
    truth = np.atleast_2d(truth)
    scores = []
    for f, t in zip(found, truth):
        t = t[t >= 0]
        if t.size:
            scores.append(np.isin(t, f).mean())
    return float(np.mean(scores)) if scores else 1.0


class GrainIndex:
    """k-nearest-neighbour search over ``N`` vectors of ``D`` dimensions.

    Parameters
    ----------
    vectors : ``(N, D)`` array (converted to float32, copied).
    takes : ``(N,)`` int, the take of each vector, for ``search(..., takes=...)``; optional.
    kind : ``"auto"`` (exact up to ``exact_limit``, else ``"ivf"``), ``"exact"``, ``"ivf"``
        or ``"hnsw"``.
    exact_limit : N x D up to which ``"auto"`` searches exactly.
    nlist, nprobe : IVF lists (default ``round(2.5 sqrt(N))``) and lists probed per query.
    codes : how IVF stores vectors: ``"sq8"`` (8-bit scalar quantizer, the default) or ``"flat"``.
    seed : seed of the IVF k-means (same vectors + seed give the same index).
    """

    def __init__(
        self,
        vectors: np.ndarray,
        takes: np.ndarray | None = None,
        kind: str = "auto",
        *,
        exact_limit: int = EXACT_LIMIT,
        nlist: int | None = None,
        nprobe: int = DEFAULT_NPROBE,
        codes: str = "sq8",
        seed: int = 0,
    ):
        x = np.ascontiguousarray(vectors, dtype=np.float32)
        if x.ndim != 2:
            raise ValueError(f"vectors must be (N, D), got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("vectors contain NaN or infinity")
        self.vectors = x
        self.norms = np.einsum("nd,nd->n", x, x)
        n, d = x.shape
        self.takes = None if takes is None else np.asarray(takes, dtype=np.int64)
        if self.takes is not None and self.takes.shape != (n,):
            raise ValueError(f"takes must have one entry per vector ({n}), got {self.takes.shape}")
        if kind == "auto":
            kind = "exact" if n * d <= exact_limit or n < 1024 else "ivf"
        if kind not in ("exact", "ivf", "hnsw"):
            raise ValueError(f"unknown index kind {kind!r}; choose auto, exact, ivf or hnsw")
        self.kind = kind
        self.exact_limit = exact_limit
        self.nprobe = nprobe
        self._faiss = None
        self._flat = None
        self._subsets: dict[tuple[int, ...], np.ndarray] = {}
        if codes not in ("sq8", "flat"):
            raise ValueError(f"unknown IVF codes {codes!r}; choose sq8 or flat")
        if kind != "exact":
            self._faiss = _build_faiss(x, kind, nlist, seed, codes)

    def __len__(self) -> int:
        return self.vectors.shape[0]

    @property
    def dim(self) -> int:
        return self.vectors.shape[1]

    def __repr__(self) -> str:
        return f"GrainIndex(kind={self.kind!r}, n={len(self)}, dim={self.dim})"

    # --- public -------------------------------------------------------------------------
    def search(
        self,
        queries: np.ndarray,
        k: int = 8,
        *,
        radius: float | None = None,
        exclude: Iterable[int] | Sequence[Iterable[int]] | None = None,
        takes: Iterable[int] | None = None,
    ) -> SearchResult:
        """The ``k`` nearest grains of each query.

        Parameters
        ----------
        queries : ``(D,)`` one query or ``(Q, D)`` a batch.
        k : neighbours per query.
        radius : keep only neighbours at Euclidean distance ``<= radius``.
        exclude : grain ids never returned (a taboo list): one collection for every query,
            or for a batch a sequence of ``Q`` collections, one per query.
        takes : take indices the neighbours must come from (needs ``takes`` at construction).

        Returns
        -------
        :class:`SearchResult`, nearest first, ties by grain id, padded with ``-1``/``inf``.
        """
        q = np.asarray(queries, dtype=np.float32)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise ValueError(f"queries must be ({self.dim},) or (Q, {self.dim}), got shape {np.shape(queries)}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        excl = _exclusions(exclude, len(q))
        rows = None if takes is None else self._rows_of_takes(takes)
        fetch = k + _RERANK_MARGIN
        brute = self.kind == "exact" or (rows is not None and rows.size * self.dim <= self.exact_limit)
        if brute and len(q) == 1:
            ids, dist = self._search_one(q[0], k, fetch, rows, None if excl is None else excl[0], radius)
            return SearchResult(ids, dist) if single else SearchResult(ids[None], dist[None])
        if brute and rows is None and len(q) >= _FLAT_BATCH_MIN:
            cand = self._flat_candidates(q, fetch, excl)
        elif brute:
            cand = self._brute_candidates(q, fetch, rows, excl)  # excluded rows are masked
        else:
            # Approximate search cannot mask: fetch enough to survive removing the taboo.
            cand = self._faiss_candidates(q, fetch + (max(len(e) for e in excl) if excl else 0), rows)
        ids, dist = self._rerank(q, cand, k, excl, radius)
        if single:
            return SearchResult(ids[0], dist[0])
        return SearchResult(ids, dist)

    def distance(self, query: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Exact Euclidean distances ``(len(ids),)`` from ``query (D,)`` to the given grains."""
        diff = self.vectors[np.asarray(ids, dtype=np.int64)] - np.asarray(query, dtype=np.float32)
        return np.sqrt(np.einsum("nd,nd->n", diff, diff))

    # --- internals ------------------------------------------------------------------------
    def _rows_of_takes(self, takes: Iterable[int]) -> np.ndarray:
        if self.takes is None:
            raise ValueError("this index was built without take labels; cannot restrict to takes")
        key = tuple(sorted({int(t) for t in takes}))
        rows = self._subsets.get(key)
        if rows is None:
            rows = np.nonzero(np.isin(self.takes, key))[0].astype(np.int64)
            self._subsets[key] = rows
        return rows

    def _search_one(self, q: np.ndarray, k: int, fetch: int, rows: np.ndarray | None,
                    excl: np.ndarray | None, radius: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Exact search for one query: the latency-critical path, kept free of 2-D overhead."""
        x = self.vectors if rows is None else self.vectors[rows]
        nrm = self.norms if rows is None else self.norms[rows]
        n = x.shape[0]
        d = nrm - 2.0 * (x @ q)
        if excl is not None and excl.size:
            d[excl if rows is None else _local_rows(rows, excl)] = np.inf
        if fetch < n:
            part = np.argpartition(d, fetch)
            c = part[:fetch]
            worst = d[c].max()
            # The (fetch+1)-th smallest equal to the worst kept: a tie at the cut, so take
            # every tied row and let the id decide.
            if d[part[fetch]] == worst and np.isfinite(worst):
                c = np.nonzero(d <= worst)[0]
        else:
            c = np.arange(n)
        c = c[np.isfinite(d[c])]
        ids = c if rows is None else rows[c]
        diff = self.vectors[ids] - q
        d2 = np.einsum("nd,nd->n", diff, diff, dtype=np.float64)
        if radius is not None:
            keep = d2 <= float(radius) ** 2
            ids, d2 = ids[keep], d2[keep]
        order = np.lexsort((ids, d2))[:k]
        out_ids = np.full(k, -1, dtype=np.int64)
        out_d = np.full(k, np.inf, dtype=np.float32)
        out_ids[: order.size] = ids[order]
        out_d[: order.size] = np.sqrt(d2[order])
        return out_ids, out_d

    def _brute_candidates(self, q: np.ndarray, fetch: int, rows: np.ndarray | None,
                          excl: list[np.ndarray] | None) -> np.ndarray:
        """``(Q, m)`` candidate grain ids (``-1`` padded): the ``fetch`` smallest expanded
        distances plus every row tied with the worst of them (so ties resolve by id)."""
        x = self.vectors if rows is None else self.vectors[rows]
        nrm = self.norms if rows is None else self.norms[rows]
        n = x.shape[0]
        if n == 0:
            return np.full((len(q), 1), -1, dtype=np.int64)
        m = min(fetch, n)
        step = max(1, _BATCH_ELEMENTS // n)
        blocks: list[list[np.ndarray]] = []
        for s in range(0, len(q), step):
            qb = q[s:s + step]
            d = nrm[None, :] - 2.0 * (qb @ x.T)  # |q|^2 is the same for every row: left out
            if excl:
                for i in range(len(qb)):
                    e = excl[s + i]
                    if e.size:
                        d[i, e if rows is None else _local_rows(rows, e)] = np.inf
            if m < n:
                part = np.argpartition(d, m - 1, axis=1)[:, :m]
            else:
                part = np.broadcast_to(np.arange(n), (len(qb), n))
            cand = np.take_along_axis(d, part, axis=1)
            worst = cand.max(axis=1)
            tied = np.zeros(len(qb), dtype=bool)
            if m < n:
                tied = np.isfinite(worst) & (np.count_nonzero(d <= worst[:, None], axis=1) > m)
            block = []
            for i in range(len(qb)):
                c = np.nonzero(d[i] <= worst[i])[0] if tied[i] else part[i][np.isfinite(cand[i])]
                block.append(c if rows is None else rows[c])
            blocks.append(block)
        return _pad([c for block in blocks for c in block])

    def _flat_candidates(self, q: np.ndarray, fetch: int, excl: list[np.ndarray] | None) -> np.ndarray:
        """Exact candidates of a batch from FAISS ``IndexFlatL2`` (excluded ids filtered later).

        One extra neighbour is fetched to see ties at the cut; those queries (rare) are
        answered again by the numpy path, which takes every tied row.
        """
        import faiss

        faiss.omp_set_num_threads(1)
        if self._flat is None:
            self._flat = faiss.IndexFlatL2(self.dim)
            self._flat.add(self.vectors)
        extra = max(len(e) for e in excl) if excl else 0
        m = min(fetch + extra, len(self))
        if m >= len(self):
            return self._brute_candidates(q, fetch, None, excl)
        dist, ids = self._flat.search(q, m + 1)
        cand = ids[:, :m].astype(np.int64)
        tied = np.nonzero(dist[:, m - 1] == dist[:, m])[0]
        if tied.size:
            sub = self._brute_candidates(q[tied], fetch, None, None if excl is None else [excl[i] for i in tied])
            width = max(cand.shape[1], sub.shape[1])
            cand = np.pad(cand, ((0, 0), (0, width - cand.shape[1])), constant_values=-1)
            cand[tied] = np.pad(sub, ((0, 0), (0, width - sub.shape[1])), constant_values=-1)
        return cand

    def _faiss_candidates(self, q: np.ndarray, fetch: int, rows: np.ndarray | None) -> np.ndarray:
        import faiss

        faiss.omp_set_num_threads(1)
        fetch = min(fetch, len(self))
        sel = None if rows is None else faiss.IDSelectorBatch(rows)
        if self.kind == "ivf":
            self._faiss.nprobe = self.nprobe
            params = None if sel is None else faiss.SearchParametersIVF(nprobe=self.nprobe, sel=sel)
        else:
            ef = max(HNSW_EF_SEARCH, fetch)
            self._faiss.hnsw.efSearch = ef
            params = None if sel is None else faiss.SearchParametersHNSW(efSearch=ef, sel=sel)
        # FAISS computes a batch's distances to the coarse centroids with BLAS from
        # distance_compute_blas_threshold (20) queries on and with a SIMD loop below: the last
        # bits differ, and near a tie so do the lists probed. Always the SIMD loop: a query's
        # candidates then never depend on the other queries of its batch.
        threshold = faiss.cvar.distance_compute_blas_threshold
        faiss.cvar.distance_compute_blas_threshold = 2 ** 30
        try:
            if params is None:
                _, ids = self._faiss.search(q, fetch)
            else:
                _, ids = self._faiss.search(q, fetch, params=params)
        finally:
            faiss.cvar.distance_compute_blas_threshold = threshold
        return ids.astype(np.int64)

    def _rerank(self, q: np.ndarray, cand: np.ndarray, k: int, excl: list[np.ndarray] | None,
                radius: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Exact distances of the candidates ``(Q, m)``; the ``k`` best by (distance, id)."""
        valid = cand >= 0
        if excl:
            shared = all(e is excl[0] for e in excl)
            if shared and excl[0].size:
                valid &= ~np.isin(cand, excl[0])
            elif not shared:
                for i, e in enumerate(excl):
                    if e.size:
                        valid[i] &= ~np.isin(cand[i], e)
        safe = np.where(valid, cand, 0)
        diff = self.vectors[safe] - q[:, None, :]
        d2 = np.einsum("qmd,qmd->qm", diff, diff, dtype=np.float64)
        if radius is not None:
            valid &= d2 <= float(radius) ** 2
        d2 = np.where(valid, d2, np.inf)
        key_id = np.where(valid, cand, _ID_MAX)
        by_id = np.argsort(key_id, axis=1, kind="stable")
        by_dist = np.argsort(np.take_along_axis(d2, by_id, axis=1), axis=1, kind="stable")
        order = np.take_along_axis(by_id, by_dist, axis=1)[:, :k]
        ids = np.take_along_axis(np.where(valid, cand, -1), order, axis=1)
        dist = np.sqrt(np.take_along_axis(d2, order, axis=1)).astype(np.float32)
        if ids.shape[1] < k:
            pad = k - ids.shape[1]
            ids = np.pad(ids, ((0, 0), (0, pad)), constant_values=-1)
            dist = np.pad(dist, ((0, 0), (0, pad)), constant_values=np.inf)
        return ids, dist


def _pad(rows: list[np.ndarray]) -> np.ndarray:
    """Stack id arrays of different lengths into ``(len(rows), max_len)``, ``-1`` padded."""
    width = max(1, max(len(r) for r in rows))
    out = np.full((len(rows), width), -1, dtype=np.int64)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


def _exclusions(exclude, nq: int) -> list[np.ndarray] | None:
    """``exclude`` as one sorted id array per query (``None`` when nothing is excluded).

    A collection of ints applies to every query; a list/tuple of collections (one per
    query, ``nq`` of them) gives each query its own.
    """
    if exclude is None:
        return None
    if isinstance(exclude, (list, tuple)) and exclude and not np.isscalar(exclude[0]) \
            and not (isinstance(exclude[0], np.ndarray) and exclude[0].ndim == 0):
        if len(exclude) != nq:
            raise ValueError(f"exclude has {len(exclude)} per-query lists for {nq} queries")
        return [np.unique(np.fromiter((int(i) for i in e), dtype=np.int64)) for e in exclude]
    ids = exclude if isinstance(exclude, np.ndarray) else np.fromiter((int(i) for i in exclude), dtype=np.int64)
    shared = np.unique(np.asarray(ids, dtype=np.int64).ravel())
    return [shared] * nq


def _local_rows(rows: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Positions within the sorted subset ``rows`` of those ``ids`` that belong to it."""
    pos = np.searchsorted(rows, ids)
    pos = np.clip(pos, 0, len(rows) - 1)
    return pos[rows[pos] == ids]


def _build_faiss(x: np.ndarray, kind: str, nlist: int | None, seed: int, codes: str = "sq8"):
    import faiss

    n, d = x.shape
    if kind == "hnsw":
        # One thread: a multi-threaded HNSW build inserts in a racy order, so two builds of
        # the same vectors would differ.
        faiss.omp_set_num_threads(1)
        index = faiss.IndexHNSWFlat(d, HNSW_M)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
        index.hnsw.efSearch = HNSW_EF_SEARCH
        index.add(x)
        return index
    # k-means and list assignment are deterministic on any number of threads: use the cores.
    faiss.omp_set_num_threads(max(1, os.cpu_count() or 1))
    nlist = int(round(NLIST_FACTOR * np.sqrt(n))) if nlist is None else int(nlist)
    nlist = max(1, min(nlist, n))
    quantizer = faiss.IndexFlatL2(d)
    if codes == "sq8":
        index = faiss.IndexIVFScalarQuantizer(quantizer, d, nlist, faiss.ScalarQuantizer.QT_8bit, faiss.METRIC_L2)
    else:
        index = faiss.IndexIVFFlat(quantizer, d, nlist, faiss.METRIC_L2)
    index.cp.seed = seed
    index.cp.min_points_per_centroid = 1  # small corpora forced to IVF: no FAISS warning
    # k-means on a seeded sample of 64 points per list (FAISS would subsample at 256).
    rng = np.random.default_rng(seed)
    m = min(n, 64 * nlist)
    sample = x if m == n else x[np.sort(rng.choice(n, m, replace=False))]
    index.train(sample)
    index.add(x)
    index.nprobe = DEFAULT_NPROBE
    return index
