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
``gdance check`` stays instant. The sub-packages are the layers, each importing only those
below it (docs/architecture.md): ``cli`` > ``api`` > ``live`` | ``views`` > ``rendering`` > ``score``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from corpus.errors import GdanceError
from corpus.lazy import lazy_names

from .score import ScoreError, ScoreProgram, format_score, parse

if TYPE_CHECKING:  # heavy: only for type checkers
    from .api import render, render_result
    from .live.performance import Performance
    from .rendering.controllers import ControllerTimeline
    from .rendering.inputs import load_score, score_from_text
    from .rendering.offline import RenderResult
    from .rendering.output import read_dancers_bvh, write_output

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
    "ControllerTimeline": ("engine.rendering.controllers", "ControllerTimeline"),
    "Performance": ("engine.live.performance", "Performance"),
    "RenderResult": ("engine.rendering.offline", "RenderResult"),
    "load_score": ("engine.rendering.inputs", "load_score"),
    "read_dancers_bvh": ("engine.rendering.output", "read_dancers_bvh"),
    "render": ("engine.api", "render"),
    "render_result": ("engine.api", "render_result"),
    "score_from_text": ("engine.rendering.inputs", "score_from_text"),
    "write_output": ("engine.rendering.output", "write_output"),
}


__getattr__, __dir__ = lazy_names(__name__, globals(), _LAZY)
