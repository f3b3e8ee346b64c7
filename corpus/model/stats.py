"""A grain as model channels, and the statistics a model fits to its training grains.

One feature frame is ``[q_j (w,x,y,z) for j in joint_indices] + [root_height, vx, vy, vz,
yaw_rate]``; :class:`ModelStats` holds the per-channel normalization, the constant rotation
of every joint, the PCA of the normalized grains and how fast each joint turns in them.
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from .. import quat
from ..grains import Grains
from .config import ModelConfig

if TYPE_CHECKING:  # torch only where tensors are made: the numpy decoder reads stats without it
    import torch

__all__ = ["STD_FLOOR", "detect_animated_joints", "grain_channels", "ModelStats", "fit_stats", "pca_basis",
           "angle_metric_weights", "decoded_grain_buffers", "grains_from_buffers"]

#: Floor for a channel's standard deviation (a near-constant channel is not blown up).
STD_FLOOR = 1e-3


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
    bound of the training's ``w_speed`` term; ``None`` for a model file that does not record it.
    """

    mean: np.ndarray
    std: np.ndarray
    constant_rotations: np.ndarray
    pca_mean: np.ndarray
    pca_components: np.ndarray
    pca_scale: np.ndarray
    joint_speed_max: np.ndarray | None = None

    def tensors(self) -> dict[str, "torch.Tensor"]:
        import torch

        return {f"stats.{k}": torch.as_tensor(np.ascontiguousarray(v, dtype=np.float32))
                for k, v in asdict(self).items() if v is not None}

    @classmethod
    def from_tensors(cls, t: dict[str, "torch.Tensor"]) -> "ModelStats":
        # A field with a default may be missing from a file: it then takes its default.
        return cls(**{f.name: t[f"stats.{f.name}"].float().numpy() for f in fields(cls)
                      if f"stats.{f.name}" in t or f.default is MISSING})


def fit_stats(config: ModelConfig, grains: Grains, constant_rotations: np.ndarray | None = None,
              solver: str = "eigh") -> ModelStats:
    """Normalization and PCA statistics of training ``grains`` for ``config``.

    PCA is exact, in float64: ``solver="eigh"`` is the eigendecomposition of the covariance
    of the normalized, flattened grains; ``"gram"`` the same, or when there are fewer grains
    than channels x frames the eigendecomposition of the centred grains' Gram matrix (the
    same components from the smaller matrix). ``constant_rotations`` defaults to the first frame of the first grain.
    """
    x = grain_channels(grains, config.joint_indices).astype(np.float64)
    c = x.shape[-1]
    mean = x.reshape(-1, c).mean(axis=0)
    std = np.maximum(x.reshape(-1, c).std(axis=0), STD_FLOOR)
    pmean, comps, scale = pca_basis(((x - mean) / std).reshape(len(x), -1), config.latent_dim, solver)
    if constant_rotations is None:
        constant_rotations = grains.rotations[0, 0]
    return ModelStats(mean.astype(np.float32), std.astype(np.float32),
                      np.asarray(constant_rotations, np.float32), pmean.astype(np.float32),
                      comps.astype(np.float32), scale.astype(np.float32))


