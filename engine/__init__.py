"""gdance engine: the score language, scheduler, grain resolution, mixing, rendering and live play.

The public API (every name is listed in docs/api.md)::

    import engine
    program = engine.load_score("scores/duet.gds")            # or engine.score_from_text(text)
    dancers = engine.render(program, seed=7)                  # {"lead": Motion, "follow": Motion}
    engine.write_output("duet.bvh", dancers)                  # one BVH with every dancer

    perf = engine.Performance(engine.load_score("scores/midi.gds"))
    perf.set((1, 1), 20.0)                                    # a bound parameter, in its units
    poses = perf.next_frame()                                 # [(root (3,), rotations (J, 4))]

Importing this package is light (numpy and the score language, no torch, no FAISS): every
name that reaches the renderer is loaded on first use (module ``__getattr__``), so
``gdance check`` stays instant.

``engine.render`` is the function :func:`render`. The renderer *module* of the same name is
still importable the usual ways (``from engine.render import render_program``,
``importlib.import_module("engine.render")``); only the package attribute is the function.
"""

from __future__ import annotations

import importlib
import os
import sys
import types
from typing import TYPE_CHECKING, Any

from corpus.errors import GdanceError
from corpus.motion import Motion

from .score import ScoreError, ScoreProgram, format_score, parse

if TYPE_CHECKING:  # heavy: only for type checkers
    from corpus.store import Corpus

    from .midi import ControllerTimeline
    from .performance import Performance
    from .render import RenderResult

__all__ = [
    "ControllerTimeline",
    "GdanceError",
    "Performance",
    "RenderResult",
    "ScoreError",
    "ScoreProgram",
    "format_score",
    "load_score",
    "parse",
    "read_dancers_bvh",
    "render",
    "render_result",
    "score_from_text",
    "write_output",
]

#: Names loaded on first attribute access: name -> (module, attribute).
_LAZY = {
    "ControllerTimeline": ("engine.midi", "ControllerTimeline"),
    "Performance": ("engine.performance", "Performance"),
    "RenderResult": ("engine.render", "RenderResult"),
    "read_dancers_bvh": ("engine.output", "read_dancers_bvh"),
    "write_output": ("engine.output", "write_output"),
}


def load_score(path: str | os.PathLike, corpus: str | None = None) -> ScoreProgram:
    """Parse and check the score file ``path`` (``.gds``) against the corpus it names.

    ``corpus``: a corpus file or ``"default"``, overriding the score's ``corpus`` line. Only
    the corpus's catalog is read (h5py, no torch). Raises :class:`ScoreError` whose message
    reads ``file:line:col: ...`` for any problem in the score.
    """
    from .api import load_score as _load

    return _load(path, corpus=corpus)


def score_from_text(text: str, corpus: str | None = None, path: str | None = None) -> ScoreProgram:
    """Parse and check score text (the ``.gds`` language, docs/score-language.md).

    ``corpus`` overrides the score's ``corpus`` line; ``path`` names the text in error
    messages (``include`` paths are relative to the working directory).
    """
    from .api import score_from_text as _from_text

    return _from_text(text, corpus=corpus, path=path)


def _program(score: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None) -> ScoreProgram:
    if isinstance(score, ScoreProgram):
        return score
    # The score is checked against the corpus it will render from.
    spec = corpus if isinstance(corpus, str) else None
    if corpus is not None and not isinstance(corpus, str) and getattr(corpus, "path", None) is not None:
        spec = str(corpus.path)
    if isinstance(score, str) and "\n" in score:
        return score_from_text(score, corpus=spec)
    return load_score(score, corpus=spec)


def render_result(score: ScoreProgram | str | os.PathLike, corpus: str | Corpus | None = None, *,
                  seed: int | None = None, duration: float | None = None,
                  controllers: Any = None, progress: bool = False) -> RenderResult:
    """Render a score and return the full :class:`RenderResult` (``.dancers``, ``.stats``).

    Same arguments as :func:`render`.
    """
    from .api import render as _render

    program = _program(score, corpus)
    return _render(program, corpus, seed=seed, duration=duration, controllers=controllers, progress=progress)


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
    local joint rotations as unit quaternions (w, x, y, z). Write them with :func:`write_output`.
    """
    return render_result(score, corpus, seed=seed, duration=duration, controllers=controllers,
                         progress=progress).dancers


def __getattr__(name: str) -> Any:
    """Load a public name that needs the renderer the first time it is used."""
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'engine' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


class _EngineModule(types.ModuleType):
    """Keeps ``engine.render`` the function: importing the submodule ``engine.render`` would
    otherwise rebind the package attribute to the module (the import system sets it)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "render" and isinstance(value, types.ModuleType):
            return  # the module stays reachable through sys.modules["engine.render"]
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _EngineModule
