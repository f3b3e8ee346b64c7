"""Blender's own BVH importer as the judge of our files and our forward kinematics.

For every CMU salsa take, ``gdance convert`` (the real command line) writes a 60 fps copy
(and for a few takes a 50 fps resampling); Blender imports the original and the copies
headless (tests/blender_scripts/dump_bvh_positions.py) and dumps the world position of every
bone head and tail at every frame. The tests then check, within 1e-4 of the figure height:

* the converted file is the original, as Blender sees it (heads and tails, all frames);
* our FK of the original is Blender's (after its Y-up to Z-up conversion);
* the 50 fps file plays at 50 fps in Blender, has the expected frame count, coincides with
  the original every 0.1 s and is exactly our resampled motion.

Blender's importer (pure Python, about 0.5 s per 2000-frame file on an idle core) is most
of the time; the 50 fps check runs on four takes, which is why not on all twelve.

One Blender run per take serves all its tests; the runs are cached across pytest-xdist
workers (a file lock per take), so each take is imported once per session.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from corpus import figure_height, parse_bvh, quat, read_bvh
from corpus.fk import forward_kinematics
from corpus.resample import resample

from test_bvh import BANDAI, MIXED

pytestmark = pytest.mark.blender

SCRIPT = Path(__file__).resolve().parent / "blender_scripts" / "dump_bvh_positions.py"
TAKES = sorted(p.name for p in (Path(__file__).resolve().parent / "data" / "cmu_salsa").glob("*.bvh"))
#: takes that also get the 50 fps check: the shortest, the longest, and two more
FPS50_TAKES = ["61_01_scaled.bvh", "61_05_scaled.bvh", "61_09_scaled.bvh", "61_10_scaled.bvh"]
TOL = 1e-4  # of figure height


class BlenderView:
    """What Blender made of one imported file."""

    def __init__(self, meta: dict, positions: np.ndarray, axis_conversion: np.ndarray):
        self.meta = meta
        self.bones: list[str] = meta["bones"]
        #: (frames, bones, 2, 3) world positions of heads ([..., 0, :]) and tails ([..., 1, :])
        self.positions = positions
        self.axis_conversion = axis_conversion

    @property
    def heads(self) -> np.ndarray:
        return self.positions[:, :, 0]

    @property
    def tails(self) -> np.ndarray:
        return self.positions[:, :, 1]


def run_blender(blender_exe: str, files: list[Path], out: Path) -> list[BlenderView]:
    """Import ``files`` in one headless Blender and read back its dumps."""
    out.mkdir(parents=True, exist_ok=True)
    job = out / "job.json"
    job.write_text(json.dumps({"files": [str(f) for f in files], "out": str(out)}))
    res = subprocess.run([blender_exe, "-b", "--factory-startup", "--python", str(SCRIPT), "--", str(job)],
                         capture_output=True, text=True, timeout=600)
    if res.returncode != 0 or not (out / "result.json").exists():
        raise RuntimeError(f"Blender failed ({res.returncode}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    return load_views(out)


def load_views(out: Path) -> list[BlenderView]:
    result = json.loads((out / "result.json").read_text())
    conv = np.array(result["axis_conversion"], dtype=np.float64)
    views = []
    for meta in result["files"]:
        raw = np.fromfile(out / meta["data"], dtype="<f4").astype(np.float64)
        views.append(BlenderView(meta, raw.reshape(-1, len(meta["bones"]), 2, 3), conv))
    return views


def gdance(gdance_cmd: list[str], *args) -> None:
    res = subprocess.run(gdance_cmd + [str(a) for a in args], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


@pytest.fixture(scope="session")
def blender_cache(tmp_path_factory, blender_exe, gdance_cmd):
    """``get(name, source) -> {"orig", "conv60"[, "conv50"]: BlenderView}``: one Blender run
    per source file per session, shared by all xdist workers ("conv50" for FPS50_TAKES)."""
    base = tmp_path_factory.getbasetemp()
    shared = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "blender_cache"
    shared.mkdir(exist_ok=True)
    memo: dict[str, dict[str, BlenderView]] = {}

    def get(name: str, source: Path) -> dict[str, BlenderView]:
        if name in memo:
            return memo[name]
        done = shared / name
        with open(shared / f"{name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # the other worker waits for this take's run
            if not (done / "result.json").exists():
                work = shared / f"{name}.partial"
                shutil.rmtree(work, ignore_errors=True)
                work.mkdir()
                files = [source, work / "conv60.bvh"]
                gdance(gdance_cmd, "convert", source, files[1], "--source-fps", "60")
                if name in FPS50_TAKES:
                    files.append(work / "conv50.bvh")
                    gdance(gdance_cmd, "convert", source, files[2], "--source-fps", "60", "--fps", "50")
                run_blender(blender_exe, files, work)
                work.rename(done)
        views = dict(zip(("orig", "conv60", "conv50"), load_views(done)))
        memo[name] = views
        return views

    return get


@pytest.fixture(scope="session")
def salsa_in_blender(blender_cache, salsa_dir):
    return lambda name: blender_cache(name, salsa_dir / name)


def to_blender(view: BlenderView, p: np.ndarray) -> np.ndarray:
    """Our Y-up BVH-space points ``(..., 3)`` in Blender's Z-up world."""
    return p @ view.axis_conversion.T


