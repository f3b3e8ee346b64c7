"""Analysing a music file once: results kept in the user's cache, keyed by the file's content.

The cache folder is ``$GDANCE_CACHE/music`` if set, else ``$XDG_CACHE_HOME/gdance/music``,
else ``~/.cache/gdance/music``; one ``.npz`` per analysed recording, named by the SHA-256 of
its bytes and :data:`~.analysis.ANALYSIS_VERSION`, so a renamed or copied file is found again
and an edited one is analysed anew. Reading a cached analysis imports no audio library.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path

import numpy as np

from corpus.atomic import atomic_path
from corpus.errors import GdanceError
from engine.music.analysis import ANALYSIS_VERSION, MusicAnalysis, analyze_signal
from engine.music.audio import read_audio

__all__ = ["analyze", "cache_dir", "file_sha256"]

_MEMO: dict[tuple[str, str], MusicAnalysis] = {}


def cache_dir() -> Path:
    """The folder cached analyses live in (module docstring)."""
    if os.environ.get("GDANCE_CACHE"):
        return Path(os.environ["GDANCE_CACHE"]) / "music"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "gdance" / "music"


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of the file's bytes (read in 1 MB blocks)."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except FileNotFoundError:
        raise GdanceError("music file not found", str(path)) from None
    except OSError as e:
        raise GdanceError(f"cannot read the music file ({e.strerror or e})", str(path)) from None
    return h.hexdigest()


def analyze(path: str | os.PathLike, *, use_cache: bool = True) -> MusicAnalysis:
    """The :class:`MusicAnalysis` of the music file ``path``: from the cache when there, else
    analysed (a few seconds for a 3-minute track) and cached. Kept in memory per process too."""
    p = Path(path)
    if not p.is_file():
        raise GdanceError("music file not found", str(path))
    digest = file_sha256(p)
    key = (digest, str(p))
    if use_cache and key in _MEMO:
        return _MEMO[key]
    cached = cache_dir() / f"{digest}-v{ANALYSIS_VERSION}.npz"
    result = None
    if use_cache and cached.is_file():
        try:
            with np.load(cached, allow_pickle=False) as a:
                if int(a["version"]) == ANALYSIS_VERSION and str(a["sha256"]) == digest:
                    result = MusicAnalysis.from_arrays(a, source=str(p))
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            result = None  # a damaged cache entry is analysed again and rewritten
    if result is None:
        y, sr = read_audio(p)
        result = analyze_signal(y, sr)
        result.sha256, result.source = digest, str(p)
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(cached, suffix=".npz") as tmp:
                with open(tmp, "wb") as f:
                    np.savez(f, **result.to_arrays())
        except OSError:
            pass  # a read-only cache costs time, never the render
    _MEMO[key] = result
    return result
