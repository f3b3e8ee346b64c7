"""Resolving grain events into frames: best-match lookup in the corpus, or decoding.

``match``: the ``k`` latent nearest neighbours of each event's target are fetched in one
batched index query, then each event picks the candidate of least cost::

    cost = latent * |z_c - z_target| / sqrt(D)
         + sum_d weights[d] * |descriptor_d(c) - target_d| (standardized descriptors)
         + join * join_cost(c, previous grain of the voice)

``join_cost`` compares the candidate's first frames with the frames of the voice's previous
grain that overlap them in time: the mean distance of heading-free joint positions plus the
mean distance of their frame-to-frame velocities, in figure heights. Taboo removes the grains
the voice used in its last ``taboo`` seconds; ``radius`` refuses candidates farther than that
from the target (the event is dropped). Events without join cost or taboo are chosen all at
once (vectorized); otherwise choices are made in time order, because each depends on the last.

When a voice follows a take, the grain the trajectory passes through is a candidate too,
played from the take's frame at the event's take time (events rarely land on the grain
grid), at the latent distance of the followed point from the target: 0 for a plain follow,
so reconstruction plays the take's own frames at any density or jitter; an offset's length
when the follow is offset.

``decode``: every decode event of a scale in the whole render goes through the model's decoder
in batches (:meth:`corpus.model.NumpyDecoder.decode`, numpy, no torch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from corpus.store import Corpus

__all__ = ["MatchRequest", "chosen_shifts", "match_events", "match_fetch", "search_candidates"]


@dataclass
class MatchRequest:
    """The match parameters of one voice's events (already evaluated per event).

    z : ``(E, D)`` latent targets; frames : ``(E,)`` onset frames; k, latent, join, taboo
    (seconds), radius (inf for none) : ``(E,)``; desc_target, desc_weight : ``(E, K)``
    standardized descriptor targets and weights (weight 0 where unused); takes : take indices
    allowed (None: all); exact : ``(E,)`` grain id the voice's follow trajectory passes
    through (-1 when not following); exact_shift : ``(E,)`` frames from that grain's first
    frame to the take's frame at the event (its frames are played from there; None: 0);
    exact_dist : ``(E,)`` that grain's latent distance, the followed point's distance from the
    target (an offset's; None: 0).
    """

    z: np.ndarray
    frames: np.ndarray
    k: np.ndarray
    latent: np.ndarray
    join: np.ndarray
    taboo: np.ndarray
    radius: np.ndarray
    desc_target: np.ndarray
    desc_weight: np.ndarray
    takes: list[int] | None
    exact: np.ndarray
    exact_shift: np.ndarray | None = None
    exact_dist: np.ndarray | None = None


def match_fetch(corpus: Corpus, scale: str, req: MatchRequest, state: dict | None = None) -> int:
    """How many neighbours :func:`match_events` fetches for ``req`` (its events' ``k`` plus their
    taboo margins): what a batch of several voices' queries (:func:`search_candidates`) must give."""
    if req.z.shape[0] == 0:
        return 0
    hist_f = (state or {}).get("frames", np.zeros(0, np.int64))
    _, extra, _ = _taboo_margin(corpus, req, hist_f)
    return int(np.max(np.minimum(req.k + extra, len(corpus.scale(scale)))))


def search_candidates(corpus: Corpus, scale: str, reqs: list[MatchRequest], fetch: int
                      ) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """The ``fetch`` nearest grains of every event of several voices' requests (the same scale
    and ``takes``) in one index query, split back per request as ``(ids, distances)``; ``None``
    where the index is approximate (its answers depend on ``k``: each voice asks its own).
    An exact index re-ranks by (distance, id), so an event's first neighbours are the same in
    any batch and for any larger ``fetch``."""
    index = corpus.index(scale)
    if getattr(index, "kind", "exact") != "exact" or fetch <= 0:
        return None
    q = np.concatenate([r.z for r in reqs]).astype(np.float32)
    res = index.search(q, k=fetch, takes=reqs[0].takes)
    ids = np.asarray(res.ids, dtype=np.int64).reshape(q.shape[0], -1)
    dist = np.asarray(res.distances, dtype=np.float64).reshape(q.shape[0], -1)
    out, start = [], 0
    for r in reqs:
        n = r.z.shape[0]
        out.append((ids[start:start + n], dist[start:start + n]))
        start += n
    return out


def _taboo_margin(corpus: Corpus, req: MatchRequest, hist_f: np.ndarray):
    """(horizon, extra, taboo on): each event's first event inside its taboo span (history
    included), and how many more candidates it needs to survive its taboo."""
    e = req.z.shape[0]
    h = hist_f.size
    all_frames = np.concatenate([hist_f, req.frames]) if h else req.frames
    horizon = np.searchsorted(all_frames, req.frames - req.taboo * corpus.fps, side="left")
    taboo_on = bool(np.any(req.taboo > 0))
    extra = np.zeros(e, np.int64)
    if taboo_on:
        extra = np.where(req.taboo > 0, h + np.arange(e) - horizon, 0)
    return horizon, extra, taboo_on


def match_events(corpus: Corpus, scale: str, req: MatchRequest, state: dict | None = None,
                 candidates: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Chosen grain id per event ``(E,)`` int64, ``-1`` where no candidate is acceptable.

    ``state`` (a dict, updated in place; start with ``{}``) carries what the choices of later
    events depend on -- the voice's previous grain and its frame (join cost) and its recent
    events' frames and choices (taboo) -- so a voice's events resolved block by block give
    exactly the choices of one call over all of them. ``state["keep_frames"]`` (set by the
    caller) bounds how far back the taboo history is kept (``None``: all of it).
    Each event's result depends only on its own query, never on the other events of the batch:
    the index re-ranks every candidate with exact float64 distances, sorted by (distance, id).
    ``candidates``: ``(ids, distances)`` of at least :func:`match_fetch` neighbours per event from
    an exact index (:func:`search_candidates`, several voices at once), instead of a query here.
    """
    e = req.z.shape[0]
    if state is None:
        state = {}
    hist_f = state.get("frames", np.zeros(0, np.int64))
    hist_c = state.get("chosen", np.zeros(0, np.int64))
    if e == 0:
        return np.zeros(0, np.int64)
    s = corpus.scale(scale)
    index = corpus.index(scale)
    h = hist_f.size
    all_frames = np.concatenate([hist_f, req.frames]) if h else req.frames
    # horizon[i]: first event (history included) inside event i's taboo span
    horizon = np.searchsorted(all_frames, req.frames - req.taboo * corpus.fps, side="left")
    taboo_on = np.any(req.taboo > 0)
    extra = np.zeros(e, np.int64)
    if taboo_on:
        # Enough candidates to survive removing the voice's recent grains: as many more as the
        # voice played inside the event's taboo span (its own count: an event never depends on
        # later ones, which keeps live play equal to its replay).
        extra = np.where(req.taboo > 0, h + np.arange(e) - horizon, 0)
    need = np.minimum(req.k + extra, len(s))
    fetch = int(np.max(need))
    q = req.z.astype(np.float32)
    if candidates is not None and candidates[0].shape[1] >= fetch:
        ids, dist = candidates  # one query for several voices (search_candidates); the same answers
    elif getattr(index, "kind", "exact") == "exact":
        # Exact answers re-ranked by (distance, id): an event's first `need` neighbours are the
        # same whatever `fetch` its batch asks for.
        res = index.search(q, k=fetch, takes=req.takes)
        ids = np.asarray(res.ids, dtype=np.int64).reshape(e, -1)
        dist = np.asarray(res.distances, dtype=np.float64).reshape(e, -1)
    else:
        # Approximate search depends on k (HNSW's efSearch grows with it): ask each event's
        # own count, so its candidates do not depend on the other events of the batch.
        ids = np.full((e, fetch), -1, np.int64)
        dist = np.full((e, fetch), np.inf)
        for n in np.unique(need):
            sel = np.flatnonzero(need == n)
            res = index.search(q[sel], k=int(n), takes=req.takes)
            ids[sel, :n] = np.asarray(res.ids, dtype=np.int64).reshape(sel.size, -1)
            dist[sel, :n] = np.asarray(res.distances, dtype=np.float64).reshape(sel.size, -1)
    # Each event considers its own first k (+ its taboo margin) neighbours.
    valid = (ids >= 0) & (np.arange(ids.shape[1])[None, :] < (req.k + extra)[:, None])
    # The grain a follow trajectory passes through is a candidate at the distance of the
    # followed point from the target (0 for a plain follow, an offset's length otherwise):
    # played from the take's frame at the event (exact_shift), it is the followed trajectory
    # itself, wherever the event falls between two grains of the grid (whose interpolated
    # latent another take's grain may lie nearer to).
    has_exact = req.exact >= 0
    if np.any(has_exact):
        is_ex = has_exact[:, None] & (ids == req.exact[:, None])
        ex = np.where(has_exact & ~is_ex.any(axis=1), req.exact, -1)
        ids = np.concatenate([ids, ex[:, None]], axis=1)
        is_ex = np.concatenate([is_ex, (ex >= 0)[:, None]], axis=1)
        ex_dist = np.zeros(e) if req.exact_dist is None else np.asarray(req.exact_dist, np.float64)
        dist = np.where(is_ex, ex_dist[:, None], np.concatenate([dist, np.full((e, 1), np.inf)], axis=1))
        valid = np.concatenate([valid, np.zeros((e, 1), bool)], axis=1) | is_ex
    valid &= dist <= req.radius[:, None]
    d = req.z.shape[1]
    # (inf marks a missing candidate, masked below; latent=0 must not turn it into nan)
    cost = req.latent[:, None] * np.where(valid, dist, 0.0) / np.sqrt(d)
    if np.any(req.desc_weight > 0):
        sd = corpus.standardized_descriptors(scale)[np.maximum(ids, 0)]  # (E, C, K)
        cost = cost + np.sum(req.desc_weight[:, None, :] * np.abs(sd - req.desc_target[:, None, :]), axis=2)
    cost = np.where(valid, cost, np.inf)
    if not taboo_on and not np.any(req.join > 0):
        # Only the first k candidates (by latent distance) count, plus the followed grain.
        best = np.argmin(cost, axis=1)
        chosen = ids[np.arange(e), best]
        chosen = np.where(np.isfinite(cost[np.arange(e), best]), chosen, -1)
    else:
        chosen = _sequential_choice(corpus, s, ids, cost, req, horizon, hist_c, state)
    found = np.flatnonzero(chosen >= 0)
    if found.size:  # the previous grain of the next event (join cost)
        last = found[-1]
        state["prev"], state["prev_frame"] = int(chosen[last]), int(req.frames[last])
        state["prev_shift"] = int(chosen_shifts(req, chosen)[last])
    frames_all = all_frames
    chosen_all = np.concatenate([hist_c, chosen]) if h else chosen
    keep = state.get("keep_frames")
    if keep is not None:
        first = np.searchsorted(frames_all, frames_all[-1] - keep, side="left")
        frames_all, chosen_all = frames_all[first:], chosen_all[first:]
    state["frames"], state["chosen"] = frames_all.copy(), chosen_all.copy()
    return chosen


#: Overlap frames compared by the join cost (the first ones; enough to judge a seam).
JOIN_FRAMES = 8


def _sequential_choice(corpus: Corpus, s, ids: np.ndarray, cost: np.ndarray, req: MatchRequest,
                       horizon: np.ndarray, history: np.ndarray, state: dict) -> np.ndarray:
    """Choices in time order: taboo and join cost depend on the previous choices.

    ``horizon[i]`` indexes ``history + chosen`` (the voice's earlier choices first)."""
    e = ids.shape[0]
    pose = None
    if np.any(req.join > 0):
        pose = corpus.animated_pose_positions()
    offsets = np.array([t.frame_offset for t in corpus.takes], dtype=np.int64)
    first_frame = offsets[s.take] + s.start  # corpus frame of each grain's frame 0
    h = history.size
    chosen_all = np.concatenate([history, np.full(e, -1, np.int64)])
    chosen = chosen_all[h:]
    prev = int(state.get("prev", -1))
    prev_frame = int(state.get("prev_frame", 0))
    prev_shift = int(state.get("prev_shift", 0))
    shift = np.zeros(e, np.int64) if req.exact_shift is None else np.asarray(req.exact_shift, np.int64)
    for i in range(e):
        c = cost[i].copy()
        if req.taboo[i] > 0 and horizon[i] < h + i:
            recent = chosen_all[horizon[i]:h + i]
            c[np.isin(ids[i], recent[recent >= 0])] = np.inf
        if pose is not None and req.join[i] > 0 and prev >= 0:
            lag = int(req.frames[i] - prev_frame)
            n = min(s.length - lag, JOIN_FRAMES)
            ok = np.isfinite(c)
            if n >= 2 and np.any(ok):
                span = np.arange(n)
                cand = ids[i][ok]
                start = first_frame[cand] + np.where(cand == req.exact[i], shift[i], 0)
                a = pose[start[:, None] + span]                                # (C, n, A, 3) candidates' first frames
                b = pose[first_frame[prev] + prev_shift + lag + span]          # (n, A, 3) previous grain over the overlap
                dp = np.sqrt(((a - b) ** 2).sum(-1)).mean(axis=(1, 2))
                dv = np.sqrt(((np.diff(a, axis=1) - np.diff(b, axis=0)) ** 2).sum(-1)).mean(axis=(1, 2))
                # velocity difference per frame, scaled to heights per 0.1 s like the positions
                c[ok] += req.join[i] * (dp + dv * corpus.fps / 10.0)
        best = int(np.argmin(c))
        if np.isfinite(c[best]):
            chosen[i] = ids[i, best]
            prev, prev_frame = int(chosen[i]), int(req.frames[i])
            prev_shift = int(shift[i]) if chosen[i] == req.exact[i] else 0
    return chosen


def chosen_shifts(req: MatchRequest, chosen: np.ndarray) -> np.ndarray:
    """``(E,)`` frames from each chosen grain's first frame to where it is played from:
    ``req.exact_shift`` where the event chose the grain its follow trajectory passes through,
    else 0."""
    if req.exact_shift is None:
        return np.zeros(chosen.shape, np.int64)
    return np.where((chosen >= 0) & (chosen == req.exact), req.exact_shift, 0).astype(np.int64)
