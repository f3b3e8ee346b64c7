"""Bounds on score input: the size of a score file and of its lines, the include chain.

Each bound lies far above what real scores need (a long hand-written score is a few KB, its
lines under 200 characters), so that ``/dev/zero``, a 10 MB line or an endless include chain
is refused at once with one clear error. docs/score-language.md lists them.
"""

from __future__ import annotations

import os

from corpus.errors import GdanceError
from corpus.limits import format_size, read_limited

from .diagnostics import MEANING, Diagnostic, ScoreError

__all__ = ["MAX_SCORE_BYTES", "MAX_LINE", "MAX_INCLUDE_DEPTH", "MAX_INCLUDES", "MAX_TOTAL_BYTES",
           "SCORE_PATH_ENV", "check_lines", "check_size", "library_folders", "read_score_bytes", "too_large"]

#: Largest score file read, in bytes.
MAX_SCORE_BYTES = 4 << 20
#: Longest line of a score, in characters (a line may be broken anywhere a space may go).
MAX_LINE = 64 << 10
#: Longest include chain: a score including a file that includes a file ... this many deep.
MAX_INCLUDE_DEPTH = 32
#: Most files a score includes, all together.
MAX_INCLUDES = 1000
#: Most bytes a score and every file it includes hold together.
MAX_TOTAL_BYTES = 16 << 20
#: Environment variable naming library folders (``os.pathsep``-separated) whose files a score
#: may include besides those in its own folder tree.
SCORE_PATH_ENV = "GDANCE_SCORE_PATH"


def too_large(path: str | None, limit: int = MAX_SCORE_BYTES) -> GdanceError:
    return GdanceError(f"score file is too large (more than {format_size(limit)})", path=path)


def read_score_bytes(path: str | os.PathLike) -> bytes:
    """The bytes of a score file: at most :data:`MAX_SCORE_BYTES` (:class:`GdanceError`
    naming the file beyond), never more than that read. ``OSError`` propagates."""
    return read_limited(path, MAX_SCORE_BYTES, "score file")


def check_size(data: bytes | str, path: str | None) -> None:
    """Refuse score text longer than :data:`MAX_SCORE_BYTES` (text from a caller's reader)."""
    if len(data) > MAX_SCORE_BYTES:
        raise too_large(path)


def check_lines(text: str, path: str | None) -> None:
    """Refuse a line longer than :data:`MAX_LINE` characters (a :class:`ScoreError` at it,
    exit code 1), before the parser sees the text."""
    if len(text) <= MAX_LINE:
        return
    lines = text.split("\n")
    longest = max(map(len, lines))
    if longest <= MAX_LINE:
        return
    k = next(i for i, s in enumerate(lines) if len(s) > MAX_LINE)
    raise ScoreError(Diagnostic(f"line is too long ({len(lines[k]):,} characters; at most {MAX_LINE:,})",
                                path, k + 1, None, None,
                                "shorter lines (a line may be broken anywhere a space may go)", MEANING))


def library_folders() -> list[str]:
    """The folders :data:`SCORE_PATH_ENV` names, absolute, in order (empty entries skipped)."""
    value = os.environ.get(SCORE_PATH_ENV, "")
    return [os.path.abspath(p) for p in value.split(os.pathsep) if p.strip()]
