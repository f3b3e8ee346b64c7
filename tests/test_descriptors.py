"""Descriptors on cases with known answers, on the real CMU skeleton."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from corpus import quat, read_bvh
from corpus.catalog import DESCRIPTOR_NAMES
from corpus.descriptors import (
    DESCRIPTOR_UNITS,
    body_parts,
    descriptors_from_positions,
    grain_descriptors,
    limb_groups,
    mirror_indices,
    take_descriptors,
    take_floor,
)
from corpus.errors import CorpusError
from corpus.fk import figure_height
from corpus.motion import Skeleton
from corpus.grains import Grains, cut_grains, grain_starts, motion_features, prepare_take

DATA = Path(__file__).parent / "data" / "cmu_salsa"
FPS = 50.0
COL = {n: i for i, n in enumerate(DESCRIPTOR_NAMES)}


@pytest.fixture(scope="module")
def take():
    return prepare_take(read_bvh(DATA / "61_10_scaled.bvh", fps=60), FPS)


@pytest.fixture(scope="module")
def skeleton(take):
    return take.skeleton


@pytest.fixture(scope="module")
def parts(take):
    return body_parts(take.skeleton, take.animated_joints())


def make_grains(skeleton, length=8, rotations=None, height=0.9, velocity=(0.0, 0.0, 0.0), yaw_rate=0.0):
    """One grain: a fixed pose (default the rest pose) carried by constant root motion."""
    j = skeleton.num_joints
    rot = quat.identity((j,)) if rotations is None else rotations
    return Grains(
        rotations=np.broadcast_to(rot, (1, length, j, 4)).astype(np.float32).copy(),
        root_height=np.full((1, length), height, np.float32),
        root_velocity=np.broadcast_to(np.asarray(velocity, np.float32), (1, length, 3)).copy(),
        yaw_rate=np.full((1, length), yaw_rate, np.float32),
        starts=np.zeros(1, np.int64),
        fps=FPS,
    )


def test_units_cover_every_descriptor():
    assert tuple(DESCRIPTOR_UNITS) == DESCRIPTOR_NAMES


def test_still_pose_has_no_motion(skeleton, parts, take):
    d = grain_descriptors(make_grains(skeleton, rotations=take.rotations[100]), skeleton, parts, floor=0.1)[0]
    for name in ("speed_mean", "speed_peak", "accel_mean", "jerk_mean", "root_travel", "root_turn",
                 "energy_arms", "energy_legs", "energy_torso"):
        assert d[COL[name]] == pytest.approx(0.0, abs=1e-5), name
    h = figure_height(skeleton)
    assert d[COL["root_height"]] == pytest.approx((0.9 - 0.1) / h, rel=1e-5)
    assert d[COL["extent"]] > 0.3 and d[COL["contraction"]] > 0.05


def test_constant_velocity_translation_has_known_travel(skeleton, parts):
    v = np.array([0.6, 0.0, 0.8])  # 1 unit/s horizontally
    length = 10
    d = grain_descriptors(make_grains(skeleton, length, velocity=v), skeleton, parts)[0]
    h = figure_height(skeleton)
    assert d[COL["root_travel"]] == pytest.approx(1.0 * (length - 1) / FPS / h, rel=1e-5)
    # Every joint moves rigidly with the root: speed |v|, no acceleration, energy |v|^2.
    assert d[COL["speed_mean"]] == pytest.approx(1.0 / h, rel=1e-5)
    assert d[COL["speed_peak"]] == pytest.approx(1.0 / h, rel=1e-5)
    assert d[COL["accel_mean"]] == pytest.approx(0.0, abs=1e-3)
    for limb in ("energy_arms", "energy_legs", "energy_torso"):
        assert d[COL[limb]] == pytest.approx(1.0 / h**2, rel=1e-5)
    assert d[COL["root_turn"]] == pytest.approx(0.0, abs=1e-7)


def test_constant_acceleration_is_measured_and_has_no_jerk(skeleton, parts):
    a, length = 2.0, 12
    t = np.arange(length)
    # Root velocity at frame t is the step to t + 1: x(t) = a t^2 / (2 fps^2) exactly.
    vx = a * (2 * t + 1) / (2 * FPS**2) * FPS
    g = make_grains(skeleton, length)
    g.root_velocity[0, :, 0] = vx
    d = grain_descriptors(g, skeleton, parts)[0]
    h = figure_height(skeleton)
    assert d[COL["accel_mean"]] == pytest.approx(a / h, rel=1e-4)
    assert d[COL["jerk_mean"]] == pytest.approx(0.0, abs=1e-2)


def test_turning_in_place_has_known_turn(skeleton, parts):
    length, w = 8, 1.5  # rad/s
    d = grain_descriptors(make_grains(skeleton, length, yaw_rate=w), skeleton, parts)[0]
    assert d[COL["root_turn"]] == pytest.approx(w * (length - 1) / FPS, rel=1e-5)
    assert d[COL["root_travel"]] == pytest.approx(0.0, abs=1e-7)
    # Turning moves every joint off the vertical axis: speeds are positive.
    assert d[COL["speed_mean"]] > 0


def test_descriptors_ignore_place_and_facing(take, parts):
    """The same take turned by 2.1 rad and moved across the room describes the same."""
    yaw = quat.from_yaw(np.float64(2.1))
    rot = take.rotations.astype(np.float64)
    rot[:, 0] = quat.multiply(yaw, rot[:, 0])  # only the root turns; the others are local
    moved = take.copy(
        rotations=rot.astype(np.float32),
        root_positions=(quat.rotate(yaw, take.root_positions.astype(np.float64)) + [3.0, 0.0, -2.0]).astype(np.float32),
    )
    starts = grain_starts(take.num_frames, 16, 8)
    a = take_descriptors(take, starts, 16, parts)
    b = take_descriptors(moved, starts, 16, parts)
    # float32 positions: differences stay at rounding level (jerk amplifies it most).
    assert np.all(np.abs(a - b).max(axis=0) / np.abs(a).mean(axis=0) < 1e-3)


def mirror_quat(q):
    """Reflection of a rotation in the x = 0 plane: (w, x, y, z) -> (w, x, -y, -z)."""
    return q * np.array([1, 1, -1, -1], q.dtype)


def symmetric_pose(skeleton, real):
    """A pose whose left side is the mirror image of its right side (centre joints pitch only)."""
    m = mirror_indices(skeleton.names)
    pose = real.astype(np.float64).copy()
    for j in range(skeleton.num_joints):
        if m[j] == j:
            axis, ang = quat.to_axis_angle(pose[j])
            pose[j] = quat.from_axis_angle(np.array([1.0, 0, 0]), ang * np.sign(axis[0] or 1.0))
        elif skeleton.names[j].startswith("l"):
            pose[j] = mirror_quat(real[m[j]].astype(np.float64))
    return pose


def test_mirrored_pose_has_zero_symmetry(skeleton, take):
    # The CMU head sits 1.9 mm off the mid-plane; centre it to get an exactly symmetric body.
    offsets = skeleton.offsets.copy()
    offsets[skeleton.index("head"), 0] = 0.0
    sym_skel = Skeleton(skeleton.names, skeleton.parents, offsets, skeleton.channels, skeleton.end_sites)
    parts = body_parts(sym_skel, take.animated_joints())
    real = take.rotations[300]
    pose = symmetric_pose(sym_skel, real)
    sym = grain_descriptors(make_grains(sym_skel, rotations=pose), sym_skel, parts)[0][COL["symmetry"]]
    assert sym == pytest.approx(0.0, abs=1e-6)
    asym = grain_descriptors(make_grains(sym_skel, rotations=real), sym_skel, parts)[0][COL["symmetry"]]
    assert asym > 0.02


def test_real_skeleton_symmetry_is_its_own_small_asymmetry(skeleton, parts, take):
    """On the real CMU skeleton a mirrored pose measures only the head's 1.9 mm offset."""
    pose = symmetric_pose(skeleton, take.rotations[300])
    sym = grain_descriptors(make_grains(skeleton, rotations=pose), skeleton, parts)[0][COL["symmetry"]]
    head_x = abs(skeleton.offsets[skeleton.index("head"), 0])
    # The head and its mirror image are 2|x| apart; one joint of the 17 body joints.
    assert sym == pytest.approx(2 * head_x / len(parts.joints) / figure_height(skeleton), rel=1e-3)


