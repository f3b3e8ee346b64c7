"""The canonical text of a score: what ``gdance fmt`` prints.

One statement per line (a voice of one statement stays on one line if it fits), two-space
indentation, one space around ``->``, ``@`` and binary operators, none inside brackets, units
written against their number (``10s``, ``8/s``) except the word units (``4 beats``,
``6 frames``), numbers in their shortest exact form, options in a fixed order, a blank line
between groups. The composer's layout is kept (the layout section at the end): a call written
over several lines stays one argument per line, comments stay where they were (on their own line,
or after the code of their line), a blank stretch between statements stays one blank line, and
lines longer than 100 characters are broken at their calls. Statements keep their order.

``parse(format_score(tree)) == tree`` for every tree the parser can produce.
"""

from __future__ import annotations

import re
from dataclasses import fields

from . import ast

__all__ = ["format_score", "format_value", "format_source", "WIDTH"]

INDENT = "  "
_WORD_UNITS = {"beat", "beats", "frame", "frames"}
_NUMBER = re.compile(r"(\d+(\.\d+)?|\.\d+)([eE][+-]?\d+)?")
_BARE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_PREC = {"+": 1, "-": 1, "*": 2, "/": 2}


def _num(v: float) -> str:
    if v == int(v) and abs(v) < 1e16:
        return str(int(v))
    return repr(float(v))


def _quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


# ---- values --------------------------------------------------------------------------------------

def format_value(node, prec: int = 0) -> str:
    """A value as text; ``prec`` is the binding strength of the context (parenthesize if weaker)."""
    t = type(node)
    if t is ast.Number:
        text = _num(node.value)
        if node.unit is None:
            return text
        return f"{text} {node.unit}" if node.unit in _WORD_UNITS else text + node.unit
    if t is ast.Name:
        return node.name
    if t is ast.Neg:
        inner = format_value(node.operand, 3)
        return "-" + inner
    if t is ast.BinOp:
        p = _PREC[node.op]
        left = format_value(node.left, p)
        right = format_value(node.right, p + 1)
        text = f"{left} {node.op} {right}"
        return f"({text})" if p < prec else text
    if t is ast.Midi:
        text = f"midi cc {_num(node.cc.value)}"
        if node.channel is not None:
            text += f" ch {_num(node.channel.value)}"
        text += f" -> {_range(node.range)}"
        if node.curve is not None:
            text += f" curve {_curve(node.curve)}"
        if node.default is not None:
            text += f" default {format_value(node.default)}"
        return f"({text})" if prec > 0 else text
    if t is ast.MusicValue:
        text = f"music {node.feature}"
        if node.range is not None:
            text += f" -> {_range(node.range)}"
        if node.curve is not None:
            text += f" curve {_curve(node.curve)}"
        return f"({text})" if prec > 0 and (node.range is not None or node.curve is not None) else text
    if t is ast.Ramp:
        args = [f"{format_value(node.start)} -> {format_value(node.end)}"]
        if node.span is not None:
            args.append(_range(node.span))
        if node.curve is not None:
            args.append(f"curve={_curve(node.curve)}")
        return f"ramp({', '.join(args)})"
    if t is ast.Env:
        chain = " -> ".join(f"{format_value(p.level)} @ {format_value(p.time)}" for p in node.points)
        args = [chain] + ([f"curve={_curve(node.curve)}"] if node.curve is not None else [])
        return f"env({', '.join(args)})"
    if t is ast.Seq:
        args = [format_value(i) for i in node.items]
        if node.order is not None:
            args.append(f"order={node.order}")
        if node.every is not None:
            args.append(_every(node.every))
        return f"seq({', '.join(args)})"
    if t is ast.Uniform:
        args = [_range(node.range)] + ([_every(node.every)] if node.every is not None else [])
        return f"uniform({', '.join(args)})"
    if t is ast.Gauss:
        args = [format_value(node.mean), format_value(node.deviation)]
        args += [_every(node.every)] if node.every is not None else []
        return f"gauss({', '.join(args)})"
    if t is ast.Brown:
        args = [_range(node.range)]
        if node.step is not None:
            args.append(f"step={format_value(node.step)}")
        if node.start is not None:
            args.append(f"start={format_value(node.start)}")
        if node.every is not None:
            args.append(_every(node.every))
        return f"brown({', '.join(args)})"
    if t is ast.Lfo:
        args = [node.shape, format_value(node.rate), _range(node.range)]
        if node.phase is not None:
            args.append(f"phase={format_value(node.phase)}")
        return f"lfo({', '.join(args)})"
    if t is ast.Dotted:
        return f"{node.name}.{node.attr}"
    if t is ast.Trig:
        return f"{node.fn}({format_value(node.operand)})"
    if t is ast.Delay:
        inner = node.operand
        text = format_value(inner) if type(inner).__name__ in _VALUE_NODES else format_source(inner)
        return f"delay({text}, {format_value(node.time)})"
    raise TypeError(f"not a value node: {node!r}")


