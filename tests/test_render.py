"""Rendering on the embedded default corpus: determinism, frame counts, reconstruction, seams,
golden files, and every shipped score."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from corpus import fk, quat
from corpus.grains import prepare_take
from corpus.bvh import read_bvh
from engine.api import load_score, score_from_text
from engine.api import render_result as render
from engine.rendering.output import format_dancers_bvh, read_dancers_npz

ROOT = Path(__file__).resolve().parents[1]
SCORES = sorted((ROOT / "scores").glob("*.gds"))
GOLDEN = ROOT / "tests" / "golden"
sys.path.insert(0, str(GOLDEN))
from regenerate import GOLDEN_SECONDS, differences, render_short  # noqa: E402


@pytest.fixture(scope="module")
def duet(corpus):
    return render(load_score(ROOT / "scores" / "duet.gds"), corpus, duration=20)


def test_same_seed_same_bytes_other_seed_other_motion(corpus, duet):
    program = load_score(ROOT / "scores" / "duet.gds")
    again = render(program, corpus, duration=20)
    assert format_dancers_bvh(again.dancers) == format_dancers_bvh(duet.dancers)
    other = render(program, corpus, duration=20, seed=8)
    a, b = duet.dancers["follow"].rotations, other.dancers["follow"].rotations
    assert np.degrees(quat.angle_between(a, b)).max() > 1.0


def test_frames_fps_and_dancers(duet):
    assert set(duet.dancers) == {"lead", "follow"}
    for m in duet.dancers.values():
        assert m.num_frames == 20 * 50 and m.fps == 50
        assert np.all(np.isfinite(m.rotations)) and np.all(np.isfinite(m.root_positions))
        assert np.allclose(np.linalg.norm(m.rotations, axis=-1), 1, atol=1e-5)
    s = duet.stats
    assert s.events == s.lookups + s.decodes and s.lookups > 0 and s.decodes > 0


def test_other_output_fps_has_exactly_duration_times_fps_frames(corpus):
    text = (ROOT / "scores" / "reconstruction.gds").read_text().replace("fps 50", "fps 30")
    r = render(score_from_text(text), corpus, duration=3.5)
    m = r.dancers["replay"]
    assert m.fps == 30 and m.num_frames == 105


def test_dancers_travel_continuously_without_returning_to_the_origin(duet, height):
    for m in duet.dancers.values():
        step = np.linalg.norm(np.diff(m.root_positions[:, [0, 2]], axis=0), axis=1) * m.fps / height
        assert step.max() < 3.0  # heights per second: a fast salsa step, never a jump


def _bone_speed_p999_of_takes(height: float) -> float:
    speeds = []
    for path in sorted((ROOT / "tests" / "data" / "cmu_salsa").glob("*.bvh")):
        m = prepare_take(read_bvh(path, fps=60), 50)
        pos = fk.fk_motion(m)
        speeds.append((np.linalg.norm(np.diff(pos, axis=0), axis=-1) * m.fps / height).ravel())
    return float(np.percentile(np.concatenate(speeds), 99.9))


def test_no_seam_pops_in_the_duet(corpus, height):
    """Largest world-space bone speed of the rendered duet <= 1.5x the 99.9th percentile over the
    real takes (heights/s; our FK, which matches Blender's world positions within 1e-4 height)."""
    r = render(load_score(ROOT / "scores" / "duet.gds"), corpus)
    limit = 1.5 * _bone_speed_p999_of_takes(height)
    for name, m in r.dancers.items():
        pos = fk.fk_motion(m)
        speed = np.linalg.norm(np.diff(pos, axis=0), axis=-1) * m.fps / height
        assert speed.max() <= limit, f"{name}: {speed.max():.2f} heights/s > {limit:.2f}"


def test_reconstruction_by_match_reproduces_the_take(corpus, height):
    program = load_score(ROOT / "scores" / "reconstruction.gds")
    r = render(program, corpus, duration=12)
    out = r.dancers["replay"]
    src = corpus.motion("61_01").slice(int(2 * corpus.fps))
    skip = 16  # the fade-in from the base pose
    n = out.num_frames
    ang = np.degrees(quat.angle_between(out.rotations[skip:, 1:], src.rotations[skip:n, 1:]))
    assert ang.max() < 0.01
    h = np.abs(out.root_positions[skip:, 1] - src.root_positions[skip:n, 1]).max() / height
    assert h < 1e-4


@pytest.mark.parametrize("scale, density, jitter, extra", [
    (8, "19/s", 0.3, ""), (64, "7/s", 0.0, ""), (64, "9/s", 0.4, ""),
    (64, "7/s", 0.2, "latent=0 join=1"),  # by join cost alone: it compares the played (shifted) frames
    (8, "19/s", 0.3, "\n    offset 0"),     # an offset follow: its point at the offset's distance
])
def test_match_follow_off_the_grain_grid_plays_the_take(corpus, scale, density, jitter, extra):
    # Events between the grains of the grid (hop 2 frames at scale 8, 16 at scale 64): the
    # grain the trajectory passes through is played from the take's own frame at the event,
    # so every density and jitter replays the take (before, the event took the nearest grid
    # grain, or another take's grain nearer the interpolated latent, up to 8 frames off).
    text = f"""corpus default
fps 50
duration 12s
seed 2
dancer replay at (0, 0, 0) {{
  voice v {{
    scale {scale}
    follow take "61_01" 2s..20s
    resolve match k=4 {extra}
    density {density}
    jitter {jitter}
    window hann(floor=0.05)
  }}
}}
"""
    r = render(score_from_text(text), corpus)
    ev = r.voices[0]
    assert np.any(ev.grain_shift != 0)  # the case this is about: events off the grid
    out = r.dancers["replay"]
    src = corpus.motion("61_01").slice(int(2 * corpus.fps))
    skip = 2 * scale  # the fade-in from the base pose
    n = out.num_frames
    ang = np.degrees(quat.angle_between(out.rotations[skip:, 1:], src.rotations[skip:n, 1:]))
    assert ang.max() < 0.01


def test_reconstruction_by_decode_is_within_the_models_error(corpus):
    text = (ROOT / "scores" / "reconstruction.gds").read_text().replace("resolve match k=1", "resolve decode")
    r = render(score_from_text(text), corpus, duration=12)
    out = r.dancers["replay"]
    src = corpus.motion("61_01").slice(int(2 * corpus.fps))
    skip = 16
    n = out.num_frames
    animated = corpus.animated_joints[corpus.animated_joints > 0]
    ang = np.degrees(quat.angle_between(out.rotations[skip:, animated], src.rotations[skip:n, animated]))
    # 61_01 is a training take; the model's held-out error (docs/models.md) is the ceiling
    assert ang.mean() < 8.0


@pytest.mark.parametrize("score", SCORES, ids=[s.stem for s in SCORES])
def test_every_shipped_score_matches_its_golden_render(score, height):
    """Rotations within 0.01 deg geodesic, root positions within 1e-5 of figure height.
    Regenerate with `python tests/golden/regenerate.py` after reviewing `--diff`."""
    golden = GOLDEN / f"{score.stem}.npz"
    assert golden.exists(), f"no golden for {score.name}: run python tests/golden/regenerate.py"
    new = render_short(score)
    old = read_dancers_npz(golden)
    assert set(new) == set(old)
    for name, (ang, root) in differences(new, old, height).items():
        assert ang <= 0.01, f"{score.stem}/{name}: rotations differ by {ang:.4f} deg"
        assert root <= 1e-5, f"{score.stem}/{name}: root differs by {root:.2e} of height"
    assert all(m.num_frames == round(GOLDEN_SECONDS * 50) for m in new.values())


def test_cli_render_writes_atomically_and_summarizes(tmp_path, gdance_cmd):
    out = tmp_path / "out.bvh"
    p = subprocess.run(gdance_cmd + ["render", str(ROOT / "scores" / "reconstruction.gds"), "-o", str(out),
                                     "--duration", "2"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "100 frames" in p.stdout and "real time" in p.stdout
    assert read_bvh(out).num_frames == 100
    assert [f.name for f in tmp_path.iterdir()] == ["out.bvh"]  # no temporary left behind


def test_cli_render_bad_input_is_one_clear_error(tmp_path, gdance_cmd):
    bad = tmp_path / "bad.gds"
    bad.write_text("corpus default\nfps 50\nduration 2s\ndancer d {\n  voice v { follow take \"nope\" 0s..1s }\n}\n")
    out = tmp_path / "out.bvh"
    p = subprocess.run(gdance_cmd + ["render", str(bad), "-o", str(out)], capture_output=True, text=True)
    assert p.returncode in (1, 2)
    assert "Traceback" not in p.stderr and f"{bad}:5:" in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("name,message", [("out.txt", "must end in .bvh or .npz"),
                                          ("missing/out.bvh", "output folder does not exist")])
def test_cli_render_refuses_an_unwritable_output_before_rendering(tmp_path, gdance_cmd, name, message):
    p = subprocess.run(gdance_cmd + ["render", str(ROOT / "scores" / "duet.gds"), "-o", str(tmp_path / name)],
                       capture_output=True, text=True)
    assert p.returncode == 1 and message in p.stderr and "Traceback" not in p.stderr
    assert "frames" not in p.stdout  # nothing was rendered


def test_a_render_streamed_to_its_files_in_blocks_has_the_bytes_of_the_whole_render(corpus, duet, tmp_path,
                                                                                  monkeypatch):
    from engine.rendering import offline
    from engine.rendering.output import write_output

    program = load_score(ROOT / "scores" / "duet.gds")  # 50 fps on the 60 fps corpus: resampled
    monkeypatch.setattr(offline, "RENDER_BLOCK", 137)  # 20 s are 9 blocks, none on a grain boundary
    (tmp_path / "whole").mkdir()
    for name, split in (("one.bvh", False), ("parts.bvh", True), ("arrays.npz", False)):
        paths, stats = offline.render_to_file(program, corpus, tmp_path / name, split=split, duration=20)
        expected = write_output(tmp_path / "whole" / name, duet.dancers, split=split)
        assert [p.name for p in paths] == [p.name for p in expected]
        for got, want in zip(paths, expected):
            assert got.read_bytes() == want.read_bytes(), got.name
        assert stats.frames == 1000 and stats.events == duet.stats.events
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["whole", "one.bvh", "parts_lead.bvh", "parts_follow.bvh", "arrays.npz"])  # no scratch file left


def test_a_streamed_render_that_fails_leaves_no_file(corpus, tmp_path, monkeypatch):
    from engine.rendering import offline
    from engine.rendering.stream import StreamRender

    program = load_score(ROOT / "scores" / "duet.gds")
    (tmp_path / "out.bvh").write_text("the previous render\n")
    monkeypatch.setattr(offline, "RENDER_BLOCK", 60)
    advance = StreamRender.advance

    def failing(self, n):
        if self.frame >= 120:
            raise RuntimeError("disk on fire")
        return advance(self, n)

    monkeypatch.setattr(StreamRender, "advance", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        offline.render_to_file(program, corpus, tmp_path / "out.bvh", duration=5)
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]
    assert (tmp_path / "out.bvh").read_text() == "the previous render\n"
