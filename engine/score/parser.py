"""Text to syntax tree: Lark's LALR(1) parser over ``gds.lark``, building :mod:`engine.score.ast` nodes.

The tree is built while parsing (Lark's inline transformer), so a score is read in one pass and
no intermediate parse tree is made. Any input, including binary garbage and invalid UTF-8,
either parses or raises a :class:`~engine.score.diagnostics.ScoreError` whose diagnostics say
where and what was expected in words; nothing else escapes.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import threading
from copy import copy
from pathlib import Path

from lark import Lark, Token, Transformer
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken
from lark.lexer import Lexer
from lark.parsers.lalr_analysis import Shift

from . import ast
from .diagnostics import SYNTAX, Diagnostic, ScoreError, words
from .limits import check_lines, read_score_bytes
from .signatures import signature

__all__ = ["parse", "parse_file", "decode_source", "get_lark", "GRAMMAR_PATH", "MAX_DEPTH", "KEYWORDS"]

GRAMMAR_PATH = Path(__file__).with_name("gds.lark")

#: Deepest nesting of values and sources accepted; deeper input is refused with a clear error
#: (the checker and printer walk trees recursively).
MAX_DEPTH = 200

#: Punctuation tokens dropped before building nodes (positions are taken before dropping).
_PUNCT = frozenset({"(", ")", ",", "{", "}", "[", "]", "=", "->", "@", ".."})

_WINDOW_OPTIONS = ("floor", "alpha", "sigma")
_MATCH_OPTIONS = ("k", "radius", "taboo", "join", "latent")


class _ParseState(threading.local):
    path: str | None = None
    text: str = ""
    comments: list = []
    depth: dict = {}
    errors: list | None = None  # while recovering: every diagnostic found so far (else None: raise)
    too_deep: bool = False


_state = _ParseState()
_lock = threading.Lock()


def _tok_pos(t: Token) -> tuple[int, int, int, int]:
    return t.line, t.column, t.end_line, t.end_column


def _span(children: list) -> ast.Pos:
    """From the start of the first child to the end of the last."""
    if children:
        a, b = children[0], children[-1]
        if type(a) is Token:
            line, col = a.line, a.column
        else:
            pa = getattr(a, "pos", None)
            line, col = (pa.line, pa.column) if pa is not None else (0, 0)
        if type(b) is Token:
            end_line, end_col = b.end_line, b.end_column
        else:
            pb = getattr(b, "pos", None)
            end_line, end_col = (pb.end_line, pb.end_column) if pb is not None else (0, 0)
        if line and end_line:
            return ast.Pos(_state.path, line, col, end_line, end_col)
    return _span_slow(children)


def _span_slow(children: list) -> ast.Pos:
    first = last = None
    for c in children:
        p = _child_pos(c)
        if p is not None:
            first = p
            break
    for c in reversed(children):
        p = _child_pos(c)
        if p is not None:
            last = p
            break
    if first is None:
        return ast.Pos(_state.path, 1, 1, 1, 1)
    return ast.Pos(_state.path, first[0], first[1], last[2], last[3])


def _child_pos(c) -> tuple[int, int, int, int] | None:
    if isinstance(c, Token):
        return _tok_pos(c) if c.line is not None else None
    p = getattr(c, "pos", None)
    if isinstance(p, ast.Pos) and p.line:
        return p.line, p.column, p.end_line, p.end_column
    return None


class _Opt:
    """An option inside a construct (``k=4``, ``rate 2``, ``order=random``) before it is placed."""

    __slots__ = ("name", "value", "pos")

    def __init__(self, name: str, value, pos: ast.Pos):
        self.name, self.value, self.pos = name, value, pos


def _syntax_error(message: str, pos: ast.Pos, expected: str | None = None) -> ScoreError:
    return ScoreError(Diagnostic(message, pos.path, pos.line, pos.column,
                                 _line_of(_state.text, pos.line), expected, SYNTAX, pos.end_line, pos.end_column))


def _fail(message: str, pos: ast.Pos, expected: str | None = None) -> None:
    """A mistake found while building a node: raised, or while recovering recorded (the caller
    then carries on with a stand-in, so the parse can go on to find the next mistake)."""
    err = _syntax_error(message, pos, expected)
    if _state.errors is None:
        raise err
    _state.errors.extend(err.diagnostics)


def _line_of(text: str, line: int | None) -> str | None:
    if line is None or line < 1:
        return None
    lines = text.split("\n")
    return lines[line - 1] if line <= len(lines) else ""


def _num_text(v: float) -> str:
    """A scale number as its name: ``8``, not ``8.0``."""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e16 else repr(float(v))


def _unquote(tok: str) -> str:
    body = tok[1:-1]
    if "\\" not in body:
        return body
    out, i = [], 0
    while i < len(body):
        if body[i] == "\\" and i + 1 < len(body):
            out.append(body[i + 1])
            i += 2
        else:
            out.append(body[i])
            i += 1
    return "".join(out)


def _args(children: list) -> list:
    return [c for c in children if not (isinstance(c, Token) and c.type != "STRING" and c.value in _PUNCT)]


def _options(opts: list, allowed: tuple[str, ...] | None, what: str) -> dict:
    """Options by name, refusing repeats (and, if ``allowed`` is given, unknown names)."""
    seen: dict[str, _Opt] = {}
    for o in opts:
        if allowed is not None and o.name not in allowed:
            _fail(f"{what} has no option '{o.name}'{_did_you_mean(o.name, allowed)}", o.pos,
                  words([f"'{a}'" for a in allowed]))
            continue
        if o.name in seen:
            _fail(f"'{o.name}' is given twice in {what}", o.pos,
                  f"each option once (first given at line {seen[o.name].pos.line})")
            continue
        seen[o.name] = o
    return seen


class _Builder(Transformer):
    """Lark inline callbacks, one per grammar rule; each receives the rule's children."""

    # -- helpers
    def _node(self, cls, children, *args, **kw):
        node = cls(*args, pos=_span(children), **kw)
        depths = _state.depth
        depth = 0
        for c in children:
            if type(c) is not Token:
                d = depths.get(id(c.value if type(c) is _Opt else c), 0)
                if d > depth:
                    depth = d
        depth += 1
        if depth > MAX_DEPTH and not _state.too_deep:
            _state.too_deep = True  # said once, at the innermost level too deep
            _fail(f"this is nested more than {MAX_DEPTH} levels deep", node.pos,
                  "a flatter expression (use `let` names for parts)")
        _state.depth[id(node)] = depth
        return node

    # -- file and header
    def start(self, c):
        return ast.Score(tuple(c), comments=tuple(_state.comments), path=_state.path,
                         pos=ast.Pos(_state.path, 1, 1, 1, 1))

    def corpus(self, c):
        a = _args(c)
        value = None if a[1].type != "STRING" else _unquote(a[1])
        return self._node(ast.Header, c, "corpus", value)

    def _header(self, c):
        a = _args(c)
        return self._node(ast.Header, c, a[0].value, a[1])

    fps = duration = seed = _header

    def tempo(self, c):
        a = _args(c)
        value = "music" if isinstance(a[1], Token) and a[1].value == "music" else a[1]
        return self._node(ast.Header, c, "tempo", value)

    def music(self, c):
        a = _args(c)
        start = a[3] if len(a) > 3 else None
        return self._node(ast.Header, c, "music", self._node(ast.MusicSource, c, _unquote(a[1]), start))

    def on_events(self, c):
        return c[0]

    def on(self, c):
        a = _args(c)
        every = self._node(ast.Number, [a[3]], self._number(a[3]), None) if len(a) > 3 else None
        return self._node(ast.Setting, c, "on", self._node(ast.OnEvents, c, a[1].value, every))

    def music_value(self, c):
        a = _args(c)
        rng = next((x for x in a if isinstance(x, ast.Range)), None)
        curve = next((x for x in a if isinstance(x, ast.Curve)), None)
        return self._node(ast.MusicValue, c, str(a[1]), rng, curve)

    def personal_space(self, c):
        a = _args(c)
        value = "off" if isinstance(a[2], Token) and a[2].value == "off" else a[2]
        return self._node(ast.Header, c, "personal space", value)

    def include(self, c):
        return self._node(ast.Include, c, _unquote(_args(c)[1]))

    def let(self, c):
        a = _args(c)
        return self._node(ast.Let, c, str(a[1]), a[2])

    # -- dancers, voices, mix
    def dancer(self, c):
        a = _args(c)
        index = None
        if len(a) > 2 and isinstance(a[2], Token) and a[2].type == "NAME":  # dancer d[i]
            index = str(a.pop(2))
        placement = a[2] if len(a) > 2 and isinstance(a[2], ast.Placement) else None
        body = tuple(x for x in a[2:] if not isinstance(x, (ast.Placement, Token)))
        return self._node(ast.Dancer, c, str(a[1]), placement, body, index)

    # -- composing: sections, repeats, delays
    def section(self, c):
        a = _args(c)
        return self._node(ast.Section, c, str(a[1]), a[2])

    def section_range(self, c):
        return self._node(ast.SectionRef, c, c[0].value)

    def repeat(self, c):
        a = _args(c)
        return self._node(ast.Repeat, c, str(a[1]), a[3], tuple(x for x in a[4:] if isinstance(x, ast.Dancer)))

    def dotted(self, c):
        name, attr = c[0].value.split(".", 1)
        return self._node(ast.Dotted, c, name, attr)

    def delay(self, c):
        a = _args(c)
        return self._node(ast.Delay, c, a[1], a[2])

    def trig(self, c):
        a = _args(c)
        return self._node(ast.Trig, c, a[0].value, a[1])

    # -- groups
    def group(self, c):
        a = _args(c)
        return self._node(ast.Group, c, str(a[1]), a[2], tuple(x for x in a[3:] if not isinstance(x, Token)))

    def _pair(self, items):
        return (items[0], items[1])

    def circle(self, c):
        a = _args(c)
        center = self._pair(a[4:6]) if len(a) > 3 else None
        return self._node(ast.Formation, c, "circle", radius=a[2], center=center)

    def line(self, c):
        a = _args(c)
        return self._node(ast.Formation, c, "line", start=self._pair(a[2:4]), end=self._pair(a[5:7]))

    def grid(self, c):
        a = _args(c)
        spacing = center = None
        i = 2
        while i < len(a):
            if isinstance(a[i], Token) and a[i].value == "spacing":
                spacing, i = a[i + 1], i + 2
            elif isinstance(a[i], Token) and a[i].value == "center":
                center, i = self._pair(a[i + 1:i + 3]), i + 3
            else:
                i += 1
        return self._node(ast.Formation, c, "grid", columns=a[1], spacing=spacing, center=center)

    def scatter(self, c):
        a = _args(c)
        return self._node(ast.Formation, c, "scatter", xrange=a[1], zrange=a[2])

    def spots(self, c):
        return self._node(ast.Formation, c, "at", spots=tuple(_args(c)[1:]))

    def spot(self, c):
        a = _args(c)
        return self._node(ast.Placement, c, a[0], a[1], a[2], None)

    def facing_value(self, c):
        x = c[0]
        return x.value if isinstance(x, Token) else x

    def formation(self, c):
        a = _args(c)
        shape = a[1]
        facing = a[3] if len(a) > 3 else None
        fields = {k: getattr(shape, k) for k in ("radius", "center", "start", "end", "columns", "spacing",
                                                 "xrange", "zrange", "spots")}
        return self._node(ast.Formation, c, shape.kind, facing=facing, **fields)

    def around(self, c):
        return self._node(ast.Around, c, _args(c)[1])

    def flock(self, c):
        a = _args(c)
        if a[0].value == "stage":
            return self._node(ast.Flock, c, a[1].value, a[2], True)
        return self._node(ast.Flock, c, a[0].value, a[1])

    def ensemble_mode(self, c):
        a = _args(c)
        return self._node(ast.EnsembleMode, c, a[0].value, a[1] if len(a) > 1 else None)

    def member(self, c):
        a = _args(c)
        placement = a[2] if len(a) > 2 and isinstance(a[2], ast.Placement) else None
        body = tuple(x for x in a[2:] if not isinstance(x, (ast.Placement, Token)))
        return self._node(ast.Member, c, self._number(a[1]), placement, body)

    def placement(self, c):
        a = _args(c)
        facing = a[5] if len(a) > 5 else None
        return self._node(ast.Placement, c, a[1], a[2], a[3], facing)

    def voice(self, c):
        name = str(c[1])
        source = None
        rest = c[2:]
        if rest and isinstance(rest[0], Token) and rest[0].value == "=":
            source, rest = rest[1], rest[2:]
        body = []
        for x in _args(rest):
            if isinstance(x, (ast.Follow, ast.Walk)):
                x = ast.SourceStmt(x, pos=x.pos)
            body.append(x)
        return self._node(ast.Voice, c, name, source, tuple(body))

    def source_stmt(self, c):
        return self._node(ast.SourceStmt, c, _args(c)[1])

    def offset_stmt(self, c):
        return self._node(ast.OffsetStmt, c, _args(c)[1])

    def mix(self, c):
        return self._node(ast.Mix, c, tuple(_args(c)[1:]))

    def root(self, c):
        a = _args(c)
        mode = a[1].value
        if mode == "in":
            return self._node(ast.Root, c, "in place")
        return self._node(ast.Root, c, mode, a[2] if mode == "tether" else None)

    def mix_entry(self, c):
        a = _args(c)
        return self._node(ast.MixEntry, c, str(a[0]), a[1] if len(a) > 1 else None)

    # -- settings
    def scale(self, c):
        a = _args(c)
        v = a[1]
        if isinstance(v, Token):  # a quoted scale name
            name = _unquote(v)
        elif isinstance(v, ast.Number) and v.unit is None and v.value >= 0:
            name = _num_text(v.value)  # `scale 8`: the scale named 8
        else:
            name = v  # a value: the scale of each event, chosen at its onset
        return self._node(ast.Setting, c, "scale", name)

    def _setting_value(self, c):
        a = _args(c)
        return self._node(ast.Setting, c, a[0].value, a[1])

    density = hop = overlap = jitter = gain = _setting_value

    def performer(self, c):
        v = _args(c)[1]  # a name (`performer lead`) or a string (`performer "subject 60"`)
        return self._node(ast.Setting, c, "performer", _unquote(v) if v.type == "STRING" else str(v))

    def window_family(self, c):
        return c[0]

    def window(self, c):
        a = _args(c)
        opts = _options(a[2:], None, f"window {a[1]}")
        options = tuple((k, opts[k].value) for k in _WINDOW_OPTIONS if k in opts)
        return self._node(ast.Setting, c, "window", self._node(ast.Window, c[1:], str(a[1]), options))

    def window_opt(self, c):
        a = _args(c)
        return _Opt(a[0].value, a[1], _span(c))

    def resolve(self, c):
        return self._node(ast.Setting, c, "resolve", _args(c)[1])

    def decode(self, c):
        return self._node(ast.Decode, c)

    def match(self, c):
        opts = _options(_args(c)[1:], None, "match")
        options = tuple((k, opts[k].value) for k in _MATCH_OPTIONS if k in opts)
        get = lambda k: opts[k].value if k in opts else None  # noqa: E731
        return self._node(ast.Match, c, options, get("target"), get("weights"), get("takes"))

    def match_opt(self, c):
        a = _args(c)
        kind = a[0].value
        if kind in ("target", "weights"):
            names = _options(a[1:], None, f"{kind}(...)")
            value = tuple((k, o.value) for k, o in names.items())
        elif kind == "takes":
            value = tuple(_unquote(s) for s in a[1:])
        else:
            value = a[1]
        return _Opt(kind, value, _span(c))

    def descriptor_value(self, c):
        a = _args(c)
        return _Opt(str(a[0]), a[1], _span(c))

    # -- sources
    def ref(self, c):
        t = c[0]
        if t.type == "DOTTED_NAME":
            dancer, name = t.value.split(".", 1)
            return self._node(ast.Ref, c, name, dancer)
        return self._node(ast.Ref, c, t.value)

    def follow(self, c):
        a = _args(c)
        take = _unquote(a[2])
        rest = a[3:]
        span = rest.pop(0) if rest and isinstance(rest[0], (ast.Range, ast.SectionRef)) else None
        opts = _options(rest, None, "follow")
        get = lambda k: opts[k].value if k in opts else None  # noqa: E731
        return self._node(ast.Follow, c, take, span, get("rate"), get("at"), "loop" in opts)

    def follow_opt(self, c):
        a = _args(c)
        return _Opt(a[0].value, a[1] if len(a) > 1 else True, _span(c))

    def walk(self, c):
        a = _args(c)
        opts = _options(a[3:], None, "walk")
        get = lambda k: opts[k].value if k in opts else None  # noqa: E731
        return self._node(ast.Walk, c, a[2], get("step"), get("limit"), get("smooth"))

    def walk_opt(self, c):
        a = _args(c)
        value = a[1].value if isinstance(a[1], Token) else a[1]
        return _Opt(a[0].value, value, _span(c))

    def point(self, c):
        a = _args(c)
        return self._node(ast.Point, c, _unquote(a[1]), a[2])

    def origin(self, c):
        return self._node(ast.Origin, c)

    def interpolate(self, c):
        a = _args(c)
        return self._node(ast.Interpolate, c, a[1], a[2], a[3], False)

    def extrapolate(self, c):
        a = _args(c)
        return self._node(ast.Interpolate, c, a[1], a[2], a[3], True)

    def offset_fn(self, c):
        a = _args(c)
        return self._node(ast.Offset, c, a[1], a[2])

    def vector(self, c):
        return self._node(ast.Vector, c, tuple(_args(c)))

    # -- values
    def binop(self, c):
        return self._node(ast.BinOp, c, c[1].value, c[0], c[2])

    def neg(self, c):
        operand = c[1]
        if isinstance(operand, ast.Number):
            return self._node(ast.Number, c, -operand.value, operand.unit)
        return self._node(ast.Neg, c, operand)

    def name(self, c):
        return self._node(ast.Name, c, c[0].value)

    def paren(self, c):
        return c[1]

    def quantity(self, c):
        return self._node(ast.Number, c, self._number(c[0]), c[1].value if len(c) > 1 else None)

    def _number(self, tok: Token) -> float:
        v = float(tok.value)
        if not math.isfinite(v):
            _fail(f"the number {tok.value} is too large", _span([tok]), "a number below 1e308")
            return 0.0
        return v

    def literal(self, c):
        sign = -1.0 if c[0].value == "-" else 1.0
        a = c[1:] if sign < 0 else c
        return self._node(ast.Number, c, sign * self._number(a[0]), a[1].value if len(a) > 1 else None)

    def range(self, c):
        return self._node(ast.Range, c, c[0], c[2])

    literal_range = range

    def ramp(self, c):
        a = _args(c)
        span = next((x for x in a[3:] if isinstance(x, (ast.Range, ast.SectionRef))), None)
        curve = next((x for x in a[3:] if isinstance(x, ast.Curve)), None)
        return self._node(ast.Ramp, c, a[1], a[2], span, curve)

    def env(self, c):
        a = _args(c)
        points = tuple(x for x in a if isinstance(x, ast.Breakpoint))
        curve = next((x for x in a if isinstance(x, ast.Curve)), None)
        return self._node(ast.Env, c, points, curve)

    def breakpoint(self, c):
        return self._node(ast.Breakpoint, c, c[0], c[2])

    def curve(self, c):
        a = _args(c)
        return self._node(ast.Curve, c, a[0].value, a[1] if len(a) > 1 else None)

    def seq(self, c):
        a = _args(c)[1:]
        items = tuple(x for x in a if not isinstance(x, _Opt))
        opts = _options([x for x in a if isinstance(x, _Opt)], None, "seq")
        return self._node(ast.Seq, c, items, opts["order"].value if "order" in opts else None,
                          opts["every"].value if "every" in opts else None)

    def seq_opt(self, c):
        if isinstance(c[0], _Opt):
            return c[0]
        a = _args(c)
        return _Opt("order", a[1].value, _span(c))

    def every(self, c):
        a = _args(c)
        time = None if isinstance(a[1], Token) and a[1].value == "event" else a[1]
        return _Opt("every", self._node(ast.Every, c, time), _span(c))

    def uniform(self, c):
        a = _args(c)
        every = a[2].value if len(a) > 2 else None
        return self._node(ast.Uniform, c, a[1], every)

    def gauss(self, c):
        a = _args(c)
        every = a[3].value if len(a) > 3 else None
        return self._node(ast.Gauss, c, a[1], a[2], every)

    def brown(self, c):
        a = _args(c)
        opts = _options(a[2:], None, "brown")
        get = lambda k: opts[k].value if k in opts else None  # noqa: E731
        return self._node(ast.Brown, c, a[1], get("step"), get("start"), get("every"))

    def brown_opt(self, c):
        if isinstance(c[0], _Opt):
            return c[0]
        a = _args(c)
        return _Opt(a[0].value, a[1], _span(c))

    def lfo_shape(self, c):
        return c[0]

    def lfo(self, c):
        a = _args(c)
        phase = a[5] if len(a) > 5 else None
        return self._node(ast.Lfo, c, a[1].value, a[2], a[3], phase)

    def midi(self, c):
        a = _args(c)
        cc = self._node(ast.Number, [a[2]], self._number(a[2]), None)
        rest = a[3:]
        channel = curve = default = None
        i = 0
        while i < len(rest):
            x = rest[i]
            if isinstance(x, Token) and x.value == "ch":
                channel = self._node(ast.Number, [rest[i + 1]], self._number(rest[i + 1]), None)
                i += 2
                continue
            if isinstance(x, ast.Range):
                rng = x
            elif isinstance(x, ast.Curve):
                curve = x
            elif isinstance(x, ast.Number):
                default = x
            i += 1
        return self._node(ast.Midi, c, cc, rng, channel, curve, default)


