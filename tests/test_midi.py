"""MIDI controllers over time (engine.rendering.controllers), the frame clock (engine.live.clock) and the live loop's
handling of controller messages (engine.live.loop) -- everything that needs no MIDI port.

The JACK end-to-end test is tests/test_live_jack.py; OSC output is tests/test_osc.py.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import mido
import numpy as np
import pytest

from corpus import read_bvh
from corpus.errors import GdanceError
from engine.live import loop as live, midi_ports
from engine.rendering import controllers as midi
from engine.live.clock import FrameClock
from engine.rendering.controllers import (
    ControllerTimeline,
    MessageCounts,
    classify_message,
    read_midi_file,
    write_midi_file,
)
from engine.score.signals import Curve, Midi

FPS_CASES = [60.0, 30.0, 24.0, 25.0, 120.0, 29.97, 59.94, 23.976]


# ---- the timeline ----------------------------------------------------------------------------------

def test_value_at_holds_each_value_from_its_time_and_is_nan_before_the_first():
    tl = ControllerTimeline([(0.5, 1, 7, 10), (0.1, 1, 7, 5), (0.5, 1, 7, 20), (1.0, 2, 3, 4)])
    # sorted by time, equal times keep their order
    assert list(tl) == [(0.1, 1, 7, 5), (0.5, 1, 7, 10), (0.5, 1, 7, 20), (1.0, 2, 3, 4)]
    v = tl.value_at(1, 7, np.array([0.0, 0.0999, 0.1, 0.49, 0.5, 7.0]))
    assert np.isnan(v[:2]).all()
    assert v[2:].tolist() == [5, 5, 20, 20]  # inclusive at the event; the last of equal times wins
    assert tl.value_at(9, 9, [1.0]) is None  # never moves: the binding's default applies
    assert tl.value_at(2, 3, 1.0).shape == ()  # scalar in, 0-d out
    assert tl.value_at(2, 3, np.zeros((2, 3))).shape == (2, 3)
    assert tl.snapshot(0.3) == {(1, 7): 5}
    assert tl.snapshot(2.0) == {(1, 7): 20, (2, 3): 4}
    assert tl.controllers_used() == [(1, 7), (2, 3)]


def test_value_at_matches_a_per_time_scan_on_a_real_sweep():
    rng = np.random.default_rng(3)
    frames = np.sort(rng.integers(0, 600, 300))
    events = [(f / 60.0, 1 + int(rng.integers(0, 2)), int(rng.integers(0, 3)), int(rng.integers(0, 128)))
              for f in frames]
    tl = ControllerTimeline(events)
    times = np.arange(0, 700) / 60.0
    for ch in (1, 2):
        for cc in range(3):
            got = tl.value_at(ch, cc, times)
            want = []
            for t in times:
                vals = [v for (te, c, n, v) in events if c == ch and n == cc and te <= t]
                want.append(vals[-1] if vals else np.nan)
            np.testing.assert_array_equal(got, np.array(want, dtype=float))


def test_append_keeps_time_order_and_grows():
    tl = ControllerTimeline()
    for k in range(100):  # past the initial capacity
        tl.append(k / 60, 1, 1 + k % 2, k)
    assert len(tl) == 100 and tl.value_at(1, 2, 99 / 60) == 99 and tl.value_at(1, 1, 99 / 60) == 98
    assert tl.end_time() == 99 / 60
    with pytest.raises(ValueError, match="time order"):
        tl.append(0.5, 1, 1, 3)
    for bad in [(1.0, 0, 1, 1), (1.0, 17, 1, 1), (1.0, 1, 128, 1), (1.0, 1, 1, 128), (math.nan, 1, 1, 1)]:
        with pytest.raises(ValueError):
            ControllerTimeline([bad])


def test_controllers_feed_score_bindings():
    tl = ControllerTimeline([(1.0, 1, 7, 127), (2.0, 1, 7, 0)])
    sig = Midi(1, 7, 2.0, 40.0, Curve("linear"), default=10.0)
    t = np.array([1.0, 1.5, 2.0, 3.0])
    assert sig.evaluate(t, None, tl.controllers(t)).tolist() == [40.0, 40.0, 2.0, 2.0]
    early = np.array([0.0, 0.5])  # before the first event: the default
    assert sig.evaluate(early, None, tl.controllers(early)).tolist() == [10.0, 10.0]
    assert Midi(2, 7, 0.0, 1.0, default=0.25).evaluate(t, None, tl.controllers(t)).tolist() == [0.25] * 4


def test_a_binding_evaluated_across_its_first_event_uses_the_default_before_it():
    tl = ControllerTimeline([(1.0, 1, 7, 127)])
    t = np.array([0.5, 1.0])
    assert Midi(1, 7, 2.0, 40.0, default=10.0).evaluate(t, None, tl.controllers(t)).tolist() == [10.0, 40.0]


# ---- MIDI files ------------------------------------------------------------------------------------

@pytest.mark.parametrize("fps", FPS_CASES)
def test_mid_round_trip_is_exact_at_frame_resolution(tmp_path: Path, fps: float):
    rng = np.random.default_rng(int(fps * 100))
    frames = np.sort(rng.integers(0, int(600 * fps), 400))  # up to 10 minutes, with repeats
    frames[:5] = frames[0]  # several events in one frame keep their order
    tl = ControllerTimeline.from_arrays(frames / fps, rng.integers(1, 17, 400), rng.integers(0, 128, 400),
                                        rng.integers(0, 128, 400))
    end = (int(frames[-1]) + 37) / fps
    path = write_midi_file(tmp_path / "take.mid", tl, fps, duration=end)
    back = read_midi_file(path, fps=fps)
    counts = back.counts
    assert back == tl  # same events, same order
    np.testing.assert_array_equal(back.times, frames / fps)  # bit-identical frame times
    assert back.duration == end
    assert counts == MessageCounts(applied=400)
    if midi.midi_ticks_per_beat(fps) == 60 * fps:  # whole 60*fps: one frame is exactly 120 ticks
        assert mido.MidiFile(str(path)).ticks_per_beat == int(60 * fps)


def test_reading_without_fps_gives_seconds(tmp_path: Path):
    tl = ControllerTimeline([(0.5, 1, 1, 1), (1.25, 2, 64, 127)])
    path = write_midi_file(tmp_path / "a.mid", tl, 60.0)
    back = read_midi_file(path)
    np.testing.assert_allclose(back.times, [0.5, 1.25], rtol=0, atol=1e-12)
    assert back.channels.tolist() == [1, 2] and back.ccs.tolist() == [1, 64] and back.values.tolist() == [1, 127]


def test_tempo_map_of_a_foreign_file_is_followed(tmp_path: Path):
    """A type-1 file: tempo changes in track 0, controllers in track 1. Times must agree with
    mido's own playback times (which follow the tempo map) and with hand arithmetic."""
    tpb = 480
    mid = mido.MidiFile(type=1, ticks_per_beat=tpb)
    t0 = mido.MidiTrack([mido.MetaMessage("set_tempo", tempo=500_000, time=0),  # 120 bpm
                         mido.MetaMessage("set_tempo", tempo=1_000_000, time=2 * tpb),  # 60 bpm after 2 beats
                         mido.MetaMessage("set_tempo", tempo=250_000, time=tpb)])  # 240 bpm after 1 more
    t1 = mido.MidiTrack([mido.Message("control_change", channel=0, control=7, value=1, time=tpb),  # beat 1
                         mido.Message("note_on", note=60, time=0),
                         mido.Message("control_change", channel=3, control=7, value=2, time=2 * tpb),  # beat 3
                         mido.Message("control_change", channel=0, control=8, value=3, time=2 * tpb)])  # beat 5
    mid.tracks += [t0, t1]
    path = tmp_path / "foreign.mid"
    mid.save(str(path))
    tl = read_midi_file(path)
    counts = tl.counts
    # beat 1 at 0.5 s; beat 3 = 2 beats * 0.5 + 1 beat * 1.0 = 2.0 s; beat 5 = 2.0 + 2 * 0.25 = 2.5 s
    np.testing.assert_allclose(tl.times, [0.5, 2.0, 2.5], atol=1e-12)
    assert tl.channels.tolist() == [1, 4, 1]  # mido channel 3 is channel 4
    playback = np.cumsum([m.time for m in mido.MidiFile(str(path))])
    cc_times = [t for t, m in zip(playback, mido.MidiFile(str(path))) if m.type == "control_change"]
    np.testing.assert_allclose(tl.times, cc_times, atol=1e-9)
    assert counts.other == 1 and counts.applied == 3
    snapped = read_midi_file(path, fps=24.0)
    assert snapped.times.tolist() == [12 / 24, 48 / 24, 60 / 24]
    bound = read_midi_file(path, bound={(1, 7)})
    c2 = bound.counts
    assert len(bound) == 1 and c2.unbound == 2 and c2.applied == 1


