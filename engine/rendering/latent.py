"""Latent targets: where in latent space each grain event of a voice aims.

A voice's source tree (:mod:`engine.score.program`) is evaluated at the voice's event times and
gives one latent vector per event, ``(E, D)``:

* ``follow take T a..b`` reads the take's latent trajectory -- the codes of its consecutive
  grains -- at take time ``a + integral of rate`` (linear between neighbouring grains);
* ``take T @ t`` is one grain's code; ``origin`` the zero vector;
* ``walk`` is a random walk (:func:`engine.rendering.navigate.random_walk`) around its origin, one step
  per event, step and limit evaluated per event, reflected at ``limit``;
* ``offset`` adds a vector, or a number along the diagonal (every dimension alike);
  ``interpolate``/``extrapolate`` mix two sources event by event;

Walk steps and limits and offsets are counted in the scale's latent unit
(:mod:`corpus.latent_units`: the median distance between consecutive grains of a take, given by
``LatentContext.unit``): ``step 1`` moves about one grain's move per event, ``offset 1`` moves the
trajectory one unit away along the diagonal (every dimension by ``unit / sqrt(D)``), and each
component of an offset vector is that many units along its dimension.
* a voice name reads that voice's targets at these times (its latest event at or before each
  time: causal, so a live performance equals its offline replay).

Follow sources also report where in which take they are (``TakePosition``), so that ``match``
can prefer the very grain the trajectory passes through (exact reconstruction).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from corpus.errors import GdanceError
from engine.rendering import navigate
from engine.score import program as P

__all__ = ["VoiceTrajectory", "LatentContext", "evaluate_source", "take_time", "signal_values"]


def signal_values(sig, times: np.ndarray, rng, controllers, state: dict | None = None) -> np.ndarray:
    """``sig`` evaluated at ``times`` as float64, with a recorded controller timeline
    (:class:`engine.rendering.controllers.ControllerTimeline`) bound to those times; mappings pass through.
    ``state``: see :mod:`engine.score.signals` (consecutive chunks of times continue each other)."""
    t = np.asarray(times, dtype=np.float64)
    if hasattr(controllers, "controllers"):  # an engine.rendering.controllers.ControllerTimeline
        controllers = controllers.controllers(t)
    return np.asarray(sig.evaluate(t, rng, controllers, state), dtype=np.float64)


@dataclass
class VoiceTrajectory:
    """The latent targets of a voice's events: ``times (E,)`` seconds, ``z (E, D)``."""

    times: np.ndarray
    z: np.ndarray

    def at(self, times: np.ndarray) -> np.ndarray:
        """Targets read at other ``times`` ``(M,)``: the latest event at or before each time
        (the origin, zeros, before the voice's first event). Holding, not interpolating toward
        the next event, keeps the render causal: a follower never depends on events still to come."""
        t = np.asarray(times, dtype=np.float64)
        idx = np.searchsorted(self.times, t, side="right") - 1
        if self.times.size == 0:
            return np.zeros((t.size, self.z.shape[1]))
        out = self.z[np.clip(idx, 0, self.times.size - 1)]
        if idx.size and idx[0] < 0:
            out = np.where((idx < 0)[:, None], 0.0, out)
        return out


@dataclass
class LatentContext:
    """What source evaluation needs from the corpus and the render.

    take_trajectory(take, scale) -> (grain start times (N,) seconds, latents (N, D)).
    point(take, time, scale) -> (D,) latent of the grain of ``take`` starting nearest ``time``.
    voices : targets of the voices computed so far, by qualified name.
    rngs : the voice's random streams, ``rngs(purpose) -> Generator`` (engine.rendering.offline.VoiceRandom);
        every random part of a source tree draws from its own stream, named by its place in the tree.
    controllers : MIDI controller values for signals.
    fps, num_frames : the timeline.
    states : ``states(purpose, signal) -> dict`` the signal state of each purpose (a render
        evaluating block by block keeps them; ``None``: every call starts afresh).
    carry : what source nodes carry from block to block, by path (follow: distance travelled;
        walk: position, velocity, acceleration); ``None``: a fresh dict.
    block : ``(a, b)`` the timeline frames of this block (``None``: the whole timeline); the
        event times are frames of it.
    unit : ``unit(scale) -> float`` the scale's latent unit (:mod:`corpus.latent_units`): walk
        steps and limits and offsets are counted in it (``None``: 1, raw latent distances).
    flock : ``flock(group, member, scale, times) -> (E, D)`` a group member's flock offsets at
        event times of this block, latent units (:mod:`engine.rendering.flock`); ``None``: 0.
    """

    take_trajectory: Callable[[str, str], tuple[np.ndarray, np.ndarray]]
    point: Callable[[str, float, str], np.ndarray]
    voices: dict[str, VoiceTrajectory]
    rngs: Callable[[str], np.random.Generator]
    controllers: object
    fps: float
    num_frames: int
    states: Callable[[str, object], dict] | None = None
    carry: dict | None = None
    block: tuple[int, int] | None = None
    unit: Callable[[str], float] | None = None
    flock: Callable[[str, int, str, np.ndarray], np.ndarray] | None = None

    def latent_unit(self, scale: str) -> float:
        """The latent distance one unit of ``scale`` is (1 without :attr:`unit`)."""
        return 1.0 if self.unit is None else float(self.unit(scale))

    def values(self, purpose: str, sig, times: np.ndarray) -> np.ndarray:
        """``sig`` at ``times``, drawing from the purpose's stream and continuing its state."""
        state = None if self.states is None else self.states(purpose, sig)
        return signal_values(sig, times, self.rngs(purpose), self.controllers, state)

    def carried(self, path: str) -> dict:
        if self.carry is None:
            self.carry = {}
        return self.carry.setdefault(path, {})