# ---- the lexer -----------------------------------------------------------------------------------

_WORD = r"[A-Za-z_][A-Za-z0-9_]*"
_MASTER = re.compile(rf"""
  (?P<ws>[ \t\f\r\n]+)
| (?P<comment>\#[^\n]*)
| (?P<string>"(?:[^"\\\r\n]|\\.)*")
| (?P<number>(?:\d+(?:\.\d+)?|\.\d+)(?:[eE][+-]?\d+)?)
| (?P<dotted>{_WORD}\.{_WORD})
| (?P<word>{_WORD})
| (?P<rate>/(?:s|min|beats?)\b)
| (?P<punct>->|\.\.|[-+*/(){{}}\[\],=@])
""", re.X)
_UNIT_WORDS = frozenset({"ms", "s", "min", "h", "beat", "beats", "frame", "frames", "deg", "rad"})


class _Lexer(Lexer):
    """The grammar's terminals, matched by one regular expression, typed by the parser's state.

    Equivalent to Lark's contextual lexer for this grammar (a word is a keyword only where the
    parser could take that keyword, else a name or a unit), about twice as fast: a word is
    matched once and its type looked up, instead of trying each state's terminals in turn.
    """

    __future_interface__ = 2

    def __init__(self, lexer_conf):
        self.strings = {t.pattern.value: t.name for t in lexer_conf.terminals if t.pattern.type == "str"}

    def lex(self, lexer_state, parser_state):
        text = lexer_state.text.text
        states = parser_state.parse_conf.states
        strings = self.strings
        match = _MASTER.match
        pos, n = lexer_state.text.start, lexer_state.text.end
        line, line_start = 1, 0
        while pos < n:
            m = match(text, pos)
            if m is None:
                acc = states[parser_state.position]
                if _state.errors is None:
                    raise UnexpectedCharacters(text, pos, line, pos - line_start + 1, allowed=set(acc),
                                               state=parser_state)
                # recovering: say so, skip the run of characters no token starts with, go on
                start, col = pos, pos - line_start + 1
                while pos < n and text[pos] != "\n" and match(text, pos) is None:
                    pos += 1
                pos = max(pos, start + 1)
                expected = expected_words(_state_accepts(parser_state))
                _state.errors.append(Diagnostic(f"unexpected {_char_words(text[start])}", _state.path, line, col,
                                                _line_of(text, line), expected or None, SYNTAX, line,
                                                col + (pos - start)))
                continue
            kind = m.lastgroup
            value = m.group()
            col = pos - line_start + 1
            end = m.end()
            if kind == "ws":
                nl = value.count("\n")
                if nl:
                    line += nl
                    line_start = pos + value.rfind("\n") + 1
                pos = end
                continue
            if kind == "comment":
                _on_comment(Token("COMMENT", value, pos, line, col, line, col + len(value), end))
                pos = end
                continue
            acc = states[parser_state.position]
            if kind == "word":
                kw = strings.get(value)
                if kw is not None and kw in acc:
                    ttype = kw
                elif value in _UNIT_WORDS and "UNIT" in acc:
                    ttype = "UNIT"
                elif "NAME" in acc or kw is None:
                    ttype = "NAME"
                else:
                    ttype = kw
            elif kind == "number":
                ttype = "NUMBER"
            elif kind == "punct":
                ttype = strings[value]
            elif kind == "string":
                ttype = "STRING"
            elif kind == "dotted":
                if "DOTTED_NAME" in acc:
                    ttype = "DOTTED_NAME"
                else:  # only the first word; the dot is then an unexpected character
                    value = value[:value.index(".")]
                    end = pos + len(value)
                    kw = strings.get(value)
                    ttype = kw if kw is not None and kw in acc else "NAME"
            else:  # rate unit, or a division followed by a name
                if "UNIT" in acc:
                    ttype = "UNIT"
                else:
                    value, end, ttype = "/", pos + 1, strings["/"]
            yield Token(ttype, value, pos, line, col, line, col + (end - pos), end)
            pos = end


