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
The ``pca_*`` numbers are the same metrics for the strongest linear model of the same size:
plain PCA of the raw sign-canonical quaternions of the model's animated joints (every frame
of the grain, no per-channel scaling), with as many components as the latent has
dimensions, fit on reference grains (the model's training grains where known, else the
recordings evaluated; ``pca_fit`` says which). PCA does not model the root: its
``pca_root_*`` and ``pca_yaw_rate_rmse`` are the *mean grain*'s errors (the fit grains'
per-frame mean), the baseline any model of root motion must beat. ``pca_normalized_*`` are
the model's own stored baseline (PCA of the normalized training grains, every channel divided
by its standard deviation, root channels included), kept for reference: it reconstructs the
angles worse than plain PCA.
``pca_latent_*``: the latent statistics of *whitened* plain PCA (each coefficient divided by
its standard deviation over the fit grains) on the recordings evaluated: what an ideal
linear encoder's ``|mean|`` and std are on the same takes.
``random_nn_ratio``: how plausible random latents are. ``N(0, I)`` draws are decoded, and
each one's distance to its nearest real grain of the recordings evaluated is measured (RMS
over frames and joints of the FK joint-position difference, root at ``(0, height, 0)``, in
figure heights); the same for Gaussian samples through PCA's inverse (coefficients drawn with
the fit grains' variances, root height the mean grain's). The ratio of the two medians: below
1, the learned prior's draws lie nearer real dance than the linear model's.
``random_speed_ratio_*``: how fast random latents move. ``N(0, I)`` draws are decoded and
each grain's fastest joint turn is divided by the fastest that joint turns in reference
recordings (the model's training grains, or others); the largest and the median over draws
are reported (``<= 1``: no random grain moves any joint faster than the recordings
ever do).
"""

from __future__ import annotations

from dataclasses import dataclass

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
    "quaternion_channels",
    "QuaternionPCA",
    "fit_quaternion_pca",
    "mean_grain",
    "linear_baseline_metrics",
    "nearest_grain_distances",
    "random_nn_ratio",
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


def quaternion_channels(grains: Grains, joints) -> np.ndarray:
    """``(N, L * Ja * 4)`` float64: the grains' quaternions of ``joints``, as stored (sign-canonical
    per grain and joint, see :func:`corpus.grains.canonical_hemisphere`)."""
    r = np.asarray(grains.rotations, np.float64)[:, :, np.asarray(joints, np.int64)]
    return r.reshape(len(r), -1)


@dataclass(frozen=True)
class QuaternionPCA:
    """Plain PCA of :func:`quaternion_channels`: ``mean`` ``(C,)``, ``components`` ``(K, C)``
    (orthonormal rows), ``variance`` ``(K,)`` of each coefficient over the fit grains."""

    joints: np.ndarray
    mean: np.ndarray
    components: np.ndarray
    variance: np.ndarray

    def coefficients(self, grains: Grains) -> np.ndarray:
        """``(N, K)`` coefficients of ``grains``."""
        return (quaternion_channels(grains, self.joints) - self.mean) @ self.components.T

    def rotations(self, coeffs: np.ndarray, template: np.ndarray) -> np.ndarray:
        """``(N, L, J, 4)`` rotations from coefficients ``(N, K)``: ``template`` ``(N or 1, L, J, 4)``
        for the joints PCA does not hold, PCA's quaternions (normalized) for ``joints``."""
        n = len(coeffs)
        x = (self.mean + np.asarray(coeffs, np.float64) @ self.components).reshape(n, template.shape[1], -1, 4)
        out = np.broadcast_to(np.asarray(template, np.float64), (n,) + template.shape[1:]).copy()
        out[:, :, self.joints] = quat.normalize(x)
        return out


