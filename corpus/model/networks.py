"""The torch modules of a grain model: encoder, the two decoders, discriminator (see :mod:`corpus.model`)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..motion import Skeleton
from .config import ModelConfig
from .inference import part_channel_groups, part_context_width

__all__ = ["DENSE_MIN_ROWS", "Encoder", "Decoder", "LinearEncoder", "LinearDecoder", "limb_parts", "PartsDecoder", "Autoencoder", "Discriminator"]

#: Rows a decoder's dense layer on latents computes at least: fewer are padded with zeros and
#: the padding dropped. BLAS multiplies 1 to 3 rows with other kernels than more (measured:
#: torch 2.13 on an AMD EPYC), and so with other last bits; a latent decoded alone then comes
#: out different from the same latent decoded among 256. The padding costs one small matrix
#: product; the LSTMs after it still run on the real rows, which is what makes a one-latent
#: decode 5x cheaper than padding the whole decode (:meth:`GrainModel.invariant_rows`).
DENSE_MIN_ROWS = 16


def _dense(layer: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)`` for ``x (N, F)``, computed on at least :data:`DENSE_MIN_ROWS` rows."""
    n = x.shape[0]
    if n >= DENSE_MIN_ROWS:
        return layer(x)
    return layer(torch.cat([x, x.new_zeros((DENSE_MIN_ROWS - n, x.shape[1]))]))[:n]


