"""The composer's layout, kept by ``gdance fmt``: calls over several lines, comments, blank lines.

:mod:`engine.score.format` prints each value on one line (``format_value``); this module decides
when a statement is printed over several lines instead, and puts comments and blank lines back
where the composer wrote them:

- A call written over several lines (``env(...)``, ``ramp(...)``, ``seq(...)``, ``lfo(...)``,
  ``interpolate(...)``, a ``window`` or ``resolve match`` option list, a ``mix``, a ``follow``
  or ``walk`` with options) is printed one argument or option per line, one indent deeper,
  the closing bracket on its own line. A call written on one line stays on one line.
- A line longer than :data:`WIDTH` characters (indentation included, a trailing comment not)
  is broken the same way, outermost call first, as far as it has calls to break.
- A comment on a line of its own stays on a line of its own, before what followed it; a
  comment after code stays after the code of that line (two spaces before the ``#``).
- One or more blank lines between two statements become one blank line.

Printed lines carry the source line they came from (a *tag*), which is how comments find
their place. Nodes without a position (trees built in code) are printed on one line each.
"""

from __future__ import annotations

from dataclasses import fields

from . import ast
from .format import (_PREC, INDENT, _amount, _curve, _every, _quote, _range, _statement, format_source,
                     format_value)

__all__ = ["WIDTH", "statement_lines", "value_lines", "source_lines", "opener_lines", "place_comments", "blank_runs"]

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


def _call_args(node) -> tuple[str, list] | None:
    """The head and arguments of a value or source written as a call, for printing one per line."""
    t = type(node)
    tag = _line(node)
    if t is ast.Ramp:
        first = lambda avail: _concat(value_lines(node.start, avail), " -> ", value_lines(node.end, avail))  # noqa
        args = [first] + ([_text(_range(node.span), tag)] if node.span is not None else [])
        args += [_text(f"curve={_curve(node.curve)}", tag)] if node.curve is not None else []
        return "ramp(", [(a, ",") for a in args]
    if t is ast.Env:
        out = []
        for i, p in enumerate(node.points):
            bp = (lambda p: lambda avail: _concat(value_lines(p.level, avail), " @ ", value_lines(p.time, avail)))(p)
            out.append((bp, " ->" if i < len(node.points) - 1 else ","))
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
