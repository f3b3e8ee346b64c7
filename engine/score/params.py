"""The parameters a score may set: each one's dimension (time, rate, angle, plain number), valid
range and the range random values are clipped to, with the words errors use for them."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ANGLE", "DEFAULT_OVERLAP", "DEFAULT_STEP", "DIMENSION_UNITS", "MAX_DURATION", "NUM", "PARAMS", "Param", "RATE", "RATE_KEYS", "TIME", "dimension_words", "format_number"]


MAX_DURATION = 24 * 3600.0

# dimensions: (time exponent, angle exponent)
NUM, TIME, RATE, ANGLE = (0, 0), (1, 0), (-1, 0), (0, 1)
_DIM_WORDS = {NUM: "a plain number", TIME: "a time", RATE: "a rate", ANGLE: "an angle"}
DIMENSION_UNITS = {TIME: "s, ms, min, h, beats or frames", RATE: "/s, /min or /beat", ANGLE: "deg or rad",
              NUM: "no unit"}


def dimension_words(d) -> str:
    if d in _DIM_WORDS:
        return _DIM_WORDS[d]
    t, a = d
    parts = ([f"s^{t}"] if t else []) + ([f"deg^{a}"] if a else [])
    return "a value in " + "·".join(parts)


@dataclass(frozen=True)
class Param:
    """How a parameter is checked: its dimension, valid range and the range random values are clipped to."""

    what: str
    dim: tuple
    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    whole: bool = False
    clip: tuple[float, float] | None = None  # defaults to lo..hi

    def words(self) -> str:
        lo_w = ("greater than " if self.lo_open else "at least ") + format_number(self.lo)
        hi_w = ("less than " if self.hi_open else "at most ") + format_number(self.hi)
        if math.isinf(self.lo) and math.isinf(self.hi):
            return "a finite number"
        if math.isinf(self.lo):
            return hi_w
        if math.isinf(self.hi):
            return lo_w
        if not self.lo_open and not self.hi_open:
            return f"between {format_number(self.lo)} and {format_number(self.hi)}"
        return f"{lo_w} and {hi_w}"


_INF = math.inf
PARAMS = {
    "density": Param("density", RATE, 0, 1000, lo_open=True, clip=(1e-3, 1000)),
    "hop": Param("hop", TIME, 1e-3, 3600),
    "overlap": Param("overlap", NUM, 0, 64, lo_open=True, clip=(1e-3, 64)),
    "jitter": Param("jitter", NUM, 0, 1),
    "gain": Param("gain", NUM, 0, 1),
    "weight": Param("mix weight", NUM, 0, 1),
    "k": Param("k", NUM, 1, 1000, whole=True),
    "radius": Param("radius", NUM, 0, 1e6, lo_open=True, clip=(1e-9, 1e6)),
    "taboo": Param("taboo", TIME, 0, MAX_DURATION),
    "join": Param("join", NUM, 0, 1000),
    "latent": Param("latent", NUM, 0, 1000),
    "target": Param("descriptor target", NUM, 0, _INF),
    "dweight": Param("descriptor weight", NUM, 0, 1000),
    "step": Param("step", NUM, 0, 100),
    "limit": Param("limit", NUM, 0, 1e6, lo_open=True, clip=(1e-9, 1e6)),
    "rate": Param("rate", NUM, -64, 64),
    "t": Param("interpolation amount", NUM, -100, 100),
    "offset": Param("offset", NUM, -1000, 1000),
    "position": Param("position", NUM, -1e6, 1e6),
    "facing": Param("facing", ANGLE, -1e6, 1e6),
    "tether": Param("tether radius", NUM, 0, 1000, lo_open=True, clip=(1e-3, 1000)),
    "personal space": Param("personal space", NUM, 0, 100, lo_open=True),
    "fps": Param("fps", NUM, 1, 1000),
    "duration": Param("duration", TIME, 0, MAX_DURATION, lo_open=True),
    "seed": Param("seed", NUM, 0, 2 ** 63 - 1, whole=True),
    "tempo": Param("tempo", NUM, 0, 1000, lo_open=True),
    "music start": Param("music start", TIME, 0, 3 * 3600.0),
    "group size": Param("a group's number of members", NUM, 1, 64, whole=True),
    "columns": Param("grid columns", NUM, 1, 64, whole=True),
    "spacing": Param("grid spacing", NUM, 0, 1000, lo_open=True),
    "cohesion": Param("cohesion", NUM, 0, 1000, lo_open=True, clip=(1e-3, 1000)),
    "alignment": Param("alignment", NUM, 0, 1),
    "separation": Param("separation", NUM, 0, 1000),
    "spread": Param("spread", NUM, 0, 1000),
    "canon": Param("canon step", TIME, 0, 3600.0),
    "stage cohesion": Param("stage cohesion", NUM, 0, 1000, lo_open=True, clip=(1e-3, 1000)),
    "stage alignment": Param("stage alignment", NUM, 0, 1),
}
#: A group's flock settings when the score gives none (latent units; alignment 0..1).
FLOCK_DEFAULTS = {"cohesion": 1.5, "alignment": 0.5, "separation": 0.25, "spread": 0.5}

RATE_KEYS = ("density", "hop", "overlap", "on")
DEFAULT_OVERLAP = 4.0
#: A walk's step when the score gives none, in latent units: half a grain's move per event.
DEFAULT_STEP = 0.5


def format_number(v: float) -> str:
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return f"{v:.6g}"