def test_unreadable_midi_files_name_the_file(tmp_path: Path):
    bad = tmp_path / "bad.mid"
    bad.write_bytes(b"MThd\x00\x00\x00\x06\x00\x00\x00\x01\x01\xe0MTrk\x00\x00\x00\x09\x00\xb0\x07")  # cut short
    with pytest.raises(GdanceError, match="bad.mid"):
        read_midi_file(bad)
    not_midi = tmp_path / "x.mid"
    not_midi.write_text("hello")
    with pytest.raises(GdanceError, match="not a readable MIDI file"):
        read_midi_file(not_midi)
    with pytest.raises(GdanceError, match="not found"):
        read_midi_file(tmp_path / "missing.mid")


def test_snap_to_frames_is_the_first_frame_at_or_after():
    t = [0.0, 1 / 60, 1.5 / 60, 2 / 60 - 1e-9, 2 / 60 + 1e-9, 2.02 / 60]
    # within 0.01 frame after a frame time (tick rounding) counts as that frame
    assert midi.snap_to_frames(t, 60).tolist() == [0, 1, 2, 2, 2, 3]


# ---- classifying messages --------------------------------------------------------------------------

def test_classify_control_changes_unbound_other_and_malformed():
    bound = {(1, 7)}
    assert classify_message(mido.Message("control_change", channel=0, control=7, value=64), bound) == \
        ("applied", (1, 7, 64))
    assert classify_message((0xB0, 7, 64), bound) == ("applied", (1, 7, 64))  # raw bytes, as rtmidi delivers
    assert classify_message(bytes([0xB1, 7, 64]), bound) == ("unbound", (2, 7, 64))
    assert classify_message([0xB0, 7, 64], None) == ("applied", (1, 7, 64))
    assert classify_message(mido.Message("note_on", note=60), bound) == ("other", None)
    assert classify_message((0xF8,), bound) == ("other", None)  # clock
    for bad in [(0xB0, 200, 5), (0xB0, 7), (0x42, 1, 2), (), "garbage", None, 3.5, (0xB0, 7, 64, 1)]:
        assert classify_message(bad, bound) == ("malformed", None), bad


