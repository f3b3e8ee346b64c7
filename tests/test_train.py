"""Training: split by take, mirroring, loss falls, exact resume, CLI and a 2-process torchrun."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from corpus.errors import GdanceError
from corpus.grains import cut_grains
from corpus.model import ModelConfig, load_model
from corpus.train import (Trainer, build_trainer, load_checkpoint, load_takes, mirror_features, mirror_map,
                          speed_variant, split_takes, take_group)
from engine.cli.main import main

DATA = Path(__file__).parent / "data" / "cmu_salsa"
TAKE = DATA / "61_10_scaled.bvh"

TINY = ModelConfig(name="t", grain_length=8, hop=4, latent_dim=8, hidden=16, dense=16, train_hop=4,
                   batch_size=32, lr=1e-3, lr_disc=1e-3, w_pos=1.0, w_prior=0.01, dropout=0.0,
                   input_noise=0.01, mirror=False, patience=100)


@pytest.fixture(scope="module")
def takes():
    torch.set_num_threads(1)
    return load_takes([TAKE], 50, 60)


def test_split_is_by_take_and_deterministic():
    names = [f"take{i:02d}" for i in range(12)]
    tr, va = split_takes(names, 0.2, seed=5)
    assert len(va) == 2 and len(tr) == 10 and not set(tr) & set(va)
    tr2, va2 = split_takes(names, 0.2, seed=5)
    assert (tr2, va2) == (tr, va)
    assert split_takes(names, 0.2, seed=6) != (tr, va)
    assert split_takes(["only"], 0.2, 0) == ([0], [0])  # one take: train and validate on it


def test_split_keeps_the_partners_of_a_recorded_duet_together():
    # CMU trial k of subjects 60 and 61 is one duet in one world frame: holding out one
    # partner while training on the other would leak the held-out recording.
    names = [f"{s}_{k:02d}_scaled" for s in (60, 61) for k in (1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 13, 15)]
    for seed in range(6):
        tr, va = split_takes(names, 0.2, seed)
        held = {names[i][3:5] for i in va}
        assert len(held) == 2 and len(va) == 4  # two trial numbers, both dancers of each
        assert not held & {names[i][3:5] for i in tr}
    # One dancer: the split is the split of the names, as it always was.
    one = [n for n in names if n.startswith("61")]
    assert [one[i] for i in split_takes(one, 0.2, 0)[1]] == ["61_06_scaled", "61_13_scaled"]
    assert take_group("61_05_scaled") == take_group("60_05") == "05" and take_group("solo") == "solo"


def test_training_takes_are_cleaned_of_tracking_glitches_unless_kept():
    lead = Path(__file__).parent / "data" / "cmu_salsa_lead" / "60_15_scaled.bvh"
    cleaned, = load_takes([lead], 50, 60)
    raw, = load_takes([lead], 50, 60, clean=False)

    def largest_step(t):
        return float(np.linalg.norm(np.diff(t.motion.root_positions, axis=0), axis=1).max())

    assert largest_step(raw) > 0.1 and largest_step(cleaned) < 0.04  # the 13.5 cm jump of frame 733


def test_validation_takes_never_trained_on(takes):
    two = load_takes([DATA / "61_10_scaled.bvh", DATA / "61_05_scaled.bvh"], 50, 60)
    tr = build_trainer(two, TINY.replace(val_fraction=0.5), seed=0)
    assert len(tr.info["train_takes"]) == 1 and tr.info["val_takes"] != tr.info["train_takes"]
    val_take = next(t for t in two if t.name in tr.info["val_takes"])
    train_take = next(t for t in two if t.name in tr.info["train_takes"])
    n_train = len(cut_grains(train_take.features, 8, TINY.train_hop))
    assert len(tr.train_x) == n_train
    assert len(tr.val_grains) == len(cut_grains(val_take.features, 8, TINY.hop))


def test_mirror_is_an_involution_on_the_real_skeleton(takes):
    sk = takes[0].motion.skeleton
    perm = mirror_map(sk)
    assert perm is not None
    assert sk.names[perm[sk.index("lShldr")]] == "rShldr" and perm[0] == 0
    f = takes[0].features
    twice = mirror_features(mirror_features(f, perm), perm)
    np.testing.assert_array_equal(twice.rotations, f.rotations)
    np.testing.assert_array_equal(twice.yaw_rate, f.yaw_rate)
    once = mirror_features(f, perm)
    np.testing.assert_array_equal(once.root_velocity[:, 0], -f.root_velocity[:, 0])


def test_speed_variant_plays_faster(takes):
    t = takes[0]
    fast = speed_variant(t, 1.25)
    assert fast.motion.fps == t.motion.fps
    assert abs(fast.motion.num_frames - t.motion.num_frames / 1.25) <= 1
    speed = np.linalg.norm(t.features.root_velocity, axis=1).mean()
    fast_speed = np.linalg.norm(fast.features.root_velocity, axis=1).mean()
    assert fast_speed == pytest.approx(1.25 * speed, rel=0.02)


def test_loss_falls_on_a_real_take(takes):
    tr = build_trainer(takes, TINY, seed=1)
    start = tr.validate()
    tr.run(epochs=4, progress=False)
    totals = [h["train_total"] for h in tr.history]
    assert totals[-1] < 0.93 * totals[0]
    assert all(b < a for a, b in zip(totals, totals[1:]))
    # it started at PCA and has not wandered off from it
    assert tr.history[-1]["val_angle_error_deg"] < 1.1 * start["angle_error_deg"]


def _weights(tr: Trainer) -> dict:
    return {k: v.clone() for k, v in tr.weights().items()}


@pytest.mark.parametrize("cfg", [TINY, TINY.replace(ema=0.9, speeds=[1.2]), TINY.replace(w_speed=10.0),
                                 TINY.replace(disc_noise=0.5)],
                         ids=["plain", "ema+speed", "w_speed", "disc_noise"])
def test_resume_is_bit_identical(takes, tmp_path, cfg):
    straight = build_trainer(takes, cfg, seed=2)
    straight.run(epochs=2, progress=False)
    spe = straight.steps_per_epoch
    ck = tmp_path / "c.ckpt"
    first = build_trainer(takes, cfg, seed=2)
    first.run(epochs=2, checkpoint=ck, progress=False, max_steps=spe + 3)  # stops mid-epoch 2
    assert first.epoch == 1 and first.step == 3
    resumed = build_trainer(takes, cfg, seed=2)
    resumed.load_state_dict(load_checkpoint(ck))
    resumed.run(epochs=2, progress=False)
    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert [h["val_angle_error_deg"] for h in straight.history] == [h["val_angle_error_deg"] for h in resumed.history]


def test_checkpoint_refuses_other_config(takes, tmp_path):
    tr = build_trainer(takes, TINY, seed=0)
    tr.run(epochs=1, checkpoint=tmp_path / "c.ckpt", progress=False, max_steps=2)
    other = build_trainer(takes, TINY.replace(lr=1e-4), seed=0)
    with pytest.raises(GdanceError, match="different configuration"):
        other.load_state_dict(load_checkpoint(tmp_path / "c.ckpt"))


def test_cli_train_and_resume(tmp_path):
    out = tmp_path / "m.safetensors"
    args = ["train", str(TAKE), "--preset", "8", "--source-fps", "60", "-o", str(out), "--max-steps", "3",
            "--no-progress", "--metrics", str(tmp_path / "m.jsonl"), "--threads", "1"]
    assert main(args) == 0
    model = load_model(out)
    assert model.config.name == "8" and model.config.grain_length == 8
    ck = Path(str(out) + ".ckpt")
    assert ck.exists()
    assert load_checkpoint(ck)["global_step"] == 3
    assert main(args + ["--resume", str(ck)]) == 0
    assert load_checkpoint(ck)["global_step"] == 6


def test_cli_train_bad_preset(tmp_path, capsys):
    assert main(["train", str(TAKE), "--preset", "nope", "-o", str(tmp_path / "m.safetensors")]) == 1
    assert "unknown preset" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("torchrun") is None and not hasattr(torch.distributed, "run"),
                    reason="torchrun unavailable")
def test_torchrun_two_processes(tmp_path):
    out = tmp_path / "m.safetensors"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "engine.cli.main", "train", str(TAKE), "--preset", "8", "--source-fps", "60", "-o", str(out),
           "--max-steps", "3", "--no-progress", "--threads", "1"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).parent.parent)
    assert r.returncode == 0, r.stderr[-3000:]
    ck = load_checkpoint(Path(str(out) + ".ckpt"))
    assert ck["world"] == 2 and ck["global_step"] == 3
    load_model(out)


def test_all_takes_trains_on_every_take_and_keeps_the_last_weights():
    two = load_takes([DATA / "61_10_scaled.bvh", DATA / "61_05_scaled.bvh"], 50, 60)
    cfg = TINY.replace(patience=1, lr=5e-2)  # a large step: validation gets worse, patience would stop
    tr = build_trainer(two, cfg, seed=0, all_takes=True)
    assert tr.info["val_takes"] == [] and sorted(tr.info["train_takes"]) == sorted(t.name for t in two)
    assert len(tr.train_x) == sum(len(cut_grains(t.features, 8, TINY.train_hop)) for t in two)
    tr.run(epochs=3, progress=False)
    assert tr.epoch == 3 and not tr.done  # no early stopping
    last = _weights(tr)
    model = tr.best_model()
    assert model.info["best_epoch"] == 3 and model.info["all_takes"]
    for k, v in tr.weights().items():
        assert torch.equal(v, last[k]), k
    split = build_trainer(two, cfg, seed=0)
    assert len(split.info["val_takes"]) == 1


def test_cli_all_takes_needs_epochs_and_resumes_only_as_all_takes(tmp_path, capsys):
    out = tmp_path / "m.safetensors"
    args = ["train", str(TAKE), str(DATA / "61_05_scaled.bvh"), "--preset", "8", "--source-fps", "60",
            "-o", str(out), "--no-progress", "--threads", "1", "--max-steps", "2"]
    assert main(args + ["--all-takes"]) == 1
    assert "--all-takes needs --epochs" in capsys.readouterr().err
    assert main(args + ["--all-takes", "--epochs", "1", "--refine-steps", "3"]) == 0
    model = load_model(out)
    assert model.info["all_takes"] and model.info["val_takes"] == [] and model.config.refine_steps == 3
    ck = str(out) + ".ckpt"
    assert main(args + ["--resume", ck, "--refine-steps", "3"]) == 1
    assert "--all-takes" in capsys.readouterr().err


def test_joint_turn_speeds_of_a_constant_turn(takes):
    """A joint turning at a constant 3 rad/s about one axis has speed 3 in every frame pair."""
    tr = build_trainer(takes, TINY, seed=0)
    model = tr.model
    raw = model.denormalize(tr.train_x[:2]).clone()          # (2, L, C) real grains
    ja, L, fps = len(model.config.joint_indices), model.config.grain_length, model.config.fps
    t = torch.arange(L, dtype=torch.float32) / fps
    q = raw[..., :4 * ja].unflatten(-1, (ja, 4))
    q[:, :, 3] = torch.stack([torch.cos(1.5 * t), torch.sin(1.5 * t), torch.zeros(L), torch.zeros(L)], -1)
    speeds = model.joint_turn_speeds(model.normalize(torch.cat([q.flatten(-2), raw[..., 4 * ja:]], -1)))
    assert speeds.shape == (2, L - 1, ja)
    np.testing.assert_allclose(speeds[:, :, 3].numpy(), 3.0, rtol=1e-3)
    # the training limit is the fastest turn of the training grains, per joint
    tr2 = build_trainer(takes, TINY.replace(w_speed=1.0), seed=0)
    assert torch.allclose(tr2.speed_limit, model.joint_turn_speeds(tr.train_x).amax(dim=(0, 1)))
    # ... and it is what the model records of its training grains (saved with it)
    np.testing.assert_array_equal(tr2.model.stats.joint_speed_max, tr2.speed_limit.numpy())


def test_speed_term_slows_random_latents(takes):
    """With a bound below the data's speeds, the term makes the fastest N(0, I) draws slower."""
    def prior_speed(tr: Trainer) -> float:  # 99th percentile of speed / limit over draws
        ae = tr.model.autoencoder
        ae.eval()
        with torch.no_grad():
            z = torch.randn(256, TINY.latent_dim, generator=torch.Generator().manual_seed(3))
            ratio = tr.model.joint_turn_speeds(ae.decoder(z)) / tr2_limit
            return float(torch.quantile(ratio.amax(dim=(1, 2)), 0.99))

    tr2_limit = build_trainer(takes, TINY.replace(w_speed=1.0), seed=4).speed_limit

    runs = {}
    for w in (0.0, 100.0):
        tr = build_trainer(takes, TINY.replace(w_speed=w, speed_margin=0.2), seed=4)
        tr.run(epochs=3, progress=False)
        runs[w] = (prior_speed(tr), tr.history)
    assert runs[100.0][1][-1]["train_speed"] > 0
    assert runs[100.0][0] < 0.85 * runs[0.0][0]  # 0.79 measured; 1.0 without the term


