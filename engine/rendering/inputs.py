"""What a render starts from: a checked score program and the open corpus it renders from.

A program comes from a score file, score text or is given checked (:func:`as_program`); its
corpus is the one the caller names or the one the score's ``corpus`` line names, opened once per
path in this process (:func:`open_corpus_for`). Checking reads only the corpus's catalog
(h5py, no torch).
"""

from __future__ import annotations

import os

from corpus.store import Corpus
from engine.score import ScoreProgram, catalog_for, check_file, check_text, load_text

__all__ = ["load_score", "score_from_text", "as_program", "open_corpus_for"]

_CORPORA: dict[str, Corpus] = {}


def load_score(path: str | os.PathLike, corpus: str | None = None) -> ScoreProgram:
    """Parse and check the score file ``path`` (``.gds``) against the corpus it names.

    ``corpus``: a corpus file or ``"default"``, overriding the score's ``corpus`` line. Only
    the corpus's catalog is read (h5py, no torch). Raises :class:`~engine.score.ScoreError`
    whose message reads ``file:line:col: ...`` for any problem in the score.
    """
    return check_file(path, corpus=corpus)


def score_from_text(text: str, corpus: str | None = None, path: str | None = None) -> ScoreProgram:
    """Parse and check score text (the ``.gds`` language, docs/score-language.md).

    ``corpus`` overrides the score's ``corpus`` line; ``path`` names the text in error
    messages (``include`` paths are relative to the working directory).
    """
    loaded = load_text(text, path)
    return check_text(text, catalog_for(loaded, corpus), path)


def as_program(score: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None) -> ScoreProgram:
    """``score`` as a checked program: a :class:`ScoreProgram` as it is, a ``str`` containing a
    newline as score text, anything else as a score file; checked against ``corpus`` (an open
    corpus, a corpus file, ``"default"``) or, when ``None``, the score's own ``corpus`` line."""
    if isinstance(score, ScoreProgram):
        return score
    spec = corpus if isinstance(corpus, str) else None
    if isinstance(corpus, Corpus) and corpus.path is not None:
        spec = str(corpus.path)
    if isinstance(score, str) and "\n" in score:
        return score_from_text(score, corpus=spec)
    return load_score(score, corpus=spec)


def open_corpus_for(program: ScoreProgram, corpus: str | Corpus | None = None) -> Corpus:
    """The corpus a program renders from: ``corpus`` if given, else the score's; opened once per path."""
    if isinstance(corpus, Corpus):
        return corpus
    spec = program.corpus if corpus is None else corpus
    key = os.path.abspath(spec) if spec != "default" else "default"
    if key not in _CORPORA:
        _CORPORA[key] = Corpus.open(spec)
    return _CORPORA[key]