#: Value node types (a delay holds a value or a latent source).
_VALUE_NODES = frozenset(getattr(ast.Value, "__args__", None) and (c.__name__ for c in ast.Value.__args__) or ())


def _range(r) -> str:
    if isinstance(r, ast.SectionRef):
        return r.name
    return f"{format_value(r.lo, 3)}..{format_value(r.hi, 3)}"


def _curve(c: ast.Curve) -> str:
    return c.kind if c.param is None else f"{c.kind}({format_value(c.param)})"


def _every(e: ast.Every) -> str:
    return "every=event" if e.time is None else f"every={format_value(e.time)}"


# ---- sources -------------------------------------------------------------------------------------

def format_source(node) -> str:
    t = type(node)
    if t is ast.Ref:
        return node.name if node.dancer is None else f"{node.dancer}.{node.name}"
    if t is ast.Follow:
        text = f"follow take {_quote(node.take)}"
        if node.span is not None:
            text += " " + _range(node.span)
        if node.rate is not None:
            text += f" rate {format_value(node.rate)}"
        if node.at is not None:
            text += f" at {format_value(node.at)}"
        if node.loop:
            text += " loop"
        return text
    if t is ast.Point:
        return f"take {_quote(node.take)} @ {format_value(node.time)}"
    if t is ast.Origin:
        return "origin"
    if t is ast.Walk:
        o = node.origin
        origin = format_source(o) if isinstance(o, (ast.Ref, ast.Point, ast.Origin)) else f"({format_source(o)})"
        text = f"walk from {origin}"
        if node.step is not None:
            text += f" step {format_value(node.step)}"
        if node.limit is not None:
            text += f" limit {format_value(node.limit)}"
        if node.smooth is not None:
            text += f" smooth {node.smooth}"
        return text
    if t is ast.Interpolate:
        name = "extrapolate" if node.extrapolate else "interpolate"
        return f"{name}({format_source(node.a)}, {format_source(node.b)}, {format_value(node.t)})"
    if t is ast.Offset:
        return f"offset({format_source(node.source)}, {_amount(node.amount)})"
    if t is ast.Delay:
        return format_value(node)
    if t is ast.Name:  # a voice or let inside a delay
        return node.name
    if t is ast.Dotted:
        return f"{node.name}.{node.attr}"
    raise TypeError(f"not a source node: {node!r}")


def _amount(a) -> str:
    if isinstance(a, ast.Vector):
        return "[" + ", ".join(format_value(x) for x in a.items) + "]"
    return format_value(a)


# ---- statements ----------------------------------------------------------------------------------

def _setting(s: ast.Setting) -> str:
    if s.key == "scale":
        name = s.value
        if not isinstance(name, str):  # a value: the scale of each event
            return f"scale {format_value(name)}"
        return f"scale {name}" if _NUMBER.fullmatch(name) else f"scale {_quote(name)}"
    if s.key == "window":
        w: ast.Window = s.value
        opts = ", ".join(f"{k}={format_value(v)}" for k, v in w.options)
        return f"window {w.family}" + (f"({opts})" if opts else "")
    if s.key == "resolve":
        r = s.value
        if isinstance(r, ast.Decode):
            return "resolve decode"
        parts = ["resolve match"]
        parts += [f"{k}={format_value(v)}" for k, v in r.options]
        if r.targets is not None:
            parts.append("target(" + ", ".join(f"{k}={format_value(v)}" for k, v in r.targets) + ")")
        if r.weights is not None:
            parts.append("weights(" + ", ".join(f"{k}={format_value(v)}" for k, v in r.weights) + ")")
        if r.takes is not None:
            parts.append("takes(" + ", ".join(_quote(t) for t in r.takes) + ")")
        return " ".join(parts)
    if s.key == "performer":
        name = s.value
        from .parser import KEYWORDS  # a performer named like a keyword is written quoted

        bare = _BARE_NAME.fullmatch(name) and name not in KEYWORDS
        return f"performer {name}" if bare else f"performer {_quote(name)}"
    if s.key == "on":
        on: ast.OnEvents = s.value
        return f"on {on.events}" + ("" if on.every is None else f" every {format_value(on.every)}")
    return f"{s.key} {format_value(s.value)}"


