"""Checking a score's meaning against a corpus catalog, and the voice programs it resolves to."""

from __future__ import annotations

import math

import numpy as np
import pytest

from corpus.catalog import Catalog, ScaleInfo, TakeInfo
from corpus.errors import GdanceError
from engine.score import signals as S
from engine.score import (DecodeSpec, FollowSource, InterpolateSource, MatchSpec, OffsetSource, PointSource,
                          ScoreError, VoiceSource, WalkSource, catalog_for, check_text, load, load_text)
from score_support import salsa_catalog

HEAD = "corpus default\nfps 50\nduration 60s\nseed 1\ntempo 120\n"


def program(text: str, catalog=None, path="t.gds", read=None):
    return check_text(text, catalog or salsa_catalog(), path=path, read=read)


def errors(text: str, catalog=None, path="t.gds", read=None) -> list:
    with pytest.raises(ScoreError) as info:
        program(text, catalog, path, read)
    assert info.value.exit_code == 1
    return info.value.diagnostics


def one_voice(body: str, head: str = HEAD, dancer: str = "") -> str:
    return f"{head}dancer d at (0, 0, 0) {{\n{dancer}\n  voice v {{\n{body}\n  }}\n}}\n"


def at(t: float, sig) -> float:
    return float(sig.evaluate(np.array([t]), np.random.default_rng(0))[0])


# ---- programs ---------------------------------------------------------------------------------

def test_units_are_resolved_to_seconds_per_second_and_degrees():
    p = program(HEAD + """
let beat = 1 beats
dancer d at (1, 2, 3) facing 1rad {
  voice a { scale 8 follow take "61_01" 100 frames..20s hop 250ms }
  voice b { scale 8 follow take "61_02" at 2 beats hop 3 frames }
  voice c { scale 8 walk from take "61_03" @ 0.1min density 2/beat }
  voice e { scale 8 source origin hop beat * 2 }
}
""")
    d = p.dancers[0]
    assert [at(0, s) for s in d.position] == [1, 2, 3] and at(0, d.facing) == pytest.approx(math.degrees(1))
    a, b, c, e = d.voices
    assert a.source.start == 2.0 and a.source.end == 20.0 and at(0, a.density) == 4.0
    assert b.source.at == 1.0 and at(0, b.density) == pytest.approx(50 / 3)
    assert isinstance(c.source.origin, PointSource) and c.source.origin.time == 6.0 and at(0, c.density) == 4.0
    assert at(0, e.density) == 1.0 and p.tempo == 120 and p.fps == 50 and p.duration == 60 and p.seed == 1


def test_defaults_and_layered_settings():
    p = program(HEAD + """
scale 8
jitter 0.25
dancer d {
  density 10/s
  window tukey(alpha=0.3)
  voice a { follow take "61_01" }
  voice b { follow take "61_02" 0s..30s  overlap 2  gain 0.5  resolve decode  scale 64 }
}
dancer e { voice c { source take "61_03" @ 1s } }
""")
    a, b = p.dancers[0].voices
    (c,) = p.dancers[1].voices
    assert a.scale == "8" and a.grain_frames == 8 and a.latent_dim == 16 and at(0, a.jitter) == 0.25
    assert at(0, a.density) == 10 and a.rate_from == "density" and a.window.family == "tukey"
    assert at(0, a.window.params["alpha"]) == 0.3 and at(0, a.window.params["floor"]) == 0.05
    assert isinstance(a.resolve, MatchSpec) and at(0, a.resolve.k) == 8 and at(0, a.gain) == 1
    assert a.source.start == 0 and a.source.end == pytest.approx(salsa_catalog().takes["61_01"].duration)
    # b: overlap 2 of a 64-frame grain at 50 fps = one grain per 0.64 s
    assert b.scale == "64" and at(0, b.density) == pytest.approx(2 / 1.28) and b.rate_from == "overlap"
    assert isinstance(b.resolve, DecodeSpec) and at(0, b.gain) == 0.5
    # c: no rate anywhere: overlap 4 of an 8-frame grain; the default window
    assert c.rate_from == "default" and at(0, c.density) == pytest.approx(4 / 0.16)
    assert c.window.family == "hann" and at(0, c.window.params["floor"]) == 0.05
    np.testing.assert_allclose(c.window.shape(8, floor=0.05), c.window.shape(8, floor=0.05)[::-1])


