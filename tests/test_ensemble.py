"""Groups of dancers (``group NAME N { ... }``, docs/ensembles.md), from the rendered output.

Real renders on the embedded corpus. What is checked, each on the members' events and frames:

* cohesion: members' latent targets stay within the cohesion radius of the group's centre
  (the mean of the members' targets at each event): the 99th percentile and the maximum of
  their distances are below it, with a spread strong enough that the median is near it;
* alignment: the mean pairwise cosine of the members' latent velocities rises with alignment
  (about 0, 0.2 and 1 at alignment 0, 0.5 and 1);
* separation: at spread 0 in unison, separation 0 makes every member play the same grains,
  separation 1 makes no two members' grain sequences equal;
* unison at spread 0: every member renders the same frames bit for bit, up to its spot;
* canon: member k plays the phrase of member 1 (k - 1) steps later;
* a group whose flock is bound to a MIDI knob (unison -> chaos), played live and recorded,
  replays from the recorded MIDI file byte-identically and equals the live take;
* block invariance of a flocking group; bad input gets check errors with file:line:col.
"""

from __future__ import annotations

import numpy as np
import pytest

import engine
from corpus.latent_units import latent_units
from engine.cli.main import main
from engine.rendering.controllers import write_midi_file
from engine.rendering.offline import render_program
from engine.rendering.stream import StreamRender
from engine.score import ScoreError, check_text
from engine.score.format import format_score
from engine.score.parser import parse
from score_support import salsa_catalog


def group_score(flock: str, n: int = 8, around: str = 'take "61_03" @ 10s', mode: str = "unison",
                seconds: float = 20, place: str = "circle radius 3", extra: str = "") -> str:
    return f"""corpus default
fps 50
duration {seconds}s
seed 5
scale 8
root in place

group g {n} {{
  place {place}
  around {around}
  {flock}
  {mode}
  density 20/s
  voice v {{ resolve match k=4 }}
  {extra}
}}
"""


def member_events(text: str, corpus):
    """The program, and each member's events (``VoiceEvents``) in member order."""
    program = engine.score_from_text(text)
    result = render_program(program, corpus)
    by_dancer = {ev.voice.dancer: ev for ev in result.voices}
    return program, result, [by_dancer[d.name] for d in program.dancers]


def targets(events, corpus) -> np.ndarray:
    """``(N, E, D)`` the members' latent targets in latent units (every member has the same event times)."""
    assert all(np.array_equal(ev.times, events[0].times) for ev in events)
    return np.stack([ev.z for ev in events]) / latent_units(corpus)["8"]


def test_members_stay_within_the_cohesion_radius_of_the_group_centre(corpus):
    _, _, events = member_events(group_score("cohesion 1\n  spread 4\n  alignment 0\n  separation 0"), corpus)
    z = targets(events, corpus)
    dist = np.linalg.norm(z - z.mean(axis=0), axis=-1)
    p50, p99, top = np.percentile(dist, [50, 99, 100])
    assert p99 <= 1.0 and top <= 1.0  # measured: p50 0.82, p95 0.86, p99 0.88, max 0.89
    assert p50 > 0.5  # the spread pushes them out: the radius is what holds them


def mean_pairwise_cosine(z: np.ndarray) -> float:
    v = np.diff(z, axis=1)
    u = v / np.linalg.norm(v, axis=-1, keepdims=True)
    n = u.shape[0]
    return float(np.mean([np.sum(u[i] * u[j], axis=-1).mean() for i in range(n) for j in range(i + 1, n)]))


def test_the_members_latent_velocities_agree_more_with_more_alignment(corpus):
    cos = [mean_pairwise_cosine(targets(member_events(group_score(
        f"cohesion 3\n  spread 2\n  alignment {a}\n  separation 0"), corpus)[2], corpus)) for a in (0, 0.5, 1)]
    assert cos[0] < cos[1] < cos[2]  # measured 0.004, 0.22, 1.0
    assert abs(cos[0]) < 0.1 and cos[2] > 0.99


