"""``gdance fmt``: canonical printing, comments kept, and parse(print(tree)) == tree."""

from __future__ import annotations

import re
from dataclasses import fields as _fields
from itertools import pairwise

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.score import ast, format_score, parse
from engine.score.format import WIDTH, blank_runs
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
def test_indentation_spacing_and_blank_runs_do_not_matter_and_comments_stay(path):
    text = path.read_text(encoding="utf-8")
    # every line moved to odd indentation with spaces at its end, each blank line tripled, CRLF line ends
    messy = "\r\n".join(" " * (i % 5) + line.strip() + "  " if line.strip() else "\r\n\r\n"
                         for i, line in enumerate(text.splitlines()))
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


# ---- the composer's layout ----------------------------------------------------------------------


_CALLS = (ast.Ramp, ast.Env, ast.Seq, ast.Uniform, ast.Gauss, ast.Brown, ast.Lfo, ast.Interpolate, ast.Offset,
          ast.Mix, ast.Follow, ast.Walk)


def _pairs(a, b):
    """Corresponding nodes of two equal trees, depth first."""
    yield a, b
    for f in _fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, ast.Node):
            yield from _pairs(x, y)
        elif isinstance(x, tuple):
            for u, v in zip(x, y):
                if isinstance(u, ast.Node):
                    yield from _pairs(u, v)
                elif isinstance(u, tuple):
                    for p, q in zip(u, v):
                        if isinstance(p, ast.Node):
                            yield from _pairs(p, q)


def _bodies(a, b):
    """Corresponding statement lists of two equal trees: the file's, each block's."""
    for x, y in _pairs(a, b):
        items = getattr(x, "items", None) if isinstance(x, ast.Score) else getattr(x, "body", None)
        if isinstance(items, tuple) and items and all(isinstance(i, ast.Node) for i in items):
            yield items, (y.items if isinstance(y, ast.Score) else y.body)


def assert_layout_kept(text: str) -> str:
    """fmt keeps the tree, is idempotent, and keeps the composer's layout: calls written over
    several lines stay over several lines, comments stay standalone or trailing, in order, each
    blank stretch between statements stays one blank line, no line is longer than WIDTH
    (comments aside) unless nothing on it can be broken."""
    tree = parse(text)
    out = format_score(tree)
    again = parse(out)
    assert again == tree, out
    assert format_score(again) == out, "fmt twice differs from fmt once"
    assert "\n\n\n" not in out and not out.startswith("\n")
    assert [c.text for c in again.comments] == [c.text for c in tree.comments]
    for i, (c, d) in enumerate(zip(tree.comments, again.comments)):
        if c.standalone:
            assert d.standalone, f"comment {c.text!r} was put after code"
        elif d.standalone:  # only where a trailing comment already took the printed line
            before = again.comments[i - 1] if i else None
            assert before is not None and not before.standalone and before.line == d.line - 1, d
    for a, b in _pairs(tree, again):
        if isinstance(a, _CALLS) and a.pos.line < a.pos.end_line:
            assert b.pos.line < b.pos.end_line, f"{type(a).__name__} at line {a.pos.line} was joined onto one line"
    src_comments = {c.line for c in tree.comments}
    out_comments = {c.line for c in again.comments}
    for items, printed in _bodies(tree, again):
        for (p, q), (p2, q2) in zip(pairwise(items), pairwise(printed)):
            if blank_runs(p.pos.end_line, q.pos.line, src_comments):
                assert blank_runs(p2.pos.end_line, q2.pos.line, out_comments), f"blank line lost before line {q.pos.line}"
    for line in out.splitlines():
        code = line.split("  #")[0] if "#" in line else line
        assert len(code) <= WIDTH or "(" not in code.strip()[1:], f"too long: {line}"
    return out


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scores_keep_their_layout(path):
    assert_layout_kept(path.read_text(encoding="utf-8"))


_WRITTEN = """fps 50
duration 20s
# the gain

let swell = env(0 @ 0s ->     # silence
                1 @ 4s ->     # in
                0 @ 8s)       # out
dancer d {
  voice a { follow take "61_01" 0s..20s }


  voice v {
    follow take "61_01" 0s..20s
      rate 2   # faster
      loop
    gain 0.5 * lfo(sine,
                   0.2/s, 0..1)

    # paragraph two
    resolve match k=4
       taboo=2s   # no repeats
    window tukey(alpha=0.5,
      floor=0.1)
  }
  mix a=0.5,   # half
      v
}
"""

