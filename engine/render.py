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
from corpus.store import Corpus
from engine import windows as W
from engine.latent import signal_values
from engine.resolve import MatchRequest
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
    exact: np.ndarray           # (E,) grain a follow (plain or offset) passes through (-1: none)
    exact_shift: np.ndarray     # (E,) frames from that grain's start to the take's frame at the event
    exact_dist: np.ndarray      # (E,) latent distance of the followed point from the target (offsets)
    grains: np.ndarray | None = None   # (E,) chosen corpus grain ids (match) or None (decode)
    grain_shift: np.ndarray | None = None  # (E,) frames each chosen grain is played from (match)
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


def _windows(spec: P.WindowSpec, length: int, times: np.ndarray, ev) -> np.ndarray:
    """``(E, L)`` window per event (computed once per distinct parameter set); ``ev(purpose,
    signal, times)`` evaluates a signal on the voice's stream for that purpose."""
    names = sorted(spec.params)
    if not names or times.size == 0:
        return np.broadcast_to(spec.shape(length), (times.size, length))
    vals = np.stack([ev(f"window.{p}", spec.params[p], times) for p in names], axis=1)
    uniq, inverse = np.unique(vals, axis=0, return_inverse=True)
    try:
        table = np.stack([spec.shape(length, **dict(zip(names, map(float, row)))) for row in uniq])
    except W.WindowError as e:
        raise GdanceError(str(e)) from None
    return table[inverse.reshape(-1)]


def match_request(corpus: Corpus, ev: VoiceEvents, values) -> MatchRequest:
    """The match parameters of a voice's events; ``values(purpose, signal, times)`` evaluates
    a signal on the voice's stream for that purpose (``"match.k"``, ...)."""
    spec: P.MatchSpec = ev.voice.resolve
    t = ev.times
    e = t.size
    scale = corpus.scale(ev.voice.scale)
    names = list(corpus.catalog().descriptors)
    kdim = len(names)
    target = np.zeros((e, kdim))
    weight = np.zeros((e, kdim))
    if spec.targets:
        raw = np.tile(scale.descriptor_mean, (e, 1)).astype(np.float64)
        for name, sig in spec.targets.items():
            j = names.index(name)
            raw[:, j] = values(f"match.target.{name}", sig, t)
            w = spec.weights.get(name)
            weight[:, j] = 1.0 if w is None else values(f"match.weight.{name}", w, t)
        target = corpus.standardized_descriptors(scale.name, raw).astype(np.float64)
    takes = None if spec.takes is None else [corpus.take_index(n) for n in spec.takes]
    return MatchRequest(
        z=ev.z, frames=ev.frames,
        k=np.maximum(np.rint(values("match.k", spec.k, t)), 1).astype(np.int64),
        latent=values("match.latent", spec.latent, t), join=values("match.join", spec.join, t),
        taboo=values("match.taboo", spec.taboo, t),
        radius=np.full(e, np.inf) if spec.radius is None else values("match.radius", spec.radius, t),
        desc_target=target, desc_weight=weight, takes=takes, exact=ev.exact, exact_shift=ev.exact_shift,
        exact_dist=ev.exact_dist,
    )


#: Latents decoded per model call at most.
DECODE_BATCH = 256
#: Rows decoded per model call at least: batch size changes the kernels torch uses, and with
#: them the last bits. Measured on the default models (torch 2.13, CPU): from 12 rows on every
#: row's output is bit-identical whatever its position in the batch, the batch's size (up to
#: 256) and the other rows (tests/test_stream.py checks it). A live performance decodes its
#: few events per block in smaller calls, as small as
#: :meth:`corpus.model.GrainModel.invariant_rows` measures on the machine (1 on the AMD EPYC
#: of session 9, where padding one grain to 16 made a live block's decode 5x dearer). So an
#: event decodes to the same frames in a block of one event as in the whole render's batches.
DECODE_MIN_ROWS = 16