@pytest.mark.parametrize("separation", [0, 1])
def test_with_separation_no_two_members_play_the_same_grains(corpus, separation):
    _, _, events = member_events(group_score(f"spread 0\n  separation {separation}",
                                             around='follow take "61_03" 2s..28s loop'), corpus)
    grains = [ev.grains for ev in events]
    equal = [np.array_equal(grains[i], grains[j]) for i in range(8) for j in range(i + 1, 8)]
    assert all(equal) if separation == 0 else not any(equal)


def test_unison_at_spread_0_renders_every_member_identically_up_to_its_spot(corpus):
    text = group_score("spread 0\n  separation 0", n=6, around='follow take "61_05" 0s..20s loop',
                       place="line from (-3, 0) to (3, 0)", seconds=8)
    text = text.replace("density 20/s", "density 14/s\n  jitter 0.5")  # shared random streams in unison
    program = engine.score_from_text(text)
    dancers = render_program(program, corpus).dancers
    first = dancers["g_1"]
    for k, d in enumerate(program.dancers):
        m = dancers[d.name]
        assert np.array_equal(m.rotations, first.rotations)
        assert np.array_equal(m.root_positions[:, 1], first.root_positions[:, 1])
        assert np.allclose(m.root_positions[:, 0], -3 + 1.2 * k) and np.all(m.root_positions[:, 2] == 0)
    free = engine.score_from_text(text.replace("  unison\n", "\n"))  # own random streams: they differ
    other = render_program(free, corpus).dancers
    assert not np.array_equal(other["g_2"].rotations, other["g_1"].rotations)


def test_canon_plays_the_phrase_step_after_step(corpus):
    text = group_score("spread 0\n  separation 0", n=3, around='follow take "61_05" 0s..20s loop',
                       mode="canon 1s", place="line from (-2, 0) to (2, 0)", seconds=6)
    dancers = render_program(engine.score_from_text(text), corpus).dancers
    lag = 50  # 1 s at 50 fps

    def err(a, b):
        return float(np.abs(a.rotations[:, 1:] - b.rotations[:, 1:]).mean())

    a, b, c = dancers["g_1"].rotations, dancers["g_2"].rotations, dancers["g_3"].rotations
    late = np.abs(b[lag + 50:, 1:] - a[50:-lag, 1:]).mean()     # member 2 one step after member 1
    later = np.abs(c[2 * lag + 50:, 1:] - a[50:-2 * lag, 1:]).mean()
    together = np.abs(b[lag + 50:, 1:] - a[lag + 50:, 1:]).mean()  # the same moment: different moves
    assert late < 0.25 * together and later < 0.25 * together
    assert err(dancers["g_1"], dancers["g_1"]) == 0


KNOB = """corpus default
fps 50
duration 3s
seed 9
scale 8

group g 4 {
  place circle radius 1.5 facing center
  around follow take "61_03" 2s..28s loop
  spread midi cc 1 -> 0..3 default 0
  alignment midi cc 1 -> 1..0 default 1
  separation midi cc 1 -> 0..1 default 0
  unison
  density 20/s

  voice v { resolve match k=4 }
}
"""


