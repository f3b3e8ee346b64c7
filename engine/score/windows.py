"""Grain windows: the amount by which each frame of a grain is blended onto the timeline.

``window(name, length, **params)`` returns a ``(length,)`` float32 array with values in
``[0, 1]``. All windows are sampled on the *half-sample grid* ``x_n = (n + 0.5) / length``,
``n = 0 .. length - 1``, so that

* they are exactly symmetric about the grain's centre,
* no sample sits on the window's zero (Bisig's Hann, sampled on ``n / (length - 1)``, is 0 at
  both ends, so the first and last frame of every grain are thrown away; for 8-frame grains
  that is a quarter of the material),
* Hann and triangle windows overlap-add to a constant at hop ``length / 2`` (Hann also at
  ``length / 4``), which the mixer uses to hide the base pose completely where grains cover
  the timeline.

Every tapering window takes ``floor`` (default :data:`DEFAULT_FLOOR`): the result is
``floor + (1 - floor) * shape``, so a grain's first and last frames always carry at least
``floor`` of its weight. ``floor=0`` gives the bare shape, ``floor=1`` a rectangle.

Windows and their parameters (all dimensionless):

=============  ==============================  =============================================
name           parameters (default)            shape on ``x`` in (0, 1)
=============  ==============================  =============================================
``hann``       ``floor`` (0.05)                ``sin(pi x)^2``
``tukey``      ``alpha`` (0.5), ``floor``      flat top, cosine tapers over ``alpha / 2`` of
                                               the length at each end; ``alpha=0`` is a
                                               rectangle, ``alpha=1`` the Hann window
``triangle``   ``floor``                       ``1 - |2 x - 1|``
``gaussian``   ``sigma`` (0.4), ``floor``      ``exp(-((2 x - 1) / sigma)^2 / 2)``: ``sigma``
                                               is the standard deviation as a fraction of the
                                               *half* length (0.4: the ends sit 2.5 sigma out)
``rectangle``  none                            ``1``
=============  ==============================  =============================================

Parameter errors raise :class:`WindowError` (a ``ValueError``) with a one-line message that
names the window and the parameter; the score checker adds the file, line and column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["WindowError", "WindowParam", "WINDOWS", "DEFAULT_FLOOR", "window", "window_params", "check_window"]

#: Default ``floor`` of the tapering windows: a grain's end frames keep 5 % of its weight.
DEFAULT_FLOOR = 0.05


class WindowError(ValueError):
    """An unknown window name or a bad window parameter."""


@dataclass(frozen=True)
class WindowParam:
    """A window parameter: default and the closed/open interval it must lie in."""

    default: float
    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    doc: str = ""

    def check(self, window_name: str, param: str, value: object) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise WindowError(f"window '{window_name}': {param} must be a number, got {value!r}")
        v = float(value)
        bad = (not math.isfinite(v) or v < self.low or v > self.high
               or (self.low_open and v == self.low) or (self.high_open and v == self.high))
        if bad:
            lo = "(" if self.low_open else "["
            hi = ")" if self.high_open else "]"
            high = "inf" if math.isinf(self.high) else f"{self.high:g}"
            raise WindowError(f"window '{window_name}': {param} must be in {lo}{self.low:g}, {high}{hi}, got {v:g}")
        return v


_FLOOR = WindowParam(DEFAULT_FLOOR, 0.0, 1.0, doc="weight of the grain's end frames (minimum of the window)")


def _grid(length: int) -> np.ndarray:
    return (np.arange(length, dtype=np.float64) + 0.5) / length


def _hann(x: np.ndarray) -> np.ndarray:
    return np.sin(np.pi * x) ** 2


def _tukey(x: np.ndarray, alpha: float) -> np.ndarray:
    if alpha == 0.0:
        return np.ones_like(x)
    edge = np.minimum(x, 1.0 - x)  # distance to the nearer end, in lengths
    half = alpha / 2.0
    taper = np.sin(np.pi * np.minimum(edge, half) / alpha) ** 2  # reaches 1 at edge == alpha / 2
    return np.where(edge >= half, 1.0, taper)


def _triangle(x: np.ndarray) -> np.ndarray:
    return 1.0 - np.abs(2.0 * x - 1.0)


def _gaussian(x: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * ((2.0 * x - 1.0) / sigma) ** 2)


@dataclass(frozen=True)
class _Window:
    shape: Callable[..., np.ndarray]
    params: dict[str, WindowParam]
    has_floor: bool


#: The windows by name, with their parameters (see the module docstring).
WINDOWS: dict[str, _Window] = {
    "hann": _Window(_hann, {"floor": _FLOOR}, True),
    "tukey": _Window(_tukey, {"alpha": WindowParam(0.5, 0.0, 1.0, doc="tapered fraction of the length"),
                              "floor": _FLOOR}, True),
    "triangle": _Window(_triangle, {"floor": _FLOOR}, True),
    "gaussian": _Window(_gaussian, {"sigma": WindowParam(0.4, 0.0, math.inf, low_open=True, high_open=True,
                                                         doc="standard deviation / half length"),
                                    "floor": _FLOOR}, True),
    "rectangle": _Window(lambda x: np.ones_like(x), {}, False),
}


def window_params(name: str) -> dict[str, WindowParam]:
    """The parameters window ``name`` accepts (name -> :class:`WindowParam`)."""
    try:
        return dict(WINDOWS[name].params)
    except KeyError:
        raise WindowError(f"unknown window '{name}' (known: {', '.join(WINDOWS)})") from None


def check_window(name: str, **params: float) -> dict[str, float]:
    """Validate a window name and its parameters without computing it.

    Returns the full parameter set with defaults filled in. Raises :class:`WindowError` for an
    unknown window, an unknown parameter or a value out of range.
    """
    spec = window_params(name)
    unknown = sorted(set(params) - set(spec))
    if unknown:
        accepted = ", ".join(spec) if spec else "no parameters"
        raise WindowError(f"window '{name}' has no parameter '{unknown[0]}' (it takes {accepted})")
    return {p: s.check(name, p, params.get(p, s.default)) for p, s in spec.items()}


def window(name: str, length: int, **params: float) -> np.ndarray:
    """Window ``name`` sampled at ``length`` frames: ``(length,)`` float32 in ``[0, 1]``.

    Parameters
    ----------
    name : ``"hann"``, ``"tukey"``, ``"triangle"``, ``"gaussian"`` or ``"rectangle"``.
    length : number of grain frames, ``>= 1``.
    **params : the window's parameters (module docstring); missing ones take their defaults.

    Raises :class:`WindowError` for a bad name, parameter or length.
    """
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or length < 1:
        raise WindowError(f"window '{name}': length must be a whole number >= 1, got {length!r}")
    values = check_window(name, **params)
    w = WINDOWS[name]
    shape_args = {k: v for k, v in values.items() if k != "floor"}
    y = w.shape(_grid(int(length)), **shape_args)
    if w.has_floor:
        floor = values["floor"]
        y = floor + (1.0 - floor) * y
    return np.clip(y, 0.0, 1.0).astype(np.float32)