class ScriptedInput:
    """A controller input whose messages arrive at given frames (what a port would deliver)."""

    def __init__(self, fps: float, script: dict[int, list]):
        self.fps, self.script, self.name = fps, script, "script"

    def drain(self, time: float) -> list:
        return self.script.pop(int(round(time * self.fps)), [])

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def salsa_short():
    m = read_bvh(Path(__file__).parent / "data" / "cmu_salsa" / "61_01_scaled.bvh", fps=60)
    return m.slice(0, 400)


def test_live_loop_ignores_and_counts_bad_messages_and_records_the_rest(tmp_path: Path, salsa_short):
    script = {
        0: [(0xB0, 2, 127)],  # turn to +180 from the first frame
        10: [(0xB0, 200, 5), "garbage", (0xB0, 2), (0x90, 60, 100), (0xB0, 99, 1), (0xB1, 2, 3)],
        20: [(0xB0, 1, 0), (0xB0, 2, 64)],  # speed 0 (freeze), turn ~0
        30: [(0xB0, 1, 127)],
    }
    src = live.ReplaySource(salsa_short, start=8)
    res = live.run_live(src, duration=1.0, midi_in=ScriptedInput(60, script), take_path=tmp_path / "t.bvh",
                        record_path=tmp_path / "t.mid", realtime=False, status=False)
    assert res.frames == 60 and res.stopped_by == "duration"
    assert res.counts == MessageCounts(applied=4, unbound=2, other=1, malformed=3)
    assert list(res.timeline) == [(0.0, 1, 2, 127), (20 / 60, 1, 1, 0), (20 / 60, 1, 2, 64), (30 / 60, 1, 1, 127)]
    back = read_midi_file(tmp_path / "t.mid", fps=60)
    assert back == res.timeline and back.duration == 1.0

    take = src.motions()[0]
    base = live.ReplaySource(salsa_short, start=8)
    for _ in range(60):
        base.next_frame()
    plain = base.motions()[0]
    # the turn moved the root (rotated 180 degrees about the vertical through the origin) ...
    np.testing.assert_allclose(take.root_positions[:20, [0, 2]], -plain.root_positions[:20, [0, 2]], atol=1e-5)
    # ... speed 0 froze the pose from frame 20 to 29, then full speed (2x) moved on
    assert np.array_equal(take.rotations[21:30], np.repeat(take.rotations[20:21], 9, axis=0))
    assert not np.allclose(take.rotations[31], take.rotations[30])


