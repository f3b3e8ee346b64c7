"""User-facing errors.

Everything a user can cause (a broken file, a bad score, a missing corpus) raises a
:class:`GdanceError`. The command line prints its one-line message and exits with
``exit_code``; it never shows a traceback for these.
"""

from __future__ import annotations

__all__ = ["GdanceError", "BVHError", "CorpusError"]


class GdanceError(Exception):
    """An error the user can fix. ``str(err)`` is one line: ``file:line:col: message``."""

    exit_code = 1

    def __init__(self, message: str, path: str | None = None, line: int | None = None,
                 column: int | None = None, detail: str | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        #: optional extra lines (e.g. the source line with a caret) shown after the message
        self.detail = detail
        super().__init__(self.location_prefix() + message)

    def location_prefix(self) -> str:
        parts = [p for p in (self.path, self.line, self.column) if p is not None]
        return ":".join(str(p) for p in parts) + ": " if parts else ""


class BVHError(GdanceError):
    """A BVH file that cannot be read."""


class CorpusError(GdanceError):
    """A corpus file that is missing, corrupt, or does not fit the request."""
