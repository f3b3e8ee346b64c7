"""Parameter signals: every value a score can give a parameter, as a function of score time.

A :class:`Signal` is evaluated on an array of score times (seconds, one per grain event or per
frame) and returns one float64 value per time::

    values = signal.evaluate(times, rng, controllers)

* ``times``: 1-D array of score times in seconds. Signals that move on per grain event (random
  draws, sequences, drunk walks without ``every``) take one step per entry, so pass the event
  times of one stream, sorted.
* ``rng``: a ``numpy.random.Generator``; random signals draw only from it, so the same seed and
  the same calls give the same values. Deterministic signals ignore it.
* ``controllers``: the current MIDI controller values: ``None`` (every binding at its default),
  a mapping ``{(channel, cc): value}`` or a callable ``f(channel, cc) -> value | None`` with
  values 0..127 (a scalar, or an array shaped like ``times``); a missing value means the default.
* ``state``: optional dict. Pass the same dict to successive calls on consecutive chunks of
  times (a live engine evaluating event by event) and cumulative signals continue where they
  stopped: a drunk walk from its last position, a sequence from its next step, a per-span
  random value keeps the value it drew for a span. Without it every call starts afresh.
  :func:`assign_generators` gives each random node of a signal its own generator inside such a
  state, so that chunks draw exactly what one call draws even where random nodes are nested
  (the renderer does this for every signal it evaluates).

Units are already resolved: times in seconds, rates per second, angles in degrees.
:meth:`Signal.bounds` gives a static range (possibly infinite) used to check values before a
score runs, and :meth:`Signal.midi_bindings` lists the MIDI controllers a signal listens to.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

__all__ = [
    "Signal", "Const", "BinOp", "Neg", "Clip", "Round", "Curve", "Env", "Seq", "Uniform", "Gauss",
    "Brown", "Lfo", "Midi", "Music", "Delay", "Trig", "Controllers", "ramp", "as_times", "controller_value", "assign_generators",
]

Controllers = Union[None, Mapping, Callable[[int, int], Any]]
_INF = math.inf


def as_times(times) -> np.ndarray:
    """Times as a 1-D float64 array (a scalar becomes one time)."""
    t = np.asarray(times, dtype=np.float64)
    return t.reshape(1) if t.ndim == 0 else t.reshape(-1)


def _key(sig: "Signal") -> int:
    return id(sig)


@dataclass(frozen=True, eq=False)
class Signal:
    """Base class. Signals compare and hash by identity: each one owns its random state."""

    def evaluate(self, times, rng: np.random.Generator | None = None, controllers: Controllers = None,
                 state: dict | None = None) -> np.ndarray:
        """Values at ``times`` (seconds) as a float64 array of the same length."""
        return self._eval(as_times(times), rng, controllers, state)

    def _eval(self, t: np.ndarray, rng, controllers, state) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def bounds(self) -> tuple[float, float]:
        """The smallest and largest value this signal can take (may be infinite)."""
        return (-_INF, _INF)

    def children(self) -> tuple["Signal", ...]:
        return ()

    def midi_bindings(self) -> tuple["Midi", ...]:
        """Every MIDI binding inside this signal, in order, without repeats."""
        out: list[Midi] = []
        stack = [self]
        while stack:
            s = stack.pop()
            if isinstance(s, Midi) and s not in out:
                out.append(s)
            stack.extend(reversed(s.children()))
        return tuple(out)

    @property
    def is_constant(self) -> bool:
        return False

    @property
    def is_random(self) -> bool:
        return any(c.is_random for c in self.children())


def _need_rng(rng, what: str) -> np.random.Generator:
    if rng is None:
        raise ValueError(f"{what} is random: pass a numpy Generator as rng")
    return rng


def _node_rng(sig: Signal, rng, state: dict | None, what: str) -> np.random.Generator:
    """The generator ``sig`` draws from: its own one if :func:`assign_generators` gave it one
    in ``state``, else ``rng``."""
    if state is not None:
        own = state.get(_key(sig), {}).get("rng")
        if own is not None:
            return own
    return _need_rng(rng, what)


def draws_itself(sig: Signal) -> bool:
    """True for a signal that draws random numbers itself (not only through its children)."""
    if isinstance(sig, (Uniform, Gauss, Brown)):
        return True
    return isinstance(sig, Seq) and sig.order != "cycle" and len(sig.items) > 1


def assign_generators(sig: Signal, rng: np.random.Generator, state: dict) -> dict:
    """Give every random node of ``sig`` its own generator in ``state`` and return ``state``.

    The first random node in pre-order keeps ``rng`` itself (so a signal with one random node
    draws exactly as before); the ``n``-th further one gets a stream spawned from ``rng``'s
    seed sequence with ``n`` appended to its spawn key. With one generator per node, a signal
    evaluated in consecutive chunks (``state``) draws the same numbers as in one call, however
    its random nodes interleave their draws (a nested ``uniform(uniform(0, 1), 2)``, a ramp
    between two random levels).
    """
    seen: list[Signal] = []
    stack = [sig]
    while stack:
        s = stack.pop()
        if draws_itself(s) and s not in seen:
            seen.append(s)
        stack.extend(reversed(s.children()))
    ss = getattr(rng.bit_generator, "seed_seq", None)
    for n, s in enumerate(seen):
        if n == 0 or not isinstance(ss, np.random.SeedSequence):
            own = rng
        else:
            child = np.random.SeedSequence(entropy=ss.entropy, spawn_key=tuple(ss.spawn_key) + (n,))
            own = np.random.Generator(type(rng.bit_generator)(child))
        state.setdefault(_key(s), {})["rng"] = own
    return state


# ---- arithmetic ------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Const(Signal):
    value: float

    def _eval(self, t, rng, controllers, state):
        return np.full(t.shape, float(self.value))

    def bounds(self):
        return (float(self.value), float(self.value))

    @property
    def is_constant(self) -> bool:
        return True


def _mul_bounds(a, b):
    prods = []
    for x in a:
        for y in b:
            prods.append(0.0 if (x == 0 or y == 0) else x * y)
    return (min(prods), max(prods))


@dataclass(frozen=True, eq=False)
class BinOp(Signal):
    op: str  # + - * /
    left: Signal
    right: Signal

    def _eval(self, t, rng, controllers, state):
        a = self.left._eval(t, rng, controllers, state)
        b = self.right._eval(t, rng, controllers, state)
        if self.op == "+":
            return a + b
        if self.op == "-":
            return a - b
        if self.op == "*":
            return a * b
        with np.errstate(divide="ignore", invalid="ignore"):
            return a / b

    def bounds(self):
        a, b = self.left.bounds(), self.right.bounds()
        if self.op == "+":
            return (a[0] + b[0], a[1] + b[1])
        if self.op == "-":
            return (a[0] - b[1], a[1] - b[0])
        if self.op == "*":
            return _mul_bounds(a, b)
        if b[0] <= 0 <= b[1]:
            return (-_INF, _INF)
        return _mul_bounds(a, (1.0 / b[1], 1.0 / b[0]))

    def children(self):
        return (self.left, self.right)


@dataclass(frozen=True, eq=False)
class Neg(Signal):
    operand: Signal

    def _eval(self, t, rng, controllers, state):
        return -self.operand._eval(t, rng, controllers, state)

    def bounds(self):
        lo, hi = self.operand.bounds()
        return (-hi, -lo)

    def children(self):
        return (self.operand,)


@dataclass(frozen=True, eq=False)
class Clip(Signal):
    """Keeps a signal inside ``lo..hi`` (used where a random value could leave a parameter's range)."""

    operand: Signal
    lo: float
    hi: float

    def _eval(self, t, rng, controllers, state):
        return np.clip(self.operand._eval(t, rng, controllers, state), self.lo, self.hi)

    def bounds(self):
        lo, hi = self.operand.bounds()
        return (max(lo, self.lo), min(hi, self.hi))

    def children(self):
        return (self.operand,)


@dataclass(frozen=True, eq=False)
class Round(Signal):
    """Nearest whole number (for counts such as ``k``)."""

    operand: Signal

    def _eval(self, t, rng, controllers, state):
        return np.rint(self.operand._eval(t, rng, controllers, state))

    def bounds(self):
        lo, hi = self.operand.bounds()
        return (float(np.rint(lo)) if math.isfinite(lo) else lo, float(np.rint(hi)) if math.isfinite(hi) else hi)

    def children(self):
        return (self.operand,)


# ---- curves, ramps and envelopes ------------------------------------------------------------------

@dataclass(frozen=True)
class Curve:
    """The shape of a move from ``a`` to ``b`` as ``u`` goes 0 -> 1.

    * ``linear``: straight.
    * ``exp``: exponential. Between two non-zero values of the same sign it is geometric (each
      equal step in ``u`` multiplies by the same factor, like SuperCollider's ``exp`` warp);
      otherwise it bends with curvature 4 (slow start when growing, fast start when shrinking).
      ``exp(k)`` sets the curvature: ``(e^(k u) - 1) / (e^k - 1)``; ``k > 0`` starts slowly.
    * ``sine``: an S-curve, ``(1 - cos(pi u)) / 2``.
    * ``step``: holds ``a`` and jumps to ``b`` at the end; ``step(n)`` climbs in ``n`` equal stairs.
    """

    kind: str = "linear"
    param: float | None = None

    def apply(self, u: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        u = np.clip(u, 0.0, 1.0)
        a = np.broadcast_to(np.asarray(a, dtype=np.float64), u.shape)
        b = np.broadcast_to(np.asarray(b, dtype=np.float64), u.shape)
        if self.kind == "linear":
            return a + (b - a) * u
        if self.kind == "sine":
            return a + (b - a) * (0.5 - 0.5 * np.cos(np.pi * u))
        if self.kind == "step":
            n = 1 if self.param is None else max(1, int(round(self.param)))
            return a + (b - a) * (np.floor(u * n + 1e-12) / n)
        if self.kind == "exp":
            if self.param is not None:
                return a + (b - a) * _bend(u, float(self.param))
            out = np.empty(u.shape)
            geo = (a * b) > 0
            if geo.any():
                out[geo] = a[geo] * (b[geo] / a[geo]) ** u[geo]
            rest = ~geo
            if rest.any():
                k = np.where(np.abs(b[rest]) >= np.abs(a[rest]), 4.0, -4.0)
                out[rest] = a[rest] + (b[rest] - a[rest]) * _bend(u[rest], k)
            return out
        raise ValueError(f"unknown curve {self.kind!r}")


def _bend(u: np.ndarray, k) -> np.ndarray:
    """``(e^(k u) - 1) / (e^k - 1)``, linear where ``k`` is (nearly) 0."""
    k = np.broadcast_to(np.asarray(k, dtype=np.float64), u.shape)
    small = np.abs(k) < 1e-6
    ks = np.where(small, 1.0, k)
    return np.where(small, u, np.expm1(ks * u) / np.expm1(ks))


@dataclass(frozen=True, eq=False)
class Env(Signal):
    """Breakpoints ``level @ time`` joined by a curve; holds the first and last level outside.

    ``times`` are constant score times in seconds, non-decreasing; ``levels`` are signals.
    A ramp is an envelope of two points.
    """

    times: tuple[float, ...]
    levels: tuple[Signal, ...]
    curve: Curve = field(default_factory=Curve)

    def _eval(self, t, rng, controllers, state):
        bp = np.asarray(self.times, dtype=np.float64)
        levels = np.stack([lv._eval(t, rng, controllers, state) for lv in self.levels])  # (points, n)
        if len(bp) == 1:
            return levels[0]
        seg = np.clip(np.searchsorted(bp, t, side="right") - 1, 0, len(bp) - 2)
        t0, t1 = bp[seg], bp[seg + 1]
        width = t1 - t0
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(width > 0, (t - t0) / np.where(width > 0, width, 1.0), (t >= t1).astype(float))
        cols = np.arange(t.shape[0])
        return self.curve.apply(u, levels[seg, cols], levels[seg + 1, cols])

    def bounds(self):
        bs = [lv.bounds() for lv in self.levels]
        return (min(b[0] for b in bs), max(b[1] for b in bs))

    def children(self):
        return tuple(self.levels)


def ramp(start: Signal | float, end: Signal | float, t0: float, t1: float, curve: Curve | None = None) -> Env:
    """``start`` until ``t0``, then a curve to ``end`` at ``t1``, then ``end``."""
    wrap = lambda v: v if isinstance(v, Signal) else Const(float(v))  # noqa: E731
    return Env((float(t0), float(t1)), (wrap(start), wrap(end)), curve or Curve())


# ---- stepping: per event or per span of time -----------------------------------------------------

def _steps(sig: Signal, t: np.ndarray, every: float | None, state: dict | None) -> tuple[np.ndarray, int, dict]:
    """Step number of each time, how many steps must have been drawn, and this signal's state.

    Per event (``every`` None): steps count on from where the last call (with the same ``state``)
    stopped. Per span: step ``floor(t / every)``; every step from 0 to the largest is drawn in
    order, so the value of a span does not depend on which times were asked for.
    """
    st = {} if state is None else state.setdefault(_key(sig), {})
    if every is None:
        start = st.get("count", 0)
        st["count"] = start + t.shape[0]
        return start + np.arange(t.shape[0], dtype=np.int64), start + t.shape[0], st
    steps = np.floor(np.maximum(t, 0.0) / every).astype(np.int64)
    return steps, (int(steps.max()) + 1 if steps.size else 0), st


def _draws(st: dict, name: str, steps: np.ndarray, needed: int, per_event: bool,
           draw: Callable[[int], np.ndarray]) -> np.ndarray:
    """The random draw of each step: per event, fresh draws for this call's steps; per span, the
    stored draws of steps 0..needed-1 (extended as needed) picked by step number."""
    if per_event:
        return draw(steps.shape[0])
    have = st.get(name)
    if have is None:
        have = st[name] = draw(needed)
    elif needed > have.shape[0]:
        have = st[name] = np.concatenate([have, draw(needed - have.shape[0])])
    return have[steps]


@dataclass(frozen=True, eq=False)
class Seq(Signal):
    """One of ``items`` per step: in order (``cycle``), at random (``random``), or at random
    without the same item twice running (``norepeat``). ``every`` None: a step per event."""

    items: tuple[Signal, ...]
    order: str = "cycle"
    every: float | None = None

    def _eval(self, t, rng, controllers, state):
        m = len(self.items)
        steps, needed, st = _steps(self, t, self.every, state)
        per_event = self.every is None
        if self.order == "cycle" or m == 1:
            idx = steps % m
        elif self.order == "random":
            g = _node_rng(self, rng, state, "seq(order=random)")
            idx = _draws(st, "idx", steps, needed, per_event, lambda n: g.integers(0, m, n))
        else:  # norepeat: each index moves on by 1..m-1 places from the one before
            g = _node_rng(self, rng, state, "seq(order=norepeat)")
            if per_event:
                # The first index is drawn before the jumps, so chunks draw what one call draws.
                prev = st.get("last", None)
                first = g.integers(0, m) if prev is None and t.shape[0] else None
                jumps = 1 + g.integers(0, m - 1, t.shape[0])
                if first is not None:
                    jumps[0] = first
                    prev = 0
                elif prev is None:
                    prev = 0
                idx = (prev + np.cumsum(jumps)) % m
                if t.shape[0]:
                    st["last"] = int(idx[-1])
            else:
                def draw_path(n, st=st):
                    have = st.get("path")
                    prev = int(have[-1]) if have is not None and have.shape[0] else None
                    first = g.integers(0, m) if prev is None and n else None
                    jumps = 1 + g.integers(0, m - 1, n)
                    if first is not None:
                        jumps[0] = first
                        prev = 0
                    elif prev is None:
                        prev = 0
                    return (prev + np.cumsum(jumps)) % m
                idx = _draws(st, "path", steps, needed, False, draw_path)
        if all(it.is_constant for it in self.items):
            consts = np.array([it.value for it in self.items], dtype=np.float64)
            return consts[idx]
        vals = np.stack([it._eval(t, rng, controllers, state) for it in self.items])
        return vals[idx, np.arange(t.shape[0])]

    def bounds(self):
        bs = [it.bounds() for it in self.items]
        return (min(b[0] for b in bs), max(b[1] for b in bs))

    def children(self):
        return tuple(self.items)

    @property
    def is_random(self) -> bool:
        return (self.order != "cycle" and len(self.items) > 1) or super().is_random


# ---- random distributions -------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Uniform(Signal):
    """A uniform random value in ``lo..hi`` per step (white noise when per event)."""

    lo: Signal
    hi: Signal
    every: float | None = None

    def _eval(self, t, rng, controllers, state):
        g = _node_rng(self, rng, state, "uniform(...)")
        steps, needed, st = _steps(self, t, self.every, state)
        u = _draws(st, "u", steps, needed, self.every is None, g.random)
        lo = self.lo._eval(t, rng, controllers, state)
        hi = self.hi._eval(t, rng, controllers, state)
        return lo + (hi - lo) * u

    def bounds(self):
        a, b = self.lo.bounds(), self.hi.bounds()
        return (min(a[0], b[0]), max(a[1], b[1]))

    def children(self):
        return (self.lo, self.hi)

    @property
    def is_random(self) -> bool:
        return True


@dataclass(frozen=True, eq=False)
class Gauss(Signal):
    """A normal random value with ``mean`` and standard deviation ``deviation`` per step."""

    mean: Signal
    deviation: Signal
    every: float | None = None

    def _eval(self, t, rng, controllers, state):
        g = _node_rng(self, rng, state, "gauss(...)")
        steps, needed, st = _steps(self, t, self.every, state)
        z = _draws(st, "z", steps, needed, self.every is None, g.standard_normal)
        return self.mean._eval(t, rng, controllers, state) + self.deviation._eval(t, rng, controllers, state) * z

    def bounds(self):
        d = self.deviation.bounds()
        if d == (0.0, 0.0):
            return self.mean.bounds()
        return (-_INF, _INF)

    def children(self):
        return (self.mean, self.deviation)

    @property
    def is_random(self) -> bool:
        return True


def _fold(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Reflect ``x`` into ``[lo, hi]`` as a walk bouncing off both bounds would be."""
    w = hi - lo
    if w <= 0:
        return np.full(x.shape, lo)
    y = np.mod(x - lo, 2.0 * w)
    inside = (x >= lo) & (x <= hi)
    return np.where(inside, x, lo + w - np.abs(y - w))  # values already inside stay exact


@dataclass(frozen=True, eq=False)
class Brown(Signal):
    """A drunk walk inside constant bounds ``lo..hi``: each step adds a uniform random amount in
    ``-step..step``, reflecting off the bounds. Starts at ``start`` (default: the middle).

    Vectorized: the cumulative sum of the steps, folded into the bounds. That is a walk which,
    each time it bounces off a bound, also mirrors the direction of the moves after it; since
    the moves are symmetric this is the reflecting random walk, in distribution.
    """

    lo: float
    hi: float
    step: Signal
    start: float | None = None
    every: float | None = None

    def _eval(self, t, rng, controllers, state):
        g = _node_rng(self, rng, state, "brown(...)")
        steps, needed, st = _steps(self, t, self.every, state)
        start = (self.lo + self.hi) / 2 if self.start is None else self.start
        if self.every is None:
            # one uniform draw per event; the very first event sits at the start (its draw unused),
            # every later one has moved by step(t) * draw
            moves = self.step._eval(t, rng, controllers, state) * g.uniform(-1.0, 1.0, t.shape[0])
            x0 = st.get("x")
            if x0 is None and t.shape[0]:
                moves[0] = 0.0
            # accumulate from the previous position, adding one move at a time, so that a walk
            # evaluated in chunks (with `state`) gives exactly the numbers of one call
            path = np.cumsum(np.concatenate([[start if x0 is None else x0], moves]))[1:]
            if t.shape[0]:
                st["x"] = float(path[-1])
            return _fold(path, self.lo, self.hi)
        have = st.get("path", np.empty(0))
        if needed > have.shape[0]:
            first = have.shape[0]
            n_new = needed - first
            span_starts = (first + np.arange(n_new)) * self.every
            size = self.step._eval(span_starts, rng, controllers, state)
            moves = size * g.uniform(-1.0, 1.0, n_new)
            if first == 0:
                moves[0] = 0.0
                x0 = start
            else:
                x0 = float(have[-1])
            have = np.concatenate([have, np.cumsum(np.concatenate([[x0], moves]))[1:]])
            st["path"] = have
        return _fold(have[steps], self.lo, self.hi)

    def bounds(self):
        return (min(self.lo, self.hi), max(self.lo, self.hi))

    def children(self):
        return (self.step,)

    @property
    def is_random(self) -> bool:
        return True


# ---- oscillators and controllers ------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Lfo(Signal):
    """A periodic wave between ``lo`` and ``hi`` at ``rate`` cycles per second.

    Every shape starts at ``lo`` at phase 0 (``phase`` in cycles, 0..1): ``sine`` rises smoothly to
    ``hi`` at half a cycle, ``triangle`` linearly, ``saw`` rises across the whole cycle and drops,
    ``square`` holds ``lo`` for the first half and ``hi`` for the second.
    """

    shape: str
    rate: float
    lo: Signal
    hi: Signal
    phase: float = 0.0

    def _eval(self, t, rng, controllers, state):
        p = np.mod(self.rate * t + self.phase, 1.0)
        if self.shape == "sine":
            w = 0.5 - 0.5 * np.cos(2 * np.pi * p)
        elif self.shape == "triangle":
            w = 1.0 - np.abs(2.0 * p - 1.0)
        elif self.shape == "saw":
            w = p
        elif self.shape == "square":
            w = (p >= 0.5).astype(np.float64)
        else:
            raise ValueError(f"unknown lfo shape {self.shape!r}")
        lo = self.lo._eval(t, rng, controllers, state)
        hi = self.hi._eval(t, rng, controllers, state)
        return lo + (hi - lo) * w

    def bounds(self):
        a, b = self.lo.bounds(), self.hi.bounds()
        return (min(a[0], b[0]), max(a[1], b[1]))

    def children(self):
        return (self.lo, self.hi)


def controller_value(controllers: Controllers, channel: int, cc: int):
    """The current value (0..127, scalar or array) of a controller, or None if unknown."""
    if controllers is None:
        return None
    if isinstance(controllers, Mapping):
        return controllers.get((channel, cc))
    return controllers(channel, cc)


@dataclass(frozen=True, eq=False)
class Midi(Signal):
    """A MIDI control change mapped onto ``lo..hi``: 0 gives ``lo``, 127 gives ``hi``, along ``curve``.

    Until the controller has a value (``controllers`` has none for it, or NaN at the times before
    its first message) the signal is ``default`` (``lo`` if not given). ``channel`` is 1..16, ``cc`` 0..127.
    """

    channel: int
    cc: int
    lo: float
    hi: float
    curve: Curve = field(default_factory=Curve)
    default: float | None = None

    def _eval(self, t, rng, controllers, state):
        v = controller_value(controllers, self.channel, self.cc)
        default = self.lo if self.default is None else float(self.default)
        if v is None:
            return np.full(t.shape, default)
        v = np.broadcast_to(np.asarray(v, dtype=np.float64), t.shape)
        u = np.clip(np.nan_to_num(v, nan=0.0), 0.0, 127.0) / 127.0
        out = self.curve.apply(u, np.full(t.shape, self.lo), np.full(t.shape, self.hi))
        # NaN: no message yet at that time (a recorded timeline before the first one)
        return np.where(np.isnan(v), default, out)

    def bounds(self):
        vals = [self.lo, self.hi] + ([] if self.default is None else [float(self.default)])
        return (min(vals), max(vals))


@dataclass(frozen=True, eq=False)
class Music(Signal):
    """A feature of the score's music at score time ``t`` (the recording's time ``t + start``),
    mapped from its 0..1 onto ``lo..hi`` along ``curve``.

    ``analysis``: an :class:`engine.music.analysis.MusicAnalysis`; ``feature``: one of its
    features (``loudness``, ``brightness``, ...; 0 before the recording starts and after it
    ends) or ``"tempo"``, the beats per minute at ``t`` (not mapped: ``lo``/``hi`` unused).
    """

    analysis: Any
    feature: str
    start: float = 0.0
    lo: float = 0.0
    hi: float = 1.0
    curve: Curve = field(default_factory=Curve)

    def _eval(self, t, rng, controllers, state):
        if self.feature == "tempo":
            return self.analysis.tempo_at(t + self.start)
        u = self.analysis.feature(self.feature, t + self.start)
        return self.curve.apply(u, np.full(t.shape, self.lo), np.full(t.shape, self.hi))

    def bounds(self):
        if self.feature == "tempo":
            bpm = 60.0 / np.diff(self.analysis.beats)
            return (float(bpm.min()), float(bpm.max()))
        return (min(self.lo, self.hi), max(self.lo, self.hi))


# ---- time and angles -----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Delay(Signal):
    """``operand`` ``seconds`` later: the value at ``t`` is the operand's at ``t - seconds``.

    Shifted times are held inside the score, ``0 .. end`` (before the start the operand's first
    value holds; a negative delay reads ahead and holds the last value past the end). Controllers
    bound to the evaluated times (an object with ``at(times)``, as
    :meth:`engine.rendering.controllers.ControllerTimeline.controllers` returns) are read at the
    shifted times, so a delayed MIDI binding plays back what the controller did ``seconds`` ago.
    Signals that step per event (``every=event``) step at the same events: only time moves.
    """

    operand: Signal
    seconds: float
    end: float = _INF

    def _eval(self, t, rng, controllers, state):
        shifted = np.clip(t - self.seconds, 0.0, self.end)
        rebind = getattr(controllers, "at", None)
        if rebind is not None:
            controllers = rebind(shifted)
        return self.operand._eval(shifted, rng, controllers, state)

    def bounds(self):
        return self.operand.bounds()

    def children(self):
        return (self.operand,)


@dataclass(frozen=True, eq=False)
class Trig(Signal):
    """``cos`` or ``sin`` of an angle signal in degrees."""

    fn: str  # cos | sin
    operand: Signal

    def _eval(self, t, rng, controllers, state):
        r = np.radians(self.operand._eval(t, rng, controllers, state))
        return np.cos(r) if self.fn == "cos" else np.sin(r)

    def bounds(self):
        return (-1.0, 1.0)

    def children(self):
        return (self.operand,)
