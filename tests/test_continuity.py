"""No pop at any density: sparse and thin scores, shipped scores and a MIDI density sweep keep
their joint speeds within the corpus's own range; the holding mixer is block invariant and
leaves densely covered renders as they were; `gdance check` warns about thin coverage.

The measure is `gdance report`'s (engine/views/report.py): every joint's frame-to-frame speed
in figure heights per second over forward-kinematics world positions, against the 99.9th
percentile of the same measure over the corpus's own takes.
"""

from __future__ import annotations

import itertools
import subprocess
from pathlib import Path

import numpy as np
import pytest

from corpus import read_bvh
from corpus.fk import figure_height, fk_motion
from corpus.grains import cut_grains, motion_features, prepare_take
from engine.api import load_score, render_result, score_from_text
from engine.rendering import stream as stream_module
from engine.rendering.controllers import ControllerTimeline
from engine.rendering.mix import (
    BasePose,
    GrainEvent,
    MixStream,
    batches_from_events,
    mix,
)
from engine.rendering.offline import render_program
from engine.rendering.stream import StreamRender
from engine.score.windows import window
from engine.views.report import joint_speeds

ROOT = Path(__file__).resolve().parents[1]
SCORES = sorted((ROOT / "scores").glob("*.gds"))
#: The render's fastest joint may reach this many times the corpus's 99.9th percentile.
LIMIT = 1.5
#: Dancers whose own material is faster than that where the windows cover every frame, so that
#: no mixing rule changes it (measured; the mixer gives these frames the bits it always gave).
MATERIAL = {
    # Measured with the models of both dancers (whose takes themselves reach 3.35 times the
    # p99.9): smooth motion over several frames, not a seam's one-frame spike.
    ("extrapolation", "beyond_second"): (1.75, ("the decoded extrapolation spins the right hand at 6 s "
                                                "for half a second, every frame of it 1.4-1.65 times")),
    ("offset", "parallel"): (1.9, ("the offset of 61_09 kicks the left foot at 4.7 s: 1.81 times, rising "
                                   "and falling over six frames, where the take's own step is 0.83")),
    ("offset", "swing"): (1.75, "the same kick, swung: 1.63 times over six frames"),
    ("salsa", "follow"): (1.65, "a hand flick at 14.8 s: the left index fingertip 1.53 times for two frames"),
}


@pytest.fixture(scope="module")
def height(corpus) -> float:
    return figure_height(corpus.skeleton)


def _positions(m):
    return fk_motion(m.copy(rotations=m.rotations.astype(np.float64), root_positions=m.root_positions.astype(np.float64)))


@pytest.fixture(scope="module")
def p999(corpus, height) -> float:
    speeds = [joint_speeds(_positions(corpus.motion(t)), corpus.fps, height).ravel() for t in range(len(corpus.takes))]
    return float(np.percentile(np.concatenate(speeds), 99.9))


def _fastest(m, height) -> float:
    return float(joint_speeds(_positions(m), m.fps, height).max())


def _sparse_score(scale: int, density: str, resolve: str = "match k=4", seconds: int = 20,
                  take: str = '"61_03" 2s..28s') -> str:
    return f"""corpus default
fps 50
duration {seconds}s
seed 2
dancer d at (0, 0, 0) {{
  voice v {{
    scale {scale}
    follow take {take} loop
    resolve {resolve}
    density {density}
    window hann(floor=0.05)
  }}
}}
"""


# --- the output side ------------------------------------------------------------------------
@pytest.mark.parametrize("scale, density", [(8, "4/s"), (8, "2/s"), (64, "1/s")])
@pytest.mark.parametrize("resolve", ["match k=4", "decode"])
def test_sparse_grains_move_no_faster_than_the_takes(corpus, height, p999, scale, density, resolve):
    """Measured (fastest joint / corpus p99.9), match and decode: 8-frame grains at 4/s 1.16 and
    1.01, at 2/s 1.01 and 1.00; 64-frame grains at 1/s 1.23 and 1.08. The base pose filling the
    gaps gave 8.6 and 8.9, 7.9 and 8.0, 1.7 and 1.6."""
    program = score_from_text(_sparse_score(scale, density, resolve))
    assert program.warnings  # the windows do leave gaps or thin frames here
    m = render_result(program, corpus).dancers["d"]
    assert _fastest(m, height) <= LIMIT * p999


