"""Corpus build time and nearest-neighbour latency, against numpy brute force in the same run.

    python benchmarks/bench_index.py                 # default corpus build + 10k/300k/3M grains
    python benchmarks/bench_index.py --quick         # skip 3M
    python benchmarks/bench_index.py --no-build      # index only
    python benchmarks/bench_index.py --json out.json

What it measures (medians; 2-core machines are noisy, so the load average is printed too):

* building the default corpus (``gdance corpus build tests/data/cmu_salsa tests/data/cmu_salsa_lead
  --source-fps 60 --fps 50 --model default``) into a temporary file: seconds and file size, then
  ``read_catalog`` and ``Corpus.open`` times;
* for each size (the default corpus's own latents, and synthetic clip-structured latents of
  300k and 3M grains at the default scales' latent sizes): single-query k=8 latency and the
  time of one batch of 1,000 queries, for

  - ``numpy``: the bare brute force (precomputed norms, one mat-vec, ``argpartition``);
  - ``flat``: FAISS ``IndexFlatL2`` on one OpenMP thread;
  - ``GrainIndex``: what gdance uses (``kind="auto"``: exact brute force with exact re-ranking
    and id tie-breaking up to N x D = 2e6, else IVF), and IVF / HNSW variants;

  with recall@8 of every approximate index against the exact answer.

Synthetic latents imitate real ones: clips of 1,000 consecutive grains whose codes follow an
AR(1) walk (correlation 0.95 between neighbours, unit variance), so neighbourhoods are clip
segments rather than isotropic noise (isotropic Gaussian data is the worst case for IVF/HNSW
and unlike a corpus). Queries are corpus vectors plus small noise (sd 0.05).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

# One thread everywhere (numpy's BLAS too), as FAISS runs for single queries: a fair comparison,
# and multi-threaded BLAS spins badly on a shared 2-core machine.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corpus.index import GrainIndex, recall_at_k  # noqa: E402


def median_ms(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e3)


def clip_latents(n: int, d: int, rng: np.random.Generator, clip: int = 1000, rho: float = 0.95) -> np.ndarray:
    clips = -(-n // clip)
    z = np.empty((clips, clip, d), np.float32)
    z[:, 0] = rng.standard_normal((clips, d))
    noise = np.float32(np.sqrt(1 - rho * rho))
    for t in range(1, clip):
        z[:, t] = rho * z[:, t - 1] + noise * rng.standard_normal((clips, d), dtype=np.float32)
    return np.ascontiguousarray(z.reshape(-1, d)[:n])


def numpy_knn(x: np.ndarray, norms: np.ndarray, q: np.ndarray, k: int) -> np.ndarray:
    d = norms - 2.0 * (x @ q)
    i = np.argpartition(d, k)[:k]
    return i[np.argsort(d[i])]


def numpy_knn_batch(x: np.ndarray, norms: np.ndarray, q: np.ndarray, k: int) -> np.ndarray:
    out = np.empty((len(q), k), np.int64)
    step = max(1, 4_000_000 // len(x))
    for s in range(0, len(q), step):
        d = norms[None] - 2.0 * (q[s:s + step] @ x.T)
        i = np.argpartition(d, k, axis=1)[:, :k]
        o = np.argsort(np.take_along_axis(d, i, 1), axis=1)
        out[s:s + step] = np.take_along_axis(i, o, 1)
    return out


def bench_size(label: str, x: np.ndarray, rng: np.random.Generator, variants: list[tuple[str, dict]],
               singles: int, batch: int = 1000, k: int = 8) -> list[dict]:
    import faiss

    faiss.omp_set_num_threads(1)
    n, d = x.shape
    q = x[rng.choice(n, batch, replace=False)] + np.float32(0.05) * rng.standard_normal((batch, d), dtype=np.float32)
    norms = np.einsum("nd,nd->n", x, x)
    big = n * d > 50_000_000
    rows: list[dict] = []

    def row(method, single, batch_s, recall=None, build=None, extra=""):
        r = {"size": label, "n": n, "dim": d, "method": method, "single_ms": round(single, 4),
             "batch1000_s": None if batch_s is None else round(batch_s, 4),
             "recall8": None if recall is None else round(recall, 4),
             "build_s": None if build is None else round(build, 2), "note": extra}
        rows.append(r)
        print(f"  {label:>8} D={d:<3} {method:<34} single {single:8.3f} ms   "
              f"1000 {'-' if batch_s is None else f'{batch_s:7.3f} s'}   "
              f"recall@8 {'exact' if recall is None else f'{recall:.3f}'}"
              f"{'' if build is None else f'   build {build:.1f} s'} {extra}", flush=True)

    reps = max(20, singles // (10 if big else 1))
    it = iter(range(10**9))
    single = median_ms(lambda: numpy_knn(x, norms, q[next(it) % batch], k), reps)
    t = time.perf_counter()
    truth = numpy_knn_batch(x, norms, q, k)
    row("numpy brute force", single, time.perf_counter() - t)

    flat = faiss.IndexFlatL2(d)
    flat.add(x)
    it = iter(range(10**9))
    single = median_ms(lambda: flat.search(q[next(it) % batch][None], k), reps)
    t = time.perf_counter()
    flat.search(q, k)
    row("faiss IndexFlatL2 (1 thread)", single, time.perf_counter() - t)
    del flat

    for name, kw in variants:
        t = time.perf_counter()
        index = GrainIndex(x, **kw)
        build = time.perf_counter() - t
        it = iter(range(10**9))
        single = median_ms(lambda: index.search(q[next(it) % batch], k), singles)
        t = time.perf_counter()
        found = index.search(q, k)
        batch_s = time.perf_counter() - t
        recall = None if index.kind == "exact" else recall_at_k(found.ids, truth)
        if index.kind == "exact":
            assert recall_at_k(found.ids, truth) > 0.999  # the same answer as plain numpy
        row(f"GrainIndex {name} [{index.kind}]", single, batch_s, recall, build)
        del index
    return rows


def ivf_alternatives(n: int) -> list[tuple[str, dict]]:
    """IVF settings compared with the default (auto = sq8 codes, nlist 2.5 sqrt(N), nprobe 64)."""
    r = int(round(np.sqrt(n)))
    return [
        ("ivf flat nlist=sqrt(N) nprobe=32", {"kind": "ivf", "codes": "flat", "nlist": r, "nprobe": 32}),
        ("ivf sq8 nlist=4sqrt(N) nprobe=32", {"kind": "ivf", "nlist": 4 * r, "nprobe": 32}),
    ]


def bench_build(out: Path) -> dict:
    from corpus.errors import GdanceError
    from corpus.store import Corpus, build_corpus, load_scale_sources, read_catalog

    try:
        sources = load_scale_sources(["default"])
    except GdanceError as e:
        print(f"  default corpus build skipped: {e}")
        return {}
    t = time.perf_counter()
    build_corpus([ROOT / "tests" / "data" / "cmu_salsa", ROOT / "tests" / "data" / "cmu_salsa_lead"], out, sources, fps=50, source_fps=60)
    build = time.perf_counter() - t
    t = time.perf_counter()
    read_catalog(out)
    cat_ms = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    c = Corpus.open(out)
    open_ms = (time.perf_counter() - t) * 1e3
    res = {"build_s": round(build, 2), "size_mb": round(out.stat().st_size / 1e6, 2),
           "read_catalog_ms": round(cat_ms, 2), "open_ms": round(open_ms, 1),
           "scales": {n: len(s) for n, s in c.scales.items()}, "frames": c.num_frames}
    print(f"  default corpus: built in {build:.1f} s, {res['size_mb']} MB; read_catalog {cat_ms:.1f} ms, "
          f"Corpus.open {open_ms:.0f} ms; grains {res['scales']}")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 3M-grain case")
    ap.add_argument("--no-build", action="store_true", help="skip building the default corpus")
    ap.add_argument("--no-hnsw", action="store_true", help="skip HNSW at 300k (about 5 minutes to build per size)")
    ap.add_argument("--hnsw-3m", action="store_true", help="also build HNSW at 3M (about an hour on 2 cores)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    results: dict = {"load_average": os.getloadavg()[0], "cores": os.cpu_count(), "rows": []}
    rng = np.random.default_rng(0)

    with tempfile.TemporaryDirectory() as tmp:
        corpus_file = Path(tmp) / "default.h5"
        if not args.no_build:
            results["build"] = bench_build(corpus_file)
        from corpus.store import DEFAULT_CORPUS, Corpus

        src = corpus_file if corpus_file.exists() else DEFAULT_CORPUS
        dims = [16, 32]
        if src.exists():
            c = Corpus.open(src)
            print(f"default size: the latents of {src.name}")
            for name, s in c.scales.items():
                results["rows"] += bench_size(f"default/{name}", s.latents, rng, [("auto", {})], singles=2000)
            dims = sorted({s.latent_dim for s in c.scales.values()} | {16, 32})
        else:
            print("default size: no default corpus; synthetic 10k grains")
            for d in (16, 32):
                results["rows"] += bench_size("10k", clip_latents(10_000, d, rng), rng, [("auto", {})], singles=2000)

    for d in dims:
        x = clip_latents(300_000, d, rng)
        variants = [("auto", {})] + ivf_alternatives(len(x))
        if not args.no_hnsw:
            variants.append(("hnsw M32 efC200 efS64", {"kind": "hnsw"}))
        results["rows"] += bench_size("300k", x, rng, variants, singles=500)
        del x
    if not args.quick:
        for d in dims:
            x = clip_latents(3_000_000, d, rng)
            variants = [("auto", {})] + ivf_alternatives(len(x))
            if args.hnsw_3m:
                variants.append(("hnsw M32 efC200 efS64", {"kind": "hnsw"}))
            results["rows"] += bench_size("3M", x, rng, variants, singles=300)
            del x
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