_PRINTED = """fps 50
duration 20s
# the gain

let swell = env(
  0 @ 0s ->  # silence
  1 @ 4s ->  # in
  0 @ 8s  # out
)

dancer d {
  voice a { follow take "61_01" 0s..20s }

  voice v {
    follow take "61_01" 0s..20s
      rate 2  # faster
      loop
    gain 0.5 * lfo(
      sine,
      0.2/s,
      0..1
    )

    # paragraph two
    resolve match
      k=4
      taboo=2s  # no repeats
    window tukey(
      floor=0.1,
      alpha=0.5
    )
  }

  mix a=0.5,  # half
    v
}
"""


def test_calls_over_several_lines_stay_one_argument_per_line_with_their_comments():
    assert format_score(parse(_WRITTEN)) == _PRINTED
    assert assert_layout_kept(_WRITTEN) == _PRINTED
    assert format_score(parse(_PRINTED)) == _PRINTED


def test_a_call_on_one_line_stays_on_one_line_and_blank_runs_become_one():
    text = "fps 50\n\n\n\nlet a = env(0 @ 0s -> 1 @ 4s)  # rise\n# then\nlet b = 2\n"
    assert format_score(parse(text)) == "fps 50\n\nlet a = env(0 @ 0s -> 1 @ 4s)  # rise\n# then\nlet b = 2\n"


def test_lines_longer_than_the_width_are_broken_at_their_calls():
    items = ", ".join(str(i) for i in range(40))
    text = f"dancer d {{\n  voice v {{\n    follow take \"a\"\n    gain lfo(sine, seq({items}, order=random), 0..1)\n" \
           "  }\n}\n"
    out = assert_layout_kept(text)
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= WIDTH
    assert lines[3:6] == ["    gain lfo(", "      sine,", "      seq("] and lines[-5:-2] == ["      ),", "      0..1", "    )"]
    assert "        order=random" in lines and "        39," in lines
    short = "let x = seq(1, 2, 3)\n"
    assert format_score(parse(short)) == short
    # a line without a call to break stays as it is
    long_name = "x" * 120
    assert format_score(parse(f"let {long_name} = 1\n")) == f"let {long_name} = 1\n"


def test_two_comments_that_land_on_one_printed_line_are_not_strung_together():
    text = "let a = 1 +  # one\n  2  # two\n"
    out = assert_layout_kept(text)
    assert out == "let a = 1 + 2  # one\n# two\n"


def test_a_formatted_score_renders_the_same_bits(corpus, tmp_path):
    """The composer's layout and fmt's print of it are the same score: the same BVH bytes."""
    from engine.api import render_result, score_from_text
    from engine.rendering.output import write_output

    written = _WRITTEN.replace("duration 20s\n", "duration 20s\nscale 8\nseed 3\n")
    printed = format_score(parse(written))
    assert printed != written
    out = []
    for name, text in (("written", written), ("printed", printed)):
        r = render_result(score_from_text(text, path=str(SCORES / f"{name}.gds")), corpus, duration=3)
        (path,) = write_output(tmp_path / f"{name}.bvh", r.dancers)
        out.append(path.read_bytes())
    assert out[0] == out[1] and len(out[0]) > 1000


def _break_lines(text: str, picks: list[int]) -> str:
    """``text`` with line breaks put after some commas and opening brackets (outside strings)."""
    parts = re.split(r'("(?:[^"\\\n]|\\.)*")', text)
    spots = [(i, m.end()) for i in range(0, len(parts), 2) for m in re.finditer(r"[(,]", parts[i])]
    if not spots:
        return text
    chosen = sorted({spots[p % len(spots)] for p in picks}, reverse=True)
    for i, at in chosen:
        parts[i] = parts[i][:at] + "\n   " + parts[i][at:]
    return "".join(parts)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scores, st.lists(st.integers(0, 10 ** 6), min_size=1, max_size=6))
def test_any_layout_of_line_breaks_formats_to_a_fixed_point_of_the_same_tree(tree, picks):
    text = _break_lines(format_score(tree), picks)
    once = format_score(parse(text))
    assert parse(once) == tree, once
    assert format_score(parse(once)) == once, once
