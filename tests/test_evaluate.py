"""Evaluation metrics on cases with known answers, and ``gdance evaluate``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from corpus import quat, read_bvh
from corpus.evaluate import (angle_error_deg, evaluate_model, joint_turn_speeds, latent_stats, mpjpe_rel,
                             random_latent_speeds, reconstruction_metrics)
from corpus.fk import figure_height
from corpus.grains import Grains, cut_grains, motion_features, prepare_take
from corpus.model import GrainModel, ModelConfig, save_model
from engine.cli.main import main

DATA = Path(__file__).parent / "data" / "cmu_salsa"


@pytest.fixture(scope="module")
def real():
    torch.set_num_threads(1)
    m = prepare_take(read_bvh(DATA / "61_10_scaled.bvh", fps=60), 50)
    return m, cut_grains(motion_features(m), 8, 4)


def _with_rotations(g: Grains, rot: np.ndarray) -> Grains:
    return Grains(rot, g.root_height, g.root_velocity, g.yaw_rate, g.starts, g.fps)


def test_identity_reconstruction_is_zero(real):
    m, g = real
    sk = m.skeleton
    out = reconstruction_metrics(g, g, sk.parents, sk.offsets, figure_height(sk))
    assert out["angle_error_deg"] < 1e-4 and out["mpjpe_rel"] < 1e-9
    # q and -q are the same rotation
    assert angle_error_deg(g.rotations, -g.rotations) < 1e-4


def test_known_rotation_offset_gives_that_angle(real):
    _, g = real
    axis = np.array([0.3, -1.0, 0.5])
    offset = quat.from_axis_angle(axis / np.linalg.norm(axis), np.radians(12.5))
    rotated = quat.multiply(g.rotations.astype(np.float64), offset).astype(np.float32)
    assert angle_error_deg(g.rotations, rotated) == pytest.approx(12.5, abs=1e-3)
    # only joints 1 and 2 rotated: averaging over joints (1, 2) gives 12.5, over (1, 2, 3, 4) half
    part = g.rotations.copy()
    part[:, :, [1, 2]] = rotated[:, :, [1, 2]]
    assert angle_error_deg(g.rotations, part, joints=[1, 2]) == pytest.approx(12.5, abs=1e-3)
    assert angle_error_deg(g.rotations, part, joints=[1, 2, 3, 4]) == pytest.approx(6.25, abs=1e-3)


def test_mpjpe_rel_known_shift():
    p = np.random.default_rng(0).standard_normal((4, 3, 5, 3))
    shift = np.array([0.3, 0.0, 0.4])  # length 0.5
    assert mpjpe_rel(p, p + shift, 2.0) == pytest.approx(0.25)


def test_root_height_error_shows_in_mpjpe(real):
    m, g = real
    sk = m.skeleton
    lifted = Grains(g.rotations, g.root_height + 0.1, g.root_velocity, g.yaw_rate, g.starts, g.fps)
    out = reconstruction_metrics(g, lifted, sk.parents, sk.offsets, 2.0)
    assert out["angle_error_deg"] < 1e-6
    assert out["mpjpe_rel"] == pytest.approx(0.05)


def test_root_channel_rmse_known(real):
    m, g = real
    sk = m.skeleton
    vel = g.root_velocity + np.array([0.3, 0.0, 0.4], np.float32)  # error of length 0.5 every frame
    moved = Grains(g.rotations, g.root_height, vel, g.yaw_rate - 2.0, g.starts, g.fps)
    out = reconstruction_metrics(g, moved, sk.parents, sk.offsets, 1.0)
    assert out["root_velocity_rmse"] == pytest.approx(0.5, rel=1e-5)
    assert out["yaw_rate_rmse"] == pytest.approx(2.0, rel=1e-5)
    assert out["mpjpe_rel"] < 1e-9


def test_latent_stats_known():
    z = np.stack([np.array([-1.0, 1.0] * 50), np.array([1.0, 3.0] * 50)], axis=1)  # means 0, 2; std 1, 1
    s = latent_stats(z)
    assert s["latent_mean_abs_max"] == pytest.approx(2.0)
    assert s["latent_std_min"] == pytest.approx(1.0) and s["latent_std_max"] == pytest.approx(1.0)


TINY = ModelConfig(name="t8", grain_length=8, hop=4, latent_dim=8, hidden=16, dense=16, train_hop=4)


def test_fresh_model_equals_its_pca_baseline(real):
    m, g = real
    model = GrainModel.from_training_grains(TINY, m.skeleton, g, seed=0)
    r = evaluate_model(model, g, draws=0)
    # plain PCA of the quaternions beats the stored normalized PCA on the angles ...
    assert 0 < r["pca_angle_error_deg"] < 0.9 * r["pca_normalized_angle_error_deg"]
    # ... and a fresh model starts at it (its linear path is that PCA, with the root channels
    # taking their share of the components: 2.4 % behind here), not at the normalized one
    assert 0.99 < r["angle_error_ratio"] < 1.05 and r["pca_fit"] == "inputs" and r["pca_fit_grains"] == len(g)
    assert r["angle_error_deg"] < 0.93 * r["pca_normalized_angle_error_deg"]
    assert r["mpjpe_rel"] == pytest.approx(r["pca_mpjpe_rel"], rel=0.05)
    # on its own training grains whitened PCA coefficients fit N(0, I) exactly
    assert r["latent_mean_abs_max"] < 1e-3 and abs(r["latent_std_min"] - 1) < 0.01
    assert r["num_grains"] == len(g)


def test_cli_evaluate_json(real, tmp_path, capsys):
    m, g = real
    # trained on the take's first 40 grains, so its own fastest turns are slower than the take's
    first = Grains(g.rotations[:40], g.root_height[:40], g.root_velocity[:40], g.yaw_rate[:40], g.starts[:40], g.fps)
    model = GrainModel.from_training_grains(TINY, m.skeleton, first, seed=0)
    path = tmp_path / "m.safetensors"
    save_model(model, path)
    assert main(["evaluate", "--corpus", str(path), str(DATA / "61_10_scaled.bvh"), "--source-fps", "60",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["scales"]["t8"]
    for k in ("angle_error_deg", "mpjpe_rel", "pca_angle_error_deg", "pca_mpjpe_rel", "latent_mean_abs_max",
              "latent_std_min", "latent_std_max", "random_speed_ratio_max", "random_speed_ratio_median",
              "random_speed_ratio_inputs_max", "random_speed_ratio_inputs_median"):
        assert np.isfinite(s[k])
    # a fresh model is PCA in the angle error's metric: better angles than the normalized PCA
    assert s["angle_error_deg"] < 0.95 * s["pca_normalized_angle_error_deg"]
    assert s["pca_fit"] == "inputs" and np.isfinite(s["random_nn_ratio"]) and s["random_nn_ratio"] > 0
    # random latents against the model's training grains (the corpus's own maximum) ...
    assert s["random_speed_reference"] == "training"
    assert s["random_speed_ratio_max"] == pytest.approx(random_latent_speeds(model)["random_speed_ratio_max"])
    # ... and against the given recording's fastest turns, computed by hand
    f = motion_features(m)
    assert s["random_speed_ratio_inputs_max"] == pytest.approx(
        random_latent_speeds(model, joint_turn_speeds(f.rotations, f.fps).max(axis=0))["random_speed_ratio_max"])
    assert s["random_speed_ratio_max"] > 1.05 * s["random_speed_ratio_inputs_max"]


def test_cli_evaluate_model_without_training_turns(real, tmp_path, capsys):
    """A model file from before ``stats.joint_speed_max``: random latents are measured against
    the given recordings, and the JSON says so."""
    from safetensors.torch import load, save

    m, g = real
    model = GrainModel.from_training_grains(TINY, m.skeleton, g, seed=0)
    t = load(model.to_bytes())
    del t["stats.joint_speed_max"]
    path = tmp_path / "old.safetensors"
    path.write_bytes(save(t, metadata=model.metadata()))
    assert main(["evaluate", "--corpus", str(path), str(DATA / "61_10_scaled.bvh"), "--source-fps", "60",
                 "--refine-steps", "0", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["scales"]["t8"]
    assert s["random_speed_reference"] == "inputs"
    assert s["random_speed_ratio_max"] == s["random_speed_ratio_inputs_max"] > 0
    assert main(["evaluate", "--corpus", str(path), str(DATA / "61_10_scaled.bvh"), "--source-fps", "60",
                 "--refine-steps", "0"]) == 0
    assert "does not record its training grains' turns" in capsys.readouterr().out


def test_cli_evaluate_bad_model_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a model at all")
    assert main(["evaluate", "--corpus", str(bad), str(DATA / "61_10_scaled.bvh")]) == 1
    err = capsys.readouterr().err
    assert "bad.safetensors" in err and "Traceback" not in err


def test_evaluate_reports_refinement_and_it_helps(real):
    m, g = real
    model = GrainModel.from_training_grains(TINY.replace(refine_steps=10), m.skeleton, g, seed=0)
    few = cut_grains(motion_features(m), 8, 4, g.starts[:128])
    refined = evaluate_model(model, few)
    plain = evaluate_model(model, few, refine_steps=0)
    assert refined["refine_steps"] == 10 and plain["refine_steps"] == 0
    # A fresh model's encoder is already the angle-optimal linear projection, so what
    # refinement's objective (angle + positions + root) gains here is in the positions.
    assert refined["mpjpe_rel"] < 0.9 * plain["mpjpe_rel"]
    assert refined["angle_error_deg"] != plain["angle_error_deg"]
    assert refined["pca_angle_error_deg"] == plain["pca_angle_error_deg"]  # the baseline does not move


def test_cli_evaluate_refine_steps(real, tmp_path, capsys):
    m, g = real
    path = tmp_path / "m.safetensors"
    save_model(GrainModel.from_training_grains(TINY, m.skeleton, g, seed=0), path)
    take = str(DATA / "61_10_scaled.bvh")
    assert main(["evaluate", "--corpus", str(path), take, "--source-fps", "60", "--refine-steps", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scales"]["t8"]["refine_steps"] == 1
    assert main(["evaluate", "--corpus", str(path), take, "--refine-steps", "-1"]) == 1
    assert "--refine-steps must be 0 or more" in capsys.readouterr().err


def test_joint_turn_speeds_of_a_constant_turn():
    """A joint turning 2 rad/s about y at 50 fps, the other still: speeds 2 and 0 in every frame pair."""
    t = np.arange(10) / 50.0
    turning = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), 2.0 * t)
    still = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), turning.shape)
    sp = joint_turn_speeds(np.stack([turning, still], axis=1), 50.0)
    assert sp.shape == (9, 2)
    np.testing.assert_allclose(sp[:, 0], 2.0, rtol=1e-9)
    np.testing.assert_allclose(sp[:, 1], 0.0, atol=1e-6)


def test_random_latent_speeds_against_their_own_maximum(real):
    """With the draws' own fastest turn per joint as the limit, the worst draw is exactly 1."""
    m, g = real
    model = GrainModel.from_training_grains(TINY, m.skeleton, g, seed=0)
    z = np.random.default_rng(11).standard_normal((64, TINY.latent_dim)).astype(np.float32)
    own = joint_turn_speeds(model.decode(z).rotations, model.config.fps).max(axis=(0, 1))
    r = random_latent_speeds(model, own, draws=64, seed=11)
    assert r["random_speed_ratio_max"] == pytest.approx(1.0, abs=1e-9)
    assert 0 < r["random_speed_ratio_median"] < 1
    half = random_latent_speeds(model, own / 2, draws=64, seed=11)
    assert half["random_speed_ratio_max"] == pytest.approx(2.0, abs=1e-9)


