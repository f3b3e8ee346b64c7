"""The mixer: windowed grains onto one dancer's timeline, order-independent, root carried along.

A dancer's timeline has ``T`` frames. It starts as a *base pose* (heading-free local joint
rotations and a root height, standing still). Each *grain event* puts a grain's per-frame
features (:mod:`corpus.grains`: heading-free rotations, root height, heading-frame root
velocity, yaw rate) onto the timeline from a start frame, with an *amount* per grain frame

    a = gain * window[lag]          (window values in [0, 1], gain >= 0)

The paper blends each grain in turn with ``SLERP(timeline, grain, a)``. With overlapping
grains that depends on the order of blending. Here every frame ``t`` is instead the
normalized weighted quaternion mean (per joint) of every grain frame that lands on ``t`` and of
the base pose:

    q(t) = normalize( b(t) * s_0 * base + sum_i a_i(t) * s_i * q_i(t) )

* ``s_i = +-1`` is chosen once per grain and joint (:func:`_align_events`): each grain goes on
  the hemisphere of the grain that started before it, so ``q`` and ``-q`` (the same rotation)
  do not cancel and, because the sign never changes within a grain, the mean stays continuous
  even where two grains are nearly opposite (a per-frame choice jumps there).
* The base weight ``b(t)`` is ``max(0, 1 - sum_i a_i(t))`` (``base_rule="remainder"``): the
  base fills whatever the grains leave. A single grain at
  amount ``a`` gives ``normalize((1 - a) base + a grain)``, the normalized-lerp twin of the
  paper's ``SLERP(base, grain, a)`` (identical at a = 0 and 1, within the nlerp error between);
  wherever the amounts add up to 1 or more (a grain at full amount, or Hann windows at hop
  L/2, which sum to ``1 + floor``) the base is hidden completely. ``base_rule="product"``
  uses ``prod_i (1 - a_i)``, the base's share in the paper's sequential SLERP; it also equals
  SLERP for one grain but leaks the base into covered regions (about a fifth of the weight
  mid-way between two Hann grains at hop L/2: 17 % measured, 22 degrees of error when
  re-mixing a real take), so dancers pulse towards the base pose twice per grain.

The default, ``base_rule="hold"``, uses that formula wherever the amounts add up to 1 or more
(the same bits as ``"remainder"``) and in the fade-in (until the timeline is first covered or
the first window peaks). Everywhere else -- the gaps and thin overlaps of a sparse voice -- the
frame is the *held mix* (:func:`_held`): every grain started so far on its current frame (its
last frame once it has ended, its root velocity and yaw rate easing out over
:data:`HOLD_EASE_S`), weighted by its gain less the gains of the grains that started after it,
and the base pose by 1 less every started grain's gain, so a grain at gain 1 takes the dancer
over and one at 0.3 blends 30 % into what was there. The held mix changes only where a grain
enters; those jumps, and the switches between covered and held frames, are inertialized
(:func:`_inertialize`, game motion matching's transitions): the frame where the mix jumps
still continues the frame before, and the difference decays to nothing over
:data:`HOLD_BLEND_S`. Only the past is used, so a block renderer gets the same frames.

The rules are symmetric functions of the set of contributions (the held mix orders grains by
start frame, ties by the canonical order below), so the result does not depend on the order
of the events. To make it *byte*-identical too, every floating-point sum runs
in one canonical order: events are grouped by grain length (ascending), sorted by start frame,
and events with the same start are ordered by their bytes (gain, window, first frame, then a
digest of everything), so only truly identical events, which are interchangeable, stay
unordered.

The root is blended with the same normalized weights: heights (the base contributes its
height), heading-frame velocities and yaw rates (the base stands still: 0). The blended
velocities are then integrated *once* over the whole timeline from the dancer's placement
(:meth:`Mix.to_motion` via :func:`corpus.grains.features_to_motion`), so the dancer travels
and turns continuously: no grain ever resets the position, and a seam between grains is at
most a change of velocity, never a jump of position.

Everything is vectorized over events x frames x joints; see :func:`mix` for the algorithm.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from corpus import quat
from corpus.grains import Features, Grains, features_to_motion
from corpus.motion import Motion, Skeleton
from engine.rendering.kernels import csr_matmul  # scipy.sparse's product, without its import

__all__ = ["BasePose", "GrainEvent", "GrainBatch", "Mix", "mix", "batches_from_events", "BASE_RULES"]

#: Accepted values of ``mix(..., base_rule=...)``.
BASE_RULES = ("remainder", "product", "hold")

@dataclass(frozen=True)
class BasePose:
    """The pose a timeline starts from (shown wherever grains do not cover it).

    rotations : ``(J, 4)`` heading-free local joint rotations (w, x, y, z), as in
        :class:`corpus.grains.Features` (the root's entry holds only tilt and roll).
    height : root height in file units (Y up).
    """

    rotations: np.ndarray
    height: float

    def __post_init__(self) -> None:
        r = np.asarray(self.rotations, dtype=np.float32)
        if r.ndim != 2 or r.shape[1] != 4 or r.shape[0] < 1:
            raise ValueError(f"base pose rotations must have shape (J, 4), got {r.shape}")
        if not np.all(np.isfinite(r)) or not np.isfinite(self.height):
            raise ValueError("base pose must be finite")
        object.__setattr__(self, "rotations", quat.normalize(r))
        object.__setattr__(self, "height", float(self.height))

    @property
    def num_joints(self) -> int:
        return self.rotations.shape[0]

    @classmethod
    def from_features(cls, features: Features, frame: int = 0) -> "BasePose":
        """The pose of one frame of a take's features (e.g. its first frame)."""
        return cls(features.rotations[frame], float(features.root_height[frame]))

    @classmethod
    def mean(cls, rotations: Sequence[np.ndarray], heights: Sequence[float], weights: Sequence[float]) -> BasePose:
        """The weighted mean of several poses ``(J, 4)`` (each joint on the first pose's
        hemisphere, then normalized) and heights; one pose is returned as it is."""
        if len(rotations) == 1:
            return cls(rotations[0], heights[0])
        q = np.stack([np.asarray(r, np.float64) for r in rotations])
        w = np.asarray(weights, np.float64)
        if not np.all(w >= 0) or w.sum() <= 0:
            raise ValueError("base pose weights must be >= 0 and not all 0")
        sign = np.where(np.sum(q * q[:1], axis=-1, keepdims=True) < 0, -1.0, 1.0)
        mean = np.einsum("k,kjc->jc", w, sign * q)
        return cls(quat.normalize(mean).astype(np.float32), float(np.dot(w, heights) / w.sum()))

    @classmethod
    def rest(cls, num_joints: int, height: float) -> "BasePose":
        """The skeleton's rest pose (every rotation identity) at root ``height``."""
        return cls(quat.identity((num_joints,)), height)


@dataclass
class GrainEvent:
    """One grain placed on the timeline.

    start : timeline frame of the grain's frame 0; may be negative or run past the end (the
        frames outside the timeline are dropped).
    rotations : ``(L, J, 4)`` heading-free local rotations (unit quaternions).
    root_height : ``(L,)``; root_velocity : ``(L, 3)`` heading frame, units/s; yaw_rate :
        ``(L,)`` rad/s -- the fields of :class:`corpus.grains.Features`.
    window : ``(L,)`` amounts in [0, 1] (:func:`engine.score.windows.window`).
    gain : scales the window, ``>= 0`` (a voice weight). Amounts above 1 are allowed and weigh
        the grain more against other grains; they hide the base like an amount of 1.
    """

    start: int
    rotations: np.ndarray
    root_height: np.ndarray
    root_velocity: np.ndarray
    yaw_rate: np.ndarray
    window: np.ndarray
    gain: float = 1.0

    @property
    def length(self) -> int:
        return int(np.shape(self.rotations)[0])


@dataclass
class GrainBatch:
    """``E`` grain events of one length ``L``, stacked (the fast path: no per-event objects).

    starts : ``(E,)`` int timeline start frames.
    rotations : ``(E, L, J, 4)``; root_height : ``(E, L)``; root_velocity : ``(E, L, 3)``;
        yaw_rate : ``(E, L)``.
    windows : ``(L,)`` shared by all events, or ``(E, L)``.
    gains : scalar or ``(E,)``.
    See :class:`GrainEvent` for units and ranges.
    """

    starts: np.ndarray
    rotations: np.ndarray
    root_height: np.ndarray
    root_velocity: np.ndarray
    yaw_rate: np.ndarray
    windows: np.ndarray
    gains: np.ndarray | float = 1.0

    @classmethod
    def from_grains(cls, grains: Grains, starts: np.ndarray, window: np.ndarray,
                    gains: np.ndarray | float = 1.0, select: np.ndarray | None = None) -> "GrainBatch":
        """Events from a grain table: grain ``select[i]`` (default ``i``) starts at ``starts[i]``.

        ``window`` is ``(L,)`` or ``(E, L)``. With ``select`` the grain arrays are gathered
        (one copy); without it they are used as they are.
        """
        if select is None:
            rot, h, v, y = grains.rotations, grains.root_height, grains.root_velocity, grains.yaw_rate
        else:
            sel = np.asarray(select, dtype=np.int64)
            rot, h, v, y = (grains.rotations[sel], grains.root_height[sel],
                            grains.root_velocity[sel], grains.yaw_rate[sel])
        return cls(np.asarray(starts), rot, h, v, y, np.asarray(window), gains)

    @property
    def length(self) -> int:
        return int(np.shape(self.rotations)[1])

    def __len__(self) -> int:
        return int(np.shape(self.rotations)[0])


@dataclass
class Mix:
    """The mixed features of one dancer's timeline (``T`` frames).

    rotations : ``(T, J, 4)`` float32 heading-free local rotations, continuous along time.
    root_height : ``(T,)``; root_velocity : ``(T, 3)`` heading frame, units/s;
    yaw_rate : ``(T,)`` rad/s -- all float32, the fields of :class:`corpus.grains.Features`.
    weight : ``(T,)`` float32 sum of the grain amounts at each frame (0: only the base).
    base_weight : ``(T,)`` float32 share of the base pose in each frame, in [0, 1]
        (1 where no grain lands, 0 where grains hide it).
    fps : frames per second.
    """

    rotations: np.ndarray
    root_height: np.ndarray
    root_velocity: np.ndarray
    yaw_rate: np.ndarray
    weight: np.ndarray
    base_weight: np.ndarray
    fps: float

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    def features(self) -> Features:
        """The mix as :class:`corpus.grains.Features` (arrays shared, not copied)."""
        return Features(self.rotations, self.root_height, self.root_velocity, self.yaw_rate, self.fps)

    def to_motion(self, skeleton: Skeleton, x: float = 0.0, z: float = 0.0, facing: float = 0.0,
                  name: str = "") -> Motion:
        """The dancer as a :class:`corpus.Motion`, placed on the floor.

        The root path is integrated once over the whole timeline from ``(x, height[0], z)``
        with initial heading ``facing`` (radians about +Y; 0 faces +Z), and the heading is
        put back onto the root rotation. ``skeleton`` must have the mix's joint count.
        """
        j = self.rotations.shape[1]
        if skeleton.num_joints != j:
            raise ValueError(f"skeleton has {skeleton.num_joints} joints, the mix {j}")
        template = Motion(skeleton, self.fps, np.zeros((0, 3)), np.zeros((0, j, 4)), name=name)
        h0 = float(self.root_height[0]) if self.num_frames else 0.0
        return features_to_motion(self.features(), template, np.array([x, h0, z]), facing)


# --- input handling -----------------------------------------------------------------------
def batches_from_events(events: Iterable[GrainEvent]) -> list[GrainBatch]:
    """Stack single events into one :class:`GrainBatch` per grain length (ascending length)."""
    by_len: dict[int, list[GrainEvent]] = {}
    for k, ev in enumerate(events):
        if not isinstance(ev, GrainEvent):
            raise TypeError(f"event {k}: expected a GrainEvent, got {type(ev).__name__}")
        by_len.setdefault(ev.length, []).append(ev)
    out = []
    for length in sorted(by_len):
        evs = by_len[length]
        try:
            out.append(GrainBatch(
                starts=np.array([e.start for e in evs]),
                rotations=np.stack([np.asarray(e.rotations, np.float32) for e in evs]),
                root_height=np.stack([np.asarray(e.root_height, np.float32) for e in evs]),
                root_velocity=np.stack([np.asarray(e.root_velocity, np.float32) for e in evs]),
                yaw_rate=np.stack([np.asarray(e.yaw_rate, np.float32) for e in evs]),
                windows=np.stack([np.asarray(e.window, np.float32) for e in evs]),
                gains=np.array([e.gain for e in evs], dtype=np.float64),
            ))
        except ValueError as err:  # ragged fields inside one length group
            raise ValueError(f"events of length {length} have inconsistent field shapes: {err}") from None
    return out


@dataclass
class _Batch:
    """A validated batch in canonical event order (arrays of the caller are not copied)."""

    length: int
    starts: np.ndarray     # (E,) int64, original order
    rot: np.ndarray        # (E * L, J * 4) float32 rows: event-major, lag-minor, original order
    height: np.ndarray     # (E, L) float32
    vel: np.ndarray        # (E, L, 3) float32
    yaw: np.ndarray        # (E, L) float32
    amount: np.ndarray     # (E, L) float64
    order: np.ndarray      # (E,) canonical rank -> original event index
    gain: np.ndarray | None = None   # (E,) float64 gain capped at 1 (what a held event weighs)
    gamma: np.ndarray | None = None  # (E,) float64 running capped gain sum (:func:`_gain_budget`)


def _check_batch(k: int, b: GrainBatch, num_joints: int) -> tuple:
    where = f"grain batch {k}"
    rot = np.asarray(b.rotations)
    if rot.ndim != 4 or rot.shape[3] != 4:
        raise ValueError(f"{where}: rotations must have shape (E, L, J, 4), got {rot.shape}")
    e, length, j, _ = rot.shape
    if j != num_joints:
        raise ValueError(f"{where}: grains have {j} joints, the base pose {num_joints}")
    starts = np.asarray(b.starts)
    if starts.shape != (e,):
        raise ValueError(f"{where}: starts must have shape ({e},), got {starts.shape}")
    if e and not np.issubdtype(starts.dtype, np.integer):
        if not (np.issubdtype(starts.dtype, np.floating) and np.all(starts == np.round(starts))):
            raise ValueError(f"{where}: start frames must be whole numbers")
    fields = {}
    for name, shape in (("root_height", (e, length)), ("root_velocity", (e, length, 3)), ("yaw_rate", (e, length))):
        a = np.asarray(getattr(b, name), dtype=np.float32)
        if a.shape != shape:
            raise ValueError(f"{where}: {name} must have shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: {name} has non-finite values (event {int(np.argwhere(~np.isfinite(a))[0, 0])})")
        fields[name] = a
    win = np.asarray(b.windows, dtype=np.float64)
    if win.shape not in ((length,), (e, length)):
        raise ValueError(f"{where}: windows must have shape ({length},) or ({e}, {length}), got {win.shape}")
    if not np.all((win >= 0) & (win <= 1)):  # also rejects NaN
        raise ValueError(f"{where}: window values must be in [0, 1]")
    gains = np.broadcast_to(np.asarray(b.gains, dtype=np.float64), (e,)) if np.ndim(b.gains) == 0 \
        else np.asarray(b.gains, dtype=np.float64)
    if gains.shape != (e,):
        raise ValueError(f"{where}: gains must be a number or have shape ({e},), got {gains.shape}")
    if not np.all(np.isfinite(gains) & (gains >= 0)):
        raise ValueError(f"{where}: gains must be finite and >= 0")
    return rot, starts.astype(np.int64), fields, win, gains


def _digest(parts: Sequence[np.ndarray]) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for p in parts:
        h.update(np.ascontiguousarray(p).tobytes())
    return h.digest()


def _byte_keys(parts: Sequence[np.ndarray]) -> np.ndarray:
    """One opaque byte string per row of the ``(n, ...)`` arrays in ``parts``, as a void array."""
    rows = [np.ascontiguousarray(p).reshape(p.shape[0], -1).view(np.uint8) for p in parts]
    b = np.ascontiguousarray(np.concatenate(rows, axis=1))
    return b.view(np.dtype((np.void, b.shape[1]))).ravel()


def _canonical_order(starts: np.ndarray, rot, fields, win, gains) -> np.ndarray:
    """Event indices in a canonical order that depends only on the events' contents.

    Sorted by start frame. Events sharing a start are ordered by the bytes of their gain,
    window and first frame (one vectorized sort of byte strings); any still tied are ordered
    by a digest of all their bytes. Events that remain tied are identical, so their order
    cannot change any sum.
    """
    order = np.argsort(starts, kind="stable")
    s = starts[order]
    if s.size < 2:
        return order
    dup = np.zeros(s.size, dtype=bool)
    same = s[1:] == s[:-1]
    dup[1:] |= same
    dup[:-1] |= same
    if not dup.any():
        return order
    tied = order[dup]  # by start; now order each run of equal starts by content
    big_endian_start = (starts[tied] ^ np.int64(-2 ** 63)).astype(">i8")  # byte order == numeric order
    win_rows = win[tied] if win.ndim == 2 else np.zeros((tied.size, 0))
    keys = _byte_keys([big_endian_start, gains[tied], win_rows, rot[tied, 0], fields["root_height"][tied, :1],
                       fields["root_velocity"][tied, 0], fields["yaw_rate"][tied, :1]])
    sub = np.argsort(keys, kind="stable")
    tied, keys = tied[sub], keys[sub]
    eq = np.flatnonzero(keys[1:] == keys[:-1])
    if eq.size:  # equal starts, gains, windows and first frames: compare everything
        runs = np.split(np.arange(tied.size), np.flatnonzero(keys[1:] != keys[:-1]) + 1)
        for run in runs:
            if run.size > 1:
                idx = tied[run]
                digests = [_digest([rot[i], fields["root_height"][i], fields["root_velocity"][i],
                                    fields["yaw_rate"][i]]) for i in idx]
                tied[run] = idx[sorted(range(idx.size), key=lambda n: digests[n])]
    order[dup] = tied
    return order


def _prepare(batches: Sequence[GrainBatch], num_joints: int, chain=None, budget: dict | None = None) -> list[_Batch]:
    by_len: dict[int, list[tuple]] = {}
    for k, b in enumerate(batches):
        if not isinstance(b, GrainBatch):
            raise TypeError(f"grain batch {k}: expected a GrainBatch, got {type(b).__name__}"
                            " (use batches_from_events for GrainEvent lists)")
        checked = _check_batch(k, b, num_joints)
        if checked[0].shape[0]:
            by_len.setdefault(checked[0].shape[1], []).append(checked)
    out = []
    for length in sorted(by_len):
        group = by_len[length]
        if len(group) == 1:
            rot, starts, fields, win, gains = group[0]
        else:  # same length from several batches: one batch (order is canonicalized below)
            rot = np.concatenate([g[0] for g in group])
            starts = np.concatenate([g[1] for g in group])
            fields = {n: np.concatenate([g[2][n] for g in group]) for n in group[0][2]}
            win = np.concatenate([np.broadcast_to(g[3], (g[0].shape[0], length)) for g in group])
            gains = np.concatenate([g[4] for g in group])
        e = rot.shape[0]
        amount = gains[:, None] * np.broadcast_to(win, (e, length))
        rows = np.ascontiguousarray(rot, dtype=np.float32).reshape(e * length, num_joints * 4)
        order = _canonical_order(starts, rot, fields, win, gains)
        out.append(_Batch(length, starts, rows, fields["root_height"], fields["root_velocity"],
                          fields["yaw_rate"], amount, order, np.minimum(gains, 1.0)))
    _align_events(out, num_joints, chain)
    _gain_budget(out, {} if budget is None else budget)
    return out


def _align_events(batches: list[_Batch], num_joints: int, carry: dict | None = None) -> None:
    """Put every grain, as a whole, on the hemisphere of the grain that started before it.

    ``q`` and ``-q`` are the same rotation, but a weighted mean needs all contributions on one
    side. Choosing the side frame by frame (against each frame's strongest contribution) makes
    the mean jump wherever two grains are about 180 degrees apart and their dot product
    crosses 0 -- measured on the duet: single-frame hand jumps of 115 and 177 degrees. Here
    the side is chosen once per (event, joint): events in canonical order (start frame, then
    length, then rank) form a chain, each event's first frame compared with the previous
    event's frame at that time (or its last frame), and the signs are the running product
    along the chain (one vectorized cumprod). Every grain is first made continuous in time
    (as :func:`corpus.grains.canonical_hemisphere` leaves corpus grains), so each contribution -- and so the mean --
    is continuous; the worst case, two grains far apart, blends the long way but never jumps.
    Rows are replaced by signed copies (the caller's arrays are not modified).

    ``carry`` (a dict, updated in place) continues the chain across calls: it holds the last
    event's start, length, continuous rotations and sign, so events added block by block
    (each block's events starting after all earlier ones) get the signs of one call.
    """
    if not batches:
        return
    j = num_joints
    for b in batches:  # each grain continuous along its own frames (inputs may mix signs)
        if b.length > 1:
            r = b.rot.reshape(-1, b.length, j, 4)
            if np.any(np.einsum("elsc,elsc->els", r[:, 1:], r[:, :-1]) < 0):
                b.rot = quat.make_continuous(r, axis=1).reshape(b.rot.shape)
    starts = np.concatenate([b.starts[b.order] for b in batches])
    length = np.concatenate([np.full(b.order.size, b.length) for b in batches])
    which = np.concatenate([np.full(b.order.size, bi) for bi, b in enumerate(batches)])
    event = np.concatenate([b.order for b in batches])
    chain = np.lexsort((np.arange(starts.size), starts))  # stable by start: batch, then rank, break ties
    starts, length, which, event = starts[chain], length[chain], which[chain], event[chain]

    def frame(k: np.ndarray, lag: np.ndarray) -> np.ndarray:
        out = np.empty((k.size, j, 4), np.float32)
        for bi, b in enumerate(batches):
            sel = np.flatnonzero(which[k] == bi)
            out[sel] = b.rot[event[k[sel]] * b.length + lag[sel]].reshape(-1, j, 4)
        return out

    n = starts.size
    sign = np.ones((n, j), np.float32)
    first = np.ones(j, np.int8)
    if carry is not None and n and "rot" in carry:
        lag0 = min(int(starts[0] - carry["start"]), int(carry["length"]) - 1)
        dot0 = np.einsum("kjc,kjc->kj", frame(np.zeros(1, np.int64), np.zeros(1, np.int64)), carry["rot"][lag0][None])
        first = (carry["sign"] * np.where(dot0[0] < 0, -1, 1)).astype(np.int8)
        sign[0] = first
    if n > 1:
        cur = np.arange(1, n)
        prev = cur - 1
        lag = np.minimum(starts[cur] - starts[prev], length[prev] - 1)
        dot = np.einsum("kjc,kjc->kj", frame(cur, np.zeros(n - 1, np.int64)), frame(prev, lag))
        sign[1:] = first * np.cumprod(np.where(dot < 0, -1, 1), axis=0, dtype=np.int8)
    if carry is not None and n:
        lb = batches[int(which[-1])]
        le = int(event[-1])
        carry["rot"] = lb.rot[le * lb.length:(le + 1) * lb.length].reshape(lb.length, j, 4).copy()
        carry["start"], carry["length"] = int(starts[-1]), int(lb.length)
        carry["sign"] = sign[-1].astype(np.int8)
    for bi, b in enumerate(batches):
        sel = np.flatnonzero(which == bi)
        if np.all(sign[sel] > 0):
            continue
        per_event = np.ones((b.order.size, j), np.float32)
        per_event[event[sel]] = sign[sel]
        b.rot = (b.rot.reshape(-1, b.length, j, 4) * per_event[:, None, :, None]).reshape(b.rot.shape)


# --- the mixer ----------------------------------------------------------------------------
def mix(num_frames: int, base: BasePose, batches: Sequence[GrainBatch], fps: float,
        base_rule: str = "hold") -> Mix:
    """Mix grain events onto a timeline of ``num_frames`` frames (see the module docstring).

    Parameters
    ----------
    num_frames : timeline length ``T >= 0``.
    base : the pose shown where grains leave room (:class:`BasePose`, ``J`` joints).
    batches : :class:`GrainBatch` es (any number, any lengths, any order; use
        :func:`batches_from_events` for a list of :class:`GrainEvent`). Grain frames before
        frame 0 or after ``T - 1`` are dropped; frames with amount 0 contribute nothing.
    fps : frame rate of the timeline (stored in the result; velocities are per second).
    base_rule : what fills the frames the grains leave room in. ``"hold"`` (default): the
        remainder ``max(0, 1 - sum a)`` goes to the grains held on (:func:`_held`; the base
        pose only before the first grains), and the jumps where grains enter or leave a thinly
        covered stretch are inertialized (:func:`_inertialize`). ``"remainder"``: the base
        pose takes the remainder. ``"product"``: the base pose takes ``prod (1 - min(a, 1))``,
        the paper's sequential-SLERP share. Where the amounts add up to 1 or more the three
        give the same bits.

    Returns
    -------
    :class:`Mix`. The result is byte-identical for any order or batching of the same events.

    Algorithm (no loop over frames): for every batch, the (event, lag) pairs that land on the
    timeline form a sparse ``T x (E L)`` matrix of amounts whose rows are in canonical order;
    one sparse-dense product per batch sums ``a * q`` over all contributions at once, after
    :func:`_align_events` has signed each grain once (a cumulative product along the events).
    The frame's strongest contribution (``np.maximum.at``) is the fallback where contributions
    cancel. Root fields are summed with ``np.bincount`` in the same canonical order.
    Input quaternions must be unit length (norms within 6 % of 1 are handled exactly).
    """
    if base_rule not in BASE_RULES:
        raise ValueError(f"base_rule must be one of {', '.join(BASE_RULES)}, got {base_rule!r}")
    if not isinstance(base, BasePose):
        raise TypeError(f"base must be a BasePose, got {type(base).__name__}")
    if isinstance(num_frames, bool) or int(num_frames) != num_frames or num_frames < 0:
        raise ValueError(f"num_frames must be a whole number >= 0, got {num_frames!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    t_len = int(num_frames)
    j = base.num_joints
    prepared = _prepare(batches, j)
    hold = None
    if base_rule == "hold":
        chain = _hold_chain(prepared)
        hold = {"t0": 0, "budget": {"starts": chain.starts, "gamma": chain.gamma, "before": 0.0}, "offsets": {}}
    return _mix_prepared(t_len, base, prepared, fps, base_rule, None, batches, hold)


def _mix_prepared(t_len: int, base: BasePose, prepared: list[_Batch], fps: float, base_rule: str,
                  continuity: dict | None, batches=(), hold: dict | None = None) -> Mix:
    """:func:`mix` of validated, signed batches; ``continuity`` (a dict, updated in place)
    carries the last frame's raw rotations and sign flips from the previous block. ``hold``
    (``base_rule="hold"``): ``t0``, the block's first frame on the timeline; ``budget``, the
    start frames (relative to the block) and running gain sums of the events so far
    (:func:`_budget_at`); ``offsets``, the edges still decaying (updated in place)."""
    j = base.num_joints

    # Flat contributions in canonical order: batches by length, events by rank, lags ascending.
    frames_l, amount_l, col_l, batch_l, height_l, vel_l, yaw_l = [], [], [], [], [], [], []
    for bi, b in enumerate(prepared):
        o = b.order
        fr = b.starts[o][:, None] + np.arange(b.length)
        am = b.amount[o]
        keep = (fr >= 0) & (fr < t_len) & (am > 0)
        col = (o[:, None] * b.length + np.arange(b.length))
        frames_l.append(fr[keep])
        amount_l.append(am[keep])
        col_l.append(col[keep])
        batch_l.append(np.full(int(keep.sum()), bi, dtype=np.int64))
        height_l.append(b.height[o][keep])
        vel_l.append(b.vel[o][keep])
        yaw_l.append(b.yaw[o][keep])
    if prepared:
        frames = np.concatenate(frames_l)
        amount = np.concatenate(amount_l)
        cols = np.concatenate(col_l)
        bidx = np.concatenate(batch_l)
    else:
        frames = np.zeros(0, np.int64)
        amount = np.zeros(0)
        cols = np.zeros(0, np.int64)
        bidx = np.zeros(0, np.int64)
    k_total = frames.size

    # Frame weights: total amount, base weight, normalizer.
    coverage = np.bincount(frames, weights=amount, minlength=t_len)
    if base_rule != "product":  # remainder and hold
        base_w = np.maximum(0.0, 1.0 - coverage)
    else:
        with np.errstate(divide="ignore"):
            logs = np.log1p(-np.minimum(amount, 1.0))
        base_w = np.exp(np.bincount(frames, weights=logs, minlength=t_len))
    total = base_w + coverage  # > 0 everywhere: base_w is 1 where coverage is 0

    # Reference contribution per frame: largest amount, ties to the canonically first one.
    maxa = np.zeros(t_len)
    np.maximum.at(maxa, frames, amount)
    cand = np.flatnonzero(amount == maxa[frames])
    best = np.full(t_len, k_total, dtype=np.int64)
    np.minimum.at(best, frames[cand], cand)
    ref = np.broadcast_to(base.rotations.reshape(1, j * 4), (t_len, j * 4)).copy()
    ref_frames = np.flatnonzero(best < k_total)
    for bi, b in enumerate(prepared):
        sel = ref_frames[bidx[best[ref_frames]] == bi]
        ref[sel] = b.rot[cols[best[sel]]]

    # Sum of a * q over all contributions: one sparse (T x E L) @ dense (E L x 4 J) per batch.
    acc = np.zeros((t_len, j * 4), dtype=np.float32)
    start = 0
    for bi, b in enumerate(prepared):
        n = len(frames_l[bi])
        fr, am, cl = frames[start:start + n], amount[start:start + n], cols[start:start + n]
        start += n
        if n == 0:
            continue
        srt = np.argsort(fr, kind="stable")  # rows by frame; canonical order kept within a frame
        indptr = np.concatenate([[0], np.cumsum(np.bincount(fr, minlength=t_len))])
        acc += csr_matmul(am[srt].astype(np.float32), cl[srt], indptr, (t_len, b.rot.shape[0]), b.rot)

    acc = acc.reshape(t_len, j, 4)
    ref3 = ref.reshape(t_len, j, 4)

    # Base pose on the grains' hemisphere (on the reference's where they sum to nothing), then
    # normalize (in place: these are T x J x 4).
    side = np.einsum("tjc,jc->tj", acc, base.rotations)
    side = np.where(side == 0, np.einsum("tjc,jc->tj", ref3, base.rotations), side)
    coef = np.where(side < 0, -base_w[:, None], base_w[:, None])
    acc.reshape(t_len, j * 4)[:] += np.repeat(coef.astype(np.float32), 4, axis=1) * base.rotations.reshape(-1)
    room = np.zeros(0, np.int64)
    if hold is not None:
        # Where the windows leave room (their amounts add up to less than 1) the frame is the
        # held mix of every grain started so far (:func:`_held`), not the windowed mean.
        chain = _hold_chain(prepared)
        early = _early(prepared, t_len, coverage, hold)
        room = np.flatnonzero((base_w > 0) & ~early)
        if room.size:
            fill, fill_h, fill_v, fill_y, base_share = _held(room, _budget_at(hold["budget"], room), room, chain,
                                                             prepared, base, fps)
            acc.reshape(t_len, j * 4)[room] = fill
    norm = np.sqrt(np.einsum("tjc,tjc->tj", acc, acc))
    degenerate = norm < 1e-6 * total.astype(np.float32)[:, None]  # contributions cancelled out
    np.divide(acc, np.where(degenerate, np.float32(1), norm)[..., None], out=acc)
    if degenerate.any():
        acc[degenerate] = ref3[degenerate]  # keep the reference there
    if not np.all(np.isfinite(norm)):
        raise ValueError(_non_finite_rotations(batches))
    # Root: the same normalized weights; the base stands still at its height.
    if k_total:
        height = np.concatenate(height_l).astype(np.float64)
        vel = np.concatenate(vel_l).astype(np.float64)
        yaw = np.concatenate(yaw_l).astype(np.float64)
    else:
        height, vel, yaw = np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    base_h = base_w * base.height
    num_v = np.stack([np.bincount(frames, weights=amount * vel[:, c], minlength=t_len) for c in range(3)],
                     axis=-1).astype(np.float64, copy=False)  # (bincount of nothing gives integers)
    num_y = np.bincount(frames, weights=amount * yaw, minlength=t_len).astype(np.float64, copy=False)
    share = base_w / total
    root_height = (np.bincount(frames, weights=amount * height, minlength=t_len) + base_h) / total
    root_velocity = num_v / total[:, None]
    yaw_rate = num_y / total
    if room.size:  # the held mix's root, where it plays
        root_height[room], root_velocity[room], yaw_rate[room], share[room] = fill_h, fill_v, fill_y, base_share
    if hold is not None:  # inertialize the jumps where a thin stretch begins or a grain enters one
        _hold_edges(t_len, base, prepared, fps, hold, chain, coverage, early, acc, root_height, root_velocity,
                    yaw_rate)

    # Hemisphere continuity along time (quat.make_continuous, continued from the last block).
    prev = None if continuity is None else continuity.get("raw")
    if t_len:
        if prev is not None:
            neg = np.einsum("tjc,tjc->tj", acc[:1], prev[None]) < 0
            dots = np.concatenate([neg, np.einsum("tjc,tjc->tj", acc[1:], acc[:-1]) < 0]) if t_len > 1 else neg
            flip = np.logical_xor.accumulate(dots, axis=0) ^ continuity["flip"][None]
            raw_last = acc[-1].copy()
            if flip.any():
                np.negative(acc, out=acc, where=flip[..., None])
        else:
            raw_last = acc[-1].copy()
            flip = np.zeros((1, j), bool)
            if t_len > 1:
                dots = np.einsum("tjc,tjc->tj", acc[1:], acc[:-1]) < 0
                if dots.any():
                    f1 = np.logical_xor.accumulate(dots, axis=0)
                    np.negative(acc[1:], out=acc[1:], where=f1[..., None])
                    flip = np.concatenate([flip, f1])
        if continuity is not None:
            continuity["raw"], continuity["flip"] = raw_last, flip[-1].copy()
    rotations = acc

    return Mix(
        rotations=rotations,
        root_height=root_height.astype(np.float32),
        root_velocity=root_velocity.astype(np.float32),
        yaw_rate=yaw_rate.astype(np.float32),
        weight=coverage.astype(np.float32),
        base_weight=share.astype(np.float32),
        fps=float(fps),
    )


def _non_finite_rotations(batches: Sequence[GrainBatch]) -> str:
    """Error message naming the first event with non-finite rotations (only on the error path)."""
    for k, b in enumerate(batches):
        bad = ~np.isfinite(np.asarray(b.rotations)).reshape(len(b), -1).all(axis=1)
        if bad.any():
            return f"grain batch {k}: rotations of event {int(np.argmax(bad))} are not finite"
    return "mixed rotations are not finite"


# --- holding and inertialization (base_rule="hold") ------------------------------------------
#: Seconds over which the jump at a grain's entry or exit into a thinly covered stretch
#: decays to nothing (raised cosine): the inertialization time.
HOLD_BLEND_S = 0.5
#: Seconds over which a held grain's root velocity and yaw rate ease out to standing still
#: after its last frame (raised cosine): a dancer holding a pose coasts to rest instead of
#: gliding or spinning on.
HOLD_EASE_S = 0.3


def _cosine_fall(n: int) -> np.ndarray:
    """``(n + 1,)`` values of ``(1 + cos(pi k / n)) / 2`` for ``k = 0 .. n``: 1 down to 0.

    Tables of whole frame counts (``math.cos`` on Python floats), so a frame's value never
    depends on how many frames a block holds."""
    return np.array([0.5 * (1.0 + math.cos(math.pi * k / n)) for k in range(n + 1)])


@dataclass
class _Chain:
    """Every event of the prepared batches in chain order (start, then length, then rank)."""

    starts: np.ndarray   # (N,) int64 start frames (relative to the block)
    lengths: np.ndarray  # (N,) int64
    batch: np.ndarray    # (N,) batch index
    event: np.ndarray    # (N,) event index in its batch (original order)
    gain: np.ndarray     # (N,) float64 gain, capped at 1
    gamma: np.ndarray    # (N,) float64 running gain sum at the end of the event's start frame


def _chain_order(batches: Sequence[_Batch]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(starts, batch, event)`` of every event in chain order: by start frame, ties by
    batch (ascending length) and canonical rank -- the order of :func:`_align_events`."""
    if not batches:
        z = np.zeros(0, np.int64)
        return z, z.copy(), z.copy()
    starts = np.concatenate([b.starts[b.order] for b in batches])
    which = np.concatenate([np.full(b.order.size, bi, np.int64) for bi, b in enumerate(batches)])
    event = np.concatenate([b.order for b in batches]).astype(np.int64)
    chain = np.lexsort((np.arange(starts.size), starts))
    return starts[chain].astype(np.int64), which[chain], event[chain]


def _gain_budget(batches: list[_Batch], carry: dict) -> None:
    """Give every event its running gain sum ``gamma`` (``_Batch.gamma``): the capped gains
    of all events in chain order up to and including the last one with the same start frame,
    a sequential cumulative sum continued from ``carry["total"]`` (updated), so events added
    block by block get the bits of one call."""
    starts, which, event = _chain_order(batches)
    if starts.size == 0:
        return
    g = _gather(batches, "gain", which, event)
    run = np.cumsum(np.concatenate([[float(carry.get("total", 0.0))], g]))[1:]
    layer_end = np.searchsorted(starts, starts, side="right") - 1
    gam = run[layer_end]
    carry["total"] = float(run[-1])
    for bi, b in enumerate(batches):
        sel = which == bi
        out = np.empty(b.starts.size)
        out[event[sel]] = gam[sel]
        b.gamma = out


def _gather(batches: Sequence[_Batch], name: str, which: np.ndarray, event: np.ndarray) -> np.ndarray:
    """``getattr(batch, name)[event]`` for every (batch, event) pair, as one float64 array."""
    out = np.zeros(which.size)
    for bi, b in enumerate(batches):
        sel = which == bi
        out[sel] = getattr(b, name)[event[sel]]
    return out


def _hold_chain(batches: Sequence[_Batch]) -> _Chain:
    starts, which, event = _chain_order(batches)
    lengths = np.array([b.length for b in batches], np.int64)[which] if starts.size else np.zeros(0, np.int64)
    return _Chain(starts, lengths, which, event, _gather(batches, "gain", which, event),
                  _gather(batches, "gamma", which, event))


def _budget_at(budget: dict, frames: np.ndarray) -> np.ndarray:
    """Running gain sum of every event started at or before each frame (``budget``: sorted
    ``starts`` and their ``gamma``, and ``before``, the sum of the events before those)."""
    idx = np.searchsorted(budget["starts"], frames, side="right") - 1
    return np.where(idx >= 0, budget["gamma"][np.maximum(idx, 0)] if budget["gamma"].size else 0.0,
                    budget["before"])


def _held(frames: np.ndarray, budget_sum: np.ndarray, limit: np.ndarray, chain: _Chain,
          batches: Sequence[_Batch], base: BasePose, fps: float):
    """The held material at ``frames``: each event started at or before ``limit`` gives its
    frame at that time (its last frame once it has ended) with weight ``gain - (the gains of
    the events that started after it)``, where positive; the base pose has weight
    ``1 - (every started event's gain)``, where positive.

    Returns ``(rotations (n, J*4) float32 unit, height (n,), velocity (n, 3), yaw (n,),
    base share (n,))``. A held event's velocity and yaw rate ease out over
    :data:`HOLD_EASE_S` after its last frame. Every sum runs in chain order per frame.
    """
    n, j = frames.size, base.num_joints
    # Candidates per frame: events started by `limit` whose running sum lies within one gain
    # of the frame's sum (a larger gap means later events used up their whole gain).
    hi = np.searchsorted(chain.starts, limit, side="right")
    lo = np.searchsorted(chain.gamma, budget_sum - 1.0, side="right")
    counts = np.maximum(hi - lo, 0)
    row = np.repeat(np.arange(n), counts)
    first = np.repeat(lo - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) if n else np.zeros(0, np.int64)
    ev = first + np.arange(row.size)
    w = chain.gain[ev] - (budget_sum[row] - chain.gamma[ev])
    keep = w > 0
    row, ev, w = row[keep], ev[keep], w[keep]
    lag = frames[row] - chain.starts[ev]
    beyond = lag - (chain.lengths[ev] - 1)  # frames past the event's last frame (> 0: held)
    lag = np.clip(lag, 0, chain.lengths[ev] - 1)
    ease_n = max(1, round(HOLD_EASE_S * fps))
    ease = _cosine_fall(ease_n)[np.clip(beyond, 0, ease_n)]
    frames_q = np.empty((row.size, j * 4), np.float32)
    height = np.zeros(row.size)
    vel = np.zeros((row.size, 3))
    yaw = np.zeros(row.size)
    for bi, b in enumerate(batches):
        sel = np.flatnonzero(chain.batch[ev] == bi)
        if sel.size == 0:
            continue
        e = chain.event[ev[sel]]
        frames_q[sel] = b.rot[e * b.length + lag[sel]]
        height[sel] = b.height[e, lag[sel]]
        vel[sel] = b.vel[e, lag[sel]] * ease[sel, None]
        yaw[sel] = b.yaw[e, lag[sel]] * ease[sel]
    # Sum per frame in chain order: the k-th held grain of every frame at once (a frame holds few).
    rot = np.zeros((n, j * 4), np.float32)
    first = np.concatenate([[True], row[1:] != row[:-1]]) if row.size else np.zeros(0, bool)
    rank = np.arange(row.size) - np.maximum.accumulate(np.where(first, np.arange(row.size), 0)) if row.size else row
    wq = w.astype(np.float32)
    for r in range(int(rank.max()) + 1 if rank.size else 0):
        sel = np.flatnonzero(rank == r)
        rot[row[sel]] += wq[sel, None] * frames_q[sel]
    base_w = np.maximum(0.0, 1.0 - budget_sum)
    total = np.bincount(row, weights=w, minlength=n) + base_w
    r3 = rot.reshape(n, j, 4)
    bq = base.rotations
    side = r3[..., 0] * bq[:, 0] + r3[..., 1] * bq[:, 1] + r3[..., 2] * bq[:, 2] + r3[..., 3] * bq[:, 3]
    coef = np.where(side < 0, -base_w[:, None], base_w[:, None]).astype(np.float32)
    r3 += coef[..., None] * bq[None]
    norm = np.sqrt(r3[..., 0] ** 2 + r3[..., 1] ** 2 + r3[..., 2] ** 2 + r3[..., 3] ** 2)
    bad = norm < 1e-6 * total.astype(np.float32)[:, None]  # contributions cancelled: the base
    r3 /= np.where(bad, np.float32(1), norm)[..., None]
    if bad.any():
        r3[bad] = np.broadcast_to(bq, r3.shape)[bad]
    h = (np.bincount(row, weights=w * height, minlength=n) + base_w * base.height) / total
    v = np.stack([np.bincount(row, weights=w * vel[:, c], minlength=n) for c in range(3)], axis=-1) / total[:, None]
    y = np.bincount(row, weights=w * yaw, minlength=n) / total
    return rot, h, v, y, base_w / total


def _qmul_planes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions stored component first, ``(4, ...)``: written
    out elementwise (the same bits for any array size), on contiguous planes (8 times faster
    than on ``(..., 4)`` arrays)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
    np.multiply(aw, bw, out=out[0])
    out[0] -= ax * bx
    out[0] -= ay * by
    out[0] -= az * bz
    np.multiply(aw, bx, out=out[1])
    out[1] += ax * bw
    out[1] += ay * bz
    out[1] -= az * by
    np.multiply(aw, by, out=out[2])
    out[2] -= ax * bz
    out[2] += ay * bw
    out[2] += az * bx
    np.multiply(aw, bz, out=out[3])
    out[3] += ax * by
    out[3] -= ay * bx
    out[3] += az * bw
    return out


def _early(prepared: Sequence[_Batch], t_len: int, coverage: np.ndarray, hold: dict) -> np.ndarray:
    """``(T,)`` bool: the frames of the fade-in, before the timeline is first covered (sum of
    amounts 1 or more) and up to the peak of the first window of a grain with a gain; there
    the base pose takes the remainder. ``hold["early"]`` carries it across blocks."""
    out = np.zeros(t_len, bool)
    if not hold.get("early", True) or t_len == 0:
        return out
    end = t_len
    covered = np.flatnonzero(coverage >= 1.0)
    if covered.size:
        end = int(covered[0])
    for b in prepared:
        heard = b.gain > 0
        if heard.any():  # the frame after a window's peak (its first largest amount)
            end = min(end, int((b.starts[heard] + np.argmax(b.amount[heard], axis=1)).min()) + 1)
    end = max(end, 0)
    out[:end] = True
    hold["early"] = end >= t_len
    return out


#: What a frame is for the holding mixer: in the fade-in, covered by the windows, or held.
_EARLY, _COVERED, _HELD = 0, 1, 2


def _edges(prepared: Sequence[_Batch], t_len: int, t0: int, kind: np.ndarray,
           kind_before: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames (relative, sorted, absolute frame 1 on) where the mix jumps and a held frame is
    involved: a held frame after a frame of another kind, a frame of another kind after a held
    one, or a grain with a gain entering a held stretch. Returns ``(frames, kind of the frame
    before each)``; ``kind_before``: the kind of frame -1."""
    before = np.concatenate([[kind_before], kind[:-1]]) if t_len else np.zeros(0, np.int8)
    entry = np.zeros(t_len, bool)
    for b in prepared:
        entry[b.starts[(b.gain > 0) & (b.starts >= 0) & (b.starts < t_len)]] = True
    held = kind == _HELD
    jump = ((held | (before == _HELD)) & (kind != before)) | (held & (before == _HELD) & entry)
    e = np.flatnonzero(jump)
    e = e[e + t0 >= 1]
    return e, before[e]


def _before_edges(edges: np.ndarray, kind_before: np.ndarray, prepared: Sequence[_Batch], chain: _Chain,
                  budget: dict, base: BasePose, fps: float):
    """The mix at each edge frame as the frame before made it: the held mix without the grains
    entering at the edge (:func:`_held` with the running gain sum of the frame before) after a
    held frame; else the windowed mean of the grains sounding on the frame before (one leaving
    at the edge on its last frame), with the base pose taking the remainder after a frame of
    the fade-in. ``(rotations (n, J, 4) float64 unit, height, velocity, yaw)``."""
    n, j = edges.size, base.num_joints
    acc = np.zeros((n, j * 4), np.float32)
    cov = np.zeros(n)
    num_h, num_v, num_y = np.zeros(n), np.zeros((n, 3)), np.zeros(n)
    windowed = kind_before != _HELD
    for b in prepared:
        o = b.order
        s_sorted = b.starts[o]                                    # canonical order is by start
        lo = np.searchsorted(s_sorted, edges - b.length, side="left")
        hi = np.searchsorted(s_sorted, edges - 1, side="right")   # started before the edge frame
        counts = np.where(windowed, np.maximum(hi - lo, 0), 0)
        if not counts.any():
            continue
        ei = np.repeat(np.arange(n), counts)
        rank = np.repeat(lo - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(ei.size)
        e = o[rank]
        lag = np.minimum(edges[ei] - b.starts[e], b.length - 1)  # a leaving grain on its last frame
        am = b.amount[e, lag]
        keep = am > 0
        e, ei, lag, am = e[keep], ei[keep], lag[keep], am[keep]
        indptr = np.concatenate([[0], np.cumsum(np.bincount(ei, minlength=n))])
        acc += csr_matmul(am.astype(np.float32), e * b.length + lag, indptr, (n, b.rot.shape[0]), b.rot)
        cov += np.bincount(ei, weights=am, minlength=n)
        num_h += np.bincount(ei, weights=am * b.height[e, lag], minlength=n)
        for c in range(3):
            num_v[:, c] += np.bincount(ei, weights=am * b.vel[e, lag, c], minlength=n)
        num_y += np.bincount(ei, weights=am * b.yaw[e, lag], minlength=n)
    rot = acc.reshape(n, j, 4).astype(np.float64)
    rest = np.where(kind_before == _EARLY, np.maximum(0.0, 1.0 - cov), 0.0)  # the fade-in's base
    bq = base.rotations.astype(np.float64)
    side = np.sum(rot * bq[None], axis=-1)
    rot += np.where(side < 0, -rest[:, None], rest[:, None])[..., None] * bq[None]
    total = cov + rest
    norm = np.sqrt(np.sum(rot * rot, axis=-1, keepdims=True))
    held = ~windowed | (total <= 0) | np.any(norm[..., 0] < 1e-6 * total[:, None], axis=1)
    rot /= np.where(norm > 0, norm, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        height = (num_h + rest * base.height) / total
        vel, yaw = num_v / total[:, None], num_y / total
    if held.any():
        k = np.flatnonzero(held)
        hr, hh, hv, hy, _ = _held(edges[k], _budget_at(budget, edges[k] - 1), edges[k] - 1, chain, prepared, base,
                                  fps)
        rot[k] = hr.reshape(-1, j, 4)
        height[k], vel[k], yaw[k] = hh, hv, hy
    return rot, height, vel, yaw


#: Frames per chunk in :func:`_inertialize` (its arrays then stay in the cache).
_CHUNK = 1024


def _inertialize(t0: int, t_len: int, rot: np.ndarray, height: np.ndarray, vel: np.ndarray, yaw: np.ndarray,
                 new: dict, carry: dict, fps: float) -> None:
    """Add the offsets of the edges (``new`` and those ``carry`` holds from earlier blocks) to
    frames ``t0 .. t0 + t_len - 1`` in place, and keep in ``carry`` the edges still decaying
    after them.

    An edge at frame ``e`` with rotation jump ``D`` (per joint, ``mix before * conj(mix)``)
    and root jumps turns frame ``e + d`` into ``nlerp(1, D, f(d)) * q`` (and adds ``f(d)``
    times the root jumps), ``f`` falling from 1 to 0 over :data:`HOLD_BLEND_S`. The newest
    edge's offset is applied first, so at an edge frame the offsets of the earlier edges act
    on the mix as it was before the edge: every frame continues the one before it.
    """
    n_blend = max(1, round(HOLD_BLEND_S * fps))
    fall = _cosine_fall(n_blend)[:n_blend]
    keys = ("frame", "rot", "height", "vel", "yaw")
    if carry.get("frame") is not None and carry["frame"].size:
        ed = {k: np.concatenate([carry[k], new[k]]) for k in keys}
    else:
        ed = new
    if ed["frame"].size == 0:
        carry.update({k: v[:0] for k, v in ed.items()})
        return
    # Every (frame, edge) pair, by frame and newest edge first; rank r: the r-th offset of a frame.
    lag = np.arange(n_blend)
    row = (ed["frame"] - t0)[:, None] + lag[None]
    inside = (row >= 0) & (row < t_len)
    edge, d = np.nonzero(inside)
    row = row[edge, d]
    srt = np.lexsort((d, row))
    edge, d, row = edge[srt], d[srt], row[srt]
    first = np.concatenate([[True], row[1:] != row[:-1]]) if row.size else np.zeros(0, bool)
    start = np.maximum.accumulate(np.where(first, np.arange(row.size), 0)) if row.size else row
    rank = np.arange(row.size) - start
    f = fall[d]
    touched = row[first]
    slot = np.full(t_len, -1, np.int64)
    slot[touched] = np.arange(touched.size)
    # In chunks of frames small enough for the cache, components first (w, x, y, z planes: the
    # products then run on contiguous rows); elementwise, so the bits do not depend on either.
    jumps = np.ascontiguousarray(np.moveaxis(ed["rot"], -1, 0))
    bounds = np.searchsorted(row, np.arange(0, t_len + _CHUNK, _CHUNK))
    for lo, hi in itertools.pairwise(bounds):
        if hi <= lo:
            continue
        k0 = slot[row[lo]]
        k1 = slot[row[hi - 1]] + 1
        r4 = np.ascontiguousarray(np.moveaxis(rot[touched[k0:k1]], -1, 0))  # float32 (4, m, J)
        rk, ed_i, fr_i, kk = rank[lo:hi], edge[lo:hi], f[lo:hi], slot[row[lo:hi]] - k0
        for r in range(int(rk.max()) + 1):
            sel = np.flatnonzero(rk == r)
            fr = fr_i[sel].astype(np.float32)[:, None]
            part = jumps[:, ed_i[sel]] * fr  # (1 - f) + f D, left unnormalized: the end normalizes
            part[0] += 1.0 - fr
            k = kk[sel]
            r4[:, k] = _qmul_planes(part, r4[:, k])
        r4 /= np.sqrt(r4[0] ** 2 + r4[1] ** 2 + r4[2] ** 2 + r4[3] ** 2)[None]
        rot[touched[k0:k1]] = np.moveaxis(r4, 0, -1)
    # The root jumps, summed per frame in the same order (newest first).
    height[touched] += np.bincount(row, weights=f * ed["height"][edge], minlength=t_len)[touched]
    yaw[touched] += np.bincount(row, weights=f * ed["yaw"][edge], minlength=t_len)[touched]
    for c in range(3):
        vel[touched, c] += np.bincount(row, weights=f * ed["vel"][edge, c], minlength=t_len)[touched]
    live = ed["frame"] + n_blend - 1 >= t0 + t_len
    carry.update({k: ed[k][live] for k in keys})


def _hold_edges(t_len: int, base: BasePose, prepared: Sequence[_Batch], fps: float, hold: dict, chain: _Chain,
                coverage: np.ndarray, early: np.ndarray, rot: np.ndarray, height: np.ndarray, vel: np.ndarray,
                yaw: np.ndarray) -> None:
    """Inertialize the mixed block in place: find its edges (:func:`_edges`), measure each
    jump (the mix before the edge, :func:`_before_edges`, against the mix), and let every
    jump decay from the edge on (:func:`_inertialize`)."""
    t0 = int(hold["t0"])
    j = base.num_joints
    kind = np.where(coverage >= 1.0, _COVERED, np.where(early, _EARLY, _HELD)).astype(np.int8)
    kind_before = hold.get("kind", _EARLY)  # of frame -1 (the block before; the first: nothing)
    edges, before = _edges(prepared, t_len, t0, kind, kind_before)
    if t_len:
        hold["kind"] = int(kind[-1])
    if edges.size:
        br, bh, bv, by = _before_edges(edges, before, prepared, chain, hold["budget"], base, fps)
        p = rot[edges].astype(np.float64)
        p[..., 1:] *= -1.0  # the conjugate
        dq = np.moveaxis(_qmul_planes(np.moveaxis(br, -1, 0), np.moveaxis(p, -1, 0)), 0, -1)
        dq = np.where(dq[..., :1] < 0, -dq, dq).astype(np.float32)
        new = {"frame": edges + t0, "rot": dq, "height": bh - height[edges], "vel": bv - vel[edges],
               "yaw": by - yaw[edges]}
    else:
        new = {"frame": np.zeros(0, np.int64), "rot": np.zeros((0, j, 4), np.float32), "height": np.zeros(0),
               "vel": np.zeros((0, 3)), "yaw": np.zeros(0)}
    _inertialize(t0, t_len, rot, height, vel, yaw, new, hold["offsets"], fps)


# --- block by block ---------------------------------------------------------------------
class MixStream:
    """One dancer's timeline mixed block by block, bit-identical to one :func:`mix` call.

    :meth:`add` takes the grain events that start in the next block (every one starting at
    or after all events added before); :meth:`mix` mixes frames ``a .. b - 1`` from the
    events that overlap them and forgets the events that end before ``b``. What is carried
    from block to block: the events still sounding (signed, in canonical order), the
    hemisphere chain's last event and sign (:func:`_align_events`), and the last frame's raw
    rotations and sign flips (continuity along time). With ``base_rule="hold"`` also: the
    events still held (until later events have used up their gain), the running gain sum
    (:func:`_gain_budget`) with the start frames and sums still needed, and the edges whose
    offsets are still decaying (:func:`_inertialize`). Every per-frame sum runs over the same
    contributions in the same canonical order as in one call, so each frame has the same bits.
    """

    def __init__(self, base: BasePose, fps: float, base_rule: str = "hold"):
        if base_rule not in BASE_RULES:
            raise ValueError(f"base_rule must be one of {', '.join(BASE_RULES)}, got {base_rule!r}")
        self.base = base
        self.fps = float(fps)
        self.base_rule = base_rule
        self.groups: dict[int, dict[str, np.ndarray]] = {}  # events carried, by grain length
        self.pending: dict[int, dict[str, np.ndarray]] = {}  # events added since the last mix, by length
        self.chain: dict = {}
        self.continuity: dict = {}
        self.budget: dict = {}  # the running gain sum's carry
        self.history = {"starts": np.zeros(0, np.int64), "gamma": np.zeros(0), "before": 0.0}
        self.hold: dict = {"offsets": {}}  # the fade-in flag, the last frame's kind, decaying edges

    def add(self, batches: Sequence[GrainBatch]) -> None:
        """Add events (any lengths); they must start at or after every event added before."""
        j = self.base.num_joints
        prepared = _prepare(batches, j, self.chain, self.budget)
        chain = _hold_chain(prepared)
        self.history = {"starts": np.concatenate([self.history["starts"], chain.starts]),
                        "gamma": np.concatenate([self.history["gamma"], chain.gamma]),
                        "before": self.history["before"]}
        for b in prepared:
            length = b.length
            new = {"starts": b.starts, "rot": b.rot.reshape(-1, length, j * 4), "height": b.height, "vel": b.vel,
                   "yaw": b.yaw, "amount": b.amount, "gain": b.gain, "gamma": b.gamma, "order": b.order}
            # They join the carried events in mix(), after those that can no longer sound are
            # dropped: most of a block's events end in the next one, so merging first would
            # copy them once more only to drop them.
            g = self.pending.get(length)
            if g is None or g["starts"].size == 0:
                self.pending[length] = new  # kept as it is, with its canonical order (no copy)
            else:
                self.pending[length] = _merged(_in_order(g), new)

    def mix(self, a: int, b: int) -> Mix:
        """Frames ``a .. b - 1`` of the timeline (a :class:`Mix` of ``b - a`` frames)."""
        j = self.base.num_joints
        hold = self.base_rule == "hold"
        spent = _budget_at(self.history, np.array([a - 1]))[0] if hold else 0.0

        def live(g: dict, length: int) -> np.ndarray:
            if not hold:  # still sounding
                return g["starts"] + length > a
            # sounding, leaving at frame a (an edge), or still held: a later event's gain can
            # only use up more of it, so one not held at frame a - 1 is never held again
            return (g["starts"] + length >= a) | (g["gain"] - (spent - g["gamma"]) > 0)

        def kept(g: dict, length: int) -> dict:
            keep = live(g, length)
            if keep.all():
                return g
            g = _in_order(g)
            keep = live(g, length)
            g = {k: v[keep] for k, v in g.items() if k != "order"}
            g["order"] = np.arange(g["starts"].size)
            return g

        prepared = []
        for length in sorted(set(self.groups) | set(self.pending)):
            g = self.groups.get(length)
            if g is not None:
                g = kept(g, length)
            new = self.pending.pop(length, None)
            if new is not None:  # the carried events still needed, then the new ones (canonical order)
                g = new if g is None or g["starts"].size == 0 else _merged(_in_order(g), new)
                g = kept(g, length)
            self.groups[length] = g
            e = g["starts"].size
            if e == 0:
                continue
            prepared.append(_Batch(length, g["starts"] - a, g["rot"].reshape(e * length, j * 4), g["height"],
                                   g["vel"], g["yaw"], g["amount"], g["order"], g["gain"], g["gamma"]))
        state = None
        if hold:
            h = self.history
            state = self.hold
            state["t0"] = a
            state["budget"] = {"starts": h["starts"] - a, "gamma": h["gamma"], "before": h["before"]}
        out = _mix_prepared(b - a, self.base, prepared, self.fps, self.base_rule, self.continuity, (), state)
        if hold:  # later blocks look up the running sum from frame b - 1 on
            h = self.history
            old = h["starts"] < b - 1
            if old.any():
                self.history = {"starts": h["starts"][~old], "gamma": h["gamma"][~old],
                                "before": float(h["gamma"][old][-1])}
        return out


def _merged(a: dict, new: dict) -> dict:
    """Group ``a`` (in canonical order) followed by ``new``'s events gathered into its canonical
    order: what concatenating ``a`` and ``_in_order(new)`` gives, gathered straight into place
    (one copy of the grains' rotations, not two)."""
    o = new["order"]
    identity = np.array_equal(o, np.arange(o.size))
    out = {}
    for k, x in a.items():
        if k == "order":
            continue
        y = new[k]
        m = np.empty((x.shape[0] + y.shape[0],) + x.shape[1:], dtype=np.result_type(x, y))
        m[: x.shape[0]] = x
        if identity:
            m[x.shape[0]:] = y
        else:
            np.take(y, o, axis=0, out=m[x.shape[0]:])
        out[k] = m
    out["order"] = np.arange(out["starts"].size)
    return out


def _in_order(g: dict) -> dict:
    """A group's events gathered into canonical order (``order`` becomes the identity)."""
    o = g["order"]
    if np.array_equal(o, np.arange(o.size)):
        return g
    out = {k: v[o] for k, v in g.items() if k != "order"}
    out["order"] = np.arange(o.size)
    return out

