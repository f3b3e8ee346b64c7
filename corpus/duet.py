"""Two dancers' relation: how far apart their hips are and how they face each other, per frame,
and the same for the recorded couples of a corpus (takes captured together in one world frame).

The CMU salsa couple's takes ``60_k`` (lead) and ``61_k`` (follow) were captured together:
same frame count, one world frame. A corpus holding both dancers' takes therefore holds real
duets, the reference for what two dancers of one piece look like together.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["pair_relation", "relation_summary", "recorded_couples", "couple_relation"]

_TRIAL = re.compile(r"(.+)_(\d+)")
_PERCENTILES = (10, 50, 90)


def pair_relation(pos_a: np.ndarray, yaw_a: np.ndarray, pos_b: np.ndarray, yaw_b: np.ndarray,
                  up_axis: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: horizontal hip distance ``(F,)`` (file units) and relative facing ``(F,)``
    (radians in [0, pi]: 0 facing the same way, pi facing opposite ways, e.g. face to face).

    ``pos_*`` ``(F, 3)`` world root positions, ``yaw_*`` ``(F,)`` world headings (radians).
    """
    d = np.asarray(pos_a, np.float64) - np.asarray(pos_b, np.float64)
    d = np.delete(d, up_axis, axis=1)
    diff = np.asarray(yaw_a, np.float64) - np.asarray(yaw_b, np.float64)
    facing = np.abs(np.angle(np.exp(1j * diff)))
    return np.linalg.norm(d, axis=1), facing


def relation_summary(distance: np.ndarray, facing: np.ndarray, height: float) -> dict[str, float]:
    """Percentiles 10/50/90 of the hip distance in figure heights (``distance_p50``, ...) and of the
    relative facing in degrees (``facing_p50``, ...), and ``face_to_face``: the fraction of
    frames facing more than 135 degrees apart."""
    dist = np.asarray(distance, np.float64) / height
    face = np.degrees(np.asarray(facing, np.float64))
    if dist.size == 0:
        return {}
    out = {f"distance_p{q}": float(np.percentile(dist, q)) for q in _PERCENTILES}
    out.update({f"facing_p{q}": float(np.percentile(face, q)) for q in _PERCENTILES})
    out["face_to_face"] = float((face > 135.0).mean())
    out["frames"] = int(dist.size)
    return out


def recorded_couples(names: list[str], frames: list[int], performers: list[str]) -> list[tuple[int, int]]:
    """Index pairs of takes recorded together: names ``A_k`` and ``B_k`` with the same trial
    number ``k``, the same frame count and different known performers (``60_05`` with ``61_05``)."""
    by_trial: dict[tuple[str, int], list[int]] = {}
    for i, n in enumerate(names):
        m = _TRIAL.fullmatch(n)
        if m:
            by_trial.setdefault((m.group(2), frames[i]), []).append(i)
    pairs = []
    for idx in by_trial.values():
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                i, j = idx[a], idx[b]
                if performers[i] and performers[j] and performers[i] != performers[j]:
                    pairs.append((i, j))
    return sorted(pairs)


def couple_relation(corpus) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The recorded couples of ``corpus`` (a :class:`corpus.store.Corpus`): their names
    (``"60_05+61_05"``) and every frame's hip distance and relative facing, end to end."""
    takes = corpus.takes
    pairs = recorded_couples([t.name for t in takes], [t.frames for t in takes], [t.performer for t in takes])
    dist, face, names = [], [], []
    for i, j in pairs:
        a, b = takes[i], takes[j]
        sa, sb = slice(a.frame_offset, a.frame_offset + a.frames), slice(b.frame_offset, b.frame_offset + b.frames)
        d, f = pair_relation(corpus.root_position[sa], corpus.root_heading[sa],
                             corpus.root_position[sb], corpus.root_heading[sb])
        dist.append(d)
        face.append(f)
        names.append(f"{a.name}+{b.name}")
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)  # noqa: E731
    return names, cat(dist), cat(face)
