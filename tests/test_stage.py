"""The stage, from the output side: dancers go where the score says, hold formations, keep apart.

Real renders on the embedded default corpus. What is checked:

* a spot that moves (a position ramp) moves the hip by exactly the ramp: `root in place` puts
  the hip on the spot, `root travel` adds the take's own travel to it (the constant-position
  render plus the ramp);
* a facing ramp turns the root heading by its amount (and, travelling, the travel with it); a
  MIDI-bound facing turns the dancer after the controller moves and not before, and a live
  performance turning dancers equals the offline render of its changes;
* four dancers on a circle, in place, stay on their spots for 60 s; tethered dancers stay
  within their radius (a ramped one too) without moving faster than the corpus's own hips;
* no two dancers of a shipped score come closer than twice the body radius; a crowd of
  dancers whose spots overlap and cross is kept apart; `personal space off` lets them meet;
* a score using all of this renders the same bits in one block and in any partition;
* `gdance check` finds the new statements' mistakes at their line and column; `gdance fmt`
  prints them canonically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from score_support import salsa_catalog

from corpus import quat
from engine.api import render, score_from_text
from engine.rendering.controllers import ControllerTimeline
from engine.rendering.offline import render_program
from engine.rendering.stage import BODY_RADIUS, DEFAULT_TETHER
from engine.score import ScoreError, check_text, format_score, parse

ROOT = Path(__file__).resolve().parents[1]
SCORES = sorted((ROOT / "scores").glob("*.gds"))
FPS = 50
VOICE = 'voice v { scale 8 follow take "61_09" 2s..40s resolve match k=1 overlap 2 }'


@pytest.fixture(scope="module")
def corpus_hip_speed(corpus) -> float:
    """The fastest the corpus's own hips move on the floor (units/s, frame to frame)."""
    fastest = 0.0
    for take in corpus.take_names:
        xz = corpus.motion(take).root_positions[:, [0, 2]].astype(np.float64)
        fastest = max(fastest, float(np.linalg.norm(np.diff(xz, axis=0), axis=1).max() * corpus.fps))
    return fastest


def score(dancers: str, duration: str = "21s", header: str = "") -> str:
    return f"corpus default\nfps {FPS}\nduration {duration}\nseed 3\n{header}\n{dancers}\n"


def solo(corpus, placement: str, root: str, duration: str = "21s", voice: str = VOICE, controllers=None):
    text = score(f"dancer a {placement} {{\n  {root}\n  {voice}\n}}", duration)
    return render(text, corpus, controllers=controllers)["a"]


def hip(m) -> np.ndarray:
    return m.root_positions[:, [0, 2]].astype(np.float64)


def heading_change(new, old) -> np.ndarray:
    """Per frame: the yaw (radians) that turns ``old``'s root rotation into ``new``'s."""
    q = quat.multiply(new.rotations[:, 0].astype(np.float64), quat.conjugate(old.rotations[:, 0].astype(np.float64)))
    return quat.yaw(q)


def closest(dancers: dict) -> float:
    names = list(dancers)
    return min(float(np.linalg.norm(hip(dancers[a]) - hip(dancers[b]), axis=1).min())
               for i, a in enumerate(names) for b in names[i + 1:])


def times(n: int) -> np.ndarray:
    return np.arange(n) / FPS


def ramp(t: np.ndarray, a: float, b: float, t0: float, t1: float) -> np.ndarray:
    return a + (b - a) * np.clip((t - t0) / (t1 - t0), 0, 1)


# ---- position and facing, at every frame ----------------------------------------------------------

def test_a_position_ramp_in_place_moves_the_hip_by_exactly_the_ramp(corpus):
    moving = solo(corpus, "at (ramp(-1 -> 1, 0s..20s), 0, 0)", "root in place")
    still = solo(corpus, "at (-1, 0, 0)", "root in place")
    t = times(moving.num_frames)
    diff = hip(moving) - hip(still)
    assert np.allclose(diff[:, 0], ramp(t, 0, 2, 0, 20), atol=1e-6) and np.allclose(diff[:, 1], 0, atol=1e-6)
    assert np.allclose(diff[t >= 20, 0], 2.0, atol=1e-6)  # after the ramp: exactly 2 further
    # in place: the hip is on its spot, every frame
    assert np.allclose(hip(moving), np.stack([ramp(t, -1, 1, 0, 20), 0 * t], axis=1), atol=1e-6)
    # the body moves the same: only the root is carried
    assert np.array_equal(moving.rotations, still.rotations)