def test_sources_resolve_into_spec_trees_and_voice_order():
    p = program(HEAD + """
scale 8
let home = take "61_07" @ 12s
dancer lead { voice phrase { follow take "61_03" 10s..28s rate 0.5 at 2s loop  offset ramp(0 -> 2) } }
dancer d {
  voice c = extrapolate(a, b, 0.5)
  voice b { walk from lead.phrase step 0.3 limit 2 smooth velocity }
  voice a { walk from home }
  voice x { source offset(c, [1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2]) }
  mix c, x=0.5
}
""")
    phrase = p.voice("lead.phrase")
    assert isinstance(phrase.source, OffsetSource)
    f = phrase.source.source
    assert isinstance(f, FollowSource) and (f.take, f.start, f.end, f.at, f.loop) == ("61_03", 10, 28, 2, True)
    assert at(0, f.rate) == 0.5 and at(60, phrase.source.amount) == 2
    c = p.voice("d.c")
    assert isinstance(c.source, InterpolateSource) and c.source.written_as == "extrapolate"
    assert at(0, c.source.t) == 1.5  # extrapolate(a, b, x) = interpolate(a, b, 1 + x)
    assert [s.voice for s in (c.source.a, c.source.b)] == ["d.a", "d.b"]
    b = p.voice("d.b")
    assert isinstance(b.source, WalkSource) and b.source.smooth == "velocity"
    assert isinstance(b.source.origin, VoiceSource) and b.source.origin.voice == "lead.phrase"
    assert at(0, b.source.step) == 0.3 and at(0, b.source.limit) == 2
    a = p.voice("d.a")
    assert isinstance(a.source.origin, PointSource) and a.source.limit is None and at(0, a.source.step) == 0.5
    x = p.voice("d.x")
    assert isinstance(x.source.amount, tuple) and len(x.source.amount) == 16 and at(0, x.source.amount[15]) == 2
    order = list(p.voice_order)
    for before, after in [("lead.phrase", "d.b"), ("d.a", "d.c"), ("d.b", "d.c"), ("d.c", "d.x")]:
        assert order.index(before) < order.index(after)
    mix = {m.voice: at(0, m.weight) for m in p.dancers[1].mix}
    assert mix == {"c": 1.0, "x": 0.5}
    assert {m.voice for m in p.dancers[0].mix} == {"phrase"}  # no mix line: every voice


def test_match_options_targets_and_weights():
    p = program(one_voice('scale 8 follow take "61_01" resolve match k=3 radius=1.5 taboo=500ms join=0.2 '
                          'latent=2 target(speed_mean=0.8, extent=1) weights(extent=3) takes("61_01", "61_02")'))
    r = p.voices()[0].resolve
    assert [at(0, s) for s in (r.k, r.radius, r.taboo, r.join, r.latent)] == [3, 1.5, 0.5, 0.2, 2]
    assert {k: at(0, v) for k, v in r.targets.items()} == {"speed_mean": 0.8, "extent": 1}
    assert {k: at(0, v) for k, v in r.weights.items()} == {"speed_mean": 1, "extent": 3}
    assert r.takes == ("61_01", "61_02")


def test_unbounded_random_values_are_clipped_to_their_parameter_range():
    p = program(one_voice('scale 8 follow take "61_01" gain gauss(0.9, 5) jitter 0.1 * 2'))
    v = p.voices()[0]
    g = v.gain.evaluate(np.zeros(2000), np.random.default_rng(0))
    assert g.min() == 0 and g.max() == 1 and at(0, v.jitter) == 0.2


def test_midi_bindings_are_listed_with_what_they_move():
    p = program(HEAD + """
let knob = midi cc 1 -> 2..40/s curve exp default 10
dancer d at (midi cc 9 ch 2 -> -1..1, 0, 0) {
  scale 8
  density knob
  voice a { follow take "61_01" }
  voice b { follow take "61_02" gain (midi cc 7 -> 0..1 default 1) * 0.5 }
}
""")
    found = {(b.channel, b.cc): b.used_by for b in p.midi_bindings()}
    assert found == {(2, 9): ("d position x",), (1, 1): ("d.a", "d.b"), (1, 7): ("d.b",)}
    density = p.voice("d.a").density
    assert at(0, density) == 10
    assert density.evaluate(np.zeros(1), None, {(1, 1): 127}).tolist() == [40]


def test_corpus_line_and_override():
    p = program('corpus "corpora/other.h5"\nfps 50\nduration 1s\ndancer d { voice v { scale 8 source origin } }',
                path="/scores/x.gds")
    assert p.corpus == "/scores/corpora/other.h5"
    loaded = load_text('corpus default\nduration 1s\ndancer d { voice v { scale 8 source origin } }', "x.gds")
    from engine.score import compile_score
    assert compile_score(loaded, salsa_catalog(), corpus="mine.h5").corpus == "mine.h5"
    assert compile_score(loaded, salsa_catalog()).fps == 50  # fps defaults to the corpus's


