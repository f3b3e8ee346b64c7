"""Nearest-neighbour search: exact answers against a plain reference, approximate recall on a real corpus."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from corpus.index import GrainIndex, recall_at_k

DATA = Path(__file__).parent / "data" / "cmu_salsa"


def reference(x: np.ndarray, q: np.ndarray, k: int, allowed: np.ndarray | None = None):
    """The k nearest rows by full float64 sort on (distance, id): what every search must return."""
    d = np.sqrt(((x.astype(np.float64) - q.astype(np.float64)) ** 2).sum(axis=1))
    ids = np.arange(len(x)) if allowed is None else np.nonzero(allowed)[0]
    order = np.lexsort((ids, d[ids]))[:k]
    return ids[order], d[ids][order]


@pytest.fixture(scope="module")
def random_vectors():
    rng = np.random.default_rng(3)
    return rng.standard_normal((3000, 12)).astype(np.float32)


@pytest.fixture(scope="module")
def real_latents():
    """Latent codes of every 8-frame grain (hop 1) of three real takes, from a PCA-initialized model."""
    import torch

    from corpus import read_bvh
    from corpus.grains import cut_grains, motion_features, prepare_take
    from corpus.model import GrainModel, preset

    torch.set_num_threads(1)
    takes = [prepare_take(read_bvh(DATA / f"{n}_scaled.bvh", fps=60), 50) for n in ("61_10", "61_05", "61_03")]
    grains = [cut_grains(motion_features(m), 8, 1) for m in takes]
    sk = takes[0].skeleton
    cfg = preset("8").replace(joint_indices=[int(j) for j in takes[0].animated_joints()], hidden=16, dense=16)
    model = GrainModel.from_training_grains(cfg, sk, grains[0], seed=0)
    z = np.concatenate([model.encode(g) for g in grains])
    labels = np.concatenate([np.full(len(g), i) for i, g in enumerate(grains)])
    return z, labels


def test_exact_search_matches_reference(random_vectors):
    x = random_vectors
    index = GrainIndex(x)
    assert index.kind == "exact"
    rng = np.random.default_rng(0)
    for q in rng.standard_normal((20, x.shape[1])).astype(np.float32):
        res = index.search(q, 8)
        ids, dist = reference(x, q, 8)
        assert np.array_equal(res.ids, ids)
        assert np.allclose(res.distances, dist, rtol=1e-5)


def test_batch_equals_single_queries(random_vectors):
    x = random_vectors
    index = GrainIndex(x)
    q = x[:50] + 0.01
    batch = index.search(q, 5)
    assert batch.ids.shape == (50, 5)
    for i in range(50):
        one = index.search(q[i], 5)
        assert np.array_equal(batch.ids[i], one.ids)
        assert np.allclose(batch.distances[i], one.distances)


def test_a_grain_is_its_own_nearest_neighbour_at_distance_zero(real_latents):
    z, labels = real_latents
    index = GrainIndex(z, takes=labels)
    res = index.search(z, 2)
    assert np.all(res.distances[:, 0] == 0.0)
    # Rows are distinct real grains, so the nearest one is the grain itself.
    assert np.array_equal(res.ids[:, 0], np.arange(len(z)))
    assert np.all(res.distances[:, 1] > 0)


def test_ties_are_broken_by_grain_id():
    x = np.zeros((40, 3), np.float32)
    x[::2] = 1.0  # two clusters of identical vectors, interleaved ids
    index = GrainIndex(x)
    res = index.search(np.full(3, 0.5, np.float32), 6)  # every row at the same distance
    assert np.array_equal(res.ids, np.arange(6))
    res = index.search(np.ones(3, np.float32), 4)
    assert np.array_equal(res.ids, [0, 2, 4, 6])
    # Same answer in a batch and when the tie straddles the cut.
    assert np.array_equal(index.search(np.ones((2, 3), np.float32), 4).ids[1], [0, 2, 4, 6])
    assert np.array_equal(index.search(np.zeros(3, np.float32), 3, exclude=[1]).ids, [3, 5, 7])


def test_taboo_grains_are_never_returned(random_vectors):
    x = random_vectors
    index = GrainIndex(x)
    q = x[10]
    first = index.search(q, 8).ids
    taboo = set(first[:5].tolist())
    res = index.search(q, 8, exclude=taboo)
    assert not taboo & set(res.ids.tolist())
    allowed = np.ones(len(x), bool)
    allowed[list(taboo)] = False
    assert np.array_equal(res.ids, reference(x, q, 8, allowed)[0])
    # Per-query taboo lists in a batch.
    batch = index.search(x[:3], 2, exclude=[{0}, {1}, {2}])
    for i in range(3):
        assert i not in batch.ids[i]


def test_restriction_to_takes(real_latents):
    z, labels = real_latents
    index = GrainIndex(z, takes=labels)
    q = z[5]  # a grain of take 0
    res = index.search(q, 8, takes=[1, 2])
    assert np.all(np.isin(labels[res.ids], [1, 2]))
    assert np.array_equal(res.ids, reference(z, q, 8, np.isin(labels, [1, 2]))[0])
    with pytest.raises(ValueError, match="take labels"):
        GrainIndex(z).search(q, 3, takes=[1])


def test_radius_keeps_only_close_grains(random_vectors):
    x = random_vectors
    index = GrainIndex(x)
    q = x[7]
    ids, dist = reference(x, q, 50)
    r = float(dist[6]) + 1e-4  # exactly 7 grains inside
    res = index.search(q, 20, radius=r)
    assert np.array_equal(res.ids[:7], ids[:7])
    assert np.all(res.ids[7:] == -1) and np.all(np.isinf(res.distances[7:]))


def test_fewer_candidates_than_k_are_padded():
    x = np.eye(4, dtype=np.float32)
    res = GrainIndex(x, takes=[0, 0, 1, 1]).search(x[0], 5, takes=[1])
    assert res.ids.tolist()[:2] == [2, 3] and res.ids.tolist()[2:] == [-1, -1, -1]


@pytest.mark.parametrize("kind, min_recall", [("ivf", 0.99), ("hnsw", 0.97)])
def test_approximate_index_recall_on_real_latents(real_latents, kind, min_recall):
    z, labels = real_latents
    exact = GrainIndex(z, takes=labels, kind="exact")
    # exact_limit=0: restricted searches go through FAISS's id selector too, not a subset scan.
    approx = GrainIndex(z, takes=labels, kind=kind, exact_limit=0)
    rng = np.random.default_rng(1)
    q = z[rng.choice(len(z), 300, replace=False)] + 0.05 * rng.standard_normal((300, z.shape[1])).astype(np.float32)
    truth = exact.search(q, 8)
    found = approx.search(q, 8)
    rec = recall_at_k(found.ids, truth.ids)
    assert rec >= min_recall, f"{kind} recall@8 {rec:.3f}"
    # Whatever it finds is reported with exact distances.
    ok = found.ids >= 0
    d = np.linalg.norm(z[found.ids[ok]] - np.repeat(q, 8, axis=0).reshape(300, 8, -1)[ok], axis=-1)
    assert np.allclose(found.distances[ok], d, rtol=1e-4, atol=1e-5)
    # Restrictions hold on the approximate path too.
    res = approx.search(q[:20], 8, takes=[2], exclude=truth.ids[:20, :2].ravel())
    assert np.all(res.ids >= 0) and np.all(labels[res.ids] == 2)
    assert not np.isin(res.ids, truth.ids[:20, :2]).any()


def test_coarse_ivf_is_approximate_but_close(real_latents):
    """With few lists probed the IVF index misses some neighbours; recall is measured, not assumed."""
    z, labels = real_latents
    exact = GrainIndex(z, kind="exact")
    approx = GrainIndex(z, kind="ivf", nlist=256, nprobe=8)
    q = z[::37]
    rec = recall_at_k(approx.search(q, 8).ids, exact.search(q, 8).ids)
    assert 0.8 <= rec <= 1.0


def test_ivf_is_deterministic(real_latents):
    z, _ = real_latents
    a = GrainIndex(z, kind="ivf", seed=4).search(z[:100], 8)
    b = GrainIndex(z, kind="ivf", seed=4).search(z[:100], 8)
    assert np.array_equal(a.ids, b.ids) and np.array_equal(a.distances, b.distances)


def test_auto_switches_to_ivf_above_the_limit(random_vectors):
    assert GrainIndex(random_vectors, exact_limit=1000).kind == "ivf"
    assert GrainIndex(random_vectors).kind == "exact"


def test_bad_queries_are_refused(random_vectors):
    index = GrainIndex(random_vectors)
    with pytest.raises(ValueError, match="queries must be"):
        index.search(np.zeros(5), 3)
    with pytest.raises(ValueError, match="k must be"):
        index.search(random_vectors[0], 0)
    with pytest.raises(ValueError, match="NaN"):
        GrainIndex(np.full((3, 2), np.nan))