# ---- the parser object ---------------------------------------------------------------------------

_lark: Lark | None = None
_descriptions: dict[str, str] = {}


def _on_comment(tok: Token) -> Token:
    text = _state.text
    line_start = text.rfind("\n", 0, tok.start_pos) + 1
    standalone = text[line_start:tok.start_pos].strip() == ""
    _state.comments.append(ast.Comment(tok.line, tok.column, tok.value.rstrip("\r"), standalone))
    return tok


def get_lark() -> Lark:
    """The score parser (LALR, built from gds.lark once per process and kept)."""
    global _lark
    if _lark is None:
        kw = dict(parser="lalr", lexer=_Lexer, keep_all_tokens=True, maybe_placeholders=False,
                  transformer=_Builder())
        grammar = GRAMMAR_PATH.read_text(encoding="utf-8")
        _lark = _cached_lark(grammar, kw)
        _describe_terminals(_lark)
    return _lark


def _grammar_cache_dir() -> Path:
    """The folder of the analysed grammar: ``$GDANCE_CACHE/score`` if set, else
    ``$XDG_CACHE_HOME/gdance/score`` (``~/.cache/gdance/score``)."""
    if os.environ.get("GDANCE_CACHE"):
        return Path(os.environ["GDANCE_CACHE"]) / "score"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "gdance" / "score"


