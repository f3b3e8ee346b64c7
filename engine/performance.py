"""Step a score's live performance frame by frame from Python: set a bound parameter, pull a frame.

::

    perf = Performance(engine.load_score("scores/midi.gds"), seed=3)
    for k in range(250):
        if k % 10 == 0:
            perf.set((1, 1), 20 + 15 * math.sin(k / 50))   # density knob, in grains per second
        poses = perf.next_frame()                           # one (root (3,), rotations (J, 4)) per dancer
    take = perf.motions()                                   # every frame so far, one Motion per dancer

A :class:`Performance` is a :class:`engine.live.LiveSource`, so :func:`engine.live.run_live`
plays it in real time too (MIDI in, OSC out); without MIDI it is driven by :meth:`set` /
:meth:`set_controller` and :meth:`next_frame`.

How it works, and what it costs
-------------------------------
The score is rendered by a block renderer (:class:`engine.stream.StreamRender`) that carries
every stage's state from block to block, so rendering block by block gives the same bits as
one offline render. The performance renders :attr:`Performance.block` timeline frames at a
time, just ahead of the frame it plays, and keeps a snapshot of the renderer's state at the
start of every block not yet played. Every controller change is appended to a
:class:`~engine.midi.ControllerTimeline` at the score time of the next frame (``frame / fps``),
exactly as the live loop records it. A change at time ``t`` makes the performance go back to
the last snapshot at or before ``t`` and render again from there -- at most one block plus
the frames rendered ahead, whatever the score's length or the time played. So:

* frame ``k`` is, bit for bit, frame ``k`` of an offline render of the score with the
  controller timeline as it stood when frame ``k`` was pulled, and -- the render being causal
  -- of the offline render of the final timeline (``gdance render --midi-file`` of the
  recording gives the same frames);
* a frame costs one block's render every :attr:`block` frames (a block of a few frames costs
  about as much as one frame: most of the work is per event); a change costs re-rendering at
  most one block (plus grains decoded again: decoded grains are kept by latent, so only new
  events decode). Setting a controller to the value it already has, or one nothing binds,
  costs nothing. :attr:`blocks`, :attr:`frames_rendered` and :attr:`frames_rerendered` count it.

Frames already pulled are never changed: re-rendering from a snapshot before the next frame
renders some pulled frames again, and the performance checks that they come out the same.

"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion, Skeleton
from engine.midi import ControllerTimeline
from engine.score import ScoreProgram

if TYPE_CHECKING:
    from corpus.store import Corpus
    from engine.signals import Midi

__all__ = ["Performance"]

#: Timeline frames a performance renders at a time (corpus fps): a change re-renders at most
#: this many frames (plus what was rendered ahead of the next frame).
BLOCK = 4
#: Output frames :meth:`Performance.work` renders ahead of the next frame: little, because a
#: change discards what was rendered ahead of it (the next frame's block is always rendered).
AHEAD = 4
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
        frame ``k`` at frame ``k + control_delay``). 1 (what ``gdance live`` uses) leaves one
        frame period for re-rendering after a change in the loop's idle time (:meth:`work`);
        0 applies it at once, re-rendering within that frame.
    ahead : output frames :meth:`work` renders ahead of the next frame.

    Attributes
    ----------
    fps : frames per second (the score's ``fps``).
    duration : seconds.
    num_frames : frames in the whole performance.
    renders : how many times rendering started from a state: 1 + the controller changes that
        made the performance go back to a snapshot.
    blocks : blocks rendered; frames_rendered : timeline frames rendered (corpus fps), of which
        frames_rerendered were rendered again after a controller change.
    """

    def __init__(self, program: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None,
                 seed: int | None = None, duration: float | None = None, block: int | None = None,
                 control_delay: int = 0, ahead: int = AHEAD):
        import engine
        from engine.api import open_corpus_for

        self.program: ScoreProgram = engine._program(program, corpus)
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
        self._block_cost = 0.0  # seconds, a running estimate of one block's render time
        self.renders: int = 0
        self.blocks: int = 0
        self.frames_rendered: int = 0
        self.frames_rerendered: int = 0
        self._signals: dict[Binding, Midi] = {
            (b.channel, b.cc): b.signals[0] for b in self.program.midi_bindings() if b.signals}
        self._timeline = ControllerTimeline()
        self._values: dict[Binding, int] = {}
        self._frame = 0
        self._stream = None
        self._ready: dict[int, list[Pose]] = {}     # rendered output frames not yet pulled
        self._snaps: list[tuple[int, int, object]] = []  # (timeline frame, output frame, state) per block start
        self._rerender_until = 0                    # timeline frames below this are rendered again
        self._pending: int | None = None            # first timeline frame a change invalidated
        self._names = [d.name for d in self.program.dancers]
        self._roots: list[list[np.ndarray]] = [[] for _ in self._names]
        self._rots: list[list[np.ndarray]] = [[] for _ in self._names]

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
    def timeline(self) -> ControllerTimeline:
        """The controller changes applied so far (a copy): render it offline with
        ``engine.render(score, controllers=perf.timeline)`` or save it with
        :func:`engine.midi.write_midi_file`."""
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
        try:
            self._timeline.append(t, key[0], key[1], v)
        except ValueError as e:
            raise GdanceError(str(e)) from None
        if self._values.get(key) != v and key in self._signals:
            self._invalidate(t)
        self._values[key] = v

    def _invalidate(self, t: float) -> None:
        """Frames rendered for times at or after ``t`` no longer hold: drop them now, and go
        back to the last block snapshot before them when rendering next (so a change costs
        its frame nothing but this bookkeeping; :meth:`work` does the rest between frames)."""
        if self._stream is None:
            return
        first = self._first_timeline_frame(t)
        if self._stream.frame <= first:
            return  # nothing rendered there yet
        self._pending = first if self._pending is None else min(self._pending, first)
        # Output frames made only of timeline frames before `first` stay (the render is causal).
        for k in [k for k in self._ready if self._last_timeline_frame(k) >= first]:
            del self._ready[k]

    def _go_back(self) -> None:
        """Apply a pending :meth:`_invalidate`: restore the last snapshot at or before it."""
        first, self._pending = self._pending, None
        st = self._stream
        usable = [n for n, (f, _, _) in enumerate(self._snaps) if f <= first]
        if not usable:  # cannot happen: the snapshot before the next frame's time is kept
            raise AssertionError(f"no block snapshot at or before timeline frame {first}")
        i = usable[-1]
        _, _, state = self._snaps[i]
        del self._snaps[i + 1:]
        self._rerender_until = max(self._rerender_until, st.frame)
        st.restore(state)  # a copy: the snapshot stays as it was
        self.renders += 1

    def _first_timeline_frame(self, t: float) -> int:
        """The first timeline frame at or after score time ``t`` (a controller set at ``t``
        holds from there: :class:`~engine.midi.ControllerTimeline`'s rule)."""
        fps = self._stream.fps
        first = max(0, math.floor(t * fps) - 1)
        while first / fps < t:
            first += 1
        return first

    def _last_timeline_frame(self, k: int) -> int:
        """The last timeline frame output frame ``k`` is made of (resampling reads two)."""
        st = self._stream
        if not st.resampled:
            return k
        return min(int(np.floor(k * (st.fps / st.out_fps))) + 1, st.num_frames - 1)

    def prepare(self) -> None:
        """Render now what the next frames need (a live loop calls this before its clock starts,
        so the first render is not a missed deadline)."""
        if self._stream is None:
            from engine.stream import StreamRender

            controllers = self._timeline
            self._stream = StreamRender(self.program, self.corpus, self.seed, self.duration, controllers,
                                        decode_cache=DECODE_CACHE)
            self.renders = 1
        while self._frame not in self._ready and not self.done:
            self._render_block()

    def work(self, deadline: float, now=None) -> int:
        """Render blocks ahead of the next frame while there is time: until :attr:`ahead` frames
        are ready or the estimated cost of another block would pass ``deadline`` (a
        ``time.monotonic()`` value: the live loop passes the next frame's deadline). Returns the
        blocks rendered. A live loop calls this in the time it would otherwise sleep."""
        import time as _t

        now = now or _t.monotonic
        if self._stream is None:
            self.prepare()
        n = 0
        while (not self._stream.done or self._pending is not None) and len(self._ready) < self.ahead:
            # The next frame's block is needed anyway: render it now rather than in the frame.
            needed = self._frame not in self._ready and not self.done
            if not needed and now() + self._block_cost * 1.2 >= deadline:
                break
            self._render_block()
            n += 1
        return n

    def _render_block(self) -> None:
        import time as _t

        started = _t.perf_counter()
        if self._pending is not None:
            self._go_back()
        st = self._stream
        if st.done:
            raise AssertionError(f"frame {self._frame} is not rendered and the score is")
        a = st.frame
        self._snaps.append((a, st.out, st.snapshot()))
        k0, frames = st.advance(self.block)
        n = st.frame - a
        self.blocks += 1
        self.frames_rendered += n
        self.frames_rerendered += max(0, min(st.frame, self._rerender_until) - a)
        per = [frames[name] for name in self._names]
        m = per[0][0].shape[0] if per else 0
        for i in range(m):
            k = k0 + i
            pose = [(p[0][i], p[1][i]) for p in per]
            if k < self._frame:  # pulled already: the render is causal, so it must be the same
                for d, (root, rot) in enumerate(pose):
                    if not (np.array_equal(root, self._roots[d][k]) and np.array_equal(rot, self._rots[d][k])):
                        raise AssertionError(f"re-rendering changed frame {k}, which was already played")
                continue
            kept = self._ready.get(k)
            if kept is not None:  # rendered before the change and kept: it must come out the same
                for (root, rot), (r0, q0) in zip(pose, kept):
                    if not (np.array_equal(root, r0) and np.array_equal(rot, q0)):
                        raise AssertionError(f"re-rendering changed frame {k}, which a change at a later time kept")
            self._ready[k] = pose
        # A change comes at the next frame's time or later: the snapshots before the last one
        # at or before that time are never needed again.
        limit = self._first_timeline_frame(self._frame / self.fps)
        keep = 0
        for n_, (f, _, _) in enumerate(self._snaps):
            if f <= limit:
                keep = n_
        del self._snaps[:keep]
        cost = _t.perf_counter() - started
        self._block_cost = cost if self._block_cost == 0 else 0.8 * self._block_cost + 0.2 * cost

    def next_frame(self) -> list[Pose]:
        """The next frame: per dancer ``(root_position (3,) float32, local rotations (J, 4) float32)``.

        Root positions in the corpus's file units (Y up), rotations unit quaternions (w, x, y, z).
        Raises :class:`GdanceError` after the last frame.
        """
        if self.done:
            raise GdanceError(f"the performance is over ({self.num_frames} frames, {self.duration:g} s)")
        self.prepare()
        k = self._frame
        poses: list[Pose] = []
        for i, (root, rot) in enumerate(self._ready.pop(k)):
            pose = (root.copy(), rot.copy())
            self._roots[i].append(pose[0])
            self._rots[i].append(pose[1])
            poses.append(pose)
        self._frame += 1
        return poses

    def motions(self) -> list[Motion]:
        """Every frame pulled so far, one :class:`Motion` per dancer (score order) at ``fps``."""
        j = self.corpus.skeleton.num_joints
        return [Motion(self.corpus.skeleton, self.fps, np.array(r, np.float32).reshape(-1, 3),
                       np.array(q, np.float32).reshape(-1, j, 4), name=n)
                for n, r, q in zip(self._names, self._roots, self._rots)]

    def bound_parameters(self) -> dict[str, float]:
        """Value of every bound parameter now, in the binding's units, by ``"ch C cc N"``.

        Where several bindings share a controller, the first one (in score order) is shown.
        """
        t = np.array([self.time])
        return {f"ch {ch} cc {cc}": float(sig.evaluate(t, None, self._values)[0])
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

    def __repr__(self) -> str:
        return (f"Performance({self.program.path or '<text>'}, frame {self._frame}/{self.num_frames} at "
                f"{self.fps:g} fps, {len(self._timeline)} controller changes, {self.renders} renders)")

