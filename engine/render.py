"""Rendering: a checked score program and a corpus in, one Motion per dancer out.

The steps, each its own module:

1. :mod:`engine.scheduler` -- grain onsets of every voice (phase accumulator + jitter);
2. per-event parameters -- gain, mix weight, window, match settings -- are the score's signals
   evaluated at the onsets (:mod:`engine.signals`);
3. :mod:`engine.latent` -- the latent target of every event, voices in dependency order;
4. :mod:`engine.resolve` -- ``match`` events pick corpus grains; ``decode`` events of each scale
   are decoded together in batches by that scale's model;
5. :mod:`engine.mix` -- each dancer's grains are mixed onto its timeline (order-independent
   windowed quaternion mixing, root integrated once), placed and turned as the score says;
6. the timeline runs at the corpus frame rate; if the score asks for another rate the finished
   motion is resampled, so the output has exactly ``duration x fps`` frames.

Randomness: every voice has its own generators derived from the score seed and the voice's
qualified name, so adding a voice does not change what the others do, and the same score,
corpus and seed give byte-identical output.
"""

from __future__ import annotations

import time as _time
import zlib
from dataclasses import dataclass, field

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion
from corpus.resample import resample
from corpus.store import Corpus
from engine import windows as W
from engine.latent import LatentContext, VoiceTrajectory, evaluate_source, signal_values
from engine.mix import BasePose, GrainBatch, mix
from engine.resolve import MatchRequest, match_events
from engine.scheduler import apply_jitter, onsets_from_density
from engine.score import program as P

__all__ = ["RenderStats", "RenderResult", "render_program", "make_live_source", "Controllers", "VoiceRandom"]

#: Controller values for MIDI-bound signals: None (defaults), a mapping {(ch, cc): value}, or a
#: recorded :class:`engine.midi.ControllerTimeline` (values change over score time).
Controllers = object


@dataclass
class RenderStats:
    frames: int = 0
    fps: float = 0.0
    dancers: int = 0
    events: int = 0
    lookups: int = 0
    decodes: int = 0
    dropped: int = 0
    seconds: float = 0.0

    @property
    def duration(self) -> float:
        return self.frames / self.fps if self.fps else 0.0

    @property
    def realtime_factor(self) -> float:
        return self.duration / self.seconds if self.seconds > 0 else float("inf")

    def summary(self) -> str:
        return (f"{self.frames} frames at {self.fps:g} fps ({self.duration:.1f} s), {self.dancers} dancers, "
                f"{self.events} events ({self.lookups} lookups, {self.decodes} decodes"
                + (f", {self.dropped} dropped" if self.dropped else "")
                + f"), rendered in {self.seconds:.2f} s = {self.realtime_factor:.0f}x real time")


@dataclass
class VoiceEvents:
    """The events of one voice, after scheduling and resolution."""

    voice: P.VoiceProgram
    frames: np.ndarray          # (E,) timeline start frames
    times: np.ndarray           # (E,) seconds
    gains: np.ndarray           # (E,) window amount multiplier (gain x mix weight)
    windows: np.ndarray         # (E, L) float32
    z: np.ndarray               # (E, D) latent targets
    exact: np.ndarray           # (E,) grain a plain follow passes through (-1: none)
    grains: np.ndarray | None = None   # (E,) chosen corpus grain ids (match) or None (decode)
    decoded: object = None             # corpus.grains.Grains for decode voices


@dataclass
class RenderResult:
    dancers: dict[str, Motion]
    stats: RenderStats
    voices: list[VoiceEvents] = field(default_factory=list)


_ev = signal_values


class VoiceRandom:
    """A voice's random streams: one generator per purpose (``"density"``, ``"gain"``, ...).

    Each stream is derived from the score seed, the voice's qualified name and the purpose
    (``numpy.random.SeedSequence``), so streams never share draws: how many values one
    parameter draws (which depends on how many events there are, which a controller can change
    later in a performance) never shifts another parameter's values. With every random signal
    drawing its values in event order, a render is *causal*: frame ``k`` depends only on what
    happened up to frame ``k`` -- what a live performance needs to equal its offline replay.
    """

    def __init__(self, seed: int, qualname: str):
        self.seed = int(seed) & (2**63 - 1)
        self.key = zlib.crc32(qualname.encode())

    def __call__(self, purpose: str) -> np.random.Generator:
        ss = np.random.SeedSequence(entropy=self.seed, spawn_key=(self.key, zlib.crc32(purpose.encode())))
        return np.random.Generator(np.random.PCG64(ss))