def test_a_position_ramp_travelling_adds_the_ramp_to_the_takes_own_travel(corpus):
    moving = solo(corpus, "at (ramp(-1 -> 1, 0s..20s), 0, 0)", "root travel")
    still = solo(corpus, "at (-1, 0, 0)", "root travel")
    t = times(moving.num_frames)
    travel = hip(still) - [-1.0, 0.0]
    assert np.linalg.norm(travel, axis=1).max() > 0.3  # the take really travels
    expected = hip(still) + np.stack([ramp(t, 0, 2, 0, 20), 0 * t], axis=1)
    assert np.allclose(hip(moving), expected, atol=1e-5)
    assert np.allclose(hip(moving)[t >= 20] - hip(still)[t >= 20], [2.0, 0.0], atol=1e-5)


def test_a_facing_ramp_turns_the_heading_by_its_amount_and_the_travel_with_it(corpus):
    turning = solo(corpus, "at (0, 0, 0) facing ramp(0 -> 90deg, 2s..12s)", "root travel", duration="14s")
    straight = solo(corpus, "at (0, 0, 0)", "root travel", duration="14s")
    t = times(turning.num_frames)
    amount = np.radians(ramp(t, 0, 90, 2, 12))
    assert np.allclose(heading_change(turning, straight), amount, atol=1e-5)
    # each frame's step of travel is the straight render's step turned by the facing then
    steps_turned = np.diff(hip(turning), axis=0)
    steps = np.diff(hip(straight), axis=0)
    c, s = np.cos(amount[:-1]), np.sin(amount[:-1])
    # yaw about +y: (x, z) -> (x cos + z sin, -x sin + z cos)
    expected = np.stack([steps[:, 0] * c + steps[:, 1] * s, -steps[:, 0] * s + steps[:, 1] * c], axis=1)
    assert np.allclose(steps_turned, expected, atol=2e-6)
    assert np.array_equal(hip(turning)[t <= 2], hip(straight)[t <= 2])


def test_a_midi_facing_turns_the_dancer_when_the_controller_moves_and_not_before(corpus):
    placement = "at (0, 0, 0) facing midi cc 10 -> 0deg..180deg default 0deg"
    tl = ControllerTimeline([(3.0, 1, 10, 127)])
    moved = solo(corpus, placement, "root travel", duration="6s", controllers=tl)
    still = solo(corpus, placement, "root travel", duration="6s")
    t = times(moved.num_frames)
    before, after = t < 3.0, t >= 3.0
    assert np.array_equal(moved.rotations[before], still.rotations[before])
    assert np.array_equal(moved.root_positions[before], still.root_positions[before])
    turn = np.abs(np.angle(np.exp(1j * heading_change(moved, still)[after])))
    assert np.allclose(turn, np.pi, atol=1e-5)
    # and the travel after the change goes the other way
    a = np.diff(hip(moved)[after], axis=0)
    b = np.diff(hip(still)[after], axis=0)
    assert np.allclose(a, -b, atol=2e-6)


# ---- root modes -----------------------------------------------------------------------------------

def test_four_dancers_on_a_circle_facing_the_centre_stay_on_their_spots(corpus):
    spots = {"north": (0, 1.5, 180), "east": (1.5, 0, -90), "south": (0, -1.5, 0), "west": (-1.5, 0, 90)}
    takes = {"north": "61_01", "east": "61_05", "south": "61_09", "west": "61_13"}
    body = "\n".join(
        f'dancer {n} at ({x}, 0, {z}) facing {f}deg {{\n  root in place\n'
        f'  voice v {{ scale 8 follow take "{takes[n]}" 1s..26s loop resolve match k=2 overlap 2 }}\n}}'
        for n, (x, z, f) in spots.items())
    dancers = render(score(body, "60s"), corpus)
    for n, (x, z, _) in spots.items():
        m = dancers[n]
        assert m.num_frames == 60 * FPS
        assert np.linalg.norm(hip(m) - [x, z], axis=1).max() < 1e-3, n
    assert closest(dancers) > 2.0  # the formation held