def _statement(s) -> str:
    t = type(s)
    if t is ast.Setting:
        return _setting(s)
    if t is ast.SourceStmt:
        src = s.source
        return format_source(src) if isinstance(src, (ast.Follow, ast.Walk)) else f"source {format_source(src)}"
    if t is ast.OffsetStmt:
        return f"offset {_amount(s.amount)}"
    if t is ast.Mix:
        return "mix " + ", ".join(e.name if e.weight is None else f"{e.name}={format_value(e.weight)}"
                                  for e in s.entries)
    if t is ast.Root:
        return f"root {s.mode}" if s.radius is None else f"root {s.mode} {format_value(s.radius)}"
    if t is ast.Formation:
        return _formation(s)
    if t is ast.Around:
        return f"around {format_source(s.source)}"
    if t is ast.Flock:
        return f"{'stage ' if s.stage else ''}{s.key} {format_value(s.value)}"
    if t is ast.EnsembleMode:
        return "unison" if s.step is None else f"canon {format_value(s.step)}"
    if t is ast.Header:
        if s.key == "corpus":
            return "corpus default" if s.value is None else f"corpus {_quote(s.value)}"
        if s.key == "personal space" and s.value == "off":
            return "personal space off"
        if s.key == "tempo" and s.value == "music":
            return "tempo music"
        if s.key == "music":
            m = s.value
            return f"music {_quote(m.path)}" + ("" if m.start is None else f" from {format_value(m.start)}")
        return f"{s.key} {format_value(s.value)}"
    if t is ast.Include:
        return f"include {_quote(s.path)}"
    if t is ast.Let:
        v = s.value
        text = format_source(v) if isinstance(v, (ast.Follow, ast.Walk, ast.Point, ast.Origin, ast.Interpolate,
                                                   ast.Offset)) else format_value(v)
        return f"let {s.name} = {text}"
    if t is ast.Section:
        return f"section {s.name} {_range(s.span)}"
    raise TypeError(f"not a statement: {s!r}")


def _pair(p) -> str:
    return f"({format_value(p[0])}, {format_value(p[1])})"


def _formation(f: ast.Formation) -> str:
    if f.kind == "circle":
        text = f"place circle radius {format_value(f.radius)}"
        text += "" if f.center is None else f" center {_pair(f.center)}"
    elif f.kind == "line":
        text = f"place line from {_pair(f.start)} to {_pair(f.end)}"
    elif f.kind == "grid":
        text = f"place grid {format_value(f.columns)}"
        text += "" if f.spacing is None else f" spacing {format_value(f.spacing)}"
        text += "" if f.center is None else f" center {_pair(f.center)}"
    elif f.kind == "scatter":
        text = f"place scatter ({_range(f.xrange)}, {_range(f.zrange)})"
    else:
        text = "place at " + ", ".join(f"({format_value(p.x)}, {format_value(p.y)}, {format_value(p.z)})"
                                       for p in f.spots)
    if f.facing is not None:
        text += f" facing {f.facing if isinstance(f.facing, str) else format_value(f.facing)}"
    return text


class _Out:
    """Printed lines, each tagged with the source line it came from (for placing comments)."""

    def __init__(self, comments=()):
        self.lines: list[tuple[int, str, float]] = []  # (depth, text, source line or 0)
        self.comment_lines = {c.line for c in comments}

    def add(self, depth: int, text: str, tag: float) -> None:
        self.lines.append((depth, text, tag))

    def blank(self, tag: float) -> None:
        if self.lines and self.lines[-1][1] != "":
            self.lines.append((0, "", tag))

    def between(self, prev, item, style: bool) -> None:
        """The blank lines between two statements: one for each blank stretch the composer left
        there (comments between stay where they were), else one if the style asks for it."""
        runs = blank_runs(prev.pos.end_line, item.pos.line, self.comment_lines) if prev.pos.line and \
            item.pos.line else []
        for tag in runs:
            self.blank(tag)
        if style and not runs:
            self.blank(prev.pos.end_line + 0.5)

    def statement(self, depth: int, item) -> None:
        for d, text, tag in statement_lines(item, WIDTH - len(INDENT) * depth):
            self.add(depth + d, text, tag)