@pytest.mark.parametrize("score", SCORES, ids=[s.stem for s in SCORES])
def test_every_shipped_score_moves_no_faster_than_the_takes(corpus, height, p999, score):
    r = render_result(load_score(score), corpus, duration=20)
    for name, m in r.dancers.items():
        limit, _ = MATERIAL.get((score.stem, name), (LIMIT, ""))
        assert _fastest(m, height) <= limit * p999, f"{score.stem}/{name}"


def test_a_midi_density_knob_from_4_to_40_per_second_does_not_pop(corpus, height, p999):
    """Measured: 1.39 times the corpus's p99.9 (the base pose filling the gaps: 9.9). The take is long
    enough not to loop: a loop's seam joins unrelated frames, which the windows crossfade
    as they always did where they cover the timeline."""
    text = _sparse_score(8, "midi cc 1 ch 1 -> 4..40/s default 4", seconds=30, take='"61_09" 1s..40s')
    assert score_from_text(text).warnings
    # Up and down in 20 s, then jumps between the ends and the middle every 0.4 s.
    sweep = [(t / 10, 1, 1, round(127 * (1 - abs(1 - t / 100)))) for t in range(200)]
    jumps = [(20 + 0.4 * k, 1, 1, (0, 127, 64, 20, 100)[k % 5]) for k in range(25)]
    m = render_result(score_from_text(text), corpus, controllers=ControllerTimeline(sweep + jumps)).dancers["d"]
    assert _fastest(m, height) <= LIMIT * p999


def test_a_dense_score_renders_as_with_the_base_pose_rule(corpus, monkeypatch):
    """Where the windows cover every frame (8-frame Hann grains every 2 frames, 64-frame ones
    every 12.5), holding changes no bit: every frame, root path included."""
    text = _sparse_score(8, "25/s").replace("seed 2", "seed 3") + _sparse_score(64, "4/s").split("seed 2\n")[1] \
        .replace("dancer d", "dancer e").replace("(0, 0, 0)", "(1, 0, 0)")
    program = score_from_text(text)
    assert not program.warnings
    held = render_program(program, corpus, duration=12).dancers

    class RemainderStream(MixStream):
        def __init__(self, base, fps, base_rule="remainder"):
            super().__init__(base, fps, base_rule)

    monkeypatch.setattr(stream_module, "MixStream", RemainderStream)
    based = render_program(program, corpus, duration=12).dancers
    for name in held:
        assert held[name].rotations.tobytes() == based[name].rotations.tobytes(), name
        assert held[name].root_positions.tobytes() == based[name].root_positions.tobytes(), name


# --- the mixer --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def feats():
    return motion_features(prepare_take(read_bvh(ROOT / "tests" / "data" / "cmu_salsa" / "61_03_scaled.bvh", fps=60),
                                        50.0))


def _sparse_events(feats, seed: int, frames: int) -> list[GrainEvent]:
    """Real grains of 8 and 32 frames at irregular spacings (1 to 40 frames: dense, thin and
    gaps), with windows of every family, gains 0 to 1.4, and simultaneous starts."""
    g8, g32 = cut_grains(feats, 8, 4), cut_grains(feats, 32, 8)
    names = ["hann", "tukey", "triangle", "gaussian", "rectangle"]
    rng = np.random.default_rng(seed)
    events, t = [], 0
    while t < frames:
        g = g8 if rng.random() < 0.7 else g32
        i = int(rng.integers(len(g)))
        events.append(GrainEvent(t, g.rotations[i], g.root_height[i], g.root_velocity[i], g.yaw_rate[i],
                                 window(names[int(rng.integers(5))], g.length),
                                 float(rng.choice([0.0, 0.1, 0.3, 0.7, 1.0, 1.4]))))
        if rng.random() < 0.2:
            k = int(rng.integers(len(g8)))
            events.append(GrainEvent(t, g8.rotations[k], g8.root_height[k], g8.root_velocity[k], g8.yaw_rate[k],
                                     window("hann", 8), 0.5))
        t += int(rng.choice([1, 3, 5, 9, 17, 40]))
    return events


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_holding_mixer_in_random_blocks_gives_the_bits_of_one_call(feats, seed):
    frames = 400
    events = _sparse_events(feats, seed, frames)
    base = BasePose.from_features(feats, 0)
    whole = mix(frames, base, batches_from_events(events), 50.0)
    assert np.any(whole.weight == 0) and np.any((whole.weight > 0) & (whole.weight < 1)) and np.any(whole.weight > 1)
    rng = np.random.default_rng(100 + seed)
    for _ in range(3):
        cuts = np.sort(rng.choice(np.arange(1, frames), size=int(rng.integers(1, 80)), replace=False))
        bounds = [0, *cuts.tolist(), frames]
        s = MixStream(base, 50.0)
        parts = []
        for a, b in itertools.pairwise(bounds):
            s.add(batches_from_events([e for e in events if a <= e.start < b]))
            parts.append(s.mix(a, b))
        for field in ("rotations", "root_height", "root_velocity", "yaw_rate", "weight", "base_weight"):
            got = np.concatenate([getattr(p, field) for p in parts])
            assert got.tobytes() == getattr(whole, field).tobytes(), field
    shuffled = [events[k] for k in rng.permutation(len(events))]
    assert mix(frames, base, batches_from_events(shuffled), 50.0).rotations.tobytes() == whole.rotations.tobytes()


