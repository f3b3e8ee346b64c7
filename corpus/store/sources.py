"""The models a corpus build encodes with: from the command line, or the ones a corpus embeds."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from ..errors import CorpusError
from .corpus import Corpus
from .fileformat import check_model_blob
from .records import ScaleSource

if TYPE_CHECKING:  # heavy imports only for type checkers
    from ..model import GrainModel

__all__ = ["load_corpus_models", "load_scale_sources"]


def load_corpus_models(path_or_default: str | os.PathLike) -> dict[str, "GrainModel"]:
    """Every model embedded in a corpus file, by scale name (imports torch)."""
    c = Corpus.open(path_or_default)
    return {name: c.model(name) for name in c.scales}


def load_scale_sources(specs: Sequence[str], hops: dict[str, int] | None = None) -> list[ScaleSource]:
    """Models for a build from command-line values: ``"default"`` (every embedded default
    model) or a path to a model file; the file's bytes are embedded unchanged."""
    from ..limits import MAX_MODEL_BYTES, read_limited
    from ..model import DEFAULT_MODELS, GrainModel

    hops = hops or {}
    out: list[ScaleSource] = []
    for spec in specs or ["default"]:
        if spec == "default":
            files = [p for p in DEFAULT_MODELS.values() if p.exists()]
            if not files:
                raise CorpusError("the default models are not there yet (corpus/data/models/*.safetensors; "
                                  "see docs/models.md), pass --model PATH")
        else:
            files = [Path(spec)]
        for p in files:
            try:
                blob = read_limited(p, MAX_MODEL_BYTES, "model file", CorpusError)
            except FileNotFoundError:
                raise CorpusError("model file not found", path=str(p)) from None
            except OSError as e:
                raise CorpusError(f"cannot read model file: {e.strerror}", path=str(p)) from None
            check_model_blob(blob, hashlib.sha256(blob).hexdigest(), p.stem, str(p))
            model = GrainModel.from_bytes(blob, source=str(p))
            out.append(ScaleSource(model, blob=blob, hop=hops.get(str(model.config.name))))
    unknown = set(hops) - {s.name for s in out}
    if unknown:
        raise CorpusError(f"--hop given for unknown scale(s) {', '.join(sorted(unknown))}")
    return out
