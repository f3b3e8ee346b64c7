"""Model files on disk (safetensors, written atomically) and the embedded default models."""

from __future__ import annotations

from pathlib import Path

from ..atomic import atomic_write_bytes
from ..errors import CorpusError
from .grain_model import GrainModel

__all__ = ["DEFAULT_MODELS_DIR", "DEFAULT_MODELS", "save_model", "load_model", "load_default_models"]

#: Folder of the embedded default models (package data).
DEFAULT_MODELS_DIR = Path(__file__).parent.parent / "data" / "models"
#: Embedded default models, by scale name (grain length in frames at 50 fps).
DEFAULT_MODELS: dict[str, Path] = {name: DEFAULT_MODELS_DIR / f"{name}.safetensors" for name in ("8", "64")}


def save_model(model: GrainModel, path: str | Path, half: bool = False) -> None:
    """Write ``model`` to ``path`` atomically (safetensors)."""
    atomic_write_bytes(path, model.to_bytes(half=half))



def load_model(path: str | Path) -> GrainModel:
    """Read a model file written by :func:`save_model`; :class:`CorpusError` if missing or invalid."""
    from .fileformat import read_model_file

    return GrainModel.from_bytes(read_model_file(path), source=str(path))


def load_default_models() -> dict[str, GrainModel]:
    """The embedded default models that exist, by scale name (``CorpusError`` if none)."""
    found = {name: load_model(p) for name, p in DEFAULT_MODELS.items() if p.exists()}
    if not found:
        raise CorpusError(f"no default models in {DEFAULT_MODELS_DIR} (train them: see docs/models.md)")
    return found
