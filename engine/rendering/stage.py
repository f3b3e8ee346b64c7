"""The stage: where each dancer's root is at every frame, and how dancers keep apart.

A dancer's *spot* ``P(t)`` (the score's ``at (x, y, z)``) and *facing* ``F(t)`` are values of
score time, evaluated at every frame. The mixed grains give a heading-frame root velocity and
a yaw rate per frame (:mod:`engine.rendering.mix`); :class:`StagePath` integrates them block by
block and composes them with the spot:

    heading(t)  = F(t) + H(t)              H: the integrated yaw rate (exclusive sum)
    step(t)     = R_y(heading(t)) v(t) / fps   the take's travel turned into the stage's frame
    D(t)        = the sum of the steps before t
    root_xz(t)  = P_xz(t) + T(D)(t)        T: the dancer's root mode
    root_y(t)   = mixed root height + P_y(t)

The root mode ``T`` (``root travel | in place | tether R``, :class:`engine.score.program.RootMode`):

* ``travel``: ``T(D) = D``, the takes' own travel;
* ``in place``: ``T(D) = 0``, the travel removed exactly: the hip is on its spot;
* ``tether R``: a leaky integral of the steps, ``E(t+1) = a E(t) + step(t)`` with
  ``a = exp(-1 / (tau fps))`` (``lfilter``, its state carried): a spring that
  returns the hip toward its spot, at :data:`TETHER_RETURN` figure heights per second from
  the edge of the tether (``tau`` is the longest radius the score can give over that speed,
  :func:`tether_time`), slower closer in. Then a soft cap: inside :data:`TETHER_KNEE` of ``R`` the travel is left as it is,
  beyond it the distance ``r`` from the spot becomes ``k + (R - k) tanh((r - k) / (R - k))``
  (``k = TETHER_KNEE R``), which never reaches ``R``. The cap is a 1-Lipschitz map of the
  plane, so it never makes the hip faster than the spring's path.

A facing that changes turns the body and its future travel (the steps are turned by the
whole heading); a spot that moves carries the dancer with it.

Personal space (:class:`PersonalSpace`): the hips of every two dancers stay at least
``2 r`` apart on the floor (``r``: each dancer's radius, ``personal space`` in the score). A
smooth push starts at :data:`PUSH_ONSET` times that distance: the pair's distance ``d`` becomes
``g(d) = 2r + (onset - 2r) (d / onset)^3`` (continuous slope at the onset, at least ``2r``
everywhere, ``2r`` at ``d = 0``), each hip moving half of ``g(d) - d`` along the pair's
direction; wherever three or more dancers crowd together a hard projection (pairwise, a few
sweeps) takes up whatever the pushes left. The closer two hips are inside the push's start,
the more the push's direction is a smoothed copy of the pair's direction (a first-order filter
of the unwrapped angle, :data:`PUSH_TURN` seconds): the direction is undefined where two hips
meet, and dancers whose spots cross walk around each other instead of jumping sides.

Everything here is causal and block-invariant: per-frame values, cumulative sums continued
from carried totals, and linear filters with carried state; every sum over dancers or pairs
runs in one fixed order.
"""

from __future__ import annotations

import math

import numpy as np

from corpus import quat
from engine.rendering.kernels import lfilter  # scipy's, without importing scipy.signal

__all__ = [
    "BODY_RADIUS",
    "DEFAULT_TETHER",
    "PUSH_ONSET",
    "PUSH_TURN",
    "TETHER_KNEE",
    "TETHER_RETURN",
    "PersonalSpace",
    "StagePath",
    "tether_time",
]

#: The default tether radius, in figure heights of the corpus (0.6 scene units for the default corpus).
DEFAULT_TETHER = 0.5
#: The default personal space: each dancer's radius, in figure heights (hips 0.6 units apart by default).
BODY_RADIUS = 0.25
#: How fast the tether's spring returns a hip at the tether's edge, figure heights per second.
TETHER_RETURN = 0.25
#: Inside this fraction of the tether radius the travel is not capped.
TETHER_KNEE = 0.5
#: The push starts at this many times the minimum distance.
PUSH_ONSET = 1.5
#: Seconds over which the push's direction turns where hips are closer than the minimum distance.
PUSH_TURN = 0.6
#: Hard projection sweeps at most (each sweep visits every pair once).
_SWEEPS = 64
#: The projection puts hips this much (scene units) beyond the minimum distance, so that the
#: float32 output keeps it too (on stages up to 16 units from the origin).
_MARGIN = 1e-5


