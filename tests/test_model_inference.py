"""The body decoder's inference path (``Decoder._infer``) computes the same function as training's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from corpus.model import DEFAULT_MODELS, GrainModel, load_model


def _body_decoder_model(scale: str) -> GrainModel:
    """The default model of ``scale`` if its decoder is ``"body"``, else a body decoder of the
    same sizes and statistics with random weights (its output layer too: a zero output layer
    would hide any error of the LSTM path)."""
    model = load_model(DEFAULT_MODELS[scale])
    if model.config.decoder == "body":
        return model
    body = model.config.replace(decoder="body", parts=[], part_bidirectional=False, part_layers=0, part_context=0)
    model = GrainModel.create(body, model.skeleton, model.stats, seed=1)
    with torch.no_grad():
        out = model.autoencoder.decoder.out
        out.weight.copy_(0.1 * torch.randn(out.weight.shape, generator=torch.Generator().manual_seed(2)))
    return model


@pytest.mark.parametrize("scale", sorted(DEFAULT_MODELS))
def test_inference_path_equals_nn_lstm_path(scale):
    torch.set_num_threads(1)
    model = _body_decoder_model(scale)
    dec = model.autoencoder.decoder
    z = torch.from_numpy(np.random.default_rng(5).standard_normal((37, model.config.latent_dim)).astype(np.float32))
    with torch.no_grad():
        dec.eval()
        fast = dec(z)
        # Training mode takes the nn.LSTM path; with dropout off it is the same function.
        saved = dec.drop.p, dec.lstm.dropout
        dec.drop.p, dec.lstm.dropout = 0.0, 0.0
        dec.train()
        try:
            reference = dec(z)
        finally:
            dec.eval()
            dec.drop.p, dec.lstm.dropout = saved
    assert fast.shape == reference.shape == (37, model.config.grain_length, model.config.channels)
    # float32 rounding only; a wrong gate order or a dropped term differs by O(0.1) or more
    assert float((fast - reference).abs().max()) < 1e-4 * float(reference.abs().max())


def test_inference_rows_are_independent_of_the_batch():
    """A latent decodes to the same frames alone or among others (what a streaming renderer needs)."""
    torch.set_num_threads(1)
    model = load_model(DEFAULT_MODELS["64"])
    z = np.random.default_rng(6).standard_normal((9, model.config.latent_dim)).astype(np.float32)
    together = model.decode(z).rotations
    alone = model.decode(z[4:5]).rotations[0]
    np.testing.assert_allclose(alone, together[4], atol=1e-5)
