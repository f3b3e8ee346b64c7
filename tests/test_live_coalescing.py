"""A burst of controller messages costs the live loop one change per controller per frame (no
JACK: a :class:`~engine.live.midi_ports.MidiInput` queue is fed the burst), and the take still
equals the offline render of what was recorded."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import engine
from engine.live import loop as live
from engine.live.midi_ports import MidiInput
from engine.rendering.controllers import MessageCounts, classify_message
from engine.rendering.inputs import open_corpus_for
from engine.rendering.offline import render_program

ROOT = Path(__file__).resolve().parents[1]
SCORE = ROOT / "tests" / "data" / "live.gds"  # density on channel 1, cc 1


class BurstInput(MidiInput):
    """A queue that receives ``bursts[k]`` just before the loop drains it for frame ``k``."""

    def __init__(self, bursts: dict[int, list]):
        super().__init__("burst")
        self.bursts = bursts
        self.frame = 0

    def drain(self, time=None):
        for item in self.bursts.get(self.frame, []):
            self.push(item)
        self.frame += 1
        return super().drain(time)


def burst(n: int, cc: int, start: int, channel: int = 1) -> list[tuple[int, int, int]]:
    return [(0xB0 | (channel - 1), cc, (start + 7 * i) % 128) for i in range(n)]


@pytest.fixture(scope="module")
def program():
    return engine.load_score(SCORE)


@pytest.fixture(scope="module")
def corpus(program):
    return open_corpus_for(program, None)


def test_a_burst_re_renders_a_performance_at_most_once_per_frame(program, corpus, tmp_path):
    perf = engine.Performance(program, corpus, duration=1.0, control_delay=1)
    calls: list[tuple[float, int, int]] = []
    renders: list[int] = []
    set_controller, next_frame = perf.set_controller, perf.next_frame

    def counting_set(ch, cc, value, time=None):
        calls.append((time, ch, cc))
        set_controller(ch, cc, value, time)

    def counting_next():
        before = perf.renders
        out = next_frame()
        renders.append(perf.renders - before)
        return out

    perf.set_controller, perf.next_frame = counting_set, counting_next
    # 2,000 messages a second at 50 fps: 40 a frame, on the bound controller and an unbound one,
    # plus clock and sysex (counted as "other").
    bursts = {k: burst(20, 1, k) + burst(20, 2, k) + [(0xF8,), (0xF0, 1, 2, 0xF7)] for k in range(0, 50, 3)}
    res = live.run_live(perf, midi_in=BurstInput(bursts), realtime=False, status=False)
    n = len(bursts)
    assert res.counts == MessageCounts(applied=20 * n, unbound=20 * n, other=2 * n, coalesced=19 * n)
    per_frame = Counter(t for t, _, _ in calls)
    assert set(per_frame.values()) == {1}  # one change a frame, of the one bound controller
    assert max(renders) <= 1  # at most one re-render a frame
    assert len(res.timeline) == n
    # the last value of each burst is the one recorded and applied
    for (k, items), (t, ch, cc, value) in zip(sorted(bursts.items()), res.timeline):
        assert (ch, cc, value) == classify_message(items[19])[1] and t == pytest.approx((k + 1) / 50)
    offline = render_program(program, corpus, duration=1.0, controllers=res.timeline).dancers["solo"]
    assert np.array_equal(perf.motions()[0].rotations, offline.rotations)


def test_controllers_of_a_burst_are_coalesced_each_on_its_own():
    class Source(live.ReplaySource):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.calls = []

        def set_controller(self, channel, cc, value, time):
            self.calls.append((time, channel, cc, value))
            super().set_controller(channel, cc, value, time)

    from corpus import read_bvh

    take = read_bvh(ROOT / "tests" / "data" / "cmu_salsa" / "61_01_scaled.bvh", fps=60).slice(0, 100)
    src = Source(take, start=8)
    # speed (cc 1) and turn (cc 2) interleaved, then a malformed byte sequence and a note
    bursts = {0: [m for pair in zip(burst(500, 1, 0), burst(500, 2, 3)) for m in pair] + [(0xB0, 1), (0x90, 60, 9)],
              5: burst(3, 2, 100)}
    res = live.run_live(src, duration=0.2, midi_in=BurstInput(bursts), realtime=False, status=False)
    assert res.counts == MessageCounts(applied=1003, malformed=1, other=1, coalesced=1000)
    assert src.calls == [(0.0, 1, 1, burst(500, 1, 0)[-1][2]), (0.0, 1, 2, burst(500, 2, 3)[-1][2]),
                         (5 / 60, 1, 2, burst(3, 2, 100)[-1][2])]
    assert list(res.timeline) == src.calls


def test_an_rtmidi_port_takes_sysex_clock_and_active_sensing_and_counts_them_other(monkeypatch):
    import sys
    import types

    from engine.live import midi_ports

    class FakeMidiIn:
        last = None

        def __init__(self, api, name):
            FakeMidiIn.last = self
            self.ignored = None  # rtmidi's default: sysex, timing and active sensing dropped

        def open_virtual_port(self, name):
            pass

        def ignore_types(self, **kw):
            self.ignored = kw

        def set_callback(self, cb):
            self.callback = cb

        def cancel_callback(self):
            pass

        def close_port(self):
            pass

        def delete(self):
            pass

    monkeypatch.setitem(sys.modules, "rtmidi", types.SimpleNamespace(MidiIn=FakeMidiIn, API_UNSPECIFIED=0))
    with midi_ports.open_rtmidi(None, "burst", True, "gdance-test") as inp:
        port = FakeMidiIn.last
        assert port.ignored == {"sysex": False, "timing": False, "active_sense": False}
        for msg in ([0xF8], [0xFE], [0xF0, 0x7E, 0x01, 0xF7], [0xB0, 1, 64]):
            port.callback((msg, 0.0), None)
        kinds = [classify_message(item, {(1, 1)})[0] for item in inp.drain()]
    assert kinds == ["other", "other", "other", "applied"]