def test_a_missing_corpus_file_is_reported_at_the_corpus_line(tmp_path):
    score = tmp_path / "s.gds"
    score.write_text('fps 50\ncorpus "nowhere.h5"\nduration 1s\n')
    with pytest.raises(ScoreError) as info:
        catalog_for(load(score))
    d = info.value.diagnostics[0]
    assert (d.line, d.column) == (2, 1) and "not found" in d.message and "nowhere.h5" in d.message
    with pytest.raises(GdanceError, match="not found"):
        catalog_for(load(score), corpus=str(tmp_path / "also-missing.h5"))


def test_a_one_scale_corpus_needs_no_scale_line():
    cat = Catalog(fps=50.0, scales={"16": ScaleInfo("16", 16, 4, 8)}, takes={"t": TakeInfo("t", 500, 50.0)})
    p = program('duration 5s\ndancer d { voice v { follow take "t" } }', catalog=cat)
    assert p.voices()[0].scale == "16"


# ---- includes -----------------------------------------------------------------------------------

def _files(files: dict):
    def read(path):
        import os
        key = os.path.normpath(path)
        if key not in files:
            raise FileNotFoundError(2, "No such file or directory")
        return files[key].encode()
    return read


def test_includes_are_relative_to_the_including_file_and_read_once():
    files = {
        "/s/main.gds": HEAD + 'include "lib/a.gds"\ninclude "lib/b.gds"\n'
                              'dancer d { voice v { scale 8 source origin gain x * y } }',
        "/s/lib/a.gds": 'let x = 0.5\ninclude "common.gds"',
        "/s/lib/b.gds": 'let y = 0.5\ninclude "common.gds"',
        "/s/lib/common.gds": "let z = 1",
    }
    loaded = load("/s/main.gds", read=_files(files))
    assert list(loaded.files) == ["/s/main.gds", "/s/lib/a.gds", "/s/lib/common.gds", "/s/lib/b.gds"]
    from engine.score import compile_score
    p = compile_score(loaded, salsa_catalog())
    assert at(0, p.voices()[0].gain) == 0.25


def test_include_cycles_and_missing_includes_are_errors():
    files = {"/s/a.gds": HEAD + 'include "b.gds"\ninclude "none.gds"\ndancer d { voice v { scale 8 source origin } }',
             "/s/b.gds": 'include "a.gds"\n'}
    with pytest.raises(ScoreError) as info:
        from engine.score import compile_score
        compile_score(load("/s/a.gds", read=_files(files)), salsa_catalog())
    msgs = [(d.path, d.line, d.message) for d in info.value.diagnostics]
    assert ("/s/b.gds", 1, "include cycle: a.gds -> b.gds -> a.gds") in msgs
    assert any(p == "/s/a.gds" and line == 7 and m.startswith('cannot include "none.gds"') for p, line, m in msgs)


def test_errors_in_included_files_name_those_files():
    files = {"/s/a.gds": HEAD + 'include "lib.gds"\ndancer d { voice v { scale 8 source origin gain g } }',
             "/s/lib.gds": "# a library\nlet g = ramp(0 -> 1, 5s..2s)\n"}
    from engine.score import compile_score
    with pytest.raises(ScoreError) as info:
        compile_score(load("/s/a.gds", read=_files(files)), salsa_catalog())
    d = info.value.diagnostics[0]
    assert (d.path, d.line, d.column) == ("/s/lib.gds", 2, 22) and "ends (2s) before it starts (5s)" in d.message
    assert d.source_line == "let g = ramp(0 -> 1, 5s..2s)"
    files["/s/lib.gds"] = "let g = (\n"
    with pytest.raises(ScoreError) as info:
        load("/s/a.gds", read=_files(files))
    assert info.value.exit_code == 2 and info.value.diagnostics[0].path == "/s/lib.gds"


# ---- meaning errors ------------------------------------------------------------------------------

V = 'scale 8 follow take "61_01" '


D1 = "dancer d { voice v { scale 8 source origin } }"


def _where(text: str, anchor: str | None) -> tuple[int, int]:
    """Line and column of ``anchor`` in ``text`` (at its "|" if it has one; None: 1:1)."""
    if anchor is None:
        return 1, 1
    bar = anchor.find("|")
    plain = anchor.replace("|", "")
    i = text.index(plain) + max(bar, 0)
    return text.count("\n", 0, i) + 1, i - text.rfind("\n", 0, i)


