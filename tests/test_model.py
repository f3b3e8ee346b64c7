"""The grain model: FK in torch, starting at PCA, serialization without pickle, decoding."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from corpus import read_bvh
from corpus.errors import CorpusError
from corpus.evaluate import joint_turn_speeds, random_latent_speeds
from corpus.fk import forward_kinematics
from corpus.grains import cut_grains, motion_features, prepare_take
from corpus.model import (DEFAULT_MODELS, GrainModel, ModelConfig, detect_animated_joints, grain_channels, load_model,
                          preset, save_model)
from corpus.torch_fk import TorchFK

DATA = Path(__file__).parent / "data" / "cmu_salsa"

TINY = ModelConfig(name="t", grain_length=8, hop=4, latent_dim=8, hidden=16, dense=16, train_hop=4,
                   batch_size=32, lr=2e-3, w_prior=0.01, mirror=False, dropout=0.0, input_noise=0.0)


@pytest.fixture(scope="module")
def take():
    torch.set_num_threads(1)
    m = prepare_take(read_bvh(DATA / "61_10_scaled.bvh", fps=60), 50)
    return m, motion_features(m)


@pytest.fixture(scope="module")
def fitted(take):
    m, f = take
    g = cut_grains(f, 8, 4)
    return GrainModel.from_training_grains(TINY, m.skeleton, g, seed=3), g


def test_torch_fk_matches_numpy_fk(take):
    m, _ = take
    sk = m.skeleton
    rot = m.rotations[:20].astype(np.float64)
    root = m.root_positions[:20].astype(np.float64)
    want, _ = forward_kinematics(sk.parents, rot, sk.offsets.astype(np.float64), root)
    got = TorchFK(sk.parents, sk.offsets)(torch.from_numpy(rot), torch.from_numpy(root))
    np.testing.assert_allclose(got.numpy(), want, atol=1e-12)


def test_animated_joints_detected_on_real_take(take):
    m, f = take
    joints = detect_animated_joints(f.rotations)
    names = [m.skeleton.names[j] for j in joints]
    assert "lShldr" in names and "rShin" in names
    assert "lIndex1" not in names  # finger joints never move in these takes
    assert len(joints) < m.skeleton.num_joints


def _angle_metric_pca(model: GrainModel, g) -> tuple[np.ndarray, np.ndarray]:
    """Animated-joint quaternions ``(N, L, Ja, 4)`` and root velocity of ``g`` rebuilt by PCA
    in the angle error's metric, written out with an SVD: normalized channels times the raw
    quaternion scale (the channel's std), root channels times the quaternion stds' RMS."""
    ji = model.config.joint_indices
    x = grain_channels(g, ji).astype(np.float64)
    mean, std = model.stats.mean.astype(np.float64), model.stats.std.astype(np.float64)
    w = std.copy()
    w[4 * len(ji):] = np.sqrt(np.mean(std[:4 * len(ji)] ** 2))
    y = (((x - mean) / std) * w).reshape(len(x), -1)
    mu = y.mean(axis=0)
    vt = np.linalg.svd(y - mu, full_matrices=False)[2][:model.config.latent_dim]
    raw = (((y - mu) @ vt.T @ vt + mu).reshape(x.shape) / w) * std + mean
    q = raw[..., :4 * len(ji)].reshape(len(x), x.shape[1], len(ji), 4)
    return q / np.linalg.norm(q, axis=-1, keepdims=True), raw[..., 4 * len(ji) + 1:4 * len(ji) + 4]


def test_fresh_model_is_pca(fitted):
    """A fresh model is its linear path: PCA in the angle error's metric (plain PCA of the
    quaternions, root channels at an average channel's weight), whitened."""
    model, g = fitted
    rec = model.decode(model.encode(g))
    q, vel = _angle_metric_pca(model, g)
    np.testing.assert_allclose(rec.rotations[:, :, model.config.joint_indices], q, atol=2e-4)
    np.testing.assert_allclose(rec.root_velocity, vel, atol=2e-3)
    z = model.encode(g)  # whitened PCA coefficients of the training grains
    np.testing.assert_allclose(z.mean(axis=0), 0, atol=1e-3)
    np.testing.assert_allclose(z.std(axis=0), 1, atol=0.01)


def test_decode_fills_all_joints_with_unit_quaternions(fitted):
    model, g = fitted
    z = np.random.default_rng(0).standard_normal((5, model.config.latent_dim)).astype(np.float32)
    out = model.decode(z)
    j = model.skeleton.num_joints
    assert out.rotations.shape == (5, 8, j, 4) and out.rotations.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out.rotations, axis=-1), 1, atol=1e-5)
    const = sorted(set(range(j)) - set(model.config.joint_indices))
    np.testing.assert_allclose(out.rotations[:, :, const], np.broadcast_to(
        model.stats.constant_rotations[const], out.rotations[:, :, const].shape), atol=1e-6)
    assert out.root_velocity.shape == (5, 8, 3) and np.all(out.starts == 0)
    assert model.decode(z[0]).rotations.shape == (1, 8, j, 4)
    with pytest.raises(CorpusError, match="latent vectors of size 8"):
        model.decode(np.zeros((2, 3)))


