"""The events of a voice as the renderer carries them, and the per-event parameters.

A :class:`VoiceEvents` holds one voice's events of a block after scheduling: onset frames and
times, gains, windows, latent targets, what a followed take passes through, and after
resolution the chosen corpus grains or the decoded ones. :class:`VoiceRandom` gives every voice
its own seeded random streams, one per purpose.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from corpus.errors import GdanceError
from corpus.latent_units import latent_units
from corpus.motion import Motion
from corpus.store import Corpus
from engine.rendering.resolve import MatchRequest
from engine.score import program as P
from engine.score import windows as W

__all__ = ["RenderStats", "RenderResult", "VoiceEvents", "VoiceRandom", "event_windows", "match_request",
           "keep_events", "concat_events"]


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


def event_windows(spec: P.WindowSpec, length: int, times: np.ndarray, ev) -> np.ndarray:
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
        radius=(np.full(e, np.inf) if spec.radius is None  # in latent units of the scale
                else values("match.radius", spec.radius, t) * latent_units(corpus)[scale.name]),
        desc_target=target, desc_weight=weight, takes=takes, exact=ev.exact, exact_shift=ev.exact_shift,
        exact_dist=ev.exact_dist,
    )


def keep_events(ev: VoiceEvents, mask: np.ndarray) -> None:
    """Keep the events where ``mask`` is true (every per-event array of ``ev`` in place)."""
    ev.frames, ev.times, ev.gains, ev.windows, ev.z, ev.exact, ev.exact_shift, ev.exact_dist = (
        ev.frames[mask], ev.times[mask], ev.gains[mask], ev.windows[mask], ev.z[mask], ev.exact[mask],
        ev.exact_shift[mask], ev.exact_dist[mask])


def concat_events(evs: list[VoiceEvents]) -> VoiceEvents:
    """One voice's events of several blocks as one."""
    if len(evs) == 1:
        return evs[0]
    out = VoiceEvents(evs[0].voice, *(np.concatenate([getattr(e, f) for e in evs])
                                      for f in ("frames", "times", "gains", "windows", "z", "exact",
                                                "exact_shift", "exact_dist")))
    if evs[0].grains is not None:
        out.grains = np.concatenate([e.grains for e in evs])
        out.grain_shift = np.concatenate([e.grain_shift for e in evs])
    return out
