"""Step a score's live performance frame by frame from Python: set a bound parameter, pull a frame.

::

    perf = Performance(engine.load_score("scores/midi.gds"), seed=3)
    for k in range(250):
        if k % 10 == 0:
            perf.set((1, 1), 20 + 15 * math.sin(k / 50))   # density knob, in grains per second
        poses = perf.next_frame()                           # one (root (3,), rotations (J, 4)) per dancer
    take = perf.motions()                                   # every frame so far, one Motion per dancer

A :class:`Performance` is a :class:`engine.live.loop.LiveSource`, so :func:`engine.live.loop.run_live`
plays it in real time too (MIDI in, OSC out); without MIDI it is driven by :meth:`set` /
:meth:`set_controller` and :meth:`next_frame`.

How it works, and what it costs
-------------------------------
The score is rendered by a block renderer (:class:`engine.rendering.stream.StreamRender`) that carries
every stage's state from block to block, so rendering block by block gives the same bits as
one offline render. The performance renders blocks of timeline frames ahead of the frame it
plays and keeps a snapshot of the renderer's state at the start of every block not yet
played. Every controller change is appended to a :class:`~engine.rendering.controllers.ControllerTimeline` at
the score time it takes effect (``frame / fps``), exactly as the live loop records it. A change
at time ``t`` drops the rendered frames from ``t`` on and makes the renderer go back to the
last snapshot at or before ``t`` and render again from there -- a few frames plus what was
rendered ahead, whatever the score's length or the time played. So:

* frame ``k`` is, bit for bit, frame ``k`` of an offline render of the score with the
  controller timeline as it stood when frame ``k`` was pulled, and -- the render being causal
  -- of the offline render of the final timeline (``gdance render --midi-file`` of the
  recording gives the same frames);
* a change costs re-rendering from the block it falls in (decoded grains are kept by latent,
  so only the events a change made new decode again). Setting a controller to the value it
  already has, or one nothing binds, costs nothing. :attr:`blocks`, :attr:`frames_rendered`
  and :attr:`frames_rerendered` count it.

Frames already pulled are never changed: re-rendering from a snapshot before the next frame
renders some pulled frames again, and the performance checks that they come out the same
(an ``AssertionError`` otherwise).

Two ways to run
---------------
*Stepped* (the default, what a Python loop gets): :meth:`next_frame` renders what it needs
when it needs it, on the caller's thread; :meth:`work` renders ahead in a caller's idle time.

*In the background* (:meth:`start` ... :meth:`stop`; :func:`engine.live.loop.run_live` does it for
a real-time run): a render thread keeps up to :attr:`live_ahead` frames ready ahead of the
next frame and :meth:`next_frame` only takes a ready frame, so the frame loop never waits for
a block -- a block holding a decoded 64-frame grain costs 10-40 ms on one core, one to two
frame periods. torch and numpy release the GIL while they compute, so the decoder runs on the
second core. While the loop computes a frame the renderer stays out of its way: from
:data:`QUIET_LEAD_S` before a frame is due until the loop's next :meth:`work` call it waits
between the stages of a block (:attr:`engine.rendering.stream.StreamRender.pause`), the interpreter's
switch interval is :data:`SWITCH_INTERVAL_S` while the thread runs (the loop gets the GIL soon
after it wakes), and :meth:`start` freezes the objects alive then (``gc.freeze``) so that no
full garbage collection stops both threads for tens of milliseconds during the run. After
a change, the renderer first renders the block from its snapshot up to the first frame the
change altered (small: due within :attr:`control_delay` frame periods), then a few more small
blocks, then blocks of :attr:`block` frames further ahead. The shared state -- ready frames,
changes not yet rendered, the frame counter -- is guarded by one condition variable; the
renderer's own state is touched by the render thread only. An exception in the render thread
is raised again by the next :meth:`next_frame` (and by :meth:`stop`), never a hang.
"""

from __future__ import annotations

import gc
import math
import os
import sys
import threading
import time as _time
from typing import TYPE_CHECKING

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion, Skeleton
from engine.rendering.controllers import ControllerTimeline
from engine.rendering.inputs import as_program, open_corpus_for
from engine.score import ScoreProgram

if TYPE_CHECKING:
    from corpus.store import Corpus
    from engine.score.signals import Midi

__all__ = ["Performance", "LIVE_CONTROL_DELAY", "live_performance"]

