"""The scheduler: when a voice's grain events happen.

A voice is an oscillator. Its *phase* advances by ``density(t) / fps`` every frame; each time
the phase passes a whole number a grain event starts. So the first event is at time 0, a
constant density of 25/s at 50 fps gives an event every 2 frames, and a density that changes
(a ramp, a MIDI knob) changes the spacing from the next event on. The same accumulation runs
frame by frame in a live performance and over a whole array of frames offline, with the same
float64 additions in the same order (``np.cumsum`` adds sequentially), so both give the same
events.

Jitter then moves each onset by up to ``jitter / 2`` of the local interval either way,
uniformly, drawn from the voice's own generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Onsets", "onsets_from_density", "apply_jitter"]


@dataclass
class Onsets:
    """Grain onsets of one voice.

    frames : ``(E,)`` int64 timeline frame each grain starts at (sorted; may repeat).
    times : ``(E,)`` float64 score time of each onset, seconds (``frames / fps``).
    interval : ``(E,)`` float64 local time between onsets, ``1 / density`` at the onset.
    """

    frames: np.ndarray
    times: np.ndarray
    interval: np.ndarray

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def onsets_from_density(density: np.ndarray, fps: float, phase0: float = 0.0) -> Onsets:
    """Onsets of a phase accumulator driven by a per-frame ``density`` (events per second).

    Parameters
    ----------
    density : ``(T,)`` float64, events per second at each timeline frame, ``>= 0``.
    fps : timeline frame rate.
    phase0 : phase before frame 0; the default 0 puts the first event at frame 0.

    Returns
    -------
    :class:`Onsets`: event ``n`` starts at the first frame ``f`` whose phase before the frame's
    own advance, ``phase0 + sum(density[:f]) / fps``, has reached ``n`` -- i.e. the frame at
    which the accumulator crosses an integer.
    """
    d = np.asarray(density, dtype=np.float64)
    if d.ndim != 1:
        raise ValueError(f"density must be one value per frame, got shape {d.shape}")
    if d.size == 0:
        empty = np.zeros(0)
        return Onsets(np.zeros(0, np.int64), empty, empty)
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("density must be finite and >= 0")
    # phase[f] = phase before frame f advances; phase[T] = the end.
    phase = np.concatenate([[phase0], phase0 + np.cumsum(d / fps)])
    first = int(np.ceil(phase0 - 1e-12))
    last = int(np.floor(phase[-2] + 1e-12))  # events must start on a frame < T
    if last < first:
        empty = np.zeros(0)
        return Onsets(np.zeros(0, np.int64), empty, empty)
    n = np.arange(first, last + 1, dtype=np.float64)
    frames = np.searchsorted(phase[:-1], n - 1e-12, side="left").astype(np.int64)
    dens = d[frames]
    interval = np.where(dens > 0, 1.0 / np.maximum(dens, 1e-300), np.inf)
    return Onsets(frames, frames / fps, interval)


def apply_jitter(onsets: Onsets, jitter: np.ndarray, fps: float, num_frames: int,
                 rng: np.random.Generator) -> Onsets:
    """Move each onset by ``(u - 0.5) * jitter * interval`` seconds, ``u ~ U(0, 1)`` per event.

    ``jitter`` ``(E,)`` in [0, 1] (0: no draw is made at all, so adding ``jitter 0`` changes
    nothing). Onsets are rounded to frames, kept inside ``0 .. num_frames - 1`` and re-sorted
    (stable, so equal frames keep their order).
    """
    j = np.asarray(jitter, dtype=np.float64)
    if len(onsets) == 0 or not np.any(j > 0):
        return onsets
    u = rng.random(len(onsets))
    shift = (u - 0.5) * j * np.where(np.isfinite(onsets.interval), onsets.interval, 0.0)
    frames = np.clip(np.rint(onsets.times * fps + shift * fps), 0, max(num_frames - 1, 0)).astype(np.int64)
    order = np.argsort(frames, kind="stable")
    frames = frames[order]
    return Onsets(frames, frames / fps, onsets.interval[order])