def test_plain_quaternion_pca_and_the_mean_grain_by_hand(real):
    from corpus.evaluate import fit_quaternion_pca, linear_baseline_metrics, mean_grain, quaternion_channels

    m, g = real
    sk = m.skeleton
    joints = m.animated_joints()
    full = fit_quaternion_pca(g, joints, 10_000)  # every component: exact
    rot = full.rotations(full.coefficients(g), g.rotations)
    assert angle_error_deg(g.rotations, rot, joints) < 1e-3
    r = linear_baseline_metrics(g, g, joints, 8, sk.parents, sk.offsets, figure_height(sk))
    # whitened coefficients of the fit grains themselves: mean 0, std 1 in every dimension
    assert r["pca_latent_mean_abs_max"] < 1e-9 and abs(r["pca_latent_std_min"] - 1) < 1e-2
    assert abs(r["pca_latent_std_max"] - 1) < 1e-2
    # the root is the mean grain's: its error is the spread around the per-frame mean
    h = g.root_height - mean_grain(g)[0]
    assert r["pca_root_height_rmse"] == pytest.approx(float(np.sqrt((h * h).mean())))
    assert quaternion_channels(g, joints).shape == (len(g), 8 * len(joints) * 4)
    # fit on part of the take, scored on all of it: worse than on its own fit grains
    part = Grains(g.rotations[:30], g.root_height[:30], g.root_velocity[:30], g.yaw_rate[:30], g.starts[:30], g.fps)
    r2 = linear_baseline_metrics(part, g, joints, 8, sk.parents, sk.offsets, figure_height(sk))
    assert r2["pca_angle_error_deg"] > r["pca_angle_error_deg"]


def test_nearest_grain_distance_and_random_nn_ratio(real):
    from corpus.evaluate import fit_quaternion_pca, grain_positions, nearest_grain_distances, random_nn_ratio

    m, g = real
    sk = m.skeleton
    pos = grain_positions(sk.parents, sk.offsets, g.rotations, g.root_height)
    assert nearest_grain_distances(pos[:5], pos, 1.0).max() < 1e-6  # each is its own nearest
    shifted = pos[:5].copy()
    shifted[..., 1] += 0.1  # 0.1 up: no real grain closer than that (the take's root is lower or higher)
    assert nearest_grain_distances(shifted, pos, 1.0).min() > 0.0
    model = GrainModel.from_training_grains(TINY, m.skeleton, g, seed=0)
    r = random_nn_ratio(model, fit_quaternion_pca(g, m.animated_joints(), 8), g, g, draws=32)
    assert r["random_nn_median"] > 0 and r["pca_random_nn_median"] > 0
    assert r["random_nn_ratio"] == pytest.approx(r["random_nn_median"] / r["pca_random_nn_median"])
