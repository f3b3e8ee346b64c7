"""The block renderer: a score rendered in consecutive blocks of frames, every stage's state carried.

:class:`StreamRender` advances the timeline block by block (:meth:`StreamRender.advance`).
Rendering a score in one block, or in any partition into blocks -- one frame at a time, seven
at a time, random sizes, with controller changes arriving between blocks -- gives bit-identical
frames. :func:`engine.rendering.offline.render_program` renders in one block; a live
:class:`engine.live.performance.Performance` renders a few frames ahead of the frame it plays and,
when a controller changes, goes back to the last block state (:meth:`StreamRender.snapshot`)
at or before the change and renders again from there.

What is carried from block to block, stage by stage (``_VoiceState``, ``_DancerState``):

* scheduling: each voice's phase accumulator and the number of its next event
  (:class:`engine.rendering.scheduler.SchedulerState`), and the onsets that jitter delayed past the
  block's end (they are emitted in the block they land in);
* random numbers: one ``numpy.random.Generator`` per voice and purpose
  (:class:`engine.rendering.events.VoiceRandom`), created once and carried; numpy's PCG64 draws in
  pieces equal one long draw for every distribution the signals use (``random``,
  ``uniform``, ``standard_normal``, ``integers``; tested);
* signals: one ``state`` dict per voice and purpose (:mod:`engine.score.signals`: per-event step
  counts, per-span draws, drunk-walk positions, the generator of each random node);
* latent sources: distance travelled along each followed take, each random walk's position,
  velocity and acceleration (:func:`engine.rendering.navigate.random_walk_chunk`), and each voice's
  latest event (what a voice that follows or interpolates it reads);
* match: the voice's previous grain and its frame (join cost) and its recent events' frames
  and choices (taboo), trimmed to the longest taboo the score allows
  (:func:`engine.rendering.resolve.match_events`);
* mixing: each dancer's grains still sounding, the hemisphere chain's last event and sign,
  the last frame's sign flips (:class:`engine.rendering.mix.MixStream`);
* the stage: each dancer's heading and travel sums and its tether's filter state
  (:class:`engine.rendering.stage.StagePath`), the generators and states of its spot, facing and
  tether signals (evaluated at every frame), and for personal space each pair of dancers'
  direction angles and their smoothing filter's state (:class:`engine.rendering.stage.PersonalSpace`);
* resampling to the score's frame rate: the timeline frames the next output frame still needs.

What keeps a block's arithmetic independent of the block's size: cumulative sums continue
from their carried totals (``np.cumsum`` adds sequentially); per-event values are elementwise
or row-wise; index search re-ranks every candidate with exact float64 distances computed per
row and sorts by (distance, id), so an event's neighbours do not depend on which other events
share its batch (BLAS or SIMD candidate search only proposes candidates, with a margin);
decoding always runs at least :data:`engine.rendering.decode.DECODE_MIN_ROWS` rows, where the decoder's
rows are bit-identical whatever their position and the other rows (measured; tested); the
mixer sums each frame's contributions in one canonical order.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from corpus.errors import GdanceError
from corpus.latent_units import latent_units
from corpus.quat import slerp
from corpus.store import Corpus
from engine.rendering.decode import DECODE_MIN_ROWS, decode_latents, slice_grains
from engine.rendering.events import (
    RenderStats,
    VoiceEvents,
    VoiceRandom,
    event_windows,
    keep_events,
    match_request,
)
from engine.rendering.flock import Flock, StageFlock
from engine.rendering.latent import (
    LatentContext,
    VoiceTrajectory,
    evaluate_source,
    signal_values,
)
from engine.rendering.mix import BasePose, GrainBatch, MixStream
from engine.rendering.resolve import chosen_shifts, match_events, match_fetch, search_candidates
from engine.rendering.scheduler import (
    SchedulerState,
    jitter_delays,
    onsets_at_times,
    onsets_in_block,
)
from engine.rendering.stage import (
    BODY_RADIUS,
    DEFAULT_TETHER,
    PersonalSpace,
    StagePath,
    tether_time,
)
from engine.score import program as P
from engine.score import signals as S
from engine.score.signals import assign_generators

__all__ = ["BlockFrames", "StreamRender", "render_versions"]


#: Frames per dancer of one block: ``{dancer: (root_positions (n, 3), rotations (n, J, 4))}`` float32.
BlockFrames = dict


@dataclass
class _VoiceState:
    gens: dict = field(default_factory=dict)       # purpose -> Generator
    signals: dict = field(default_factory=dict)    # purpose -> signal state dict
    sched: SchedulerState = field(default_factory=SchedulerState)
    pending: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # delayed onsets' frames
    carry: dict = field(default_factory=dict)      # latent source carries by path
    last: tuple | None = None                      # (time, z (D,)) latest event
    match: dict = field(default_factory=dict)
    history: tuple | None = None                   # (times, z) recent events, for delayed reads (canon)


@dataclass
class _FlockState:
    flock: Flock                                   # a group's flock in one scale's latent space
    gens: dict = field(default_factory=dict)       # setting -> Generator (random settings)
    signals: dict = field(default_factory=dict)    # setting -> signal state dict


@dataclass
class _DancerState:
    mixer: MixStream | None = None
    root: StagePath | None = None
    base: BasePose | None = None
    gens: dict = field(default_factory=dict)     # stage signal purpose -> Generator
    signals: dict = field(default_factory=dict)  # stage signal purpose -> signal state dict
    tail: tuple | None = None   # resampling: (first frame index, positions (n, 3), rotations (n, J, 4))


@dataclass
class _State:
    frame: int = 0           # next timeline frame to render
    out: int = 0             # next output frame
    voices: dict = field(default_factory=dict)
    dancers: dict = field(default_factory=dict)
    space: PersonalSpace | None = None
    stats: RenderStats = field(default_factory=RenderStats)
    flocks: dict = field(default_factory=dict)  # (group, scale) -> _FlockState
    stage_flocks: dict = field(default_factory=dict)  # group -> StageFlock (stage cohesion / alignment)



#: Seeds the bit generators a restore creates before it sets their state (any seed does:
#: the state is overwritten). A ready ``SeedSequence`` keeps numpy from reading OS entropy
#: for each one, which made creating a generator cost ~70 us; snapshots hold ~35 of them.
_RESTORE_SEED = np.random.SeedSequence(0)


class _FrozenGenerator:
    """A snapshot's stand-in for a ``numpy.random.Generator``: its bit generator's type and
    state (reading the state costs ~3 us, creating a generator ~25 us; a snapshot that is
    never restored -- most are not -- creates none)."""

    __slots__ = ("kind", "state")

    def __init__(self, gen: np.random.Generator):
        self.kind = type(gen.bit_generator)
        self.state = gen.bit_generator.state

    def thaw(self) -> np.random.Generator:
        bg = self.kind(_RESTORE_SEED)
        bg.state = self.state
        return np.random.Generator(bg)


def _copy_state(obj, memo: dict):
    """A copy of the render state for a snapshot: containers and objects are copied, random
    generators become :class:`_FrozenGenerator` (and those become generators again when a
    snapshot is restored), and numpy arrays are shared -- the renderer never writes into a
    carried array (it replaces them), so sharing them is safe and keeps a snapshot cheap
    (about a millisecond for the duet, where ``copy.deepcopy`` took tens)."""
    if obj is None or isinstance(obj, (int, float, str, bool, bytes, np.ndarray, np.generic, BasePose)):
        return obj
    key = id(obj)
    if key in memo:
        return memo[key]
    if isinstance(obj, dict):
        out = memo[key] = {}
        for k, v in obj.items():
            out[k] = _copy_state(v, memo)
        return out
    if isinstance(obj, list):
        out = memo[key] = []
        out.extend(_copy_state(v, memo) for v in obj)
        return out
    if isinstance(obj, tuple):
        out = memo[key] = tuple(_copy_state(v, memo) for v in obj)
        return out
    if isinstance(obj, np.random.Generator):
        out = memo[key] = _FrozenGenerator(obj)
        return out
    if isinstance(obj, _FrozenGenerator):
        out = memo[key] = obj.thaw()
        return out
    out = object.__new__(type(obj))
    memo[key] = out
    out.__dict__.update({k: _copy_state(v, memo) for k, v in obj.__dict__.items()})
    return out


#: Seconds over which a voice changed by a new version of the score blends from its old version
#: into its new one (:meth:`StreamRender.switch`).
SWITCH_FADE_S = 0.5


def _source_shapes(src, path: str = "source") -> dict[str, str]:
    """``{path: node type}`` of a source tree, by the paths its carried state is filed under
    (:mod:`engine.rendering.latent`)."""
    out = {path: type(src).__name__}
    kids = {P.WalkSource: (("origin", "origin"),), P.OffsetSource: (("source", "source"),),
            P.InterpolateSource: (("a", "a"), ("b", "b")),
            getattr(P, "FlockSource", None): (("source", "source"),)}.get(type(src), ())
    for attr, sub in kids:
        out.update(_source_shapes(getattr(src, attr), f"{path}.{sub}"))
    return out


#: Timeline frames from which a block's dancers mix on two threads (:meth:`StreamRender._mix_dancers`).
PARALLEL_MIX_FRAMES = 256


class StreamRender:
    """A score rendered block by block (module docstring).

    Parameters
    ----------
    program, corpus, seed, duration : as :func:`engine.rendering.offline.render_program` (resolved).
    controllers : ``None``, a mapping, or a :class:`engine.rendering.controllers.ControllerTimeline`. A timeline
        may grow while rendering (a live performance appends to it): a block only reads the
        controllers at its own frames' times.
    decode_cache : keep decoded grains by latent (what a performance re-rendering after a
        controller change decodes again); 0 for none.
    keep_events : collect every resolved event in :attr:`events` (one :class:`RenderResult`'s
        ``voices``; the offline render keeps them).
    small_decodes : decode a block's events in calls of as few rows as the decoder keeps
        bit-exact (:meth:`corpus.model.NumpyDecoder.invariant_rows`: 1, it pads inside)
        instead of at least :data:`engine.rendering.decode.DECODE_MIN_ROWS`: a live
        performance's blocks hold one or two decode events, an offline render's whole batches.

    Attributes
    ----------
    num_frames : timeline frames (corpus fps). out_frames : output frames (score fps).
    frame / out : next timeline / output frame.
    """

    def __init__(self, program: P.ScoreProgram, corpus: Corpus, seed: int, duration: float, controllers=None,
                 decode_cache: int = 0, keep_events: bool = False, small_decodes: bool = False):
        self.program = program
        self.corpus = corpus
        self.seed = int(seed)
        self.duration = float(duration)
        self.controllers = controllers
        self.fps = float(corpus.fps)
        self.out_fps = float(program.fps)
        self.num_frames = int(np.ceil(self.duration * self.fps - 1e-9))
        self.resampled = program.fps != corpus.fps
        if self.resampled:
            self.num_frames += 1  # one more frame so resampling covers the last output frame
            n = int(np.floor((self.num_frames - 1) * self.out_fps / self.fps + 1e-9)) + 1
        else:
            n = self.num_frames
        self.out_frames = min(n, round(self.duration * self.out_fps))
        self._traj_cache: dict = {}
        self._cache: OrderedDict | None = OrderedDict() if decode_cache else None
        self._cache_size = int(decode_cache)
        self.keep_events = keep_events
        self.small_decodes = bool(small_decodes)
        self.events: dict[str, list[VoiceEvents]] = {}
        self._weights: dict[str, P.Signal | None] = {}
        self._dancer_of: dict[str, P.DancerProgram] = {}
        for d in program.dancers:
            entries = {m.voice: m.weight for m in d.mix}
            for v in d.voices:
                self._weights[v.qualname] = entries.get(v.name)
                self._dancer_of[v.qualname] = d
        self._taboo_keep: dict[str, int | None] = {}
        for qn in program.voice_order:
            v = program.voice(qn)
            keep = None
            if isinstance(v.resolve, P.MatchSpec):
                hi = v.resolve.taboo.bounds()[1]
                keep = int(np.ceil(hi * self.fps)) + 1 if np.isfinite(hi) else None
            self._taboo_keep[qn] = keep
        self._anim = np.asarray(corpus.animated_joints, dtype=np.int64)
        from corpus.fk import figure_height

        #: The corpus figure's height: the scale of the default tether and personal space.
        self.figure_height = figure_height(corpus.skeleton)
        #: Each dancer's radius on the stage (scene units), 0 where personal space is off.
        self.personal_space = (BODY_RADIUS * self.figure_height if program.personal_space is None
                               else float(program.personal_space))
        #: Called between the stages of a block when set (before each voice is scheduled, after
        #: each match and the decode, around each dancer's mixing): a live performance's render
        #: thread waits there while the frame loop computes a frame, so that the two do not
        #: share the GIL and the CPU then. Never changes the frames.
        self.pause: Callable[[], None] | None = None
        self.state = _State()
        self.state.stats.fps = program.fps
        self.state.stats.dancers = len(program.dancers)
        for qn in program.voice_order:
            self.state.voices[qn] = _VoiceState()
        for d in program.dancers:
            self.state.dancers[d.name] = _DancerState()
        if self.personal_space > 0 and len(program.dancers) > 1:
            self.state.space = PersonalSpace(self.personal_space, len(program.dancers), self.fps)
        # Groups: one flock per group and scale of its members' voices; unison members draw
        # from their group voice's streams; voices read late (a canon) keep their recent events.
        self._seed_names = {v.qualname: v.seed_name or v.qualname for v in program.voices()}
        self._groups = {g.name: g for g in getattr(program, "groups", ())}
        self._history_keep: dict[str, float] = {}
        for v in program.voices():
            stack = [v.source]
            while stack:
                s = stack.pop()
                if isinstance(s, P.VoiceSource) and s.delay > 0:
                    self._history_keep[s.voice] = max(self._history_keep.get(s.voice, 0.0), s.delay)
                elif isinstance(s, P.FlockSource):
                    key = (s.group, v.scale)
                    if key not in self.state.flocks:
                        g = self._groups[s.group]
                        rng = VoiceRandom(self.seed, f"group {g.name}")(f"flock {v.scale}")
                        self.state.flocks[key] = _FlockState(Flock(len(g.members), v.latent_dim, self.fps, rng))
                for attr in ("source", "origin", "a", "b"):
                    if hasattr(s, attr):
                        stack.append(getattr(s, attr))
        self._flock_block: dict = {}
        self._block_a = 0
        index = {d.name: i for i, d in enumerate(program.dancers)}
        self._stage_members = {}
        for g in self._groups.values():
            if g.stage_signals():
                self._stage_members[g.name] = [index[m] for m in g.members]
                self.state.stage_flocks[g.name] = StageFlock(len(g.members))

    # --- state ------------------------------------------------------------------------------
    @property
    def frame(self) -> int:
        return self.state.frame

    @property
    def out(self) -> int:
        return self.state.out

    @property
    def done(self) -> bool:
        return self.state.frame >= self.num_frames

    @property
    def stats(self) -> RenderStats:
        return self.state.stats

    def switch(self, program: P.ScoreProgram) -> StreamRender:
        """A renderer of another version of the score that carries on from this one's next frame
        (live coding: the score was edited and saved).

        Voices and dancers whose qualified names are in both versions keep their state: the
        scheduler's phase and delayed onsets, their random streams, what their latent sources
        carry (a followed take's position, a walk's) where the source has the same shape, their
        match history, and each dancer's mix -- grains already sounding play on, so the new
        version's grains blend in through their windows instead of cutting in. Parameter signals
        start afresh (a ``seq`` from its first value). A new voice starts with an event at the
        next frame, a new dancer from the corpus's first pose; a voice or dancer left out stops
        (its sounding grains fade out with their windows). The performance keeps its length
        (this renderer's duration) and must keep its frame rate.
        """
        if float(program.fps) != self.out_fps:
            raise GdanceError(f"the new version of the score has fps {program.fps:g}; a performance keeps its frame "
                              f"rate ({self.out_fps:g})")
        written = program
        program, ghosts = self._crossfaded(program)
        new = StreamRender(program, self.corpus, self.seed, self.duration, self.controllers,
                           decode_cache=self._cache_size, keep_events=self.keep_events,
                           small_decodes=self.small_decodes)
        new._traj_cache, new.pause, new.events = self._traj_cache, self.pause, self.events
        new._written = written
        if self._cache is not None:
            new._cache = self._cache
        st, old = new.state, self.state
        st.frame, st.out, st.stats = old.frame, old.out, old.stats
        st.stats.dancers = len(program.dancers)
        for qn, vs in st.voices.items():
            if qn in ghosts:  # the old version of a changed voice: its own state, fading out
                o, was = old.voices[ghosts[qn]], self.program.voice(ghosts[qn])
                st.voices[qn] = o
                continue
            o = old.voices.get(qn)
            if o is None:
                continue
            if qn in ghosts.values():  # the changed voice's new version continues from a copy
                o = _copy_state(_copy_state(o, {}), {})
            was, now = self.program.voice(qn), program.voice(qn)
            vs.gens, vs.sched, vs.pending = o.gens, o.sched, o.pending
            if (was.scale, was.latent_dim) == (now.scale, now.latent_dim):
                vs.last, vs.match, vs.history = o.last, o.match, o.history
                shapes = _source_shapes(now.source)
                vs.carry = {p: c for p, c in o.carry.items() if _source_shapes(was.source).get(p) == shapes.get(p)}
        for d in program.dancers:
            o = old.dancers.get(d.name)
            if o is None:
                continue
            ds = st.dancers[d.name]
            ds.mixer, ds.base, ds.tail, ds.gens = o.mixer, o.base, o.tail, o.gens
            try:
                same_root = self._dancer_program(d.name).root.mode == d.root.mode
            except KeyError:
                same_root = False
            ds.root = o.root if same_root else None
            if ds.mixer is not None and ds.root is None:
                ds.root = StagePath(d.root.mode, self.fps, new._tether_time(d))
        if [d.name for d in program.dancers] == [d.name for d in self.program.dancers]:
            st.space = old.space
        for key in st.flocks:
            if key in old.flocks:
                st.flocks[key] = old.flocks[key]
        return new

    def _crossfaded(self, program: P.ScoreProgram) -> tuple[P.ScoreProgram, dict[str, str]]:
        """``program`` with, for every voice of both versions whose definition changed, its old
        version beside it (named ``NAME~``, its state carried) fading out while the new one fades
        in over :data:`SWITCH_FADE_S` from the next frame -- a changed take or density blends
        over, instead of replacing the grains within one grain's length. Returns the program and
        ``{old version's qualname: voice's qualname}``."""
        t0 = self.state.frame / self.fps
        fade_in = S.ramp(0.0, 1.0, t0, t0 + SWITCH_FADE_S)
        fade_out = S.ramp(1.0, 0.0, t0, t0 + SWITCH_FADE_S)
        ghosts: dict[str, str] = {}
        dancers = []
        written = {d.name: d for d in getattr(self, "_written", self.program).dancers}
        for d in program.dancers:
            try:
                before = self._dancer_program(d.name)
            except KeyError:
                dancers.append(d)
                continue
            old_voices = {v.name: v for v in before.voices}
            as_written = {v.name: v for v in written[d.name].voices} if d.name in written else {}
            old_mix = {m.voice: m.weight for m in before.mix}
            voices, extra, mix = [], [], list(d.mix)
            for v in d.voices:
                w = old_voices.get(v.name)
                if w is None or repr(as_written.get(v.name)) == repr(v):
                    voices.append(v)
                    continue
                voices.append(dataclasses.replace(v, gain=S.BinOp("*", v.gain, fade_in)))
                ghost = dataclasses.replace(w, name=f"{v.name}~", gain=S.BinOp("*", w.gain, fade_out),
                                            seed_name=w.seed_name or w.qualname)
                extra.append(ghost)
                ghosts[ghost.qualname] = v.qualname
                if v.name in old_mix:
                    mix.append(P.MixEntry(ghost.name, old_mix[v.name]))
            dancers.append(dataclasses.replace(d, voices=tuple(voices + extra), mix=tuple(mix)))
        if not ghosts:
            return program, ghosts
        # each old version runs just before its voice (it follows what its voice followed)
        order = [q for qn in program.voice_order for q in ([g for g, v in ghosts.items() if v == qn] + [qn])]
        return dataclasses.replace(program, dancers=tuple(dancers), voice_order=tuple(order)), ghosts

    def _dancer_program(self, name: str) -> P.DancerProgram:
        for d in self.program.dancers:
            if d.name == name:
                return d
        raise KeyError(name)

    def snapshot(self) -> _State:
        """A copy of everything the next block depends on (restore it with :meth:`restore`)."""
        return _copy_state(self.state, {})

    def restore(self, snap: _State) -> None:
        """Go back to a :meth:`snapshot`: the next block renders from its frame again."""
        self.state = _copy_state(snap, {})

    # --- corpus access for latent sources -------------------------------------------------
    def take_rows(self, take: str, scale: str):
        key = (take, scale)
        if key not in self._traj_cache:
            s = self.corpus.scale(scale)
            t = self.corpus.take_index(take)
            rows = np.nonzero(s.take == t)[0]
            if rows.size == 0:
                raise GdanceError(f"take {take!r} is shorter than one grain of scale {scale!r}")
            rows = rows[np.argsort(s.start[rows], kind="stable")]
            self._traj_cache[key] = (rows, s.start[rows] / self.fps, s.latents[rows].astype(np.float64))
        return self._traj_cache[key]

    def _take_trajectory(self, take: str, scale: str):
        _, starts, lat = self.take_rows(take, scale)
        return starts, lat

    def _latent_unit(self, scale: str) -> float:
        return latent_units(self.corpus)[self.corpus.scale(scale).name]

    def _point(self, take: str, t: float, scale: str) -> np.ndarray:
        return self.corpus.latents(scale)[self.corpus.grain_at(scale, take, t)].astype(np.float64)

    # --- random streams and signal states ----------------------------------------------------
    def _rng(self, vs: _VoiceState, qn: str, purpose: str) -> np.random.Generator:
        g = vs.gens.get(purpose)
        if g is None:
            g = vs.gens[purpose] = VoiceRandom(self.seed, self._seed_names.get(qn, qn))(purpose)
        return g

    def _sigstate(self, vs: _VoiceState, qn: str, purpose: str, sig) -> dict:
        st = vs.signals.get(purpose)
        if st is None:
            st = vs.signals[purpose] = assign_generators(sig, self._rng(vs, qn, purpose), {}) \
                if sig.is_random else {}
        return st

    def _ev(self, vs, qn, purpose, sig, times) -> np.ndarray:
        return signal_values(sig, times, self._rng(vs, qn, purpose), self.controllers,
                             self._sigstate(vs, qn, purpose, sig))

    # --- one block --------------------------------------------------------------------------
    def advance(self, n: int) -> tuple[int, BlockFrames]:
        """Render the next ``n`` timeline frames (fewer at the end).

        Returns ``(first output frame, {dancer: (root_positions (m, 3), rotations (m, J, 4))})``:
        the output frames (score fps) this block completes, ``m >= 0``.
        """
        st = self.state
        a = st.frame
        b = min(self.num_frames, a + max(int(n), 1))
        if b <= a:
            return st.out, {d.name: self._empty() for d in self.program.dancers}
        trajectories: dict[str, VoiceTrajectory] = {}
        events: dict[str, VoiceEvents] = {}
        pause = self.pause
        self._advance_flocks(a, b)
        for qn in self.program.voice_order:
            if pause is not None:
                pause()
            ev = self._schedule(qn, a, b, trajectories)
            events[qn] = ev
        if pause is not None:
            pause()
        self._resolve(events)
        out0 = st.out
        placed = self._mix_dancers(events, a, b)
        if self._stage_members:
            placed = self._flock_stage(placed, a, b)
        if st.space is not None:
            moved = st.space.resolve([pos for pos, _ in placed])
            placed = [(pos, rot) for pos, (_, rot) in zip(moved, placed)]
        frames: BlockFrames = {}
        for d, (pos, rot) in zip(self.program.dancers, placed):
            frames[d.name] = self._output(st.dancers[d.name], a, pos.astype(np.float32), rot)
        st.frame = b
        m = next(iter(frames.values()))[0].shape[0] if frames else 0
        st.out = out0 + m
        st.stats.frames = st.out
        return out0, frames

    def _mix_dancers(self, events: dict[str, VoiceEvents], a: int, b: int) -> list:
        """Every dancer's placed block (:meth:`_mix`), in program order. Dancers mix
        independently (each its own mixer, stage path and random streams), so in a block of
        :data:`PARALLEL_MIX_FRAMES` or more without a ``pause`` hook (an offline render's) every
        other dancer (the second, fourth, ...) mixes on a second thread while this one mixes
        the rest (numpy releases the interpreter lock): the same bits, side by side where two
        cores are free. A live performance's blocks of a few frames mix in turn (a thread's
        start would cost more than it saves)."""
        jobs = [(d, [events[v.qualname] for v in d.voices]) for d in self.program.dancers]
        pause = self.pause
        if pause is not None or len(jobs) < 2 or b - a < PARALLEL_MIX_FRAMES:
            placed = []
            for d, evs in jobs:
                if pause is not None:
                    pause()
                placed.append(self._mix(d, evs, a, b))
            return placed
        from concurrent.futures import ThreadPoolExecutor

        placed = [None] * len(jobs)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="gdance-mix") as pool:
            odd = pool.submit(lambda: [self._mix(d, evs, a, b) for d, evs in jobs[1::2]])
            placed[0::2] = [self._mix(d, evs, a, b) for d, evs in jobs[0::2]]
            placed[1::2] = odd.result()
        return placed

    def _advance_flocks(self, a: int, b: int) -> None:
        """Every group's flock over frames ``a..b`` (engine.rendering.flock), its settings read at every frame."""
        self._block_a = a
        self._flock_block = {}
        if not self.state.flocks:
            return
        times = np.arange(a, b) / self.fps
        for key, fs in self.state.flocks.items():
            g = self._groups[key[0]]
            vals = {}
            for name, sig in g.signals().items():
                if not sig.is_random:
                    vals[name] = signal_values(sig, times, None, self.controllers)
                    continue
                st = fs.signals.get(name)
                if st is None:
                    fs.gens[name] = VoiceRandom(self.seed, f"group {g.name}")(f"flock.{name}")
                    st = fs.signals[name] = assign_generators(sig, fs.gens[name], {})
                vals[name] = signal_values(sig, times, fs.gens[name], self.controllers, st)
            self._flock_block[key] = fs.flock.advance(vals["cohesion"], vals["alignment"], vals["separation"],
                                                      vals["spread"])

    def _flock_stage(self, placed: list, a: int, b: int) -> list:
        """Members of groups that flock on the floor moved (StageFlock), before personal space."""
        times = np.arange(a, b) / self.fps
        placed = list(placed)
        for name, idx in self._stage_members.items():
            g, sf = self._groups[name], self.state.stage_flocks[name]
            vals = {}
            for key, sig in g.stage_signals().items():
                if not sig.is_random:
                    vals[key] = signal_values(sig, times, None, self.controllers)
                    continue
                st = sf.signals.get(key)
                if st is None:
                    sf.gens[key] = VoiceRandom(self.seed, f"group {name}")(key)
                    st = sf.signals[key] = assign_generators(sig, sf.gens[key], {})
                vals[key] = signal_values(sig, times, sf.gens[key], self.controllers, st)
            xz = np.stack([placed[i][0][:, [0, 2]] for i in idx], axis=1)  # (m, n, 2)
            moved = sf.apply(xz, vals.get("stage cohesion"), vals.get("stage alignment"))
            for k, i in enumerate(idx):
                pos = placed[i][0].copy()
                pos[:, 0], pos[:, 2] = moved[:, k, 0], moved[:, k, 1]
                placed[i] = (pos, placed[i][1])
        return placed

    def _flock_at(self, group: str, member: int, scale: str, times: np.ndarray) -> np.ndarray:
        """``(E, D)`` a member's flock offsets (latent units) at event times of this block."""
        off = self._flock_block[(group, scale)]
        idx = np.clip(np.rint(np.asarray(times) * self.fps).astype(np.int64) - self._block_a, 0, off.shape[0] - 1)
        return off[idx, member]

    def _empty(self):
        j = self.corpus.skeleton.num_joints
        return np.zeros((0, 3), np.float32), np.zeros((0, j, 4), np.float32)

    def _schedule(self, qn: str, a: int, b: int, trajectories: dict) -> VoiceEvents:
        voice = self.program.voice(qn)
        vs = self.state.voices[qn]
        fps = self.fps
        if voice.onsets is not None:  # on the music's beats, downbeats or onsets
            ons = onsets_at_times(np.asarray(voice.onsets), fps, a, b)
        else:
            grid = np.arange(a, b) / fps
            density = self._ev(vs, qn, "density", voice.density, grid)
            ons = onsets_in_block(np.maximum(density, 0.0), fps, a, vs.sched)
        landing = ons.frames
        if len(ons):
            jitter = self._ev(vs, qn, "jitter", voice.jitter, ons.times)
            landing = ons.frames + jitter_delays(ons, jitter, fps, self._rng(vs, qn, "onsets"))
        landing = np.concatenate([vs.pending, landing]) if vs.pending.size else landing
        landing = landing[landing < self.num_frames]  # delayed past the end: dropped
        now = landing < b
        vs.pending = landing[~now]
        frames = np.sort(landing[now], kind="stable")
        t = frames / fps
        scale = self.corpus.scale(voice.scale)
        ctx = LatentContext(self._take_trajectory, self._point, trajectories,
                            lambda p: self._rng(vs, qn, p), self.controllers, fps, self.num_frames,
                            states=lambda p, sig: self._sigstate(vs, qn, p, sig), carry=vs.carry, block=(a, b),
                            unit=self._latent_unit, flock=self._flock_at)
        keep = self._history_keep.get(qn)
        if t.size == 0:
            # Most blocks of a live performance (1-4 frames) hold no event of a voice. Only the
            # latent source still runs: a followed take moves on frame by frame (its carry);
            # signals evaluated at no times change no state (engine.score.signals), so gains,
            # windows and the rest are skipped -- they cost 0.7 of this voice's millisecond.
            evaluate_source(voice.source, t, scale.name, ctx, scale.latent_dim)
            trajectories[qn] = (VoiceTrajectory(np.array([vs.last[0]]), vs.last[1][None]) if vs.last is not None
                                else VoiceTrajectory(t, np.zeros((0, scale.latent_dim))))
            if keep:
                trajectories[qn] = self._with_history(vs, t, np.zeros((0, scale.latent_dim)), a, keep)
            none = np.zeros(0, np.int64)
            return VoiceEvents(voice, frames, t, np.zeros(0), np.zeros((0, scale.length), np.float32),
                                 np.zeros((0, scale.latent_dim)), none, none.copy(), np.zeros(0))
        gains = self._ev(vs, qn, "gain", voice.gain, t)
        weight = self._weights[qn]
        gains = gains * self._ev(vs, qn, "mix", weight, t) if weight is not None else np.zeros_like(gains)
        z, follow = evaluate_source(voice.source, t, scale.name, ctx, scale.latent_dim)
        z = np.asarray(z, dtype=np.float64).reshape(t.size, scale.latent_dim)
        win = event_windows(voice.window, scale.length, t,
                         lambda p, sig, times: self._ev(vs, qn, p, sig, times))
        exact = np.full(t.size, -1, np.int64)
        exact_shift = np.zeros(t.size, np.int64)
        exact_dist = np.zeros(t.size)
        if follow is not None and t.size:
            # The grain nearest the take time, and how many frames its start lies before the
            # take's own frame at that time: events rarely land on the grain grid (densities,
            # jitter), and a match plays the take's frames from the event's take time on --
            # the trajectory's point, as far from the target as an offset moved it.
            take, tt, on_path = follow
            exact_dist = np.linalg.norm(z - np.asarray(on_path, np.float64).reshape(z.shape), axis=1)
            rows, starts, _ = self.take_rows(take, scale.name)
            idx = np.clip(np.rint(np.interp(tt, starts, np.arange(len(starts)))).astype(np.int64), 0, len(rows) - 1)
            exact = rows[idx]
            frame = np.rint(np.asarray(tt, np.float64) * self.fps).astype(np.int64)
            first = np.rint(starts[idx] * self.fps).astype(np.int64)
            last_start = self.corpus.takes[self.corpus.take_index(take)].frames - scale.length
            exact_shift = np.clip(frame, 0, max(last_start, 0)) - first
        if voice.scale_signal is not None and t.size:
            # One scale of a voice whose scale changes: every scale's program runs the voice's one
            # schedule and draws (shared streams); each keeps the events whose scale, read at
            # the onset, snaps to its own.
            picked = P.snap_scales(self._ev(vs, qn, "scale", voice.scale_signal, t), voice.scale_options)
            mine = picked == [name for name, _ in voice.scale_options].index(voice.scale)
            frames, t, gains, win, z = frames[mine], t[mine], gains[mine], np.asarray(win)[mine], z[mine]
            exact, exact_shift, exact_dist = exact[mine], exact_shift[mine], exact_dist[mine]
        # What a voice following this one reads in this block: its latest earlier event, then these.
        if vs.last is not None:
            tr = VoiceTrajectory(np.concatenate([[vs.last[0]], t]), np.concatenate([vs.last[1][None], z]))
        else:
            tr = VoiceTrajectory(t, z)
        trajectories[qn] = tr if not keep else self._with_history(vs, t, z, a, keep)
        if t.size:
            vs.last = (float(t[-1]), z[-1].copy())
        return VoiceEvents(voice, frames, t, gains, np.asarray(win, np.float32), z, exact, exact_shift, exact_dist)

    def _with_history(self, vs: _VoiceState, t: np.ndarray, z: np.ndarray, a: int, keep: float) -> VoiceTrajectory:
        """The voice's events of the last ``keep`` seconds before the block and the block's own
        (what a voice reading it ``keep`` seconds late needs), carried in ``vs.history``."""
        if vs.history is not None:
            t = np.concatenate([vs.history[0], t])
            z = np.concatenate([vs.history[1], z])
        # Keep every event after the block's start minus keep, and the one before (held there).
        first = max(int(np.searchsorted(t, a / self.fps - keep, side="right")) - 1, 0)
        vs.history = (t[first:], z[first:])
        return VoiceTrajectory(t, z)

    def _resolve(self, events: dict[str, VoiceEvents]) -> None:
        stats = self.state.stats
        decode_jobs: dict[str, list[str]] = {}
        reqs = {}
        for qn, ev in events.items():
            keep_events(ev, ev.gains > 0)  # only events that are heard need frames
            if isinstance(ev.voice.resolve, P.MatchSpec):
                vs = self.state.voices[qn]
                reqs[qn] = match_request(self.corpus, ev, lambda p, sig, times, vs=vs, qn=qn: self._ev(vs, qn, p, sig, times))
        candidates = self._batched_candidates(events, reqs)
        for qn, ev in events.items():
            if isinstance(ev.voice.resolve, P.MatchSpec):
                vs = self.state.voices[qn]
                req = reqs[qn]
                vs.match["keep_frames"] = self._taboo_keep[qn]
                ids = match_events(self.corpus, ev.voice.scale, req, vs.match, candidates.get(qn))
                shifts = chosen_shifts(req, ids)
                if self.pause is not None:
                    self.pause()
                found = ids >= 0
                stats.dropped += int(np.count_nonzero(~found))
                keep_events(ev, found)
                ev.grains, ev.grain_shift = ids[found], shifts[found]
                stats.lookups += int(found.sum())
            else:
                decode_jobs.setdefault(ev.voice.scale, []).append(qn)
                stats.decodes += len(ev.frames)
        for scale, qns in decode_jobs.items():
            sizes = [events[qn].z.shape[0] for qn in qns]
            if not any(sizes):
                continue
            # One model call for every voice of the scale: rows do not depend on the other rows.
            # The numpy decoder: a render that decodes imports no torch.
            model = self.corpus.decoder(scale)
            got = self._decode(model, scale, np.concatenate([events[qn].z for qn in qns]))
            if self.pause is not None:
                self.pause()
            start = 0
            for qn, n in zip(qns, sizes):
                events[qn].decoded = slice_grains(got, start, start + n) if n else None
                start += n
        stats.events = stats.lookups + stats.decodes
        if self.keep_events:
            for qn, ev in events.items():
                self.events.setdefault(qn, []).append(ev)

    def _batched_candidates(self, events: dict, reqs: dict) -> dict:
        """Neighbours for the match voices of a block that share a scale and ``takes`` (a
        group's members), from one index query each (resolve.search_candidates): the same
        answers as a query per voice."""
        groups: dict = {}
        for qn, req in reqs.items():
            if req.z.shape[0]:
                groups.setdefault((events[qn].voice.scale, None if req.takes is None else tuple(req.takes)),
                                  []).append(qn)
        out = {}
        for (scale, _), qns in groups.items():
            if len(qns) < 2:
                continue
            fetch = max(match_fetch(self.corpus, scale, reqs[q], self.state.voices[q].match) for q in qns)
            got = search_candidates(self.corpus, scale, [reqs[q] for q in qns], fetch)
            if got is not None:
                out.update(zip(qns, got))
        return out

    def _decode(self, model, scale: str, z: np.ndarray):
        least = model.invariant_rows(DECODE_MIN_ROWS) if self.small_decodes else DECODE_MIN_ROWS
        if self._cache is None:
            return decode_latents(model, z, full=self._full_decode(model), least=least)
        z32 = np.ascontiguousarray(z, dtype=np.float32)
        keys = [(scale, row.tobytes()) for row in z32]
        missing = [i for i, k in enumerate(keys) if k not in self._cache]
        if missing:
            got = decode_latents(model, z32[missing], full=self._full_decode(model), least=least)
            for n, i in enumerate(missing):
                self._cache[keys[i]] = slice_grains(got, n, n + 1)
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        rows = [self._cache[k] for k in keys]
        for k in keys:
            self._cache.move_to_end(k)
        from corpus.grains import Grains

        cat = lambda name: np.concatenate([getattr(g, name) for g in rows])
        return Grains(cat("rotations"), cat("root_height"), cat("root_velocity"), cat("yaw_rate"), cat("starts"),
                      rows[0].fps)

    def _full_decode(self, model) -> bool:
        """Whether decoded grains need every joint: not when the model's joints are the
        corpus's animated joints (the ones mixed; the others hold the base pose)."""
        return not np.array_equal(np.asarray(model.config.joint_indices), self._anim)

    def _animated(self, grains) -> np.ndarray:
        """``(E, L, A, 4)`` rotations of the animated joints of ``grains`` (full or animated-only)."""
        rot = grains.rotations
        return rot if rot.shape[2] == self._anim.size else rot[:, :, self._anim]

    def _full_pose(self, ev: VoiceEvents, grains) -> np.ndarray:
        """``(J, 4)`` every joint of the first frame of the first grain of ``ev``."""
        rot = grains.rotations[0, 0]
        if rot.shape[0] == self.corpus.skeleton.num_joints:
            return rot
        if ev.grains is not None:
            return self.corpus.grain_features(ev.voice.scale, ev.grains[:1], canonical=False,
                                              shifts=ev.grain_shift[:1]).rotations[0, 0]
        model = self.corpus.decoder(ev.voice.scale)  # decoded: the model's constant joints
        full = np.array(model.stats.constant_rotations, np.float32)
        full[np.asarray(model.config.joint_indices)] = rot
        return full

    def _mix(self, dancer: P.DancerProgram, voices: list[VoiceEvents], a: int, b: int):
        ds = self.state.dancers[dancer.name]
        sources = []
        for ev in voices:
            if ev.frames.size == 0:
                continue
            if ev.grains is not None:
                grains = self.corpus.grain_features(ev.voice.scale, ev.grains, canonical=False, animated_only=True,
                                                    shifts=ev.grain_shift)
            elif ev.decoded is not None:
                grains = ev.decoded
            else:
                continue
            sources.append((ev, grains))
        if ds.mixer is None:
            # The base pose: the first frames of the grains heard at frame 0, mixed with their
            # amounts there (the pose the mix starts from), else the corpus's first frame --
            # fixed at frame 0, so it never depends on later events.
            base = BasePose(self.corpus.full_rotations()[0], float(self.corpus.root_height[0]))
            first = [(ev, g) for ev, g in sources if ev.frames[0] == 0]
            if first:
                base = BasePose.mean([self._full_pose(ev, g) for ev, g in first],
                                     [float(g.root_height[0, 0]) for _, g in first],
                                     [float(ev.gains[0]) * float(ev.windows[0, 0]) for ev, _ in first])
            ds.base = base
            # Only the animated joints are mixed: the others hold the base pose (below).
            ds.mixer = MixStream(BasePose(base.rotations[self._anim], base.height), self.fps)
            ds.root = StagePath(dancer.root.mode, self.fps, self._tether_time(dancer))
        ds.mixer.add([GrainBatch(np.asarray(ev.frames), self._animated(g), g.root_height, g.root_velocity,
                                 g.yaw_rate, np.asarray(ev.windows), ev.gains) for ev, g in sources])
        if self.pause is not None:
            self.pause()
        mixed = ds.mixer.mix(a, b)
        if self.pause is not None:
            self.pause()
        # Joints no take animates (fingers, eyes) hold a per-take constant; grains from different
        # takes would make them jump. A dancer keeps the base pose's values throughout.
        full = np.empty((mixed.rotations.shape[0],) + ds.base.rotations.shape, np.float32)
        full[:] = ds.base.rotations
        full[:, self._anim] = mixed.rotations
        mixed.rotations = full
        # The stage: spot, facing and tether radius at every frame of the block.
        times = np.arange(a, b) / self.fps
        spot = np.stack([self._stage_values(dancer, ds, f"position.{c}", s, times)
                         for c, s in zip("xyz", dancer.position)], axis=1)
        facing = np.radians(self._stage_values(dancer, ds, "facing", dancer.facing, times))
        radius = None
        if dancer.root.mode == "tether":
            radius = (self._stage_values(dancer, ds, "tether", dancer.root.radius, times)
                      if dancer.root.radius is not None else np.full(times.shape, DEFAULT_TETHER * self.figure_height))
        return ds.root.place(mixed, spot, facing, radius)

    def _tether_time(self, dancer: P.DancerProgram) -> float | None:
        """The tether spring's time constant: the longest radius the score can give over the return speed."""
        if dancer.root.mode != "tether":
            return None
        hi = DEFAULT_TETHER * self.figure_height if dancer.root.radius is None else dancer.root.radius.bounds()[1]
        return tether_time(hi if np.isfinite(hi) else DEFAULT_TETHER * self.figure_height, self.figure_height)

    def _stage_values(self, dancer: P.DancerProgram, ds: _DancerState, purpose: str, sig, times) -> np.ndarray:
        """A dancer's stage signal at the block's frames: random parts draw from the dancer's own
        stream for that purpose, continued from block to block (one step per frame)."""
        if not sig.is_random:
            return signal_values(sig, times, None, self.controllers)
        st = ds.signals.get(purpose)
        if st is None:
            g = ds.gens[purpose] = VoiceRandom(self.seed, dancer.name)(f"stage.{purpose}")
            st = ds.signals[purpose] = assign_generators(sig, g, {})
        return signal_values(sig, times, ds.gens[purpose], self.controllers, st)

    def _output(self, ds: _DancerState, a: int, pos: np.ndarray, rot: np.ndarray):
        """Output frames (score fps) that timeline frames up to ``a + len(pos)`` complete."""
        st = self.state
        if not self.resampled:
            m = max(0, min(pos.shape[0], self.out_frames - st.out))
            return pos[:m], rot[:m]
        if ds.tail is not None:
            start = ds.tail[0]
            pos = np.concatenate([ds.tail[1], pos])
            rot = np.concatenate([ds.tail[2], rot])
        else:
            start = a
        end = start + pos.shape[0]  # timeline frames start .. end - 1 are here
        r = self.fps / self.out_fps
        f = self.num_frames
        k = st.out
        ks = []
        while k < self.out_frames:
            s = k * r
            i0 = min(max(int(np.floor(s)), 0), max(f - 2, 0))
            if min(i0 + 1, f - 1) >= end:
                break
            ks.append(k)
            k += 1
        if ks:
            s = np.arange(ks[0], ks[-1] + 1) * r
            i0 = np.clip(np.floor(s).astype(np.int64), 0, max(f - 2, 0))
            i1 = np.minimum(i0 + 1, f - 1)
            frac = (s - i0).astype(np.float32)
            out_rot = slerp(rot[i0 - start], rot[i1 - start], frac[:, None]).astype(np.float32)
            p0, p1 = pos[i0 - start], pos[i1 - start]
            out_pos = p0 + (p1 - p0) * frac[:, None]
        else:
            out_pos, out_rot = self._empty()
        # keep what the next output frame needs
        nxt = int(np.clip(np.floor(k * r), 0, max(f - 2, 0)))
        keep = max(start, min(nxt, end))
        ds.tail = (keep, pos[keep - start:].copy(), rot[keep - start:].copy())
        return out_pos, out_rot


def render_versions(versions, corpus: Corpus, seed: int, duration: float, controllers=None,
                    block: int = 256) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Render a performance whose score changed while it played (live coding), offline.

    ``versions``: ``(timeline frame, program)`` pairs, the first at frame 0, frames increasing:
    each version takes over at its frame (:meth:`StreamRender.switch`). ``block``: timeline
    frames per block; any block size gives the same frames (the switch frames are kept).

    Returns ``{dancer: (output frame numbers (n,) int64, root positions (n, 3), rotations
    (n, J, 4))}`` float32 for every dancer of any version, over the frames it danced.
    """
    versions = sorted(versions, key=lambda v: v[0])
    if not versions or versions[0][0] != 0:
        raise GdanceError("the first version of a performance starts at frame 0")
    stream = StreamRender(versions[0][1], corpus, seed, duration, controllers)
    out: dict[str, list] = {}

    def run_to(frame: int) -> None:
        while not stream.done and stream.frame < frame:
            first, frames = stream.advance(min(block, frame - stream.frame))
            for name, (pos, rot) in frames.items():
                out.setdefault(name, []).append((np.arange(first, first + pos.shape[0]), pos, rot))

    for frame, program in versions[1:]:
        run_to(int(frame))
        stream = stream.switch(program)
    run_to(stream.num_frames)
    return {name: tuple(np.concatenate(parts) for parts in zip(*chunks)) for name, chunks in out.items()}
