"""Score errors a person can read: ``file:line:col: message``, the line, a caret, what was expected.

Every problem found in a score, syntactic or semantic, becomes a :class:`Diagnostic`. A failed
parse or check raises a :class:`ScoreError` (a :class:`corpus.errors.GdanceError`) holding all of
them; its one-line ``str()`` names the first, and :meth:`ScoreError.render` prints them all::

    scores/duet.gds:12:15: unknown take "61_08"
        follow take "61_08" 0s..30s
                    ^
      expected one of the corpus's takes: 61_01, 61_02, 61_03, ...

Exit codes: 2 for syntax errors (the file is not a score), 1 for meaning errors (it is one, but
it asks for something impossible or unknown).
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass

from corpus.errors import GdanceError

__all__ = ["Diagnostic", "ScoreError", "SYNTAX", "MEANING", "WARNING", "caret_lines", "words"]

SYNTAX = "syntax"
MEANING = "meaning"
#: Not an error: the score checks and renders, but may not do what its author expects
#: (``file:line:col: warning: message``; :attr:`engine.score.ScoreProgram.warnings`).
WARNING = "warning"

#: Longest stretch of a source line shown around the caret (long lines are cut with "...").
_SHOW = 100
#: Longest message shown whole; longer ones (quoting a huge token) keep their start and end.
_MESSAGE = 300


@dataclass(frozen=True)
class Diagnostic:
    message: str
    path: str | None = None
    line: int | None = None
    column: int | None = None
    source_line: str | None = None  # the text of line `line`, without its newline
    expected: str | None = None     # what would have been right, in words
    kind: str = MEANING
    end_line: int | None = None     # where the faulty text ends (exclusive column), if known
    end_column: int | None = None

    def __post_init__(self):
        # messages quote what the user wrote (take names, paths): keep them on one printable line
        object.__setattr__(self, "message", _short(_one_line(self.message)))
        if self.expected is not None:
            object.__setattr__(self, "expected", _short(_one_line(self.expected)))

    def location(self) -> str:
        parts = [str(p) for p in (self.path or "<score>", self.line, self.column) if p is not None]
        return ":".join(parts)

    def to_json(self) -> dict:
        """The diagnostic for editors: file, line, col, end_line, end_col (1-based, the end
        exclusive; one character past the start when the end is not known), severity
        (``error`` or ``warning``), message, hint (what was expected, or None)."""
        line, col = self.line or 1, self.column or 1
        end_line, end_col = self.end_line, self.end_column
        if end_line is None or end_col is None or (end_line, end_col) <= (line, col):
            end_line, end_col = line, col + 1
        return {"file": self.path or "<score>", "line": line, "col": col, "end_line": end_line,
                "end_col": end_col, "severity": "warning" if self.kind == WARNING else "error",
                "message": self.message, "hint": self.expected}

    def render(self) -> str:
        """``file:line:col: message`` (``warning: message`` for a warning), then the line with a
        caret, then what was expected."""
        tag = "warning: " if self.kind == WARNING else ""
        out = [f"{self.location()}: {tag}{self.message}"]
        out.extend(self.detail_lines())
        return "\n".join(out)

    def detail_lines(self) -> list[str]:
        out = []
        if self.source_line is not None and self.column is not None:
            out.extend(caret_lines(self.source_line, self.column))
        if self.expected:
            out.append(f"  expected {self.expected}")
        return out


def _short(text: str) -> str:
    if len(text) <= _MESSAGE:
        return text
    return text[: _MESSAGE - 100] + " ... " + text[-95:]


def _one_line(text: str) -> str:
    """``text`` with characters that are not printable (line breaks too) written as escapes."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _printable(ch: str) -> str:
    """One display cell per character so the caret stays aligned: control characters become '?'."""
    if ch == "\t":
        return " "
    cat = unicodedata.category(ch)
    if cat[0] == "C" or cat in ("Zl", "Zp"):
        return "?"
    if unicodedata.east_asian_width(ch) in ("W", "F") or unicodedata.combining(ch):
        return "?"
    return ch


def caret_lines(source_line: str, column: int, indent: str = "    ") -> list[str]:
    """The source line (cleaned of control characters, cut if long) and a caret under ``column``.

    ``column`` is 1-based and counts characters, as the parser does.
    """
    text = "".join(_printable(c) for c in source_line.rstrip("\r\n"))
    col = max(1, min(column, len(text) + 1)) - 1
    start = 0
    if len(text) > _SHOW:
        start = max(0, min(col - _SHOW // 2, len(text) - _SHOW))
    shown = text[start:start + _SHOW]
    lead = "..." if start > 0 else ""
    tail = "..." if start + _SHOW < len(text) else ""
    return [indent + lead + shown + tail, indent + " " * (len(lead) + col - start) + "^"]


def words(items: list[str] | tuple[str, ...], conj: str = "or") -> str:
    """``a``, ``a or b``, ``a, b or c``."""
    items = list(items)
    if not items:
        return ""
    if len(items) == 1:
        return items[0]
    return ", ".join(items[:-1]) + f" {conj} " + items[-1]


class ScoreError(GdanceError):
    """A score that cannot be parsed or does not make sense; holds every diagnostic found."""

    def __init__(self, diagnostics: list[Diagnostic] | Diagnostic):
        if isinstance(diagnostics, Diagnostic):
            diagnostics = [diagnostics]
        assert diagnostics, "a ScoreError needs at least one diagnostic"
        self.diagnostics = list(diagnostics)
        first = self.diagnostics[0]
        detail = first.detail_lines()
        if len(self.diagnostics) > 1:
            n = len(self.diagnostics) - 1
            detail.append(f"  (and {n} more error{'s' if n > 1 else ''})")
        super().__init__(first.message, path=first.path or "<score>", line=first.line,
                         column=first.column, detail="\n".join(detail) or None)
        self.exit_code = 2 if any(d.kind == SYNTAX for d in self.diagnostics) else 1

    def render(self) -> str:
        """Every diagnostic, each as ``file:line:col: message`` with its caret lines."""
        return "\n".join(d.render() for d in self.diagnostics)