#: Timeline frames a performance renders at a time (corpus fps) when nothing presses.
BLOCK = 4
#: Output frames :meth:`Performance.work` renders ahead of the next frame (stepped mode):
#: little, because a change discards what was rendered ahead of it.
AHEAD = 4
#: Output frames the render thread keeps ready ahead of the next frame (background mode):
#: enough to ride out a few blocks that hold decodes (each one to two frame periods), few
#: enough that re-rendering them after every change stays cheap.
LIVE_AHEAD = 12
#: Background mode: while fewer than this many output frames are ready ahead of the next frame
#: the renderer renders blocks of :data:`URGENT_BLOCK` timeline frames, so the next frame is
#: ready as soon as possible (a block costs per event, and a small block holds fewer events).
URGENT = 4
URGENT_BLOCK = 1
#: Frames between a change's arrival and the frame it takes effect from, for ``gdance live``
#: (:func:`live_performance`): the render thread then has this many frame periods to
#: finish the block it is in and render the one the change alters (docs/live.md, "Timing").
LIVE_CONTROL_DELAY = 2
#: The interpreter's switch interval while the render thread runs (seconds; Python's default
#: is 0.005): how long the loop thread may wait for the GIL while the renderer runs Python code.
SWITCH_INTERVAL_S = 0.0001
#: Background mode in a live loop: the renderer pauses between the stages of a block from this
#: many seconds before a frame is due until the loop has computed it (:meth:`Performance._pause`).
QUIET_LEAD_S = 0.006
#: Decoded grains a performance keeps by latent, so that re-rendering after a change decodes
#: only the events the change made new.
DECODE_CACHE = 2048

Pose = tuple[np.ndarray, np.ndarray]  # (root_position (3,) float32, local rotations (J, 4) float32)
Binding = tuple[int, int]             # (channel 1..16, cc 0..127)


