"""``gdance render --watch``: every save renders again; a broken save leaves the last output."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from engine.api import render as render_score
from engine.api import score_from_text
from engine.rendering.output import format_dancers_bvh

ROOT = Path(__file__).resolve().parents[1]
_SCORE = """corpus default
fps 50
duration 2s
seed 5
dancer d {{ voice v {{ scale 8 follow take "61_01" 0s..5s density {density}/s }} }}
"""


def _wait(what, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    end = time.monotonic() + timeout
    while not what():
        assert proc.poll() is None or what(), "the watch stopped early"
        assert time.monotonic() < end, "timed out waiting for the watch"
        time.sleep(0.1)


def test_render_watch_renders_every_save_and_keeps_the_output_through_a_broken_one(tmp_path, corpus):
    score, out = tmp_path / "w.gds", tmp_path / "w.bvh"
    log, err = tmp_path / "out.txt", tmp_path / "err.txt"
    score.write_text(_SCORE.format(density=16))
    with open(log, "w") as so, open(err, "w") as se:
        proc = subprocess.Popen([sys.executable, "-m", "engine", "render", str(score), "-o", str(out), "--watch",
                                 "--watch-renders", "3", "--no-progress"], cwd=ROOT, stdout=so, stderr=se)
        try:
            _wait(lambda: log.read_text().count("wrote") == 1, proc)
            first = out.read_bytes()
            time.sleep(0.05)  # a new modification time even on coarse clocks
            score.write_text(_SCORE.format(density=16).replace("density", "densty"))
            _wait(lambda: "is left as it was" in err.read_text(), proc)
            assert out.read_bytes() == first
            assert "densty" in err.read_text()  # the syntax error, as `gdance render` prints it
            score.write_text(_SCORE.format(density=20))
            proc.wait(timeout=240)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0
    assert log.read_text().count("wrote") == 2
    expected = format_dancers_bvh(render_score(score_from_text(_SCORE.format(density=20)), corpus))
    assert out.read_text() == expected != first.decode()


# ---- a score that changes while it plays -------------------------------------------------------

_V1 = """corpus default
fps 50
duration 10s
seed 4
dancer lead at (-0.6, 0, 0) {
  scale 8
  voice a { follow take "61_03" 0s..20s loop density 16/s }
  voice b { walk from take "61_07" @ 3s step 0.4 limit 1.5 density 12/s }
  mix a, b=0.5
}
dancer partner at (0.6, 0, 0) { voice v { scale 8 follow take "61_05" 0s..20s loop density 14/s } }
"""
# the lead's voice a follows another take, more densely; its walk b is gone; a new voice c
_V2 = _V1.replace('voice a { follow take "61_03" 0s..20s loop density 16/s }',
                  'voice a { follow take "61_10" 2s..19s loop density 24/s }').replace(
    'voice b { walk from take "61_07" @ 3s step 0.4 limit 1.5 density 12/s }\n  mix a, b=0.5',
    'voice c { walk from a step 0.3 limit 1 density 10/s resolve decode }\n  mix a, c=0.4')
SWITCH = 250  # timeline frames (5 s)


def _p999(corpus, height) -> float:
    from corpus.fk import fk_motion
    from engine.views.report import joint_speeds

    speeds = [joint_speeds(fk_motion(corpus.motion(t)), corpus.fps, height).ravel() for t in range(len(corpus.takes))]
    return float(np.percentile(np.concatenate(speeds), 99.9))


def test_a_score_edited_while_it_plays_switches_at_its_frame_without_a_pop(corpus, height):
    from corpus.fk import fk_motion
    from engine.rendering.stream import StreamRender, render_versions
    from engine.views.report import joint_speeds

    v1, v2 = score_from_text(_V1), score_from_text(_V2)
    played = render_versions([(0, v1), (SWITCH, v2)], corpus, 4, 10.0, block=7)
    again = render_versions([(0, v1), (SWITCH, v2)], corpus, 4, 10.0, block=256)
    for name in ("lead", "partner"):  # the replay, in other blocks, gives the same bytes
        assert all(np.array_equal(x, y) for x, y in zip(played[name], again[name]))
    plain = render_score(v1, corpus)
    for name, (frames, pos, rot) in played.items():
        assert frames.tolist() == list(range(500))
        # before the switch: the first version's frames, to the bit
        assert np.array_equal(pos[:SWITCH], plain[name].root_positions[:SWITCH])
        assert np.array_equal(rot[:SWITCH], plain[name].rotations[:SWITCH])
    # the partner's voice is the same in both versions: it keeps its state and dances on as before
    assert np.array_equal(played["partner"][2], plain["partner"].rotations)
    # the lead changed from the switch on, without a joint faster than 1.5x the takes' p99.9
    lead = plain["lead"]
    assert not np.allclose(played["lead"][2][SWITCH + 25:], lead.rotations[SWITCH + 25:], atol=1e-3)
    m = lead.copy(rotations=played["lead"][2].astype(np.float64), root_positions=played["lead"][1].astype(np.float64))
    speeds = joint_speeds(fk_motion(m), m.fps, height)
    assert speeds[SWITCH - 25:SWITCH + 75].max() <= 1.5 * _p999(corpus, height), int(speeds.max(axis=1).argmax())
    # a switch is a new renderer that carries the state of what both versions share
    s = StreamRender(v1, corpus, 4, 10.0)
    s.advance(SWITCH)
    t = s.switch(v2)
    assert t.state.voices["partner.v"].sched is s.state.voices["partner.v"].sched
    assert "lead.b" not in t.state.voices and t.state.voices["lead.c"].sched.next_event == 0


def test_a_live_performance_switches_to_a_saved_version_and_its_take_replays_to_the_same_bytes(corpus):
    from engine.live.performance import Performance
    from engine.rendering.stream import render_versions
    from engine.score.diagnostics import ScoreError

    v1, v2 = score_from_text(_V1), score_from_text(_V2)
    perf = Performance(v1, corpus, duration=6.0)
    played = [perf.next_frame() for _ in range(120)]
    with pytest.raises(ScoreError):  # a broken save: an error, and the old version plays on
        perf.switch(_V2.replace("density 24/s", "densty 24/s"))
    at = perf.switch(v2)
    assert at == 120
    played += [perf.next_frame() for _ in range(180)]
    assert [f for f, _ in perf.versions] == [0, 120]
    replay = render_versions(perf.versions, corpus, perf.seed, 6.0, perf.timeline)
    for d, name in enumerate(["lead", "partner"]):
        assert np.array_equal(np.stack([p[d][0] for p in played]), replay[name][1])
        assert np.array_equal(np.stack([p[d][1] for p in played]), replay[name][2])
    before = render_versions([(0, v1)], corpus, perf.seed, 6.0)
    assert np.array_equal(replay["lead"][2][:120], before["lead"][2][:120])
    assert not np.array_equal(replay["lead"][2][150:], before["lead"][2][150:])


def test_gdance_live_watch_plays_each_saved_version_and_skips_a_broken_one(tmp_path, corpus):
    import io
    import os

    from engine.live.watch import WatchedPerformance
    from engine.rendering.stream import render_versions

    score = tmp_path / "live.gds"
    score.write_text(_V1.replace("duration 10s", "duration 4s"))
    log = io.StringIO()
    source = WatchedPerformance(score, corpus, control_delay=2, log=log)
    source.prepare()

    def save(text: str) -> None:
        score.write_text(text)
        st = os.stat(score)
        os.utime(score, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a new stamp on any clock

    frames = []
    for k in range(200):
        if k == 60:
            save(_V2.replace("duration 10s", "duration 4s").replace("density 24/s", "densty 24/s"))
        if k == 90:
            save(_V2.replace("duration 10s", "duration 4s"))
        frames.append(source.next_frame())
    perf = source.performance
    assert source.errors == 1 and "densty" in log.getvalue()
    assert [f for f, _ in perf.versions] == [0, 92]  # checked at frame 90, played from 2 frames later
    replay = render_versions(perf.versions, corpus, perf.seed, 4.0, perf.timeline)
    assert np.array_equal(np.stack([p[0][1] for p in frames]), replay["lead"][2])
    assert np.array_equal(np.stack([p[1][1] for p in frames]), replay["partner"][2])