def blender_tail_offsets(skeleton) -> np.ndarray:
    """``(J, 3)`` rest offset from head to tail of every bone, by Blender's importer rules."""
    kids = skeleton.children
    ends = {e.parent: e.offset for e in skeleton.end_sites}  # the last End Site of a joint wins
    off = np.zeros((skeleton.num_joints, 3))
    for j in range(skeleton.num_joints):
        if j in ends:
            off[j] = ends[j]
        elif kids[j]:
            off[j] = skeleton.offsets[kids[j]].astype(np.float64).mean(axis=0)
        if np.linalg.norm(off[j]) <= 1e-3:  # the importer lengthens zero-length bones along +Y
            off[j, 1] += 0.1
    return off


def our_heads_and_tails(motion, view: BlenderView) -> tuple[np.ndarray, np.ndarray]:
    """Our FK of ``motion``: heads and tails in Blender's world, bones in Blender's order."""
    sk = motion.skeleton
    t = motion.translations if motion.translations is not None else sk.offsets
    pos, g = forward_kinematics(sk.parents, motion.rotations.astype(np.float64), np.asarray(t, np.float64),
                                motion.root_positions.astype(np.float64))
    tails = pos + quat.rotate(g, blender_tail_offsets(sk))
    idx = [sk.index(b) for b in view.bones]
    return to_blender(view, pos[:, idx]), to_blender(view, tails[:, idx])


def rel_err(a: np.ndarray, b: np.ndarray, height: float) -> float:
    return float(np.abs(a - b).max() / height)


# --- the CMU salsa takes ------------------------------------------------------------------------
@pytest.mark.parametrize("name", TAKES)
def test_convert_round_trip_is_exact_in_blender(salsa_in_blender, salsa_dir, name, record_property):
    views = salsa_in_blender(name)
    orig, conv = views["orig"], views["conv60"]
    m = read_bvh(salsa_dir / name, fps=60)
    assert orig.bones == conv.bones and len(orig.bones) == m.skeleton.num_joints
    assert orig.positions.shape == conv.positions.shape == (m.num_frames, len(orig.bones), 2, 3)
    assert (orig.meta["frame_start"], orig.meta["keyframe_counts"]) == (1, [m.num_frames])
    assert (conv.meta["frame_start"], conv.meta["keyframe_counts"]) == (1, [m.num_frames])
    h = figure_height(m.skeleton)
    err = rel_err(orig.positions, conv.positions, h)
    record_property("roundtrip_max_err_over_height", err)
    assert err <= TOL, f"converted file differs in Blender by {err:.2e} of height"
    # the header lie is kept in the original and fixed in the conversion
    assert orig.meta["scene_fps"] == 120 and orig.meta["scene_fps_base"] == pytest.approx(120 * 0.008333, abs=1e-6)
    assert conv.meta["scene_fps"] == 60 and conv.meta["scene_fps_base"] == pytest.approx(1.0, abs=1e-7)


