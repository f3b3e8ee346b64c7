"""Foreign BVH layouts in, end to end: tests/data/foreign/bandai_style.bvh (a CMU take written in
the Bandai-Namco layout: 6 channels on every joint, centimetres, 30 fps, a static joint_Root,
a rest pose lying along +X; tests/data/foreign/README.md says how it was made).

* what ``corpus.layout`` reads (rotation-only joints within 1e-3 x bone length, the moving
  hips, the rest pose's up direction) and that its rewrites keep every frame's joint positions;
* that ``corpus build`` and ``train`` accept and refuse the same files with the same words;
* body parts and mirror pairs for the common naming schemes;
* the quick linear model: latents of about unit variance, same bytes for the same input,
  decodes through the renderer's batching;
* the whole path through the command line: inspect -> convert -> corpus build (quick models,
  chosen on its own because the default models know another skeleton) -> render -> Blender.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from corpus import figure_height, quat, read_bvh
from corpus.descriptors import body_parts, mirror_indices
from corpus.errors import CorpusError
from corpus.fk import fk_motion
from corpus.layout import (STATIC_TRANSLATION_RTOL, bone_tolerances, corpus_motion, drop_translations,
                           frames_height, layout_notes, moving_translation_joints, reroot, rest_up_direction,
                           rotate_rest, static_translation_joints)
from corpus.model.networks import limb_parts

ROOT = Path(__file__).resolve().parents[1]
FOREIGN = ROOT / "tests" / "data" / "foreign" / "bandai_style.bvh"
SALSA = ROOT / "tests" / "data" / "cmu_salsa"


@pytest.fixture(scope="module")
def bandai():
    return read_bvh(FOREIGN)


def _world(m):
    return fk_motion(m).astype(np.float64)


def test_the_shipped_file_has_the_layout_it_claims(bandai):
    sk = bandai.skeleton
    assert sk.num_joints == 22 and all(len(c) == 6 for c in sk.channels)
    assert sk.names[:2] == ("joint_Root", "Hips") and abs(bandai.fps - 30) < 1e-6
    assert FOREIGN.stat().st_size < 300_000
    # The noise on the position channels is there (not an exact copy of the offsets) and tiny.
    dev = np.abs(bandai.translations[:, 2:] - sk.offsets[2:]).max()
    assert 1e-6 < dev < 1e-4
    # Lying along +X at rest: the rest pose is 10 cm "tall", the dancing figure over a metre.
    assert figure_height(sk) < 80 and frames_height(bandai) > 100


def test_position_channels_that_repeat_the_offset_are_rotation_only(bandai):
    sk = bandai.skeleton
    static = [sk.names[j] for j in static_translation_joints(bandai)]
    assert len(static) == 20 and "Hips" not in static and "joint_Root" not in static
    assert [sk.names[j] for j in moving_translation_joints(bandai)] == ["Hips"]
    # The tolerance is relative to the bone: half of it is static, twice of it moves.
    j = sk.index("LowerArm_L")
    tol = bone_tolerances(sk)[j]
    assert tol == pytest.approx(STATIC_TRANSLATION_RTOL * np.linalg.norm(sk.offsets[j]), rel=1e-6)
    for factor, static_expected in ((0.5, True), (2.0, False)):
        t = bandai.translations.copy()
        t[:, j] = sk.offsets[j]
        t[len(t) // 2, j, 0] += factor * tol
        m = bandai.copy(translations=t)
        assert (j in static_translation_joints(m)) is static_expected


def test_build_and_train_refuse_the_moving_hips_with_the_same_words(bandai, tmp_path):
    from corpus.store import build_corpus
    from corpus.train import load_takes

    with pytest.raises(CorpusError) as built:
        build_corpus([FOREIGN], tmp_path / "x.h5", [], quick=True)
    with pytest.raises(CorpusError) as trained:
        load_takes([FOREIGN], 50.0)
    assert str(built.value) == str(trained.value)
    assert "'Hips'" in str(built.value) and "--root Hips" in str(built.value)
    assert not (tmp_path / "x.h5").exists()


def test_reroot_and_upright_rest_keep_every_frames_joint_positions(bandai):
    world = _world(bandai)
    rooted = reroot(bandai, "Hips")
    assert rooted.skeleton.names[0] == "Hips" and rooted.skeleton.num_joints == 21
    assert rooted.skeleton.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    height = frames_height(bandai)
    assert np.abs(_world(rooted) - world[:, 1:]).max() < 1e-5 * height
    flat = drop_translations(rooted)
    assert flat.translations is None and not any(flat.skeleton.has_position_channels(j) for j in range(1, 21))
    # Only ~1e-5 cm of noise is discarded.
    assert np.abs(_world(flat) - world[:, 1:]).max() < 1e-3
    np.testing.assert_array_equal(rest_up_direction(flat), [1.0, 0.0, 0.0])  # the rest pose's +X points up
    upright, notes = corpus_motion(rooted)
    assert len(notes) == 2 and "rotation-only" in notes[0] and "turned upright" in notes[1]
    assert np.abs(_world(upright) - world[:, 1:]).max() < 1e-3
    np.testing.assert_array_equal(rest_up_direction(upright), [0.0, 1.0, 0.0])
    # The figure height is now that of an upright figure: the CMU rest pose in cm (119 with the
    # eyes and fingers the file leaves out; 113 without), not the 10 cm the file's rest pose has.
    assert figure_height(upright.skeleton) == pytest.approx(113.0, abs=0.5)


def test_rotate_rest_is_exact_for_any_rotation():
    m = read_bvh(SALSA / "61_02_scaled.bvh", fps=60).slice(100, 160)
    r = quat.normalize(np.array([0.3, -0.5, 0.7, 0.1]))
    turned = rotate_rest(m, r)
    assert not np.allclose(turned.skeleton.offsets, m.skeleton.offsets)
    assert np.abs(_world(turned) - _world(m)).max() < 1e-5 * figure_height(m.skeleton)


@pytest.mark.parametrize("take", sorted(p.name for p in SALSA.glob("*.bvh")))
def test_the_cmu_takes_pass_unchanged(take):
    # What the default corpus and every golden render are made of is left exactly as read.
    m = read_bvh(SALSA / take, fps=60)
    out, notes = corpus_motion(m)
    assert out is m and notes == []
    info = layout_notes(m)
    assert info["up_axis"] == "Y" and info["rest_up"] == "+Y" and info["notes"] == []


# --- naming schemes -------------------------------------------------------------------------
def _chain_skeleton(names: list[str], parents: list[int]):
    from corpus.motion import Skeleton

    offsets = np.tile([0.0, 0.1, 0.0], (len(names), 1))
    return Skeleton(tuple(names), np.array(parents), offsets, (("Zrotation", "Xrotation", "Yrotation"),) * len(names))


def _limbs(side_l: list[str], side_r: list[str], torso: list[str]):
    """A skeleton: the torso chain, then an arm and a leg per side (2 + 2 joints each)."""
    names = list(torso)
    parents = [-1] + list(range(len(torso) - 1))
    top, base = len(torso) - 1, 0
    for side in (side_l, side_r):
        arm, leg = side[:2], side[2:]
        names += arm + leg
        n = len(names)
        parents += [top, n - 4, base, n - 2]
    return names, parents


SCHEMES = {
    "cmu salsa": (["lShldr", "lForeArm", "lThigh", "lShin"], ["rShldr", "rForeArm", "rThigh", "rShin"],
                  ["hip", "abdomen", "chest"]),
    "cmu full": (["LeftArm", "LeftForeArm", "LHipJoint", "LeftUpLeg"], ["RightArm", "RightForeArm", "RHipJoint",
                                                                      "RightUpLeg"], ["Hips", "LowerBack", "Spine"]),
    "mixamo": (["mixamorig:LeftArm", "mixamorig:LeftForeArm", "mixamorig:LeftUpLeg", "mixamorig:LeftLeg"],
               ["mixamorig:RightArm", "mixamorig:RightForeArm", "mixamorig:RightUpLeg", "mixamorig:RightLeg"],
               ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Neck"]),
    "bandai": (["UpperArm_L", "LowerArm_L", "UpperLeg_L", "LowerLeg_L"], ["UpperArm_R", "LowerArm_R", "UpperLeg_R",
                                                                        "LowerLeg_R"], ["Hips", "Spine", "Chest"]),
    "unreal": (["upperarm_l", "lowerarm_l", "thigh_l", "calf_l"], ["upperarm_r", "lowerarm_r", "thigh_r", "calf_r"],
               ["pelvis", "spine_01", "neck_01"]),
    "blender": (["upper_arm.L", "forearm.L", "thigh.L", "shin.L"], ["upper_arm.R", "forearm.R", "thigh.R", "shin.R"],
                ["hips", "spine", "chest"]),
}


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_body_parts_and_mirror_pairs_for_common_naming_schemes(scheme):
    left, right, torso = SCHEMES[scheme]
    names, parents = _limbs(left, right, torso)
    mirror = mirror_indices(names)
    for a, b in zip(left, right):
        assert names[mirror[names.index(a)]] == b and names[mirror[names.index(b)]] == a
    for t in torso:
        assert mirror[names.index(t)] == names.index(t)
    sk = _chain_skeleton(names, parents)
    parts = limb_parts(sk, list(range(len(names))))
    assert len(set(parts)) == 5 and all(parts[names.index(t)] == 0 for t in torso)  # torso + 2 arms + 2 legs
    bp = body_parts(sk)
    got = {g: sorted(names[bp.joints[i]] for i in getattr(bp, g)) for g in ("arms", "legs")}
    assert got["arms"] == sorted(left[:2] + right[:2]) and got["legs"] == sorted(left[2:] + right[2:])


def test_the_foreign_file_has_its_parts_and_pairs(bandai):
    sk = reroot(bandai, "Hips").skeleton
    m = mirror_indices(sk.names)
    assert sk.names[m[sk.index("Hand_L")]] == "Hand_R" and sk.names[m[sk.index("Foot_R")]] == "Foot_L"
    assert len(set(limb_parts(sk, list(range(sk.num_joints))))) == 5


# --- the quick linear model ------------------------------------------------------------------
@pytest.fixture(scope="module")
def quick_models():
    from corpus.grains import motion_features, prepare_take
    from corpus.store import quick_sources

    m = prepare_take(read_bvh(SALSA / "61_03_scaled.bvh", fps=60), 50.0)
    feats = motion_features(m)
    return m, feats, quick_sources([feats], m.skeleton, 50.0)


def test_quick_models_encode_to_unit_variance_and_reconstruct(quick_models):
    from corpus.evaluate import angle_error_deg
    from corpus.grains import cut_grains

    m, feats, sources = quick_models
    assert [s.name for s in sources] == ["8", "64"]
    for s in sources:
        model = s.model
        assert model.config.kind == "pca" and repr(model).startswith(f"GrainModel(name='{s.name}', kind='pca'")
        g = cut_grains(feats, model.config.grain_length, model.config.hop)
        z = model.encode(g)
        std = z.std(axis=0)
        assert z.shape[1] == model.config.latent_dim and np.all((std > 0.7) & (std < 1.3)), std
        err = angle_error_deg(model.decode(z).rotations, g.rotations)
        assert err < (4.0 if s.name == "8" else 12.0), err


def test_quick_models_are_first_class_model_files(quick_models, tmp_path):
    from corpus.model import GrainModel, load_model, read_safetensors_metadata, save_model
    from engine.rendering.decode import decode_latents

    _, feats, sources = quick_models
    model = sources[1].model
    blob = model.to_bytes()
    assert blob == model.to_bytes()  # same model, same bytes
    assert read_safetensors_metadata(blob)["kind"] == "pca"
    save_model(model, tmp_path / "q.safetensors")
    back = load_model(tmp_path / "q.safetensors")
    assert back.config.kind == "pca" and back.to_bytes() == blob
    z = np.random.default_rng(0).standard_normal((5, model.config.latent_dim)).astype(np.float32)
    a, b = decode_latents(model, z), decode_latents(back, z)
    np.testing.assert_array_equal(a.rotations, b.rotations)
    # A latent decodes to the same bits alone as among many (the renderer's batching contract).
    many = np.concatenate([z, np.random.default_rng(1).standard_normal((40, z.shape[1])).astype(np.float32)])
    np.testing.assert_array_equal(decode_latents(model, many).rotations[:5], a.rotations)
    with pytest.raises(CorpusError, match="kind"):
        tampered = blob.replace(b'"kind":"pca"', b'"kind":"xyz"')
        GrainModel.from_bytes(tampered)


# --- the whole path, through the command line --------------------------------------------
def _run(cmd):
    # This checkout's packages first, whichever one the console script was installed from.
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    return p


@pytest.mark.blender
def test_foreign_file_to_blender_through_the_command_line(gdance_cmd, blender_exe, tmp_path):
    from engine.rendering.output import read_dancers_bvh
    from test_blender import run_blender

    info = json.loads(_run(gdance_cmd + ["inspect", str(FOREIGN), "--json"]).stdout)
    assert info["layout_moving_translation_joints"] == ["Hips"] and len(info["layout_static_translation_joints"]) == 20
    text = _run(gdance_cmd + ["inspect", str(FOREIGN)]).stdout
    assert "--root Hips" in text and "rotation-only" in text

    rooted = tmp_path / "mine.bvh"
    _run(gdance_cmd + ["convert", str(FOREIGN), str(rooted), "--root", "Hips", "--rotation-only"])
    corpus = tmp_path / "mine.h5"
    built = _run(gdance_cmd + ["corpus", "build", str(rooted), "-o", str(corpus)])
    assert "fitting quick linear models" in built.stderr and "turned upright" in built.stderr
    assert "scale 8:" in built.stdout and "scale 64:" in built.stdout

    score = tmp_path / "mine.gds"
    score.write_text('corpus "mine.h5"\nfps 50\nduration 4s\nseed 3\n\n'
                     'dancer me at (0, 0, 0) {\n  resolve decode\n'
                     '  voice v { scale 8 walk from take "mine" @ 1s step 0.3 limit 2 smooth position density 10/s }\n'
                     '  voice w { scale 64 follow take "mine" 0.5s..4s loop density 3/s }\n}\n')
    out = tmp_path / "out.bvh"
    _run(gdance_cmd + ["render", str(score), "-o", str(out)])
    dancer = next(iter(read_dancers_bvh(out).values()))
    height = figure_height(dancer.skeleton)
    assert height == pytest.approx(113.0, abs=0.5)  # the upright rest pose, in centimetres

    view = run_blender(blender_exe, [out], tmp_path / "blender")[0]
    assert view.meta["frame_end"] == 200 and view.meta["scene_fps"] == 50
    ours = read_bvh(out)
    expected = fk_motion(ours).astype(np.float64) @ view.axis_conversion[:3, :3].T
    order = [ours.skeleton.names.index(b) for b in view.meta["bones"]]
    err = np.abs(view.heads - expected[:, order]).max() / height
    assert err < 1e-4, f"Blender differs from our FK by {err:.2e} of the figure height"
    # It dances: the hands move, at speeds a person reaches (under 10 heights/s).
    speed = np.linalg.norm(np.diff(view.heads, axis=0), axis=-1) * 50 / height
    assert 0.05 < np.median(speed.max(axis=0)) and speed.max() < 10


def test_train_pca_preset_and_corpus_add_agree_on_the_foreign_skeleton(gdance_cmd, tmp_path):
    from corpus.model import load_model
    from corpus.store import read_catalog

    rooted = tmp_path / "mine.bvh"
    _run(gdance_cmd + ["convert", str(FOREIGN), str(rooted), "--root", "Hips", "--rotation-only"])
    trained = _run(gdance_cmd + ["train", str(rooted), "--preset", "pca8", "-o", str(tmp_path / "m8.safetensors")])
    assert "turned upright" in trained.stderr  # train reads the take as a build does
    model = load_model(tmp_path / "m8.safetensors")
    assert model.config.kind == "pca" and model.info["best_val_angle_error_deg"] < 10
    corpus = tmp_path / "mine.h5"
    _run(gdance_cmd + ["corpus", "build", str(rooted), "-o", str(corpus), "--model", str(tmp_path / "m8.safetensors")])
    # Another take of the same skeleton (frames 20.. of it) gets the same upright rest pose.
    second = tmp_path / "mine_b.bvh"
    _run(gdance_cmd + ["convert", str(rooted), str(second), "--trim-start", "20"])
    _run(gdance_cmd + ["corpus", "add", str(corpus), str(second)])
    assert sorted(read_catalog(corpus).takes) == ["mine", "mine_b"]
