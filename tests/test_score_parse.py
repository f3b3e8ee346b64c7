"""Parsing scores into syntax trees, and syntax errors a person can read."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from engine.score import ast, parse
from engine.score.diagnostics import ScoreError
from engine.score.parser import MAX_DEPTH

# The score sketch of the starting design notes, as written there.
SKETCH = """
# scores/duet.gds
corpus default            # the embedded default corpus
fps 50
duration 60s
seed 7

dancer lead at (0, 0, 0) {
  voice phrase {
    scale 64                          # grain length: a model scale held by the corpus
    follow take "61_03" 10s..40s      # latent trajectory: encodings of consecutive grains
    offset ramp(0 -> 1.5, curve=exp)  # trajectory offset following
    resolve decode
    density 8/s  window hann(floor=0.05)
  }
}
dancer follow at (1.2, 0, 0) {
  voice a { follow take "61_05" 0s..30s  resolve match k=4 taboo=2s }
  voice b { walk from lead.phrase step 0.3 limit 2.0  resolve decode }
  voice mix = interpolate(a, b, ramp(0 -> 1, 20s..50s))     # > 1 or < 0 extrapolates
  density midi cc 1 -> 2..40/s default 10                  # a MIDI controller moves it live
}
"""


def syntax_error(text: str) -> ScoreError:
    with pytest.raises(ScoreError) as info:
        parse(text, "t.gds")
    assert info.value.exit_code == 2
    return info.value


def test_the_design_sketch_parses():
    score = parse(SKETCH, "duet.gds")
    headers = {h.key: h.value for h in score.items if isinstance(h, ast.Header)}
    assert headers["corpus"] is None and headers["fps"] == ast.Number(50) and headers["duration"] == ast.Number(60, "s")
    lead, follow = [i for i in score.items if isinstance(i, ast.Dancer)]
    assert lead.name == "lead" and follow.name == "follow" and follow.placement.x == ast.Number(1.2)
    phrase = lead.body[0]
    assert isinstance(phrase, ast.Voice) and phrase.name == "phrase"
    kinds = [type(s).__name__ if not isinstance(s, ast.Setting) else s.key for s in phrase.body]
    assert kinds == ["scale", "SourceStmt", "OffsetStmt", "resolve", "density", "window"]
    assert phrase.body[1].source == ast.Follow("61_03", ast.Range(ast.Number(10, "s"), ast.Number(40, "s")))
    assert phrase.body[2].amount == ast.Ramp(ast.Number(0), ast.Number(1.5), None, ast.Curve("exp"))
    assert phrase.body[5].value == ast.Window("hann", (("floor", ast.Number(0.05)),))
    a, b, mix, density = follow.body
    assert a.body[1].value == ast.Match((("k", ast.Number(4)), ("taboo", ast.Number(2, "s"))))
    assert b.body[0].source == ast.Walk(ast.Ref("phrase", "lead"), ast.Number(0.3), ast.Number(2.0))
    assert mix.name == "mix" and mix.source == ast.Interpolate(
        ast.Ref("a"), ast.Ref("b"), ast.Ramp(ast.Number(0), ast.Number(1), ast.Range(ast.Number(20, "s"),
                                                                                    ast.Number(50, "s"))))
    assert density.value == ast.Midi(ast.Number(1), ast.Range(ast.Number(2), ast.Number(40, "/s")),
                                     default=ast.Number(10))
    assert len(score.comments) == 7 and sum(c.standalone for c in score.comments) == 1


def _value(text: str):
    (let,) = parse(f"let x = {text}").items
    return let.value


@pytest.mark.parametrize("text,expected", [
    ("10s", ast.Number(10, "s")),
    ("120 ms", ast.Number(120, "ms")),
    ("2 beats", ast.Number(2, "beats")),
    ("6frames", ast.Number(6, "frames")),
    ("8/s", ast.Number(8, "/s")),
    ("90deg", ast.Number(90, "deg")),
    (".5", ast.Number(0.5)),
    ("1e-3", ast.Number(0.001)),
    ("-2s", ast.Number(-2, "s")),
    ("- -2", ast.Number(2)),
    ("-x", ast.Neg(ast.Name("x"))),
    ("a/speed", ast.BinOp("/", ast.Name("a"), ast.Name("speed"))),
    ("1 + 2 * 3", ast.BinOp("+", ast.Number(1), ast.BinOp("*", ast.Number(2), ast.Number(3)))),
    ("(1 + 2) * 3", ast.BinOp("*", ast.BinOp("+", ast.Number(1), ast.Number(2)), ast.Number(3))),
    ("1 - 2 - 3", ast.BinOp("-", ast.BinOp("-", ast.Number(1), ast.Number(2)), ast.Number(3))),
    ("seq(1, 2, order=norepeat, every=2 beats)",
     ast.Seq((ast.Number(1), ast.Number(2)), "norepeat", ast.Every(ast.Number(2, "beats")))),
    ("uniform(0..1, every=event)", ast.Uniform(ast.Range(ast.Number(0), ast.Number(1)), ast.Every(None))),
    ("brown(0..1, start=0.5, step=0.1)", ast.Brown(ast.Range(ast.Number(0), ast.Number(1)), ast.Number(0.1),
                                                   ast.Number(0.5))),
    ("env(0 @ 0s -> 1 @ 2s, curve=step(4))",
     ast.Env((ast.Breakpoint(ast.Number(0), ast.Number(0, "s")), ast.Breakpoint(ast.Number(1), ast.Number(2, "s"))),
             ast.Curve("step", ast.Number(4)))),
    ("lfo(saw, 2/s, -1..1, phase=0.25)", ast.Lfo("saw", ast.Number(2, "/s"), ast.Range(ast.Number(-1), ast.Number(1)),
                                                 ast.Number(0.25))),
    ("midi cc 1 ch 2 -> 2..40/s curve exp default 10",
     ast.Midi(ast.Number(1), ast.Range(ast.Number(2), ast.Number(40, "/s")), ast.Number(2), ast.Curve("exp"),
              ast.Number(10))),
    ("(midi cc 7 -> 0..1) * 2", ast.BinOp("*", ast.Midi(ast.Number(7), ast.Range(ast.Number(0), ast.Number(1))),
                                          ast.Number(2))),
])
def test_values(text, expected):
    assert _value(text) == expected


def test_sources_and_statements():
    score = parse("""
    let p = take "61_07" @ 12s
    let o = offset(interpolate(follow take "a" 1s..2s rate 2 at 3s loop, origin, 0.5), [1, 2])
    dancer d { voice v { walk from (extrapolate(p, q, 1)) step 0.1 limit 2 smooth acceleration
                         resolve match radius=1 k=2 target(extent=1) weights(extent=3) takes("x", "y") } }
    """)
    p, o, d = score.items
    assert p.value == ast.Point("61_07", ast.Number(12, "s"))
    interp = o.value.source
    assert interp.a == ast.Follow("a", ast.Range(ast.Number(1, "s"), ast.Number(2, "s")), ast.Number(2),
                                  ast.Number(3, "s"), True)
    assert interp.b == ast.Origin() and o.value.amount == ast.Vector((ast.Number(1), ast.Number(2)))
    walk, resolve = d.body[0].body
    assert walk.source.origin == ast.Interpolate(ast.Ref("p"), ast.Ref("q"), ast.Number(1), True)
    assert walk.source.smooth == "acceleration"
    m = resolve.value
    assert [k for k, _ in m.options] == ["k", "radius"]  # canonical order, whatever was written
    assert m.targets == (("extent", ast.Number(1)),) and m.takes == ("x", "y")


def test_keywords_are_names_where_no_keyword_fits():
    score = parse('dancer follow { voice step { walk from follow.step step 0.2 } voice take { source take "x" @ 1s } }')
    (d,) = score.items
    assert d.name == "follow" and [v.name for v in d.body] == ["step", "take"]
    assert d.body[0].body[0].source.origin == ast.Ref("step", "follow")


def test_comments_are_kept_with_their_lines():
    score = parse("# top\nfps 50  # trailing\n\n  # indented\nseed 1\n")
    assert [(c.line, c.text, c.standalone) for c in score.comments] == [
        (1, "# top", True), (2, "# trailing", False), (4, "# indented", True)]


def test_positions_are_lines_and_columns():
    score = parse("fps 50\n\ndancer d {\n  voice v { gain 0.5 }\n}\n", "p.gds")
    d = score.items[1]
    gain = d.body[0].body[0]
    assert (gain.pos.path, gain.pos.line, gain.pos.column) == ("p.gds", 4, 13)
    assert (gain.value.pos.line, gain.value.pos.column) == (4, 18)
    assert (d.pos.line, d.pos.end_line) == (3, 5)


def test_crlf_bom_and_tabs():
    score = parse(b"\xef\xbb\xbffps 50\r\n\tseed 2\r\n")
    assert [h.key for h in score.items] == ["fps", "seed"]


# ---- syntax errors ----------------------------------------------------------------------------

_LARK_NAMES = re.compile(r"\b(LPAR|RPAR|LBRACE|RBRACE|COMMA|__ANON_\d+|\$END|NAME|NUMBER|STRING|DOTTED_NAME|UNIT)\b")


@pytest.mark.parametrize("text,line,col,message,expected", [
    ("fps", 1, 4, "unexpected end of file", "a value"),
    ("fps 50\ndancer { }", 2, 8, "unexpected '{'", "a name"),
    ("let a = ramp(0 -> )", 1, 19, "unexpected ')'", "a value"),
    ("dancer d { voice v { scale 8 % } }", 1, 30, "unexpected character '%'", "a setting"),
    ("dancer d { voice v { follow take 61_03 } }", 1, 34, "unexpected number 61", 'a "quoted string"'),
    ("dancer d { voice v { resolve mach } }", 1, 30, "unexpected name 'mach'", "'match'"),
    ("dancer d { voice v { window hamming } }", 1, 29, "unexpected name 'hamming'", "'hann'"),
    ("let x = 1 +\n", 2, 1, "unexpected end of file", "a value"),
    ("dancer voice { voice { } }", 1, 22, "unexpected '{'", "a name"),
    ("gain 1 2", 1, 8, "unexpected number 2", "a setting"),
    ("dancer d { voice v { follow take \"a\" 1s..2s rate 2 rate 3 } }", 1, 52, "'rate' is given twice", None),
    ("seed 1e999", 1, 6, "too large", None),
    ("dancer d { voice v { gain ramp } }", 1, 32, "unexpected '}'", "'('"),
])
def test_syntax_errors_say_where_and_what_was_expected(text, line, col, message, expected):
    err = syntax_error(text)
    d = err.diagnostics[0]
    assert (d.path, d.line, d.column) == ("t.gds", line, col)
    assert message in d.message
    if expected is not None:
        assert d.expected and expected in d.expected
    rendered = err.render()
    first, src, caret = rendered.splitlines()[:3]
    assert first == f"t.gds:{line}:{col}: {d.message}"
    assert caret.index("^") - 4 == col - 1 and src.startswith("    ")
    assert not _LARK_NAMES.search(rendered), rendered
    assert str(err).startswith(f"t.gds:{line}:{col}: ")


def test_a_keyword_is_a_name_where_only_a_name_fits():
    (d,) = parse("dancer d { mix a, voice }").items
    assert [e.name for e in d.body[0].entries] == ["a", "voice"]


def test_invalid_utf8_is_located():
    err = syntax_error(b"fps 50\nseed \xff\xfe 3\n")
    d = err.diagnostics[0]
    assert (d.line, d.column) == (2, 6) and "invalid UTF-8 byte 0xff" in d.message and d.expected


def test_control_characters_are_shown_as_question_marks_under_an_aligned_caret():
    err = syntax_error("fps 50\n\tseed\x00 1")
    lines = err.render().splitlines()
    assert lines[0].startswith("t.gds:2:6: unexpected character U+0000")
    assert lines[1] == "     seed? 1" and lines[2].index("^") == lines[1].index("?")


def test_long_lines_are_cut_around_the_caret():
    err = syntax_error("let x = " + "1 + " * 100 + "%")
    src, caret = err.render().splitlines()[1:3]
    assert len(src) < 120 and src[caret.index("^")] == "%"


def test_nesting_is_limited():
    deep = "-(" * (MAX_DEPTH + 5) + "x" + ")" * (MAX_DEPTH + 5)
    err = syntax_error(f"let a = {deep}")
    assert "nested more than" in err.diagnostics[0].message
    parse("let a = " + "-(" * 50 + "x" + ")" * 50)  # deep enough for any real score


# ---- every mistake at once ----------------------------------------------------------------------

SIX = Path(__file__).parent / "data" / "six_mistakes.gds"


def test_six_different_mistakes_are_reported_in_one_run_each_where_it_is():
    err = syntax_error(SIX.read_text(encoding="utf-8"))
    got = [(d.line, d.column, d.message) for d in err.diagnostics]
    assert [(line, col) for line, col, _ in got] == [(10, 5), (11, 25), (15, 23), (16, 16), (20, 1), (21, 25)], got
    messages = [m for _, _, m in got]
    assert messages[0] == "unexpected name 'densty' (did you mean 'density'?)"
    assert messages[1] == "unexpected ')': lfo is written lfo(SHAPE, RATE, LO..HI [, phase=])"
    assert messages[2].startswith("unexpected ')': window is written window FAMILY")
    assert messages[3] == "unexpected character '%'"
    assert messages[4] == "unexpected 'dancer': the block 'dancer lead' opened at line 6 is not closed"
    assert messages[5] == "unexpected number 61"
    assert err.diagnostics[4].expected == "'}' to close the block 'dancer lead' (opened at 6:26)"
    rendered = err.render().splitlines()
    assert [ln for ln in rendered if ln.startswith("t.gds:")] == [f"t.gds:{a}:{b}: {m}" for a, b, m in got]
    for d in err.diagnostics:  # each has its caret under the column
        src, caret = d.detail_lines()[:2]
        assert caret.index("^") - 4 == d.column - 1 and src[4:] == SIX.read_text().splitlines()[d.line - 1]
    assert err.detail.endswith("(and 5 more errors)")


@pytest.mark.parametrize("text,line,col,message", [
    ("dancer d {\n  voice v { scale 8 }\n", 3, 1, "the block 'dancer d' opened at line 1 is not closed"),
    ("dancer d {\n  voice v {\n    gain 1\n", 4, 1,
     "the block 'voice v' opened at line 2 and the block 'dancer d' opened at line 1 are not closed"),
    ("let a = lfo(sine, 1/s, 0..1\nfps 50\n", 2, 1, "'lfo(' opened at line 1 is not closed"),
    ("dancer d { voice v { resolve match k=4 taboo=2s radus=1 } }", 1, 49, "(did you mean 'radius'?)"),
    ("fps 50\ndurration 10s\n", 2, 1, "(did you mean 'duration'?)"),
    ("let a = ramp(0, 1)", 1, 15, "ramp is written ramp(FROM -> TO [, START..END] [, curve=CURVE])"),
    ("let a = uniform(0, 1)", 1, 18, "uniform is written uniform(LO..HI [, every=event|TIME])"),
])
def test_messages_name_the_open_block_the_close_keyword_or_the_call(text, line, col, message):
    d = syntax_error(text).diagnostics[0]
    assert (d.line, d.column) == (line, col) and message in d.message, d.render()


def test_mistakes_after_the_first_are_found_in_every_part_of_the_file():
    text = "fps 50 %\nlet x = (1 +)\ndancer d {\n  voice v { gain 1 2 }\n  mix v=\n}\nseed 1e999\n"
    err = syntax_error(text)
    assert [(d.line, d.column) for d in err.diagnostics] == [(1, 8), (2, 13), (4, 20), (6, 1), (7, 6)], err.render()
    assert "too large" in err.diagnostics[-1].message


def test_a_mistake_is_reported_once_and_a_clean_file_still_parses_after_one():
    err = syntax_error("dancer d { voice v { densty 8/s 9 10 11 } }")
    assert len(err.diagnostics) == 1
    parse("dancer d { voice v { density 8/s } }")  # the recovery leaves nothing behind


def test_diagnostics_as_json_have_ranges():
    d = syntax_error("fps 50\ndancer d { voice v { densty 8/s } }").diagnostics[0]
    assert d.to_json() == {"file": "t.gds", "line": 2, "col": 22, "end_line": 2, "end_col": 28,
                           "severity": "error", "message": "unexpected name 'densty' (did you mean 'density'?)",
                           "hint": d.expected}


def test_the_grammar_cache_is_the_users_own_and_no_cache_parses_the_same(tmp_path):
    # Lark unpickles its cache, so it lives in the user's cache folder (mode 0700), not the
    # shared temp folder; a second process reads it; no folder means no cache, the same trees
    root = Path(__file__).resolve().parents[1]
    code = "import sys; from engine.score.parser import parse_file; print(repr(parse_file(sys.argv[1])))"

    def tree(cache: Path) -> str:
        r = subprocess.run([sys.executable, "-c", code, str(root / "scores" / "reconstruction.gds")], cwd=root,
                           env={**os.environ, "GDANCE_CACHE": str(cache)}, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        return r.stdout

    first = tree(tmp_path / "cache")
    folder = tmp_path / "cache" / "score"
    files = list(folder.iterdir())
    assert [f.name[:4] for f in files] == ["gds-"] and files[0].stat().st_size > 0  # no temporary left
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    written = files[0].stat().st_mtime_ns
    assert tree(tmp_path / "cache") == first
    assert files[0].stat().st_mtime_ns == written  # read, not built and written again
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    assert tree(blocked) == first  # the folder cannot be made: built without a cache