def test_a_recorded_take_replays_to_the_same_bytes(tmp_path: Path, salsa_short):
    """Live (paced by the clock) then offline from the .mid: identical BVH bytes."""
    script = {k: [(0xB0, 1 + k % 2, (7 * k) % 128)] for k in range(0, 30, 3)}
    live.run_live(live.ReplaySource(salsa_short, start=8), duration=0.5, midi_in=ScriptedInput(60, script),
                  take_path=tmp_path / "live.bvh", record_path=tmp_path / "live.mid", status=False)
    timeline = read_midi_file(tmp_path / "live.mid", fps=60)
    live.run_live(live.ReplaySource(salsa_short, start=8), duration=timeline.duration,
                  midi_in=live.TimelinePlayer(timeline), take_path=tmp_path / "offline.bvh", realtime=False,
                  status=False)
    assert (tmp_path / "live.bvh").read_bytes() == (tmp_path / "offline.bvh").read_bytes()


def test_bad_output_paths_fail_before_the_run(tmp_path: Path, salsa_short):
    src = live.ReplaySource(salsa_short)
    with pytest.raises(GdanceError, match="must end in .bvh"):
        live.run_live(src, duration=0.1, take_path=tmp_path / "t.txt", realtime=False)
    with pytest.raises(GdanceError, match="folder does not exist"):
        live.run_live(src, duration=0.1, record_path=tmp_path / "no" / "t.mid", realtime=False)
    assert src.motions()[0].num_frames == 0


# ---- ports (no port needed) ------------------------------------------------------------------------

def test_choose_port_takes_the_first_match_and_lists_ports_when_none():
    names = ["Midi Through:Midi Through Port-0 14:0", "nanoKONTROL2:nanoKONTROL2 MIDI 1 20:0", "nano pad"]
    assert midi_ports.choose_port(names, "nano") == names[1]
    assert midi_ports.choose_port(names, "KONTROL") == names[1]
    assert midi_ports.choose_port(names, "kontrol") == names[1]  # case-insensitive fallback
    with pytest.raises(GdanceError) as e:
        midi_ports.choose_port(names, "launchpad")
    assert "'launchpad'" in str(e.value) and all(n in e.value.detail for n in names)
    with pytest.raises(GdanceError) as e:
        midi_ports.choose_port([], "x")
    assert "(none)" in e.value.detail and "--virtual" in e.value.detail