def _cached_lark(grammar: str, kw: dict) -> Lark:
    """The LALR parser of ``grammar``, its tables read from :func:`_grammar_cache_dir` when there.

    Analysing the grammar takes about 0.3 s. Lark's cache (``cache=PATH``) stores the tables
    with a hash of the grammar, the options (the path among them) and the Lark and Python
    versions in the file's first line, and builds the same tables again when the hash differs
    or the file cannot be read (a torn write included) or written. The file lives in the user's
    own folder (mode 0700), its name keyed by the same things: Lark unpickles it, so it never
    goes in the shared temp folder, where anyone could leave one. A folder that cannot be made
    means no cache, not an error.
    """
    import hashlib
    import sys

    import lark

    options = "".join(f"{k}={v!r};" for k, v in sorted(kw.items()) if k != "transformer")
    key = hashlib.sha256(f"{grammar}\0{options}\0{lark.__version__}\0{sys.version_info[:2]}".encode()).hexdigest()
    path = _grammar_cache_dir() / f"gds-{key[:24]}.lark"
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        return Lark(grammar, cache=str(path), **kw)
    except OSError:
        return Lark(grammar, **kw)


_REGEX_WORDS = {
    "NAME": "a name",
    "DOTTED_NAME": "dancer.voice",
    "NUMBER": "a number",
    "UNIT": "a unit (s, ms, min, h, beats, frames, /s, /min, /beat, deg, rad)",
    "STRING": 'a "quoted string"',
    "$END": "the end of the file",
}


