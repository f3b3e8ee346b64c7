"""The live loop: frames in real time, MIDI controllers in, OSC out, the take recorded.

:func:`run_live` drives any :class:`LiveSource` -- the score renderer (``engine.rendering.offline``'s
``make_live_source``) or the :class:`ReplaySource` the tests use -- at its frame rate::

    source.start()                                 if the source has it (real time only): render in its own process
    for frame k = 0, 1, ...:                      (until --duration, the source's end, or Ctrl-C)
        wait until start + k / fps                 engine.live.clock.FrameClock (absolute deadlines)
        t = k / fps                                the frame's score time
        t' = (k + d) / fps                         d = the source's control_delay (0 if it has none)
        for each MIDI message queued since frame k-1:
            bound control change -> kept as the latest value of its (channel, cc)
            anything else        -> ignored and counted (unbound / other / malformed)
        for each (channel, cc) with a latest value: source.set_controller(ch, cc, value, t');
            record (t', ch, cc, value)     (a burst costs one change per controller per frame)
        poses = source.next_frame()                one (root_position, rotations) per dancer
        send poses over OSC                        engine.live.osc (one bundle per frame)
        source.work(next deadline - margin)        if the source has it: render ahead while waiting
    source.stop()                                  stops the renderer (its error, if any, is raised)
    write the take (-o, atomically) and the recorded controllers (--record, a .mid)

A message therefore takes effect at the score time of the ``d``-th frame after the first frame
computed after it arrived (``d`` = 0: that frame; the score renderer uses ``d`` = 2, so that
its render process re-renders after a change while the frames before it play), and it is
recorded with exactly that time. Offline, a :class:`~engine.rendering.controllers.ControllerTimeline` read from the ``.mid``
gives the same values at the same score times, so the take replays to the same frames: a
source only has to evaluate its controllers *as of score time* ``t`` -- from the values set by
:meth:`LiveSource.set_controller`, or by appending them to its own ``ControllerTimeline`` and
evaluating that, as the offline renderer does.

Frames are never skipped: when a frame runs late the loop catches up on the next deadlines and
counts a missed deadline (engine.live.clock), so the take always holds every frame.
"""

from __future__ import annotations

import collections
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol, runtime_checkable

import numpy as np

from corpus import quat
from corpus.errors import GdanceError
from corpus.motion import Motion, Skeleton
from engine.live.clock import ClockStats, FrameClock
from engine.rendering.controllers import (
    ControllerTimeline,
    MessageCounts,
    classify_message,
    write_midi_file,
)

__all__ = ["LiveSource", "ReplaySource", "TimelinePlayer", "LiveResult", "StatusLine", "run_live",
           "check_take_path", "check_record_path"]

#: Seconds before the next deadline at which a source's ``work`` must have returned.
WORK_MARGIN_S = 0.003

Pose = tuple[np.ndarray, np.ndarray]  # (root_position (3,), local rotations (J, 4))


@runtime_checkable
class LiveSource(Protocol):
    """What :func:`run_live` plays. The renderer's live source implements this.

    Attributes
    ----------
    fps : float
        Frame rate of the frames :meth:`next_frame` produces.
    duration : float or None
        Seconds after which the source is done (the score's length); ``None``: never.
    """

    fps: float
    duration: float | None

    def dancers(self) -> list[tuple[str, Skeleton]]:
        """``(name, skeleton)`` of every dancer, in order (OSC dancer index = position here)."""
        ...

    def bindings(self) -> Collection[tuple[int, int]]:
        """``(channel 1..16, cc 0..127)`` pairs the source listens to; other controllers are ignored."""
        ...

    def set_controller(self, channel: int, cc: int, value: int, time: float) -> None:
        """Controller ``(channel, cc)`` is ``value`` (0..127) from score time ``time`` on.

        Called before :meth:`next_frame` computes the frame at score time ``time`` (or, for a
        source with ``control_delay = d`` -- optional, default 0 -- the frame ``d`` frames
        before it); the change must affect the frames from ``time`` on exactly as an offline
        render with the same :class:`~engine.rendering.controllers.ControllerTimeline` would. An optional
        ``work(deadline)`` is called after each frame with the next frame's deadline
        (``time.monotonic()``) minus a margin: the source may prepare frames until then.
        """
        ...

    def next_frame(self) -> list[Pose]:
        """The next frame: per dancer ``(root_position (3,) float32, rotations (J, 4) float32)``."""
        ...

    def motions(self) -> list[Motion]:
        """Every frame produced so far, one :class:`Motion` per dancer (the take)."""
        ...

    def bound_parameters(self) -> dict[str, float]:
        """Current value of every controller-bound parameter, by a name for the status line."""
        ...


