"""What names a corpus file or a recording: ``"default"``, take names, folders of recordings."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

from ..errors import CorpusError

__all__ = ["DEFAULT_CORPUS", "resolve_corpus", "take_name", "expand_inputs"]

#: The embedded default corpus (package data). The string "default" names it everywhere.
DEFAULT_CORPUS = Path(__file__).parent.parent / "data" / "default.h5"


def resolve_corpus(path_or_default: str | os.PathLike) -> Path:
    """The corpus file meant by a command-line or score value: ``"default"`` is the embedded one."""
    if str(path_or_default) == "default":
        return DEFAULT_CORPUS
    return Path(path_or_default)


def take_name(path: str | os.PathLike) -> str:
    """Take name of a recording: its file stem without a trailing ``_scaled`` (``61_03``)."""
    stem = Path(path).stem
    return stem[: -len("_scaled")] if stem.endswith("_scaled") and len(stem) > len("_scaled") else stem


def expand_inputs(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """BVH files named directly or found in folders (``*.bvh``, sorted, recursive)."""
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() == ".bvh")
            if not found:
                raise CorpusError("no .bvh files in this folder", path=str(p))
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise CorpusError("file not found", path=str(p))
    return out
