"""``gdance fmt``: canonical printing, comments kept, and parse(print(tree)) == tree."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.score import ast, format_score, parse
from engine.score.parser import KEYWORDS
from score_support import SCORES, shipped_scores

SHIPPED = shipped_scores() + sorted((SCORES / "lib").glob("*.gds"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scores_are_canonical_and_round_trip(path):
    text = path.read_text(encoding="utf-8")
    tree = parse(text, str(path))
    printed = format_score(tree)
    assert printed == text, "run: gdance fmt --write " + str(path)
    assert parse(printed) == tree


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_layout_does_not_matter_and_comments_stay(path):
    text = path.read_text(encoding="utf-8")
    # every line moved to odd indentation, blank lines everywhere, CRLF line ends
    messy = "\r\n\r\n".join(" " * (i % 5) + line.strip() for i, line in enumerate(text.splitlines()))
    tree = parse(messy)
    assert format_score(tree) == text
    assert len(tree.comments) == text.count("#") - sum(line.count('"#') for line in text.splitlines())


def test_canonical_form_details():
    messy = """
# heading
fps   50 duration 1min
let  x=(1+2)*3-(4-5)   # trailing
dancer d at(0,1,2)facing 90 deg{voice v{ scale 8 follow take "a"  1..2s
resolve match taboo=2s k=4   window hann ( floor = .05 )
gain -(x) hop 2beats density (midi cc 1 -> 2..40/s default 10) * 2 }
  # before the mix
mix v=0.5 }
"""
    expected = """# heading
fps 50
duration 1min

let x = (1 + 2) * 3 - (4 - 5)  # trailing