def _block(out: _Out, depth: int, opener: str, node, body: tuple) -> None:
    lines = opener_lines(opener, " {" if body else " {}", node, WIDTH - len(INDENT) * depth)
    for d, text, tag in lines:
        out.add(depth + d, text, tag)
    if not body:
        return
    _body(out, depth + 1, body)
    out.add(depth, "}", node.pos.end_line)


def _is_block(item) -> bool:
    """Printed on several lines: a dancer with a body, a voice with more than one statement."""
    return ((isinstance(item, (ast.Dancer, ast.Group, ast.Member, ast.Repeat)) and bool(item.body))
            or (isinstance(item, ast.Voice) and len(item.body) > 1))


def _body(out: _Out, depth: int, items) -> None:
    prev = None
    for item in items:
        if prev is not None:
            out.between(prev, item, _is_block(item) or _is_block(prev) or
                        (isinstance(prev, (ast.Voice, ast.Mix)) or isinstance(item, (ast.Voice, ast.Mix)))
                        and type(prev) is not type(item))
        _item(out, depth, item)
        prev = item


def _placement(pl) -> str:
    """`` at (x, y, z) [facing F]`` of a dancer's or member's spot ('' when it has none)."""
    if pl is None:
        return ""
    text = f" at ({format_value(pl.x)}, {format_value(pl.y)}, {format_value(pl.z)})"
    return text if pl.facing is None else text + f" facing {format_value(pl.facing)}"


def _item(out: _Out, depth: int, item) -> None:
    if isinstance(item, ast.Group):
        _block(out, depth, f"group {item.name} {format_value(item.size)}", item, item.body)
    elif isinstance(item, ast.Member):
        opener = f"member {_num(item.index)}"
        opener += _placement(item.placement)
        _block(out, depth, opener, item, item.body)
    elif isinstance(item, ast.Repeat):
        _block(out, depth, f"repeat {item.name} in {_range(item.span)}", item, item.body)
    elif isinstance(item, ast.Dancer):
        opener = f"dancer {item.name}" + ("" if item.index is None else f"[{item.index}]")
        opener += _placement(item.placement)
        _block(out, depth, opener, item, item.body)
    elif isinstance(item, ast.Voice):
        _voice(out, depth, item)
    else:
        out.statement(depth, item)


def _group(item) -> str:
    return {ast.Header: "header", ast.Include: "include", ast.Let: "let", ast.Setting: "setting",
            ast.Root: "setting", ast.Dancer: "dancer", ast.Group: "dancer",
            ast.Section: "section", ast.Repeat: "dancer"}.get(type(item), "other")


def _voice(out: _Out, depth: int, item: ast.Voice) -> None:
    avail = WIDTH - len(INDENT) * depth
    head = f"voice {item.name}"
    if item.source is not None:
        head += " = "
        opener = source_lines(item.source, avail - len(head) - 2)
        opener = [(d, (head if i == 0 else "") + t, tag) for i, (d, t, tag) in enumerate(opener)]
    else:
        opener = [(0, head, item.pos.line)]
    if len(item.body) == 1 and len(opener) == 1:  # a one-statement voice stays on one line if it fits
        inner = statement_lines(item.body[0], avail)
        line = f"{opener[0][1]} {{ {inner[0][1]} }}"
        if len(inner) == 1 and len(line) <= avail:
            out.add(depth, line, item.pos.line)
            return
    for d, t, tag in opener[:-1]:
        out.add(depth + d, t, tag)
    d, t, tag = opener[-1]
    if not item.body:
        out.add(depth + d, t if item.source is not None else t + " {}", tag)
        return
    out.add(depth + d, t + " {", tag)
    _body(out, depth + 1, item.body)
    out.add(depth, "}", item.pos.end_line)


def format_score(score: ast.Score) -> str:
    """The text of a parsed score as ``gdance fmt`` prints it, comments included, ending in one
    newline: the canonical spelling of every statement in the composer's layout (calls over
    several lines, comments, blank lines: see the layout section)."""
    out = _Out(score.comments)
    prev = None
    for item in score.items:
        if prev is not None:
            out.between(prev, item, _group(item) != _group(prev) or _group(item) == "dancer")
        _item(out, 0, item)
        prev = item
    lines = place_comments(out.lines, score.comments)
    printed: list[str] = []
    for d, t in lines:
        text = (INDENT * d + t).rstrip()
        if text or (printed and printed[-1]):  # runs of blank lines become one
            printed.append(text)
    text = "\n".join(printed).strip("\n")
    return text + "\n" if text else ""


