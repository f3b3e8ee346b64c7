"""Forward kinematics against hand-computed poses and an independent matrix implementation."""

from __future__ import annotations

import numpy as np
import pytest

from corpus import figure_height, fk_motion, forward_kinematics, parse_bvh, quat
from corpus.fk import end_site_positions, global_rotations

CHAIN = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT upper
  {
    OFFSET 0 0 1
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT lower
    {
      OFFSET 0 2 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 3 0 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.1
1 2 3 0 0 90 0 0 0 0 0 0
1 2 3 0 0 90 90 0 0 0 0 -90
"""


def test_chain_by_hand():
    m = parse_bvh(CHAIN)
    pos, g = forward_kinematics(m.skeleton.parents, m.rotations, m.skeleton.offsets, m.root_positions)
    # frame 0: root turned 90 degrees about Y maps +Z to +X; upper and lower unrotated
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [2, 2, 3], [2, 4, 3]], atol=1e-6)
    # frame 1: upper also turned 90 degrees about Z (Rz maps +Y to -X), then Ry: -X -> +Z
    np.testing.assert_allclose(pos[1], [[1, 2, 3], [2, 2, 3], [2, 2, 5]], atol=1e-6)
    # the end site of "lower": frame 1 adds Ry(-90) on lower: +X -> +Z -> Rz: +Z -> Ry: +X
    ends = end_site_positions(m.skeleton, pos, g)
    np.testing.assert_allclose(ends[0, 0], [2, 4, 0], atol=1e-6)  # Ry(90) maps +X to -Z
    np.testing.assert_allclose(ends[1, 0], [5, 2, 5], atol=1e-6)
    np.testing.assert_allclose(g, global_rotations(m.skeleton.parents, m.rotations), atol=1e-7)


def _matrix_fk(parents, rotations, translations):
    """World joint positions from 4x4 homogeneous matrices, one joint at a time."""
    f, j = rotations.shape[:2]
    world = np.zeros((f, j, 4, 4))
    local = np.zeros((f, j, 4, 4))
    local[..., :3, :3] = quat.to_matrix(rotations.astype(np.float64))
    local[..., :3, 3] = translations
    local[..., 3, 3] = 1
    for k in range(j):
        world[:, k] = local[:, k] if parents[k] < 0 else world[:, parents[k]] @ local[:, k]
    return world[..., :3, 3]


def test_fk_matches_homogeneous_matrices_on_real_data(salsa_take):
    m = salsa_take.slice(0, 400)
    h = figure_height(m.skeleton)
    expect = _matrix_fk(m.skeleton.parents, m.rotations, m.local_translations())
    err = np.abs(fk_motion(m) - expect).max()
    assert err < 1e-6 * h * 10, f"FK differs from the matrix product by {err / h:.2e} of height"
    assert fk_motion(m).dtype == np.float32


def test_fk_broadcasts_and_keeps_float64(salsa_take):
    sk = salsa_take.skeleton
    rot = salsa_take.rotations[:6].astype(np.float64).reshape(2, 3, sk.num_joints, 4)
    root = salsa_take.root_positions[:6].astype(np.float64).reshape(2, 3, 3)
    pos, g = forward_kinematics(sk.parents, rot, sk.offsets.astype(np.float64), root)
    assert pos.shape == (2, 3, sk.num_joints, 3) and pos.dtype == np.float64
    flat = fk_motion(salsa_take.slice(0, 6)).reshape(2, 3, sk.num_joints, 3)
    np.testing.assert_allclose(pos, flat, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(g, axis=-1), 1, atol=1e-6)  # float32-stored input
    # the root row of translations is ignored when root positions are given
    t = np.broadcast_to(sk.offsets, rot.shape[:-1] + (3,)).copy()
    t[..., 0, :] = 99
    np.testing.assert_allclose(forward_kinematics(sk.parents, rot, t, root)[0], pos, atol=1e-12)


def test_bone_lengths_are_preserved_over_the_take(salsa_take):
    pos = fk_motion(salsa_take).astype(np.float64)
    sk = salsa_take.skeleton
    child = np.arange(1, sk.num_joints)
    lengths = np.linalg.norm(pos[:, child] - pos[:, sk.parents[child]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(sk.offsets[child], axis=-1), lengths.shape),
                               atol=1e-6)


def test_figure_height():
    m = parse_bvh(CHAIN)
    assert figure_height(m.skeleton) == pytest.approx(2.0)  # root y=0 to lower y=2; the end site adds x only
    assert figure_height(m.skeleton, up_axis=2) == pytest.approx(1.0)


def test_salsa_height_and_feet_on_the_floor(salsa_take):
    sk = salsa_take.skeleton
    h = figure_height(sk)
    assert h == pytest.approx(1.1929, abs=1e-3)
    # in the rest pose the hip is a bit more than half the height above the lowest point
    pos, g = forward_kinematics(sk.parents, quat.identity((sk.num_joints,), np.float64), sk.offsets.astype(np.float64))
    lowest = min(pos[:, 1].min(), end_site_positions(sk, pos, g)[:, 1].min())
    assert 0.45 < -lowest / h < 0.6