def fit_quaternion_pca(grains: Grains, joints, components: int) -> QuaternionPCA:
    """:class:`QuaternionPCA` of ``components`` components fit on ``grains`` (SVD, float64)."""
    x = quaternion_channels(grains, joints)
    mean = x.mean(axis=0)
    _, sv, vt = np.linalg.svd(x - mean, full_matrices=False)
    k = min(int(components), vt.shape[0])
    return QuaternionPCA(np.asarray(joints, np.int64), mean, vt[:k], sv[:k] ** 2 / max(len(x) - 1, 1))


def mean_grain(grains: Grains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fit grains' per-frame mean root height ``(L,)``, heading-frame velocity ``(L, 3)`` and
    yaw rate ``(L,)``: the baseline for root motion."""
    return (np.asarray(grains.root_height, np.float64).mean(axis=0),
            np.asarray(grains.root_velocity, np.float64).mean(axis=0),
            np.asarray(grains.yaw_rate, np.float64).mean(axis=0))


def linear_baseline_metrics(fit: Grains, grains: Grains, joints, components: int, parents: np.ndarray,
                            offsets: np.ndarray, height: float, pca: QuaternionPCA | None = None) -> dict[str, float]:
    """``pca_*`` metrics of plain quaternion PCA (fit on ``fit``) and the mean grain on ``grains``.

    Keys: ``pca_angle_error_deg``, ``pca_mpjpe_rel`` (PCA's rotations, the mean grain's root
    height), ``pca_root_height_rmse``, ``pca_root_velocity_rmse``, ``pca_yaw_rate_rmse`` (the
    mean grain's) and ``pca_latent_mean_abs_max`` / ``_std_min`` / ``_std_max`` of whitened
    PCA coefficients of ``grains``.
    """
    pca = pca or fit_quaternion_pca(fit, joints, components)
    c = pca.coefficients(grains)
    rot = pca.rotations(c, np.asarray(grains.rotations))
    h, v, w = mean_grain(fit)
    n = len(grains)
    base = Grains(rot, np.broadcast_to(h, (n, len(h))), np.broadcast_to(v, (n,) + v.shape),
                  np.broadcast_to(w, (n, len(w))), grains.starts, grains.fps)
    m = reconstruction_metrics(grains, base, parents, offsets, height, joints)
    out = {"pca_" + k: val for k, val in m.items()}
    out["pca_root_height_rmse"] = _rmse(grains.root_height, base.root_height)
    white = c / np.sqrt(np.maximum(pca.variance, 1e-300))
    out.update({"pca_" + k: val for k, val in latent_stats(white).items()})
    return out


def nearest_grain_distances(pos: np.ndarray, real: np.ndarray, height: float, chunk: int = 256) -> np.ndarray:
    """For each grain of FK positions ``pos`` ``(M, L, J, 3)``, the RMS joint-position distance
    (over frames and joints, divided by ``height``) to its nearest grain of ``real``
    ``(N, L, J, 3)``. Returns ``(M,)``."""
    a = np.asarray(pos, np.float64).reshape(len(pos), -1)
    b = np.asarray(real, np.float64).reshape(len(real), -1)
    per = a.shape[1] // 3  # joint positions per grain
    bb = (b * b).sum(axis=1)
    out = np.empty(len(a))
    for i in range(0, len(a), chunk):
        x = a[i:i + chunk]
        d2 = (x * x).sum(axis=1)[:, None] + bb[None, :] - 2.0 * x @ b.T
        out[i:i + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0.0) / per)
    return out / height


def random_nn_ratio(model, pca: QuaternionPCA, fit: Grains, real: Grains, draws: int = 256,
                    seed: int = 11) -> dict[str, float]:
    """``random_nn_ratio`` (model's median / PCA's), ``random_nn_median`` and
    ``pca_random_nn_median`` (figure heights): ``draws`` ``N(0, I)`` latents decoded by ``model``
    and ``draws`` Gaussian PCA samples, each one's distance to its nearest grain of ``real``
    (:func:`nearest_grain_distances`). Repeatable (``numpy.random.default_rng(seed)``)."""
    sk = model.skeleton
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((int(draws), model.config.latent_dim)).astype(np.float32)
    dec = model.decode(z)
    real_pos = grain_positions(sk.parents, sk.offsets, real.rotations, real.root_height)
    d_model = nearest_grain_distances(grain_positions(sk.parents, sk.offsets, dec.rotations, dec.root_height),
                                      real_pos, model.figure_height)
    c = rng.standard_normal((int(draws), len(pca.variance))) * np.sqrt(pca.variance)
    template = np.asarray(fit.rotations[:1], np.float64)  # joints PCA does not hold: constant in the fit takes
    rot = pca.rotations(c, template)
    h = np.broadcast_to(mean_grain(fit)[0], (int(draws), fit.length))
    d_pca = nearest_grain_distances(grain_positions(sk.parents, sk.offsets, rot, h), real_pos, model.figure_height)
    med_m, med_p = float(np.median(d_model)), float(np.median(d_pca))
    return {"random_nn_ratio": med_m / med_p if med_p > 0 else float("nan"),
            "random_nn_median": med_m, "pca_random_nn_median": med_p}


def evaluate_model(model, grains: Grains, refine_steps: int | None = None, fit: Grains | None = None,
                   fit_source: str = "inputs", draws: int = 256) -> dict[str, float]:
    """All metrics of ``model`` (a :class:`corpus.model.GrainModel`) on ``grains``.

    ``refine_steps``: encode-time refinement steps (default: the model's
    ``config.refine_steps``; see :mod:`corpus.refine`), reported back as ``refine_steps``.

    ``fit``: the grains the plain-PCA baseline and the mean grain are fit on (default:
    ``grains``), named by ``fit_source`` (reported as ``pca_fit``, with ``pca_fit_grains``).

    Returns ``angle_error_deg``, ``mpjpe_rel``, ``root_height_rmse``, ``root_velocity_rmse``,
    ``yaw_rate_rmse``, their ``pca_*`` counterparts (:func:`linear_baseline_metrics`),
    ``angle_error_ratio`` (model / plain PCA), the ``pca_normalized_*`` figures and
    ``angle_error_ratio_normalized``, the three ``latent_*`` numbers and their ``pca_latent_*``
    counterparts, :func:`random_nn_ratio`'s three numbers (``draws`` draws; 0 skips them),
    ``refine_steps``, ``num_grains`` and ``num_frames``.
    """
    sk = model.skeleton
    joints = model.config.joint_indices
    steps = model.config.refine_steps if refine_steps is None else int(refine_steps)
    z = model.encode(grains, refine_steps=steps)
    rec = model.decode(z)
    pca = model.pca_reconstruct(grains)
    out = reconstruction_metrics(grains, rec, sk.parents, sk.offsets, model.figure_height, joints)
    out["root_height_rmse"] = _rmse(grains.root_height, rec.root_height)
    fit = grains if fit is None else fit
    qpca = fit_quaternion_pca(fit, joints, model.config.latent_dim)
    out.update(linear_baseline_metrics(fit, grains, joints, model.config.latent_dim, sk.parents, sk.offsets,
                                       model.figure_height, qpca))
    out["pca_fit"] = fit_source
    out["pca_fit_grains"] = int(len(fit))
    out["angle_error_ratio"] = _ratio(out["angle_error_deg"], out["pca_angle_error_deg"])
    base = reconstruction_metrics(grains, pca, sk.parents, sk.offsets, model.figure_height, joints)
    for k, v in base.items():
        out["pca_normalized_" + k] = v
    out["angle_error_ratio_normalized"] = _ratio(out["angle_error_deg"], base["angle_error_deg"])
    out.update(latent_stats(z))
    if draws:
        out.update(random_nn_ratio(model, qpca, fit, grains, draws))
    out["refine_steps"] = steps
    out["num_grains"] = int(len(grains))
    out["num_frames"] = int(len(grains) * grains.length)
    return out


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("nan")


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