def _describe_terminals(lark: Lark) -> None:
    for t in lark.terminals:
        if t.name in _REGEX_WORDS:
            _descriptions[t.name] = _REGEX_WORDS[t.name]
        elif t.pattern.type == "str":
            _descriptions[t.name] = f"'{t.pattern.value}'"
    _descriptions["$END"] = _REGEX_WORDS["$END"]


#: Keywords of the language: every word the grammar spells out in quotes.
KEYWORDS = frozenset(re.findall(r'"([a-z]+)"', GRAMMAR_PATH.read_text(encoding="utf-8")))

# Groups of tokens that begin one kind of thing: named as that thing in "expected ...".
_GROUPS = [
    ({"a number", "a name", "'('", "'-'", "'ramp'", "'env'", "'seq'", "'uniform'", "'gauss'", "'brown'",
      "'lfo'", "'midi'", "'delay'", "'cos'", "'sin'", "dancer.voice"},
     "a value (a number, a name, section.start, '(', ramp(...), env(...), seq(...), uniform(...), gauss(...), "
     "brown(...), lfo(...), midi ..., delay(...), cos(...) or sin(...))"),
    ({"'follow'", "'walk'", "'take'", "'origin'", "'interpolate'", "'extrapolate'", "'offset'"},
     "a latent source (follow take ..., walk from ..., take \"...\" @ time, origin, interpolate(...), "
     "extrapolate(...) or offset(...))"),
    ({"'scale'", "'density'", "'hop'", "'overlap'", "'jitter'", "'window'", "'resolve'", "'gain'", "'performer'"},
     "a setting (scale, density, hop, overlap, jitter, window, resolve, gain or performer)"),
    ({"'corpus'", "'fps'", "'duration'", "'seed'", "'tempo'", "'personal'", "'include'", "'let'", "'dancer'"},
     "a header line (corpus, fps, duration, seed, tempo, personal space), include, let or dancer"),
]