def test_bytes_round_trip_without_pickle(fitted, monkeypatch):
    model, g = fitted
    model.info = {"note": "x"}
    data = model.to_bytes()

    def no_pickle(*a, **k):
        raise AssertionError("pickle used")

    monkeypatch.setattr(pickle, "loads", no_pickle)
    monkeypatch.setattr(pickle, "load", no_pickle)
    monkeypatch.setattr(pickle, "Unpickler", no_pickle)
    back = GrainModel.from_bytes(data)
    assert back.config == model.config and back.info == {"note": "x"}
    assert back.skeleton.same_hierarchy(model.skeleton)
    np.testing.assert_array_equal(back.encode(g), model.encode(g))
    half = GrainModel.from_bytes(model.to_bytes(half=True))
    assert np.abs(half.encode(g) - model.encode(g)).max() < 0.05


@pytest.mark.parametrize("blob", [b"", b"garbage!", b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}xxxxxx",
                                  pickle.dumps({"a": 1})])
def test_from_bytes_refuses_non_models(blob):
    with pytest.raises(CorpusError):
        GrainModel.from_bytes(blob)


def test_from_bytes_refuses_foreign_safetensors():
    from safetensors.torch import save

    with pytest.raises(CorpusError, match="no gdance model metadata"):
        GrainModel.from_bytes(save({"a": torch.zeros(2)}))
    with pytest.raises(CorpusError, match="not a gdance model"):
        GrainModel.from_bytes(save({"a": torch.zeros(2)}, metadata={"format": "other"}))


def test_save_and_load_model_files(fitted, tmp_path):
    model, g = fitted
    path = tmp_path / "m.safetensors"
    save_model(model, path)
    assert [p.name for p in tmp_path.iterdir()] == ["m.safetensors"]  # no temporary left behind
    np.testing.assert_array_equal(load_model(path).encode(g), model.encode(g))
    with pytest.raises(CorpusError, match="not found"):
        load_model(tmp_path / "missing.safetensors")


def test_model_records_how_fast_its_training_grains_turn(take, fitted, tmp_path):
    """``stats.joint_speed_max``: per modelled joint, the fastest turn between two frames of the
    training grains (the numpy measure agrees); kept in the file; an older file without it
    loads with ``None``, decodes the same, and asking it for its own record is an error."""
    from safetensors.torch import load, save

    from corpus.evaluate import joint_turn_speeds, random_latent_speeds

    model, g = fitted
    joints = model.config.joint_indices
    lim = model.stats.joint_speed_max
    assert lim.shape == (len(joints),) and lim.dtype == np.float32
    np.testing.assert_allclose(lim, joint_turn_speeds(g.rotations[:, :, joints], g.fps).max(axis=(0, 1)), rtol=1e-4)
    assert lim.max() > 5.0  # a dancing take: some joint turns faster than 5 rad/s
    path = tmp_path / "m.safetensors"
    save_model(model, path)
    np.testing.assert_array_equal(load_model(path).stats.joint_speed_max, lim)
    # against its own record, or the same numbers passed by hand: the same ratios
    by_hand = np.zeros(model.config.num_joints)
    by_hand[joints] = lim
    assert random_latent_speeds(model, draws=64) == random_latent_speeds(model, by_hand, draws=64)
    # a file written before the field existed
    t = load(path.read_bytes())
    del t["stats.joint_speed_max"]
    old = GrainModel.from_bytes(save(t, metadata=model.metadata()))
    assert old.stats.joint_speed_max is None
    np.testing.assert_array_equal(old.decode(np.zeros((2, 8), np.float32)).rotations,
                                  model.decode(np.zeros((2, 8), np.float32)).rotations)
    with pytest.raises(ValueError, match="does not record"):
        random_latent_speeds(old, draws=4)


