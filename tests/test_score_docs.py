"""Every ```gds example in docs/score-language.md parses and checks clean.

Fragments are completed into the score the document shows under "Examples in this page";
complete scores are checked as they are, as if they sat in scores/ (so includes resolve).
"""

from __future__ import annotations

import re

import pytest

from engine.score import ast, check_text, format_score, parse
from test_score_format import assert_layout_kept
from score_support import DOC, SCORES, salsa_catalog

_BLOCK = re.compile(r"^```gds([^\n]*)\n(.*?)^```", re.S | re.M)

_WRAP = """corpus default
fps 50
duration 60s
seed 1
tempo 120
scale 8
{top}
dancer lead at (0, 0, 0) {{
  voice phrase {{ follow take "61_03" 0s..30s loop }}
}}

dancer d at (1, 0, 0) {{
  voice a {{ follow take "61_01" 0s..30s loop }}
  voice b {{ follow take "61_02" 0s..30s loop }}
{dancer}
  voice v {{
{source}{voice}
  }}
}}
"""
_DEFAULT_SOURCE = '    follow take "61_04" 0s..30s\n'


def _examples() -> list[tuple[str, str, int]]:
    text = DOC.read_text(encoding="utf-8")
    out = []
    for m in _BLOCK.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        out.append((m.group(1).strip() or "score", m.group(2), line))
    return out


EXAMPLES = _examples()


def _complete(kind: str, body: str) -> str:
    parts = {"top": "", "dancer": "", "voice": "", "source": ""}
    if kind == "value":
        parts["top"] = f"let example = {body.strip()}\n"
    elif kind in parts:
        parts[kind] = body
    else:
        raise AssertionError(f"unknown example kind {kind!r}")
    text = _WRAP.format(**parts)
    # voice v gets the default source unless the fragment gave it one
    tree = parse(text)
    d = next(i for i in tree.items if isinstance(i, ast.Dancer) and i.name == "d")
    v = next(i for i in d.body if isinstance(i, ast.Voice) and i.name == "v")
    if not any(isinstance(s, ast.SourceStmt) for s in v.body):
        text = _WRAP.format(**{**parts, "source": _DEFAULT_SOURCE})
    return text


def test_the_document_has_examples_of_every_kind():
    kinds = {k for k, _, _ in EXAMPLES}
    assert {"score", "voice", "dancer", "value", "top"} <= kinds
    assert len(EXAMPLES) >= 40


@pytest.mark.parametrize("kind,body,line", EXAMPLES, ids=[f"line{n}-{k}" for k, _, n in EXAMPLES])
def test_example_checks_clean(kind, body, line):
    text = body if kind == "score" else _complete(kind, body)
    program = check_text(text, salsa_catalog(), path=str(SCORES / f"doc-example-{line}.gds"))
    assert program.dancers


@pytest.mark.parametrize("kind,body,line", EXAMPLES, ids=[f"line{n}-{k}" for k, _, n in EXAMPLES])
def test_example_round_trips_through_fmt(kind, body, line):
    text = body if kind == "score" else _complete(kind, body)
    tree = parse(text)
    assert parse(format_score(tree)) == tree
    # fmt keeps the example's layout (calls over several lines, comments, blank lines), fits the
    # width, and fmt twice is fmt once
    assert_layout_kept(text)


_CONSTRUCTS = ["corpus", "fps", "duration", "seed", "tempo", "include", "let", "dancer", "facing", "voice",
               "scale", "density", "hop", "overlap", "jitter", "window", "gain", "resolve", "match", "decode",
               "target(", "weights(", "takes(", "taboo=", "join=", "radius=", "follow take", "@", "origin",
               "walk from", "smooth", "limit", "offset", "interpolate(", "extrapolate(", "mix", "ramp(", "env(",
               "seq(", "order=", "every=", "uniform(", "gauss(", "brown(", "lfo(", "midi cc", "curve", "beats",
               "frames", "ms", "/s", "deg", "loop", "rate", "tukey", "gaussian(", "triangle", "rectangle", "hann",
               "root tether", "root in place", "root travel", "personal space", "delay(", "section ", "repeat ",
               "cos(", ".start", "i.count"]


@pytest.mark.parametrize("construct", _CONSTRUCTS)
def test_every_construct_has_an_example(construct):
    assert any(construct in body for _, body, _ in EXAMPLES), f"no ```gds example uses {construct!r}"


def test_the_signature_table_is_the_one_the_checker_uses():
    from engine.score.signatures import SIGNATURES

    text = DOC.read_text(encoding="utf-8")
    for name, written in SIGNATURES.items():
        cell = written.replace("|", "\\|")  # a | inside a table cell is written \|
        assert f"| `{name}` | `{cell}` |" in text, f"docs/score-language.md lacks the signature of {name}"


def test_the_editor_grammar_knows_every_keyword_and_reads_the_shipped_scores():
    import json

    from engine.score.parser import KEYWORDS
    from score_support import ROOT, shipped_scores

    grammar = json.loads((ROOT / "editors" / "gds.tmLanguage.json").read_text(encoding="utf-8"))
    assert grammar["scopeName"] == "source.gds" and grammar["fileTypes"] == ["gds"]
    rules = grammar["repository"]
    keyword = re.compile(rules["keyword"]["match"])
    assert all(keyword.fullmatch(k) for k in KEYWORDS), sorted(k for k in KEYWORDS if not keyword.fullmatch(k))
    comment, number = re.compile(rules["comment"]["match"], re.M), re.compile(rules["number"]["match"])
    for path in shipped_scores():
        text = path.read_text(encoding="utf-8")
        assert len(comment.findall(text)) >= len(parse(text).comments)
        assert number.search(text)