# ---- a simple source: replay a recorded take -----------------------------------------------------

class ReplaySource:
    """Plays a recorded take in a loop, with two parameters bound to MIDI controllers.

    * ``speed``: channel 1 cc 1 -> playback rate 0..2 (linear; default 1 = as recorded);
    * ``turn``: channel 1 cc 2 -> turns the dancer about the vertical axis through the stage
      origin, -180..180 degrees (default 0).

    The bindings are :class:`engine.score.signals.Midi` signals, mapped as a score's
    ``midi cc 1 ch 1 -> 0..2 default 1`` would be. Frames between recorded frames are
    interpolated (slerp, lerp); when playback passes the end it wraps to ``start``.
    Deterministic: the same controller changes at the same score times give the same frames.

    ``motion``: the take; ``fps``: output frame rate (default the take's); ``start``: first
    source frame (e.g. 8 to skip the CMU takes' T-pose blend-in); ``name``: the dancer's name.
    """

    SPEED = (1, 1)
    TURN = (1, 2)

    def __init__(self, motion: Motion, fps: float | None = None, start: int = 0, name: str = "dancer",
                 duration: float | None = None):
        from engine.score.signals import Midi

        if motion.num_frames < 2 + start:
            raise GdanceError(f"a replayed take needs at least {start + 2} frames, {motion.name or 'it'} has "
                              f"{motion.num_frames}")
        self.motion = motion
        self.fps = float(motion.fps if fps is None else fps)
        self.duration = duration
        self.name = name
        self.start = int(start)
        self._speed = Midi(*self.SPEED, 0.0, 2.0, default=1.0)
        self._turn = Midi(*self.TURN, -180.0, 180.0, default=0.0)
        self._values: dict[tuple[int, int], int] = {}
        self._params = (self._param(self._speed), self._param(self._turn))
        self._pos = float(self.start)
        self._roots: list[np.ndarray] = []
        self._rots: list[np.ndarray] = []
        self._rot64 = motion.rotations.astype(np.float64)
        self._root64 = motion.root_positions.astype(np.float64)

    def dancers(self) -> list[tuple[str, Skeleton]]:
        return [(self.name, self.motion.skeleton)]

    def bindings(self) -> set[tuple[int, int]]:
        return {self.SPEED, self.TURN}

    def set_controller(self, channel: int, cc: int, value: int, time: float) -> None:
        self._values[(int(channel), int(cc))] = int(value)
        # the bindings do not depend on time: evaluate them when a controller moves, not per frame
        self._params = (self._param(self._speed), self._param(self._turn))

    def _param(self, sig) -> float:
        return float(sig.evaluate(0.0, None, self._values)[0])

    def bound_parameters(self) -> dict[str, float]:
        return {"speed": self._params[0], "turn": self._params[1]}

    def next_frame(self) -> list[Pose]:
        speed, turn = self._params
        last = self.motion.num_frames - 1
        i = min(int(math.floor(self._pos)), last - 1)
        f = self._pos - i
        rot = quat.slerp(self._rot64[i], self._rot64[i + 1], f)
        root = self._root64[i] + (self._root64[i + 1] - self._root64[i]) * f
        if turn != 0.0:
            q = quat.from_yaw(np.radians(turn))
            rot[0] = quat.multiply(q, rot[0])
            root = quat.rotate(q, root)
        pose = (root.astype(np.float32), rot.astype(np.float32))
        self._roots.append(pose[0])
        self._rots.append(pose[1])
        self._pos += speed * self.motion.fps / self.fps
        if self._pos >= last:
            span = last - self.start
            self._pos = self.start + (self._pos - self.start) % span
        return [pose]

    def motions(self) -> list[Motion]:
        j = self.motion.skeleton.num_joints
        roots = np.array(self._roots, np.float32).reshape(-1, 3)
        rots = np.array(self._rots, np.float32).reshape(-1, j, 4)
        return [Motion(self.motion.skeleton, self.fps, roots, rots, name=self.name)]


