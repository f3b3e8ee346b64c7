"""Whether a voice's windows cover the timeline: the static check behind `gdance check`'s warning.

Grains ``L`` frames long start every ``H`` frames; frame ``n`` of the steady state is covered by
the windows of every grain that overlaps it, ``sum_k w[n + k H]``. Where that sum falls below 1
(thin) or to 0 (a gap), the mixer (:mod:`engine.rendering.mix`, ``base_rule="hold"``) plays the
held mix of the grains so far there and eases into each new grain; the score still renders, so
this is a warning, not an error.

The check takes each voice's widest possible spacing of onsets: the smallest density its signal
can take (the static bounds of ``density``, ``hop`` or ``overlap``, a MIDI binding's range
included), stretched by the largest jitter (an onset can come ``jitter`` of an interval late,
the next one on time), in whole frames; and the window at the corners of its parameters' static
ranges (a lower ``floor`` or a wider taper covers less). Voices on music events (``on beats``)
take the widest gap between their onsets.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .program import VoiceProgram
from .windows import WINDOWS, window, window_params

__all__ = ["Coverage", "coverage_at", "voice_coverage"]


@dataclass(frozen=True)
class Coverage:
    """The thinnest steady-state coverage a voice can give.

    ``least``: the smallest sum of window amounts on a frame (0: a gap). ``hop``: the onset
    spacing in frames that gives it; ``density``: the density (grains/s) behind that spacing
    (None for music events). ``covering_hop``: the widest spacing in frames that still covers
    every frame (0 if none does); ``covering_density``: the density that spacing needs.
    """

    least: float
    hop: int
    density: float | None
    covering_hop: int
    covering_density: float | None


def coverage_at(family: str, params: dict[str, float], length: int, hop: int) -> float:
    """Smallest ``sum_k w[n + k hop]`` over the frames ``n`` of one period (``hop >= 1``)."""
    w = np.asarray(window(family, length, **params), dtype=np.float64)
    hop = max(int(hop), 1)
    return float(min(w[n::hop].sum() if n < length else 0.0 for n in range(hop)))


def _window_corners(voice: VoiceProgram) -> list[dict[str, float]]:
    """The window's parameters at every corner of their static ranges (clipped to their limits)."""
    spec = window_params(voice.window.family) if voice.window.family in WINDOWS else {}
    choices = []
    for name, p in spec.items():
        sig = voice.window.params.get(name)
        lo, hi = sig.bounds() if sig is not None else (p.default, p.default)
        values = []
        for v in (lo, hi):
            v = min(max(v if math.isfinite(v) else p.default, p.low), p.high)
            if (p.low_open and v <= p.low) or (p.high_open and v >= p.high):
                v = p.default
            values.append(v)
        choices.append([(name, v) for v in sorted(set(values))])
    return [dict(c) for c in itertools.product(*choices)] if choices else [{}]


def voice_coverage(voice: VoiceProgram, fps: float) -> Coverage | None:
    """The thinnest coverage of ``voice`` on a timeline at ``fps`` (None if its spacing is unknown)."""
    length = int(voice.grain_frames)
    j_hi = min(max(voice.jitter.bounds()[1], 0.0), 1.0) if math.isfinite(voice.jitter.bounds()[1]) else 1.0
    if voice.onsets is not None:
        times = np.asarray(voice.onsets, dtype=np.float64)
        if times.size < 2:
            return None
        gap = float(np.diff(times).max()) * fps
        density = None
    else:
        d_lo = voice.density.bounds()[0]
        if not (math.isfinite(d_lo) and d_lo > 0):
            return None
        gap = fps / d_lo
        density = d_lo
    hop = max(1, math.ceil(gap * (1.0 + j_hi) - 1e-9))
    corners = _window_corners(voice)
    least = min(coverage_at(voice.window.family, c, length, hop) for c in corners)
    covering = 0
    for h in range(min(hop, length), 0, -1):  # the widest spacing that covers every frame
        if min(coverage_at(voice.window.family, c, length, h) for c in corners) >= 1.0:
            covering = h
            break
    need = fps * (1.0 + j_hi) / covering if covering else None
    return Coverage(least, hop, density, covering, need)