def expected_words(names: set[str]) -> str:
    """Terminal names the parser would have accepted, in words (never Lark's token names)."""
    descs = {_descriptions.get(n, n.lower()) for n in names}
    out = []
    for members, label in _GROUPS:
        if members <= descs:
            descs -= members
            out.append(label)
    first = {"a name": 0, "dancer.voice": 1, "a number": 2}
    rest = sorted(descs, key=lambda d: (d == _REGEX_WORDS["$END"], d not in first, first.get(d, 0),
                                        d.startswith("'"), d))
    out.extend(rest)
    if len(out) > 12:
        out = out[:11] + [f"{len(out) - 11} more"]
    return words(out)


def _token_words(tok: Token) -> str:
    if tok.type == "$END":
        return "end of file"
    if tok.type == "NAME":
        return f"name '{tok.value}'"
    if tok.type == "NUMBER":
        return f"number {tok.value}"
    if tok.type == "STRING":
        return f"string {tok.value}"
    if tok.type == "DOTTED_NAME":
        return f"'{tok.value}'"
    return f"'{tok.value}'"


def _char_words(ch: str) -> str:
    if ch == "\n":
        return "end of line"
    if ch.isprintable() and not ch.isspace():
        return f"character '{ch}'"
    return f"character U+{ord(ch):04X}"


def _state_accepts(parser_state, only=None) -> set[str]:
    """Terminals that would really advance the parser from ``parser_state``.

    The LALR table lists every lookahead of merged states; feeding each candidate to a copy of the
    parser (without callbacks) keeps only those that lead somewhere, as Lark's InteractiveParser
    does for token errors.
    """
    try:
        conf = copy(parser_state.parse_conf)
        conf.callbacks = {}
        candidates = [t for t in (only or parser_state.parse_conf.states[parser_state.position]) if t.isupper()]
    except Exception:  # not an LALR parser state: nothing better to offer
        return set()
    out = set()
    for t in candidates:
        s = parser_state.copy(deepcopy_values=False)
        s.parse_conf = conf
        try:
            s.feed_token(Token(t, ""), is_end=(t == "$END"))
        except UnexpectedToken:
            continue
        except Exception:  # reached the end state: the file may end here
            pass
        out.add(t)
    return out


def _lark_error(e: UnexpectedInput, text: str, path: str | None) -> ScoreError:
    line = e.line if isinstance(e.line, int) else None
    column = e.column if isinstance(e.column, int) else None
    if isinstance(e, UnexpectedToken):
        tok = e.token
        try:
            accepts = e.accepts or e.expected
        except Exception:  # the interactive parser could not be rebuilt: fall back to the raw set
            accepts = e.expected
        expected = expected_words(set(accepts))
        message = f"unexpected {_token_words(tok)}"
        if tok.type == "$END":
            lines = text.split("\n")
            line, column = len(lines), len(lines[-1]) + 1
    elif isinstance(e, UnexpectedCharacters):
        message = f"unexpected {_char_words(e.char)}"
        accepts = _state_accepts(e.state) if e.state is not None else set(e.allowed or ())
        expected = expected_words(accepts)
    else:
        message = "unexpected input"
        expected = None
    return ScoreError(Diagnostic(message, path, line, column, _line_of(text, line), expected or None, SYNTAX))


def decode_source(data: bytes | str, path: str | None = None) -> str:
    """Score text from bytes: UTF-8 (a leading byte-order mark is dropped), else a located error."""
    if isinstance(data, str):
        text = data
    else:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            before = data[:e.start]
            line = before.count(b"\n") + 1
            line_bytes = before[before.rfind(b"\n") + 1:]
            col = len(line_bytes.decode("utf-8", "replace")) + 1
            end = data.find(b"\n", e.start)
            shown = data[e.start - len(line_bytes):end if end >= 0 else len(data)].decode("utf-8", "replace")
            raise ScoreError(Diagnostic(f"invalid UTF-8 byte 0x{data[e.start]:02x}", path, line, col, shown,
                                        "a text file in UTF-8", SYNTAX)) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    return text


def parse(source: str | bytes, path: str | os.PathLike | None = None) -> ast.Score:
    """Parse score text (or bytes) into a :class:`~engine.score.ast.Score`.

    ``path`` is used in positions and error messages only. Raises ScoreError (exit code 2) on
    any syntax error, with the position, the line and what was expected; the file is then read
    again, recovering after each mistake, so the error holds every mistake in the file
    (at most :data:`MAX_ERRORS`), in the order of the text.
    """
    path = None if path is None else str(path)
    text = decode_source(source, path)
    check_lines(text, path)  # a 10 MB line is refused before the lexer sees it
    lark = get_lark()
    with _lock:
        _state.path, _state.text, _state.comments, _state.depth = path, text, [], {}
        _state.errors, _state.too_deep = None, False
        try:
            return lark.parse(text)
        except UnexpectedInput as e:
            first = _lark_error(e, text, path)
        except ScoreError as e:
            first = e
        except RecursionError:
            first = ScoreError(Diagnostic("the score is nested too deeply to read", path, 1, 1,
                                          _line_of(text, 1), None, SYNTAX))
        finally:
            _state.text, _state.comments, _state.depth = "", [], {}
        # The fast parse stops at the first mistake: read again, recovering, to find them all.
        _state.text, _state.comments, _state.depth, _state.errors, _state.too_deep = text, [], {}, [], False
        try:
            found = _parse_recovering(lark)
        except Exception:  # noqa: BLE001  (the recovery lost its way: the first mistake alone is still right)
            found = []
        finally:
            _state.text, _state.comments, _state.depth, _state.errors = "", [], {}, None
        if not found:
            raise first from None
        raise ScoreError(found) from None


