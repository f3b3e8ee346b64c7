"""Progress bars: one way for every long job (corpus builds, training, renders, previews); notes.

A bar goes to stderr so that a command's own output on stdout stays clean, is drawn only when
stderr is a terminal (none in logs or pipes), disappears when its job ends, and is a no-op when
``enabled`` is false, so callers never branch on it. A note (:func:`note`) is one line on
stderr that says what a job did on its own (a file read in another layout than it says).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

__all__ = ["progress_bar", "note"]


def progress_bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "",
                 unit: str = "it", enabled: bool = True, **options: Any):
    """A tqdm bar on stderr over ``iterable`` (or updated by hand with ``.update(n)``).

    ``total``: the number of steps (taken from ``iterable`` when it has a length); ``desc``:
    the label; ``unit``: what one step is (``"frame"``, ``"take"``); ``enabled=False``: a bar
    that draws nothing (with ``enabled=True`` it draws when stderr is a terminal). Other keyword options go to :class:`tqdm.tqdm` (``initial``, ...).
    """
    if not enabled or not _is_terminal(sys.stderr):
        # tqdm would draw nothing either, but creating even a disabled bar imports tqdm and
        # multiprocessing (for its lock): about 40 ms of every render's start-up.
        return _QuietBar(iterable, total, options.get("initial", 0))
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True,
                **options)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or closed
        return False


class _QuietBar:
    """A bar that draws nothing: the part of tqdm's interface the callers use (iteration,
    ``update``, ``n``, ``set_postfix``, ``set_description``, ``close``, ``with``)."""

    def __init__(self, iterable: Iterable | None, total: int | None, initial: int = 0):
        self.iterable = iterable
        self.total = total
        self.n = initial

    def __iter__(self):
        for x in self.iterable:
            yield x
            self.n += 1

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix(self, *args: Any, **kwargs: Any) -> None:
        pass

    def set_description(self, *args: Any, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _QuietBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def note(message: str) -> None:
    """Print ``note: message`` as one line on stderr (escape codes in it printed escaped)."""
    text = message.encode("unicode_escape").decode("ascii") if not message.isprintable() else message
    print(f"note: {text}", file=sys.stderr, flush=True)