def test_a_group_on_a_knob_replays_from_its_recorded_take_byte_identically(corpus, tmp_path):
    score = tmp_path / "knob.gds"
    score.write_text(KNOB)
    program = engine.load_score(score)
    perf = engine.Performance(program, corpus, block=4)
    changes = {f: min(127, 9 * i) for i, f in enumerate(range(20, 150, 9))}  # unison -> chaos
    while not perf.done:
        if perf.frame in changes:
            perf.set_controller(1, 1, changes[perf.frame])
        perf.next_frame()
    take = write_midi_file(tmp_path / "take.mid", perf.timeline, 50.0, duration=3.0)
    outs = []
    for name in ("a.bvh", "b.bvh"):
        assert main(["render", str(score), "-o", str(tmp_path / name), "--no-progress", "--midi-file", str(take)]) == 0
        outs.append((tmp_path / name).read_bytes())
    assert outs[0] == outs[1]
    live = dict(zip([d.name for d in program.dancers], perf.motions()))
    from engine.rendering.controllers import read_midi_file

    offline = render_program(program, corpus, controllers=read_midi_file(take, 50.0)).dancers
    for name, m in live.items():
        assert np.array_equal(m.rotations, offline[name].rotations)
        assert np.array_equal(m.root_positions, offline[name].root_positions)
    still = render_program(program, corpus).dancers  # the knob did something: unison without it
    assert np.array_equal(still["g_1"].rotations[:, 1:], still["g_2"].rotations[:, 1:])  # (facings differ)
    assert not np.array_equal(offline["g_1"].rotations[:, 1:], offline["g_2"].rotations[:, 1:])


def test_a_flocking_group_renders_the_same_bits_in_any_blocks(corpus):
    program = engine.score_from_text(group_score("cohesion 1.5\n  spread ramp(0 -> 3)\n  separation 0.5",
                                                 around='follow take "61_03" 2s..28s loop', mode="canon 0.2s",
                                                 seconds=2, n=5, extra="root travel\n  stage cohesion 1.5\n"
                                                 "  stage alignment uniform(0..1, every=0.3s)"))
    whole = render_program(program, corpus).dancers
    s = StreamRender(program, corpus, program.seed, program.duration)
    parts: dict = {d.name: [] for d in program.dancers}
    rng = np.random.default_rng(1)
    while not s.done:
        _, frames = s.advance(int(rng.integers(1, 12)))
        for name, f in frames.items():
            parts[name].append(f)
    for name, m in whole.items():
        assert np.array_equal(np.concatenate([r for _, r in parts[name]]), m.rotations)
        assert np.array_equal(np.concatenate([p for p, _ in parts[name]]), m.root_positions)


# ---- checking ------------------------------------------------------------------------------

HEAD = "corpus default\nduration 10s\nscale 8\n"


def errors(text: str) -> list[str]:
    with pytest.raises(ScoreError) as info:
        check_text(text, salsa_catalog(), path="t.gds")
    return [f"{d.path}:{d.line}:{d.column}: {d.message}" + (f" | {d.expected}" if d.expected else "")
            for d in info.value.diagnostics]


@pytest.mark.parametrize("n, what", [("0", "got 0"), ("65", "got 65"), ("1e9", "got 1000000000"),
                                     ("2.5", "whole number")])
def test_a_group_of_no_or_absurdly_many_members_is_an_error_at_its_size(n, what):
    errs = errors(HEAD + f'group g {n} {{ voice v {{ follow take "61_03" }} }}\n')
    assert len(errs) == 1 and errs[0].startswith("t.gds:4:9: ") and what in errs[0]


def test_an_override_of_a_member_the_group_has_not_is_an_error_with_a_suggestion():
    errs = errors(HEAD + 'group chorus 8 {\n  voice v { follow take "61_03" }\n  member 9 { density 4/s }\n}\n')
    assert errs == ["t.gds:6:3: group chorus has no member 9: it has 8 members (chorus_1 .. chorus_8) | "
                    "a member 1..8 (did you mean member 8?)"]


def test_an_unknown_source_to_flock_around_is_an_error_at_its_place_once():
    errs = errors(HEAD + 'group g 8 {\n  around follow take "61_99"\n  voice v {}\n}\n')
    assert len(errs) == 1 and errs[0].startswith('t.gds:5:10: unknown take "61_99"')
    errs = errors(HEAD + 'group g 3 {\n  around lead.phrase\n  voice v {}\n}\n')
    assert len(errs) == 1 and errs[0].startswith("t.gds:5:10: unknown dancer lead")


