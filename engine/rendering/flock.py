"""Flocking in latent space: a group's members as boids around their shared source.

Each member ``k`` of a group (:class:`engine.score.program.GroupProgram`) carries an offset
``x_k`` from the group's shared source in the latent space of a scale, in latent units
(:mod:`corpus.latent_units`); its voices aim at ``source(t) + x_k(t) x unit``
(:class:`engine.score.program.FlockSource`). The offsets evolve frame by frame, every member
at once (arrays ``(members, D)``), with ``dt = 1 / fps``:

* **spread** ``s`` (latent units per second): each member's own wandering velocity ``w_k`` is an
  Ornstein-Uhlenbeck process, ``w <- r w + sqrt(1 - r^2) s xi / sqrt(D)`` with ``xi ~ N(0, I)``
  and ``r = exp(-dt / WANDER_TIME)``: RMS speed ``s``, direction kept for about a second;
* **alignment** ``a`` (0..1): the velocity a member moves with is ``(1 - a) w_k + a mean(w)``,
  so ``a = 1`` moves every member the same way and ``a = 0`` each its own;
* **separation** ``d`` (latent units): two members closer than ``d`` push each other apart,
  each by half of ``(d - distance)`` per :data:`SEPARATION_TIME` seconds, along their
  difference (along a fixed random direction per member where they coincide);
* **cohesion** ``R`` (latent units): the group's centre (the members' mean offset) returns to
  the source with time constant :data:`CENTRE_TIME`, and both each member's distance from the
  centre and the centre's from the source are softly capped below ``R`` (inside half of ``R``
  left alone, beyond it ``k + (R - k) tanh((r - k) / (R - k))``, ``k = R / 2``, as the
  stage's tether), so members stay within ``R`` of the group centre.

Every setting is a value evaluated at every frame (ramps, MIDI). The noise of a block is drawn
at once from the group's own generator (``numpy``'s draws in pieces equal one long draw), and
the state ``(x, w)`` is carried from block to block, so the flock is causal and any partition
into blocks gives the same bits.
"""

from __future__ import annotations

import math

import numpy as np

from engine.rendering.kernels import lfilter  # scipy's, without importing scipy.signal

__all__ = ["CENTRE_TIME", "SEPARATION_TIME", "WANDER_TIME", "Flock", "StageFlock", "soft_cap"]

#: Seconds a member's own wandering keeps its direction (the velocity's correlation time).
WANDER_TIME = 1.0
#: Seconds in which the group's centre returns toward the shared source (time constant).
CENTRE_TIME = 2.0
#: Seconds in which two members closer than the separation push apart (time constant).
SEPARATION_TIME = 0.25
#: Inside this fraction of the cohesion radius distances are not capped.
COHESION_KNEE = 0.5


def soft_cap(e: np.ndarray, radius: float) -> np.ndarray:
    """``e (..., D)`` pulled inside ``radius``: unchanged within the knee, then
    ``k + (R - k) tanh((r - k) / (R - k))`` (never ``R``) along the same direction."""
    r = np.sqrt(np.einsum("...i,...i->...", e, e))
    k = COHESION_KNEE * radius
    out = r > k
    if not out.any():
        return e
    w = radius - k
    capped = k + w * np.tanh((r - k) / w)
    scale = np.where(out, capped / np.where(out, r, 1.0), 1.0)
    return e * scale[..., None]