# ---- a controller input that plays a recorded timeline ---------------------------------------------

class TimelinePlayer:
    """Feeds a :class:`~engine.rendering.controllers.ControllerTimeline` into the live loop: each frame, the events
    whose time has come (``time <= t``) as raw control-change bytes -- a recorded take played
    back in place of a MIDI port."""

    def __init__(self, timeline: ControllerTimeline):
        self.timeline = timeline
        self.name = "recorded controllers"
        self._next = 0

    def drain(self, time: float) -> list[tuple[int, int, int]]:
        end = int(np.searchsorted(self.timeline.times, time, side="right"))
        sl = slice(self._next, end)
        self._next = max(self._next, end)
        return [(0xB0 | (c - 1), n, v) for c, n, v in zip(self.timeline.channels[sl].tolist(),
                                                            self.timeline.ccs[sl].tolist(),
                                                            self.timeline.values[sl].tolist())]

    def close(self) -> None:
        pass


# ---- status line -----------------------------------------------------------------------------------

class StatusLine:
    """A one-line status (``\\r``-rewritten) on a terminal: score time, bound parameters,
    MIDI events per second over the last second, missed deadlines. At most 4 updates a second.

    ``stream``: where to write (default stderr); ``enabled``: default only if it is a terminal.
    """

    def __init__(self, stream: IO[str] | None = None, enabled: bool | None = None, interval: float = 0.25):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = (getattr(self.stream, "isatty", lambda: False)() if enabled is None else enabled)
        self.interval = interval
        self._last = -math.inf
        self._width = 0
        self._arrivals: collections.deque[tuple[float, int]] = collections.deque()

    def count(self, now: float, n: int) -> None:
        if n:
            self._arrivals.append((now, n))

    def rate(self, now: float) -> float:
        while self._arrivals and self._arrivals[0][0] < now - 1.0:
            self._arrivals.popleft()
        return float(sum(n for _, n in self._arrivals))

    def update(self, now: float, score_time: float, params: Callable[[], dict[str, float]] | None,
               missed: int) -> None:
        """Redraw if due; ``params`` (called only then) gives the bound parameters' values."""
        if not self.enabled or now - self._last < self.interval:
            return
        self._last = now
        ps = "  ".join(f"{k} {v:.3g}" for k, v in (params() if params else {}).items())
        line = f"t {score_time:8.2f} s | {ps or 'no bound parameters'} | {self.rate(now):5.1f} ev/s | missed {missed}"
        pad = max(0, self._width - len(line))
        self._width = len(line)
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()

    def finish(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()


# ---- the loop ----------------------------------------------------------------------------------------

@dataclass
class LiveResult:
    """What a live run did."""

    frames: int
    fps: float
    stopped_by: str  # "duration", "end of source", "interrupt"
    timeline: ControllerTimeline
    counts: MessageCounts
    clock: ClockStats
    osc_sent: int = 0
    osc_errors: int = 0
    written: list[Path] = field(default_factory=list)
    #: Times the source rendered again from an earlier state after controller changes (its
    #: ``renders - 1``; the loop applies at most one change per controller and frame, so a
    #: burst costs at most one re-render per frame); None for a source that does not render.
    rerenders: int | None = None

    @property
    def seconds(self) -> float:
        return self.frames / self.fps

    def summary(self) -> str:
        osc = f", {self.osc_sent} OSC bundles ({self.osc_errors} failed)" if self.osc_sent or self.osc_errors else ""
        wrote = f"; wrote {', '.join(str(p) for p in self.written)}" if self.written else ""
        again = f"; {self.rerenders} re-renders" if self.rerenders is not None else ""
        return (f"{self.frames} frames ({self.seconds:.2f} s, stopped by {self.stopped_by}); MIDI: "
                f"{self.counts.summary()}; {self.clock.summary()}{again}{osc}{wrote}")


class _StopFlag:
    """SIGINT/SIGTERM set a flag the loop checks each frame (a frame is never cut in half);
    a second Ctrl-C interrupts at once."""

    def __init__(self):
        self.stopped = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_StopFlag":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.stopped and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.stopped = True

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def check_take_path(path: str | Path) -> Path:
    """Fail before a run when the take cannot be written: wrong extension or missing folder."""
    p = Path(path)
    if p.suffix.lower() not in (".bvh", ".npz"):
        raise GdanceError(f"the take must end in .bvh or .npz (found '{p.suffix or 'no extension'}')", str(p))
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise GdanceError("output folder does not exist", str(parent))
    return p


def check_record_path(path: str | Path) -> Path:
    """Fail before a run when the recording cannot be written."""
    p = Path(path)
    if p.suffix.lower() not in (".mid", ".midi"):
        raise GdanceError(f"the recording must end in .mid (found '{p.suffix or 'no extension'}')", str(p))
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise GdanceError("output folder does not exist", str(parent))
    return p


def run_live(source: LiveSource, fps: float | None = None, duration: float | None = None, midi_in: Any = None,
             osc_out: Any = None, record_path: str | Path | None = None, take_path: str | Path | None = None,
             status: StatusLine | bool | None = None, realtime: bool = True,
             clock: FrameClock | None = None, music: Any = None) -> LiveResult:
    """Play ``source`` in real time (module docstring) and return what happened.

    Parameters
    ----------
    source : LiveSource
    fps : frames per second (default ``source.fps``; must equal it -- a source renders at its rate).
    duration : seconds to run (default ``source.duration``; ``None`` for both: until Ctrl-C).
    midi_in : anything with ``drain(score_time) -> list of messages`` -- a
        :class:`~engine.live.midi_ports.MidiInput` (a port), a :class:`TimelinePlayer`, or ``None``.
    osc_out : an :class:`~engine.live.osc.OscFrameSender`, ``(host, port)``, or ``None``.
    record_path : ``.mid`` to write the applied controller changes to (:func:`~engine.rendering.controllers.write_midi_file`).
    take_path : ``.bvh`` or ``.npz`` to write the take to (:func:`engine.rendering.output.write_output`).
    status : a :class:`StatusLine`, True/False, or None (a status line when stderr is a terminal).
    realtime : False runs as fast as it can (same frames; used to re-render a recording).
    clock : a prepared :class:`~engine.live.clock.FrameClock` (default: a new one at ``fps``).
    music : a :class:`~engine.live.audio.MusicPlayer` started with frame 0 (its recording's start
        plays when frame 0 is due), or ``None``.

    SIGINT / SIGTERM stop the run after the current frame; the take and the recording are
    written either way (also when the source raises, before the error propagates).
    """
    from engine.live.osc import OscFrameSender

    fps = float(source.fps if fps is None else fps)
    if not math.isclose(fps, float(source.fps)):
        raise GdanceError(f"the source renders at {source.fps:g} fps; cannot run it at {fps:g}")
    explicit_duration = duration is not None
    duration = source.duration if duration is None else duration
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise GdanceError(f"--duration must be a positive number of seconds, got {duration:g}")
    n_frames = None if duration is None else max(1, int(round(duration * fps)))
    take_path = None if take_path is None else check_take_path(take_path)
    record_path = None if record_path is None else check_record_path(record_path)
    dancers = source.dancers()
    own_sender = False
    if osc_out is not None and not isinstance(osc_out, OscFrameSender):
        host, port = osc_out
        try:
            osc_out = OscFrameSender(host, port, [sk for _, sk in dancers])
        except OSError as e:  # an unknown host name
            raise GdanceError(f"cannot send OSC to {host}:{port} ({e.strerror or e})") from None
        own_sender = True
    if not isinstance(status, StatusLine):
        status = StatusLine(enabled=status)
    bound = set(source.bindings())
    delay = int(getattr(source, "control_delay", 0))
    work = getattr(source, "work", None)
    # A source that can render on its own (Performance.start: a child process) does so in real
    # time: the loop then only takes ready frames and never waits for a render.
    background = (getattr(source, "start", None), getattr(source, "stop", None)) if realtime else (None, None)
    if background[0] is None or background[1] is None:
        background = (None, None)
    clock = clock or FrameClock(fps, realtime=realtime)
    timeline = ControllerTimeline()
    counts = MessageCounts()
    k = 0
    stopped_by = "interrupt"
    error: BaseException | None = None
    try:
        with _StopFlag() as stop:
            if background[0] is not None:
                background[0]()  # returns once the first frames are ready: before the clock starts
            elif callable(getattr(source, "prepare", None)):
                source.prepare()  # a stepped source's first render, before the clock starts too
            clock.start()
            if music is not None:
                music.start(clock.deadline(0))
            while not stop.stopped:
                if n_frames is not None and k >= n_frames:
                    stopped_by = "duration" if explicit_duration else "end of source"
                    break
                clock.wait(k)
                clock.frame_started()
                t = k / fps
                # A change takes effect at frame k + delay (the source's control_delay: time for
                # it to re-render in the idle time below), and is recorded at that time; a
                # recording played back is drained up to that time, so it replays unshifted.
                t_apply = (k + delay) / fps
                items = midi_in.drain(t_apply) if midi_in is not None else ()
                # Coalesced: the last value of each controller, applied once (all take effect
                # at t_apply, so the earlier ones would be overwritten before any frame used them).
                latest: dict[tuple[int, int], int] = {}
                for item in items:
                    kind, ev = classify_message(item, bound)
                    counts.add(kind)
                    if kind == "applied":
                        key = (ev[0], ev[1])
                        if key in latest:
                            counts.coalesced += 1
                            del latest[key]  # ordered by last arrival
                        latest[key] = ev[2]
                for (ch, cc), value in latest.items():
                    source.set_controller(ch, cc, value, t_apply)
                    timeline.append(t_apply, ch, cc, value)
                poses = source.next_frame()
                if osc_out is not None:
                    osc_out.send_frame(k, t, poses)
                clock.frame_done()
                k += 1
                if work is not None and realtime:
                    # render ahead while waiting for the next deadline (not part of the frame's time)
                    work(clock.deadline(k) - WORK_MARGIN_S)
                if status.enabled:
                    now = time.monotonic()
                    status.count(now, len(items))
                    status.update(now, t, source.bound_parameters if bound else None, clock.missed)
    except BaseException as e:  # still save the take, then re-raise
        error = e
    finally:
        if background[1] is not None:
            try:
                background[1]()  # stops the renderer; raises its error, if it had one
            except BaseException as e:
                if error is None:
                    error = e
        status.finish()
        if own_sender:
            osc_out.close()
    timeline.duration = k / fps
    written: list[Path] = []
    if k and (take_path is not None or record_path is not None):
        try:
            if take_path is not None:
                from engine.rendering.output import write_output

                names = [n for n, _ in dancers]
                written += write_output(take_path, dict(zip(names, source.motions())))
            if record_path is not None:
                written.append(write_midi_file(record_path, timeline, fps, duration=k / fps))
        except BaseException:
            if error is None:
                raise
    if error is not None:
        raise error
    renders = getattr(source, "renders", None)
    return LiveResult(frames=k, fps=fps, stopped_by=stopped_by, timeline=timeline, counts=counts,
                      clock=clock.stats(), osc_sent=getattr(osc_out, "sent", 0),
                      osc_errors=getattr(osc_out, "send_errors", 0), written=written,
                      rerenders=None if renders is None else max(0, int(renders) - 1))
