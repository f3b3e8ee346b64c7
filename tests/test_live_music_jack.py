"""The score's music played through JACK in sync with the live loop (engine.live.audio).

Needs a JACK server (`source .ci/jack.sh` starts one, server ``gdance``); skipped without
one unless GDANCE_REQUIRE_JACK=1. A recorder client takes the player's output: every sample
it receives must be the recording's sample for that JACK frame, counted from the frame the
loop's frame 0 was due at.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from corpus.bvh import read_bvh

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "scores" / "music" / "no-frills-salsa.ogg"
pytestmark = pytest.mark.jack


@pytest.fixture(scope="module")
def jack():
    os.environ.setdefault("JACK_DEFAULT_SERVER", "gdance")
    os.environ["JACK_NO_START_SERVER"] = "1"
    try:
        import jack

        probe = jack.Client("gdance-probe", no_start_server=True)
        probe.close()
    except Exception as e:  # noqa: BLE001 -- no library or no server: skip (or fail in CI)
        why = f"no JACK server reachable (`source .ci/jack.sh` starts one): {e}"
        if os.environ.get("GDANCE_REQUIRE_JACK", "") == "1":
            pytest.fail(f"GDANCE_REQUIRE_JACK=1 but {why}", pytrace=False)
        pytest.skip(why)
    return jack


def test_the_music_plays_sample_exact_from_the_loops_frame_zero(jack, salsa_dir):
    from engine.live.audio import MusicPlayer
    from engine.live.clock import FrameClock
    from engine.live.loop import ReplaySource, run_live

    take = read_bvh(salsa_dir / "61_01_scaled.bvh", fps=60)
    source = ReplaySource(take.slice(0, 240))
    player = MusicPlayer(SALSA, start=20.0, client_name="gdance-music-test", connect=False)
    rec = jack.Client("gdance-recorder", no_start_server=True)
    inp = rec.inports.register("in_1")
    got: list[tuple[int, np.ndarray]] = []

    @rec.set_process_callback
    def _record(frames):
        got.append((rec.last_frame_time, inp.get_array().copy()))

    period = rec.blocksize
    rec.activate()
    try:
        rec.connect(player.outports[0], inp)
        clock = FrameClock(source.fps)
        result = run_live(source, duration=1.5, status=False, clock=clock, music=player)
        time.sleep(0.2)
    finally:
        rec.deactivate()
        player.close()
        rec.close()
    assert result.frames == 90
    # The start frame is the JACK frame at which frame 0 was due (within a period).
    assert player.start_frame is not None and player.periods > 10
    frames = np.concatenate([f + np.arange(b.size) for f, b in got])
    signal = np.concatenate([b for _, b in got])
    idx = frames - player.start_frame + player.offset
    ok = (idx >= player.offset) & (idx < player.samples.shape[0])
    expected = np.zeros_like(signal)
    expected[ok] = player.samples[idx[ok], 0]
    assert ok.sum() > player.rate  # more than a second of music was heard
    # Every sample at its frame: no drift, no offset. (A period the server skipped under load --
    # an xrun -- may reach the recorder as silence or repeated; allow at most two of them.)
    bad = np.flatnonzero(signal != expected)
    assert np.unique(bad // period).size <= 2, (bad.size, np.unique(bad // period)[:10])
    assert np.sqrt(np.mean(signal[ok] ** 2)) > 0.01  # and it is the music, not silence


def test_live_play_music_needs_a_score_with_music(gdance_cmd, tmp_path):
    import subprocess

    score = tmp_path / "s.gds"
    score.write_text('corpus default\nduration 2s\ndancer a { voice v { scale 8 follow take "61_01" } }\n')
    r = subprocess.run(gdance_cmd + ["live", str(score), "--play-music", "--duration", "1"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 1 and "no music line" in r.stderr and "Traceback" not in r.stderr, r.stderr