class Flock:
    """One group's flock in one latent space of ``dim`` dimensions, ``n`` members.

    ``rng``: the group's generator for this scale (noise and the members' tie-break
    directions). State: ``x`` offsets and ``w`` wandering velocities, ``(n, dim)``, latent units.
    """

    def __init__(self, n: int, dim: int, fps: float, rng: np.random.Generator):
        self.n, self.dim, self.fps = int(n), int(dim), float(fps)
        self.rng = rng
        e = rng.standard_normal((self.n, self.dim))
        self.dirs = e / np.linalg.norm(e, axis=1, keepdims=True)
        self.x = np.zeros((self.n, self.dim))
        self.w = np.zeros((self.n, self.dim))

    def advance(self, cohesion: np.ndarray, alignment: np.ndarray, separation: np.ndarray,
                spread: np.ndarray) -> np.ndarray:
        """Offsets ``(m, n, dim)`` (latent units) at the next ``m`` frames, settings ``(m,)`` each."""
        m = int(np.asarray(cohesion).shape[0])
        n, dim = self.n, self.dim
        dt = 1.0 / self.fps
        r = math.exp(-dt / WANDER_TIME)
        kick = math.sqrt(1.0 - r * r) / math.sqrt(dim)
        centre_keep = math.exp(-dt / CENTRE_TIME)
        sep_rate = dt / SEPARATION_TIME
        noise = self.rng.standard_normal((m, n, dim))  # the whole block at once: same draws as frame by frame
        # The wandering velocities are linear: one filter over the block, its state carried
        # (lfilter runs sample after sample, so any partition gives the same bits).
        drive = (kick * np.asarray(spread, np.float64))[:, None, None] * noise
        w, zi = lfilter([1.0], [1.0, -r], drive.reshape(m, n * dim), axis=0, zi=(r * self.w).reshape(1, n * dim))
        w = w.reshape(m, n, dim)
        a = np.asarray(alignment, np.float64)[:, None, None]
        step = ((1.0 - a) * w + a * w.mean(axis=1, keepdims=True)) * dt  # (m, n, D) the moves
        out = np.empty((m, n, dim))
        x = self.x
        tie = self.dirs[:, None, :] - self.dirs[None, :, :]
        tie = tie / np.maximum(np.linalg.norm(tie, axis=-1, keepdims=True), 1e-12)
        off_diag = ~np.eye(n, dtype=bool)
        knee = COHESION_KNEE * np.asarray(cohesion, np.float64)
        for f in range(m):  # the rest is a recurrence: one step per frame, every member at once
            x = x + step[f]
            sep = separation[f]
            if sep > 0 and n > 1:
                # Pairwise distances from the Gram matrix (no (n, n, D) array on the common path);
                # sum_j push_ij (x_i - x_j) / d_ij = (sum_j W_ij) x_i - (W x)_i, W = push / d.
                sq = np.einsum("ij,ij->i", x, x)
                dist = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * (x @ x.T), 0.0))
                close = (dist < sep) & off_diag
                if close.any():
                    push = np.where(close, 0.5 * (sep - dist), 0.0)
                    apart = dist > 1e-6
                    wgt = np.where(apart, push / np.where(apart, dist, 1.0), 0.0)
                    move = wgt.sum(axis=1)[:, None] * x - wgt @ x
                    if not apart[close].all():  # members that coincide part along fixed directions
                        move = move + np.einsum("ij,ijk->ik", np.where(apart, 0.0, push), tie)
                    x = x + sep_rate * move
            c = x.mean(axis=0)
            rel = x - c
            c = c * centre_keep
            k = knee[f]
            if np.einsum("ij,ij->i", rel, rel).max() > k * k:
                rel = soft_cap(rel, cohesion[f])
            if c @ c > k * k:
                c = soft_cap(c, cohesion[f])
            x = c + rel
            out[f] = x
        self.x, self.w = x, w[-1].copy()
        return out


class StageFlock:
    """A group's members on the floor as a flock (``stage cohesion R``, ``stage alignment A``).

    Applied to the members' root positions after their root modes (spot, facing, travel,
    tether) and before personal space, which keeps them apart. Each member carries a floor
    displacement ``d_k`` (scene units), frame by frame:

    * alignment ``A`` (0..1): ``d_k += A (mean(u) - u_k)``, ``u_k`` the member's own step on the
      floor this frame: each member moves ``(1 - A)`` its own way and ``A`` the group's mean way;
    * cohesion ``R``: the members' distances from their centre on the floor are softly capped
      below ``R`` (:func:`soft_cap`: inside half of ``R`` untouched, so a formation narrower than
      that keeps its shape).

    State carried: the last frame's positions before flocking and ``d``.
    """

    def __init__(self, n: int):
        self.n = int(n)
        self.last = None              # (n, 2) the last frame's positions before flocking
        self.d = np.zeros((self.n, 2))
        self.gens: dict = {}          # setting -> Generator (random settings)
        self.signals: dict = {}       # setting -> signal state dict

    def apply(self, xz: np.ndarray, cohesion: np.ndarray | None, alignment: np.ndarray | None) -> np.ndarray:
        """``xz (m, n, 2)`` members' floor positions of a block; returns them moved (new array)."""
        m = xz.shape[0]
        if m == 0:
            return xz
        prev = xz[0] if self.last is None else self.last
        steps = np.diff(np.concatenate([prev[None], xz]), axis=0)       # (m, n, 2)
        if alignment is not None:
            a = np.asarray(alignment, np.float64)[:, None, None]
            pull = a * (steps.mean(axis=1, keepdims=True) - steps)
        else:
            pull = np.zeros_like(steps)
        self.last = xz[-1].copy()
        if cohesion is None:  # a plain sum, continued from the carried displacement
            d = np.cumsum(np.concatenate([self.d[None], pull]), axis=0)[1:]
            self.d = d[-1].copy()
            return xz + d
        out = np.empty_like(xz)
        d = self.d
        for f in range(m):  # the cap makes it a recurrence: every member at once, frame by frame
            p = xz[f] + d + pull[f]
            c = p.mean(axis=0)
            p = c + soft_cap(p - c, cohesion[f])
            d = p - xz[f]
            out[f] = p
        self.d = d
        return out
