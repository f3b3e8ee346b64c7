"""Bounds on what gdance reads: file sizes, line lengths, joint counts, frame rates.

Each bound lies far above what real recordings and scores need, so that a hostile or broken
file (``/dev/zero``, a 10 MB line, a million joints, ``Frame Time: 1e-300``) is refused at
once with one clear error instead of running out of memory or time. docs/motion.md and
docs/score-language.md list them. :func:`read_limited` reads at most ``limit + 1`` bytes of a
file, never the whole of it first.
"""

from __future__ import annotations

import os
import stat

from .errors import GdanceError

__all__ = ["MAX_BVH_BYTES", "MAX_BVH_LINE", "MAX_JOINTS", "MAX_BVH_VALUES", "MAX_JOINT_FRAMES",
           "MIN_FPS", "MAX_FPS", "MAX_VALUE_CHARS", "MAX_MODEL_BYTES", "check_fps", "format_size",
           "read_limited"]

#: Largest BVH file read (an hour of a 100-joint skeleton at 120 fps is about 1.3 GB).
MAX_BVH_BYTES = 2 << 30
#: Longest line of a BVH hierarchy, in characters (real ones hold one statement: < 200).
MAX_BVH_LINE = 64 << 10
#: Longest number on a BVH frame line, in characters: a frame line of ``C`` values may be
#: ``C * (MAX_VALUE_CHARS + 1) + MAX_VALUE_CHARS`` characters long at most.
MAX_VALUE_CHARS = 64
#: Most joints (and most End Sites) of a BVH skeleton (real ones have 20 to a few hundred).
MAX_JOINTS = 10_000
#: Most channel values of a BVH file (``Frames`` x channels: 2 GB as float64).
MAX_BVH_VALUES = 250_000_000
#: Most joint poses of a BVH file (``Frames`` x joints: 4 GB of float32 quaternions).
MAX_JOINT_FRAMES = 250_000_000
#: Frame rates a recording or a resampling may have, in frames per second.
MIN_FPS = 0.01
MAX_FPS = 10_000.0
#: Largest model file read (the shipped ones are a few MB).
MAX_MODEL_BYTES = 2 << 30

_CHUNK = 1 << 20


def format_size(n: int) -> str:
    """``4 MiB``, ``64 KiB``, ``2 GiB``, ``1,234 bytes``: a size as the limits are written."""
    for unit, shift in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift and n % (1 << (shift - 4)) == 0:
            v = n / (1 << shift)
            return f"{v:g} {unit}"
    return f"{n:,} bytes"


def check_fps(value: float | None, what: str, error: type[GdanceError] = GdanceError,
              path: str | None = None, line: int | None = None) -> None:
    """Refuse a frame rate outside :data:`MIN_FPS` .. :data:`MAX_FPS` (``None`` passes)."""
    if value is None:
        return
    ok = isinstance(value, (int, float)) and MIN_FPS <= value <= MAX_FPS
    if not ok:
        raise error(f"{what} must be between {MIN_FPS:g} and {MAX_FPS:g} frames per second, got {value:g}",
                    path, line)


def read_limited(path: str | os.PathLike, limit: int, what: str = "file",
                 error: type[GdanceError] = GdanceError, refuse_nul: bool = False) -> bytes:
    """The bytes of ``path``, refused (``error``, naming the path) if there are more than ``limit``.

    Reads at most ``limit + 1`` bytes, in chunks, so ``/dev/zero`` or a growing pipe cost
    no more than the limit; a regular file larger than the limit is refused before reading.
    ``refuse_nul``: a NUL byte means "not a text file", found in the first chunk that has one
    (``/dev/zero`` is refused after one chunk). ``OSError`` from opening or reading propagates.
    """
    path = str(path)
    with open(path, "rb") as fh:
        st = os.fstat(fh.fileno())
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(21, "is a directory", path)
        if stat.S_ISREG(st.st_mode) and st.st_size > limit:
            raise error(f"{what} is too large ({st.st_size:,} bytes; at most {format_size(limit)})", path)
        chunks: list[bytes] = []
        total = lines = 0
        while True:
            want = _CHUNK if not stat.S_ISREG(st.st_mode) else max(_CHUNK, st.st_size + 1 - total)
            chunk = fh.read(min(want, limit + 1 - total))
            if not chunk:
                break
            if refuse_nul:
                nul = chunk.find(b"\x00")
                if nul >= 0:
                    raise error("not a text file (contains NUL bytes)", path, lines + chunk.count(b"\n", 0, nul) + 1)
                lines += chunk.count(b"\n")
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise error(f"{what} is too large (more than {format_size(limit)})", path)
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)