# ---- the composer's layout ----------------------------------------------------------------------
#
# ``format_value`` prints each value on one line; this section decides when a statement is
# printed over several lines instead, and puts comments and blank lines back where the composer
# wrote them:
#
# - A call written over several lines (``env(...)``, ``ramp(...)``, ``seq(...)``, ``lfo(...)``,
#   ``interpolate(...)``, a ``window`` or ``resolve match`` option list, a ``mix``, a ``follow``
#   or ``walk`` with options) is printed one argument or option per line, one indent deeper,
#   the closing bracket on its own line. A call written on one line stays on one line.
# - A line longer than :data:`WIDTH` characters (indentation included, a trailing comment not)
#   is broken the same way, outermost call first, as far as it has calls to break.
# - A comment on a line of its own stays on a line of its own, before what followed it; a
#   comment after code stays after the code of that line (two spaces before the ``#``).
# - One or more blank lines between two statements become one blank line.
#
# Printed lines carry the source line they came from (a *tag*), which is how comments find
# their place. Nodes without a position (trees built in code) are printed on one line each.

#: Lines longer than this (indentation included, trailing comments not) are broken at their calls.
WIDTH = 100

#: (relative depth, text, source line); the source line is 0 where unknown.
Line = tuple[int, str, float]


def _line(node) -> int:
    p = getattr(node, "pos", None)
    return p.line if p is not None else 0


def _end(node) -> int:
    p = getattr(node, "pos", None)
    return p.end_line if p is not None else 0


def _multiline(node) -> bool:
    return 0 < _line(node) < _end(node)


def _has_multiline_call(node) -> bool:
    """Whether ``node`` or anything inside it is a call the composer wrote over several lines."""
    if not isinstance(node, ast.Node):
        return False
    if _multiline(node) and type(node) in _CALLS:
        return True
    for f in fields(node):
        v = getattr(node, f.name)
        if isinstance(v, ast.Node):
            if _has_multiline_call(v):
                return True
        elif isinstance(v, tuple):
            for x in v:
                if isinstance(x, ast.Node) and _has_multiline_call(x):
                    return True
                if isinstance(x, tuple) and any(isinstance(y, ast.Node) and _has_multiline_call(y) for y in x):
                    return True
    return False


# ---- combinators over lists of lines ------------------------------------------------------------

def _flat(text: str, tag: float) -> list[Line]:
    return [(0, text, tag)]


def _prefix(text: str, lines: list[Line]) -> list[Line]:
    d, t, tag = lines[0]
    return [(d, text + t, tag)] + lines[1:]


def _suffix(lines: list[Line], text: str) -> list[Line]:
    d, t, tag = lines[-1]
    return lines[:-1] + [(d, t + text, tag)]


def _concat(a: list[Line], sep: str, b: list[Line]) -> list[Line]:
    d, t, tag = a[-1]
    return a[:-1] + [(d, t + sep + b[0][1], tag)] + [(d + bd, bt, btag) for bd, bt, btag in b[1:]]


def _explode(head: str, args: list, tail: str, tag: float, end_tag: float, avail: int) -> list[Line]:
    """``head`` on the first line, each argument on its own line one indent deeper (``args``:
    (render(avail) -> lines, separator after it)), ``tail`` on the last line."""
    out = [(0, head, tag)]
    for i, (render, sep) in enumerate(args):
        last = i == len(args) - 1
        sub = render(avail - len(INDENT) - (0 if last else len(sep)))
        if not last:
            sub = _suffix(sub, sep)
        out.extend((d + 1, t, tg) for d, t, tg in sub)
    out.append((0, tail, end_tag))
    return out


def _fits(lines: list[Line], avail: int) -> bool:
    return all(len(INDENT) * d + len(t) <= avail for d, t, _ in lines)


# ---- values --------------------------------------------------------------------------------------

def _text(text: str, tag: float):
    return lambda avail: _flat(text, tag)


def _val(node, prefix: str = "", prec: int = 0):
    return lambda avail: _prefix(prefix, value_lines(node, avail - len(prefix), prec)) if prefix else \
        value_lines(node, avail, prec)