class Encoder(nn.Module):
    """Normalized grain ``(N, L, C)`` -> latent ``(N, D)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c, length, d = cfg.channels, cfg.grain_length, cfg.latent_dim
        self.lstm = nn.LSTM(c, cfg.hidden, cfg.layers, batch_first=True,
                            dropout=cfg.dropout if cfg.layers > 1 else 0.0)
        self.fc1 = nn.Linear(cfg.hidden, cfg.dense)
        self.fc2 = nn.Linear(cfg.dense, d)
        self.drop = nn.Dropout(cfg.dropout)
        self.skip = nn.Linear(length * c, d) if cfg.pca_skip else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(x)
        z = self.fc2(self.drop(torch.tanh(self.fc1(out[:, -1]))))  # linear latent layer
        if self.skip is not None:
            z = z + self.skip(x.flatten(1))
        return z


class Decoder(nn.Module):
    """Latent ``(N, D)`` -> normalized grain ``(N, L, C)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c, length, d = cfg.channels, cfg.grain_length, cfg.latent_dim
        self.length, self.c = length, c
        self.fc1 = nn.Linear(d, cfg.dense)
        self.fc2 = nn.Linear(cfg.dense, cfg.dense)
        self.drop = nn.Dropout(cfg.dropout)
        self.skip = nn.Linear(d, length * c) if cfg.pca_skip else None
        # With the skip path the LSTM also sees the linear reconstruction frame by frame, so
        # it learns a per-frame correction of it.
        self.lstm = nn.LSTM(cfg.dense + (c if cfg.pca_skip else 0), cfg.hidden, cfg.layers, batch_first=True,
                            dropout=cfg.dropout if cfg.layers > 1 else 0.0)
        self.out = nn.Linear(cfg.hidden, c)

    def zero_corrections(self) -> None:
        """Zero the LSTM's output layer: the decoder is then exactly its linear path (if any)."""
        with torch.no_grad():
            self.out.weight.zero_()
            self.out.bias.zero_()

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        n = z.shape[0]
        h = self.drop(torch.tanh(_dense(self.fc2, self.drop(torch.tanh(_dense(self.fc1, z))))))
        if not self.training and self.skip is not None and self.lstm.num_layers == 2:
            return self._infer(z, h)
        seq = h.unsqueeze(1).expand(n, self.length, h.shape[-1])
        if self.skip is None:
            r, _ = self.lstm(seq)
            return self.out(r)
        lin = _dense(self.skip, z).view(n, self.length, self.c)
        r, _ = self.lstm(torch.cat([seq, lin], dim=-1))
        return lin + self.out(r)

    def _infer_weights(self, dense: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``W_h (4H, dense)``, ``W_z (L, 4H, D)``, ``b_z (L, 4H)`` for :meth:`_infer`.

        ``lin_t = A_t z + b_t`` is linear in ``z``, so its input product is too:
        ``W_l lin_t = (W_l A_t) z + W_l b_t``, one ``(L*4H, D) x (D, N)`` product per call
        instead of ``(N*L, C) x (C, 4H)``. The products of weights are cached until a weight
        changes (their version counters), so a one-grain decode does not pay for them.
        """
        lstm, skip = self.lstm, self.skip
        key = (dense, lstm.weight_ih_l0._version, lstm.weight_ih_l0.data_ptr(),
               skip.weight._version, skip.weight.data_ptr(), skip.bias._version, skip.bias.data_ptr())
        cached = getattr(self, "_infer_cache", None)
        if cached is None or cached[0] != key:
            with torch.no_grad():
                w_ih = lstm.weight_ih_l0
                w_h, w_l = w_ih[:, :dense].contiguous(), w_ih[:, dense:]                  # (4H, dense), (4H, C)
                a = skip.weight.view(self.length, self.c, -1)                           # (L, C, D)
                w_z = torch.matmul(w_l, a)                                              # (L, 4H, D)
                b_z = skip.bias.view(self.length, self.c) @ w_l.t()                     # (L, 4H)
            cached = (key, (w_h, w_z, b_z))
            self._infer_cache = cached
        return cached[1]

    def _infer(self, z: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` in eval mode, same function, about 40 % fewer multiply-adds.

        The first LSTM layer sees ``[h, lin_t]`` at every frame, and ``h`` is the same for all
        ``L`` frames of a grain: ``nn.LSTM`` would multiply it by its input weights ``L`` times
        (for scale 64 that product is half the decoder's work). Here it is multiplied once per
        grain and the first layer's recurrence is stepped by hand; the second layer runs as
        ``nn.LSTM`` does (one input product for all frames). Gate order and formulas are
        PyTorch's (i, f, g, o); results agree with ``nn.LSTM`` to float32 rounding.
        """
        n, length, lstm, hidden = z.shape[0], self.length, self.lstm, self.lstm.hidden_size
        lin = _dense(self.skip, z).view(n, length, self.c)
        dense = h.shape[-1]
        w_hh = lstm.weight_hh_l0
        w_h, w_z, b_z = self._infer_weights(dense)
        # Feature-major ("transposed") from here on, (4H, N) per frame: the gate blocks i, f,
        # g, o and every per-frame slice are then contiguous, and the whole input product is
        # one (L*4H, D) x (D, N) matrix product.
        const = torch.addmm((lstm.bias_ih_l0 + lstm.bias_hh_l0).unsqueeze(1), w_h, h.t())  # (4H, N)
        pre = torch.addmm(b_z.reshape(-1, 1), w_z.reshape(length * 4 * hidden, -1), z.t())
        pre = pre.view(length, 4 * hidden, n).add_(const)                               # (L, 4H, N)
        r1 = torch.empty(length, hidden, n, dtype=z.dtype)
        ht = torch.zeros(hidden, n, dtype=z.dtype)
        ct = torch.zeros(hidden, n, dtype=z.dtype)
        for t in range(length):  # L steps of a few batched ops each: no per-grain work
            gates = torch.addmm(pre[t], w_hh, ht)
            i, f, g, o = gates.chunk(4, dim=0)
            ct = torch.sigmoid(f).mul_(ct).addcmul_(torch.sigmoid(i), torch.tanh(g))
            ht = torch.mul(torch.sigmoid(o), torch.tanh(ct), out=r1[t])
        zeros = torch.zeros(1, n, hidden, dtype=z.dtype)
        r2 = torch._VF.lstm(r1.transpose(1, 2).contiguous(), (zeros, zeros),
                            [lstm.weight_ih_l1, lstm.weight_hh_l1, lstm.bias_ih_l1, lstm.bias_hh_l1],
                            True, 1, 0.0, False, False, False)[0]                        # (L, N, H)
        return lin + self.out(r2).transpose(0, 1)


def limb_parts(skeleton: Skeleton, joint_indices: list[int]) -> list[int]:
    """Body part of each joint in ``joint_indices``: 0 for the torso, 1, 2, ... for the limbs.

    A limb is a connected chain of joints that have a left/right counterpart by name
    (:func:`corpus.descriptors.mirror_indices`: ``lX``/``rX``, ``left*``/``right*``, ...):
    on the CMU skeleton each collar-shoulder-forearm-hand(-fingers) and each
    buttock-thigh-shin-foot chain. Unpaired joints (hip, spine, neck, head) are the torso.
    Limbs are numbered in the order of their first listed joint; a skeleton without
    left/right names is one part.
    """
    from ..descriptors import mirror_indices

    parents = np.asarray(skeleton.parents)
    n = len(parents)
    paired = mirror_indices(skeleton.names) != np.arange(n)
    chain = np.full(n, -1)  # for a paired joint: the first joint of its chain
    for j in range(n):  # BVH order lists every parent before its children
        p = int(parents[j])
        if paired[j]:
            chain[j] = chain[p] if p >= 0 and paired[p] else j
    ids: dict[int, int] = {}
    out = []
    for j in joint_indices:
        if chain[j] < 0:
            out.append(0)
        else:
            out.append(ids.setdefault(int(chain[j]), len(ids) + 1))
    return out


class PartsDecoder(nn.Module):
    """Latent ``(N, D)`` -> normalized grain ``(N, L, C)``: the linear path plus one LSTM per body part.

    ``y = lin(z) + [R_1(lin_1(z)), ..., R_P(lin_P(z))]``: the linear path (the PCA inverse
    at the start) reconstructs the whole grain; part ``b``'s LSTM (``config.part_layers``
    deep, width ``config.part_hidden``, one-way or both ways with ``part_bidirectional``)
    reads only part ``b``'s channels of it, frame by frame, and
    outputs a correction of those channels (its output layer starts at zero). The root
    channels belong to the root joint's part. No part's correction depends on what another
    part does, so the nonlinear corrections compose the way PCA's components do: on takes
    it never saw, where arms and legs combine in ways no training take showed, this
    generalizes better than one LSTM over the whole body (docs/models.md).

    With ``config.part_context`` = k > 0 the limbs also read the torso: one linear map of
    the torso LSTM's output, k numbers per frame shared by every limb, is appended to each
    limb's channels. A limb then still sees nothing of the other limbs.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c, length, d = cfg.channels, cfg.grain_length, cfg.latent_dim
        self.length, self.c = length, c
        groups = part_channel_groups(cfg)  # the numpy decoder reads the same parts
        #: per part (torso first), the indices of its channels in a frame of ``C`` channels
        self.part_channels = [torch.as_tensor(g) for g in groups]
        self._unpermute = torch.as_tensor(np.argsort(np.concatenate(groups)))
        self.skip = nn.Linear(d, length * c)
        bi = cfg.part_bidirectional
        layers = cfg.part_layers or cfg.layers
        # Torso context for the limbs: part 0 is the torso (limb_parts); a skeleton that is
        # one part, or has no torso, has no limb to give it to.
        ctx = part_context_width(cfg)
        width = cfg.part_hidden * (2 if bi else 1)
        self.lstms = nn.ModuleList(
            nn.LSTM(len(g) + (ctx if b else 0), cfg.part_hidden, layers, batch_first=True, bidirectional=bi,
                    dropout=cfg.dropout if layers > 1 else 0.0) for b, g in enumerate(groups))
        self.outs = nn.ModuleList(nn.Linear(width, len(g)) for g in groups)
        self.context = nn.Linear(width, ctx) if ctx else None

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        lin = _dense(self.skip, z).view(z.shape[0], self.length, self.c)
        inputs = [lin.index_select(-1, idx) for idx in self.part_channels]
        if self.context is None:
            corr = [out(lstm(x)[0]) for x, lstm, out in zip(inputs, self.lstms, self.outs)]
        else:
            # A limb moves relative to the chest it hangs from: its correction reads what the
            # torso's LSTM made of the torso's path (both ways) instead of inferring it from
            # its own channels alone (docs/models.md).
            torso = self.lstms[0](inputs[0])[0]
            ctx = self.context(torso)
            corr = [self.outs[0](torso)]
            corr += [out(lstm(torch.cat([x, ctx], dim=-1))[0])
                     for x, lstm, out in zip(inputs[1:], self.lstms[1:], self.outs[1:])]
        return lin + torch.cat(corr, dim=-1).index_select(-1, self._unpermute)

    def zero_corrections(self) -> None:
        """Zero the output layers: the decoder is then exactly its linear path."""
        with torch.no_grad():
            for out in self.outs:
                out.weight.zero_()
                out.bias.zero_()


class LinearEncoder(nn.Module):
    """Model kind ``"pca"``: normalized grain ``(N, L, C)`` -> latent ``(N, D)``, the linear
    path alone (:meth:`GrainModel.reset_skip_to_pca` sets it to the whitened PCA projection,
    so training grains encode to latents of about unit variance)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.skip = nn.Linear(cfg.grain_length * cfg.channels, cfg.latent_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _dense(self.skip, x.flatten(1))


class LinearDecoder(nn.Module):
    """Model kind ``"pca"``: latent ``(N, D)`` -> normalized grain ``(N, L, C)``, the PCA inverse."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.length, self.c = cfg.grain_length, cfg.channels
        self.skip = nn.Linear(cfg.latent_dim, cfg.grain_length * cfg.channels)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return _dense(self.skip, z).view(-1, self.length, self.c)

    def zero_corrections(self) -> None:
        """Nothing to zero: the decoder is its linear path."""


class Autoencoder(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.kind == "pca":
            self.encoder: nn.Module = LinearEncoder(cfg)
            self.decoder: nn.Module = LinearDecoder(cfg)
            return
        self.encoder = Encoder(cfg)
        self.decoder = PartsDecoder(cfg) if cfg.decoder == "parts" else Decoder(cfg)

    def forward(self, x: torch.Tensor, latent_noise: float = 0.0,
                z_extra: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Encodings and reconstructions; ``latent_noise`` > 0 decodes ``z`` plus Gaussian noise.

        ``z_extra`` ``(M, D)``: more latents decoded in the same decoder pass; their grains
        are appended to the reconstructions (``(N + M, L, C)``). One pass keeps
        DistributedDataParallel's one-forward-one-backward contract.
        """
        z = self.encoder(x)
        zd = z + latent_noise * torch.randn_like(z) if latent_noise > 0 else z
        if z_extra is not None:
            zd = torch.cat([zd, z_extra])
        return z, self.decoder(zd)


class Discriminator(nn.Module):
    """Latent ``(N, D)`` -> logit ``(N,)`` that the latent is a sample of ``N(0, I)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        w = cfg.dense
        self.net = nn.Sequential(nn.Linear(cfg.latent_dim, w), nn.LeakyReLU(0.2),
                                 nn.Linear(w, w), nn.LeakyReLU(0.2), nn.Linear(w, 1))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z).squeeze(-1)
