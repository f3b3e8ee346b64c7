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
Every controller change is appended to a :class:`~engine.midi.ControllerTimeline` at the score
time of the next frame (``frame / fps``), exactly as the live loop records it. When the
timeline has changed since the last render, the *whole score* is rendered again offline with
that timeline (:func:`engine.render.render_program`) and frames are read from that render at
the current frame index. So:

* frame ``k`` is, bit for bit, frame ``k`` of an offline render of the score with the
  controller timeline as it stood at frame ``k`` (``gdance render --midi-file`` of the
  recording gives the same frames wherever the score is causal; see below);
* a frame costs nothing while no controller changes; each change costs one full render of the
  score (about 0.1 s for a few seconds of one voice, some seconds for a long score), so drive
  parameters at a control rate (e.g. every 5-10 frames), not every frame. Setting a
  controller to the value it already has costs nothing.

Rendering the whole score, not just the next chunk, keeps this exact: random signals draw
numbers per frame of the timeline, so a shorter render would draw different numbers later.

Causality: onsets, parameters read at onsets, matches and mixing only look back, so for most
scores a later change does not alter earlier frames, and the take equals the offline render of
the final timeline. ``jitter`` (an onset may move up to half an interval earlier) and voices
that follow or interpolate other voices (read between those voices' events) can let a change
reach a few frames back; frames already pulled are never changed, so such a take differs from
the offline render of the final timeline there.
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

    Attributes
    ----------
    fps : frames per second (the score's ``fps``).
    duration : seconds.
    num_frames : frames in the whole performance.
    renders : how many offline renders were made so far (the cost).
    """

    def __init__(self, program: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None,
                 seed: int | None = None, duration: float | None = None):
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
        self.renders: int = 0
        self._signals: dict[Binding, Midi] = {
            (b.channel, b.cc): b.signals[0] for b in self.program.midi_bindings() if b.signals}
        self._timeline = ControllerTimeline()
        self._values: dict[Binding, int] = {}
        self._frame = 0
        self._current: dict[str, Motion] | None = None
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
            self._current = None  # the render no longer holds; the next frame renders again
        self._values[key] = v

    def prepare(self) -> None:
        """Render now what the next frames need (a live loop calls this before its clock starts,
        so the first render is not a missed deadline)."""
        if self._current is None:
            self._current = self._render()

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
        for i, name in enumerate(self._names):
            m = self._current[name]
            pose = (m.root_positions[k].copy(), m.rotations[k].copy())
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

    def _render(self) -> dict[str, Motion]:
        from engine.render import render_program

        controllers = self._timeline if len(self._timeline) else None
        result = render_program(self.program, self.corpus, seed=self.seed, duration=self.duration,
                                controllers=controllers)
        self.renders += 1
        return result.dancers

    def __repr__(self) -> str:
        return (f"Performance({self.program.path or '<text>'}, frame {self._frame}/{self.num_frames} at "
                f"{self.fps:g} fps, {len(self._timeline)} controller changes, {self.renders} renders)")