def test_create_without_stats_and_config_json():
    from corpus.motion import Skeleton

    sk = Skeleton(("a", "b"), [-1, 0], [[0, 0, 0], [0, 1, 0]], (("Xrotation",), ("Xrotation",)))
    m = GrainModel.create(preset("8").replace(hidden=8, dense=8), sk, seed=1)
    assert m.config.joint_indices == [0, 1]
    assert ModelConfig.from_dict(m.config.to_dict()) == m.config
    with pytest.raises(CorpusError, match="unknown model config"):
        ModelConfig.from_dict({"bogus": 1})


def test_random_latents_decode_to_plausible_motion(take, fitted):
    """N(0, I) latents give unit quaternions moving no faster than the corpus ever does.

    Uses the embedded default models when they exist (limit: the fastest each joint moves in
    any of the 12 takes), else the small fitted model (limit: its training take). Measured
    on these 1024 draws, the session-3 models' worst grain reaches 0.79 (scale 8) and 0.89
    (scale 64) of the limit, medians 0.39 / 0.49. Without the training's speed term the
    session-2 models exceeded it when trained past 4 epochs (scale 8: 1.16 after 5 epochs;
    scale 64: 1.03 after 13), and a hidden-256 scale-64 candidate exceeded it in 0.15 % of
    far-out draws, which is why this checks every grain rather than a percentile.
    """
    models = [load_model(p) for p in DEFAULT_MODELS.values() if p.exists()]
    if models:
        feats = [motion_features(prepare_take(read_bvh(p, fps=60), 50)) for p in sorted(DATA.glob("*.bvh"))]
        limit_all = np.max([joint_turn_speeds(f.rotations, f.fps).max(axis=0) for f in feats], axis=0)
    else:
        models = [fitted[0]]
        _, f = take
        limit_all = joint_turn_speeds(f.rotations, f.fps).max(axis=0)
    for model in models:
        z = np.random.default_rng(11).standard_normal((1024, model.config.latent_dim)).astype(np.float32)
        np.testing.assert_allclose(np.linalg.norm(model.decode(z).rotations, axis=-1), 1, atol=1e-5)
        r = random_latent_speeds(model, limit_all, draws=1024, seed=11)  # the same 1024 draws
        assert r["random_speed_ratio_max"] <= 1.0, (model.config.name, r)
        assert r["random_speed_ratio_median"] < 0.6, (model.config.name, r)



def test_quat_loss_angle_is_the_geodesic_angle(fitted):
    """A target turned by 10 degrees at every animated joint: "angle" gives 10 deg in radians,
    "sin_half" gives sin(5 deg)."""
    from corpus.torch_fk import qmul

    model, g = fitted
    x = model.grain_tensor(g)[:16]
    q, root = model.split_channels(model.denormalize(x))
    half = np.radians(10.0) / 2
    r = torch.tensor([np.cos(half), 0.0, np.sin(half), 0.0], dtype=torch.float32)
    y = model.normalize(torch.cat([qmul(q, r.expand_as(q)).flatten(-2), root], dim=-1))
    angle_model = GrainModel(model.config.replace(quat_loss="angle"), model.skeleton, model.stats,
                             model.autoencoder, model.discriminator)
    assert float(angle_model.loss_terms(y, x)["quat"]) == pytest.approx(np.radians(10.0), rel=1e-3)
    assert float(model.loss_terms(y, x)["quat"]) == pytest.approx(np.sin(half), rel=1e-3)
    bad = GrainModel(model.config.replace(quat_loss="nope"), model.skeleton, model.stats,
                     model.autoencoder, model.discriminator)
    with pytest.raises(CorpusError, match="unknown quat_loss"):
        bad.loss_terms(y, x)


def _model_with(model: GrainModel, **changes) -> GrainModel:
    """The same networks and statistics under a changed config (encode settings)."""
    return GrainModel(model.config.replace(**changes), model.skeleton, model.stats, model.autoencoder,
                      model.discriminator)


