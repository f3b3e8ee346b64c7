"""Composing tools, observed on rendered output: delay, sections, repeat, a scale that changes."""

from __future__ import annotations

import numpy as np
import pytest
from score_support import salsa_catalog

from engine.api import render_result as render
from engine.api import score_from_text
from engine.rendering.controllers import ControllerTimeline
from engine.rendering.output import format_dancers_bvh
from engine.score import check_text, format_score, parse
from engine.score.diagnostics import ScoreError

_HEAD = """corpus default
fps 50
duration {dur}s
seed 3
root in place
personal space off
"""


def _score(body: str, dur: float = 10) -> str:
    return _HEAD.format(dur=dur) + body


def _render(text: str, corpus, **kw):
    tree = parse(text)
    assert parse(format_score(tree)) == tree  # every construct round-trips through fmt
    return render(score_from_text(text), corpus, **kw)


def _errors(text: str) -> list[str]:
    with pytest.raises(ScoreError) as e:
        check_text(text, salsa_catalog(), path="t.gds")
    return [f"{d.line}:{d.column}: {d.message}" for d in e.value.diagnostics]


# ---- delay ---------------------------------------------------------------------------------------

_MOVER = 'dancer d at ({x}, 0, 0) {{ voice v {{ scale 8 follow take "61_03" 0s..20s density 16/s }} }}\n'


def test_a_delayed_position_ramp_moves_the_hip_exactly_4s_later(corpus):
    plain = _render(_score(_MOVER.format(x="ramp(0 -> 1.5, 1s..3s)")), corpus).dancers["d"]
    late = _render(_score(_MOVER.format(x="delay(ramp(0 -> 1.5, 1s..3s), 4s)")), corpus).dancers["d"]
    x0, x1 = plain.root_positions[:, 0], late.root_positions[:, 0]
    shift = 4 * 50
    # the same dance; the ramp's effect on the hip lands 200 frames later, to the bit
    ramp0 = np.linspace(0, 1.5, 101)  # what the spot does over 1s..3s
    assert np.ptp(x0[50:151] - ramp0) < 1e-5  # the hip is on its spot (root in place)
    np.testing.assert_array_equal(x1[shift + 50:shift + 151] - x1[shift + 50], x0[50:151] - x0[50])
    assert np.allclose(x1[:shift + 50], x0[0], atol=1e-6)  # held at its start before
    assert abs(x1[-1] - x0[-1]) < 1e-6
    assert np.abs(x1[100:150] - x0[100:150]).min() > 0.3  # plainly not the plain ramp there


def test_a_delayed_midi_binding_plays_what_the_controller_did_2s_ago(corpus):
    timeline = ControllerTimeline([(3.0, 1, 1, 127)])
    plain = _render(_score(_MOVER.format(x="(midi cc 1 -> 0..1)")), corpus, controllers=timeline).dancers["d"]
    late = _render(_score(_MOVER.format(x="delay(midi cc 1 -> 0..1, 2s)")), corpus,
                   controllers=timeline).dancers["d"]
    jump0 = int(np.argmax(np.diff(plain.root_positions[:, 0]) > 0.5)) + 1
    jump1 = int(np.argmax(np.diff(late.root_positions[:, 0]) > 0.5)) + 1
    assert (jump0, jump1) == (150, 250)


def test_a_voice_delayed_4s_aims_where_its_leader_aimed_4s_before(corpus):
    text = _score("""dancer d {
  scale 8
  density 10/s
  voice lead { follow take "61_05" 0s..20s loop }
  voice echo = delay(lead, 4s)
}
""", dur=12)
    result = _render(text, corpus)
    ev = {e.voice.name: e for e in result.voices}
    lead, echo = ev["lead"], ev["echo"]
    for t, z in zip(echo.times, echo.z):
        i = max(int(np.searchsorted(lead.times, max(t - 4, 0) + 1e-9)) - 1, 0)
        np.testing.assert_array_equal(z, lead.z[i])
    late = echo.times >= 4
    assert not np.allclose(echo.z[late], lead.z[np.searchsorted(lead.times, echo.times[late])])


def _at(text: str, needle: str, nth: int = 0) -> str:
    """``line:col`` of the ``nth`` occurrence of ``needle`` in ``text`` (1-based, as diagnostics)."""
    i = -1
    for _ in range(nth + 1):
        i = text.index(needle, i + 1)
    line = text.count("\n", 0, i) + 1
    return f"{line}:{i - (text.rfind(chr(10), 0, i) + 1) + 1}"