@pytest.mark.parametrize("radius", ["0.3", "ramp(0.15 -> 0.6, 2s..28s)"])
def test_tethered_dancers_stay_within_their_radius_without_sliding(corpus, corpus_hip_speed, radius):
    m = solo(corpus, "at (0.5, 0, -0.5)", f"root tether {radius}", duration="30s",
             voice='voice v { scale 8 follow take "61_09" 2s..40s resolve match k=1 overlap 4 }')
    free = solo(corpus, "at (0.5, 0, -0.5)", "root travel", duration="30s",
                voice='voice v { scale 8 follow take "61_09" 2s..40s resolve match k=1 overlap 4 }')
    t = times(m.num_frames)
    allowed = 0.3 if radius == "0.3" else ramp(t, 0.15, 0.6, 2, 28)
    away = np.linalg.norm(hip(m) - [0.5, -0.5], axis=1)
    assert np.all(away <= allowed + 1e-6)
    assert np.linalg.norm(hip(free) - [0.5, -0.5], axis=1).max() > 3 * 0.3  # the take alone goes further
    assert away.max() > 0.6 * (0.3 if radius == "0.3" else 0.15)  # the tether lets the take move
    speed = np.linalg.norm(np.diff(hip(m), axis=0), axis=1) * FPS
    assert speed.max() <= corpus_hip_speed
    assert np.array_equal(m.rotations, free.rotations)  # the body moves the same


def test_the_default_is_a_tether_of_half_the_figure_height(corpus, height):
    text = score(f"dancer a at (0, 0, 0) {{\n  {VOICE}\n}}", "30s")
    m = render(text, corpus)["a"]
    explicit = render(text.replace("  voice", f"  root tether {DEFAULT_TETHER * height!r}\n  voice"), corpus)["a"]
    assert np.array_equal(m.root_positions, explicit.root_positions)
    assert np.linalg.norm(hip(m), axis=1).max() < DEFAULT_TETHER * height


# ---- personal space -------------------------------------------------------------------------------

@pytest.mark.parametrize("path", [p for p in SCORES if p.read_text().count("\ndancer ") > 1], ids=lambda p: p.stem)
def test_no_two_dancers_of_a_shipped_score_come_closer_than_the_minimum_distance(corpus, height, path):
    result = render_program(score_from_text(path.read_text(), path=path), corpus)
    assert closest(result.dancers) >= 2 * BODY_RADIUS * height


#: Four dancers, three on nearly one spot and one crossing through them, in every root mode, with a
#: ramped, an oscillating and a MIDI-bound facing; ``DX``, ``DZ``: the fourth one's spot.
CROWD = """
dancer a at (0, 0, 0) { root travel  voice v { scale 8 follow take "61_03" 2s..20s resolve match k=1 overlap 2 } }
dancer b at (0.1, 0, 0.05) { root in place  voice v { scale 8 follow take "61_05" 2s..20s resolve match k=1 overlap 2 } }
dancer c at (ramp(-1.5 -> 1.5, 0s..5s), 0, 0.02) facing lfo(sine, 0.5/s, -90..90deg) {
  root tether ramp(0.1 -> 0.8)
  voice v { scale 8 walk from take "61_07" @ 12s step 0.2 limit 2 resolve decode density 12/s }
}
dancer d at (DX, 0, DZ) facing midi cc 10 -> 0deg..360deg default 0deg {
  voice v { scale 8 follow take "61_10" 1s..19s resolve match k=2 overlap 2 }
}
"""


def crowd_timeline() -> ControllerTimeline:
    return ControllerTimeline([(0.5 + 0.37 * k, 1, 10, (k * 41) % 128) for k in range(12)])