def take_time(src: P.FollowSource, times: np.ndarray, ctx: LatentContext, path: str = "source") -> np.ndarray:
    """Take time (seconds) a follow source is at, at each score time in ``times``.

    The rate signal is integrated on the frame grid from ``src.at`` (before it the source waits
    at ``start``); past ``end`` it holds, or wraps with ``loop``. ``times`` are frame times of
    the block (``ctx.block``); the distance travelled before the block is carried.
    """
    a, b = ctx.block if ctx.block is not None else (0, ctx.num_frames)
    grid = np.arange(a, b) / ctx.fps
    rate = ctx.values(path + ".rate", src.rate, grid)
    moving = (grid >= src.at).astype(np.float64)
    carry = ctx.carried(path)
    # travelled[f] = sum of the steps before frame f: one sequential sum across blocks.
    travelled = np.cumsum(np.concatenate([[carry.get("travelled", 0.0)], rate * moving / ctx.fps]))
    carry["travelled"] = float(travelled[-1])
    t = np.asarray(times, dtype=np.float64)
    frames = np.rint(t * ctx.fps).astype(np.int64)
    pos = src.start + travelled[np.clip(frames - a, 0, b - a)]
    span = src.end - src.start
    if src.loop and span > 0:
        return src.start + np.mod(pos - src.start, span)
    return np.clip(pos, min(src.start, src.end), max(src.start, src.end))


def evaluate_source(src: P.SourceSpec, times: np.ndarray, scale: str, ctx: LatentContext,
                    dim: int, path: str = "source") -> tuple[np.ndarray, tuple[str, np.ndarray, np.ndarray] | None]:
    """Latent targets ``(E, dim)`` of ``src`` at event ``times``; plus ``(take, take times,
    trajectory latents (E, dim))`` when the source follows a take, plainly or offset (used by
    ``match``: the take's grain at that time, played from there, *is* the trajectory's point,
    at the offset's distance from the target)."""
    t = np.asarray(times, dtype=np.float64)
    e = t.size
    if isinstance(src, P.FollowSource):
        starts, lat = ctx.take_trajectory(src.take, scale)
        tt = take_time(src, t, ctx, path)
        idx = np.interp(tt, starts, np.arange(len(starts), dtype=np.float64))
        z = navigate.sample_trajectory(lat, idx).reshape(e, dim)
        return z, (src.take, tt, z)
    if isinstance(src, P.PointSource):
        return np.broadcast_to(ctx.point(src.take, src.time, scale), (e, dim)).astype(np.float64), None
    if isinstance(src, P.OriginSource):
        return np.zeros((e, dim)), None
    if isinstance(src, P.VoiceSource):
        traj = ctx.voices.get(src.voice)
        if traj is None:  # the validator orders voices so this cannot happen for a checked score
            raise GdanceError(f"voice {src.voice!r} is followed before it is computed")
        if traj.z.shape[1] != dim:
            raise GdanceError(f"voice {src.voice!r} has {traj.z.shape[1]}-dimensional latents, "
                              f"this voice's scale {scale!r} needs {dim}: follow a voice of the same scale")
        # read late (an event exactly delay earlier counts, whatever the rounding of t - delay);
        # before the score's start, its first target holds
        return traj.at(np.maximum(t - src.delay + 1e-9, 0.0) if src.delay else t), None
    if isinstance(src, P.FlockSource):
        # A group member: the shared source plus the member's flock offset (an offset follow
        # keeps its followed take, as `offset` does, for match's exact grain).
        base, follow = evaluate_source(src.source, t, scale, ctx, dim, path + ".source")
        if ctx.flock is None or e == 0:
            return base, follow
        off = ctx.flock(src.group, src.member, scale, t) * ctx.latent_unit(scale)
        return base + off, follow
    if isinstance(src, P.OffsetSource):
        base, follow = evaluate_source(src.source, t, scale, ctx, dim, path + ".source")
        unit = ctx.latent_unit(scale)
        if isinstance(src.amount, tuple):
            if len(src.amount) != dim:
                raise GdanceError(f"offset vector has {len(src.amount)} values; scale {scale!r} latents have {dim}")
            amount = np.stack([ctx.values(f"{path}.amount{i}", a, t) for i, a in enumerate(src.amount)], axis=1) * unit
        else:  # along the diagonal: a length of amount units
            amount = ctx.values(path + ".amount", src.amount, t)[:, None] * (unit / np.sqrt(dim))
        return navigate.offset_trajectory(base, np.broadcast_to(amount, base.shape)), follow
    if isinstance(src, P.InterpolateSource):
        a, _ = evaluate_source(src.a, t, scale, ctx, dim, path + ".a")
        b, _ = evaluate_source(src.b, t, scale, ctx, dim, path + ".b")
        amount = ctx.values(path + ".t", src.t, t)
        return navigate.interpolate(a, b, amount).reshape(e, dim), None
    if isinstance(src, P.WalkSource):
        origin, _ = evaluate_source(src.origin, t, scale, ctx, dim, path + ".origin")
        if e == 0:
            return origin, None
        unit = ctx.latent_unit(scale)
        step = ctx.values(path + ".step", src.step, t) * unit
        limit = None if src.limit is None else ctx.values(path + ".limit", src.limit, t) * unit
        # The walk is an offset around the origin, which may itself move (a followed voice);
        # continued from the last block's position, velocity and acceleration.
        walk = navigate.random_walk_chunk(ctx.carried(path), e, step, ctx.rngs(path + ".walk"), dim,
                                          limit=limit, mode=src.smooth)
        return origin + walk, None
    raise TypeError(f"unknown latent source {type(src).__name__}")  # pragma: no cover
