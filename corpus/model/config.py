"""What defines a grain model and how it is trained: :class:`ModelConfig`, and the presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from ..errors import CorpusError

__all__ = ["ModelConfig", "ROOT_CHANNELS", "PRESETS", "preset"]

#: Root channels appended to each frame after the joint quaternions.
ROOT_CHANNELS = ("root_height", "root_vx", "root_vy", "root_vz", "yaw_rate")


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
    discriminator to learn them one by one; blurred, it can only compare the two
    distributions' shapes, and its push on the encoder stops fighting reconstruction
    (docs/models.md).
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
    Kind: ``kind`` is ``"raae"`` (the autoencoder above) or ``"pca"``: a linear model, the
    whitened PCA projection of the normalized grain channels as its encoder and the PCA
    inverse as its decoder (no LSTM, nothing to train; :func:`corpus.store.quick_sources`
    fits one per scale in seconds). Both are saved in the same file format and used by the
    same code.
    Plausible random latents: ``w_speed`` > 0 also decodes a batch of random latents every
    step, drawn from ``N(0, speed_draw_std**2 I)`` (a little wider than the prior, so that
    its tails are covered), and penalizes, per animated joint, the squared excess of its angular speed
    over ``speed_margin`` times the fastest that joint turns in the training grains (a
    hinge: motion within that bound costs nothing). Without it, training for more than a
    few epochs lets some random latents decode to legs turning faster than any recording.
    """

    name: str = "8"
    kind: str = "raae"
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
        d = asdict(self)
        if d["kind"] == "raae":  # files of the autoencoder read as they did before there were kinds
            del d["kind"]
        return d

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
        if cfg.kind not in ("raae", "pca"):
            raise CorpusError(f"unknown model config kind {cfg.kind!r}; use 'raae' or 'pca'")
        if cfg.kind == "pca" and not cfg.pca_skip:
            raise CorpusError("model config kind 'pca' needs pca_skip (the linear path is the whole model)")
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


# Presets. "model8"/"model128": the paper's sizes with the published code's loss weights
# (norm 0.1, quat 1.0, pos 0.1, prior 0.1) and its 2x512 LSTMs. "8" and "64": the recipes of
# the embedded default models (docs/models.md has the measurements behind each choice):
# * smaller networks and the PCA skip path: they generalize better to takes never seen;
# * prior weight 0.01: reconstruction losses are ~1e-2 and 0.1 swamps them; pos 1.0 makes
#   the FK term comparable to the quaternion term;
# * no mirroring: salsa "follow" motion is asymmetric, and mirrored takes fit PCA and the
#   held-out prior worse;
# * quat_loss "angle": the loss is the angle the evaluation measures (with sin(theta/2), about
#   theta/2, the position term weighs twice as much against it); held-out angle error 6.09 deg
#   instead of 6.43 (scale 8), 8.79 instead of 9.01 (scale 64);
# * w_speed 300 (10 is too weak): random latents (std 1.25) are decoded every step and joints
#   turning faster than 0.8 of the training grains' fastest are penalized; without it, after a
#   few epochs some random latents decode to shin turns up to 1.8x faster than any recording;
# * decoder "parts" with part_bidirectional and part_layers 1: one small LSTM per body part
#   corrects only its part of the linear path, reading the grain both ways in one layer. One
#   LSTM over the whole body fits the long scale's training takes far better than takes it
#   never saw (0.64 vs 0.80 of PCA's error); per part the gap narrows. Scale 8: 0.625 of PCA
#   held out instead of 0.675, at 0.77x the whole-body decoder's decode speed; scale 64: at
#   about the decode cost of one-way two-layer part LSTMs (two-way two-layer ones gain more
#   but decode 2.4x slower, past the render target);
# * disc_noise 0.5: a discriminator can learn a few thousand training encodings one by one
#   (its loss falls to 0.35), and its push on the encoder then costs reconstruction; blurred
#   inputs keep it to the distribution's shape (held out, both scales better on three splits
#   of three);
# * part_context 8 for 64: limbs move relative to the chest, and a limb's correction that
#   reads the torso LSTM's output need not infer the chest's path (held out 0.726 of PCA
#   instead of 0.742, decode 3-6 % dearer).
# Encode-time refinement (refine_steps) is off in the presets and set per trained model
# (`gdance train --refine-steps 20`): it makes every encode ~20 decoder passes dearer.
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
# "pca8"/"pca64": the linear models of `gdance corpus build --quick`, with the grain lengths,
# hops and latent sizes of the default scales (so a score written for the default corpus
# finds the same scales); "dense" only sizes the unused discriminator.
for _name in ("8", "64"):
    PRESETS["pca" + _name] = ModelConfig(
        name=_name, kind="pca", grain_length=PRESETS[_name].grain_length, hop=PRESETS[_name].hop,
        latent_dim=PRESETS[_name].latent_dim, fps=PRESETS[_name].fps, hidden=8, dense=8, layers=1,
        pca_skip=True, train_hop=PRESETS[_name].train_hop, dropout=0.0, input_noise=0.0, epochs=0)
del _name


def preset(name: str) -> ModelConfig:
    """A fresh copy of preset ``name`` (``KeyError`` names the presets)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name].replace()
