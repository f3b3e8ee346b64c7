"""Latent navigation (paper section 6.3): where in latent space each grain event of a voice is.

All functions work on plain numpy arrays of latent vectors (``D`` dimensions) and return
float64 arrays; randomness comes only from the ``numpy.random.Generator`` passed in.

* :func:`random_walk` -- start at an encoding and take random steps; a distance ``limit``
  reflects the walk back towards the start. Three smoothing modes: ``"position"`` (a random
  offset each step: Brownian, jagged), ``"velocity"`` (the velocity is randomized a little
  each step: the walk keeps its direction for a while) and ``"acceleration"`` (the
  acceleration is randomized: smoother still).
* :func:`offset_trajectory` -- a trajectory (e.g. the encodings of a take's consecutive
  grains) plus a fixed or varying offset: a parallel trajectory.
* :func:`interpolate` -- between two trajectories (or points) with an amount per event;
  amounts outside [0, 1] extrapolate.
* :func:`sample_trajectory` -- a trajectory read at fractional indices (events that fall
  between two encodings get the linear interpolation of both).
"""

from __future__ import annotations

import math

import numpy as np

from engine.rendering.kernels import lfilter  # scipy's, without importing scipy.signal

__all__ = ["WALK_MODES", "random_walk", "random_walk_chunk", "offset_trajectory", "interpolate", "sample_trajectory",
           "unit_directions", "noise_gain", "limited_walk"]

#: Smoothing modes of :func:`random_walk`.
WALK_MODES = ("position", "velocity", "acceleration")