def test_a_sparse_score_in_random_blocks_gives_the_offline_frames(corpus):
    program = score_from_text(_sparse_score(8, "3/s", seconds=6).replace("resolve match k=4", "resolve match k=4\n"
                                                                             "    jitter 0.4"))
    offline = render_program(program, corpus, duration=6).dancers["d"]
    sizes = np.random.default_rng(5).integers(1, 30, 400)
    s = StreamRender(program, corpus, program.seed, 6.0)
    pos, rot, i = [], [], 0
    while not s.done:
        _, frames = s.advance(int(sizes[i]))
        pos.append(frames["d"][0])
        rot.append(frames["d"][1])
        i += 1
    assert np.concatenate(pos).tobytes() == offline.root_positions.tobytes()
    assert np.concatenate(rot).tobytes() == offline.rotations.tobytes()


def test_a_gap_holds_the_last_pose_and_eases_into_the_next_grain(feats):
    """One grain, a gap of 30 frames, another grain (rectangle windows: no fade-in): the gap
    holds the first grain's last pose, not the base pose, and its root coasts to rest; the
    second grain's entry is no jump (no step larger than the grains' own), and half a second
    later the mix is the second grain."""
    g = cut_grains(feats, 8, 8, starts=np.array([300, 900]))
    base = BasePose.rest(g.rotations.shape[2], 0.9)  # far from both grains
    w = window("rectangle", 8)
    events = [GrainEvent(int(s), g.rotations[k], g.root_height[k], g.root_velocity[k], g.yaw_rate[k], w)
              for k, s in enumerate((0, 38))]
    res = mix(100, base, batches_from_events(events), 50.0)

    def same(q, r, tol):
        return np.abs(np.abs(np.sum(q.astype(np.float64) * r, axis=-1)) - 1).max() < tol

    assert same(res.rotations[8:38], g.rotations[0, -1], 1e-6)  # the first grain's last pose
    assert np.all(res.base_weight == 0)
    speed = np.linalg.norm(res.root_velocity, axis=1)
    assert speed[8] > 0.9 * speed[7] and speed[8 + 15:38].max() < 0.02 * speed[7]  # at rest after 0.3 s
    step = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(res.rotations[1:] * res.rotations[:-1], axis=-1)), 0, 1)))
    own = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(g.rotations[:, 1:] * g.rotations[:, :-1], axis=-1)), 0, 1)))
    assert step[36:40].max() <= own.max() + 1e-3
    assert not same(res.rotations[38:40], g.rotations[1, 0:2], 1e-3)  # ...because it starts where the gap was
    assert same(res.rotations[46 + 25:], g.rotations[1, -1], 1e-6)  # past the blend: the second grain, held


# --- the check ----------------------------------------------------------------------------------
def test_check_warns_where_windows_leave_gaps_and_not_where_they_cover(tmp_path, gdance_cmd):
    thin = score_from_text(_sparse_score(8, "4/s"), path="thin.gds")
    assert len(thin.warnings) == 1
    w = thin.warnings[0]
    assert (w.path, w.line, w.column) == ("thin.gds", 10, 5)  # the density line
    assert "4 grains/s" in w.message and "leave gaps" in w.message and "holds" in w.message
    assert "12.5 grains/s" in w.expected
    assert not score_from_text(_sparse_score(8, "16/s")).warnings
    path = tmp_path / "thin.gds"
    path.write_text(_sparse_score(8, "4/s"))
    p = subprocess.run(gdance_cmd + ["check", str(path)], capture_output=True, text=True, check=False)
    assert p.returncode == 0, p.stderr
    assert f"{path}:10:5: warning: voice d.v: at 4 grains/s" in p.stderr and "ok" in p.stdout
