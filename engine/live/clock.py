"""A real-time frame clock: frame ``k`` is due at ``start + k / fps`` on the monotonic clock.

Deadlines are absolute, computed from the start time and the frame index, never by adding up
sleeps: a late wake-up (the OS overshooting a sleep, a slow frame) delays that one frame but
never the ones after it, so the clock cannot drift. Over a 60 s run the lateness of the last
frame (:attr:`ClockStats.drift_frames`) stays well under a frame unless the machine stalls.

The clock counts **missed deadlines**: frames whose deadline had already passed when the loop
came to wait for them (the previous frame's work ran over). A late frame is still produced --
a take never skips frames, so its recording replays exactly -- the loop just catches up.

It also records each frame's **compute time** (wall time between :meth:`FrameClock.frame_started`
and :meth:`FrameClock.frame_done`), reported as p50 / p99 / max, and the thread's CPU time over
the same span: on a busy machine the wall time includes time the OS gave to other processes,
the CPU time is the frame's own work.

``now`` and ``sleep`` are injectable so the deadline arithmetic is tested without real time.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["FrameClock", "ClockStats", "request_realtime_priority"]

#: A long wait first sleeps until this many seconds before the deadline, then sleeps the rest:
#: the second, short sleep starts from a fresh reading of the clock, so the wake-up error is
#: that of one short sleep (~0.05-0.1 ms on Linux), not of a long one.
_SPIN = 0.0005


@dataclass(frozen=True)
class ClockStats:
    """Summary of a run.

    frames : frames waited for.
    missed : frames whose deadline had passed before the loop waited for them.
    compute_p50_ms, compute_p99_ms, compute_max_ms : per-frame compute time, wall (milliseconds).
    cpu_p50_ms, cpu_p99_ms : per-frame CPU time of the loop's thread over the same spans.
    lateness_max_ms : the latest any frame started after its deadline (milliseconds).
    drift_frames : how late the last frame started, in frames (the clock's drift over the run).
    elapsed_s : wall time from start to the last frame's start (seconds).
    """

    frames: int
    missed: int
    compute_p50_ms: float
    compute_p99_ms: float
    compute_max_ms: float
    cpu_p50_ms: float
    cpu_p99_ms: float
    lateness_max_ms: float
    drift_frames: float
    elapsed_s: float

    def summary(self) -> str:
        return (f"{self.frames} frames, {self.missed} missed deadlines, compute p50 {self.compute_p50_ms:.2f} ms "
                f"p99 {self.compute_p99_ms:.2f} ms max {self.compute_max_ms:.2f} ms (CPU p99 {self.cpu_p99_ms:.2f} ms), "
                f"drift {self.drift_frames:+.3f} frames")


class FrameClock:
    """Paces a loop at ``fps`` frames per second.

    Usage::

        clock = FrameClock(60.0)
        clock.start()
        for k in range(n):
            clock.wait(k)          # sleep until frame k is due
            clock.frame_started()
            ...                    # compute and send frame k
            clock.frame_done()
        print(clock.stats().summary())

    ``realtime=False`` never sleeps (offline rendering through the same loop; stats still
    record compute times, and no deadline counts as missed).
    """

    def __init__(self, fps: float, realtime: bool = True, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, cpu: Callable[[], float] = time.thread_time):
        if not (fps > 0 and math.isfinite(fps)):
            raise ValueError(f"fps must be a positive number, got {fps}")
        self.fps = float(fps)
        self.realtime = realtime
        self.now = now
        self._sleep = sleep
        self._cpu = cpu
        self.t0: float | None = None
        self.missed = 0
        self.missed_frames: list[int] = []  # index of every frame that missed its deadline
        self._frames = 0
        self._last_lateness = 0.0
        self._max_lateness = 0.0
        self._last_start = 0.0
        self._compute = np.zeros((1024, 2), np.float64)  # wall, cpu
        self._n_compute = 0
        self._c0: float | None = None
        self._cpu0 = 0.0

    def start(self, at: float | None = None) -> None:
        """Frame 0 is due at ``at`` (default: now)."""
        self.t0 = self.now() if at is None else float(at)

    def deadline(self, frame: int) -> float:
        """Monotonic time at which ``frame`` is due: ``t0 + frame / fps``."""
        if self.t0 is None:
            raise RuntimeError("start() the clock first")
        return self.t0 + frame / self.fps

    def wait(self, frame: int) -> float:
        """Sleep until ``frame`` is due; returns how late it started (seconds, >= 0).

        Counts a missed deadline when the deadline had already passed on entry.
        """
        if self.t0 is None:
            self.start()
        self._frames += 1
        if not self.realtime:
            self._last_lateness = 0.0
            self._last_start = self.now()
            return 0.0
        due = self.deadline(frame)
        t = self.now()
        if t > due and self._frames > 1:  # the first frame waited for has no frame before it to run over
            self.missed += 1
            self.missed_frames.append(int(frame))
        else:
            while True:
                left = due - t
                if left <= 0:
                    break
                self._sleep(left - _SPIN if left > 2 * _SPIN else left)
                t = self.now()
        late = max(0.0, t - due)
        self._last_lateness = late
        self._max_lateness = max(self._max_lateness, late)
        self._last_start = t
        return late

    def frame_started(self) -> None:
        """Mark the start of a frame's work."""
        self._c0 = self.now()
        self._cpu0 = self._cpu()

    def frame_done(self) -> float:
        """Mark the end of a frame's work; returns its compute time in seconds."""
        if self._c0 is None:
            raise RuntimeError("frame_done() without frame_started()")
        dt = self.now() - self._c0
        dcpu = self._cpu() - self._cpu0
        self._c0 = None
        if self._n_compute == self._compute.shape[0]:
            self._compute = np.concatenate([self._compute, np.zeros_like(self._compute)])
        self._compute[self._n_compute] = (dt, dcpu)
        self._n_compute += 1
        return dt

    @property
    def compute_times(self) -> np.ndarray:
        """``(frames,)`` compute (wall) time of every finished frame, seconds."""
        return self._compute[: self._n_compute, 0]

    @property
    def cpu_times(self) -> np.ndarray:
        """``(frames,)`` CPU time of the loop's thread in every finished frame, seconds."""
        return self._compute[: self._n_compute, 1]

    def stats(self) -> ClockStats:
        c = self.compute_times * 1e3
        u = self.cpu_times * 1e3
        p50, p99, cmax, u50, u99 = (
            (float(np.percentile(c, 50)), float(np.percentile(c, 99)), float(c.max()), float(np.percentile(u, 50)),
             float(np.percentile(u, 99))) if c.size else (0.0,) * 5)
        elapsed = 0.0 if self.t0 is None else self._last_start - self.t0
        return ClockStats(frames=self._frames, missed=self.missed, compute_p50_ms=p50, compute_p99_ms=p99,
                          compute_max_ms=cmax, cpu_p50_ms=u50, cpu_p99_ms=u99, lateness_max_ms=self._max_lateness * 1e3,
                          drift_frames=self._last_lateness * self.fps, elapsed_s=elapsed)


def request_realtime_priority(priority: int = 10) -> str | None:
    """Ask the OS to run this thread (and threads it starts later) under ``SCHED_FIFO``.

    On a busy machine a normal process waits behind others for the CPU, which shows up as
    frames whose wall time is several times their CPU time; a real-time thread runs as soon as
    it wakes. The live loop sleeps most of each frame, and Linux keeps 5 % of the CPU for normal
    processes by default, so the rest of the system stays responsive. Needs root or
    ``CAP_SYS_NICE`` (or an rtprio limit, as audio users have); Linux only.

    Returns None on success, else a one-line reason (the loop then runs at normal priority).
    """
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is not available on this system"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError) as e:
        return f"could not switch to real-time scheduling ({e.strerror or e}); running at normal priority"
    return None
