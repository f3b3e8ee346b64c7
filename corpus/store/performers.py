"""Who danced a take: ``--performer``, a ``takes.csv`` manifest beside the recordings, or the
CMU name pattern.

A user with many recordings keeps them in folders; a folder names who is in which file with
a small CSV file, ``takes.csv``, that any spreadsheet writes::

    file,performer
    60_*.bvh,lead
    61_*.bvh,follow

``file`` is a file name or a shell pattern (``*``, ``?``, ``[...]``) matched against the
recording's file name; the first matching row wins. Other columns are ignored. The manifest
of a recording is the ``takes.csv`` in its own folder. A take no manifest row names gets its
performer from its name when it follows the CMU database's ``SUBJECT_TRIAL`` pattern
(``60_03`` -> ``60``), else none: the empty string, shown as "unknown".
"""

from __future__ import annotations

import csv
import fnmatch
import io
import os
import re
from functools import lru_cache
from pathlib import Path

from ..errors import CorpusError

__all__ = ["MANIFEST_NAME", "UNKNOWN", "performer_from_name", "read_manifest", "performer_of", "check_performer"]

#: The manifest file a folder of recordings may hold.
MANIFEST_NAME = "takes.csv"
#: How a take without a performer is shown (it is stored as the empty string).
UNKNOWN = "unknown"
_CMU = re.compile(r"(\d{1,3})_\d{1,3}")
_MAX_MANIFEST_BYTES = 4 << 20


def performer_from_name(take: str) -> str:
    """The performer a take's name implies: the subject of a CMU ``SUBJECT_TRIAL`` name
    (``"60_03"`` -> ``"60"``), else ``""`` (unknown)."""
    m = _CMU.fullmatch(take)
    return m.group(1) if m else ""


def check_performer(name: str, where: str | None = None, path: str | None = None) -> str:
    """``name`` stripped; one clear error for an empty, multi-line or over-long one."""
    n = name.strip()
    if not n or len(n) > 200 or any(c in n for c in "\r\n\t\0"):
        raise CorpusError(f"invalid performer name {name!r}{' (' + where + ')' if where else ''}: one line of "
                          "1 to 200 characters", path=path)
    return n


@lru_cache(maxsize=64)
def _manifest(path: str, mtime_ns: int, size: int) -> tuple[tuple[str, str], ...]:
    try:
        with open(path, "rb") as fh:
            data = fh.read(_MAX_MANIFEST_BYTES + 1)
    except OSError as e:
        raise CorpusError(f"cannot read: {e.strerror}", path=path) from None
    if len(data) > _MAX_MANIFEST_BYTES:
        raise CorpusError(f"larger than {_MAX_MANIFEST_BYTES >> 20} MiB: not a takes manifest", path=path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise CorpusError("not UTF-8 text", path=path) from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return ()
    header = [h.strip().lower() for h in rows[0]]
    if "file" not in header or "performer" not in header:
        raise CorpusError("the first line must name the columns file and performer (e.g. file,performer)",
                          path=path, line=1)
    fi, pi = header.index("file"), header.index("performer")
    out = []
    for ln, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) <= max(fi, pi) or not row[fi].strip():
            raise CorpusError("a row needs a file (name or pattern) and a performer", path=path, line=ln)
        out.append((row[fi].strip(), check_performer(row[pi], "column performer", f"{path}:{ln}")))
    return tuple(out)


def read_manifest(path: str | os.PathLike) -> tuple[tuple[str, str], ...]:
    """The ``(file pattern, performer)`` rows of a ``takes.csv`` file, in file order."""
    p = Path(path)
    st = p.stat()
    return _manifest(str(p), st.st_mtime_ns, st.st_size)


def performer_of(recording: str | os.PathLike, take: str, override: str | None = None) -> str:
    """The performer of ``recording`` (take name ``take``): ``override`` (``--performer``), else
    the first matching row of the ``takes.csv`` beside it, else :func:`performer_from_name`."""
    if override is not None:
        return check_performer(override, "--performer")
    p = Path(recording)
    manifest = p.parent / MANIFEST_NAME
    if manifest.is_file():
        for pattern, who in read_manifest(manifest):
            if fnmatch.fnmatchcase(p.name, pattern) or fnmatch.fnmatchcase(take, pattern):
                return who
    return performer_from_name(take)
