"""Blender's own BVH importer opens a two-dancer file with both dancers, every frame, our poses.

Runs headless Blender on tests/blender_scripts/dump_bvh_positions.py through
``test_blender.run_blender`` (the motion-core QA tests: Blender's importer used as a user
would, every bone's world head and tail position dumped per frame). tests/conftest.py skips
it when ``blender`` is not on PATH, unless ``GDANCE_REQUIRE_BLENDER=1`` (CI), where a missing
Blender is a failure. About 3 s.
"""

from pathlib import Path

import numpy as np
import pytest

from corpus import quat, read_bvh
from corpus.fk import figure_height, fk_motion
from engine.rendering.output import combine_dancers, write_dancers_bvh, write_split_bvh
from test_blender import SCRIPT, run_blender  # the motion-core QA runner of the dump script

pytestmark = pytest.mark.blender

HERE = Path(__file__).parent
DATA = HERE / "data" / "cmu_salsa"
FRAMES = 120


def _place(m, x, z, yaw):
    turn = quat.from_yaw(np.array(yaw))
    rot = m.rotations.astype(np.float64).copy()
    rot[:, 0] = quat.multiply(turn, rot[:, 0])
    pos = quat.rotate(turn, m.root_positions.astype(np.float64)) + [x, 0.0, z]
    return m.copy(root_positions=pos, rotations=rot)


def test_blender_imports_both_dancers_with_our_poses(blender_exe, tmp_path):
    assert SCRIPT.exists(), f"{SCRIPT} (the motion-core Blender dump script) is missing"
    lead = read_bvh(DATA / "61_01_scaled.bvh", fps=60).slice(300, 300 + FRAMES)
    follow = _place(read_bvh(DATA / "61_09_scaled.bvh", fps=60).slice(500, 500 + FRAMES), 3.0, 0.4, 2.5)
    dancers = {"lead": lead, "follow": follow}
    combined = tmp_path / "duet.bvh"
    write_dancers_bvh(combined, dancers)
    split = write_split_bvh(combined, dancers)
    views = run_blender(blender_exe, [combined, *split], tmp_path / "blender")
    conv = views[0].axis_conversion[:3, :3]

    # One armature with every joint of both dancers, names (and their ':') as written.
    info, heads = views[0].meta, views[0].heads
    ours = combine_dancers(dancers)
    names = ours.skeleton.names
    assert sorted(info["bones"]) == sorted(names)
    assert {n.split(":")[0] for n in info["bones"] if ":" in n} == {"lead", "follow"}
    # Exactly FRAMES frames at the file's rate.
    assert info["frame_start"] == 1 and info["frame_end"] == FRAMES and info["keyframe_counts"] == [FRAMES]
    assert info["scene_fps"] == 60 and abs(info["scene_fps_base"] - 1) < 1e-6
    # World positions of every bone of both dancers match our forward kinematics (Y up -> Z up).
    expected = fk_motion(ours).astype(np.float64) @ conv.T
    order = [names.index(b) for b in info["bones"]]
    height = figure_height(lead.skeleton)
    err = np.abs(heads - expected[:, order]).max() / height
    assert err < 1e-4, f"Blender differs from our FK by {err:.2e} of the figure height"
    # The follow was moved and turned away from where its take stood: placement is covered too.
    raw = read_bvh(DATA / "61_09_scaled.bvh", fps=60).slice(500, 500 + FRAMES).root_positions @ conv.T
    assert np.linalg.norm(heads[:, info["bones"].index("follow:hip")] - raw, axis=1).min() > 1.0

    # The split files: one dancer each, its own unprefixed skeleton, same world poses.
    for view, m in zip(views[1:], dancers.values()):
        sinfo, sheads = view.meta, view.heads
        assert sorted(sinfo["bones"]) == sorted(m.skeleton.names)
        assert sinfo["keyframe_counts"] == [FRAMES]
        expected = fk_motion(m).astype(np.float64) @ conv.T
        order = [m.skeleton.names.index(b) for b in sinfo["bones"]]
        assert np.abs(sheads - expected[:, order]).max() / height < 1e-4