#: Most mistakes reported from one file (the rest are usually consequences of the first ones).
MAX_ERRORS = 50
#: Tokens that must be read without a mistake after a skip before a new mistake is reported
#: (a mistake on the very token a skip stopped at is the skip's own consequence).
_QUIET = 1

# Words that begin a statement: a token the parser did not expect that is one of these, where
# a block or a call is still open, is taken as a missing `}` or `)` (closed there, then read).
_STATEMENT_WORDS = frozenset({
    "corpus", "fps", "duration", "seed", "tempo", "music", "personal", "include", "let", "dancer", "root",
    "voice", "mix", "source", "follow", "walk", "scale", "density", "hop", "overlap", "on", "jitter",
    "window", "resolve", "gain", "performer"})
_OPENERS = {"(": ")", "[": "]", "{": "}"}


def _parse_recovering(lark: Lark) -> list[Diagnostic]:
    """Parse ``_state.text`` with the LALR parser driven token by token, recovering after
    each mistake; the diagnostics found, in the order of the text.

    Recovery, in the spirit of yacc's error rule: a statement keyword (or the end of the file)
    that arrives while a block or call is open closes what is open (one missing `}` or `)`,
    named with the line it was opened on); anything else unwinds the parser to the innermost
    statement list (the body of a voice, a dancer or the file) and skips tokens, brackets
    balanced, until one that can go on there.
    """
    errors = _state.errors
    ip = lark.parse_interactive(_state.text)
    ps = ip.parser_state
    quiet = 0
    last = None
    tokens = ip.lexer_thread.lex(ps)
    pending = None
    while len(errors) < MAX_ERRORS:
        if pending is not None:
            tok, pending = pending, None
        else:
            tok = next(tokens, None)
            if tok is None:
                break
        last = tok
        if _accepts(ps, tok):
            ps.feed_token(tok)
            quiet = max(0, quiet - 1)
            continue
        tok = _retype(tok, ps)
        if _accepts(ps, tok):
            ps.feed_token(tok)
            quiet = max(0, quiet - 1)
            continue
        closers = _closers_before(ps, tok)
        if not quiet:
            errors.append(_token_error(ps, tok, closers))
        quiet = 0 if closers else _QUIET  # a closed block is a sure recovery; a skip is not
        if closers:
            for opener, closer in closers:
                ps.feed_token(_make_token(closer, tok))
            ps.feed_token(tok)
            continue
        pending = _panic(ps, tok, tokens)
    else:
        return errors
    end = _make_token("$END", last) if last is not None else Token("$END", "", 0, 1, 1, 1, 1, 0)
    end.line, end.column = _end_position()
    if _accepts(ps, end, is_end=True):
        ps.feed_token(end, is_end=True)  # the last reductions can find mistakes too (a number too large)
    else:
        closers = _closers_before(ps, end)
        if not quiet or closers:
            errors.append(_token_error(ps, end, closers))
    errors.sort(key=lambda d: (d.line or 0, d.column or 0))
    return errors[:MAX_ERRORS]


def _end_position() -> tuple[int, int]:
    lines = _state.text.split("\n")
    return len(lines), len(lines[-1]) + 1


def _make_token(ttype: str, at: Token) -> Token:
    """A token the parser is given in place of a missing one, placed where ``at`` is."""
    value = "" if ttype == "$END" else next((k for k, v in _strings().items() if v == ttype), ttype)
    return Token(ttype, value, at.start_pos, at.line, at.column, at.line, at.column, at.start_pos)


_STRINGS: dict[str, str] = {}


def _strings() -> dict[str, str]:
    """Literal token text -> terminal name (``"{"`` -> ``LBRACE``, ``"density"`` -> ``DENSITY``)."""
    if not _STRINGS:
        _STRINGS.update({t.pattern.value: t.name for t in get_lark().terminals if t.pattern.type == "str"})
    return _STRINGS


def _accepts(ps, tok: Token, is_end: bool = False) -> bool:
    """Whether feeding ``tok`` to ``ps`` goes through (tried on a copy, without building nodes)."""
    states = ps.parse_conf.states
    if tok.type not in states[ps.position]:
        return False
    return tok.type in _state_accepts(ps, (tok.type,))


def _retype(tok: Token, ps) -> Token:
    """``tok`` as the lexer would have typed it in the parser state ``ps`` (a word may be a
    keyword in one state and a name in another)."""
    if not re.fullmatch(_WORD, tok.value or "-"):
        return tok
    acc = ps.parse_conf.states[ps.position]
    kw = _strings().get(tok.value)
    if kw is not None and kw in acc:
        ttype = kw
    elif tok.value in _UNIT_WORDS and "UNIT" in acc:
        ttype = "UNIT"
    elif "NAME" in acc or kw is None:
        ttype = "NAME"
    else:
        ttype = kw
    return tok if ttype == tok.type else Token.new_borrow_pos(ttype, tok.value, tok)


def _open_brackets(ps) -> list[tuple[Token, int]]:
    """The brackets still open on the parser's stack, innermost first, with their stack index."""
    out = []
    for i, v in enumerate(ps.value_stack):  # a closer shifted but not yet reduced closes its opener
        if type(v) is Token and v.type != "STRING":
            if v.value in _OPENERS:
                out.append((v, i))
            elif v.value in (")", "]", "}") and out:
                out.pop()
    return out[::-1]


