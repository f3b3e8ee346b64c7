"""Reconstruction and prior-fit metrics of a grain model (pure numpy functions).

``angle_error_deg``: mean geodesic angle, in degrees, between true and reconstructed local
joint rotations, over the model's animated joints, frames and grains.
``mpjpe_rel``: mean distance between true and reconstructed FK joint positions over all
joints, frames and grains, divided by the figure height. Poses are placed with the root at
``(0, root_height, 0)`` in the heading-free frame, so this measures pose and height, not
the travelled path.
``latent_*``: per-dimension mean and standard deviation of the encodings, summarized as the
largest ``|mean|`` and the smallest/largest std (an ``N(0, I)`` fit has 0, 1, 1).
``root_velocity_rmse`` (units/s, root-mean-square length of the heading-frame velocity
error per frame) and ``yaw_rate_rmse`` (rad/s) show how well a grain's travel is kept.
The ``pca_*`` numbers are the same metrics for the model's stored linear baseline (PCA of
the normalized training grains with as many components as the latent has dimensions).
``random_speed_ratio_*``: how fast random latents move. ``N(0, I)`` draws are decoded and
each grain's fastest joint turn is divided by the fastest that joint turns in reference
recordings (the model's training grains, or others); the largest and the median over draws
are reported (``<= 1``: no random grain moves any joint faster than the recordings
ever do).
"""

from __future__ import annotations

import numpy as np

from . import quat
from .fk import forward_kinematics
from .grains import Grains

__all__ = [
    "angle_error_deg",
    "mpjpe_rel",
    "latent_stats",
    "grain_positions",
    "reconstruction_metrics",
    "evaluate_model",
    "joint_turn_speeds",
    "random_latent_speeds",
    "random_latent_turns",
    "speed_ratios",
]


def angle_error_deg(true_rot: np.ndarray, pred_rot: np.ndarray, joints=None) -> float:
    """Mean geodesic angle (degrees) between quaternion arrays ``(..., J, 4)``.

    ``joints``: indices on the joint axis to average over (default all). The sign of a
    quaternion does not matter (``q`` and ``-q`` are the same rotation).
    """
    a = np.asarray(true_rot, np.float64)
    b = np.asarray(pred_rot, np.float64)
    if joints is not None:
        a, b = a[..., joints, :], b[..., joints, :]
    if a.size == 0:
        return 0.0
    return float(np.degrees(quat.angle_between(quat.normalize(a), quat.normalize(b))).mean())


def grain_positions(parents: np.ndarray, offsets: np.ndarray, rotations: np.ndarray,
                    root_height: np.ndarray) -> np.ndarray:
    """FK positions ``(N, L, J, 3)`` of grain rotations ``(N, L, J, 4)``, root at ``(0, h, 0)``."""
    root = np.zeros(root_height.shape + (3,))
    root[..., 1] = root_height
    pos, _ = forward_kinematics(parents, np.asarray(rotations, np.float64),
                                np.asarray(offsets, np.float64), root)
    return pos


def mpjpe_rel(true_pos: np.ndarray, pred_pos: np.ndarray, height: float) -> float:
    """Mean per-joint position error of ``(..., J, 3)`` arrays divided by ``height``."""
    if np.asarray(true_pos).size == 0:
        return 0.0
    return float(np.linalg.norm(np.asarray(true_pos) - np.asarray(pred_pos), axis=-1).mean() / height)


def latent_stats(z: np.ndarray) -> dict[str, float]:
    """``latent_mean_abs_max``, ``latent_std_min``, ``latent_std_max`` of encodings ``(N, D)``."""
    z = np.asarray(z, np.float64)
    if len(z) == 0:
        return {"latent_mean_abs_max": float("nan"), "latent_std_min": float("nan"),
                "latent_std_max": float("nan")}
    std = z.std(axis=0)
    return {
        "latent_mean_abs_max": float(np.abs(z.mean(axis=0)).max()),
        "latent_std_min": float(std.min()),
        "latent_std_max": float(std.max()),
    }


