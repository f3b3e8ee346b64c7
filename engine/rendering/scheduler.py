"""The scheduler: when a voice's grain events happen.

A voice is an oscillator. Its *phase* advances by ``density(t) / fps`` every frame; each time
the phase passes a whole number a grain event starts. So the first event is at time 0, a
constant density of 25/s at 50 fps gives an event every 2 frames, and a density that changes
(a ramp, a MIDI knob) changes the spacing from the next event on. The same accumulation runs
frame by frame in a live performance and over a whole array of frames offline, with the same
float64 additions in the same order (``np.cumsum`` adds sequentially), so both give the same
events.

Jitter then *delays* each onset by up to ``jitter`` of the local interval, uniformly, drawn
from the voice's own generator. Delaying only (never moving an onset earlier) keeps the
schedule causal: whether an event exists is decided at its undelayed frame, from densities
before it, so a controller change never affects an event that has already sounded.

The streaming form (:func:`onsets_in_block`, :class:`SchedulerState`) runs the accumulator
over consecutive blocks of frames and gives, block by block, exactly the events of one call
over all frames (the carried phase continues the same sequential sum).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Onsets", "SchedulerState", "onsets_from_density", "onsets_in_block", "onsets_at_times", "apply_jitter",
           "jitter_delays"]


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


@dataclass
class SchedulerState:
    """What the accumulator carries from one block of frames to the next.

    phase : the phase before the block's first frame; next_event : number of the next event.
    """

    phase: float = 0.0
    next_event: int = 0


def onsets_in_block(density: np.ndarray, fps: float, frame0: int, state: SchedulerState) -> Onsets:
    """Onsets starting in frames ``frame0 .. frame0 + len(density) - 1`` (``density`` is theirs).

    Continues ``state`` (updated in place). Over consecutive blocks the events, frames and
    intervals are bit-identical to :func:`onsets_from_density` over all frames at once.
    """
    d = np.asarray(density, dtype=np.float64)
    if d.ndim != 1:
        raise ValueError(f"density must be one value per frame, got shape {d.shape}")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("density must be finite and >= 0")
    empty = Onsets(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    if d.size == 0:
        return empty
    # phase[i] = phase before frame frame0 + i; one sequential sum continued from the carry.
    phase = np.cumsum(np.concatenate([[state.phase], d / fps]))
    first = state.next_event
    last = int(np.floor(phase[-2] + 1e-12))
    state.phase = float(phase[-1])
    if last < first:
        return empty
    state.next_event = last + 1
    n = np.arange(first, last + 1, dtype=np.float64)
    local = np.searchsorted(phase[:-1], n - 1e-12, side="left").astype(np.int64)
    dens = d[local]
    interval = np.where(dens > 0, 1.0 / np.maximum(dens, 1e-300), np.inf)
    frames = local + int(frame0)
    return Onsets(frames, frames / fps, interval)


def onsets_at_times(times: np.ndarray, fps: float, frame0: int, frame1: int) -> Onsets:
    """Onsets at listed score ``times`` (sorted seconds: a voice ``on beats``) that start in
    frames ``frame0 .. frame1 - 1``: each at its nearest frame (within half a frame of the time).

    ``interval`` is the time to the next listed onset (the last one's is its predecessor's), so
    jitter delays by a fraction of the local beat. Stateless: any partition into blocks gives the
    same onsets.
    """
    t = np.asarray(times, dtype=np.float64)
    frames = np.rint(t * fps).astype(np.int64)
    lo, hi = np.searchsorted(frames, [frame0, frame1], side="left")
    if hi <= lo:
        return Onsets(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    gaps = np.diff(t)
    interval = np.concatenate([gaps, gaps[-1:] if gaps.size else [np.inf]])
    f = frames[lo:hi]
    return Onsets(f, f / fps, interval[lo:hi])


def jitter_delays(onsets: Onsets, jitter: np.ndarray, fps: float, rng: np.random.Generator) -> np.ndarray:
    """Frames each onset is delayed by: ``rint(u * jitter * interval * fps)``, ``u ~ U(0, 1)``.

    One draw per onset whose ``jitter`` is > 0, in onset order (onsets with jitter 0 draw
    nothing and are not moved, so ``jitter 0`` changes nothing); an infinite interval (density
    0) gives no delay. Returns ``(E,)`` int64 >= 0.
    """
    j = np.asarray(jitter, dtype=np.float64)
    out = np.zeros(len(onsets), np.int64)
    on = j > 0
    if not on.any():
        return out
    u = rng.random(int(np.count_nonzero(on)))
    iv = onsets.interval[on]
    shift = u * j[on] * np.where(np.isfinite(iv), iv, 0.0)
    out[on] = np.rint(shift * fps).astype(np.int64)
    return out


def apply_jitter(onsets: Onsets, jitter: np.ndarray, fps: float, num_frames: int,
                 rng: np.random.Generator) -> Onsets:
    """Delay each onset by :func:`jitter_delays`; onsets delayed to ``num_frames`` or later are
    dropped; the rest are re-sorted by frame (stable: equal frames keep their order)."""
    if len(onsets) == 0 or not np.any(np.asarray(jitter) > 0):
        return onsets
    frames = onsets.frames + jitter_delays(onsets, jitter, fps, rng)
    keep = frames < num_frames
    frames, interval = frames[keep], onsets.interval[keep]
    order = np.argsort(frames, kind="stable")
    frames = frames[order]
    return Onsets(frames, frames / fps, interval[order])
