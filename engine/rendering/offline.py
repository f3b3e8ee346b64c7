"""Rendering: a checked score program and a corpus in, one Motion per dancer out.

The steps, each its own module:

1. :mod:`engine.rendering.scheduler` -- grain onsets of every voice (phase accumulator + jitter);
2. per-event parameters -- gain, mix weight, window, match settings -- are the score's signals
   evaluated at the onsets (:mod:`engine.score.signals`);
3. :mod:`engine.rendering.latent` -- the latent target of every event, voices in dependency order;
4. :mod:`engine.rendering.resolve` -- ``match`` events pick corpus grains; ``decode`` events of each scale
   are decoded together in batches by that scale's model;
5. :mod:`engine.rendering.mix` -- each dancer's grains are mixed onto its timeline (order-independent
   windowed quaternion mixing, root integrated once), placed and turned as the score says;
6. the timeline runs at the corpus frame rate; if the score asks for another rate the finished
   motion is resampled, so the output has exactly ``duration x fps`` frames.

Randomness: every voice has its own generators derived from the score seed and the voice's
qualified name, so adding a voice does not change what the others do, and the same score,
corpus and seed give byte-identical output.
"""

from __future__ import annotations

import math
import os
import time as _time

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion
from corpus.progress import progress_bar
from corpus.store import Corpus
from engine.rendering.events import RenderResult, RenderStats, concat_events
from engine.rendering.stream import StreamRender
from engine.score import program as P

__all__ = ["RenderStats", "RenderResult", "render_program", "Controllers", "RENDER_BLOCK", "BYTES_PER_POSE",
           "MEMORY_BUDGET", "MEMORY_BUDGET_ENV", "memory_budget", "check_memory"]

#: Controller values for MIDI-bound signals: None (defaults), a mapping {(ch, cc): value}, or a
#: recorded :class:`engine.rendering.controllers.ControllerTimeline` (values change over score time).
Controllers = object


def render_program(program: P.ScoreProgram, corpus: Corpus, *, seed: int | None = None,
                   duration: float | None = None, controllers: Controllers = None,
                   progress: bool = False) -> RenderResult:
    """Render a checked score program on an open corpus.

    Parameters
    ----------
    program : from :func:`engine.score.check_file` / ``check_text``.
    corpus : the :class:`corpus.store.Corpus` the program was checked against.
    seed : overrides the score's seed. duration : overrides its duration (seconds, > 0).
    controllers : MIDI controller values (see :data:`Controllers`); None uses binding defaults.
    progress : show a progress bar.

    Returns a :class:`RenderResult` with one Motion per dancer (``round(duration * fps)``
    frames at the score's fps) and the render's statistics.
    """
    dur = program.duration if duration is None else float(duration)
    if not (np.isfinite(dur) and dur > 0):
        raise GdanceError(f"duration must be a positive number of seconds, got {dur:g}")
    if dur > 24 * 3600:
        raise GdanceError(f"duration {dur:g} s is longer than 24 hours")
    check_memory(program, corpus, dur, overridden=duration is not None)
    if seed is not None:
        from engine.score.params import PARAMS

        p = PARAMS["seed"]
        try:
            whole = int(seed) == seed
        except (OverflowError, ValueError, TypeError):
            whole = False
        if not (whole and p.lo <= seed <= p.hi):
            raise GdanceError(f"seed must be a whole number {p.words()}, got {seed}")
    s = program.seed if seed is None else int(seed)

    started = _time.perf_counter()
    stream = StreamRender(program, corpus, s, dur, controllers, keep_events=True)
    parts: dict[str, list] = {d.name: [] for d in program.dancers}
    bar = progress_bar(total=stream.num_frames, desc="render", unit="frame", enabled=progress)
    while not stream.done:  # one block (RENDER_BLOCK frames each: memory stays bounded)
        before = stream.frame
        _, frames = stream.advance(RENDER_BLOCK)
        for name, f in frames.items():
            parts[name].append(f)
        bar.update(stream.frame - before)
    bar.close()
    dancers = {}
    for d in program.dancers:
        pos = np.concatenate([p for p, _ in parts[d.name]])
        rot = np.concatenate([r for _, r in parts[d.name]])
        dancers[d.name] = Motion(corpus.skeleton, float(program.fps), pos, rot, name=d.name)
    stats = stream.stats
    stats.frames = int(round(dur * program.fps))
    if stats.frames != stream.out:  # cannot happen: the timeline is rounded up
        raise AssertionError(f"rendered {stream.out} frames, needs {stats.frames}")
    stats.seconds = _time.perf_counter() - started
    voices = [concat_events(evs) for evs in stream.events.values()]
    return RenderResult(dancers, stats, voices)