_BASE = "corpus default\nduration 10s\nscale 8\n"


def test_delay_mistakes_are_check_errors_at_their_place():
    t = _BASE + 'dancer d { voice v { follow take "61_01" 0s..9s gain delay(midi cc 1 -> 0..1, -1s) } }\n'
    assert _errors(t) == [f"{_at(t, '-1s')}: a negative delay reads a MIDI controller 1s ahead, before it is played"]
    t = _BASE + 'dancer d {\n  voice a { walk from origin }\n  voice b = delay(walk from origin, 2s)\n}\n'
    walk = "a walk takes its random steps at its voice's own events and cannot be delayed"
    assert _errors(t) == [f"{_at(t, 'delay(')}: {walk}"]
    t = _BASE + 'dancer d { voice v { follow take "61_01" 0s..9s gain delay(1, 2/s) } }\n'
    assert _errors(t) == [f"{_at(t, '2/s')}: a delay must be a constant time"]


# ---- sections ------------------------------------------------------------------------------------

def test_a_section_is_its_span_wherever_a_range_goes(corpus):
    named = _score('section verse 2s..6s\nsection coda verse.end..(verse.end + 2s)\n'
                   + _MOVER.format(x="ramp(0 -> 1, verse) + ramp(0 -> 0.5, coda)"))
    written = _score(_MOVER.format(x="ramp(0 -> 1, 2s..6s) + ramp(0 -> 0.5, 6s..8s)"))
    a = _render(named, corpus).dancers
    b = _render(written, corpus).dancers
    assert format_dancers_bvh(a) == format_dancers_bvh(b)


def test_section_mistakes_are_check_errors():
    t = _BASE + 'section verse 2s..6s\ndancer d { voice v { follow take "61_01" 0s..9s gain ramp(0 -> 1, vers) } }\n'
    assert _errors(t) == [f"{_at(t, 'vers)')}: unknown section vers"]
    t = _BASE + 'section a 0s..20s\ndancer d { voice v { follow take "61_01" 0s..9s } }\n'
    assert _errors(t) == [f"{_at(t, '20s')}: the end of section a 20s is after the end of the score (10s)"]
    t = _BASE + 'section a 0s..2s\ndancer d { voice v { follow take "61_01" a gain a.middle } }\n'
    assert _errors(t) == [f"{_at(t, 'a gain')}: a take range is in the take's own time; a section is score time",
                          f"{_at(t, 'a.middle')}: a section has no middle"]


# ---- repeat --------------------------------------------------------------------------------------

_TEMPLATE = """repeat i in 1..4 {
  dancer d[i] at (1.5 * cos(360deg * (i - 1) / i.count), 0, 1.5 * sin(360deg * (i - 1) / i.count)) facing i * 90deg {
    voice v { scale 8 follow take "61_03" 0s..8s rate 0.5 + i / 8 density 12/s jitter 0.2 }
  }
}
"""


def test_four_templated_dancers_equal_four_hand_written_ones_bit_for_bit(corpus):
    template = _TEMPLATE
    hand = "".join(
        f'dancer d_{k} at (1.5 * cos(360deg * ({k} - 1) / 4), 0, 1.5 * sin(360deg * ({k} - 1) / 4)) '
        f'facing {k} * 90deg {{\n  voice v {{ scale 8 follow take "61_03" 0s..8s rate 0.5 + {k} / 8 density 12/s '
        'jitter 0.2 }\n}\n' for k in range(1, 5))
    a = _render(_score(template, dur=4), corpus)
    b = _render(_score(hand, dur=4), corpus)
    assert list(a.dancers) == ["d_1", "d_2", "d_3", "d_4"] == list(b.dancers)
    assert format_dancers_bvh(a.dancers) == format_dancers_bvh(b.dancers)
    spots = np.array([m.root_positions[0, [0, 2]] for m in a.dancers.values()])
    np.testing.assert_allclose(np.linalg.norm(spots, axis=1), 1.5, atol=0.05)  # on the circle


