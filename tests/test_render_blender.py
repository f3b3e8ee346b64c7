"""The README's main command, checked the way a user would: `gdance render scores/duet.gds -o
out.bvh`, then Blender's own importer opens out.bvh with both dancers and duration x fps frames,
and the seam check is repeated on the world positions Blender computes."""

import subprocess
from pathlib import Path

import numpy as np
import pytest

from corpus.fk import figure_height
from engine.rendering.output import read_dancers_bvh
from test_blender import run_blender
from test_render import _bone_speed_p999_of_takes

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[1]


def test_blender_opens_the_rendered_duet(blender_exe, gdance_cmd, tmp_path):
    out = tmp_path / "out.bvh"
    p = subprocess.run(gdance_cmd + ["render", "scores/duet.gds", "-o", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    view = run_blender(blender_exe, [out], tmp_path / "blender")[0]
    info = view.meta
    dancers = {b.split(":")[0] for b in info["bones"] if ":" in b}
    assert dancers == {"lead", "follow"}
    assert info["frame_start"] == 1 and info["frame_end"] == 60 * 50 and info["keyframe_counts"] == [3000]
    assert info["scene_fps"] == 50
    # Bone speeds as Blender computes them (world heads, figure heights per second).
    height = figure_height(next(iter(read_dancers_bvh(out).values())).skeleton)
    speed = np.linalg.norm(np.diff(view.heads, axis=0), axis=-1) * 50 / height
    assert np.isfinite(speed).all()
    limit = 1.5 * _bone_speed_p999_of_takes(height)
    assert speed.max() <= limit, f"fastest bone {speed.max():.2f} heights/s > {limit:.2f}"