def _angle_error(model: GrainModel, g, z) -> float:
    from corpus.evaluate import angle_error_deg

    return angle_error_deg(g.rotations, model.decode(z).rotations, model.config.joint_indices)


def _position_error(model: GrainModel, g, z) -> float:
    from corpus.evaluate import reconstruction_metrics

    sk = model.skeleton
    return reconstruction_metrics(g, model.decode(z), sk.parents, sk.offsets, 1.0)["mpjpe_rel"]


def test_refinement_lowers_the_error_deterministically(take, fitted):
    """Refined encodings reconstruct a real take better than the encoder's; bytes are repeatable,
    a grain's latent does not depend on the other grains of the batch, the decoder is untouched."""
    model, _ = fitted
    _, f = take
    g = cut_grains(f, 8, 3)  # other grains than the fitted model was built from
    before = {k: v.clone() for k, v in model.autoencoder.state_dict().items()}
    z0 = model.encode(g)
    refined = _model_with(model, refine_steps=15)
    z = refined.encode(g)
    # A fresh model's encoder is already the angle-optimal linear projection: what the
    # objective (angle + positions + root) gains from it is in the positions.
    assert _position_error(model, g, z) < 0.95 * _position_error(model, g, z0)
    assert not np.array_equal(z, z0)
    np.testing.assert_array_equal(refined.encode(g), z)
    with torch.no_grad():  # callers' no_grad does not switch refinement off
        np.testing.assert_array_equal(refined.encode(g), z)
    ids = np.arange(5, len(g), 7)
    sub = refined.encode(cut_grains(f, 8, 3, g.starts[ids]), batch_size=16)
    np.testing.assert_allclose(sub, z[ids], atol=1e-5)
    np.testing.assert_array_equal(refined.encode(g, refine_steps=0), z0)
    for k, v in model.autoencoder.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert all(p.requires_grad for p in model.autoencoder.parameters())
    assert GrainModel.from_bytes(refined.to_bytes()).config.refine_steps == 15


def test_refined_encode_does_not_depend_on_threads(take, fitted, monkeypatch):
    """Chunks refined on 1 thread or spread over 3 give the same bytes; thread count restored."""
    import corpus.model.threads as threads_module  # where encode looks the worker count up

    model, _ = fitted
    _, f = take
    refined = _model_with(model, refine_steps=5)
    g = cut_grains(f, 8, 2)  # several chunks of 128 grains
    assert len(g) > 3 * 128
    threads = torch.get_num_threads()
    monkeypatch.setattr(threads_module, "decode_workers", lambda: 1)
    one = refined.encode(g)
    monkeypatch.setattr(threads_module, "decode_workers", lambda: 3)
    three = refined.encode(g)
    np.testing.assert_array_equal(one, three)
    assert torch.get_num_threads() == threads
    assert all(p.requires_grad for p in model.autoencoder.parameters())


def test_refinement_helps_the_default_model_on_a_real_take():
    """The shipped short-scale model on 150 grains of take 61_06: refinement with the model's
    settings (20 steps when it has none) lowers the angle error by more than 1.5 % (measured:
    3.0 % for the all-takes model of both dancers, which trained on it; on held-out takes
    refinement gains 7.8 %, docs/models.md)."""
    path = DEFAULT_MODELS["8"]  # committed: a missing file fails here, it is not skipped
    model = load_model(path)
    f = motion_features(prepare_take(read_bvh(DATA / "61_06_scaled.bvh", fps=60), 50))
    g = cut_grains(f, 8, 8, np.arange(0, 150 * 8, 8))
    steps = model.config.refine_steps or 20
    plain = _angle_error(model, g, model.encode(g, refine_steps=0))
    refined = _angle_error(model, g, model.encode(g, refine_steps=steps))
    assert refined < 0.985 * plain, (refined, plain)


def test_limb_parts_of_the_cmu_skeleton(take):
    from corpus.model import limb_parts

    m, f = take
    sk = m.skeleton
    joints = detect_animated_joints(f.rotations)
    parts = dict(zip((sk.names[j] for j in joints), limb_parts(sk, joints)))
    assert {parts[n] for n in ("hip", "abdomen", "chest", "neck", "head")} == {0}
    limbs = [{parts[s + n] for n in names} for s in "rl" for names in (("Shldr", "ForeArm", "Hand"), ("Thigh", "Shin", "Foot"))]
    assert all(len(ids) == 1 for ids in limbs)  # each chain is one part
    assert sorted(i for ids in limbs for i in ids) == [1, 2, 3, 4]  # four limbs, all different


