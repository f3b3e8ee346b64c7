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
and standard deviation (without it the latent collapses).

The model file is a safetensors blob (tensors + a JSON header); no pickle anywhere.

The package, one idea per module:

* :mod:`~corpus.model.config` -- :class:`ModelConfig` (sizes, losses, training) and the presets;
* :mod:`~corpus.model.stats` -- the model channels of grains, and the statistics fitted to training grains;
* :mod:`~corpus.model.networks` -- the torch modules: encoder, decoders, discriminator;
* :mod:`~corpus.model.threads` -- spreading batches over threads, one torch thread each;
* :mod:`~corpus.model.inference` -- :class:`NumpyDecoder`: the decoder in numpy, without torch;
* :mod:`~corpus.model.fileformat` -- what a model file holds besides tensors (format, skeleton);
* :mod:`~corpus.model.grain_model` -- :class:`GrainModel`: encode, decode, losses, bytes;
* :mod:`~corpus.model.files` -- model files on disk and the embedded default models.
"""

from __future__ import annotations

from ..lazy import lazy_names
from .config import PRESETS, ROOT_CHANNELS, ModelConfig, preset
from .fileformat import MODEL_FORMAT, MODEL_FORMAT_VERSION, read_safetensors_metadata
from .inference import NumpyDecoder, load_numpy_decoder
from .stats import STD_FLOOR, ModelStats, detect_animated_joints, fit_stats, grain_channels
from .threads import decode_workers

# The torch modules load on first use: the numpy decoder (and a render) needs none of them.
__getattr__, __dir__ = lazy_names(__name__, globals(), {
    "GrainModel": ("corpus.model.grain_model", "GrainModel"),
    "DEFAULT_MODELS": ("corpus.model.files", "DEFAULT_MODELS"),
    "DEFAULT_MODELS_DIR": ("corpus.model.files", "DEFAULT_MODELS_DIR"),
    "load_default_models": ("corpus.model.files", "load_default_models"),
    "load_model": ("corpus.model.files", "load_model"),
    "save_model": ("corpus.model.files", "save_model"),
    "DENSE_MIN_ROWS": ("corpus.model.networks", "DENSE_MIN_ROWS"),
    "Autoencoder": ("corpus.model.networks", "Autoencoder"),
    "Decoder": ("corpus.model.networks", "Decoder"),
    "Discriminator": ("corpus.model.networks", "Discriminator"),
    "Encoder": ("corpus.model.networks", "Encoder"),
    "PartsDecoder": ("corpus.model.networks", "PartsDecoder"),
    "limb_parts": ("corpus.model.networks", "limb_parts"),
})

__all__ = [
    "ModelConfig",
    "ModelStats",
    "GrainModel",
    "NumpyDecoder",
    "load_numpy_decoder",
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
    "MODEL_FORMAT_VERSION",
    "ROOT_CHANNELS",
    "STD_FLOOR",
    "DENSE_MIN_ROWS",
    "Encoder",
    "Decoder",
    "Autoencoder",
    "Discriminator",
    "read_safetensors_metadata",
    "decode_workers",
]
