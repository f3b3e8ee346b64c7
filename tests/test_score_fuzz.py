"""Any input, however broken, gives located diagnostics and never a traceback.

Mutations of the shipped scores (byte flips, deletions, insertions, truncations, garbage) go
through the parser and checker in-process; a few go through `gdance check` in a subprocess.
"""

from __future__ import annotations

import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from corpus.errors import GdanceError
from engine.score import ScoreError, compile_score, format_score, load_text, parse
from test_score_format import scores
from score_support import SCORES, run_gdance, salsa_catalog, shipped_scores

SOURCES = [p.read_bytes() for p in shipped_scores()]
_LOCATED = re.compile(r"^\S.*:\d+:\d+: \S")


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, pos, payload in ops:
        if not b:
            b = bytearray(payload)
            continue
        i = pos % len(b)
        if kind == "flip":
            b[i] ^= payload[0] if payload else 0xFF
        elif kind == "delete":
            del b[i:i + 1 + len(payload)]
        elif kind == "insert":
            b[i:i] = payload
        elif kind == "truncate":
            del b[i:]
        elif kind == "swap":
            j = (pos * 7919 + len(payload)) % len(b)
            b[i], b[j] = b[j], b[i]
    return bytes(b)


ops = st.lists(st.tuples(st.sampled_from(["flip", "delete", "insert", "truncate", "swap"]),
                         st.integers(0, 10 ** 6),
                         st.one_of(st.binary(min_size=1, max_size=6),
                                   st.sampled_from([b"{", b"}", b"(", b"..", b"->", b'"', b"#", b"\xff", b"\x00",
                                                    b" voice ", b" 1e999", b"\n", b"@", b" beats"]))),
               min_size=1, max_size=4)


def _check_bytes(data: bytes) -> None:
    path = str(SCORES / "mutant.gds")  # includes resolve as for the real scores
    try:
        loaded = load_text(data, path)
        compile_score(loaded, salsa_catalog())
        format_score(loaded.main)
    except ScoreError as e:
        assert e.exit_code in (1, 2)
        for d in e.diagnostics:
            assert isinstance(d.line, int) and d.line >= 1 and isinstance(d.column, int) and d.column >= 1
            text = d.render()
            assert _LOCATED.match(text), text
            assert d.message and "\n" not in d.message
            if d.source_line is not None:
                src, caret = text.splitlines()[1:3]
                assert caret.strip() == "^"
        assert str(e).startswith(e.diagnostics[0].location())
    except GdanceError as e:  # e.g. an include of a file that is not there
        assert str(e)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(range(len(SOURCES))), ops)
def test_mutated_scores_give_located_errors(which, mutations):
    _check_bytes(_mutate(SOURCES[which], mutations))


@settings(max_examples=40, deadline=None)
@given(st.binary(max_size=200))
def test_binary_garbage_gives_located_errors(data):
    _check_bytes(data)


def test_a_mutant_still_parses_after_formatting():
    # a valid edit keeps the score valid through fmt
    text = SOURCES[0].decode().replace("density 4/s", "density 5/s", 1)
    tree = parse(text)
    assert parse(format_score(tree)) == tree


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scores)
def test_any_well_formed_score_checks_without_crashing(tree):
    _check_bytes(format_score(tree).encode())


_CLI_CASES = [
    (b"\x00\x01\x02\xff\xfe garbage \x80\x81", 2),
    (b"fps 50\nduration 60s\ndancer d { voice v { scale 8 follow take \"61_01\" \xe9t\xe9 } }", 2),
    (SOURCES[0][: len(SOURCES[0]) // 2], 2),
    (b"", 1),
    (SOURCES[0].replace(b'"60_05"', b'"61_99"'), 1),  # duet.gds with a take the corpus lacks
    (b"\n".join(SOURCES), 1),  # every score at once: header lines and dancers twice
]


@pytest.mark.parametrize("data,code", _CLI_CASES, ids=["garbage", "latin1", "truncated", "empty", "bad-take", "all"])
def test_gdance_check_never_shows_a_traceback(tmp_path, data, code):
    score = tmp_path / "broken.gds"
    score.write_bytes(data)
    r, heavy = run_gdance(["check", str(score)], tmp_path)
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    lines = r.stderr.splitlines()
    assert lines[0].startswith(str(score) + ":") and _LOCATED.match(lines[0]), r.stderr
    assert lines[2].strip() == "^" and lines[3].startswith("  expected ")
    assert heavy == []


# ---- recovery: every mistake of a file at once ------------------------------------------------------

_STATEMENT = re.compile(rb"^( *)(density|gain|jitter|scale|window|resolve|hop|follow|walk|mix|fps|duration|seed)\b",
                        re.M)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(range(len(SOURCES))), st.lists(st.integers(0, 10 ** 6), min_size=1, max_size=5),
       st.sampled_from([b"zzz ", b"% ", b"densty 3 ", b") ", b"lfo ", b"= ", b"8/s "]))
def test_a_mistake_on_each_of_several_lines_is_reported_on_each(which, picks, junk):
    """A stray word, character or closing bracket put before statements on several lines: one
    diagnostic on each of those lines (none elsewhere), at the column where it went."""
    data = SOURCES[which]
    starts = [m.start(2) for m in _STATEMENT.finditer(data)]
    chosen = sorted({starts[p % len(starts)] for p in picks})
    out, prev = bytearray(), 0
    for pos in chosen:
        out += data[prev:pos] + junk
        prev = pos
    out += data[prev:]
    with pytest.raises(ScoreError) as info:
        parse(bytes(out), "m.gds")
    got = [(d.line, d.column) for d in info.value.diagnostics]
    want = [(data[:p].count(b"\n") + 1, p - data.rfind(b"\n", 0, p)) for p in chosen]
    assert got == want, info.value.render()