def test_a_crowd_whose_spots_overlap_and_cross_is_kept_apart(corpus):
    text = score(CROWD.replace("DX", "0.2").replace("DZ", "-0.1"), "6s", "personal space 0.35")
    dancers = render(text, corpus, controllers=crowd_timeline())
    assert closest(dancers) >= 0.7
    apart = render(text.replace("personal space 0.35", "personal space off"), corpus, controllers=crowd_timeline())
    assert closest(apart) < 0.2  # without personal space they meet
    # Continuous: no hip jumps where dancers meet (resolving a contact in one step would move
    # a hip 0.35 in a frame, 17 units/s); squeezed out of a crowd they move fast, but smoothly.
    for n, m in dancers.items():
        speed = np.linalg.norm(np.diff(hip(m), axis=0), axis=1) * FPS
        assert speed.max() < 3.5, n


def _streamed(program, corpus, sizes, duration, controllers):
    from engine.rendering.stream import StreamRender

    s = StreamRender(program, corpus, program.seed, duration, controllers)
    parts: dict[str, list] = {d.name: [] for d in program.dancers}
    i = 0
    while not s.done:
        _, frames = s.advance(int(sizes[min(i, len(sizes) - 1)]))
        for name, f in frames.items():
            parts[name].append(f)
        i += 1
    return {n: (np.concatenate([p for p, _ in v]), np.concatenate([r for _, r in v])) for n, v in parts.items()}


def test_a_score_using_all_of_the_stage_renders_the_same_bits_in_any_partition(corpus):
    crowd = CROWD.replace("DX", "uniform(-0.2..0.2, every=1s)").replace("DZ", "brown(-0.2..0.2, step=0.002)")
    program = score_from_text(score(crowd, "6s", "personal space 0.35").replace("fps 50", "fps 60"))
    tl = crowd_timeline()
    offline = render_program(program, corpus, controllers=tl).dancers
    rng = np.random.default_rng(5)
    for what, sizes in {"1-frame blocks, then 7": [1] * 60 + [7], "random sizes": rng.integers(1, 40, 200)}.items():
        got = _streamed(program, corpus, sizes, program.duration, tl)
        for name, m in offline.items():
            pos, rot = got[name]
            assert np.array_equal(pos, m.root_positions), f"{name}: root differs ({what})"
            assert np.array_equal(rot, m.rotations), f"{name}: rotations differ ({what})"
    # a snapshot taken mid-way and restored renders the rest the same
    from engine.rendering.stream import StreamRender

    s = StreamRender(program, corpus, program.seed, program.duration, tl)
    s.advance(97)
    snap = s.snapshot()
    _, first = s.advance(50)
    s.restore(snap)
    _, again = s.advance(50)
    for name in first:
        assert np.array_equal(first[name][0], again[name][0]) and np.array_equal(first[name][1], again[name][1])


# ---- gdance check and gdance fmt ------------------------------------------------------------------

def _problems(text: str) -> list[str]:
    with pytest.raises(ScoreError) as e:
        check_text(text, salsa_catalog())
    return [f"{d.line}:{d.column}: {d.message}" for d in e.value.diagnostics]


def test_check_reads_the_new_statements():
    text = score("root in place\ndancer a at (0, 0, 0) {\n  root tether ramp(0.2 -> 1)\n  " + VOICE
                 + "\n}\ndancer b {\n  " + VOICE + "\n}", header="personal space 0.4")
    program = check_text(text, salsa_catalog())
    assert program.personal_space == 0.4
    a, b = program.dancers
    assert a.root.mode == "tether" and a.root.radius.bounds() == (0.2, 1.0)
    assert b.root.mode == "in place"  # the top-level root is every dancer's default
    assert check_text(score(f"dancer a {{ {VOICE} }}", header="personal space off"),
                      salsa_catalog()).personal_space == 0.0
    default = check_text(score(f"dancer a {{ {VOICE} }}"), salsa_catalog())
    assert default.personal_space is None and default.dancers[0].root.mode == "tether"
    assert default.dancers[0].root.radius is None
    tl = check_text(score(f"dancer a {{ root tether midi cc 3 -> 0.1..1 {VOICE} }}"), salsa_catalog())
    assert any("a tether" in b.used_by for b in tl.midi_bindings())