def test_limb_parts_without_left_right_names_is_one_part():
    from corpus.model import limb_parts
    from corpus.motion import Skeleton

    sk = Skeleton(("a", "b", "c"), [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [0, 1, 0]],
                  (("Xrotation",), ("Xrotation",), ("Xrotation",)))
    assert limb_parts(sk, [0, 1, 2]) == [0, 0, 0]


@pytest.fixture(scope="module")
def fitted_parts(take):
    m, f = take
    g = cut_grains(f, 8, 4)
    return GrainModel.from_training_grains(TINY.replace(decoder="parts", part_hidden=8), m.skeleton, g, seed=3), g


def test_parts_decoder_starts_at_pca_and_corrects_each_part_from_its_own_channels(fitted_parts):
    model, g = fitted_parts
    assert len(set(model.config.parts)) == 5  # torso and four limbs
    q, _ = _angle_metric_pca(model, g)
    np.testing.assert_allclose(model.decode(model.encode(g)).rotations[:, :, model.config.joint_indices], q, atol=2e-4)
    dec = model.autoencoder.decoder
    with torch.no_grad():
        for p in dec.parameters():
            p.add_(0.05 * torch.randn_like(p))
    # A change in the left arm's channels of the linear path moves only the left arm's output.
    z = torch.randn(3, model.config.latent_dim)
    dec.eval()
    with torch.no_grad():
        base = dec(z)
        lin = dec.skip(z).view(3, 8, -1)
        names = [model.skeleton.names[j] for j in model.config.joint_indices]
        arm = names.index("lForeArm")
        bump = torch.zeros_like(lin)
        bump[..., 4 * arm:4 * arm + 4] = 1.0
        w, b = dec.skip.weight.clone(), dec.skip.bias.clone()
        dec.skip.bias.add_(bump[0].reshape(-1))
        moved = (dec(z) - base).abs().amax(dim=(0, 1))
        dec.skip.bias.copy_(b)
    part = model.config.parts[arm]
    ch_part = torch.as_tensor(np.repeat(np.asarray(model.config.parts) == part, 4).tolist() + [False] * 5)
    assert moved[~ch_part].max() < 1e-6  # other parts (and the root channels) untouched
    assert moved[ch_part].min() > 0      # the arm's own correction reacts
    assert torch.equal(w, dec.skip.weight)


def test_parts_model_round_trips_and_rejects_bad_configs(fitted_parts, tmp_path):
    model, g = fitted_parts
    path = tmp_path / "p.safetensors"
    save_model(model, path)
    back = load_model(path)
    assert back.config == model.config and back.config.decoder == "parts"
    np.testing.assert_array_equal(back.encode(g), model.encode(g))
    with pytest.raises(CorpusError, match="unknown model config decoder"):
        ModelConfig.from_dict(dict(model.config.to_dict(), decoder="conv"))
    with pytest.raises(CorpusError, match="needs pca_skip"):
        ModelConfig.from_dict(dict(model.config.to_dict(), pca_skip=False))
    with pytest.raises(CorpusError, match="part labels"):
        GrainModel.create(model.config.replace(parts=[0, 1]), model.skeleton, model.stats)


@pytest.mark.parametrize("bidirectional, layers", [(False, 0), (True, 0), (True, 1)])
def test_bidirectional_parts_correct_each_frame_from_the_whole_grain(take, bidirectional, layers):
    # One-way part LSTMs correct frame t from frames 0..t of the linear path only; two-way
    # ones (part_bidirectional) also see the frames after t.
    m, f = take
    g = cut_grains(f, 8, 4)
    cfg = TINY.replace(decoder="parts", part_hidden=8, part_bidirectional=bidirectional, part_layers=layers)
    model = GrainModel.from_training_grains(cfg, m.skeleton, g, seed=3)
    q, _ = _angle_metric_pca(model, g)
    np.testing.assert_allclose(model.decode(model.encode(g)).rotations[:, :, model.config.joint_indices], q, atol=2e-4)
    dec = model.autoencoder.decoder.eval()
    assert all(lstm.num_layers == (layers or cfg.layers) for lstm in dec.lstms)
    with torch.no_grad():
        for p in dec.parameters():
            p.add_(0.05 * torch.randn_like(p))
        z = torch.randn(3, model.config.latent_dim)
        base = dec(z)
        dec.skip.bias.view(8, -1)[-1].add_(1.0)  # change only the last frame of the linear path
        moved = (dec(z) - base).abs().amax(dim=(0, 2))  # (L,) per frame
    assert moved[-1] > 0
    if bidirectional:
        assert moved[:-1].min() > 1e-4
    else:
        assert moved[:-1].max() == 0