@pytest.mark.parametrize("name", TAKES)
def test_our_fk_matches_blender(salsa_in_blender, salsa_dir, name, record_property):
    view = salsa_in_blender(name)["orig"]
    m = read_bvh(salsa_dir / name, fps=60)
    heads, tails = our_heads_and_tails(m, view)
    h = figure_height(m.skeleton)
    err_h = rel_err(heads, view.heads, h)
    err_t = rel_err(tails, view.tails, h)
    record_property("fk_heads_max_err_over_height", err_h)
    record_property("fk_tails_max_err_over_height", err_t)
    assert err_h <= TOL, f"joint positions differ from Blender's bone heads by {err_h:.2e} of height"
    assert err_t <= TOL, f"bone tails differ from Blender's by {err_t:.2e} of height"
    assert view.meta["matrix_world_is_identity"]


@pytest.mark.parametrize("name", FPS50_TAKES)
def test_50_fps_conversion_plays_at_50_fps_in_blender(salsa_in_blender, salsa_dir, name, record_property):
    views = salsa_in_blender(name)
    orig, v50 = views["orig"], views["conv50"]
    m = read_bvh(salsa_dir / name, fps=60)
    n = (m.num_frames - 1) * 50 // 60 + 1  # ~ F * 50 / 60, never past the last source frame
    assert v50.meta["scene_fps"] == 50 and v50.meta["scene_fps_base"] == 1.0
    assert v50.meta["frame_start"] == 1 and v50.meta["frame_end"] == n and v50.meta["keyframe_counts"] == [n]
    assert v50.positions.shape[0] == n
    h = figure_height(m.skeleton)
    # every 0.1 s (5 frames at 50 fps, 6 at 60 fps) the two files show the same pose
    k = np.arange(0, n, 5)
    err_coincide = rel_err(v50.positions[k], orig.positions[k // 5 * 6], h)
    # and everywhere the 50 fps file is our resampled motion
    heads, tails = our_heads_and_tails(resample(m, 50), v50)
    err_ours = max(rel_err(heads, v50.heads, h), rel_err(tails, v50.tails, h))
    record_property("fps50_coincide_max_err_over_height", err_coincide)
    record_property("fps50_vs_ours_max_err_over_height", err_ours)
    assert err_coincide <= TOL
    assert err_ours <= TOL


# --- handwritten files: mixed orders, Bandai-Namco position channels, a joint with no channels ---
HANDWRITTEN = {
    "mixed": MIXED.replace("\n", "\r\n"),  # all six orders, End Sites, CRLF, unwrapped angles
    "bandai": BANDAI,  # position channels on every joint
    "no_channels_line": MIXED.replace("\t\t\tCHANNELS 0\n", ""),  # Neck has no CHANNELS line at all
}


@pytest.mark.parametrize("case", sorted(HANDWRITTEN))
def test_handwritten_files_in_blender(blender_cache, tmp_path_factory, case):
    text = HANDWRITTEN[case]
    src = tmp_path_factory.mktemp(f"hand_{case}") / f"hand_{case}.bvh"
    src.write_bytes(text.encode())
    views = blender_cache(f"hand_{case}", src)
    m = parse_bvh(text, fps=60)
    h = figure_height(m.skeleton)
    conv = views["conv60"]
    assert len(conv.bones) == m.skeleton.num_joints
    heads, tails = our_heads_and_tails(m, conv)
    assert rel_err(heads, conv.heads, h) <= TOL
    assert rel_err(tails, conv.tails, h) <= TOL
    if case == "no_channels_line":
        # Blender's importer takes the line after OFFSET as the channel list whatever it is,
        # and so loses the joint "Head" of the original: why our writer always writes one.
        assert "Head" not in views["orig"].bones
    else:
        assert views["orig"].bones == conv.bones
        assert rel_err(views["orig"].positions, conv.positions, h) <= TOL