def test_check_finds_mistakes_in_the_new_statements_at_their_place():
    text = score("dancer a {\n  root tether 2s\n  root travel\n  " + VOICE + "\n}\n"
                 "dancer b {\n  root tether ramp(0 -> 1)\n  " + VOICE + "\n}", header="personal space -1")
    got = _problems(text)
    assert "5:16: personal space must be greater than 0 and at most 100, got -1" in got
    assert "7:15: tether radius needs a plain number, but this is a time" in got
    assert "8:3: dancer a has two root lines" in got
    assert any(p.startswith("12:15: tether radius must stay greater than 0") for p in got)
    assert _problems(score(f"dancer a {{ {VOICE} }}", header="personal space ramp(0.1 -> 1)")) == [
        "5:16: personal space must be a constant"]
    twice = _problems(score(f"dancer a {{ {VOICE} }}", header="personal space 0.3\npersonal space off"))
    assert twice == ["6:1: personal space is set twice"]
    with pytest.raises(ScoreError) as e:
        parse("dancer a { voice v { root travel follow take \"61_01\" } }")
    assert e.value.diagnostics[0].column == 22
    with pytest.raises(ScoreError) as e:
        parse("dancer a { root around }")
    assert "travel" in e.value.diagnostics[0].expected and "tether" in e.value.diagnostics[0].expected


def test_fmt_prints_the_new_statements_canonically():
    messy = ('personal   space   .5\nroot  in\n place\ndancer a at ( 0,0,0 ) { root tether ramp( 0.2->1 ) '
             'voice v { follow take "61_01" } }\ndancer b { root travel voice v { follow take "61_01" } }\n')
    out = format_score(parse(messy))
    assert out == ('personal space 0.5\n\nroot in place\n\n'
                   'dancer a at (0, 0, 0) {\n  root tether ramp(0.2 -> 1)\n\n  voice v { follow take "61_01" }\n}\n\n'
                   'dancer b {\n  root travel\n\n  voice v { follow take "61_01" }\n}\n')
    assert parse(out) == parse(messy)
    assert format_score(parse("personal space off\n")) == "personal space off\n"


# ---- the examples of docs/score-language.md -------------------------------------------------------

def _doc_score(name: str) -> str:
    import re

    text = (ROOT / "docs" / "score-language.md").read_text(encoding="utf-8")
    return next(b for b in re.findall(r"^```gds\n(.*?)^```", text, re.DOTALL | re.MULTILINE) if f"dancer {name} " in b)


def test_the_wanderer_of_the_docs_crosses_the_stage(corpus):
    m = render(_doc_score("wanderer"), corpus)["wanderer"]
    x = hip(m)[:, 0]
    assert x[0] < -2.4 and x[-1] > 2.4 and np.ptp(x) > 5.0


def test_the_crossing_dancers_of_the_docs_keep_their_personal_space(corpus):
    dancers = render(_doc_score("a"), corpus)
    assert closest(dancers) >= 0.8
    assert hip(dancers["a"])[-1, 0] > 1.4 and hip(dancers["b"])[-1, 0] < -1.4  # and they got past each other


def test_a_performance_turning_a_dancer_live_equals_the_offline_render_of_its_changes(corpus):
    import engine

    text = score("dancer a at (0, 0, 0) facing midi cc 10 -> -180deg..180deg default 0deg {\n  root travel\n  "
                 + VOICE + "\n}\ndancer b at (ramp(1 -> 0.2, 0s..3s), 0, 0) facing midi cc 10 -> 0deg..90deg {\n  "
                 + VOICE.replace("61_09\" 2s..40s", "61_04\" 2s..30s") + "\n}", "3s")
    program = score_from_text(text)
    perf = engine.Performance(program, corpus, block=4)
    changes = {f: (i * 53) % 128 for i, f in enumerate(range(7, 150, 11))}
    while not perf.done:
        if perf.frame in changes:
            perf.set_controller(1, 10, changes[perf.frame])
        perf.next_frame()
    offline = render_program(program, corpus, controllers=perf.timeline).dancers
    still = render_program(program, corpus).dancers
    for take, name in zip(perf.motions(), ["a", "b"]):
        assert np.array_equal(take.rotations, offline[name].rotations), name
        assert np.array_equal(take.root_positions, offline[name].root_positions), name
        assert not np.array_equal(take.rotations, still[name].rotations), name  # the changes turned it
