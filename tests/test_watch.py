"""``gdance render --watch``: every save renders again; a broken save leaves the last output."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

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
