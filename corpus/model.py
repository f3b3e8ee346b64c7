"""The recurrent adversarial autoencoder (RAAE) that maps grains to latent vectors.

Architecture (paper section 4.1, with a linear skip path):

* **Encoder**: 2-layer LSTM over the grain's frames -> 2 dense layers -> latent ``z``
  (no activation on the latent: it must be able to match an ``N(0, I)`` prior). A linear
  path adds the *whitened PCA coefficients* of the grain, so
  ``z = P x + correction(x)``; ``P`` starts at the PCA projection and the correction's
  last layer starts at zero.
* **Decoder** (``config.decoder``): the linear inverse ``P^+ z`` (starting at the PCA
  inverse) plus a learned per-frame correction whose output layer starts at zero, so an
  untrained-but-initialized model *is* PCA and training can only move it where the losses
  improve. ``"body"`` (:class:`Decoder`, the paper's shape): 2 dense layers -> 2-layer
  LSTM over the whole body, fed the dense code and the linear frame. ``"parts"``
  (:class:`PartsDecoder`, the long default scale): one 2-layer LSTM per body part (torso,
  each arm, each leg), each fed only its own part's channels of the linear path, so the
  corrections compose across parts as PCA's components do; it generalizes better to
  takes the model never saw (docs/models.md).
* **Discriminator**: 3 dense layers -> one logit, trained against samples of ``N(0, I)``.

What is modelled: the grain features of :mod:`corpus.grains` for the *animated* joints
only (``config.joint_indices``; joints whose rotation never changes in the training data
are returned as their constant rotation), one feature frame being
``[q_j (w,x,y,z) for j in joint_indices] + [root_height, vx, vy, vz, yaw_rate]``
(``C = 4 * J_animated + 5`` channels). Every channel is normalized by its training mean
and standard deviation (without this the latent collapses; see DESIGN).

The model file is a safetensors blob (tensors + a JSON header); no pickle anywhere.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from . import quat
from .atomic import atomic_write_bytes
from .errors import CorpusError
from .fk import figure_height
from .grains import Grains
from .motion import EndSite, Skeleton
from .torch_fk import TorchFK

__all__ = [
    "ModelConfig",
    "ModelStats",
    "GrainModel",
    "PRESETS",
    "preset",
    "DEFAULT_MODELS_DIR",
    "DEFAULT_MODELS",
    "detect_animated_joints",
    "limb_parts",
    "PartsDecoder",
    "grain_channels",
    "fit_stats",
    "save_model",
    "load_model",
    "load_default_models",
    "MODEL_FORMAT",
]

#: Value of the ``format`` metadata key every model file carries.
MODEL_FORMAT = "gdance-raae"
MODEL_FORMAT_VERSION = 1
#: Root channels appended to each frame after the joint quaternions.
ROOT_CHANNELS = ("root_height", "root_vx", "root_vy", "root_vz", "yaw_rate")
#: Floor for a channel's standard deviation (a near-constant channel is not blown up).
STD_FLOOR = 1e-3

DEFAULT_MODELS_DIR = Path(__file__).parent / "data" / "models"
#: Embedded default models, by scale name (grain length in frames at 50 fps).
DEFAULT_MODELS: dict[str, Path] = {name: DEFAULT_MODELS_DIR / f"{name}.safetensors" for name in ("8", "64")}


@dataclass
class ModelConfig:
    """Everything that defines a model and how it is trained (JSON-serializable).

    Sizes: ``grain_length`` L frames at ``fps``; ``hop`` is the hop a corpus uses when it
    cuts grains for this scale, ``train_hop`` the hop of training grains. ``hidden`` is the
    LSTM width, ``dense`` the width of the dense layers, ``layers`` the LSTM depth.
    Loss weights: ``w_norm`` (quaternion unit-norm deviation), ``w_quat`` (joint-orientation
    geodesic difference), ``w_pos`` (FK joint-position difference, in figure heights),
    ``w_root`` (root channels, normalized units), ``w_prior`` (adversarial).
    ``disc_noise``: std of Gaussian "instance noise" added to every latent the
    discriminator judges, encodings and prior samples alike (and to the encodings in the
    adversarial term). A few thousand training encodings are few enough for a
    discriminator to learn them one by one (most likely what the long scale's did: its
    loss fell to 0.35); blurred, it can only compare the two distributions' shapes, and
    its push on the encoder stops fighting reconstruction (docs/models.md, session 5).
    0 = off (the published model).
    Regularization: ``dropout``; ``input_noise`` (std of Gaussian noise added to the
    normalized input); ``latent_noise`` (std of noise added to ``z`` before decoding);
    ``weight_decay`` (AdamW, not on the PCA skip paths); ``mirror`` (also train on
    left/right mirrored takes); ``speeds`` (also train on every take played at these speed
    factors, e.g. ``[0.9, 1.1]``); ``ema`` (validate and keep an exponential moving average
    of the autoencoder weights with this decay per step; 0 = off). ``pca_skip`` adds the
    linear paths that start the model at PCA. ``decoder``: ``"body"`` (one LSTM over the
    whole body, fed the dense code and the linear path's frame) or ``"parts"`` (one LSTM of
    width ``part_hidden`` per body part, each fed only its own part's channels of the linear
    path, see :class:`PartsDecoder`); ``parts`` is the part of every animated joint (filled
    from the skeleton's left/right names by :func:`limb_parts` when empty);
    ``part_bidirectional`` makes each part's LSTM read its channels both ways (width
    ``part_hidden`` per direction), so a frame's correction also sees the frames after it;
    ``part_layers`` is the depth of the part LSTMs (0: ``layers``); ``part_context`` > 0
    also feeds every limb's LSTM that many numbers per frame of torso context: the torso
    part's LSTM output (it reads the torso's and root's channels of the linear path) through
    one linear map shared by all limbs (0: each part reads only its own channels).
    ``quat_loss``:
    ``"sin_half"`` (the ``quat`` term is the mean ``sin(theta / 2)``, about half the angle)
    or ``"angle"`` (the mean geodesic angle ``theta`` itself, in radians: what
    ``angle_error_deg`` measures).
    Encoding: ``refine_steps`` > 0 refines every encoding by that many Adam steps (learning
    rate ``refine_lr``) through the fixed decoder on the grain's own reconstruction error
    (geodesic angle + ``refine_w_pos`` x FK position + ``refine_w_root`` x root channels +
    ``refine_prior`` x mean ``z**2``), starting from the encoder's output; see
    :mod:`corpus.refine`. 0 = the encoder's output as is.
    Plausible random latents: ``w_speed`` > 0 also decodes a batch of random latents every
    step, drawn from ``N(0, speed_draw_std**2 I)`` (a little wider than the prior, so that
    its tails are covered), and penalizes, per animated joint, the squared excess of its angular speed
    over ``speed_margin`` times the fastest that joint turns in the training grains (a
    hinge: motion within that bound costs nothing). Without it, training for more than a
    few epochs lets some random latents decode to legs turning faster than any recording.
    """

    name: str = "8"
    grain_length: int = 8
    hop: int = 2
    latent_dim: int = 16
    fps: float = 50.0
    hidden: int = 128
    dense: int = 128
    layers: int = 2
    joint_indices: list[int] = field(default_factory=list)
    num_joints: int = 0
    pca_skip: bool = True
    decoder: str = "body"
    parts: list[int] = field(default_factory=list)
    part_hidden: int = 64
    part_bidirectional: bool = False
    part_layers: int = 0
    part_context: int = 0
    dropout: float = 0.1
    input_noise: float = 0.05
    latent_noise: float = 0.0
    w_norm: float = 0.1
    w_quat: float = 1.0
    w_pos: float = 0.1
    w_root: float = 0.1
    w_prior: float = 0.1
    disc_noise: float = 0.0
    w_speed: float = 0.0
    speed_margin: float = 0.8
    speed_draw_std: float = 1.25
    quat_loss: str = "sin_half"
    # encoding (corpus.refine)
    refine_steps: int = 0
    refine_lr: float = 0.1
    refine_prior: float = 1e-3
    refine_w_pos: float = 1.0
    refine_w_root: float = 0.1
    # training
    train_hop: int = 1
    batch_size: int = 64
    lr: float = 1e-4
    lr_disc: float = 5e-4
    weight_decay: float = 0.0
    epochs: int = 100
    patience: int = 10
    mirror: bool = False
    ema: float = 0.0
    speeds: list[float] = field(default_factory=list)
    val_fraction: float = 0.2
    trim_start: int = 8

    @property
    def channels(self) -> int:
        return 4 * len(self.joint_indices) + len(ROOT_CHANNELS)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise CorpusError(f"unknown model config field(s): {', '.join(sorted(unknown))}")
        cfg = cls(**d)
        cfg.joint_indices = [int(j) for j in cfg.joint_indices]
        cfg.speeds = [float(s) for s in cfg.speeds]
        cfg.parts = [int(p) for p in cfg.parts]
        if cfg.decoder not in ("body", "parts"):
            raise CorpusError(f"unknown model config decoder {cfg.decoder!r}; use 'body' or 'parts'")
        if (cfg.part_bidirectional or cfg.part_layers or cfg.part_context) and cfg.decoder != "parts":
            raise CorpusError("model config part_bidirectional, part_layers and part_context need decoder 'parts'")
        if cfg.part_layers < 0:
            raise CorpusError(f"model config part_layers must be >= 0 (0: layers), got {cfg.part_layers}")
        if cfg.part_context < 0:
            raise CorpusError(f"model config part_context must be >= 0 (0: off), got {cfg.part_context}")
        if cfg.decoder == "parts" and not cfg.pca_skip:
            raise CorpusError("model config decoder 'parts' needs pca_skip (its LSTMs correct the linear path)")
        return cfg

    def replace(self, **changes) -> "ModelConfig":
        d = self.to_dict()
        d.update(changes)
        return ModelConfig.from_dict(d)


# Presets. "model8"/"model128" are the paper's sizes with the published code's loss weights
# (norm 0.1, quat 1.0, pos 0.1, prior 0.1) and its 2x512 LSTM. "8" and "64" are what the
# embedded default models use: smaller networks (they generalize better to unseen takes
# and train in the time this machine has), the PCA skip path, and a prior weight of 0.01
# because reconstruction losses here are ~1e-2 and 0.1 swamps them (DESIGN, "What training
# this model here taught us"); pos 1.0 so the FK term is comparable to the quaternion term.
# No mirroring: salsa "follow" motion is asymmetric, mirrored takes made PCA and the
# held-out prior fit worse. quat_loss "angle": the loss is the angle the evaluation measures
# (with sin(theta/2), about theta/2, the position term weighed twice as much relative to it);
# held-out angle error 6.43 -> 6.09 deg (scale 8), 9.01 -> 8.79 (scale 64). Encode-time
# refinement (refine_steps) is off in the presets and set per trained model
# (`gdance train --refine-steps 20`): it makes every encode ~20 decoder passes dearer.
# w_speed 300: random latents (std 1.25) are decoded every step and joints turning faster
# than 0.8 of the training grains' fastest are penalized; without it some random latents
# decoded to shin turns up to 1.8x faster than any recording after a few epochs, and the
# session-2 models had to stop training at epoch 4 for that (w_speed 10 was too weak).
# decoder "parts" for 64 (session 4): one small LSTM per body part, each correcting only
# its part of the linear path; with one LSTM over the whole body the long scale fitted its
# training takes far better than takes it never saw (0.64 vs 0.80 of PCA), the per-part
# corrections narrow that gap. disc_noise 0.5 for both (session 5): the long scale's
# discriminator had most likely learned its few thousand training encodings one by one (its
# loss fell to 0.35) and its push on the encoder cost reconstruction; blurred inputs keep it
# to the distribution's shape (held out, both scales better on three splits of three).
# The parts decoder with part_bidirectional and part_layers 1 for both (session 6): each
# part's LSTM reads its grain both ways in one layer, so a frame's correction also sees what
# comes after it; for 64 at about the decode cost of the one-way two-layer LSTMs (two-way
# two-layer ones gained more but decode 2.4x slower and broke the render target), for 8 at
# 0.77x the whole-body decoder's decode speed (0.675 -> 0.625 of PCA held out).
# part_context 8 for 64 (session 8): every limb's LSTM also reads 8 numbers per frame made
# from the torso LSTM's output; limbs move relative to the chest, and a correction that sees
# the chest's path need not infer it (held out 0.742 -> 0.726 of PCA at the shipped epoch 23,
# decode 3-6 % dearer).
# See docs/models.md for the measurements behind each choice.
PRESETS: dict[str, ModelConfig] = {
    "model8": ModelConfig(name="8", grain_length=8, hop=2, latent_dim=16, hidden=512, dense=512,
                          pca_skip=False, dropout=0.0, input_noise=0.0, w_prior=0.1, w_root=0.1,
                          train_hop=2, batch_size=32, lr=1e-4, lr_disc=5e-4, patience=10),
    "model128": ModelConfig(name="128", grain_length=128, hop=32, latent_dim=64, hidden=512, dense=512,
                            pca_skip=False, dropout=0.0, input_noise=0.0, w_prior=0.1, w_root=0.1,
                            train_hop=2, batch_size=32, lr=1e-4, lr_disc=5e-4, patience=10),
    "8": ModelConfig(name="8", grain_length=8, hop=2, latent_dim=16, hidden=128, dense=128,
                     pca_skip=True, dropout=0.1, input_noise=0.05, w_norm=0.1, w_quat=1.0, w_pos=1.0,
                     w_root=0.1, w_prior=0.01, train_hop=1, batch_size=64, lr=3e-4, lr_disc=5e-4,
                     weight_decay=1e-4, epochs=60, patience=8, mirror=False, quat_loss="angle", w_speed=300.0,
                     disc_noise=0.5, decoder="parts", part_hidden=64, part_bidirectional=True, part_layers=1),
    "64": ModelConfig(name="64", grain_length=64, hop=16, latent_dim=32, hidden=128, dense=256,
                      pca_skip=True, dropout=0.1, input_noise=0.05, w_norm=0.1, w_quat=1.0, w_pos=1.0,
                      w_root=0.1, w_prior=0.01, train_hop=4, batch_size=32, lr=3e-4, lr_disc=5e-4,
                      weight_decay=1e-4, epochs=50, patience=6, mirror=False, quat_loss="angle", w_speed=300.0,
                      decoder="parts", part_hidden=64, part_bidirectional=True, part_layers=1, part_context=8,
                      disc_noise=0.5),
}


def preset(name: str) -> ModelConfig:
    """A fresh copy of preset ``name`` (``KeyError`` names the presets)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name].replace()