def _decode(model, z: np.ndarray, full: bool = True, least: int = DECODE_MIN_ROWS):
    """Decode ``z`` ``(E, D)`` in calls of ``least`` .. :data:`DECODE_BATCH` rows (fewer are
    padded with zero latents; ``full=False``: the model's joints only, see
    :meth:`corpus.model.GrainModel.decode`)."""
    e = z.shape[0]
    rest = e % DECODE_BATCH
    rows = e + (least - rest if 0 < rest < least else 0)
    padded = np.zeros((rows, z.shape[1]), np.float32)
    padded[:e] = z
    g = model.decode(padded, batch_size=DECODE_BATCH, full=full)  # calls of DECODE_BATCH rows, the last >= least
    return _slice_grains(g, 0, e)


def _keep(ev: VoiceEvents, mask: np.ndarray) -> None:
    ev.frames, ev.times, ev.gains, ev.windows, ev.z, ev.exact, ev.exact_shift, ev.exact_dist = (
        ev.frames[mask], ev.times[mask], ev.gains[mask], ev.windows[mask], ev.z[mask], ev.exact[mask],
        ev.exact_shift[mask], ev.exact_dist[mask])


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
    from engine.stream import StreamRender

    started = _time.perf_counter()
    stream = StreamRender(program, corpus, s, dur, controllers, keep_events=True)
    parts: dict[str, list] = {d.name: [] for d in program.dancers}
    bar = _progress(stream.num_frames, progress)
    while not stream.done:  # one block (RENDER_BLOCK frames each: memory stays bounded)
        before = stream.frame
        _, frames = stream.advance(RENDER_BLOCK)
        for name, f in frames.items():
            parts[name].append(f)
        bar.update(stream.frame - before)
    bar.close()
    dancers = {}
    for d in program.dancers:
        pos = np.concatenate([p for p, _ in parts[d.name]])
        rot = np.concatenate([r for _, r in parts[d.name]])
        dancers[d.name] = Motion(corpus.skeleton, float(program.fps), pos, rot, name=d.name)
    stats = stream.stats
    stats.frames = int(round(dur * program.fps))
    if stats.frames != stream.out:  # cannot happen: the timeline is rounded up
        raise AssertionError(f"rendered {stream.out} frames, needs {stats.frames}")
    stats.seconds = _time.perf_counter() - started
    voices = [_concat_events(evs) for evs in stream.events.values()]
    return RenderResult(dancers, stats, voices)


#: Timeline frames per block of the offline render: big enough that per-block overhead does not
#: count (a 10-minute score at 60 fps is one block), small enough to bound memory on long scores.
RENDER_BLOCK = 60 * 60 * 15


def _concat_events(evs: list[VoiceEvents]) -> VoiceEvents:
    if len(evs) == 1:
        return evs[0]
    out = VoiceEvents(evs[0].voice, *(np.concatenate([getattr(e, f) for e in evs])
                                      for f in ("frames", "times", "gains", "windows", "z", "exact",
                                                "exact_shift", "exact_dist")))
    if evs[0].grains is not None:
        out.grains = np.concatenate([e.grains for e in evs])
        out.grain_shift = np.concatenate([e.grain_shift for e in evs])
    return out


def make_live_source(score, corpus=None, seed: int | None = None):
    """The source ``gdance live`` plays: an :class:`engine.performance.Performance` of ``score``.

    Frames equal an offline render of the controller changes so far (the render is causal).
    In a real-time run it renders block by block in a child process of its own
    (:mod:`engine.render_process`), a few frames ahead of the frame the loop plays, and a
    controller change takes effect
    :data:`~engine.performance.LIVE_CONTROL_DELAY` frames after it arrives (2 frames, 40 ms at
    50 fps), which leaves the renderer time to re-render the frames the change reaches.
    """
    from engine.performance import LIVE_CONTROL_DELAY, Performance

    # In real time (Performance.start) it renders in a child process: engine.render_process.
    return Performance(score, corpus, seed, control_delay=LIVE_CONTROL_DELAY, process=True)