def _joined(a, sep: str, b):
    """``A -> B`` or ``LEVEL @ TIME``: one argument made of two values."""
    return lambda avail: _concat(value_lines(a, avail), sep, value_lines(b, avail))


def _call_args(node) -> tuple[str, list] | None:
    """The head and arguments of a value or source written as a call, for printing one per line."""
    t = type(node)
    tag = _line(node)
    if t is ast.Ramp:
        args = [_joined(node.start, " -> ", node.end)] + ([_text(_range(node.span), tag)] if node.span is not None else [])
        args += [_text(f"curve={_curve(node.curve)}", tag)] if node.curve is not None else []
        return "ramp(", [(a, ",") for a in args]
    if t is ast.Env:
        out = []
        for i, p in enumerate(node.points):
            out.append((_joined(p.level, " @ ", p.time), " ->" if i < len(node.points) - 1 else ","))
        if node.curve is not None:
            out.append((_text(f"curve={_curve(node.curve)}", _line(node.curve)), ","))
        return "env(", out
    if t is ast.Seq:
        args = [_val(i) for i in node.items]
        args += [_text(f"order={node.order}", tag)] if node.order is not None else []
        args += [_text(_every(node.every), _line(node.every))] if node.every is not None else []
        return "seq(", [(a, ",") for a in args]
    if t is ast.Uniform:
        args = [_text(_range(node.range), tag)]
        args += [_text(_every(node.every), _line(node.every))] if node.every is not None else []
        return "uniform(", [(a, ",") for a in args]
    if t is ast.Gauss:
        args = [_val(node.mean), _val(node.deviation)]
        args += [_text(_every(node.every), _line(node.every))] if node.every is not None else []
        return "gauss(", [(a, ",") for a in args]
    if t is ast.Brown:
        args = [_text(_range(node.range), tag)]
        args += [_val(node.step, "step=")] if node.step is not None else []
        args += [_val(node.start, "start=")] if node.start is not None else []
        args += [_text(_every(node.every), _line(node.every))] if node.every is not None else []
        return "brown(", [(a, ",") for a in args]
    if t is ast.Lfo:
        args = [_text(node.shape, tag), _val(node.rate), _text(_range(node.range), _line(node.range))]
        args += [_val(node.phase, "phase=")] if node.phase is not None else []
        return "lfo(", [(a, ",") for a in args]
    if t is ast.Interpolate:
        name = "extrapolate(" if node.extrapolate else "interpolate("
        return name, [(_src(node.a), ","), (_src(node.b), ","), (_val(node.t), ",")]
    if t is ast.Offset:
        amount = node.amount
        arg = _text(_amount(amount), _line(amount)) if isinstance(amount, ast.Vector) else _val(amount)
        return "offset(", [(_src(node.source), ","), (arg, ",")]
    if t is getattr(ast, "Delay", None):
        inner = node.operand
        first = _val(inner) if type(inner) in _VALUE_TYPES else _src(inner)
        return "delay(", [(first, ","), (_val(node.time), ",")]
    return None


_CALLS = {ast.Ramp, ast.Env, ast.Seq, ast.Uniform, ast.Gauss, ast.Brown, ast.Lfo, ast.Interpolate, ast.Offset,
          ast.Follow, ast.Walk} | ({ast.Delay} if hasattr(ast, "Delay") else set())
_VALUE_TYPES = set(getattr(ast.Value, "__args__", ()))


def value_lines(node, avail: int, prec: int = 0) -> list[Line]:
    """A value as printed lines: on one line, unless it holds a call written over several lines
    or does not fit in ``avail`` characters."""
    flat = format_value(node, prec)
    tag = _line(node)
    if len(flat) <= avail and not _has_multiline_call(node):
        return _flat(flat, tag)
    t = type(node)
    if t is ast.BinOp:
        p = _PREC[node.op]
        right_flat = format_value(node.right, p + 1)
        left = value_lines(node.left, avail - len(right_flat) - 3 - (p < prec), p)
        right = value_lines(node.right, avail - len(left[-1][1]) - 3, p + 1)
        lines = _concat(left, f" {node.op} ", right)
        return _suffix(_prefix("(", lines), ")") if p < prec else lines
    if t is ast.Neg:
        return _prefix("-", value_lines(node.operand, avail - 1, 3))
    call = _call_args(node)
    if call is None:
        return _flat(flat, tag)
    head, args = call
    return _explode(head, args, ")", tag, _end(node), avail)


# ---- sources -------------------------------------------------------------------------------------