def _moved_by_bump(model, joint_name):
    """Per output channel, how far the decoder's output moves when one joint's channels of
    the linear path are bumped (decoder weights jittered so every correction is nonzero)."""
    dec = model.autoencoder.decoder.eval()
    torch.manual_seed(0)
    with torch.no_grad():
        for p in dec.parameters():
            p.add_(0.05 * torch.randn_like(p))
        z = torch.randn(3, model.config.latent_dim)
        base = dec(z)
        j = [model.skeleton.names[i] for i in model.config.joint_indices].index(joint_name)
        bump = torch.zeros(model.config.grain_length, model.config.channels)
        bump[:, 4 * j:4 * j + 4] = 1.0
        dec.skip.bias.add_(bump.reshape(-1))
        return (dec(z) - base).abs().amax(dim=(0, 1))


def test_torso_context_reaches_the_limbs_and_nothing_else_crosses_parts(take):
    # part_context: every limb's LSTM also reads the torso LSTM's output (through one shared
    # map); a limb still sees nothing of the other limbs.
    m, f = take
    g = cut_grains(f, 8, 4)
    cfg = TINY.replace(decoder="parts", part_hidden=8, part_bidirectional=True, part_layers=1, part_context=3)
    model = GrainModel.from_training_grains(cfg, m.skeleton, g, seed=3)
    q, _ = _angle_metric_pca(model, g)
    np.testing.assert_allclose(model.decode(model.encode(g)).rotations[:, :, model.config.joint_indices], q, atol=2e-4)
    dec = model.autoencoder.decoder
    assert dec.context.out_features == 3 and dec.context.in_features == 2 * 8  # the torso LSTM, both ways
    assert all(lstm.input_size == len(idx) + 3 for idx, lstm in zip(dec.part_channels[1:], dec.lstms[1:]))
    parts = np.repeat(np.asarray(model.config.parts), 4)
    parts = torch.as_tensor(np.concatenate([parts, np.zeros(5, np.int64)]))  # root channels: torso
    moved = _moved_by_bump(model, "chest")
    for b in range(5):
        assert moved[parts == b].min() > 0  # the torso moves itself and every limb
    names = [model.skeleton.names[i] for i in model.config.joint_indices]
    arm = model.config.parts[names.index("lForeArm")]
    moved = _moved_by_bump(GrainModel.from_training_grains(cfg, m.skeleton, g, seed=3), "lForeArm")
    assert moved[parts != arm].max() < 1e-6 and moved[parts == arm].min() > 0
    back = GrainModel.from_bytes(model.to_bytes())
    np.testing.assert_array_equal(back.decode(np.ones((2, 8), np.float32)).rotations,
                                  model.decode(np.ones((2, 8), np.float32)).rotations)
    # Without a torso (one part) there is no limb to give context to.
    one = GrainModel.from_training_grains(cfg.replace(parts=[0] * len(model.config.joint_indices)), m.skeleton, g, seed=3)
    assert one.autoencoder.decoder.context is None


def test_part_options_need_the_parts_decoder():
    with pytest.raises(CorpusError, match="part_context must be >= 0"):
        ModelConfig.from_dict(dict(TINY.to_dict(), decoder="parts", part_context=-1))
    for bad in ({"part_bidirectional": True}, {"part_layers": 1}, {"part_context": 4}):
        with pytest.raises(CorpusError, match="need decoder 'parts'"):
            ModelConfig.from_dict(dict(TINY.to_dict(), **bad))
    with pytest.raises(CorpusError, match="part_layers must be >= 0"):
        ModelConfig.from_dict(dict(TINY.to_dict(), decoder="parts", part_layers=-1))
