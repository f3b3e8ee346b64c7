"""Formations: where the members of a group stand, as coefficients of the score's values.

A formation says where member ``k`` (0-based, of ``n``) stands and which way it faces. The
functions here are pure numbers -- no score values -- so that any construct that places copies
of a dancer can share them: the checker (:mod:`engine.score.validate`) multiplies the
coefficients with the score's own values (a circle's radius may be a ramp).

Conventions: positions are on the floor, ``(x, z)`` in scene units; a facing is degrees about
the vertical axis, counter-clockwise seen from above, 0 facing +z (the stage's convention,
:mod:`engine.rendering.stage`); ``facing_toward(dx, dz)`` faces the direction ``(dx, dz)``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["circle_unit", "line_fractions", "grid_cells", "scatter_points", "facing_toward"]


def circle_unit(n: int) -> np.ndarray:
    """``(n, 2)`` unit-circle coefficients ``(sin phi_k, cos phi_k)``, ``phi_k = 2 pi k / n``:
    member ``k`` stands at ``center + radius x (sin, cos)``; member 0 on +z."""
    phi = 2.0 * np.pi * np.arange(n) / n
    return np.stack([np.sin(phi), np.cos(phi)], axis=1)


def line_fractions(n: int) -> np.ndarray:
    """``(n,)`` fractions 0..1 along a line from its start to its end (one member: its middle)."""
    return np.full(1, 0.5) if n == 1 else np.arange(n) / (n - 1)


def grid_cells(n: int, columns: int) -> np.ndarray:
    """``(n, 2)`` cell offsets ``(column, row)`` in spacings, centred on 0: member ``k`` is in
    column ``k mod columns`` and row ``k // columns``; rows go toward -z."""
    columns = max(1, min(int(columns), n))
    rows = -(-n // columns)
    k = np.arange(n)
    col = k % columns - (columns - 1) / 2.0
    row = -(k // columns - (rows - 1) / 2.0)
    return np.stack([col, row], axis=1)


def scatter_points(n: int, xrange: tuple[float, float], zrange: tuple[float, float], min_distance: float,
                   rng: np.random.Generator, tries: int = 200) -> np.ndarray:
    """``(n, 2)`` points drawn uniformly in the rectangle, each at least ``min_distance`` from
    the ones before when ``tries`` draws allow (else the farthest of its draws). Deterministic
    for a generator's state."""
    (x0, x1), (z0, z1) = xrange, zrange
    out = np.zeros((n, 2))
    for k in range(n):  # n <= 64 members: a short loop, run once at check time
        cand = np.stack([rng.uniform(x0, x1, tries), rng.uniform(z0, z1, tries)], axis=1)
        if k == 0:
            out[0] = cand[0]
            continue
        d = np.sqrt(((cand[:, None, :] - out[None, :k]) ** 2).sum(-1)).min(axis=1)
        ok = np.nonzero(d >= min_distance)[0]
        out[k] = cand[ok[0]] if ok.size else cand[int(np.argmax(d))]
    return out


def facing_toward(dx: float, dz: float) -> float:
    """Degrees that face the floor direction ``(dx, dz)`` (0 for a zero direction)."""
    if dx == 0 and dz == 0:
        return 0.0
    return math.degrees(math.atan2(dx, dz))