def _windows(spec: P.WindowSpec, length: int, times: np.ndarray, rngs: VoiceRandom, controllers) -> np.ndarray:
    """``(E, L)`` window per event (computed once per distinct parameter set)."""
    names = sorted(spec.params)
    if not names or times.size == 0:
        return np.broadcast_to(spec.shape(length), (times.size, length))
    vals = np.stack([_ev(spec.params[p], times, rngs(f"window.{p}"), controllers) for p in names], axis=1)
    uniq, inverse = np.unique(vals, axis=0, return_inverse=True)
    try:
        table = np.stack([spec.shape(length, **dict(zip(names, map(float, row)))) for row in uniq])
    except W.WindowError as e:
        raise GdanceError(str(e)) from None
    return table[inverse.reshape(-1)]


class _Render:
    def __init__(self, program: P.ScoreProgram, corpus: Corpus, seed: int, duration: float, controllers):
        self.program = program
        self.corpus = corpus
        self.seed = seed
        self.duration = duration
        self.controllers = controllers
        self.fps = float(corpus.fps)
        self.num_frames = int(np.ceil(duration * self.fps - 1e-9))
        if program.fps != corpus.fps:
            self.num_frames += 1  # one more frame so resampling covers the last output frame
        self._traj_cache: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    # --- corpus access for latent sources -------------------------------------------------
    def take_rows(self, take: str, scale: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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

    def take_trajectory(self, take: str, scale: str):
        _, starts, lat = self.take_rows(take, scale)
        return starts, lat

    def point(self, take: str, t: float, scale: str) -> np.ndarray:
        return self.corpus.latents(scale)[self.corpus.grain_at(scale, take, t)].astype(np.float64)

    # --- one voice -------------------------------------------------------------------------
    def schedule(self, voice: P.VoiceProgram, weight: P.Signal | None, voices: dict[str, VoiceTrajectory]
                 ) -> VoiceEvents:
        rngs = VoiceRandom(self.seed, voice.qualname)
        c = self.controllers
        grid = np.arange(self.num_frames) / self.fps
        density = _ev(voice.density, grid, rngs("density"), c)
        ons = onsets_from_density(np.maximum(density, 0.0), self.fps)
        jitter = _ev(voice.jitter, ons.times, rngs("jitter"), c) if len(ons) else np.zeros(0)
        ons = apply_jitter(ons, jitter, self.fps, self.num_frames, rngs("onsets"))
        t = ons.times
        scale = self.corpus.scale(voice.scale)
        gains = _ev(voice.gain, t, rngs("gain"), c)
        if weight is not None:
            gains = gains * _ev(weight, t, rngs("mix"), c)
        else:
            gains = np.zeros_like(gains)
        ctx = LatentContext(self.take_trajectory, self.point, voices, rngs, c, self.fps, self.num_frames)
        z, follow = evaluate_source(voice.source, t, scale.name, ctx, scale.latent_dim)
        win = _windows(voice.window, scale.length, t, rngs, c)
        exact = np.full(t.size, -1, np.int64)
        if follow is not None:
            take, tt = follow
            rows, starts, _ = self.take_rows(take, scale.name)
            idx = np.rint(np.interp(tt, starts, np.arange(len(starts)))).astype(np.int64)
            exact = rows[np.clip(idx, 0, len(rows) - 1)]
        return VoiceEvents(voice, ons.frames, t, gains, np.asarray(win, np.float32), z, exact)

    def match_request(self, ev: VoiceEvents, rngs: VoiceRandom) -> MatchRequest:
        spec: P.MatchSpec = ev.voice.resolve
        t = ev.times
        c = self.controllers
        e = t.size
        scale = self.corpus.scale(ev.voice.scale)
        names = list(self.corpus.catalog().descriptors)
        kdim = len(names)
        target = np.zeros((e, kdim))
        weight = np.zeros((e, kdim))
        if spec.targets:
            raw = np.tile(scale.descriptor_mean, (e, 1)).astype(np.float64)
            for name, sig in spec.targets.items():
                j = names.index(name)
                raw[:, j] = _ev(sig, t, rngs(f"match.target.{name}"), c)
                w = spec.weights.get(name)
                weight[:, j] = 1.0 if w is None else _ev(w, t, rngs(f"match.weight.{name}"), c)
            target = self.corpus.standardized_descriptors(scale.name, raw).astype(np.float64)
        takes = None if spec.takes is None else [self.corpus.take_index(n) for n in spec.takes]
        return MatchRequest(
            z=ev.z, frames=ev.frames,
            k=np.maximum(np.rint(_ev(spec.k, t, rngs("match.k"), c)), 1).astype(np.int64),
            latent=_ev(spec.latent, t, rngs("match.latent"), c), join=_ev(spec.join, t, rngs("match.join"), c),
            taboo=_ev(spec.taboo, t, rngs("match.taboo"), c),
            radius=np.full(e, np.inf) if spec.radius is None else _ev(spec.radius, t, rngs("match.radius"), c),
            desc_target=target, desc_weight=weight, takes=takes, exact=ev.exact,
        )

    # --- the whole score --------------------------------------------------------------------
    def run(self, progress: bool = False) -> RenderResult:
        started = _time.perf_counter()
        prog = self.program
        weights: dict[str, P.Signal | None] = {}
        for d in prog.dancers:
            entries = {m.voice: m.weight for m in d.mix}
            for v in d.voices:
                weights[v.qualname] = entries.get(v.name)
        trajectories: dict[str, VoiceTrajectory] = {}
        events: dict[str, VoiceEvents] = {}
        order = list(prog.voice_order)
        bar = _progress(len(order) + len(prog.dancers) + 1, progress)
        for qn in order:
            ev = self.schedule(prog.voice(qn), weights[qn], trajectories)
            trajectories[qn] = VoiceTrajectory(ev.times, ev.z)
            events[qn] = ev
            bar.update(1)
        stats = RenderStats(fps=prog.fps, dancers=len(prog.dancers))
        # Resolve: only events that are heard (gain > 0) need frames.
        decode_jobs: dict[str, list[tuple[str, np.ndarray]]] = {}
        for qn, ev in events.items():
            heard = ev.gains > 0
            _keep(ev, heard)
            if isinstance(ev.voice.resolve, P.MatchSpec):
                req = self.match_request(ev, VoiceRandom(self.seed, qn))
                ids = match_events(self.corpus, ev.voice.scale, req)
                found = ids >= 0
                stats.dropped += int(np.count_nonzero(~found))
                _keep(ev, found)
                ev.grains = ids[found]
                stats.lookups += int(found.sum())
            else:
                decode_jobs.setdefault(ev.voice.scale, []).append((qn, ev.z))
                stats.decodes += len(ev.frames)
        for scale, jobs in decode_jobs.items():
            model = self.corpus.model(scale) if any(z.shape[0] for _, z in jobs) else None
            for qn, z in jobs:
                events[qn].decoded = _decode(model, z) if z.shape[0] else None
        bar.update(1)
        stats.events = stats.lookups + stats.decodes
        dancers: dict[str, Motion] = {}
        for d in prog.dancers:
            dancers[d.name] = self.mix_dancer(d, [events[v.qualname] for v in d.voices])
            bar.update(1)
        bar.close()
        stats.frames = int(round(self.duration * prog.fps))
        if prog.fps != self.fps:
            dancers = {n: _exact_frames(resample(m, prog.fps), stats.frames) for n, m in dancers.items()}
        else:
            dancers = {n: _exact_frames(m, stats.frames) for n, m in dancers.items()}
        stats.seconds = _time.perf_counter() - started
        return RenderResult(dancers, stats, list(events.values()))

    def mix_dancer(self, dancer: P.DancerProgram, voices: list[VoiceEvents]) -> Motion:
        sources = []
        first: tuple[int, object] | None = None
        for ev in voices:
            if ev.frames.size == 0:
                continue
            if ev.grains is not None:
                grains = self.corpus.grain_features(ev.voice.scale, ev.grains, canonical=False)
            elif ev.decoded is not None:
                grains = ev.decoded
            else:
                continue
            sources.append((ev, grains))
            if first is None or ev.frames[0] < first[0]:
                first = (int(ev.frames[0]), grains)
        if first is None:
            base = BasePose(self.corpus.full_rotations()[0], float(self.corpus.root_height[0]))
        else:
            g = first[1]
            base = BasePose(g.rotations[0, 0], float(g.root_height[0, 0]))
        batches = [GrainBatch.from_grains(grains, ev.frames, ev.windows, ev.gains) for ev, grains in sources]
        mixed = mix(self.num_frames, base, batches, self.fps)
        # Joints no take animates (fingers, eyes) hold a per-take constant; grains from different
        # takes would make them jump. A dancer keeps the base pose's values throughout.
        still = np.setdiff1d(np.arange(self.corpus.skeleton.num_joints), self.corpus.animated_joints)
        mixed.rotations[:, still] = base.rotations[still]
        t0 = np.zeros(1)
        x, y, z = (float(_ev(s, t0, None, self.controllers)[0]) for s in dancer.position)
        facing = np.radians(float(_ev(dancer.facing, t0, None, self.controllers)[0]))
        if y:
            mixed.root_height = mixed.root_height + np.float32(y)
        return mixed.to_motion(self.corpus.skeleton, x, z, facing, name=dancer.name)


#: Latents decoded per model call. Every call gets exactly this many rows (the last one padded
#: with zeros), so each event's frames come from the same arithmetic however many events there
#: are -- batch size changes the BLAS kernels torch uses, and with them the last bits.
DECODE_BATCH = 256


def _decode(model, z: np.ndarray):
    """Decode ``z`` ``(E, D)`` in fixed-size batches (see :data:`DECODE_BATCH`)."""
    from corpus.grains import Grains

    e = z.shape[0]
    padded = np.zeros((-(-e // DECODE_BATCH) * DECODE_BATCH, z.shape[1]), np.float32)
    padded[:e] = z
    parts = [model.decode(padded[i:i + DECODE_BATCH], batch_size=DECODE_BATCH)
             for i in range(0, padded.shape[0], DECODE_BATCH)]
    cat = lambda name: np.concatenate([getattr(p, name) for p in parts])[:e]  # noqa: E731
    return Grains(cat("rotations"), cat("root_height"), cat("root_velocity"), cat("yaw_rate"), cat("starts"),
                  parts[0].fps)


def _keep(ev: VoiceEvents, mask: np.ndarray) -> None:
    ev.frames, ev.times, ev.gains, ev.windows, ev.z, ev.exact = (
        ev.frames[mask], ev.times[mask], ev.gains[mask], ev.windows[mask], ev.z[mask], ev.exact[mask])


def _slice_grains(g, a: int, b: int):
    from corpus.grains import Grains

    return Grains(g.rotations[a:b], g.root_height[a:b], g.root_velocity[a:b], g.yaw_rate[a:b], g.starts[a:b], g.fps)


def _exact_frames(m: Motion, n: int) -> Motion:
    if m.num_frames < n:  # cannot happen: the timeline is rounded up
        raise AssertionError(f"timeline has {m.num_frames} frames, needs {n}")
    return m.slice(0, n) if m.num_frames > n else m


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc="render", unit="step", leave=False)


def render_program(program: P.ScoreProgram, corpus: Corpus, *, seed: int | None = None,
                   duration: float | None = None, controllers: Controllers = None,
                   progress: bool = False) -> RenderResult:
    """Render a checked score program on an open corpus.

    Parameters
    ----------
    program : from :func:`engine.score.check_file` / ``check_text``.
    corpus : the :class:`corpus.store.Corpus` the program was checked against.
    seed : overrides the score's seed. duration : overrides its duration (seconds, > 0).
    controllers : MIDI controller values (see :data:`Controllers`); None uses binding defaults.
    progress : show a progress bar.

    Returns a :class:`RenderResult` with one Motion per dancer (``round(duration * fps)``
    frames at the score's fps) and the render's statistics.
    """
    dur = program.duration if duration is None else float(duration)
    if not (np.isfinite(dur) and dur > 0):
        raise GdanceError(f"duration must be a positive number of seconds, got {dur:g}")
    if dur > 24 * 3600:
        raise GdanceError(f"duration {dur:g} s is longer than 24 hours")
    s = program.seed if seed is None else int(seed)
    return _Render(program, corpus, s, dur, controllers).run(progress)


def make_live_source(score, corpus=None, seed: int | None = None):
    """The source ``gdance live`` plays: an :class:`engine.performance.Performance` of ``score``.

    Frames equal an offline render of the controller changes so far (the render is causal);
    each controller change re-renders the score, so long scores react with a delay.
    """
    from engine.performance import Performance

    performance = Performance(score, corpus, seed)
    performance.prepare()  # the first render happens before the live clock starts
    return performance