# ----------------------------------------------------------------------------------------
# Data <-> arrays
# ----------------------------------------------------------------------------------------

def detect_animated_joints(rotations: list[np.ndarray] | np.ndarray, tol_deg: float = 0.01) -> list[int]:
    """Joints whose rotation varies by more than ``tol_deg`` degrees.

    ``rotations``: one ``(F, J, 4)`` array per take (or a single one). A joint counts as
    animated when, in any take, some frame differs from the take's first frame by more
    than the tolerance. The root (joint 0) is always included.
    """
    arrs = [rotations] if isinstance(rotations, np.ndarray) else list(rotations)
    j = arrs[0].shape[-2]
    dev = np.zeros(j)
    for r in arrs:
        r = r.reshape(-1, j, 4)
        dev = np.maximum(dev, quat.angle_between(r[:1], r).max(axis=0))
    idx = set(np.nonzero(np.degrees(dev) > tol_deg)[0].tolist()) | {0}
    return sorted(int(i) for i in idx)


def grain_channels(grains: Grains, joint_indices: list[int]) -> np.ndarray:
    """``(N, L, C)`` float32 raw (unnormalized) model channels of ``grains`` (see module doc)."""
    n, length = grains.rotations.shape[:2]
    q = grains.rotations[:, :, joint_indices].reshape(n, length, -1)
    return np.concatenate(
        [q, grains.root_height[..., None], grains.root_velocity, grains.yaw_rate[..., None]], axis=-1
    ).astype(np.float32)