def reconstruction_metrics(true: Grains, pred: Grains, parents: np.ndarray, offsets: np.ndarray,
                           height: float, joints=None) -> dict[str, float]:
    """``angle_error_deg`` (over ``joints``) and ``mpjpe_rel`` (all joints) of ``pred`` vs ``true``."""
    pt = grain_positions(parents, offsets, true.rotations, true.root_height)
    pp = grain_positions(parents, offsets, pred.rotations, pred.root_height)
    return {"angle_error_deg": angle_error_deg(true.rotations, pred.rotations, joints),
            "mpjpe_rel": mpjpe_rel(pt, pp, height),
            "root_velocity_rmse": _rmse(true.root_velocity, pred.root_velocity),
            "yaw_rate_rmse": _rmse(true.yaw_rate, pred.yaw_rate)}


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    """RMS over grains and frames of the error's length: ``(N, L)`` scalars or ``(N, L, K)`` vectors."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    if d.size == 0:
        return 0.0
    sq = (d * d).sum(axis=-1) if d.ndim == 3 else d * d
    return float(np.sqrt(sq.mean()))


def evaluate_model(model, grains: Grains, refine_steps: int | None = None) -> dict[str, float]:
    """All metrics of ``model`` (a :class:`corpus.model.GrainModel`) on ``grains``.

    ``refine_steps``: encode-time refinement steps (default: the model's
    ``config.refine_steps``; see :mod:`corpus.refine`), reported back as ``refine_steps``.

    Returns ``angle_error_deg``, ``mpjpe_rel``, ``root_velocity_rmse``, ``yaw_rate_rmse``, their
    ``pca_*`` counterparts, ``angle_error_ratio`` (model / PCA),
    the three ``latent_*`` numbers, ``refine_steps``, ``num_grains`` and ``num_frames``.
    """
    sk = model.skeleton
    joints = model.config.joint_indices
    steps = model.config.refine_steps if refine_steps is None else int(refine_steps)
    z = model.encode(grains, refine_steps=steps)
    rec = model.decode(z)
    pca = model.pca_reconstruct(grains)
    out = reconstruction_metrics(grains, rec, sk.parents, sk.offsets, model.figure_height, joints)
    base = reconstruction_metrics(grains, pca, sk.parents, sk.offsets, model.figure_height, joints)
    out["pca_angle_error_deg"] = base["angle_error_deg"]
    out["pca_mpjpe_rel"] = base["mpjpe_rel"]
    out["pca_root_velocity_rmse"] = base["root_velocity_rmse"]
    out["pca_yaw_rate_rmse"] = base["yaw_rate_rmse"]
    out["angle_error_ratio"] = out["angle_error_deg"] / base["angle_error_deg"] if base["angle_error_deg"] > 0 else float("nan")
    out.update(latent_stats(z))
    out["refine_steps"] = steps
    out["num_grains"] = int(len(grains))
    out["num_frames"] = int(len(grains) * grains.length)
    return out


def joint_turn_speeds(rotations: np.ndarray, fps: float) -> np.ndarray:
    """Angular speeds (rad/s) ``(..., T - 1, J)`` between consecutive frames of ``(..., T, J, 4)`` rotations."""
    r = quat.normalize(np.asarray(rotations, np.float64))
    return quat.angle_between(r[..., :-1, :, :], r[..., 1:, :, :]) * float(fps)


def random_latent_turns(model, draws: int = 1024, seed: int = 11) -> np.ndarray:
    """``(draws, Ja)``: how fast each of ``model``'s animated joints turns at most, rad/s, in
    each of ``draws`` decoded ``N(0, I)`` latents (from ``numpy.random.default_rng(seed)``,
    so the numbers are repeatable)."""
    z = np.random.default_rng(seed).standard_normal((int(draws), model.config.latent_dim)).astype(np.float32)
    out = model.decode(z)
    joints = np.asarray(model.config.joint_indices)
    return joint_turn_speeds(out.rotations[..., joints, :], out.fps).max(axis=1)


def speed_ratios(turns: np.ndarray, limit: np.ndarray) -> dict[str, float]:
    """``random_speed_ratio_max`` / ``_median`` of :func:`random_latent_turns` output ``turns``
    ``(N, Ja)`` against ``limit`` ``(Ja,)`` (rad/s, the same joints): a grain's ratio is its
    largest ``turn / limit`` over joints; the largest and the median over grains."""
    ratio = (np.asarray(turns, np.float64) / np.maximum(np.asarray(limit, np.float64), 1e-9)).max(axis=1)
    return {"random_speed_ratio_max": float(ratio.max()), "random_speed_ratio_median": float(np.median(ratio))}


def random_latent_speeds(model, limit: np.ndarray | None = None, draws: int = 1024, seed: int = 11) -> dict[str, float]:
    """``random_speed_ratio_max`` / ``_median`` of ``draws`` ``N(0, I)`` latents decoded by ``model``.

    ``limit``: ``(J,)`` fastest turn of every skeleton joint in reference recordings, rad/s
    (e.g. the ``max`` over frames of :func:`joint_turn_speeds` of each take); ``None``: the model's
    training grains' (``model.stats.joint_speed_max``; ``ValueError`` for a model file that
    does not record it). See :func:`speed_ratios`.
    """
    if limit is None:
        if model.stats.joint_speed_max is None:
            raise ValueError("this model file does not record how fast its training grains turn; pass limit")
        lim = model.stats.joint_speed_max
    else:
        lim = np.asarray(limit, np.float64)[np.asarray(model.config.joint_indices)]
    return speed_ratios(random_latent_turns(model, draws, seed), lim)
