"""Atomic file output: write beside the target, fsync, then ``os.replace``.

A crash or ``kill -9`` mid-write leaves the previous file (or none) in place, never a
partial one, and readers that have the old file open keep a consistent view.

What a replace keeps and refuses:

* a replaced file keeps its permission bits (the temporary gets the target's mode before the
  move); a new file gets ``0644``;
* a target without any write permission (``chmod a-w``) is refused (``PermissionError``):
  moving a file into place needs only the folder's permission, so without this check a
  read-only file would be silently replaced;
* the temporary is named ``.NAME.tmp-PID-RANDOM[SUFFIX].tmp`` beside ``NAME``. One left
  behind by a killed writer (its process no longer runs) is removed by the next write of
  ``NAME``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "check_writable", "scratch_path", "stale_temporaries"]

#: Mode of a file that did not exist before.
NEW_FILE_MODE = 0o644


def _prefix(name: str) -> str:
    return f".{name}.tmp-"


def check_writable(path: str | os.PathLike) -> None:
    """Raise ``PermissionError`` if ``path`` exists and no one may write it (mode without
    any write bit): an atomic write must not replace it."""
    try:
        st = os.stat(path)
    except OSError:
        return
    if stat.S_ISREG(st.st_mode) and not st.st_mode & 0o222:
        raise PermissionError(errno.EACCES, "read-only file: give it write permission or write elsewhere",
                              str(path))


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Temporaries of ``path`` left by writers whose process no longer runs."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    pattern = re.compile(re.escape(_prefix(path.name)) + r"(\d+)-[^/]*\.tmp\Z")
    out = []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return out
    for e in entries:
        m = pattern.match(e.name)
        if m and not _pid_alive(int(m.group(1))):
            out.append(parent / e.name)
    return out


def _remove_stale(path: Path) -> None:
    for p in stale_temporaries(path):
        with contextlib.suppress(OSError):
            p.unlink()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success move it into place.

    On any exception the temporary file is removed and ``path`` is untouched. A replaced file
    keeps its mode; a read-only target raises ``PermissionError`` before anything is written
    (module docstring).
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    check_writable(path)
    _remove_stale(path)
    fd, tmp = tempfile.mkstemp(prefix=f"{_prefix(path.name)}{os.getpid()}-", suffix=suffix + ".tmp", dir=parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        try:
            mode = stat.S_IMODE(os.stat(path).st_mode)
        except OSError:
            mode = NEW_FILE_MODE
        check_writable(path)  # made read-only while this was written: still not replaced
        os.chmod(tmp_path, mode)
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


@contextlib.contextmanager
def scratch_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a scratch file beside ``path``, named as its temporaries are (so one left by a
    killed writer is removed by the next write of ``path``); removed when the block ends."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f"{_prefix(path.name)}{os.getpid()}-", suffix=suffix + ".tmp", dir=parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