@dataclass
class ModelStats:
    """Training statistics a model carries.

    ``mean``/``std`` ``(C,)``: per-channel normalization. ``constant_rotations`` ``(J, 4)``:
    the rotation of every joint (used for the joints that are not modelled).
    ``pca_mean`` ``(L*C,)``, ``pca_components`` ``(D, L*C)`` (orthonormal rows) and
    ``pca_scale`` ``(D,)`` (std of each coefficient): PCA of the normalized, flattened
    training grains, kept for the linear baseline and to initialize the skip path.
    ``joint_speed_max`` ``(Ja,)``: the fastest each modelled joint (``config.joint_indices``)
    turns between two frames of the training grains, rad/s -- the yardstick for how fast
    decoded random latents may move (:func:`corpus.evaluate.random_latent_speeds`) and the
    bound of the training's ``w_speed`` term; ``None`` in model files older than it.
    """

    mean: np.ndarray
    std: np.ndarray
    constant_rotations: np.ndarray
    pca_mean: np.ndarray
    pca_components: np.ndarray
    pca_scale: np.ndarray
    joint_speed_max: np.ndarray | None = None

    def tensors(self) -> dict[str, torch.Tensor]:
        return {f"stats.{k}": torch.as_tensor(np.ascontiguousarray(v, dtype=np.float32))
                for k, v in asdict(self).items() if v is not None}

    @classmethod
    def from_tensors(cls, t: dict[str, torch.Tensor]) -> "ModelStats":
        # A field with a default may be missing (a file written before the field existed).
        return cls(**{f.name: t[f"stats.{f.name}"].float().numpy() for f in fields(cls)
                      if f"stats.{f.name}" in t or f.default is MISSING})