#: Timeline frames per block of the offline render: big enough that per-block overhead does not
#: count (a 10-minute score at 60 fps is one block), small enough to bound memory on long scores.
RENDER_BLOCK = 60 * 60 * 15


#: Bytes of memory an offline render needs per frame, dancer and joint, all stages and the
#: written BVH together (measured: 200-250 on 43-joint renders of 4 to 16 minutes).
BYTES_PER_POSE = 256
#: Memory an offline render may need before it is refused up front (bytes): 16 GiB, about
#: 8 hours of one 43-joint dancer at 50 fps, 2 hours of four.
MEMORY_BUDGET = 16 << 30
#: Environment variable that sets another budget, in GiB (e.g. ``GDANCE_MEMORY_BUDGET=64``).
MEMORY_BUDGET_ENV = "GDANCE_MEMORY_BUDGET"


def memory_budget() -> int:
    """The render memory budget in bytes: :data:`MEMORY_BUDGET_ENV` if set, else :data:`MEMORY_BUDGET`."""
    value = os.environ.get(MEMORY_BUDGET_ENV)
    if value is None or not value.strip():
        return MEMORY_BUDGET
    try:
        gib = float(value)
    except ValueError:
        gib = math.nan
    if not (math.isfinite(gib) and gib > 0):
        raise GdanceError(f"{MEMORY_BUDGET_ENV} must be a positive number of GiB, got {value!r}")
    return int(gib * (1 << 30))


def check_memory(program: P.ScoreProgram, corpus: Corpus, duration: float, overridden: bool = False) -> None:
    """Refuse, before any work, a render whose frames x dancers x joints would need more
    memory than :func:`memory_budget`; the error names the score's duration line (or the
    override: ``--duration``, a MIDI file's length)."""
    fps = max(float(program.fps), float(corpus.fps))  # the timeline runs at the corpus rate
    frames = int(math.ceil(duration * fps))
    dancers = max(1, len(program.dancers))
    joints = corpus.skeleton.num_joints
    need = frames * dancers * joints * BYTES_PER_POSE
    budget = memory_budget()
    if need <= budget:
        return
    gb = lambda n: f"{n / (1 << 30):.3g} GiB"  # noqa: E731
    why = (f"a render of {_seconds(duration)} would need about {gb(need)} of memory ({frames:,} frames x {dancers} "
           f"dancer{'s' * (dancers != 1)} x {joints} joints), more than the budget of {gb(budget)}: render it in "
           f"parts (--duration) or set {MEMORY_BUDGET_ENV} (GiB)")
    pos = None if overridden else _duration_position(program)
    if pos is None:
        raise GdanceError(f"duration {duration:g} s (given for this render): {why}" if overridden
                          else f"duration: {why}", path=program.path)
    raise GdanceError(f"duration: {why}", path=pos.path, line=pos.line, column=pos.column)


def _seconds(s: float) -> str:
    return f"{s / 3600:.3g} h" if s >= 3600 else f"{s / 60:.3g} min" if s >= 60 else f"{s:.3g} s"


def _duration_position(program: P.ScoreProgram):
    """Where the score sets its duration (its file may be an include), or None."""
    if not program.path:
        return None
    try:
        from engine.score import ast, load

        loaded = load(program.path)
    except Exception:  # noqa: BLE001 -- only for the message: the file may have changed
        return None
    header = next((it for it in loaded.items if isinstance(it, ast.Header) and it.key == "duration"), None)
    return None if header is None else header.pos