def tether_time(radius_max: float, figure_height: float) -> float:
    """The tether spring's time constant (seconds): the longest radius over the return speed."""
    return float(np.clip(radius_max / (TETHER_RETURN * figure_height), 0.25, 60.0))


class StagePath:
    """One dancer's root, block by block (module docstring): the integrated heading and
    travel, composed with the spot, the facing and the root mode.

    mode : ``"travel"``, ``"in place"`` or ``"tether"``. tau : the tether's time constant (s).
    """

    def __init__(self, mode: str, fps: float, tau: float | None = None):
        if mode not in ("travel", "in place", "tether"):
            raise ValueError(f"unknown root mode {mode!r}")
        self.mode = mode
        self.fps = float(fps)
        self.heading_sum = 0.0
        self.disp_sum = np.zeros(3)
        self.alpha = math.exp(-1.0 / (float(tau) * self.fps)) if mode == "tether" else 0.0
        self.tether = np.zeros((1, 2))     # the leaky integral's filter state (x, z)
        self.last = np.zeros(2)            # the leaky integral at the last frame placed

    def place(self, m, spot: np.ndarray, facing: np.ndarray, radius: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """``(root positions (n, 3) float64, rotations (n, J, 4) float32)`` of a mixed block.

        spot : ``(n, 3)`` the dancer's spot at each frame (y is added to the root height).
        facing : ``(n,)`` radians. radius : ``(n,)`` the tether radius (tether mode only).
        """
        n = m.num_frames
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0,) + m.rotations.shape[1:], np.float32)
        steps = np.asarray(m.yaw_rate, dtype=np.float64) / self.fps
        sums = np.cumsum(np.concatenate([[self.heading_sum], steps]))
        headings = facing + sums[:-1]
        self.heading_sum = float(sums[-1])
        root = np.array(spot, dtype=np.float64)
        root[:, 1] = 0.0
        if self.mode != "in place":
            vel = np.asarray(m.root_velocity, dtype=np.float64)
            world_step = quat.rotate(quat.from_yaw(headings), vel) / self.fps
            if self.mode == "travel":
                disp = np.cumsum(np.concatenate([self.disp_sum[None], world_step]), axis=0)
                self.disp_sum = disp[-1].copy()
                root = root + disp[:-1]
            else:
                g, self.tether = lfilter([1.0], [1.0, -self.alpha], world_step[:, [0, 2]], axis=0, zi=self.tether)
                e = np.concatenate([self.last[None], g[:-1]])  # at frame k: the steps before k
                self.last = g[-1].copy()
                e = _soft_cap(e, np.asarray(radius, dtype=np.float64))
                root[:, 0] += e[:, 0]
                root[:, 2] += e[:, 1]
        height = m.root_height
        lift = np.asarray(spot[:, 1], dtype=np.float64)
        if np.any(lift != 0):
            height = height + lift.astype(np.float32)
        root[:, 1] = height
        rot = m.rotations.astype(np.float64)
        rot[:, 0] = quat.multiply(quat.from_yaw(headings), rot[:, 0])
        return root, rot.astype(np.float32)


def _soft_cap(e: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """``(n, 2)`` offsets pulled inside ``radius`` ``(n,)``: unchanged within the knee, then
    ``k + (R - k) tanh((r - k) / (R - k))`` (never ``R``), along the same direction."""
    r = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1])
    k = TETHER_KNEE * radius
    out = r > k
    if not out.any():
        return e
    w = radius - k
    capped = k + w * np.tanh((r - k) / np.where(out, w, 1.0))
    scale = np.where(out, capped / np.where(out, r, 1.0), 1.0)
    return e * scale[:, None]


