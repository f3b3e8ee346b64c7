"""The Python API: load a score, render it, write the dancers (docs/api.md).

::

    from engine.api import load_score, render
    program = load_score("scores/duet.gds")
    dancers = render(program, seed=7)          # {"lead": Motion, "follow": Motion}

The names are re-exported by the package :mod:`engine`, which loads this module on first use.
"""

from __future__ import annotations

import os
from typing import Any

from corpus.motion import Motion
from corpus.store import Corpus
from engine.rendering.inputs import as_program, load_score, open_corpus_for, score_from_text
from engine.rendering.offline import RenderResult, render_program
from engine.score import ScoreProgram

__all__ = ["load_score", "score_from_text", "open_corpus_for", "render", "render_result"]


def render_result(score: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None, *,
                  seed: int | None = None, duration: float | None = None,
                  controllers: Any = None, progress: bool = False) -> RenderResult:
    """Render a score and return the full :class:`RenderResult` (``.dancers``, ``.stats``).

    Same arguments as :func:`render`.
    """
    program = as_program(score, corpus)
    return render_program(program, open_corpus_for(program, corpus), seed=seed, duration=duration,
                          controllers=controllers, progress=progress)


def render(score: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None, *,
           seed: int | None = None, duration: float | None = None, controllers: Any = None,
           progress: bool = False) -> dict[str, Motion]:
    """Render a score to one :class:`~corpus.motion.Motion` per dancer, in score order.

    Parameters
    ----------
    score : a checked :class:`ScoreProgram`, a path to a ``.gds`` file, or score text (a
        ``str`` containing a newline is taken as text).
    corpus : an open :class:`corpus.Corpus`, a corpus file, ``"default"``, or ``None`` (the
        score's ``corpus`` line). Opened corpora are cached per path.
    seed : overrides the score's ``seed``; the same score, corpus and seed give identical frames.
    duration : overrides the score's duration, seconds (> 0).
    controllers : values for MIDI-bound parameters: ``None`` (binding defaults), a mapping
        ``{(channel, cc): value 0..127}``, or a :class:`ControllerTimeline` (values over time).
    progress : show a progress bar (stderr).

    Returns ``{dancer name: Motion}``; each motion has ``round(duration * fps)`` frames at the
    score's ``fps``, root positions in the corpus's file units (Y up),
    local joint rotations as unit quaternions (w, x, y, z). Write them with
    :func:`engine.write_output`.
    """
    return render_result(score, corpus, seed=seed, duration=duration, controllers=controllers,
                         progress=progress).dancers