def _src(node):
    return lambda avail: source_lines(node, avail)


def _options(head: str, opts: list[tuple[str, float]], node) -> list[Line]:
    """``head`` then each option on its own line, one indent deeper (``follow``, ``walk``)."""
    return [(0, head, _line(node))] + [(1, text, tag) for text, tag in opts]


def source_lines(node, avail: int) -> list[Line]:
    """A latent source as printed lines (as :func:`value_lines`)."""
    flat = format_source(node)
    tag = _line(node)
    if len(flat) <= avail and not _has_multiline_call(node):
        return _flat(flat, tag)
    t = type(node)
    if t is ast.Follow:
        head = f"follow take {_quote(node.take)}" + ("" if node.span is None else " " + _range(node.span))
        opts = [(f"rate {format_value(node.rate)}", _line(node.rate))] if node.rate is not None else []
        opts += [(f"at {format_value(node.at)}", _line(node.at))] if node.at is not None else []
        opts += [("loop", _end(node))] if node.loop else []
        return _options(head, opts, node) if opts else _flat(flat, tag)
    if t is ast.Walk:
        o = node.origin
        simple = isinstance(o, (ast.Ref, ast.Point, ast.Origin))
        origin = source_lines(o, avail - 10) if simple else _suffix(_prefix("(", source_lines(o, avail - 12)), ")")
        head = _prefix("walk from ", origin)
        opts = [(f"step {format_value(node.step)}", _line(node.step))] if node.step is not None else []
        opts += [(f"limit {format_value(node.limit)}", _line(node.limit))] if node.limit is not None else []
        opts += [(f"smooth {node.smooth}", _end(node))] if node.smooth is not None else []
        return head + [(1, text, tg) for text, tg in opts]
    call = _call_args(node)
    if call is None:
        return _flat(flat, tag)
    head, args = call
    return _explode(head, args, ")", tag, _end(node), avail)


# ---- statements ----------------------------------------------------------------------------------

_VALUE_SETTINGS = {"density", "hop", "overlap", "jitter", "gain"}
_VALUE_HEADERS = {"fps", "duration", "seed", "tempo"}


def statement_lines(s, avail: int = WIDTH) -> list[Line]:
    """One statement as printed lines (relative depths), ``avail`` the width left after the
    indentation."""
    flat = _statement(s)
    tag = _line(s)
    if len(flat) <= avail and not _has_multiline_call(s) and not (_multiline(s) and type(s) is ast.Mix) \
            and not _multiline_options(s):
        return _flat(flat, tag)
    t = type(s)
    if t is ast.Setting and s.key in _VALUE_SETTINGS and isinstance(s.value, ast.Node):
        return _prefix(f"{s.key} ", value_lines(s.value, avail - len(s.key) - 1))
    if t is ast.Header and s.key in _VALUE_HEADERS and isinstance(s.value, ast.Node):
        return _prefix(f"{s.key} ", value_lines(s.value, avail - len(s.key) - 1))
    if t is ast.Let:
        v = s.value
        head = f"let {s.name} = "
        if type(v) in _VALUE_TYPES:
            return _prefix(head, value_lines(v, avail - len(head)))
        return _prefix(head, source_lines(v, avail - len(head)))
    if t is ast.SourceStmt:
        src = s.source
        if isinstance(src, (ast.Follow, ast.Walk)):
            return source_lines(src, avail)
        return _prefix("source ", source_lines(src, avail - 7))
    if t is ast.OffsetStmt and not isinstance(s.amount, ast.Vector):
        return _prefix("offset ", value_lines(s.amount, avail - 7))
    if t is ast.Mix:
        out: list[Line] = []
        for i, e in enumerate(s.entries):
            entry = _flat(e.name, _line(e)) if e.weight is None else \
                _prefix(f"{e.name}=", value_lines(e.weight, avail - len(INDENT) - len(e.name) - 2))
            if i < len(s.entries) - 1:
                entry = _suffix(entry, ",")
            out.extend(_prefix("mix ", entry) if i == 0 else [(d + 1, x, tg) for d, x, tg in entry])
        return out
    if t is ast.Setting and s.key == "resolve" and isinstance(s.value, ast.Match):
        return [(0, "resolve match", tag)] + [(1, text, tg) for text, tg in _match_options(s.value)]
    if t is ast.Setting and s.key == "window" and s.value.options:
        w = s.value
        args = [(_val(v, f"{k}="), ",") for k, v in w.options]
        return _explode(f"window {w.family}(", args, ")", tag, _end(s), avail)
    return _flat(flat, tag)


