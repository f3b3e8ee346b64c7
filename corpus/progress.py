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
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=None if enabled else True, file=sys.stderr,
                leave=False, dynamic_ncols=True, **options)


def note(message: str) -> None:
    """Print ``note: message`` as one line on stderr (escape codes in it printed escaped)."""
    text = message.encode("unicode_escape").decode("ascii") if not message.isprintable() else message
    print(f"note: {text}", file=sys.stderr, flush=True)
