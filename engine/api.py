"""The Python API: load a score, open its corpus, render.

::

    from engine.api import load_score, render
    program = load_score("scores/duet.gds")
    result = render(program, seed=7)           # RenderResult: .dancers {name: Motion}, .stats
"""

from __future__ import annotations

import os

from corpus.store import Corpus
from engine.render import RenderResult, render_program
from engine.score import ScoreProgram, check_file, check_text, load_text, catalog_for

__all__ = ["load_score", "score_from_text", "open_corpus_for", "render"]

_CORPORA: dict[str, Corpus] = {}


def load_score(path: str | os.PathLike, corpus: str | None = None) -> ScoreProgram:
    """Parse and check a score file against the corpus it names (or ``corpus``)."""
    return check_file(path, corpus=corpus)


def score_from_text(text: str, corpus: str | None = None, path: str | None = None) -> ScoreProgram:
    """Parse and check score text (``include`` paths are relative to the working directory)."""
    loaded = load_text(text, path)
    return check_text(text, catalog_for(loaded, corpus), path)


def open_corpus_for(program: ScoreProgram, corpus: str | Corpus | None = None) -> Corpus:
    """The corpus a program renders from: ``corpus`` if given, else the score's; opened once per path."""
    if isinstance(corpus, Corpus):
        return corpus
    spec = program.corpus if corpus is None else corpus
    key = os.path.abspath(spec) if spec != "default" else "default"
    if key not in _CORPORA:
        _CORPORA[key] = Corpus.open(spec)
    return _CORPORA[key]


def render(program: ScoreProgram, corpus: str | Corpus | None = None, *, seed: int | None = None,
           duration: float | None = None, controllers=None, progress: bool = False) -> RenderResult:
    """Render a checked program; see :func:`engine.render.render_program`."""
    return render_program(program, open_corpus_for(program, corpus), seed=seed, duration=duration,
                          controllers=controllers, progress=progress)