def test_other_group_mistakes_are_errors_at_their_place():
    errs = errors(HEAD + 'group g 3 {\n  place at (0, 0, 0), (1, 0, 0)\n  alignment 2\n  voice v {}\n}\n')
    assert errs[0].startswith("t.gds:5:3: place at gives 2 spots for the 3 members of group g")
    assert errs[1].startswith("t.gds:6:13: alignment must be between 0 and 1, got 2")
    assert any("voice g_1.v has no latent source" in e and "around SOURCE" in e for e in errs)
    errs = errors(HEAD + 'dancer g_2 { voice v { follow take "61_03" } }\n'
                  'group g 3 { voice v { follow take "61_03" } }\n')
    assert errs == ["t.gds:5:1: group g's member g_2 has the name of another dancer | distinct dancer names "
                    "(dancer g_2 at t.gds:4)"]


def test_members_are_dancers_with_their_overrides():
    p = check_text(HEAD + 'group c 4 {\n  place grid 2 spacing 2 facing 30deg\n  density 10/s\n'
                   '  voice v { follow take "61_03" }\n  member 2 at (5, 0, 5) { hop 50ms }\n'
                   '  member 3 { voice v { follow take "61_05" } voice w { follow take "61_01" } }\n}\n',
                   salsa_catalog(), path="t.gds")
    names = [d.name for d in p.dancers]
    assert names == ["c_1", "c_2", "c_3", "c_4"] and [g.name for g in p.groups] == ["c"]
    spots = [tuple(s.value for s in d.position) for d in p.dancers]
    assert spots == [(-1.0, 0.0, 1.0), (5.0, 0.0, 5.0), (-1.0, 0.0, -1.0), (1.0, 0.0, -1.0)]
    assert p.dancers[1].voices[0].density.value == 20.0 and p.dancers[0].voices[0].density.value == 10.0
    assert [v.name for v in p.dancers[2].voices] == ["v", "w"]
    assert p.dancers[2].voices[0].source.source.take == "61_05"
    assert all(d.facing.value == 30.0 for d in p.dancers)


def test_the_shipped_ensemble_formats_back_to_itself():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "scores" / "ensemble.gds").read_text()
    tree = parse(text)
    assert format_score(tree) == text and parse(format_score(tree)) == tree


def _doc_examples() -> list[tuple[int, str]]:
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "ensembles.md").read_text()
    return [(text.count("\n", 0, m.start()) + 1, m.group(1))
            for m in re.finditer(r"^```gds\n(.*?)^```", text, re.S | re.M)]


@pytest.mark.parametrize("line, text", _doc_examples(), ids=lambda x: str(x) if isinstance(x, int) else "")
def test_every_example_of_the_ensembles_page_checks_formats_and_renders(line, text, corpus):
    assert parse(format_score(parse(text))) == parse(text)
    program = engine.score_from_text(text)
    assert program.groups
    dancers = render_program(program, corpus, duration=1.0).dancers
    assert len(dancers) == len(program.dancers) >= 3 and all(m.num_frames == 50 for m in dancers.values())


def test_a_canon_around_a_voice_reads_it_step_after_step(corpus):
    text = """corpus default
fps 50
duration 3s
seed 2
scale 8
root in place

dancer lead at (0, 0, 0) {
  voice phrase { follow take "61_03" 2s..28s loop resolve match k=4 density 20/s }
}

group echo 3 {
  place line from (-2, -2) to (2, -2)
  around lead.phrase
  canon 0.5s
  spread 0
  separation 0
  density 20/s
  voice v { resolve match k=4 }
}
"""
    result = render_program(engine.score_from_text(text), corpus)
    ev = {e.voice.dancer: e for e in result.voices}
    lead = ev["lead"]
    for k in range(3):
        e = ev[f"echo_{k + 1}"]
        # the lead's latest target at or before t - k x 0.5 s (its first one before it starts)
        idx = np.searchsorted(lead.times, np.maximum(e.times - 0.5 * k + 1e-9, 0.0), side="right") - 1
        assert np.array_equal(e.z, lead.z[idx])
    assert not np.array_equal(ev["echo_2"].z, ev["echo_1"].z)


