"""The numpy decoder (corpus/model/inference.py) decodes what torch's decoder decodes, and every
grain's bytes do not depend on the latents it is decoded with or on the thread count.

Tolerances: unit quaternions within 1e-5 of torch's (absolute, per component; measured
5e-7), root channels within 1e-5 of the channel's largest magnitude (measured 5e-7).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from corpus.errors import CorpusError
from corpus.model import DEFAULT_MODELS, GrainModel, NumpyDecoder, load_model
from corpus.model.inference import load_numpy_decoder

QUAT_TOL = 1e-5
ROOT_TOL = 1e-5


def _latents(n: int, d: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, d)).astype(np.float32)


def _assert_close(ours, theirs, label):
    q = np.abs(ours.rotations - theirs.rotations).max()
    assert q <= QUAT_TOL, (label, "quaternions", q)
    for name in ("root_height", "root_velocity", "yaw_rate"):
        a, b = getattr(ours, name), getattr(theirs, name)
        rel = np.abs(a - b).max() / max(np.abs(b).max(), 1e-6)
        assert rel <= ROOT_TOL, (label, name, rel)
    assert ours.rotations.dtype == np.float32 and ours.rotations.shape == theirs.rotations.shape
    assert np.array_equal(ours.starts, theirs.starts) and ours.fps == theirs.fps


@pytest.fixture(scope="module", params=sorted(DEFAULT_MODELS))
def shipped(request):
    path = DEFAULT_MODELS[request.param]
    return load_model(path), load_numpy_decoder(path)


@pytest.mark.parametrize("n", [1, 5, 64, 300])
def test_the_shipped_models_decode_as_torch_does(shipped, n):
    model, dec = shipped
    z = _latents(n, model.config.latent_dim, seed=n)
    for full in (True, False):
        _assert_close(dec.decode(z, full=full), model.decode(z, full=full), (model.config.name, n, full))
    one = dec.decode(z[0])  # a single (D,) latent
    assert one.rotations.shape[0] == 1


def test_a_grain_has_the_same_bytes_alone_and_in_any_batch_on_any_thread_count(shipped, monkeypatch):
    import corpus.model.threads as threads_module

    model, dec = shipped
    z = _latents(256, model.config.latent_dim, seed=7)
    big = dec.decode(z)
    for k in (0, 3, 36, 255):
        alone = dec.decode(z[k:k + 1])
        assert alone.rotations.tobytes() == big.rotations[k].tobytes(), k
        assert alone.root_velocity.tobytes() == big.root_velocity[k].tobytes(), k
    # Inside a batch of 37, at another position, with other neighbours.
    batch = np.concatenate([z[100:118], z[3:4], z[200:218]])
    got = dec.decode(batch)
    assert got.rotations[18].tobytes() == big.rotations[3].tobytes()
    assert got.rotations.tobytes() == np.concatenate([big.rotations[100:118], big.rotations[3:4],
                                                       big.rotations[200:218]]).tobytes()
    # Smaller chunks and more threads (the chunks then decode concurrently).
    for workers in (1, 3):
        monkeypatch.setattr(threads_module, "decode_workers", lambda w=workers: w)
        again = dec.decode(z, batch_size=24)
        assert again.rotations.tobytes() == big.rotations.tobytes(), workers
        assert again.yaw_rate.tobytes() == big.yaw_rate.tobytes(), workers
    assert dec.invariant_rows() == 1


def _random_corrections(model: GrainModel, seed: int) -> GrainModel:
    """``model`` with every decoder weight nudged at random, the output layers too (a fresh
    model's output layers are zero, which would hide any error of the LSTM path)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.autoencoder.decoder.named_parameters():
            scale = 0.1 if ("out" in name or "context" in name) else 0.05
            p.add_(scale * torch.randn(p.shape, generator=g))
    return model


@pytest.mark.parametrize("changes", [
    {},                                                            # the shipped layout (context for 64)
    {"part_bidirectional": False, "part_context": 0},                    # one-way parts
    {"part_layers": 2, "part_context": 4},                               # deeper, with context
    {"part_layers": 2, "part_bidirectional": False, "part_context": 3},     # deeper, one-way, with context
    {"decoder": "body", "parts": [], "part_bidirectional": False, "part_layers": 0, "part_context": 0},  # paper decoder
    {"decoder": "body", "parts": [], "part_bidirectional": False, "part_layers": 0, "part_context": 0, "layers": 1},
])
@pytest.mark.parametrize("scale", sorted(DEFAULT_MODELS))
def test_other_decoder_shapes_decode_as_torch_does(scale, changes):
    shipped = load_model(DEFAULT_MODELS[scale])
    cfg = shipped.config.replace(**changes)
    model = _random_corrections(GrainModel.create(cfg, shipped.skeleton, shipped.stats, seed=3), seed=4)
    dec = NumpyDecoder.from_bytes(model.to_bytes())
    z = _latents(40, cfg.latent_dim, seed=2)
    _assert_close(dec.decode(z), model.decode(z), (scale, changes))


def test_a_linear_model_decodes_as_torch_does():
    shipped = load_model(DEFAULT_MODELS["8"])
    cfg = shipped.config.replace(kind="pca", decoder="body", parts=[], part_bidirectional=False, part_layers=0,
                                 part_context=0, hidden=8, dense=8, layers=1)
    model = GrainModel.create(cfg, shipped.skeleton, shipped.stats, seed=0)
    for half in (False, True):  # a half-precision file reads as torch reads it
        dec = NumpyDecoder.from_bytes(model.to_bytes(half=half))
        ref = GrainModel.from_bytes(model.to_bytes(half=half))
        z = _latents(9, cfg.latent_dim)
        _assert_close(dec.decode(z), ref.decode(z), ("pca", half))


def test_bad_files_and_latents_are_one_clear_error(tmp_path):
    data = DEFAULT_MODELS["8"].read_bytes()
    with pytest.raises(CorpusError, match="not a safetensors"):
        NumpyDecoder.from_bytes(b"junk")
    with pytest.raises(CorpusError, match="model file not found"):
        load_numpy_decoder(tmp_path / "missing.safetensors")
    # A config that does not fit the tensors (another part width).
    model = load_model(DEFAULT_MODELS["8"])
    model.config = model.config.replace(part_hidden=32)
    with pytest.raises(CorpusError, match="do not match its config"):
        NumpyDecoder.from_bytes(model.to_bytes())
    dec = NumpyDecoder.from_bytes(data)
    with pytest.raises(CorpusError, match="latent vectors of size 16"):
        dec.decode(np.zeros((3, 5), np.float32))
    assert dec.decode(np.zeros((0, 16), np.float32)).rotations.shape[0] == 0