dancer d at (0, 1, 2) facing 90deg {
  voice v {
    scale 8
    follow take "a" 1..2s
    resolve match k=4 taboo=2s
    window hann(floor=0.05)
    gain -x
    hop 2 beats
    density (midi cc 1 -> 2..40/s default 10) * 2
  }

  # before the mix
  mix v=0.5
}
"""
    out = format_score(parse(messy))
    assert out == expected
    assert format_score(parse(out)) == out
    assert parse(out) == parse(messy)


def test_comments_at_block_ends_and_file_end_stay_inside():
    text = "dancer d {\n  voice v {\n    gain 1\n    density 2\n    # last in v\n  }\n  # last in d\n}\n# the end\n"
    assert format_score(parse(text)) == text


# ---- generated trees ----------------------------------------------------------------------------

_UNITS = [None, "s", "ms", "min", "h", "beats", "beat", "frames", "frame", "deg", "rad", "/s", "/min", "/beat"]
_RESERVED = set(KEYWORDS) | {"ms", "s", "min", "h", "beat", "beats", "frame", "frames", "deg", "rad"}

names = st.from_regex(r"[a-z_][a-z0-9_]{0,6}", fullmatch=True).filter(lambda n: n not in _RESERVED)
strings = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\r\n"), max_size=8)
floats = st.one_of(st.integers(-1000, 1000).map(float),
                   st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False),
                   st.sampled_from([0.05, 1e-7, 2.5e20, 0.1]))
numbers = st.builds(ast.Number, floats, st.sampled_from(_UNITS))
literal_numbers = st.builds(ast.Number, floats, st.sampled_from(_UNITS))
whole = st.integers(0, 127).map(lambda i: ast.Number(float(i)))


def _values_extend(v):
    rng = st.builds(ast.Range, v, v)
    curve = st.one_of(st.builds(ast.Curve, st.sampled_from(["linear", "sine", "exp", "step"])),
                      st.builds(ast.Curve, st.sampled_from(["exp", "step"]), v))
    every = st.none() | st.builds(ast.Every, st.none() | v)
    midi = st.builds(ast.Midi, whole, st.builds(ast.Range, literal_numbers, literal_numbers),
                     st.none() | whole, st.none() | curve, st.none() | literal_numbers)
    return st.one_of(
        st.builds(ast.BinOp, st.sampled_from("+-*/"), v, v),
        v.filter(lambda x: not isinstance(x, ast.Number)).map(ast.Neg),
        st.builds(ast.Ramp, v, v, st.none() | rng, st.none() | curve),
        st.builds(ast.Env, st.lists(st.builds(ast.Breakpoint, v, v), min_size=2, max_size=3).map(tuple),
                  st.none() | curve),
        st.builds(ast.Seq, st.lists(v, min_size=1, max_size=3).map(tuple),
                  st.none() | st.sampled_from(["cycle", "random", "norepeat"]), every),
        st.builds(ast.Uniform, rng, every),
        st.builds(ast.Gauss, v, v, every),
        st.builds(ast.Brown, rng, st.none() | v, st.none() | v, every),
        st.builds(ast.Lfo, st.sampled_from(["sine", "triangle", "saw", "square"]), v, rng, st.none() | v),
        midi,
    )


values = st.recursive(numbers | names.map(ast.Name), _values_extend, max_leaves=6)
amounts = values | st.lists(values, min_size=1, max_size=3).map(lambda xs: ast.Vector(tuple(xs)))


def _sources_extend(s):
    return st.one_of(
        st.builds(ast.Walk, s, st.none() | values, st.none() | values,
                  st.none() | st.sampled_from(["position", "velocity", "acceleration"])),
        st.builds(ast.Interpolate, s, s, values, st.booleans()),
        st.builds(ast.Offset, s, amounts),
    )


refs = st.builds(ast.Ref, names, st.none() | names)
follows = st.builds(ast.Follow, strings, st.none() | st.builds(ast.Range, values, values), st.none() | values,
                    st.none() | values, st.booleans())
sources = st.recursive(st.one_of(refs, st.builds(ast.Origin), st.builds(ast.Point, strings, values), follows),
                       _sources_extend, max_leaves=4)


def _unique_pairs(keys, vals):
    return st.lists(st.tuples(keys, vals), min_size=1, max_size=3, unique_by=lambda kv: kv[0]).map(tuple)


def _canonical(pairs, order):
    return tuple(sorted(pairs, key=lambda kv: order.index(kv[0])))


matches = st.builds(
    ast.Match,
    st.lists(st.tuples(st.sampled_from(["k", "radius", "taboo", "join", "latent"]), values), max_size=3,
             unique_by=lambda kv: kv[0]).map(lambda ps: _canonical(ps, ["k", "radius", "taboo", "join", "latent"])),
    st.none() | _unique_pairs(names, values), st.none() | _unique_pairs(names, values),
    st.none() | st.lists(strings, min_size=1, max_size=2).map(tuple))
windows = st.builds(
    ast.Window, st.sampled_from(["hann", "tukey", "triangle", "gaussian", "rectangle"]),
    st.lists(st.tuples(st.sampled_from(["floor", "alpha", "sigma"]), values), max_size=2,
             unique_by=lambda kv: kv[0]).map(lambda ps: _canonical(ps, ["floor", "alpha", "sigma"])))
settings_ = st.one_of(
    st.builds(ast.Setting, st.just("scale"), st.one_of(st.integers(0, 999).map(str), strings)),
    st.builds(ast.Setting, st.sampled_from(["density", "hop", "overlap", "jitter", "gain"]), values),
    st.builds(ast.Setting, st.just("window"), windows),
    st.builds(ast.Setting, st.just("resolve"), st.builds(ast.Decode) | matches),
)
voice_items = st.one_of(settings_, st.builds(ast.SourceStmt, sources), st.builds(ast.OffsetStmt, amounts))
voices = st.builds(ast.Voice, names, st.none() | sources, st.lists(voice_items, max_size=3).map(tuple))
mixes = st.builds(ast.Mix, st.lists(st.builds(ast.MixEntry, names, st.none() | values), min_size=1,
                                    max_size=3).map(tuple))
placements = st.builds(ast.Placement, values, values, values, st.none() | values)
dancers = st.builds(ast.Dancer, names, st.none() | placements,
                    st.lists(st.one_of(voices, mixes, settings_), max_size=3).map(tuple))
non_ref_sources = sources.filter(lambda s: not isinstance(s, ast.Ref))
items = st.one_of(
    st.builds(ast.Header, st.just("corpus"), st.none() | strings),
    st.builds(ast.Header, st.sampled_from(["fps", "duration", "seed", "tempo"]), values),
    st.builds(ast.Include, strings),
    st.builds(ast.Let, names, values | non_ref_sources),
    settings_,
    dancers,
)
scores = st.builds(ast.Score, st.lists(items, max_size=5).map(tuple))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scores)
def test_generated_trees_round_trip(tree):
    text = format_score(tree)
    again = parse(text)
    assert again == tree, text
    assert format_score(again) == text