def fit_stats(config: ModelConfig, grains: Grains, constant_rotations: np.ndarray | None = None) -> ModelStats:
    """Normalization and PCA statistics of training ``grains`` for ``config``.

    PCA is exact (eigendecomposition of the covariance of the normalized, flattened grains,
    float64). ``constant_rotations`` defaults to the first frame of the first grain.
    """
    x = grain_channels(grains, config.joint_indices).astype(np.float64)
    c = x.shape[-1]
    mean = x.reshape(-1, c).mean(axis=0)
    std = np.maximum(x.reshape(-1, c).std(axis=0), STD_FLOOR)
    flat = ((x - mean) / std).reshape(len(x), -1)
    pmean = flat.mean(axis=0)
    centered = flat - pmean
    cov = centered.T @ centered / max(len(flat) - 1, 1)
    dim = cov.shape[0]
    k = min(config.latent_dim, dim)
    from scipy.linalg import eigh  # only the top-k eigenpairs: much faster for long grains

    evals, evecs = eigh(cov, subset_by_index=[dim - k, dim - 1])
    order = np.argsort(evals)[::-1]
    comps = evecs[:, order].T
    # Deterministic sign: the largest-magnitude entry of each component is positive.
    sign = np.sign(comps[np.arange(len(comps)), np.abs(comps).argmax(axis=1)])
    comps *= sign[:, None]
    scale = np.sqrt(np.maximum(evals[order], 1e-12))
    if constant_rotations is None:
        constant_rotations = grains.rotations[0, 0]
    return ModelStats(mean.astype(np.float32), std.astype(np.float32),
                      np.asarray(constant_rotations, np.float32), pmean.astype(np.float32),
                      comps.astype(np.float32), scale.astype(np.float32))


# ----------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------

#: Rows a decoder's dense layer on latents computes at least: fewer are padded with zeros and
#: the padding dropped. BLAS multiplies 1 to 3 rows with other kernels than more (measured:
#: torch 2.13 on an AMD EPYC), and so with other last bits; a latent decoded alone then came
#: out different from the same latent decoded among 256. The padding costs one small matrix
#: product; the LSTMs after it still run on the real rows, which is what makes a one-latent
#: decode 5x cheaper than padding the whole decode (:meth:`GrainModel.invariant_rows`).
DENSE_MIN_ROWS = 16
#: :meth:`GrainModel.invariant_rows` answers, by decoder architecture (measured once per process).
_INVARIANT_ROWS: dict = {}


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
    from .descriptors import mirror_indices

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
        ja = list(cfg.joint_indices)
        if len(cfg.parts) != len(ja):
            raise CorpusError(f"model config has {len(cfg.parts)} part labels for {len(ja)} animated joints")
        root_part = cfg.parts[ja.index(0)] if 0 in ja else 0
        part_of = np.concatenate([np.repeat(np.asarray(cfg.parts, np.int64), 4),
                                  np.full(c - 4 * len(ja), root_part, np.int64)])
        labels = sorted(set(part_of.tolist()))
        groups = [np.nonzero(part_of == b)[0] for b in labels]
        self._index = [torch.as_tensor(g) for g in groups]
        self._unpermute = torch.as_tensor(np.argsort(np.concatenate(groups)))
        self.skip = nn.Linear(d, length * c)
        bi = cfg.part_bidirectional
        layers = cfg.part_layers or cfg.layers
        # Torso context for the limbs: part 0 is the torso (limb_parts); a skeleton that is
        # one part, or has no torso, has no limb to give it to.
        ctx = cfg.part_context if labels[0] == 0 and len(groups) > 1 else 0
        width = cfg.part_hidden * (2 if bi else 1)
        self.lstms = nn.ModuleList(
            nn.LSTM(len(g) + (ctx if b else 0), cfg.part_hidden, layers, batch_first=True, bidirectional=bi,
                    dropout=cfg.dropout if layers > 1 else 0.0) for b, g in enumerate(groups))
        self.outs = nn.ModuleList(nn.Linear(width, len(g)) for g in groups)
        self.context = nn.Linear(width, ctx) if ctx else None

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        lin = _dense(self.skip, z).view(z.shape[0], self.length, self.c)
        inputs = [lin.index_select(-1, idx) for idx in self._index]
        if self.context is None:
            corr = [out(lstm(x)[0]) for x, lstm, out in zip(inputs, self.lstms, self.outs)]
        else:
            # A limb moves relative to the chest it hangs from: its correction reads what the
            # torso's LSTM made of the torso's path (both ways) instead of inferring it from
            # its own channels alone (docs/models.md, session 8).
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