def test_take_and_grain_paths_agree(take, parts):
    feats = motion_features(take)
    for length, hop in ((8, 3), (32, 16)):
        starts = grain_starts(take.num_frames, length, hop)
        a = take_descriptors(take, starts, length, parts)
        b = grain_descriptors(cut_grains(feats, length, hop), take.skeleton, parts, floor=take_floor(take))
        scale = np.abs(a).mean(axis=0) + 1e-6
        assert np.all(np.abs(a - b).max(axis=0) / scale < 1e-3)
        assert np.all(np.isfinite(a)) and a.shape == (len(starts), len(DESCRIPTOR_NAMES))


def test_real_take_values_are_plausible(take, parts):
    d = take_descriptors(take, grain_starts(take.num_frames, 8, 4), 8, parts)
    mean = dict(zip(DESCRIPTOR_NAMES, d.mean(axis=0)))
    # A salsa dancer: the root is about half a body height above the floor, joints move at
    # a fraction of a body height per second, peaks above means.
    assert 0.4 < mean["root_height"] < 0.7
    assert 0.05 < mean["speed_mean"] < 2.0
    assert np.all(d[:, COL["speed_peak"]] >= d[:, COL["speed_mean"]])
    assert np.all(d[:, COL["symmetry"]] >= 0)