@pytest.mark.parametrize("text,anchor,message", [
    # header
    ("fps 5000\nduration 1s\n" + D1, "5000", "fps must be between 1 and 1000"),
    ("fps 50\nduration 0s\n" + D1, "0s", "duration must be greater than 0"),
    ("duration 25h\n" + D1, "25h", "at most 86400"),
    ("duration 1s seed 1.5\n" + D1, "1.5", "seed must be a whole number"),
    ("duration 4 beats\n" + D1, "4 beats", "'beats' needs a tempo"),
    ("duration ramp(1s -> 2s)\n" + D1, "ramp(1s", "must be a constant"),
    ("fps 50\n" + D1, None, "the score has no duration"),
    (HEAD + "fps 60\n" + D1, "fps 60", "fps is set twice"),
    (HEAD, None, "the score has no dancer"),
    # names
    (one_voice(V + "gain loud"), "loud", "unknown name 'loud'"),
    (one_voice("scale 16 source origin"), "scale 16", "unknown scale 16"),
    (one_voice('scale 8 follow take "61_08"'), 'follow take "61_08"', 'unknown take "61_08"'),
    (one_voice(V + "resolve match target(sped_mean=1)"), "sped_mean=|1", "unknown descriptor sped_mean"),
    (one_voice(V + 'resolve match takes("x")'), "match takes", 'unknown take "x" in takes'),
    (one_voice("scale 8 walk from nobody"), "nobody", "unknown voice or source 'nobody'"),
    (one_voice("scale 8 walk from lead.x"), "lead.x", "unknown dancer lead"),
    (one_voice("scale 8 walk from d.x"), "d.x", "dancer d has no voice x"),
    (HEAD + "let ramp2 = 1\nlet ramp = 2\n" + D1, "let ramp =", "is a keyword"),
    (HEAD + "let v = 1\n" + D1, "let v", "same name as voice d.v"),
    (HEAD + "let x = origin\ndancer d { voice v { scale 8 source origin gain x } }", "gain |x", "is a latent source"),
    (HEAD + "let x = 1\ndancer d { voice v { scale 8 walk from x } }", "from |x", "is a value, not a latent source"),
    # units
    (one_voice(V + "gain 2s"), "2s", "gain needs a plain number, but this is a time"),
    (one_voice(V + "hop 8/s"), "8/s", "a rate such as 8/s belongs in density"),
    (one_voice(V + "density 2s"), "2s", "a time between grains belongs in hop"),
    (one_voice(V + "gain 1s + 2/s"), "1s + 2/s", "mixes a time and a rate"),
    (one_voice(V + "gain 1 / ramp(-1 -> 1)"), "ramp(-1", "divides by something that can be 0"),
    # time ranges
    (one_voice('scale 8 follow take "61_01" 0s..40s'), "40s", "outside take 61_01 (0s..37.36s)"),
    (one_voice('scale 8 follow take "61_01" 5s..2s'), "5s..2s", "ends (2s) before it starts (5s)"),
    (one_voice('scale 64 follow take "61_01" 1s..2s'), "1s..2s", "shorter than one grain of scale 64 (1.28s)"),
    (one_voice(V + "gain ramp(0 -> 1, 10s..70s)"), "70s", "after the end of the score"),
    (one_voice(V + "gain env(0 @ 2s -> 1 @ 1s)"), "1s)", "must not go back in time"),
    (one_voice('scale 8 walk from take "61_01" @ 50s'), "50s", "outside take 61_01"),
    # value ranges
    (one_voice(V + "density ramp(0 -> 10)"), "ramp(0", "density must stay greater than 0"),
    (one_voice(V + "density 2000"), "2000", "density must be greater than 0 and at most 1000"),
    (one_voice(V + "jitter 1.5"), "1.5", "jitter must be between 0 and 1"),
    (one_voice(V + "gain uniform(0..2)"), "uniform(", "can reach 2"),
    (one_voice(V + "resolve match k=0"), "k=|0", "k must be between 1 and 1000"),
    (one_voice(V + "resolve match k=2.5"), "k=|2.5", "k must be a whole number"),
    (one_voice(V + "window hann(floor=1.5)"), "floor=|1.5", "floor"),
    (one_voice(V + "window rectangle(floor=0.1)"), "floor=|0.1", "window rectangle has no parameter floor"),
    (one_voice(V + "window gaussian(sigma=0)"), "sigma=|0", "sigma"),
    (one_voice(V + "gain seq(1, order=norepeat)"), "seq(", "needs at least two values"),
    (one_voice(V + "gain brown(ramp(0 -> 1)..1)"), "ramp(0 -> 1)..1", "brown's bounds must be constants"),
    (one_voice(V + "gain lfo(sine, ramp(1 -> 2), 0..1)"), "ramp(1 -> 2)", "lfo's rate must be a constant rate"),
    (one_voice(V + "gain midi cc 200 -> 0..1"), "200", "controller number must be a whole number 0..127"),
    (one_voice(V + "gain midi cc 1 ch 17 -> 0..1"), "17", "channel must be a whole number 1..16"),
    (one_voice(V + "gain midi cc 1 -> 0..1 default 3"), "default |3", "outside the controller's range"),
    (one_voice(V + "gain uniform(1..0)"), "1..0", "range goes down"),
    (one_voice(V + "gain ramp(0 -> 1, curve=exp(99))"), "99", "exp curvature must be between -50 and 50"),
    (one_voice(V + "gain ramp(0 -> 1, curve=step(0))"), "step(|0", "step count must be a whole number"),
    (one_voice(V + "gain seq(1, every=0.1ms)"), "0.1ms", "every must be at least 1ms"),
    # structure
    (one_voice(V + 'follow take "61_02"'), 'follow take "61_02"', "has two latent sources"),
    (one_voice("scale 8 gain 1"), "voice v", "voice d.v has no latent source"),
    (one_voice(V + "density 2/s hop 1s"), "hop 1s", "hop and density are both set here"),
    (one_voice(V + "offset 1 offset 2"), "offset 2", "two offset lines"),
    (one_voice("scale 8 source offset(origin, [1, 2])"), "[1, 2]", "has 2 values, but scale 8 has 16"),
    (HEAD + "dancer d { voice a { scale 8 source origin } voice a { scale 8 source origin } }",
     "voice a { scale 8 source origin } }", "two voices named a"),
    (HEAD + D1 + "\ndancer d { voice b { scale 8 source origin } }", "dancer d { voice b", "dancer d is defined twice"),
    (HEAD + "dancer d { }", "dancer d", "dancer d has no voices"),
    (HEAD + "dancer d { voice a { scale 8 source origin } mix a, b }", "a, |b", "dancer d has no voice b"),
    (HEAD + "dancer d { voice a { scale 8 source origin } mix a, a }", "a, |a", "in the mix twice"),
    (HEAD + "dancer d { voice a { scale 8 walk from a } }", "from |a", "follows itself"),
    (HEAD + "dancer d { voice a { scale 8 walk from b } voice b { scale 8 source interpolate(origin, a, 0.5) } }",
     "origin, |a", "voices follow each other in a circle: d.a -> d.b -> d.a"),
    (HEAD + "dancer d { voice a { scale 8 source origin } voice b { scale 64 walk from a } }", "from |a",
     "scale 64) follows d.a, whose scale is 8"),
    (HEAD + "let a = b\nlet b = a + 1\n" + D1, "let a", "in terms of itself"),
])
def test_meaning_errors(text, anchor, message):
    line, col = _where(text, anchor)
    diags = errors(text)
    hits = [d for d in diags if message in d.message]
    assert hits, [d.render() for d in diags]
    d = hits[0]
    assert (d.path, d.line, d.column) == ("t.gds", line, col), d.render()
    assert d.expected, d.render()
    rendered = d.render().splitlines()
    assert rendered[0] == f"t.gds:{line}:{col}: {d.message}"
    assert rendered[2].index("^") - 4 == col - 1


def test_all_problems_are_reported_in_order():
    diags = errors(one_voice(V + "gain 2 jitter 3 resolve match k=0"))
    assert [d.message.split(" ")[0] for d in diags] == ["gain", "jitter", "k"]
    assert [d.column for d in diags] == sorted(d.column for d in diags)


def test_deep_but_valid_expressions_check():
    p = program(one_voice(V + "gain " + "(" * 60 + "0.5" + ")" * 60 + " * " + " * ".join(["1"] * 150)))
    assert at(0, p.voices()[0].gain) == 0.5


def test_signals_from_the_same_score_and_seed_give_the_same_values():
    text = one_voice(V + "gain uniform(0..1) density seq(2, 4, 8, order=random, every=1s)")
    a, b = program(text).voices()[0], program(text).voices()[0]
    t = np.linspace(0, 10, 50)
    for sa, sb in [(a.gain, b.gain), (a.density, b.density)]:
        np.testing.assert_array_equal(sa.evaluate(t, np.random.default_rng(7)),
                                      sb.evaluate(t, np.random.default_rng(7)))
    assert isinstance(a.gain, S.Uniform)
