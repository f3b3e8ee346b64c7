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

import time as _time

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion
from corpus.progress import progress_bar
from corpus.store import Corpus
from engine.rendering.events import RenderResult, RenderStats, concat_events
from engine.rendering.stream import StreamRender
from engine.score import program as P

__all__ = ["RenderStats", "RenderResult", "render_program", "Controllers", "RENDER_BLOCK"]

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