def test_repeat_mistakes_are_check_errors():
    body = ' { voice v { follow take "61_01" 0s..9s } }\n'
    t = _BASE + "repeat i in 1..3 {\n  dancer d" + body + "}\n"
    assert f"{_at(t, 'dancer')}: dancer d in a repeat needs its copies named apart" in _errors(t)
    t = _BASE + "dancer d[i]" + body
    assert f"{_at(t, 'dancer')}: dancer d[i] outside a repeat" in _errors(t)
    t = _BASE + "repeat i in 1..2.5 {\n  dancer d[i]" + body + "}\n"
    assert f"{_at(t, '2.5')}: a repeat counts whole numbers" in _errors(t)
    t = _BASE + "let i = 2\nrepeat i in 1..2 {\n  dancer d[i]" + body + "}\n"
    assert _errors(t) == [f"{_at(t, 'let')}: let i has the name of a repeat's index"]


# ---- a scale that changes ------------------------------------------------------------------------

def _voice_events(result) -> dict:
    return {e.voice.name: e for e in result.voices}


def test_a_scale_change_takes_effect_at_the_first_event_at_or_after_it(corpus):
    body = 'dancer d {{ voice w {{ scale {scale} follow take "61_02" 0s..20s density 6/s jitter 0.3 }} }}\n'
    changing = _render(_score(body.format(scale="env(8 @ 0s -> 64 @ 5s, curve=step)"), dur=10), corpus)
    fixed = _render(_score(body.format(scale="8"), dur=10), corpus)
    ev = _voice_events(changing)
    short, long_ = ev["w@8"], ev["w@64"]
    assert short.voice.grain_frames == 8 and long_.voice.grain_frames == 64
    assert short.times.max() < 5 <= long_.times.min()
    # one schedule: together they are the events of the fixed-scale voice, jitter included
    one = _voice_events(fixed)["w"]
    np.testing.assert_array_equal(np.concatenate([short.times, long_.times]), one.times)
    first_long = one.times[one.times >= 5][0]
    assert long_.times[0] == first_long
    # the grains are the scale's: 64-frame corpus grains from 5 s on
    assert long_.grains is not None and long_.grains.max() < corpus.scale("64").start.shape[0]


def test_a_sequence_of_scales_alternates_event_by_event(corpus):
    text = _score('dancer d { voice w { scale seq(64, 8) follow take "61_02" 0s..20s density 4/s } }\n', dur=6)
    ev = _voice_events(_render(text, corpus))
    both = np.sort(np.concatenate([ev["w@64"].times, ev["w@8"].times]))
    np.testing.assert_array_equal(ev["w@64"].times, both[0::2])
    np.testing.assert_array_equal(ev["w@8"].times, both[1::2])


def test_scale_value_mistakes_are_check_errors():
    base = "corpus default\nduration 10s\n"
    src = 'follow take "61_01" 0s..9s'
    t = base + f"dancer d {{ voice v {{ scale seq(8, 12) {src} density 8/s }} }}\n"
    assert _errors(t) == [f"{_at(t, 'seq(')}: the corpus has no scale 12"]
    t = base + f"dancer d {{ voice v {{ scale ramp(8 -> 64) {src} }} }}\n"
    assert _errors(t) == [f"{_at(t, 'scale')}: voice d.v changes its scale, so its events need a rate in time"]
    t = base + f"dancer d {{ voice v {{ scale seq(8, 64) {src} overlap 2 }} }}\n"
    assert _errors(t) == [f"{_at(t, '2 }')}: voice d.v changes its scale, so its events need a rate in time"]
    t = base + f"dancer d {{\n  voice v {{ scale seq(8, 64) {src} density 8/s }}\n  voice w {{ scale 8 source v }}\n}}\n"
    assert _errors(t) == [f"{_at(t, 'v }')}: voice d.v changes its scale, so it cannot be followed"]
    # a constant is a scale like any other: `scale 4 * 16` is scale 64
    p = check_text(base + f"dancer d {{ voice v {{ scale 4 * 16 {src} }} }}\n", salsa_catalog())
    assert p.voice("d.v").scale == "64"


# ---- the documentation's examples render ---------------------------------------------------------

def _doc_examples():
    from test_score_docs import EXAMPLES, _complete

    words = ("delay(", "section ", "repeat ", "cos(", "scale env(", "scale seq(")
    return [(line, body if kind == "score" else _complete(kind, body))
            for kind, body, line in EXAMPLES if any(w in body for w in words)]


@pytest.mark.parametrize("line,text", _doc_examples(), ids=lambda x: f"line{x}" if isinstance(x, int) else "")
def test_the_composing_examples_of_the_docs_render(corpus, line, text):
    result = render(score_from_text(text), corpus, duration=3)
    assert result.stats.events > 0
    for m in result.dancers.values():
        assert m.num_frames == 150 and np.all(np.isfinite(m.root_positions))