class PersonalSpace:
    """Keeps every two of ``n`` dancers' hips at least ``2 radius`` apart (module docstring).

    :meth:`resolve` takes one block's root positions of every dancer and returns them moved;
    what is carried: each pair's last direction angle (raw and unwrapped) and the smoothed
    angle's filter state.
    """

    def __init__(self, radius: float, n: int, fps: float):
        self.dmin = 2.0 * float(radius)
        self.onset = PUSH_ONSET * self.dmin
        self.n = int(n)
        self.pairs = [(i, j) for i in range(self.n) for j in range(i + 1, self.n)]
        self.beta = math.exp(-1.0 / (PUSH_TURN * float(fps)))
        self.raw = None     # (P,) last frame's direction angles
        self.unwrapped = None
        self.smooth = None  # (1, P) filter state

    def resolve(self, positions: list[np.ndarray]) -> list[np.ndarray]:
        """``positions``: one ``(m, 3)`` float64 array per dancer (the same ``m``); returns new arrays."""
        if self.n < 2 or positions[0].shape[0] == 0:
            return positions
        ii = np.array([p[0] for p in self.pairs])
        jj = np.array([p[1] for p in self.pairs])
        xz = np.stack([p[:, [0, 2]] for p in positions], axis=1)  # (m, N, 2)
        r = xz[:, ii] - xz[:, jj]                                    # (m, P, 2)
        d = np.sqrt(r[..., 0] * r[..., 0] + r[..., 1] * r[..., 1])    # (m, P)
        theta = np.arctan2(r[..., 1], r[..., 0])
        if self.raw is None:
            self.raw, self.unwrapped = theta[0].copy(), theta[0].copy()
            self.smooth = (self.beta * theta[0])[None]
        prev = np.concatenate([self.raw[None], theta[:-1]])
        step = theta - prev
        step = step - 2.0 * np.pi * np.round(step / (2.0 * np.pi))
        unwrapped = np.cumsum(np.concatenate([self.unwrapped[None], step]), axis=0)[1:]
        smooth, self.smooth = lfilter([1.0 - self.beta], [1.0, -self.beta], unwrapped, axis=0, zi=self.smooth)
        self.raw, self.unwrapped = theta[-1].copy(), unwrapped[-1].copy()
        near = d < self.onset
        if not near.any():
            return positions
        # The push: along the pair's direction where it starts, more and more along the
        # smoothed direction the closer the hips are (the direction is undefined where they meet).
        x = np.clip(d / self.onset, 0.0, 1.0)
        angle = smooth + (unwrapped - smooth) * (x * x * (3.0 - 2.0 * x))
        e = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        push = np.where(near, self.dmin + (self.onset - self.dmin) * x * x * x - d, 0.0)
        half = (0.5 * push)[..., None] * e                            # (m, P, 2)
        out = [xz[:, k].copy() for k in range(self.n)]
        for p, (i, j) in enumerate(self.pairs):                       # fixed order: same sums in any block
            sel = near[:, p][:, None]
            out[i] = np.where(sel, out[i] + half[:, p], out[i])
            out[j] = np.where(sel, out[j] - half[:, p], out[j])
        self._project(out, e)
        res = []
        for k, pos in enumerate(positions):
            new = pos.copy()
            new[:, 0], new[:, 2] = out[k][:, 0], out[k][:, 1]
            res.append(new)
        return res

    def _project(self, out: list[np.ndarray], e: np.ndarray) -> None:
        """Pairwise projection onto the minimum distance, sweep after sweep, frame by frame
        independent: a frame whose pairs all keep the distance is never touched again."""
        target, least = self.dmin + _MARGIN, self.dmin + 0.5 * _MARGIN
        for _ in range(_SWEEPS):
            moved = False
            for p, (i, j) in enumerate(self.pairs):
                r = out[i] - out[j]
                d = np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])
                bad = d < least
                if not bad.any():
                    continue
                moved = True
                u = np.where((d > 1e-12)[:, None], r / np.where(d > 1e-12, d, 1.0)[:, None], e[:, p])
                corr = (0.5 * (target - d))[:, None] * u
                sel = bad[:, None]
                out[i] = np.where(sel, out[i] + corr, out[i])
                out[j] = np.where(sel, out[j] - corr, out[j])
            if not moved:
                return
