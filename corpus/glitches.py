"""Tracking glitches: short spikes in a recording's root motion, found and repaired.

Optical capture sometimes loses the hip markers for a frame or a few: the root position
jumps by centimetres and comes back, and the root's (and sometimes a neighbouring joint's)
rotation jumps with it. Such a spike is measured against the take's own motion, not a fixed
distance: the root's second difference ``|p[t+1] - 2 p[t] + p[t-1]|`` is tiny for real
motion at capture rates (a body has inertia) and large on both sides of a jump out and
back, so each frame's second difference is scored as a robust z-score (distance from the
take's median in units of its scaled median absolute deviation, MAD × 1.4826).

A *glitch* is a run of frames scoring above :data:`LOW_THRESHOLD` that holds at least one
frame above :data:`DEFAULT_THRESHOLD` (hysteresis: a marker that drifts off over a few frames
and snaps back is one glitch; runs closer than :data:`MERGE_GAP` frames are merged). It is
repaired in the root's velocity: the steps into, inside and out of the run are replaced by
the linear interpolation of the good steps on either side, so a jump out and back becomes
the motion around it. A jump that does not come back (the hip lands somewhere else and stays)
leaves an offset; it is spread over the frames around the glitch as a smooth (Hann-shaped)
drift whose largest step is the take's median step, so no frame steps further than the
take's own motion. The root rotation and every joint whose rotation also spikes inside the
run are replaced by SLERP between the frames on either side. Joints
that spike on their own, away from a root glitch, are left as recorded (a hand can really
flick; the CMU follow takes have such spikes and are clean otherwise).

All functions are vectorized over frames and joints; frame numbers are the recording's own
(0-based source frames), the numbering a user sees in another tool.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import quat
from .motion import Motion

__all__ = ["DEFAULT_THRESHOLD", "LOW_THRESHOLD", "ROTATION_THRESHOLD", "MERGE_GAP", "MAX_GLITCH_FRAMES", "Glitch",
           "robust_z", "root_spike_scores", "rotation_spike_scores", "spike_runs", "find_glitches", "repair_glitches",
           "clean_motion", "repaired_pairs", "max_root_step"]

#: Robust z-score of the root's second difference above which a frame is part of a glitch.
#: The CMU follow takes (no glitches) score at most 21; the lead takes' listed jumps 94-357.
DEFAULT_THRESHOLD = 40.0
#: A run around a glitch extends over neighbouring frames scoring above this.
LOW_THRESHOLD = 10.0
#: Inside a root glitch, a joint whose rotation spike scores above this is repaired too.
ROTATION_THRESHOLD = 10.0
#: Spiking runs separated by fewer frames than this are one glitch.
MERGE_GAP = 8
#: A longer run is not a spike but real motion the statistics did not expect: left as recorded.
MAX_GLITCH_FRAMES = 30
_MAD_SCALE = 1.4826  # MAD of a normal distribution -> its standard deviation


@dataclass(frozen=True)
class Glitch:
    """One repaired glitch: source frames ``start .. stop - 1`` spiked.

    Their root position and the rotations of ``joints`` (always the root, 0) were replaced.
    ``settle_start .. settle_stop - 1`` (a superset) are the frames whose root position
    changed: wider than the spike when a jump did not come back and its offset was spread
    around it. ``score`` is the largest robust z-score in the run; ``jump`` the largest root
    step (file units) into, inside or out of the run as recorded; ``offset`` the length of
    the offset spread (0 for a jump out and back).
    """

    start: int
    stop: int
    score: float
    jump: float
    joints: tuple[int, ...]
    settle_start: int = -1
    settle_stop: int = -1
    offset: float = 0.0

    @property
    def frames(self) -> np.ndarray:
        """``(n,)`` the spiking frames."""
        return np.arange(self.start, self.stop, dtype=np.int64)

    @property
    def position_frames(self) -> np.ndarray:
        """``(m,)`` every frame whose root position the repair changed."""
        a = self.start if self.settle_start < 0 else self.settle_start
        b = self.stop if self.settle_stop < 0 else self.settle_stop
        return np.arange(a, b, dtype=np.int64)


def robust_z(values: np.ndarray, start: int = 0, axis: int = 0) -> np.ndarray:
    """``(values - median) / (1.4826 MAD)`` along ``axis``, statistics from index ``start`` on.

    Entries before ``start`` (a blend-in from a T-pose) score 0. A constant column (MAD 0)
    scores 0 everywhere: it has no motion to be a spike in.
    """
    v = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0)
    body = v[start:]
    if body.shape[0] == 0:
        return np.zeros_like(np.moveaxis(v, 0, axis))
    med = np.median(body, axis=0)
    mad = np.median(np.abs(body - med), axis=0) * _MAD_SCALE
    ok = mad > 1e-12
    z = np.where(ok, (v - med) / np.where(ok, mad, 1.0), 0.0)
    z[:start] = 0.0
    return np.moveaxis(z, 0, axis)


def root_spike_scores(positions: np.ndarray, start: int = 0) -> np.ndarray:
    """Robust z-score of each frame's root second difference.

    ``positions`` ``(F, 3)``; returns ``(F,)`` (the first and last frame score 0: they have
    no second difference), statistics over frames ``start + 1`` on.
    """
    p = np.asarray(positions, dtype=np.float64)
    f = p.shape[0]
    out = np.zeros(f)
    if f < 3:
        return out
    acc = np.linalg.norm(p[2:] - 2.0 * p[1:-1] + p[:-2], axis=1)
    out[1:-1] = robust_z(acc, max(0, start - 1))
    return out


def rotation_spike_scores(rotations: np.ndarray, start: int = 0) -> np.ndarray:
    """Robust z-score, per frame and joint, of the angle between a rotation and the SLERP
    midpoint of its neighbours (a rotation's second difference).

    ``rotations`` ``(F, J, 4)``; returns ``(F, J)``, 0 at the first and last frame and for
    joints that do not move.
    """
    q = np.asarray(rotations, dtype=np.float64)
    f, j = q.shape[:2]
    out = np.zeros((f, j))
    if f < 3:
        return out
    mid = quat.slerp(q[:-2], q[2:], 0.5)
    dev = quat.angle_between(mid, q[1:-1])
    out[1:-1] = robust_z(dev, max(0, start - 1))
    return out


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and one-past-last index of each run of True in ``mask`` ``(F,)``."""
    m = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(m)
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def spike_runs(z: np.ndarray, threshold: float = DEFAULT_THRESHOLD, low: float = LOW_THRESHOLD,
               gap: int = MERGE_GAP) -> list[tuple[int, int]]:
    """``[start, stop)`` runs of ``z > low`` holding a frame with ``z > threshold``, runs less
    than ``gap`` frames apart merged. ``z`` ``(F,)`` scores (:func:`root_spike_scores`)."""
    a, b = _runs(z > low)
    if a.size == 0:
        return []
    peak = np.maximum.reduceat(z, a)  # max over each run (runs are disjoint and ordered)
    keep = peak > threshold
    a, b = a[keep], b[keep]
    if a.size == 0:
        return []
    join = (a[1:] - b[:-1]) < gap
    firsts = np.concatenate(([0], np.flatnonzero(~join) + 1))
    lasts = np.concatenate((np.flatnonzero(~join), [a.size - 1]))
    return [(int(a[i]), int(b[k])) for i, k in zip(firsts, lasts)]


def find_glitches(motion: Motion, start: int = 0, threshold: float = DEFAULT_THRESHOLD,
                  rotation_threshold: float = ROTATION_THRESHOLD) -> list[Glitch]:
    """The glitches of ``motion`` at frames ``start`` on (earlier frames: blend-in, ignored).

    Returns them in frame order, each with the frames its repair will change
    (:func:`repair_glitches` uses exactly these). Runs longer than
    :data:`MAX_GLITCH_FRAMES` are left out: not a spike but motion the statistics missed.
    """
    p = motion.root_positions.astype(np.float64)
    f = p.shape[0]
    z = root_spike_scores(p, start)
    runs = [(max(a, start), b) for a, b in spike_runs(z, threshold) if b - a <= MAX_GLITCH_FRAMES]
    runs = [(a, b) for a, b in runs if b > a]
    if not runs:
        return []
    rz = rotation_spike_scores(motion.rotations, start)
    v = np.diff(p, axis=0)
    steps = np.linalg.norm(v, axis=1)
    typical = float(np.median(steps[start:])) if steps[start:].size else 0.0
    out = []
    for a, b in runs:
        joints = np.flatnonzero(rz[a:b].max(axis=0) > rotation_threshold)
        joints = tuple(sorted({0, *joints.tolist()}))
        lo, hi = max(a - 1, 0), min(b, f - 1)  # steps a-1 -> a ... b-1 -> b
        _, residual = _interpolated_steps(v, a, b)
        r = float(np.linalg.norm(residual))
        s0, s1 = a, b
        if r > typical and typical > 0:
            # Spread the offset over w steps (a Hann bump peaking at the median step),
            # centred on the glitch, inside the take.
            w = int(np.ceil(2.0 * r / typical))
            c = (a + b) // 2
            s0 = max(start + 1, min(c - w // 2, a))
            s1 = min(f, max(s0 + w, b))
        out.append(Glitch(a, b, float(z[a:b].max()), float(steps[lo:hi].max()) if hi > lo else 0.0, joints,
                          s0, s1, r if (s0, s1) != (a, b) else 0.0))
    return out


def _interpolated_steps(v: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """The root steps ``a-1 .. b-1`` (into frame ``a`` .. into frame ``b``) replaced by the
    linear interpolation of the good steps ``a-2`` and ``b``, and what they leave over.

    ``v`` ``(F-1, 3)`` steps. Returns ``(new_steps (k, 3), residual (3,))`` where the
    residual is the recorded displacement over the run minus the new one.
    """
    n = v.shape[0]
    lo, hi = max(a - 1, 0), min(b, n)  # affected step indices [lo, hi)
    k = hi - lo
    before = v[lo - 1] if lo - 1 >= 0 else (v[hi] if hi < n else np.zeros(3))
    after = v[hi] if hi < n else before
    t = (np.arange(1, k + 1) / (k + 1))[:, None]
    new = before + t * (after - before)
    return new, v[lo:hi].sum(axis=0) - new.sum(axis=0)


def repair_glitches(motion: Motion, glitches: list[Glitch]) -> Motion:
    """``motion`` with each glitch repaired (see the module docstring).

    Root position: the run's steps interpolated, an offset left over spread over
    ``settle_start .. settle_stop``; rotations of each glitch's ``joints``: SLERP over
    ``start .. stop``. Returns a new Motion (the input is not changed); every other frame
    and joint keeps its exact value.
    """
    if not glitches:
        return motion
    pos = motion.root_positions.astype(np.float64)
    rot = motion.rotations.copy()
    f = motion.num_frames
    v = np.diff(pos, axis=0)
    for g in glitches:
        new, residual = _interpolated_steps(v, g.start, g.stop)
        lo = max(g.start - 1, 0)
        dv = np.zeros_like(v)
        dv[lo:lo + new.shape[0]] = new - v[lo:lo + new.shape[0]]
        if g.offset > 0:
            w0, w1 = g.settle_start - 1, g.settle_stop - 1  # steps into settle frames
            bump = np.hanning(w1 - w0 + 2)[1:-1]
            dv[w0:w1] += residual * (bump / bump.sum())[:, None]
        else:
            # Out and back: end exactly on the frame after the run.
            dv[lo:lo + new.shape[0]] += residual / max(new.shape[0], 1)
        a = min(lo, g.settle_start - 1 if g.settle_start > 0 else lo)
        b = max(lo + new.shape[0], g.settle_stop - 1 if g.settle_stop > 0 else 0)
        pos[a + 1:b + 1] += np.cumsum(dv[a:b], axis=0)
        v[a:b] += dv[a:b]
        before, after = g.start - 1, g.stop
        if before < 0 and after >= f:
            continue
        before = after if before < 0 else before
        after = before if after >= f else after
        span = after - before
        t = (np.arange(g.start, g.stop) - before) / span if span else np.zeros(g.stop - g.start)
        j = np.asarray(g.joints, dtype=np.int64)
        q0 = np.broadcast_to(rot[before, j], (t.size, j.size, 4))
        q1 = np.broadcast_to(rot[after, j], (t.size, j.size, 4))
        rot[g.start:g.stop, j] = quat.slerp(q0, q1, np.broadcast_to(t[:, None], (t.size, j.size)).astype(np.float32))
    out = motion.root_positions.copy()
    changed = np.zeros(f, bool)
    for g in glitches:
        changed[g.position_frames] = True
    out[changed] = pos[changed]  # untouched frames keep their exact float32 values
    return replace(motion, root_positions=out, rotations=rot)


def clean_motion(motion: Motion, start: int = 0, threshold: float = DEFAULT_THRESHOLD) -> tuple[Motion, list[Glitch]]:
    """Find and repair the glitches of ``motion`` (frames ``start`` on): ``(cleaned, glitches)``."""
    glitches = find_glitches(motion, start, threshold)
    return repair_glitches(motion, glitches), glitches


def repaired_pairs(glitches: list[Glitch]) -> np.ndarray:
    """``(R, 2)`` int32 ``(source frame, joint)`` of every replaced value, sorted.

    Joint ``-1`` is the root position, ``j >= 0`` joint ``j``'s rotation; what a corpus
    stores per take (the recording's own values at these places are the originals).
    """
    rows = {(int(fr), -1) for g in glitches for fr in g.position_frames}
    rows |= {(fr, j) for g in glitches for fr in range(g.start, g.stop) for j in g.joints}
    return np.array(sorted(rows), dtype=np.int32).reshape(-1, 2)


def max_root_step(positions: np.ndarray, start: int = 0) -> float:
    """Largest frame-to-frame root step (file units) from frame ``start`` on."""
    p = np.asarray(positions, dtype=np.float64)[start:]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).max()) if len(p) > 1 else 0.0