@pytest.mark.parametrize("sigma", [0.0, 2.0])
def test_disc_noise_blurs_what_the_discriminator_sees(takes, sigma):
    """With ``disc_noise`` the discriminator judges encodings and prior samples both blurred by
    N(0, sigma^2 I): its "real" inputs have std sqrt(1 + sigma^2), and the adversarial term
    judges the encodings plus noise, not the encodings themselves."""
    tr = build_trainer(takes, TINY.replace(disc_noise=sigma, batch_size=256), seed=5)
    seen: list[torch.Tensor] = []
    hook = tr.model.discriminator.register_forward_pre_hook(lambda m, args: seen.append(args[0].detach().clone()))
    encoded: list[torch.Tensor] = []
    hook2 = tr.model.autoencoder.encoder.register_forward_hook(lambda m, a, out: encoded.append(out.detach().clone()))
    try:
        tr.train_step()
    finally:
        hook.remove()
        hook2.remove()
    assert len(seen) == 2  # the discriminator's update, then the adversarial term
    n = len(seen[1])
    real = seen[0][n:]
    assert real.std().item() == pytest.approx(np.sqrt(1 + sigma ** 2), rel=0.08)
    z = encoded[-1]  # the autoencoder pass's encodings
    blur = (seen[1] - z).std().item()
    assert blur == pytest.approx(sigma, rel=0.08, abs=1e-6)