def pca_basis(flat: np.ndarray, k: int, solver: str = "eigh") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact PCA of the rows of ``flat`` ``(N, M)``: ``(mean (M,), components (k, M), scale (k,))``.

    Float64. ``components`` has orthonormal rows, largest variance first, each signed so that
    its largest-magnitude entry is positive (deterministic); ``scale`` is each coefficient's
    standard deviation. ``solver="eigh"``: top-k eigenpairs of the covariance; ``"gram"``:
    the same, or when there are fewer rows than columns the eigenpairs of the centred rows'
    Gram matrix (the same components from the smaller matrix).
    """
    flat = np.asarray(flat, dtype=np.float64)
    pmean = flat.mean(axis=0)
    centered = flat - pmean
    dim = centered.shape[1]
    k = min(k, dim)
    from scipy.linalg import eigh  # only the top-k eigenpairs: much faster for long grains

    if solver == "gram" and len(centered) < dim:
        # One matrix product and the top-k eigenpairs of an N x N matrix instead of a (C L)^2
        # covariance: a linear model of long grains (C L ~ 10^4) fits in seconds.
        gram = centered @ centered.T
        n = len(gram)
        k = min(k, n)
        gvals, u = eigh(gram, subset_by_index=[n - k, n - 1])
        sv = np.sqrt(np.maximum(gvals, 1e-24))
        evecs = (centered.T @ u) / sv
        evals = gvals / max(len(flat) - 1, 1)
    elif solver in ("eigh", "gram"):
        cov = centered.T @ centered / max(len(flat) - 1, 1)
        evals, evecs = eigh(cov, subset_by_index=[dim - k, dim - 1])
    else:
        raise ValueError(f"unknown PCA solver {solver!r}; use 'eigh' or 'gram'")
    order = np.argsort(evals)[::-1]
    comps = evecs[:, order].T
    sign = np.sign(comps[np.arange(len(comps)), np.abs(comps).argmax(axis=1)])
    comps *= sign[:, None]
    return pmean, comps, np.sqrt(np.maximum(evals[order], 1e-12))


def angle_metric_weights(std: np.ndarray, num_quat_channels: int) -> np.ndarray:
    """Per-channel ``(C,)`` factors that take normalized channels to the metric of the angle error.

    Quaternion channels get their own standard deviation back (normalized x std = raw units:
    plain PCA of the quaternions, the strongest linear model of the angle error); the root
    channels, which plain PCA of the quaternions leaves out, the RMS of the quaternion
    channels' standard deviations, so that each weighs as much as an average quaternion
    channel rather than dominating (normalized units) or vanishing (raw units).
    """
    std = np.asarray(std, dtype=np.float64)
    w = std.copy()
    w[num_quat_channels:] = np.sqrt(np.mean(std[:num_quat_channels] ** 2))
    return w


def decoded_grain_buffers(config: ModelConfig, stats: ModelStats, num_joints: int, z: np.ndarray, full: bool = True
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | slice]:
    """What a decoder fills, for latents ``z`` ``(N, D)`` or ``(D,)``: ``(z (N, D) float32,
    rotations, root (N, L, 5), joints)``.

    ``rotations`` is ``(N, L, J, 4)`` with every joint at its constant rotation (``full``) or
    ``(N, L, Ja, 4)`` for the modelled joints only; the decoder writes its quaternions at
    ``rotations[..., joints, :]``. Both decoders (torch's :meth:`GrainModel.decode` and
    :class:`corpus.model.NumpyDecoder`) share it, so their shapes and checks agree.
    """
    from ..errors import CorpusError

    z = np.asarray(z, dtype=np.float32)
    if z.ndim == 1:
        z = z[None]
    if z.ndim != 2 or z.shape[1] != config.latent_dim:
        raise CorpusError(f"model {config.name!r} decodes latent vectors of size "
                          f"{config.latent_dim}, got shape {z.shape}")
    n, length = len(z), config.grain_length
    joints: np.ndarray | slice = np.asarray(config.joint_indices)
    if full:
        rot = np.empty((n, length, num_joints, 4), np.float32)
        rot[:] = stats.constant_rotations
    else:
        rot = np.empty((n, length, len(joints), 4), np.float32)
        joints = slice(None)
    return z, rot, np.empty((n, length, 5), np.float32), joints


def grains_from_buffers(rot: np.ndarray, root: np.ndarray, fps: float) -> Grains:
    """:class:`Grains` of a decoder's filled buffers (:func:`decoded_grain_buffers`)."""
    return Grains(rotations=rot, root_height=root[..., 0], root_velocity=root[..., 1:4], yaw_rate=root[..., 4],
                  starts=np.zeros(len(rot), dtype=np.int64), fps=float(fps))