def test_floor_is_the_lowest_point(take):
    floor = take_floor(take)
    assert floor < take.root_positions[:, 1].min()
    assert floor > -0.1  # the CMU takes stand on y = 0, toes slightly below


def test_limb_groups_on_cmu_names(skeleton):
    g = limb_groups(skeleton.names)
    names = {k: {skeleton.names[i] for i in v} for k, v in g.items()}
    assert {"lShldr", "lForeArm", "lHand", "rShldr", "rForeArm", "rHand"} <= names["arms"]
    assert {"lThigh", "lShin", "lFoot", "rThigh", "rShin", "rFoot"} <= names["legs"]
    assert {"hip", "abdomen", "chest", "neck", "head"} <= names["torso"]
    assert not names["arms"] & names["legs"]


def test_limb_groups_fail_clearly_without_matching_names():
    with pytest.raises(CorpusError, match="arms and legs"):
        limb_groups(["root", "spine", "knob", "widget"])


def test_mirror_pairs_by_name():
    names = ["hip", "lShldr", "rShldr", "leftEye", "rightEye", "ShoulderLeft", "ShoulderRight",
             "LeftArm", "RightArm", "hand.L", "hand.R", "lonely", "lCollar"]
    m = mirror_indices(names)
    pairs = {names[i]: names[j] for i, j in enumerate(m)}
    assert pairs["lShldr"] == "rShldr" and pairs["rShldr"] == "lShldr"
    assert pairs["leftEye"] == "rightEye" and pairs["ShoulderLeft"] == "ShoulderRight"
    assert pairs["LeftArm"] == "RightArm" and pairs["hand.L"] == "hand.R"
    assert pairs["hip"] == "hip" and pairs["lonely"] == "lonely" and pairs["lCollar"] == "lCollar"
    assert np.array_equal(m[m], np.arange(len(names)))


def test_too_short_grains_are_refused(skeleton, parts):
    pos = np.zeros((1, 3, len(parts.joints), 3))
    with pytest.raises(ValueError, match="at least 4 frames"):
        descriptors_from_positions(pos, np.zeros((1, 3)), FPS, parts)