def test_midi_input_queue_drains_in_order_across_threads():
    import threading

    inp = midi_ports.MidiInput("test")
    threads = [threading.Thread(target=lambda k=k: [inp.push((k, i)) for i in range(200)]) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = inp.drain()
    assert len(got) == 600 and inp.drain() == []
    for k in range(3):
        assert [i for kk, i in got if kk == k] == list(range(200))  # each sender's order kept


# ---- the frame clock -------------------------------------------------------------------------------

class FakeTime:
    """A monotonic clock whose sleeps overshoot by a given amount and whose frames take a given time."""

    def __init__(self, overshoot: float):
        self.t = 100.0
        self.overshoot = overshoot

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(s, 0.0) + self.overshoot

    def work(self, s: float) -> None:
        self.t += s


def test_deadlines_are_absolute_so_sleep_overshoot_never_accumulates():
    ft = FakeTime(overshoot=0.002)  # every sleep wakes 2 ms late (a tenth of a 60 fps frame)
    clock = FrameClock(60.0, now=ft.now, sleep=ft.sleep)
    clock.start()
    starts = []
    for k in range(3600):  # 60 s
        clock.wait(k)
        starts.append(ft.t)
        clock.frame_started()
        ft.work(0.001)
        clock.frame_done()
    late = np.array(starts) - (100.0 + np.arange(3600) / 60.0)
    assert late.max() < 0.003  # each frame is at most one overshoot late, never more
    st = clock.stats()
    assert st.missed == 0 and st.frames == 3600 and abs(st.drift_frames) < 0.2
    assert st.compute_p50_ms == pytest.approx(1.0) and st.compute_p99_ms == pytest.approx(1.0)


def test_late_frames_are_counted_as_missed_and_the_clock_catches_up():
    ft = FakeTime(overshoot=0.0)
    clock = FrameClock(50.0, now=ft.now, sleep=ft.sleep)
    clock.start()
    work = [0.001] * 10 + [0.065] + [0.001] * 20  # one frame takes 3.25 frame periods
    for k, w in enumerate(work):
        clock.wait(k)
        clock.frame_started()
        ft.work(w)
        clock.frame_done()
    st = clock.stats()
    assert st.missed == 3  # frames 11, 12 and 13 were due before frame 10 finished
    assert st.drift_frames == 0.0  # and the clock is back on its deadlines
    assert st.compute_max_ms == pytest.approx(65.0)


def test_offline_clock_never_sleeps():
    ft = FakeTime(overshoot=1.0)
    clock = FrameClock(60.0, realtime=False, now=ft.now, sleep=ft.sleep)
    clock.start()
    for k in range(100):
        clock.wait(k)
    assert ft.t == 100.0 and clock.stats().missed == 0


# ---- the live command, without a port ----------------------------------------------------------------

def test_live_command_stops_on_ctrl_c_and_still_writes_take_and_recording(tmp_path: Path, gdance_cmd):
    import signal
    import subprocess
    import threading
    import time

    take = Path(__file__).parent / "data" / "cmu_salsa" / "61_01_scaled.bvh"
    proc = subprocess.Popen([*gdance_cmd, "live", "--replay-bvh", str(take), "--replay-fps", "60", "--duration", "60",
                             "-o", "t.bvh", "--record", "t.mid"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    killer = threading.Timer(60, proc.kill)  # never hang the suite
    killer.start()
    try:
        assert "started" in proc.stdout.readline()
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        killer.cancel()
    assert proc.returncode == 0, err
    assert "stopped by interrupt" in out and "Traceback" not in err
    frames = int(re.search(r"(\d+) frames \(", out).group(1))
    assert 10 < frames < 3600
    assert read_bvh(tmp_path / "t.bvh").num_frames == frames
    tl = read_midi_file(tmp_path / "t.mid", fps=60)
    assert len(tl) == 0 and tl.duration == frames / 60


def test_live_command_argument_errors(capsys):
    from engine.cli.main import main

    assert main(["live", "x.gds", "--virtual"]) == 1
    assert "--virtual needs --midi-in" in capsys.readouterr().err
    assert main(["live", "x.gds", "--osc", "host:abc"]) == 1
    assert "port must be a number" in capsys.readouterr().err
    assert main(["live", "x.gds", "-o", "take.txt"]) == 1
    assert "must end in .bvh" in capsys.readouterr().err