class Autoencoder(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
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


# ----------------------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------------------

def _skeleton_to_dict(sk: Skeleton) -> dict[str, Any]:
    return {
        "names": list(sk.names),
        "parents": sk.parents.tolist(),
        "offsets": sk.offsets.astype(float).tolist(),
        "channels": [list(c) for c in sk.channels],
        "end_sites": [[e.parent, list(e.offset)] for e in sk.end_sites],
    }


def _skeleton_from_dict(d: dict[str, Any]) -> Skeleton:
    return Skeleton(
        names=tuple(d["names"]),
        parents=np.asarray(d["parents"], dtype=np.int64),
        offsets=np.asarray(d["offsets"], dtype=np.float32),
        channels=tuple(tuple(c) for c in d["channels"]),
        end_sites=tuple(EndSite(int(p), tuple(float(v) for v in o)) for p, o in d["end_sites"]),
    )


class GrainModel:
    """A trained (or freshly initialized) RAAE plus everything needed to use it.

    Attributes
    ----------
    config : ModelConfig
    skeleton : Skeleton the model was trained on (for FK and for checking recordings).
    stats : ModelStats (normalization, constant rotations, PCA baseline).
    autoencoder, discriminator : the torch modules.
    """

    def __init__(self, config: ModelConfig, skeleton: Skeleton, stats: ModelStats,
                 autoencoder: Autoencoder, discriminator: Discriminator):
        self.config = config
        self.skeleton = skeleton
        self.stats = stats
        self.autoencoder = autoencoder
        self.discriminator = discriminator
        self.fk = TorchFK(skeleton.parents, skeleton.offsets)
        self.figure_height = figure_height(skeleton)
        self._mean = torch.as_tensor(stats.mean)
        self._std = torch.as_tensor(stats.std)
        self._joints = torch.as_tensor(config.joint_indices, dtype=torch.long)
        self._const = torch.as_tensor(stats.constant_rotations)
        #: free-form JSON-serializable facts stored with the model (training run, metrics)
        self.info: dict[str, Any] = {}

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def create(cls, config: ModelConfig, skeleton: Skeleton, stats: ModelStats | None = None,
               seed: int = 0) -> "GrainModel":
        """A new model with seeded random weights; the skip paths start at the PCA of ``stats``.

        Without ``stats`` (tests, benchmarks) the normalization is the identity and the PCA
        basis a seeded random orthonormal one. ``config.joint_indices`` empty means all joints.
        """
        config = config.replace()
        if not config.joint_indices:
            config.joint_indices = list(range(skeleton.num_joints))
        config.num_joints = skeleton.num_joints
        if config.decoder == "parts" and not config.parts:
            config.parts = limb_parts(skeleton, config.joint_indices)
        if stats is None:
            stats = _placeholder_stats(config, skeleton, seed)
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            ae = Autoencoder(config)
            disc = Discriminator(config)
        model = cls(config, skeleton, stats, ae, disc)
        model.reset_skip_to_pca()
        return model

    @classmethod
    def from_training_grains(cls, config: ModelConfig, skeleton: Skeleton, grains: Grains,
                             seed: int = 0) -> "GrainModel":
        """Detect animated joints (if ``config.joint_indices`` is empty), fit stats, create."""
        config = config.replace(num_joints=skeleton.num_joints)
        if not config.joint_indices:
            config.joint_indices = detect_animated_joints(grains.rotations)
        stats = fit_stats(config, grains)
        model = cls.create(config, skeleton, stats, seed)
        x = model.normalize(torch.as_tensor(grain_channels(grains, config.joint_indices)))
        stats.joint_speed_max = model.fastest_turns(x).numpy()
        return model

    def reset_skip_to_pca(self) -> None:
        """Set the linear skip paths to the whitened PCA projection and its inverse, and the
        nonlinear branches' last layers to zero, so the model starts exactly at PCA."""
        if not self.config.pca_skip:
            return
        comps = torch.as_tensor(self.stats.pca_components)
        scale = torch.as_tensor(self.stats.pca_scale)
        pmean = torch.as_tensor(self.stats.pca_mean)
        enc, dec = self.autoencoder.encoder, self.autoencoder.decoder
        with torch.no_grad():
            enc.skip.weight.copy_(comps / scale[:, None])
            enc.skip.bias.copy_(-(comps @ pmean) / scale)
            dec.skip.weight.copy_(comps.T * scale[None, :])
            dec.skip.bias.copy_(pmean)
            enc.fc2.weight.zero_()
            enc.fc2.bias.zero_()
        dec.zero_corrections()

    # --- array plumbing ---------------------------------------------------------------------
    def normalize(self, raw: torch.Tensor) -> torch.Tensor:
        return (raw - self._mean) / self._std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self._std + self._mean

    def split_channels(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw channels ``(..., L, C)`` -> joint quaternions ``(..., L, Ja, 4)`` and root ``(..., L, 5)``."""
        ja = len(self.config.joint_indices)
        return raw[..., : 4 * ja].unflatten(-1, (ja, 4)), raw[..., 4 * ja:]

    def full_rotations(self, q: torch.Tensor) -> torch.Tensor:
        """Animated-joint quaternions ``(..., Ja, 4)`` -> all joints ``(..., J, 4)``."""
        full = self._const.to(q.dtype).expand(q.shape[:-2] + self._const.shape).clone()
        return full.index_copy(-2, self._joints, q)

    def grain_tensor(self, grains: Grains) -> torch.Tensor:
        """Normalized ``(N, L, C)`` float32 tensor of ``grains``."""
        self._check_grains(grains)
        return self.normalize(torch.as_tensor(grain_channels(grains, self.config.joint_indices)))

    def _check_grains(self, grains: Grains) -> None:
        if grains.rotations.ndim != 4 or grains.rotations.shape[1] != self.config.grain_length:
            raise CorpusError(
                f"model {self.config.name!r} takes grains of {self.config.grain_length} frames, "
                f"got shape {tuple(grains.rotations.shape)}")
        if grains.rotations.shape[2] != self.skeleton.num_joints:
            raise CorpusError(f"model {self.config.name!r} has {self.skeleton.num_joints} joints, "
                              f"the grains have {grains.rotations.shape[2]}")

    # --- public inference -------------------------------------------------------------------
    def encode(self, grains: Grains, batch_size: int = 1024, refine_steps: int | None = None) -> np.ndarray:
        """Latent vectors ``(N, D)`` float32 of ``grains`` (deterministic, no dropout/noise).

        ``refine_steps`` (default ``config.refine_steps``): Adam steps of encode-time
        refinement through the fixed decoder (:mod:`corpus.refine`); 0 = the encoder's output.
        Each grain is refined on its own, so a grain's latent does not depend on the others;
        with refinement grains go through in chunks of ``corpus.refine.refine_chunk(L)``
        whatever ``batch_size`` says (see there). Not usable under ``torch.inference_mode``
        when refining (it needs autograd); ``torch.no_grad`` is fine.
        """
        from .refine import frozen_decoder, refine_chunk, refine_with

        steps = self.config.refine_steps if refine_steps is None else int(refine_steps)
        cfg = self.config
        x = self.grain_tensor(grains)
        n = len(x)
        if n == 0:
            return np.zeros((0, cfg.latent_dim), np.float32)
        self.autoencoder.eval()
        if steps <= 0:
            with torch.no_grad():
                z = torch.cat([self.autoencoder.encoder(x[i:i + batch_size]) for i in range(0, n, batch_size)])
            return z.numpy().astype(np.float32)
        chunk = refine_chunk(cfg.grain_length)
        if n % chunk:
            # Fixed-size chunks: float rounding in the batched products depends on the batch
            # shape, and refinement amplifies it, so every grain is refined in a chunk of the
            # same size (padded with copies of the last grain) and gets the same latent
            # whichever other grains it is encoded with.
            x = torch.cat([x, x[-1:].expand((chunk - n % chunk,) + x.shape[1:])])
        out = torch.empty(len(x), cfg.latent_dim)

        def work(decoder, i: int) -> None:
            xb = x[i:i + chunk]
            with torch.no_grad():
                z0 = self.autoencoder.encoder(xb)
            out[i:i + chunk] = refine_with(self, decoder, xb, z0, steps, cfg.refine_lr, cfg.refine_prior,
                                           cfg.refine_w_pos, cfg.refine_w_root)

        # Chunks in parallel, one torch thread each, as in decode: the result of a chunk is
        # the same on any thread, so latents do not depend on the machine's core count.
        with frozen_decoder(self) as decoder:
            _on_worker_threads(lambda i: work(decoder, i), range(0, len(x), chunk))
        return out[:n].numpy().astype(np.float32)

    def invariant_rows(self, most: int = 16) -> int:
        """The fewest latents a :meth:`decode` call may hold (shorter calls padded with zero
        latents) for every latent to decode to the same bits as in any call of up to 256.

        Matrix-product and LSTM kernels are chosen by the number of rows, and a kernel for few
        rows may sum in another order: measured on one machine, the whole decoder needed 12
        rows; with the dense layers on latents padded (:data:`DENSE_MIN_ROWS`) another needs 1.
        So it is measured here, on this machine, once per decoder architecture and process
        (0.25 s for the default short scale, 0.6 s for the long one on a 2 GHz core): ``2 * most`` probe latents are decoded in one call, in two orders (a row's
        bits must not depend on its position), then the first ``s`` of them alone for ``s =
        most - 1, ..., 1``; the answer is the smallest ``s`` from which every call size agrees.
        ``most`` is returned when even the larger calls disagree (calls of ``most`` rows and
        more are the ones every decode uses anyway; tests/test_stream.py checks them).
        """
        key = (type(self.autoencoder.decoder).__name__, int(most),
               tuple((n, tuple(p.shape)) for n, p in self.autoencoder.decoder.named_parameters()))
        if key in _INVARIANT_ROWS:
            return _INVARIANT_ROWS[key]
        rng = np.random.default_rng(0)
        z = torch.from_numpy(rng.standard_normal((2 * most, self.config.latent_dim)).astype(np.float32))
        answer = [most]

        def probe(_: int) -> None:
            self.autoencoder.eval()
            with torch.no_grad():
                ref = self.decode_tensor(z)
                swapped = self.decode_tensor(torch.cat([z[most:], z[:most]]))
                if not all(torch.equal(a[:most], b[most:]) for a, b in zip(ref, swapped)):
                    return
                rows = most
                for s in range(most - 1, 0, -1):
                    got = self.decode_tensor(z[:s])
                    if not all(torch.equal(a[:s], b) for a, b in zip(ref, got)):
                        break
                    rows = s
                answer[0] = rows

        _on_worker_threads(probe, range(1))  # one torch thread, as every decode batch runs
        _INVARIANT_ROWS[key] = answer[0]
        return answer[0]

    def decode_tensor(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent ``(N, D)`` -> unit animated-joint quaternions ``(N, L, Ja, 4)``, raw root ``(N, L, 5)``."""
        raw = self.denormalize(self.autoencoder.decoder(z))
        q, root = self.split_channels(raw)
        return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8), root

    def decode(self, z: np.ndarray, batch_size: int = 1024, full: bool = True) -> Grains:
        """Grains ``(N, L, J, 4)`` decoded from latent vectors ``z (N, D)`` (or ``(D,)``).

        All joints are filled (constant joints get their constant rotation), quaternions
        are unit length, ``starts`` are zeros, ``fps`` is the model's. ``full=False`` returns
        only the modelled joints, ``(N, L, Ja, 4)`` in ``config.joint_indices`` order.
        """
        z = np.asarray(z, dtype=np.float32)
        if z.ndim == 1:
            z = z[None]
        if z.ndim != 2 or z.shape[1] != self.config.latent_dim:
            raise CorpusError(f"model {self.config.name!r} decodes latent vectors of size "
                              f"{self.config.latent_dim}, got shape {z.shape}")
        self.autoencoder.eval()
        zt = torch.from_numpy(z)
        n, length, j = len(z), self.config.grain_length, self.skeleton.num_joints
        # Written in place by the batches: no concatenation of the (N, L, J, 4) result.
        joints = np.asarray(self.config.joint_indices)
        if full:
            rot = np.empty((n, length, j, 4), np.float32)
            rot[:] = self.stats.constant_rotations
        else:
            rot = np.empty((n, length, len(joints), 4), np.float32)
            joints = slice(None)
        root = np.empty((n, length, 5), np.float32)

        def work(i: int) -> None:
            with torch.no_grad():
                q, r = self.decode_tensor(zt[i:i + batch_size])
            rot[i:i + batch_size, :, joints] = q.numpy()
            root[i:i + batch_size] = r.numpy()

        _on_worker_threads(work, range(0, n, batch_size))
        return Grains(
            rotations=rot,
            root_height=root[..., 0],
            root_velocity=root[..., 1:4],
            yaw_rate=root[..., 4],
            starts=np.zeros(n, dtype=np.int64),
            fps=float(self.config.fps),
        )

    def pca_reconstruct(self, grains: Grains) -> Grains:
        """The linear baseline: grains rebuilt from their ``latent_dim`` PCA coefficients."""
        x = self.grain_tensor(grains).double().flatten(1)
        comps = torch.as_tensor(self.stats.pca_components).double()
        pmean = torch.as_tensor(self.stats.pca_mean).double()
        rec = ((x - pmean) @ comps.T @ comps + pmean).view(len(grains), self.config.grain_length, -1)
        raw = self.denormalize(rec.float())
        q, root = self.split_channels(raw)
        q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        return Grains(self.full_rotations(q).numpy(), root[..., 0].numpy(), root[..., 1:4].numpy(),
                      root[..., 4].numpy(), np.asarray(grains.starts).copy(), float(grains.fps))

    def loss_terms(self, y: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """Reconstruction loss terms of decoder output ``y`` against ``target`` (both normalized ``(N, L, C)``).

        ``norm``: mean squared deviation of the raw quaternions from unit length;
        ``quat``: mean ``sin(theta / 2)`` of the geodesic angle ``theta`` per joint and frame
        (about half the angle in radians for small errors, smooth at 0);
        ``pos``: mean FK joint-position distance over all joints, in figure heights;
        ``root``: mean squared error of the normalized root channels.
        """
        q, _ = self.split_channels(self.denormalize(y))
        qt, _ = self.split_channels(self.denormalize(target))
        qn = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        d = (qn * qt).sum(-1)
        height_ch = 4 * len(self.config.joint_indices)
        h = y[..., height_ch] * self._std[height_ch] + self._mean[height_ch]
        ht = target[..., height_ch] * self._std[height_ch] + self._mean[height_ch]
        p = self.positions(self.full_rotations(qn), h)
        pt = self.positions(self.full_rotations(qt), ht)
        return {
            "norm": ((q.norm(dim=-1) - 1.0) ** 2).mean(),
            "quat": self._quat_term(d),
            "pos": (p - pt).norm(dim=-1).mean(),
            "root": ((y[..., height_ch:] - target[..., height_ch:]) ** 2).mean(),
        }

    def joint_speeds(self, y: torch.Tensor) -> torch.Tensor:
        """Angular speeds (rad/s) ``(N, L - 1, Ja)`` of the animated joints of normalized grains ``y`` ``(N, L, C)``."""
        q, _ = self.split_channels(self.denormalize(y))
        q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        d = (q[:, 1:] * q[:, :-1]).sum(-1).abs()
        s = torch.sqrt((1.0 - d * d).clamp_min(0.0) + 1e-12)
        return 2.0 * torch.atan2(s, d) * self.config.fps

    def fastest_turns(self, y: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
        """``(Ja,)``: the fastest each animated joint turns in normalized grains ``y`` ``(N, L, C)``, rad/s."""
        with torch.no_grad():
            per = [self.joint_speeds(y[i:i + chunk]).amax(dim=(0, 1)) for i in range(0, len(y), chunk)]
        return torch.stack(per).amax(0)

    def _quat_term(self, d: torch.Tensor) -> torch.Tensor:
        """The ``quat`` loss from the dot products ``d`` of unit quaternions (``config.quat_loss``)."""
        s = torch.sqrt((1.0 - d * d).clamp_min(0.0) + 1e-8)  # sin(theta / 2), smooth at 0
        if self.config.quat_loss == "angle":
            return (2.0 * torch.atan2(s, d.abs())).mean()
        if self.config.quat_loss != "sin_half":
            raise CorpusError(f"unknown quat_loss {self.config.quat_loss!r}; use 'sin_half' or 'angle'")
        return s.mean()

    def positions(self, rotations: torch.Tensor, root_height: torch.Tensor) -> torch.Tensor:
        """FK joint positions ``(..., J, 3)`` in figure heights, root at ``(0, height, 0)``."""
        root = torch.zeros(root_height.shape + (3,), dtype=rotations.dtype)
        root = root.index_copy(-1, torch.tensor([1]), root_height.unsqueeze(-1).to(rotations.dtype))
        return self.fk(rotations, root) / self.figure_height

    # --- serialization ----------------------------------------------------------------------
    def tensors(self, half: bool = False) -> dict[str, torch.Tensor]:
        t: dict[str, torch.Tensor] = {}
        for prefix, mod in (("ae.", self.autoencoder), ("disc.", self.discriminator)):
            for k, v in mod.state_dict().items():
                v = v.detach().contiguous()
                t[prefix + k] = v.half() if half and v.is_floating_point() else v.clone()
        t.update(self.stats.tensors())
        return t

    def metadata(self) -> dict[str, str]:
        return {
            "format": MODEL_FORMAT,
            "format_version": str(MODEL_FORMAT_VERSION),
            "config": json.dumps(self.config.to_dict()),
            "skeleton": json.dumps(_skeleton_to_dict(self.skeleton)),
            "info": json.dumps(self.info),
        }

    def to_bytes(self, half: bool = False) -> bytes:
        """The model as a safetensors blob (``half``: network weights in float16)."""
        from safetensors.torch import save

        return save(self.tensors(half), metadata=self.metadata())

    @classmethod
    def from_bytes(cls, data: bytes, source: str = "<model bytes>") -> "GrainModel":
        """Load a model from :meth:`to_bytes` output; :class:`CorpusError` on anything else."""
        meta = read_safetensors_metadata(data, source)
        if meta.get("format") != MODEL_FORMAT:
            raise CorpusError(f"not a gdance model (format {meta.get('format')!r})", path=source)
        if meta.get("format_version") != str(MODEL_FORMAT_VERSION):
            raise CorpusError(f"unsupported model format version {meta.get('format_version')!r}", path=source)
        from safetensors.torch import load

        try:
            config = ModelConfig.from_dict(json.loads(meta["config"]))
            skeleton = _skeleton_from_dict(json.loads(meta["skeleton"]))
            t = load(bytes(data))
            stats = ModelStats.from_tensors(t)
        except CorpusError as e:
            raise CorpusError(e.message, path=source) from None
        except Exception as e:  # corrupt header/tensors: one clear message
            raise CorpusError(f"corrupt model file: {e}", path=source) from None
        with torch.random.fork_rng():
            ae, disc = Autoencoder(config), Discriminator(config)
        try:
            ae.load_state_dict({k[3:]: v.float() for k, v in t.items() if k.startswith("ae.")})
            disc.load_state_dict({k[5:]: v.float() for k, v in t.items() if k.startswith("disc.")})
        except RuntimeError as e:
            raise CorpusError(f"model tensors do not match its config: {str(e).splitlines()[0]}", path=source) from None
        model = cls(config, skeleton, stats, ae, disc)
        try:
            model.info = json.loads(meta.get("info", "{}"))
        except json.JSONDecodeError:
            model.info = {}
        model.autoencoder.eval()
        model.discriminator.eval()
        return model

    def __repr__(self) -> str:
        c = self.config
        return (f"GrainModel(name={c.name!r}, L={c.grain_length}, latent={c.latent_dim}, "
                f"joints={len(c.joint_indices)}/{c.num_joints}, hidden={c.hidden})")


def _placeholder_stats(config: ModelConfig, skeleton: Skeleton, seed: int) -> ModelStats:
    c, length = config.channels, config.grain_length
    rng = np.random.default_rng(seed)
    comps, _ = np.linalg.qr(rng.standard_normal((length * c, config.latent_dim)))
    return ModelStats(np.zeros(c, np.float32), np.ones(c, np.float32),
                      quat.identity((skeleton.num_joints,)), np.zeros(length * c, np.float32),
                      comps.T.astype(np.float32), np.ones(config.latent_dim, np.float32))


def read_safetensors_metadata(data: bytes, source: str = "<bytes>") -> dict[str, str]:
    """The ``__metadata__`` of a safetensors blob, checking the header's framing first."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CorpusError(f"model data must be bytes, got {type(data).__name__}", path=source)
    data = bytes(data)
    if len(data) < 8:
        raise CorpusError("not a safetensors model file (too short)", path=source)
    (n,) = struct.unpack("<Q", data[:8])
    if n == 0 or 8 + n > len(data) or data[8:9] != b"{":
        raise CorpusError("not a safetensors model file (bad header)", path=source)
    try:
        header = json.loads(data[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorpusError(f"not a safetensors model file (header is not JSON: {e})", path=source) from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict):
        raise CorpusError("safetensors file has no gdance model metadata", path=source)
    return meta


def save_model(model: GrainModel, path: str | Path, half: bool = False) -> None:
    """Write ``model`` to ``path`` atomically (safetensors)."""
    atomic_write_bytes(path, model.to_bytes(half=half))


def _on_worker_threads(work: Callable[[int], None], starts: range) -> None:
    """``work(i)`` for every ``i`` in ``starts``, spread over :func:`decode_workers` threads
    with one torch thread each (restored afterwards).

    torch's own threading splits every small op of a recurrence and waits for all threads
    at each one, which costs 10x and more as soon as another process holds a core. A batch's
    arithmetic is the same on any thread and with any thread count, so results do not
    depend on the scheduling.
    """
    workers = min(len(starts), decode_workers())
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if workers > 1:
            from concurrent.futures import ThreadPoolExecutor

            # The first item runs on the calling thread before the pool starts: torch sets up
            # kernels lazily on first use, and once (session 4) a default-corpus build gave the
            # first refinement chunk different rounding (then amplified by 20 Adam steps) when
            # two fresh threads raced through that first use.
            work(starts[0])
            with ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(work, starts[1:]))
        else:
            for i in starts:
                work(i)
    finally:
        torch.set_num_threads(threads)


def decode_workers() -> int:
    """Threads :meth:`GrainModel.decode` spreads its batches over: the CPUs this process may
    use, at most 8."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(8, cpus))


def load_model(path: str | Path) -> GrainModel:
    """Read a model file written by :func:`save_model`; :class:`CorpusError` if missing or invalid."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CorpusError("model file not found", path=str(path)) from None
    except IsADirectoryError:
        raise CorpusError("is a directory, not a model file", path=str(path)) from None
    return GrainModel.from_bytes(data, source=str(path))


def load_default_models() -> dict[str, GrainModel]:
    """The embedded default models that exist, by scale name (``CorpusError`` if none)."""
    found = {name: load_model(p) for name, p in DEFAULT_MODELS.items() if p.exists()}
    if not found:
        raise CorpusError(f"no default models in {DEFAULT_MODELS_DIR} (train them: see docs/models.md)")
    return found