class Performance:
    """A score played frame by frame under program control (module docstring).

    Parameters
    ----------
    program : a checked :class:`~engine.score.ScoreProgram` (``engine.load_score`` /
        ``engine.score_from_text``), a ``.gds`` path, or score text (a ``str`` with a newline).
    corpus : an open :class:`corpus.Corpus`, a corpus file, ``"default"``, or ``None``: the score's.
    seed : overrides the score's seed.
    duration : overrides the score's duration (seconds); the performance ends after
        ``round(duration * fps)`` frames.
    block : timeline frames rendered at a time (default :data:`BLOCK`).
    control_delay : frames between the frame a controller change arrives at and the frame it
        takes effect from, in a live loop (``run_live`` applies a change that arrives before
        frame ``k`` at frame ``k + control_delay``): the time the renderer has to re-render
        what the change alters. 0 applies it at once (stepped: re-rendering within that frame).
    ahead : output frames :meth:`work` renders ahead of the next frame (stepped mode).
    live_ahead : output frames the render thread keeps ready (background mode, :meth:`start`).
    process : background mode renders in a child process instead of on a thread
        (:mod:`engine.live.render_process`; what ``gdance live`` does): the frame loop then shares
        neither a core nor the interpreter lock with the renderer. Needs a corpus file.

    Attributes
    ----------
    fps : frames per second (the score's ``fps``).
    duration : seconds.
    num_frames : frames in the whole performance.
    renders : how many times rendering started from a state: 1 + the controller changes that
        made the performance go back to a snapshot.
    blocks : blocks rendered; frames_rendered : timeline frames rendered (corpus fps), of which
        frames_rerendered were rendered again after a controller change.
    waits : frames :meth:`next_frame` had to wait for in background mode (not ready when asked).
    superseded : blocks the render process (``process=True``) gave up mid-way because a change
        arrived that reached them (:mod:`engine.live.render_process`).
    """

    def __init__(self, program: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None,
                 seed: int | None = None, duration: float | None = None, block: int | None = None,
                 control_delay: int = 0, ahead: int = AHEAD, live_ahead: int = LIVE_AHEAD,
                 process: bool = False):
        self.program: ScoreProgram = as_program(program, corpus)
        self.corpus: Corpus = open_corpus_for(self.program, corpus)
        self.seed: int = self.program.seed if seed is None else int(seed)
        self.fps: float = float(self.program.fps)
        self.duration: float = float(self.program.duration if duration is None else duration)
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise GdanceError(f"duration must be a positive number of seconds, got {self.duration:g}")
        self.num_frames: int = round(self.duration * self.fps)
        self.block: int = BLOCK if block is None else max(1, int(block))
        self.control_delay: int = max(0, int(control_delay))
        self.ahead: int = max(1, int(ahead))
        self.live_ahead: int = max(1, int(live_ahead))
        self.process: bool = bool(process)
        self._proc = None  # engine.live.render_process.RenderProcess while a render process runs
        self._block_cost = 0.0  # seconds, a running estimate of one block's render time
        self.renders: int = 0
        self.blocks: int = 0
        self.frames_rendered: int = 0
        self.frames_rerendered: int = 0
        self.waits: int = 0
        #: Background mode: timeline frames of a block rendered while fewer than URGENT are ready.
        self.urgent_block: int = URGENT_BLOCK
        self.superseded: int = 0  # render process: blocks given up mid-way for a change that reached them
        self._signals: dict[Binding, Midi] = {
            (b.channel, b.cc): b.signals[0] for b in self.program.midi_bindings() if b.signals}
        self._timeline = ControllerTimeline()       # every change, as set (the loop's thread)
        self._render_timeline = ControllerTimeline()  # what the renderer reads (the render thread)
        self._inbox: list[tuple[float, int, int, int]] = []  # changes the renderer has not read yet
        self._values: dict[Binding, int] = {}
        self._frame = 0
        # Public for the render process (engine.live.render_process), which steps a Performance
        # in the child and files the frames it receives in the parent's:
        self.stream = None                          # the StreamRender (engine.rendering.stream)
        self.ready: dict[int, list[Pose]] = {}     # rendered output frames not yet pulled
        self.snapshots: list[tuple[int, int, object]] = []  # (timeline frame, output frame, state) per block start
        self._rerender_until = 0                    # timeline frames below this are rendered again
        self.block_span = (0, 0)                   # the block in flight: timeline frames a .. b - 1
        self.pending: int | None = None            # first timeline frame a change invalidated
        self._names = [d.name for d in self.program.dancers]
        #: Versions of the score (live coding, :meth:`switch`): (timeline frame it takes over at,
        #: program), the first at frame 0; the renderer of each version once it was reached,
        #: and the version the renderer is at.
        self.versions: list[tuple[int, ScoreProgram]] = [(0, self.program)]
        self._version_streams: list = [None]
        self._version = 0
        self._roots: list[list[np.ndarray]] = [[] for _ in self._names]
        self._rots: list[list[np.ndarray]] = [[] for _ in self._names]
        # Background mode: the condition guards _inbox, pending, ready, _frame, _roots, _rots,
        # _error and _stop; the renderer's state (_stream, _snaps, _render_timeline) belongs to
        # whoever renders -- the render thread while it runs, else the caller.
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._error_raised = False
        self._stop = False
        self._switch_interval: float | None = None
        self._frozen = False
        self._quiet_from: float | None = None  # monotonic time from which the renderer pauses
        self._loop_gen = 0                     # work() calls: a pause lasts until the next one
        self.pauses = 0

    # --- state ------------------------------------------------------------------------------
    @property
    def frame(self) -> int:
        """Index of the next frame :meth:`next_frame` returns (0-based)."""
        return self._frame

    @property
    def time(self) -> float:
        """Score time of the next frame, seconds (``frame / fps``)."""
        return self._frame / self.fps

    @property
    def done(self) -> bool:
        """True once every frame of the performance has been pulled."""
        return self._frame >= self.num_frames

    @property
    def running(self) -> bool:
        """True while the render thread or process runs (:meth:`start`)."""
        return self._thread is not None or self._proc is not None

    @property
    def timeline(self) -> ControllerTimeline:
        """The controller changes applied so far (a copy): render it offline with
        ``engine.render(score, controllers=perf.timeline)`` or save it with
        :func:`engine.rendering.controllers.write_midi_file`."""
        with self._cond:
            return ControllerTimeline(list(self._timeline), duration=self.time)

    # --- the LiveSource protocol -------------------------------------------------------------
    def dancers(self) -> list[tuple[str, Skeleton]]:
        """``(name, skeleton)`` of every dancer, in score order."""
        return [(n, self.corpus.skeleton) for n in self._names]

    def bindings(self) -> set[Binding]:
        """The ``(channel, cc)`` pairs the score binds with ``midi cc N ch C -> lo..hi``."""
        return set(self._signals)

    def set_controller(self, channel: int, cc: int, value: int, time: float | None = None) -> None:
        """Controller ``(channel, cc)`` is ``value`` (0..127) from score time ``time`` on.

        ``time`` (seconds) defaults to the next frame's time; it cannot be before it (pulled
        frames cannot change) nor before the last change. Changes to unbound controllers are
        recorded and have no effect.
        """
        t = self.time if time is None else float(time)
        if t < self.time - 1e-9:
            raise GdanceError(f"cannot set a controller at {t:g} s: frames up to {self.time:g} s are already played")
        key, v = (int(channel), int(cc)), int(value)
        if not 0 <= v <= 127:
            raise GdanceError(f"controller value must be 0..127, got {value}")
        with self._cond:
            try:
                self._timeline.append(t, key[0], key[1], v)
            except ValueError as e:
                raise GdanceError(str(e)) from None
            self._inbox.append((t, key[0], key[1], v))
            first = None
            if self._values.get(key) != v and key in self._signals:
                first = self._invalidate(t)
                self._cond.notify_all()
            self._values[key] = v
            if self._proc is not None:  # the child renders it; this side only dropped frames
                self._inbox.clear()
                self.pending = None
                self._proc.change(t, key[0], key[1], v, first)

    def _invalidate(self, t: float) -> int | None:
        """Frames rendered for times at or after ``t`` no longer hold: drop them now, and go
        back to the last block snapshot before them when rendering next (so a change costs
        its frame nothing but this bookkeeping; the renderer does the rest). Holds the lock.
        Returns the first timeline frame the change reaches (None before the first render)."""
        if self.stream is None:
            return None
        first = self._first_timeline_frame(t)
        # Always marked pending, even if the renderer has not reached `first`: a block in
        # flight on the render thread may be rendering it from the timeline before the change.
        self.pending = first if self.pending is None else min(self.pending, first)
        # Output frames made only of timeline frames before `first` stay (the render is causal).
        for k in [k for k in self.ready if self.last_timeline_frame(k) >= first]:
            del self.ready[k]
        return first

    def _take_changes(self) -> int | None:
        """Renderer side, holding the lock: read the changes set since the last block into the
        renderer's timeline; returns the first timeline frame to render again (or None)."""
        for ev in self._inbox:
            self._render_timeline.append(*ev)
        self._inbox.clear()
        first, self.pending = self.pending, None
        return first

    def _go_back(self, first: int) -> None:
        """Restore the last snapshot at or before timeline frame ``first`` (if frames from
        there were rendered)."""
        st = self.stream
        if st.frame <= first:
            return  # nothing rendered there yet
        usable = [n for n, (f, _, _) in enumerate(self.snapshots) if f <= first]
        if not usable:  # cannot happen: the snapshot before the next frame's time is kept
            raise AssertionError(f"no block snapshot at or before timeline frame {first}")
        i = usable[-1]
        f, _, state = self.snapshots[i]
        del self.snapshots[i + 1:]
        self._rerender_until = max(self._rerender_until, st.frame)
        if len(self.versions) > 1:  # the snapshot belongs to the version that rendered its frame
            self._version = max(n for n, (g, _) in enumerate(self.versions) if g <= f)
            self.stream = st = self._version_streams[self._version]
        st.restore(state)  # a copy: the snapshot stays as it was
        self.renders += 1

    def switch(self, program: ScoreProgram | str | os.PathLike, time: float | None = None) -> int:
        """Play another version of the score from score time ``time`` on (live coding; default:
        the next frame's time plus :attr:`control_delay` frames): what
        :meth:`engine.rendering.stream.StreamRender.switch` does -- voices and dancers with
        unchanged names keep their state, a changed voice blends into its new version. The new
        version must keep the dancers (by name) and the frame rate. Returns the timeline frame it
        takes over at. Frames already played never change; the take (:attr:`versions` and the
        controller timeline) replays offline with :func:`engine.rendering.stream.render_versions`.
        Stepped mode only (not while :meth:`start` runs a render thread or process)."""
        new = as_program(program, self.corpus)
        if self._thread is not None or self._proc is not None:
            raise GdanceError("a new version of the score can only be switched to in stepped mode")
        if [d.name for d in new.dancers] != self._names:
            raise GdanceError(f"the new version has dancers {', '.join(d.name for d in new.dancers)}; a live "
                              f"performance keeps its dancers ({', '.join(self._names)})")
        if float(new.fps) != self.fps:
            raise GdanceError(f"the new version has fps {new.fps:g}; a performance keeps its frame rate ({self.fps:g})")
        if self.stream is None:
            self.prepare()
        if time is None:
            time = (self._frame + self.control_delay) / self.fps
        first = self._first_timeline_frame(max(float(time), self._frame / self.fps))
        if first <= self.versions[-1][0]:
            raise GdanceError("a version takes over after the one before it")
        self.versions.append((first, new))
        self._version_streams.append(None)
        self.program = new
        self._signals.update({(b.channel, b.cc): b.signals[0] for b in new.midi_bindings() if b.signals})
        self._invalidate(first / self.stream.fps)
        return first

    def _apply_versions(self) -> None:
        """At a version's frame, the renderer becomes that version's (rendering from there)."""
        while self._version + 1 < len(self.versions) and self.versions[self._version + 1][0] == self.stream.frame:
            self._version += 1
            self._version_streams[self._version - 1] = self.stream
            self.stream = self.stream.switch(self.versions[self._version][1])
            self._version_streams[self._version] = self.stream

    def _version_limit(self, size: int) -> int:
        """``size`` cut so that a block ends at the next version's frame."""
        if self._version + 1 < len(self.versions):
            return max(1, min(size, self.versions[self._version + 1][0] - self.stream.frame))
        return size

    def _first_timeline_frame(self, t: float) -> int:
        """The first timeline frame at or after score time ``t`` (a controller set at ``t``
        holds from there: :class:`~engine.rendering.controllers.ControllerTimeline`'s rule)."""
        fps = self.stream.fps
        first = max(0, math.floor(t * fps) - 1)
        while first / fps < t:
            first += 1
        return first

    def last_timeline_frame(self, k: int) -> int:
        """The last timeline frame output frame ``k`` is made of (resampling reads two)."""
        st = self.stream
        if not st.resampled:
            return k
        return min(int(np.floor(k * (st.fps / st.out_fps))) + 1, st.num_frames - 1)

    def _timeline_frames_until(self, k: int) -> int:
        """Timeline frames to render from the renderer's position so output frame ``k`` is done."""
        return max(1, self.last_timeline_frame(k) + 1 - self.stream.frame)

    def _make_stream(self) -> None:
        from engine.rendering.stream import StreamRender

        self.stream = StreamRender(self.program, self.corpus, self.seed, self.duration, self._render_timeline,
                                    decode_cache=DECODE_CACHE, small_decodes=True)
        self.renders = 1

    def _warm_up(self) -> None:
        """Load now what the first event of each voice would load in the middle of a live run:
        each scale's decoder and the decode batch size it needs
        (:meth:`corpus.model.NumpyDecoder.invariant_rows`), and the index of each matched scale."""
        from engine.rendering.decode import DECODE_MIN_ROWS
        from engine.score import program as P

        for qn in self.program.voice_order:
            v = self.program.voice(qn)
            if isinstance(v.resolve, P.MatchSpec):
                self.corpus.index(v.scale)
            else:
                self.corpus.decoder(v.scale).invariant_rows(DECODE_MIN_ROWS)

    def prepare(self) -> None:
        """Render now what the next frames need (a live loop calls this before its clock starts,
        so the first render is not a missed deadline)."""
        if self.stream is None:
            self._make_stream()
            self._warm_up()
        if self._thread is not None or self._proc is not None:
            return
        while self._frame not in self.ready and not self.done:
            self.render_block(self.block)

    def work(self, deadline: float, now=None) -> int:
        """Render blocks ahead of the next frame while there is time: until :attr:`ahead` frames
        are ready or the estimated cost of another block would pass ``deadline`` (a
        ``time.monotonic()`` value: the live loop passes the next frame's deadline). Returns the
        blocks rendered. A loop calls this in the time it would otherwise sleep. In background
        mode the render thread does this: returns 0 at once."""
        if self._proc is not None:
            self._proc.receive(0.0)  # file the frames that came in
            return 0
        if self._thread is not None:
            # The loop is idle until `deadline` (+ its margin): the renderer pauses from a
            # moment before the next frame is due until the loop calls this again (_pause).
            from engine.live.loop import WORK_MARGIN_S

            with self._cond:
                self._quiet_from = deadline + WORK_MARGIN_S - QUIET_LEAD_S
                self._loop_gen += 1
                self._cond.notify_all()
            self._raise_error()
            return 0
        now = now or _time.monotonic
        if self.stream is None:
            self.prepare()
        n = 0
        while (not self.stream.done or self.pending is not None) and len(self.ready) < self.ahead:
            # The next frame's block is needed anyway: render it now rather than in the frame.
            needed = self._frame not in self.ready and not self.done
            if not needed and now() + self._block_cost * 1.2 >= deadline:
                break
            self.render_block(self.block)
            n += 1
        return n

    def render_block(self, size: int | None = None) -> None:
        """Render one block (``size`` timeline frames, or up to the next needed frame in
        background mode) and file its frames. Runs on the rendering thread."""
        started = _time.perf_counter()
        with self._cond:
            first = self._take_changes()
        if first is not None:
            self._go_back(first)
        if len(self.versions) > 1:
            self._version_streams[self._version] = self.stream
            self._apply_versions()
        st = self.stream
        if st.done:
            raise AssertionError(f"frame {self._frame} is not rendered and the score is")
        if size is None:  # background: how much is ready decides the size
            with self._cond:
                k = max(st.out, self._frame)
                while k in self.ready:
                    k += 1
                urgent = k < self._frame + URGENT
            # Few frames ready: the loop will soon wait for frame k, so render up to it and no
            # further, in one block (a small block holds few events, so it is ready soonest).
            size = max(self.urgent_block, self._timeline_frames_until(k)) if urgent else self.block
        if len(self.versions) > 1:
            size = self._version_limit(size)
        a = st.frame
        self.snapshots.append((a, st.out, st.snapshot()))
        self.block_span = (a, a + size)  # timeline frames this block renders (engine.live.render_process)
        k0, frames = st.advance(size)
        n = st.frame - a
        self.blocks += 1
        self.frames_rendered += n
        self.frames_rerendered += max(0, min(st.frame, self._rerender_until) - a)
        per = [frames[name] for name in self._names]
        m = per[0][0].shape[0] if per else 0
        with self._cond:
            # A change set while this block rendered reads from `_pending` on: the block's frames
            # from there were rendered without it and are dropped (rendered again next block).
            stale = self.pending
            for i in range(m):
                k = k0 + i
                pose = [(p[0][i], p[1][i]) for p in per]
                if k < self._frame:  # pulled already: the render is causal, so it must be the same
                    for d, (root, rot) in enumerate(pose):
                        if not (np.array_equal(root, self._roots[d][k]) and np.array_equal(rot, self._rots[d][k])):
                            raise AssertionError(f"re-rendering changed frame {k}, which was already played")
                    continue
                if stale is not None and self.last_timeline_frame(k) >= stale:
                    continue
                kept = self.ready.get(k)
                if kept is not None:  # rendered before the change and kept: it must come out the same
                    for (root, rot), (r0, q0) in zip(pose, kept):
                        if not (np.array_equal(root, r0) and np.array_equal(rot, q0)):
                            raise AssertionError(f"re-rendering changed frame {k}, which a change at a later time kept")
                self.ready[k] = pose
            # A change comes at the next frame's time or later: the snapshots before the last
            # one at or before that time are never needed again.
            limit = self._first_timeline_frame(self._frame / self.fps)
            self._cond.notify_all()
        keep = 0
        for n_, (f, _, _) in enumerate(self.snapshots):
            if f <= limit:
                keep = n_
        del self.snapshots[:keep]
        cost = _time.perf_counter() - started
        self._block_cost = cost if self._block_cost == 0 else 0.8 * self._block_cost + 0.2 * cost

    # --- background mode ---------------------------------------------------------------------
    def start(self, wait: bool = True) -> None:
        """Render on a background thread from now on (module docstring); with ``wait``, return
        once :attr:`live_ahead` frames (or all there are) are ready. Idempotent. With
        :attr:`process`, the render runs in a child process (:mod:`engine.live.render_process`)."""
        if self._thread is not None or self._proc is not None:
            return
        if self.process:
            from engine.live.render_process import RenderProcess

            if self.stream is None:
                self._make_stream()  # maps times to frames here; the child renders
            proc = RenderProcess(self)
            proc.start(wait)
            self._proc = proc
            gc.collect()  # as below: no full collection of the loop's heap during the run
            gc.freeze()
            self._frozen = True
            return
        self.prepare()
        self._stop = False
        self._error = None
        self._error_raised = False
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
        self._quiet_from = None
        self.stream.pause = self._pause
        self._thread = threading.Thread(target=self._run, name="gdance-render", daemon=True)
        self._thread.start()
        if wait:
            with self._cond:
                while (self._error is None and not self.stream.done
                       and self.stream.out - self._frame < self.live_ahead):
                    self._cond.wait(0.1)
            self._raise_error()
        # A full garbage collection stops every thread while it scans the heap -- 30-70 ms with
        # torch, the corpus and the decode cache loaded, three frame periods. Everything alive
        # now lives as long as the performance: freeze it, so that the collections during the
        # run only scan what was allocated since (well under a millisecond).
        gc.collect()
        gc.freeze()
        self._frozen = True

    def stop(self) -> None:
        """Stop the render thread (after the block it is in) and go back to stepped mode;
        raises the render thread's error, if it had one. Idempotent."""
        if self._proc is not None:
            self._stop_process()
            return
        thread = self._thread
        if thread is None:
            return
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        thread.join()
        self._thread = None
        self.stream.pause = None
        self._quiet_from = None
        if self._frozen:
            gc.unfreeze()
            self._frozen = False
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None
        self._raise_error()

    def _stop_process(self) -> None:
        """Stop the render process; stepped rendering then starts over from frame 0 (with
        every change so far), checking each frame already played on the way."""
        proc, self._proc = self._proc, None
        proc.stop()
        if self._frozen:
            gc.unfreeze()
            self._frozen = False
        self.stream = None
        self.snapshots = []
        self.ready = {}
        self._render_timeline = ControllerTimeline(list(self._timeline))
        self._inbox = []
        self.pending = None
        self._rerender_until = 0
        if proc.error is not None and not proc.error_raised:
            proc.error_raised = True
            raise proc.error

    def _pause(self) -> None:
        """Render thread, between the stages of a block: from :data:`QUIET_LEAD_S` before a
        frame is due until the loop has computed it (its next :meth:`work` call), wait -- so
        the loop thread has the GIL and a core to itself while it computes the frame. Only when
        a live loop calls :meth:`work`; never while the loop waits for a frame."""
        q = self._quiet_from
        if q is None or _time.monotonic() < q:
            return
        with self._cond:
            gen = self._loop_gen
            if self._quiet_from is None or self._stop:
                return
            self.pauses += 1
            self._cond.wait_for(lambda: self._loop_gen != gen or self._quiet_from is None or self._stop,
                                timeout=2.0 / self.fps)

    def _wanted(self) -> bool:
        """Holding the lock: is there rendering to do?"""
        if self.pending is not None:
            return True
        st = self.stream
        return not st.done and st.out - self._frame < self.live_ahead

    def _run(self) -> None:
        try:
            # A thread inherits its creator's scheduling: under `gdance live --rt` the loop is
            # SCHED_FIFO, and a real-time thread that renders without pause would take a core
            # from everything else. The renderer runs at normal priority.
            if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            while True:
                with self._cond:
                    while not self._stop and not self._wanted():
                        self._cond.wait()
                    if self._stop:
                        return
                if self.stream.done and self.finished_after_changes():
                    continue
                self.render_block(None)
        except BaseException as e:  # noqa: BLE001 -- handed to the loop thread
            with self._cond:
                self._error = e
                self._cond.notify_all()

    def finished_after_changes(self) -> bool:
        """The render is finished: take the changes (one reaches back into it: go back there);
        is it still finished? Background mode's renderer, between blocks."""
        with self._cond:
            first = self._take_changes()
        if first is not None:
            self._go_back(first)
        return self.stream.done

    def _raise_error(self) -> None:
        """Raise the render thread's error in the caller's thread (once: later calls do not)."""
        e = self._error
        if e is None or self._error_raised:
            return
        self._error_raised = True
        if isinstance(e, GdanceError):
            raise e
        raise RuntimeError(f"the render thread failed: {type(e).__name__}: {e}") from e

    def next_frame(self) -> list[Pose]:
        """The next frame: per dancer ``(root_position (3,) float32, local rotations (J, 4) float32)``.

        Root positions in the corpus's file units (Y up), rotations unit quaternions (w, x, y, z).
        Raises :class:`GdanceError` after the last frame. In background mode it waits for the
        render thread when the frame is not ready yet (counted in :attr:`waits`).
        """
        if self.done:
            raise GdanceError(f"the performance is over ({self.num_frames} frames, {self.duration:g} s)")
        if self._proc is not None:
            return self._next_from_process()
        if self._thread is None:
            self.prepare()
        with self._cond:
            k = self._frame
            if k not in self.ready and self._thread is not None:
                self.waits += 1
                self._quiet_from = None  # the renderer must not pause for this frame: it waits for it
                self._cond.notify_all()
                while k not in self.ready:
                    if self._error is not None or not self._thread.is_alive():
                        break
                    self._cond.wait(0.5)
            if k not in self.ready:
                if self._error is not None:
                    self._error_raised = False  # raised here, whatever was raised before
                self._raise_error()
                raise RuntimeError(f"the render thread stopped before frame {k} was rendered")
            poses = self._play(k)
            if self._thread is not None:
                self._cond.notify_all()
        return poses

    def _play(self, k: int) -> list[Pose]:
        """Take ready frame ``k`` (the next one) and add it to the take (copies)."""
        poses: list[Pose] = []
        for i, (root, rot) in enumerate(self.ready.pop(k)):
            pose = (root.copy(), rot.copy())
            self._roots[i].append(pose[0])
            self._rots[i].append(pose[1])
            poses.append(pose)
        self._frame += 1
        return poses

    def _next_from_process(self) -> list[Pose]:
        k = self._frame
        self._proc.receive(0.0)
        if k not in self.ready:
            self.waits += 1
            self._proc.wait_for(k)
        poses = self._play(k)
        self._proc.pulled(self._frame)
        return poses

    def motions(self) -> list[Motion]:
        """Every frame pulled so far, one :class:`Motion` per dancer (score order) at ``fps``."""
        j = self.corpus.skeleton.num_joints
        with self._cond:
            return [Motion(self.corpus.skeleton, self.fps, np.array(r, np.float32).reshape(-1, 3),
                           np.array(q, np.float32).reshape(-1, j, 4), name=n)
                    for n, r, q in zip(self._names, self._roots, self._rots)]

    def bound_parameters(self) -> dict[str, float]:
        """Value of every bound parameter now, in the binding's units, by ``"ch C cc N"``.

        Where several bindings share a controller, the first one (in score order) is shown.
        """
        t = np.array([self.time])
        values = dict(self._values)
        return {f"ch {ch} cc {cc}": float(sig.evaluate(t, None, values)[0])
                for (ch, cc), sig in self._signals.items()}

    # --- convenience -------------------------------------------------------------------------
    def set(self, binding: Binding, value: float, time: float | None = None) -> int:
        """Set a bound parameter to ``value`` in its own units (e.g. grains per second).

        The controller gets the 0..127 value whose mapped value is nearest ``value`` (MIDI's
        resolution: what a knob could send), so a recording replays it exactly. ``binding``:
        ``(channel, cc)``. Returns the controller value used.
        """
        key = (int(binding[0]), int(binding[1]))
        sig = self._signals.get(key)
        if sig is None:
            bound = ", ".join(f"(ch {c}, cc {n})" for c, n in sorted(self._signals)) or "none"
            raise GdanceError(f"the score binds no parameter to (ch {key[0]}, cc {key[1]}); bound: {bound}")
        levels = np.arange(128)
        mapped = np.array([sig.evaluate(np.zeros(1), None, {key: int(v)})[0] for v in levels])
        v = int(levels[np.argmin(np.abs(mapped - float(value)))])
        self.set_controller(key[0], key[1], v, time)
        return v

    def frames(self, n: int | None = None):
        """Yield the next ``n`` frames (default: to the end) as :meth:`next_frame` gives them."""
        end = self.num_frames if n is None else min(self.num_frames, self._frame + int(n))
        while self._frame < end:
            yield self.next_frame()

    def __enter__(self) -> "Performance":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def __repr__(self) -> str:
        return (f"Performance({self.program.path or '<text>'}, frame {self._frame}/{self.num_frames} at "
                f"{self.fps:g} fps, {len(self._timeline)} controller changes, {self.renders} renders)")


def live_performance(score: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None,
                     seed: int | None = None) -> Performance:
    """The source ``gdance live`` plays: an :class:`Performance` of ``score``.

    Frames equal an offline render of the controller changes so far (the render is causal).
    In a real-time run it renders block by block in a child process of its own
    (:mod:`engine.live.render_process`), a few frames ahead of the frame the loop plays, and a
    controller change takes effect
    :data:`LIVE_CONTROL_DELAY` frames after it arrives (2 frames, 40 ms at
    50 fps), which leaves the renderer time to re-render the frames the change reaches.
    """
    # In real time (Performance.start) it renders in a child process: engine.live.render_process.
    return Performance(score, corpus, seed, control_delay=LIVE_CONTROL_DELAY, process=True)
