"""Argument types and checks that several ``gdance`` commands share.

Checks raise :class:`~corpus.errors.GdanceError` naming the option, so a bad value is one line
on stderr (``gdance: --fps must be a positive number, got -5``), never a traceback.
"""

from __future__ import annotations

import argparse
import math
import re

from corpus.errors import GdanceError

__all__ = ["check_positive", "check_rate", "check_seed", "duration", "parse_take_time", "printable"]

_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ms|s|min|h)?\s*$")
_UNIT = {None: 1.0, "s": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0}


def check_positive(value: float | None, flag: str) -> None:
    """Refuse ``value`` unless it is ``None`` or a finite number > 0; ``flag`` names the option."""
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise GdanceError(f"{flag} must be a positive number, got {value:g}")


def check_rate(value: float | None, flag: str) -> None:
    """Refuse a frame rate (``--fps``, ``--source-fps``) outside the bounds every BVH reader
    and resampling keeps (:data:`corpus.limits.MIN_FPS` .. :data:`~corpus.limits.MAX_FPS`)."""
    from corpus.limits import check_fps

    check_positive(value, flag)
    check_fps(value, flag)


def check_seed(value: int | None, flag: str = "--seed") -> None:
    """Refuse a seed a score's ``seed`` line would refuse (a whole number, 0 .. 2**63 - 1)."""
    from engine.score.params import PARAMS

    p = PARAMS["seed"]
    if value is not None and not p.lo <= value <= p.hi:
        raise GdanceError(f"{flag} must be {p.words()} (as a score's seed line), got {value}")


def printable(text: str) -> str:
    """``text`` with characters a terminal would act on (escape codes, line breaks) written as
    Python escapes, so a name read from a file prints as one inert line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def duration(text: str) -> float:
    """An argparse type: a positive time in seconds from ``30``, ``30s``, ``500ms``, ``2min``, ``1h``."""
    m = _DURATION.match(text)
    if not m or float(m.group(1)) <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive time such as 30, 30s, 2min; got {text!r}")
    return float(m.group(1)) * _UNIT[m.group(2)]


def parse_take_time(text: str, flag: str = "--near") -> tuple[str, float]:
    """``TAKE@TIME`` (``61_03@10s``, ``61_03@1:05``) as (take, seconds); ``flag`` names the option in errors."""
    take, sep, when = text.rpartition("@")
    if not sep or not take:
        raise GdanceError(f"{flag} expects TAKE@TIME (e.g. 61_03@10s), got {text!r}")
    w = when.strip().lower().removesuffix("s")
    m = re.fullmatch(r"(?:(\d+):)?(\d+(?:\.\d*)?|\.\d+)", w)
    if not m:
        raise GdanceError(f"{flag}: cannot read the time {when!r} (seconds, '12.5s' or 'm:ss')")
    return take, float(m.group(2)) + (60.0 * int(m.group(1)) if m.group(1) else 0.0)