def _multiline_options(s) -> bool:
    """A ``resolve match`` or ``window`` whose options the composer wrote over several lines."""
    return type(s) is ast.Setting and s.key in ("resolve", "window") and _multiline(s) and \
        bool(getattr(s.value, "options", None) or getattr(s.value, "targets", None)
             or getattr(s.value, "weights", None) or getattr(s.value, "takes", None))


def _match_options(m: ast.Match) -> list[tuple[str, float]]:
    out = [(f"{k}={format_value(v)}", _line(v)) for k, v in m.options]
    for name, pairs in (("target", m.targets), ("weights", m.weights)):
        if pairs is not None:
            text = f"{name}(" + ", ".join(f"{k}={format_value(v)}" for k, v in pairs) + ")"
            out.append((text, _line(pairs[0][1]) if pairs else 0))
    if m.takes is not None:
        out.append(("takes(" + ", ".join(_quote(t) for t in m.takes) + ")", 0))
    return out


def opener_lines(opener: str, suffix: str, node, avail: int) -> list[Line]:
    """A block's first line (``dancer d at (x, y, z) facing a`` and ``suffix``, `` {``), its
    placement one coordinate per line if the composer wrote it over several lines or it does
    not fit."""
    pl = getattr(node, "placement", None)
    if pl is None or not isinstance(pl, ast.Placement) or " at (" not in opener or \
            (len(opener + suffix) <= avail and not _multiline(pl)):
        return _flat(opener + suffix, _line(node))
    head = opener[:opener.index(" at (")] + " at ("
    args = [(_val(v), ",") for v in (pl.x, pl.y, pl.z)]
    tail = ")" + ("" if pl.facing is None else f" facing {format_value(pl.facing)}") + suffix
    return _explode(head, args, tail, _line(node), _end(pl), avail)


# ---- comments and blank lines --------------------------------------------------------------------

def blank_runs(prev_end: int, next_line: int, comment_lines: set[int]) -> list[float]:
    """The blank stretches between two statements, as tags: each run of lines that hold neither
    code nor a comment, between line ``prev_end`` and line ``next_line``."""
    out = []
    inside = False
    for ln in range(prev_end + 1, next_line):
        blank = ln not in comment_lines
        if blank and not inside:
            out.append(ln)
        inside = blank
    return out


def place_comments(lines: list[tuple[int, str, float]], comments) -> list[tuple[int, str]]:
    """Merge comments into printed lines ``(depth, text, tag)`` by their source lines.

    A comment on its own line goes before the first printed line (blank or not) whose tag comes
    after it, at that line's depth (one deeper before a closing bracket). A trailing comment goes
    after the code of the last printed line tagged with its line (not a line of closing brackets
    only, if there is another; else the last line before it); if that line already has one, it
    goes on its own line just after.
    """
    inserts: dict[int, list[str]] = {}
    trailing: dict[int, list[str]] = {}
    tail: list[str] = []
    coded = [i for i, (_, t, tag) in enumerate(lines) if t and tag]
    for c in comments:
        if c.standalone:
            idx = next((i for i, (_, t, tag) in enumerate(lines) if tag > c.line), None)
            if idx is None:
                tail.append(c.text)
            else:
                inserts.setdefault(idx, []).append(c.text)
            continue
        same = [i for i in coded if lines[i][2] == c.line]
        code = [i for i in same if lines[i][1].strip(")} ")]  # not a line of closing brackets only
        idx = (code or same or [None])[-1]
        if idx is None:
            before = [i for i in coded if lines[i][2] < c.line]
            idx = before[-1] if before else None
        if idx is None:
            inserts.setdefault(0, []).append(c.text)
        else:
            trailing.setdefault(idx, []).append(c.text)
    merged: list[tuple[int, str]] = []
    for i, (d, t, _) in enumerate(lines):
        if i in inserts:
            nxt = next((lines[k] for k in range(i, len(lines)) if lines[k][1]), (0, "", 0))
            depth = nxt[0] + 1 if nxt[1][:1] in ("}", ")") else nxt[0]
            merged.extend((depth, text) for text in inserts[i])
        extra = trailing.get(i, [])
        merged.append((d, t + ("  " + extra[0] if extra else "")))
        merged.extend((d, text) for text in extra[1:])
    merged.extend((0, text) for text in tail)
    return merged