def _vector(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def unit_directions(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """``(n, d)`` independent directions, uniform on the unit sphere."""
    u = rng.standard_normal((n, d))
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return u / np.where(norm > 0, norm, 1.0)


def noise_gain(mode: str, smoothing: float) -> float:
    """Gain on unit noise that gives a stationary RMS move of 1 per step."""
    s = smoothing
    if mode == "position":
        return 1.0
    if mode == "velocity":  # v_t = s v_{t-1} + g u_t:  E|v|^2 = g^2 / (1 - s^2)
        return math.sqrt(1.0 - s * s)
    # a_t = s a_{t-1} + g u_t, v_t = s v_{t-1} + a_t:  E|v|^2 = g^2 (1 + s^2) / (1 - s^2)^3
    return math.sqrt((1.0 - s * s) ** 3 / (1.0 + s * s))


def random_walk(
    start: np.ndarray,
    steps: int,
    step: float | np.ndarray,
    rng: np.random.Generator,
    limit: float | np.ndarray | None = None,
    mode: str = "position",
    smoothing: float = 0.9,
) -> np.ndarray:
    """A random walk in latent space: ``(steps, D)`` float64, row 0 is ``start``.

    Parameters
    ----------
    start : ``(D,)`` starting latent vector (e.g. the encoding of a grain).
    steps : number of latent vectors to return (one per grain event), ``>= 1``.
    step : RMS distance moved per step, ``>= 0``, in latent units. In ``"position"`` mode every
        step moves exactly this far in a uniformly random direction; in the smoother modes the
        moves are a filtered sequence of such directions scaled so that, once the walk is up to
        speed, their RMS length is ``step`` (it starts from rest).
        A ``(steps,)`` array gives each event its own step (a score's step that changes over
        time): entry ``t`` is the move that arrives at row ``t`` (entry 0 is unused).
    rng : the generator all randomness comes from (same seed, same path).
    limit : distance from ``start`` the walk may not exceed (``None``: unlimited). A step that
        would leave it has its outward radial component (relative to ``start``) mirrored
        inward, as do the walk's velocity and acceleration; a ``(steps,)`` array gives the limit
        in force at each row. A mirrored step still outside
        (a nearly tangential step at the boundary) is pulled back onto the limit sphere. So
        ``|path - start| <= limit`` for every row, and no move is longer than the move drawn.
    mode : ``"position"``, ``"velocity"`` or ``"acceleration"`` (module docstring).
    smoothing : in [0, 1), how much velocity (``"velocity"``) or acceleration
        (``"acceleration"``) carries over from one step to the next; ignored in
        ``"position"`` mode. 0 makes both smoother modes equal to ``"position"``.

    Without a limit the walk is computed in one vectorized pass (cumulative sums). With a
    limit it is sequential: each reflection depends on where the previous steps ended, and
    once the walk reaches the limit a large share of proposed steps reflect (see
    benchmarks/bench_mix.py), so the loop runs over steps -- one per grain event, not per frame
    -- on ``D``-vectors, with the noise drawn in one call beforehand.
    """
    s = _vector("start", start)
    if isinstance(steps, bool) or int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a whole number >= 1, got {steps!r}")
    steps = int(steps)
    step_arr = np.broadcast_to(np.asarray(step, dtype=np.float64), (steps,))
    if not np.all(np.isfinite(step_arr) & (step_arr >= 0)):
        raise ValueError(f"step must be a finite number >= 0, got {step}")
    lim_arr = None
    if limit is not None:
        lim_arr = np.broadcast_to(np.asarray(limit, dtype=np.float64), (steps,))
        if not np.all(lim_arr > 0):
            raise ValueError(f"limit must be > 0 (or None for no limit), got {limit}")
    if mode not in WALK_MODES:
        raise ValueError(f"mode must be one of {', '.join(WALK_MODES)}, got {mode!r}")
    if not (0.0 <= smoothing < 1.0):
        raise ValueError(f"smoothing must be in [0, 1), got {smoothing}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")

    d = s.size
    noise = unit_directions(rng, steps - 1, d) * (step_arr[1:, None] * noise_gain(mode, smoothing))
    if lim_arr is None or np.all(np.isinf(lim_arr)):
        return _free_walk(s, noise, mode, smoothing)
    return limited_walk(s, noise, mode, smoothing, lim_arr[1:])


def _leaky(x: np.ndarray, s: float) -> np.ndarray:
    """``y_t = s y_{t-1} + x_t`` along axis 0, from rest (the recurrence of the loop below)."""
    if x.shape[0] == 0:
        return x.copy()
    return lfilter([1.0], [1.0, -s], x, axis=0)


def _free_walk(s: np.ndarray, noise: np.ndarray, mode: str, smoothing: float) -> np.ndarray:
    if mode == "position":
        moves = noise
    elif mode == "velocity":
        moves = _leaky(noise, smoothing)
    else:
        moves = _leaky(_leaky(noise, smoothing), smoothing)
    out = np.empty((noise.shape[0] + 1, s.size))
    out[0] = s
    out[1:] = s + np.cumsum(moves, axis=0)
    return out


def limited_walk(s: np.ndarray, noise: np.ndarray, mode: str, smoothing: float, limits: np.ndarray) -> np.ndarray:
    """The reflected walk; ``limits[t]`` (or one number) is the limit for the move into row ``t + 1``."""
    n = noise.shape[0]
    limits = np.broadcast_to(np.asarray(limits, dtype=np.float64), (n,))
    out = np.empty((n + 1, s.size))
    out[0] = s
    zero = np.zeros_like(s)
    out[1:], _ = _limited_steps(s, s, zero, zero, noise, mode, smoothing, limits)
    return out


def random_walk_chunk(state: dict, steps: int, step, rng: np.random.Generator, dim: int,
                      limit=None, mode: str = "position", smoothing: float = 0.9) -> np.ndarray:
    """The next ``steps`` rows ``(steps, dim)`` of a walk around the origin, continuing ``state``.

    ``state`` (a dict, updated in place; start with ``{}``) carries the rows so far, the
    position, velocity and acceleration. Over consecutive chunks the rows are bit-identical to
    one :func:`random_walk` ``(np.zeros(dim), total, ...)`` call with the per-row ``step`` and
    ``limit`` arrays concatenated: the noise is drawn chunk by chunk from the same generator
    (numpy draws in pieces equal one long draw), the leaky filters continue from their last
    output and the positions from the last position, in the same sequential order.
    """
    steps = int(steps)
    if steps <= 0:
        return np.zeros((0, dim))
    if mode not in WALK_MODES:
        raise ValueError(f"mode must be one of {', '.join(WALK_MODES)}, got {mode!r}")
    step_arr = np.broadcast_to(np.asarray(step, dtype=np.float64), (steps,))
    if not np.all(np.isfinite(step_arr) & (step_arr >= 0)):
        raise ValueError(f"step must be a finite number >= 0, got {step}")
    lim_arr = None if limit is None else np.broadcast_to(np.asarray(limit, dtype=np.float64), (steps,))
    if lim_arr is not None and not np.all(lim_arr > 0):
        raise ValueError(f"limit must be > 0 (or None for no limit), got {limit}")
    done = int(state.get("rows", 0))
    skip = 1 if done == 0 else 0  # row 0 of the walk is its start: no move, no draw
    out = np.zeros((steps, dim))
    state["rows"] = done + steps
    n = steps - skip
    if n == 0:
        state.setdefault("x", np.zeros(dim)); state.setdefault("v", np.zeros(dim)); state.setdefault("a", np.zeros(dim))
        return out
    noise = unit_directions(rng, n, dim) * (step_arr[skip:, None] * noise_gain(mode, smoothing))
    x = state.get("x", np.zeros(dim))
    v = state.get("v", np.zeros(dim))
    a = state.get("a", np.zeros(dim))
    if lim_arr is None or np.all(np.isinf(lim_arr[skip:])):
        sm = smoothing
        if mode == "position":
            moves = noise
        elif mode == "velocity":
            moves, _ = lfilter([1.0], [1.0, -sm], noise, axis=0, zi=(sm * v)[None])
            v = moves[-1].copy()
        else:
            acc, _ = lfilter([1.0], [1.0, -sm], noise, axis=0, zi=(sm * a)[None])
            moves, _ = lfilter([1.0], [1.0, -sm], acc, axis=0, zi=(sm * v)[None])
            a, v = acc[-1].copy(), moves[-1].copy()
        path = np.cumsum(np.concatenate([x[None], moves]), axis=0)[1:]
        out[skip:] = path
        state["x"], state["v"], state["a"] = path[-1].copy(), v, a
        return out
    rows, (x, v, a) = _limited_steps(np.zeros(dim), x, v, a, noise, mode, smoothing, lim_arr[skip:])
    out[skip:] = rows
    state["x"], state["v"], state["a"] = x, v, a
    return out


def _limited_steps(s, x, v, a, noise, mode, sm, limits):
    """The reflected walk around ``s`` from position ``x``, velocity ``v`` and acceleration
    ``a``: a move that would leave the sphere of radius ``limits[t]`` has its outward radial
    part (and the momentum's) mirrored, then is put onto the sphere if still outside. One step
    depends on the last, so this loops over steps (events), never over frames. Returns the
    ``(n, dim)`` rows and the final ``(x, v, a)``."""
    n = noise.shape[0]
    out = np.empty((n, s.size))
    x, v, a = x.copy(), v.copy(), a.copy()
    for t in range(n):
        limit = float(limits[t])
        lim2 = limit * limit
        if mode == "position":
            move = noise[t]
        elif mode == "velocity":
            v = sm * v + noise[t]
            move = v
        else:
            a = sm * a + noise[t]
            v = sm * v + a
            move = v
        p = x + move
        dp = p - s
        if dp @ dp > lim2:
            r = x - s
            rn = math.sqrt(r @ r)
            if rn > 0:
                rhat = r / rn
            else:
                mn = math.sqrt(move @ move)
                rhat = move / mn if mn > 0 else move
            c = move @ rhat
            if c > 0:
                move = move - 2.0 * c * rhat
                if mode != "position":
                    v = move
                    if mode == "acceleration":
                        ca = a @ rhat
                        if ca > 0:
                            a = a - 2.0 * ca * rhat
            p = x + move
            dp = p - s
            dn2 = dp @ dp
            if dn2 > lim2:
                p = s + dp * (limit / math.sqrt(dn2))
                if mode != "position":
                    v = p - x
        x = p
        out[t] = x
    return out, (x, v, a)


def offset_trajectory(trajectory: np.ndarray, offset: np.ndarray | float) -> np.ndarray:
    """``trajectory + offset``: ``(N, D)`` from a trajectory ``(N, D)`` and an offset ``(D,)``,
    ``(N, D)`` (one per event, e.g. a ramp) or a scalar (the same in every dimension; the
    paper's example adds 2.0 in all dimensions)."""
    tr = np.asarray(trajectory, dtype=np.float64)
    if tr.ndim != 2:
        raise ValueError(f"trajectory must have shape (N, D), got {tr.shape}")
    off = np.asarray(offset, dtype=np.float64)
    if off.shape not in ((), (tr.shape[1],), tr.shape):
        raise ValueError(f"offset must be a number or have shape ({tr.shape[1]},) or {tr.shape}, got {off.shape}")
    return tr + off


def interpolate(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """``(1 - t) a + t b`` per event: between two trajectories or points in latent space.

    ``a``, ``b`` : ``(D,)`` or ``(N, D)`` (broadcast against each other).
    ``t`` : amount, a scalar or ``(N,)`` (one per event). ``t = 0`` gives ``a`` and ``t = 1``
        gives ``b`` exactly; ``t < 0`` moves beyond ``a`` away from ``b``, ``t > 1`` beyond ``b``
        away from ``a`` (the paper's extrapolation).

    Returns ``(N, D)`` (``(D,)`` when everything is a single point).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if a.ndim not in (1, 2) or b.ndim not in (1, 2):
        raise ValueError(f"a and b must be (D,) or (N, D), got {a.shape} and {b.shape}")
    if a.shape[-1] != b.shape[-1]:
        raise ValueError(f"a and b must have the same dimension, got {a.shape[-1]} and {b.shape[-1]}")
    if t.ndim > 1:
        raise ValueError(f"t must be a number or have shape (N,), got {t.shape}")
    tt = t[:, None] if t.ndim == 1 else t
    try:
        return (1.0 - tt) * a + tt * b
    except ValueError:
        raise ValueError(f"cannot pair a {a.shape}, b {b.shape} and t {t.shape} event by event") from None


def sample_trajectory(trajectory: np.ndarray, index: np.ndarray | float) -> np.ndarray:
    """A trajectory ``(N, D)`` read at fractional ``index`` (scalar or ``(M,)``), linearly
    interpolated between neighbouring rows and clamped to ``[0, N - 1]``. Returns ``(M, D)``
    (or ``(D,)`` for a scalar index); whole indices return their row exactly."""
    tr = np.asarray(trajectory, dtype=np.float64)
    if tr.ndim != 2 or tr.shape[0] == 0:
        raise ValueError(f"trajectory must have shape (N, D) with N >= 1, got {tr.shape}")
    idx = np.asarray(index, dtype=np.float64)
    if not np.all(np.isfinite(idx)):
        raise ValueError("trajectory indices must be finite")
    x = np.clip(idx, 0.0, tr.shape[0] - 1)
    i0 = np.minimum(np.floor(x).astype(np.int64), tr.shape[0] - 1)
    i1 = np.minimum(i0 + 1, tr.shape[0] - 1)
    return interpolate(tr[i0], tr[i1], x - i0) if idx.ndim else interpolate(tr[i0], tr[i1], float(x - i0))