def _closers_before(ps, tok: Token) -> list[tuple[Token, str]]:
    """The closing brackets that, fed before ``tok``, let the parser take it: only for a
    statement keyword or the end of the file, and only closers of brackets that are open."""
    if tok.type != "$END" and tok.value not in _STATEMENT_WORDS and tok.value != "}":
        return []
    sim = ps.copy(deepcopy_values=False)
    conf = copy(ps.parse_conf)
    conf.callbacks = {}
    sim.parse_conf = conf
    out = []
    for opener, _ in _open_brackets(ps):
        ttype = _strings()[_OPENERS[opener.value]]
        if ttype not in sim.parse_conf.states[sim.position]:
            return []
        try:
            sim.feed_token(_make_token(ttype, tok))
        except UnexpectedToken:
            return []
        out.append((opener, ttype))
        t = _retype(tok, sim)
        if t.type in _state_accepts(sim, (t.type,)):
            return out
    return []


def _is_sync(ps) -> bool:
    """A state that reads statements: the body of a voice, a dancer or the file (each takes
    settings, so each can shift `density`)."""
    action = ps.parse_conf.states[ps.position].get(_strings().get("density"))
    return action is not None and action[0] is Shift


def _reduce_before(ps, ttype: str) -> None:
    """Make the reductions the parser would make seeing a ``ttype`` next, without shifting it."""
    states, callbacks = ps.parse_conf.states, ps.parse_conf.callbacks
    while True:
        action, rule = states[ps.position][ttype]
        if action is Shift:
            return
        size = len(rule.expansion)
        children = ps.value_stack[-size:] if size else []
        if size:
            del ps.state_stack[-size:]
            del ps.value_stack[-size:]
        value = callbacks[rule](children) if callbacks else children
        _, new_state = states[ps.position][rule.origin.name]
        ps.state_stack.append(new_state)
        ps.value_stack.append(value)


def _panic(ps, tok: Token, tokens) -> Token | None:
    """Unwind ``ps`` to the innermost statement list, then skip tokens from ``tok`` on (brackets
    balanced) up to one that list can take; that token is returned (None at the end)."""
    popped = False
    density = _strings()["density"]
    if _accepts(ps, _make_token(density, tok)):  # what was read is complete: keep it
        _reduce_before(ps, density)
    while len(ps.state_stack) > 1 and not _is_sync(ps):
        ps.state_stack.pop()
        ps.value_stack.pop()
        popped = True
    depth = 0
    first = True
    while tok is not None:
        tok = _retype(tok, ps)
        v = tok.value if tok.type != "STRING" else None
        if (popped or not first) and (depth == 0 or _starts_line(tok)) and _accepts(ps, tok):
            return tok  # (a statement that begins a line ends a skip even inside a bracket left open)
        if v in _OPENERS:
            depth += 1
        elif v in (")", "]", "}") and depth > 0:
            depth -= 1
        first = False
        tok = next(tokens, None)
    return None


def _starts_line(tok: Token) -> bool:
    """Whether ``tok`` is the first thing on its line."""
    text = _state.text
    return tok.start_pos is not None and text[text.rfind("\n", 0, tok.start_pos) + 1:tok.start_pos].strip() == ""


def _token_error(ps, tok: Token, closers: list) -> Diagnostic:
    """The diagnostic for ``tok`` arriving where ``ps`` cannot take it, in the composer's words."""
    accepts = _state_accepts(ps)
    expected = expected_words(accepts)
    message = f"unexpected {_token_words(tok)}"
    line, column = tok.line, tok.column
    end_line, end_column = tok.end_line, tok.end_column
    if tok.type == "$END":
        line, column = _end_position()
        end_line, end_column = line, column
    if closers:
        opened = [(o, _block_name(ps, o)) for o, _ in closers]  # innermost first
        message += ": " + words([f"{what} opened at line {o.line}" for o, what in opened], "and")
        message += " is not closed" if len(opened) == 1 else " are not closed"
        if all(o.value == "{" for o, _ in opened):  # else what the call could take says more
            expected = ", then ".join(f"'}}' to close {what} (opened at {o.line}:{o.column})" for o, what in opened)
    else:
        if re.fullmatch(_WORD, tok.value or "-"):
            words_here = [v for k, v in ((t, _descriptions.get(t, "")) for t in accepts)
                          if v.startswith("'") and re.fullmatch(_WORD, v[1:-1])]
            message += _did_you_mean(tok.value, [w[1:-1] for w in words_here])
        call = _open_call(ps)
        if call is not None:
            message += f": {call} is written {signature(call)}"
    return Diagnostic(message, _state.path, line, column, _line_of(_state.text, line), expected or None,
                      SYNTAX, end_line, end_column)


def _did_you_mean(word: str, candidates) -> str:
    close = difflib.get_close_matches(word, [c for c in candidates if c != word], n=1, cutoff=0.7)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _block_name(ps, opener: Token) -> str:
    """``dancer lead``, ``voice v``, ``lfo(`` ...: what the bracket ``opener`` opened."""
    stack = ps.value_stack
    i = next(k for k in range(len(stack) - 1, -1, -1) if stack[k] is opener)
    if opener.value == "{":
        for k in range(i - 1, -1, -1):
            v = stack[k]
            if type(v) is Token and v.type != "NAME" and v.value in ("dancer", "voice"):
                name = stack[k + 1] if k + 1 < len(stack) and type(stack[k + 1]) is Token else None
                return f"the block '{v.value} {name}'" if name is not None else f"the {v.value} block"
        return "the block"
    before = stack[i - 1] if i > 0 else None
    if type(before) is Token and before.type != "NAME" and re.fullmatch(_WORD, before.value):
        return f"'{before.value}{opener.value}'"
    return f"the '{opener.value}'"


def _open_call(ps) -> str | None:
    """The innermost function whose call is still being read (its keyword is on the stack), if
    it has a signature; never looks past the block being read."""
    for v in reversed(ps.value_stack):
        if type(v) is not Token:
            continue
        if v.value == "{":
            return None
        if v.type not in ("NAME", "STRING") and signature(v.value) is not None:
            return v.value
    return None


def parse_file(path: str | os.PathLike) -> ast.Score:
    """Read and parse a score file; a missing or unreadable file is a GdanceError naming it."""
    from corpus.errors import GdanceError

    try:
        data = read_score_bytes(path)
    except OSError as e:
        raise GdanceError(f"cannot read score: {e.strerror or e}", path=str(path)) from None
    return parse(data, path)