STAGE = """corpus default
fps 50
duration 20s
seed 4
scale 8

group g 6 {
  place circle radius 1
  around follow take "61_10" 0s..19s loop
  root travel
  STAGE
  spread 1
  density 20/s
  voice v { resolve match k=4 }
}
"""


def floor_flock(stage: str, corpus) -> tuple[float, float]:
    """(largest floor distance of a member from the group's centre, mean pairwise cosine of
    the members' floor velocities over 0.2 s steps) of STAGE with ``stage``."""
    dancers = render_program(engine.score_from_text(STAGE.replace("STAGE", stage)), corpus).dancers
    xz = np.stack([m.root_positions[:, [0, 2]] for m in dancers.values()], axis=1)
    r = np.linalg.norm(xz - xz.mean(axis=1, keepdims=True), axis=-1)
    v = np.diff(xz[::10], axis=0)
    u = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    n = u.shape[1]
    return float(r.max()), float(np.mean([np.sum(u[:, i] * u[:, j], -1).mean()
                                          for i in range(n) for j in range(i + 1, n)]))


def test_on_the_floor_a_group_keeps_together_and_travels_alike(corpus):
    free_r, free_cos = floor_flock("", corpus)            # measured: 1.20, 0.94
    half_r, half_cos = floor_flock("stage alignment 0.5", corpus)
    rigid_r, rigid_cos = floor_flock("stage alignment 1", corpus)
    close_r, _ = floor_flock("stage cohesion 1.1", corpus)
    assert free_cos < half_cos < rigid_cos and rigid_cos > 0.999
    assert free_r > 1.15 and abs(rigid_r - 1.0) < 1e-3  # fully aligned: the circle travels as one
    assert close_r <= 1.1 < free_r


def test_stage_separation_is_not_a_setting_the_personal_space_is():
    errs = errors(HEAD + 'group g 3 {\n  stage separation 1\n  voice v { follow take "61_03" }\n}\n')
    assert len(errs) == 1 and errs[0].startswith("t.gds:5:3: stage separation is not a setting of a group")


def test_formations_place_and_turn_the_members():
    def spots(place: str, n: int = 4):
        p = check_text(HEAD + f'group g {n} {{\n  place {place}\n  voice v {{ follow take "61_03" }}\n}}\n',
                       salsa_catalog(), path="t.gds")
        return (np.array([[s.value for s in d.position] for d in p.dancers]),
                np.array([d.facing.value for d in p.dancers]))

    xyz, facing = spots("circle radius 2 center (1, -1) facing center")
    assert np.allclose(xyz, [[1, 0, 1], [3, 0, -1], [1, 0, -3], [-1, 0, -1]])
    # facing 0 faces +z; each member faces the circle's centre
    toward = np.stack([np.sin(np.radians(facing)), np.cos(np.radians(facing))], axis=1)
    assert np.allclose(toward, -(xyz[:, [0, 2]] - [1, -1]) / 2)
    xyz, facing = spots("line from (-3, 2) to (3, 2) facing out", n=3)
    assert np.allclose(xyz, [[-3, 0, 2], [0, 0, 2], [3, 0, 2]]) and np.allclose(facing, [-90, 0, 90])
    a, _ = spots("scatter (-4..4, -3..3)", n=12)
    b, _ = spots("scatter (-4..4, -3..3)", n=12)
    d = np.linalg.norm(a[:, None, [0, 2]] - a[None, :, [0, 2]], axis=-1) + np.eye(12) * 9
    assert np.array_equal(a, b) and d.min() >= 0.6 and np.all(np.abs(a[:, 0]) <= 4) and np.all(np.abs(a[:, 2]) <= 3)
    xyz, _ = spots("at (0, 0, 0), (1, 0.5, 2)", n=2)
    assert np.allclose(xyz, [[0, 0, 0], [1, 0.5, 2]])
