"""BVH reading and writing.

The reader accepts what real files contain: any Euler order per joint, 0 to 6 channels on
any joint (position channels on a non-root joint replace its OFFSET, Bandai-Namco style),
End Sites (named or not), unwrapped angles beyond +-180 degrees, tabs, CRLF, lone-CR and
trailing spaces, blank lines, keywords and channel names in any letter case, a UTF-8 byte
order mark, and joint names containing spaces (joined with ``_``, as Blender does). The
MOTION block is parsed in one vectorized pass (plain ``%f`` decimals by
:func:`corpus.numtext.parse_decimal_rows`, anything else by ``numpy.loadtxt``'s C parser); only
when that fails does a slower scan run to name the offending line.

Every problem raises :class:`~corpus.errors.BVHError` with the file and line number. Work is
bounded (:mod:`corpus.limits`): at most 2 GiB of file, 10,000 joints, 64 KiB hierarchy lines,
frame lines no longer than their values need, 0.01 to 10,000 fps; the hierarchy is read in
time linear in its joints and a file is refused as soon as it passes a bound.

The writer emits the layout Blender's importer needs (one statement per line, ``{`` on its
own line, a ``CHANNELS`` line on every joint) with offsets that read back bit-exact as
float32 and Euler angles that are continuous along time (see
:func:`corpus.quat.to_euler_continuous`).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from . import quat
from .atomic import atomic_write_bytes
from .errors import BVHError
from .limits import (MAX_BVH_BYTES, MAX_BVH_LINE, MAX_BVH_VALUES, MAX_FPS, MAX_JOINT_FRAMES, MAX_JOINTS,
                     MAX_VALUE_CHARS, MIN_FPS, check_fps, format_size, read_limited)
from .motion import EndSite, Motion, Skeleton
from .numtext import parse_decimal_rows

__all__ = ["read_bvh", "parse_bvh", "write_bvh", "format_bvh", "format_bvh_bytes", "motion_channels", "BVHWriter"]

#: lower-case channel name -> canonical spelling
_CHANNEL_NAMES = {c.lower(): c for c in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_MOTION_LINE = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", flags=re.MULTILINE | re.IGNORECASE)
_FRAMES = re.compile(r"Frames\s*:\s*(.*)", flags=re.IGNORECASE)
_FRAME_TIME = re.compile(r"Frame\s+Time\s*:\s*(.*)", flags=re.IGNORECASE)
#: what a motion value may look like (stricter than Python's float(), which takes "1_0")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)",
                     flags=re.IGNORECASE | re.ASCII)


def read_bvh(path: str | os.PathLike, fps: float | None = None, name: str | None = None) -> Motion:
    """Read a BVH file into a :class:`Motion`.

    Parameters
    ----------
    path : path-like
    fps : float, optional
        The true frame rate, overriding the header's ``Frame Time`` (some files lie: the
        CMU salsa takes say 120 fps and are 60 fps). Default: ``1 / Frame Time``.
    name : str, optional
        Label for the motion; default the file stem.

    ``motion.meta["header_frame_time"]`` keeps the header's ``Frame Time`` (seconds).
    """
    path = Path(path)
    try:
        data = read_limited(path, MAX_BVH_BYTES, "BVH file", BVHError, refuse_nul=True)
    except FileNotFoundError:
        raise BVHError("file not found", str(path)) from None
    except IsADirectoryError:
        raise BVHError("is a directory, not a BVH file", str(path)) from None
    except OSError as e:
        raise BVHError(f"cannot read: {e.strerror}", str(path)) from None
    return parse_bvh(data, source=str(path), fps=fps, name=path.stem if name is None else name)


def _decode(data: bytes, source: str) -> str:
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise BVHError("UTF-16 text is not supported: save the file as UTF-8 or ASCII", source, 1)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise BVHError("not a text file (contains NUL bytes)", source, data[:nul].count(b"\n") + 1)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise BVHError(f"not a text file (invalid UTF-8 byte 0x{data[e.start]:02x})", source, line) from None


def parse_bvh(data: bytes | str, source: str = "<string>", fps: float | None = None, name: str = "") -> Motion:
    """Parse BVH text (``bytes`` or ``str``) into a :class:`Motion`; see :func:`read_bvh`.

    ``source`` names the text in error messages.
    """
    raw = None
    if len(data) > MAX_BVH_BYTES:
        raise BVHError(f"BVH file is too large (more than {format_size(MAX_BVH_BYTES)})", source)
    if isinstance(data, (bytes, bytearray, memoryview)):
        raw = bytes(data)
        text = _decode(raw, source)
        if not raw.isascii():  # then character and byte offsets differ
            raw = None
    else:
        text = data
    if "\x00" in text:
        raise BVHError("not a text file (contains NUL bytes)", source, text[: text.index("\x00")].count("\n") + 1)
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise BVHError(f"fps must be a positive number, got {fps}", source)
    check_fps(fps, "the frame rate", BVHError, source)
    text = text.removeprefix("\ufeff")
    if "\r" in text and "\n" not in text:  # classic Mac line ends
        text = text.replace("\r", "\n")
        raw = None
    first = re.match(r"\s*(\S+)", text)
    if first is None:
        raise BVHError("empty file", source, 1)
    if first.group(1).upper() != "HIERARCHY":
        raise BVHError(f"not a BVH file: expected 'HIERARCHY' at the start, found '{first.group(1)[:30]}'", source,
                       text[: first.start(1)].count("\n") + 1)
    m = _MOTION_LINE.search(text)
    if m is None:
        _parse_hierarchy(text, source)  # names the unclosed brace or other defect, if any
        raise BVHError("no MOTION section after the hierarchy (file truncated?)", source, text.rstrip().count("\n") + 1)
    head = text[: m.start()]
    skel = _parse_hierarchy(head, source)
    motion_line = head.count("\n") + 1
    return _parse_motion(text, raw, m.end(), motion_line, skel, source, fps, name)


# --- hierarchy ----------------------------------------------------------------------------
class _Tokens:
    """Whitespace/brace tokens of the hierarchy, each with its line number, read a line at a
    time as the parser asks for them (a file is refused at the first line or joint past a
    bound, whatever follows it)."""

    def __init__(self, text: str, source: str):
        self.items: list[tuple[str, int]] = []
        self.pos = 0
        self.source = source
        self._text = text
        self._lines = self._read_lines(text)
        self._last_line: int | None = None

    def _read_lines(self, text: str):
        n, pos, lineno = len(text), 0, 1
        while pos <= n:
            end = text.find("\n", pos)
            end = n if end < 0 else end
            if end - pos > MAX_BVH_LINE:
                raise BVHError(f"line is too long for a BVH hierarchy ({end - pos:,} characters; at most "
                               f"{MAX_BVH_LINE:,})", self.source, lineno)
            yield lineno, text[pos:end]
            pos, lineno = end + 1, lineno + 1

    def _fill(self) -> bool:
        """At least one token at ``pos`` (reading lines as needed); False at the end of the text."""
        while self.pos >= len(self.items):
            line = next(self._lines, None)
            if line is None:
                return False
            lineno, s = line
            toks = _TOKEN.findall(s)
            if toks:
                self.items.extend(zip(toks, [lineno] * len(toks)))
        return True

    @property
    def last_line(self) -> int:
        """The last line that has something on it."""
        if self._last_line is None:
            self._last_line = self._text.rstrip().count("\n") + 1
        return self._last_line

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) or self._fill() else None

    def line(self) -> int:
        return self.items[self.pos][1] if self.pos < len(self.items) or self._fill() else self.last_line

    def next(self, what: str, open_line: int | None = None) -> str:
        if self.pos >= len(self.items) and not self._fill():
            where = f" (the '{{' on line {open_line} is never closed)" if open_line else ""
            raise BVHError(f"unexpected end of hierarchy, expected {what}{where}", self.source, self.last_line)
        t = self.items[self.pos][0]
        self.pos += 1
        return t

    def keyword(self, word: str, open_line: int | None = None) -> None:
        line = self.line()
        t = self.next(f"'{word}'", open_line)
        if t.upper() != word.upper():
            raise BVHError(f"expected '{word}', found '{t[:40]}'", self.source, line)

    def rest_of_line(self, line: int) -> list[str]:
        """The next tokens that lie on line ``line``, up to a ``{``."""
        out = []
        while (self.pos < len(self.items) or self._fill()) and self.items[self.pos][1] == line and self.items[self.pos][0] != "{":
            out.append(self.items[self.pos][0])
            self.pos += 1
        return out

    def number(self, what: str, open_line: int | None = None) -> float:
        line = self.line()
        t = self.next(what, open_line)
        if not _NUMBER.fullmatch(t):
            raise BVHError(f"expected a number for {what}, found '{t[:40]}'", self.source, line)
        v = float(t)
        if not math.isfinite(v):
            raise BVHError(f"{what} is not finite ({t})", self.source, line)
        return v


def _shown(name: str) -> str:
    """A joint name as error messages quote it: at most 40 characters."""
    return name if len(name) <= 40 else name[:37] + "..."


def _parse_hierarchy(head: str, source: str) -> Skeleton:
    """The skeleton described by ``head`` (the text before the MOTION line)."""
    tk = _Tokens(head, source)
    tk.keyword("HIERARCHY")
    line = tk.line()
    t = tk.next("'ROOT'")
    if t.upper() != "ROOT":
        raise BVHError(f"expected 'ROOT' after HIERARCHY, found '{t[:40]}'", source, line)
    names: list[str] = []
    seen: set[str] = set()  # the names, for a membership test in constant time
    parents: list[int] = []
    offsets: list[tuple[float, ...]] = []
    channels: list[tuple[str, ...]] = []
    ends: list[EndSite] = []
    # An explicit stack (joint index, line of its '{') rather than recursion: no depth limit.
    stack: list[tuple[int, int]] = []

    def open_joint(parent: int, line: int) -> None:
        """Read a joint's name, '{', OFFSET and CHANNELS; ``line`` holds its ROOT/JOINT keyword."""
        words = tk.rest_of_line(line)
        if not words:
            raise BVHError("expected a joint name", source, line)
        name = "_".join(words)  # Blender's rule for names with spaces
        if name in seen:
            raise BVHError(f"duplicate joint name '{_shown(name)}'", source, line)
        index = len(names)
        if index >= MAX_JOINTS:
            raise BVHError(f"more than {MAX_JOINTS:,} joints (a bound no real skeleton reaches)", source, line)
        seen.add(name)
        names.append(name)
        parents.append(parent)
        brace = tk.line()
        tk.keyword("{")
        tk.keyword("OFFSET", brace)
        offsets.append(tuple(tk.number(f"OFFSET of '{_shown(name)}'", brace) for _ in range(3)))
        chans: tuple[str, ...] = ()
        if (tk.peek() or "").upper() == "CHANNELS":
            tk.next("CHANNELS")
            cline = tk.line()
            n = tk.number(f"channel count of '{_shown(name)}'", brace)
            if n != int(n) or not 0 <= n <= 6:
                raise BVHError(f"channel count of '{_shown(name)}' must be 0 to 6, found {n:g}", source, cline)
            raw = [tk.next("a channel name", brace) for _ in range(int(n))]
            bad = [c for c in raw if c.lower() not in _CHANNEL_NAMES]
            if bad:
                raise BVHError(f"unknown channel '{bad[0][:40]}' on '{_shown(name)}' (expected X/Y/Z position or rotation; "
                               f"is the channel count {int(n)} right?)", source, cline)
            chans = tuple(_CHANNEL_NAMES[c.lower()] for c in raw)
            if len(set(chans)) != len(chans):
                raise BVHError(f"repeated channel on '{_shown(name)}'", source, cline)
        channels.append(chans)
        stack.append((index, brace))

    open_joint(-1, line)
    while stack:
        index, brace = stack[-1]
        name = names[index]
        line = tk.line()
        t = tk.next(f"'}}' closing joint '{_shown(name)}'", brace)
        word = t.upper()
        if t == "}":
            stack.pop()
        elif word == "JOINT":
            open_joint(index, line)
        elif word == "END":
            if (tk.peek() or "").upper() == "SITE" and tk.line() == line:
                tk.next("Site")
            tk.rest_of_line(line)  # some exporters name their end sites; the name is not kept
            end_brace = tk.line()
            tk.keyword("{", brace)
            tk.keyword("OFFSET", end_brace)
            off = tuple(tk.number(f"End Site OFFSET under '{_shown(name)}'", end_brace) for _ in range(3))
            tk.keyword("}", end_brace)
            if len(ends) >= MAX_JOINTS:
                raise BVHError(f"more than {MAX_JOINTS:,} End Sites (a bound no real skeleton reaches)", source, line)
            ends.append(EndSite(index, off))
        elif word == "CHANNELS":
            raise BVHError(f"CHANNELS of '{_shown(name)}' must come right after its OFFSET", source, line)
        else:
            raise BVHError(f"expected JOINT, End Site or '}}' inside '{_shown(name)}', found '{t[:40]}'", source, line)
    if tk.peek() is not None:
        raise BVHError(f"unexpected '{_shown(tk.peek())}' after the root joint's closing brace "
                       "(a second ROOT is not supported)", source, tk.line())
    return Skeleton(tuple(names), np.array(parents), np.array(offsets, dtype=np.float32), tuple(channels), tuple(ends))


# --- motion -------------------------------------------------------------------------------
def _next_line(text: str, pos: int, lineno: int) -> tuple[str | None, int, int]:
    """The next non-blank line at or after ``pos`` (which starts line ``lineno``).

    Returns ``(stripped line or None at end of text, its line number, position after it)``.
    """
    n = len(text)
    while pos < n:
        end = text.find("\n", pos)
        end = n if end < 0 else end
        s = text[pos:end].strip()
        if s:
            return s, lineno, end + 1
        pos = end + 1
        lineno += 1
    return None, lineno, n


def _parse_motion(text: str, raw: bytes | None, pos: int, motion_line: int, skel: Skeleton, source: str,
                  fps: float | None, name: str) -> Motion:
    # pos is just after "MOTION" on motion_line; the header lines follow. raw, if given, is
    # text as ASCII bytes (same offsets), which numpy reads faster than str.
    nl = text.find("\n", pos)
    pos = len(text) if nl < 0 else nl + 1
    frames_s, frames_line, pos = _next_line(text, pos, motion_line + 1)
    if frames_s is None:
        raise BVHError("file ends after MOTION (expected 'Frames:' and 'Frame Time:')", source, frames_line - 1)
    m = _FRAMES.fullmatch(frames_s)
    if m is None:
        raise BVHError(f"expected 'Frames:' after MOTION, found '{frames_s[:40]}'", source, frames_line)
    if not re.fullmatch(r"[+-]?[0-9]+", m.group(1)):
        raise BVHError(f"'Frames:' must be a whole number, found '{m.group(1)[:40]}'", source, frames_line)
    digits = m.group(1).lstrip("+-").lstrip("0") or "0"
    nframes = int(digits) if len(digits) < 20 else 10 ** 19  # int() of 5,000 digits raises
    nframes = -nframes if m.group(1).startswith("-") else nframes
    if nframes < 1:
        raise BVHError(f"'Frames:' must be at least 1, found {m.group(1)[:40]}", source, frames_line)
    nchan = sum(len(c) for c in skel.channels)
    if nframes * nchan > MAX_BVH_VALUES or nframes * skel.num_joints > MAX_JOINT_FRAMES:
        raise BVHError(f"'Frames: {m.group(1)[:20]}' of {skel.num_joints:,} joints ({nchan:,} channels) is more than "
                       f"a BVH file may hold ({MAX_BVH_VALUES:,} values, {MAX_JOINT_FRAMES:,} joint poses)",
                       source, frames_line)
    ft_s, ft_line, pos = _next_line(text, pos, frames_line + 1)
    if ft_s is None:
        raise BVHError("file ends before 'Frame Time:'", source, ft_line - 1)
    m = _FRAME_TIME.fullmatch(ft_s)
    if m is None:
        raise BVHError(f"expected 'Frame Time:' after 'Frames:', found '{ft_s[:40]}'", source, ft_line)
    if not _NUMBER.fullmatch(m.group(1)):
        raise BVHError(f"'Frame Time:' must be a number, found '{m.group(1)[:40]}'", source, ft_line)
    frame_time = float(m.group(1))
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise BVHError(f"'Frame Time:' must be a positive number of seconds, found '{m.group(1)[:40]}'", source, ft_line)
    if not 1 / MAX_FPS <= frame_time <= 1 / MIN_FPS:
        raise BVHError(f"'Frame Time: {m.group(1)[:40]}' is not a frame rate of {MIN_FPS:g} to {MAX_FPS:g} fps "
                       f"(a Frame Time of {1 / MAX_FPS:g} to {1 / MIN_FPS:g} seconds)", source, ft_line)
    values = _parse_block(text[pos:], nframes, nchan, ft_line + 1, source, skel,
                          None if raw is None else memoryview(raw)[pos:])
    true_fps = float(fps) if fps is not None else 1.0 / frame_time
    return _channels_to_motion(values, skel, true_fps, name, frame_time)


def _parse_block(block: str, nframes: int, nchan: int, first_line: int, source: str,
                 skel: Skeleton, raw_block: memoryview | None = None) -> np.ndarray:
    """``(nframes, nchan)`` float64 values of the frame lines in ``block``.

    ``block`` starts at line ``first_line`` of the file; ``raw_block`` is the same as ASCII
    bytes, if available. Fast paths: :func:`corpus.numtext.parse_decimal_rows` (plain decimals,
    ASCII), else one ``numpy.loadtxt`` call. If neither result is exactly right,
    :func:`_diagnose_block` finds and reports the first defect line by line.
    """
    values = None
    if nchan == 0 and not block.strip():
        return np.zeros((nframes, 0))  # nothing to read: frame lines of no channels are blank
    # More text than nframes frame lines can hold (blank lines aside): a defect, found line by line.
    too_much = len(block) > 2 * nframes * (_longest_frame_line(nchan) + 1) + (1 << 20)
    if nchan > 0 and nframes > 0 and not too_much and raw_block is not None:
        values = parse_decimal_rows(raw_block, nframes, nchan)  # %f-style numbers: the fast path
    if nchan > 0 and nframes > 0 and not too_much and values is None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "input contained no data" is handled below
                src = io.StringIO(block) if raw_block is None else io.BytesIO(raw_block)
                # One row more than 'Frames:' says is enough to know there are too many.
                values = np.loadtxt(src, dtype=np.float64, comments=None, ndmin=2, max_rows=nframes + 1)
        except ValueError:
            values = None
        if values is not None and values.shape != (nframes, nchan):
            values = None
    if values is None:
        values = _diagnose_block(block, nframes, nchan, first_line, source)
    bad = ~np.isfinite(values)
    if np.any(bad):
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise BVHError(f"value '{values[row, col]}' is not finite (channel {col + 1}, {_channel_label(skel, col)})",
                       source, _data_line_number(block, first_line, row))
    return values


def _channel_label(skel: Skeleton, col: int) -> str:
    for j, chans in enumerate(skel.channels):
        if col < len(chans):
            return f"{skel.names[j]} {chans[col]}"
        col -= len(chans)
    return "?"  # pragma: no cover


def _data_line_number(block: str, first_line: int, row: int) -> int:
    """File line number of the ``row``-th (from 0) non-blank line of ``block``."""
    n, pos, lineno = len(block), 0, first_line
    while pos < n:
        end = block.find("\n", pos)
        end = n if end < 0 else end
        if not block[pos:end].isspace() and end > pos:
            if row == 0:
                return lineno
            row -= 1
        pos, lineno = end + 1, lineno + 1
    return lineno  # pragma: no cover -- the row exists


_BLANK_REST = re.compile(r"\s*\Z")


def _longest_frame_line(nchan: int) -> int:
    """Characters a frame line of ``nchan`` values may have (:data:`~corpus.limits.MAX_VALUE_CHARS` a value)."""
    return nchan * (MAX_VALUE_CHARS + 1) + MAX_VALUE_CHARS


def _diagnose_block(block: str, nframes: int, nchan: int, first_line: int, source: str) -> np.ndarray:
    """Slow path of :func:`_parse_block`: raise naming the first bad line, or return the values.

    Reads line by line and stops at the first defect; a line longer than a frame of ``nchan``
    values can be (:data:`~corpus.limits.MAX_VALUE_CHARS` per value) is refused before it is split.
    """
    longest = _longest_frame_line(nchan)
    rows: list[list[str]] = []
    n, pos, lineno, last = len(block), 0, first_line, first_line - 1
    while pos < n:
        end = block.find("\n", pos)
        end = n if end < 0 else end
        if end - pos > longest:
            raise BVHError(f"line is too long for a frame of {nchan} values ({end - pos:,} characters; "
                           f"at most {longest:,})", source, lineno)
        toks = block[pos:end].split()
        if toks:
            k = len(rows)
            if k >= nframes:
                raise BVHError(f"more frame lines than 'Frames:' says ({nframes})", source, lineno)
            for t in toks:
                if not _NUMBER.fullmatch(t):
                    raise BVHError(f"not a number: '{t[:30]}'", source, lineno)
            if len(toks) != nchan:
                if len(toks) < nchan and _BLANK_REST.match(block, end):  # the last line of the file
                    raise BVHError(f"truncated: the file ends inside frame {k + 1} of {nframes} "
                                   f"({len(toks)} of {nchan} values)", source, lineno)
                raise BVHError(f"expected {nchan} values on a frame line, found {len(toks)}", source, lineno)
            rows.append(toks)
            last = lineno
        pos, lineno = end + 1, lineno + 1
    if not rows and nframes > 0:
        raise BVHError(f"no motion data: 'Frames:' says {nframes} but the file ends", source, first_line - 1)
    if len(rows) < nframes:
        raise BVHError(f"truncated: 'Frames:' says {nframes} but only {len(rows)} frame lines follow", source, last)
    if nchan == 0:
        return np.zeros((nframes, 0))
    return np.array([float(t) for toks in rows for t in toks], dtype=np.float64).reshape(nframes, nchan)


def _channels_to_motion(values: np.ndarray, skel: Skeleton, fps: float, name: str, frame_time: float) -> Motion:
    """Channel values ``(F, C)`` (degrees, file units) to a Motion; vectorized per Euler order."""
    f = values.shape[0]
    j = skel.num_joints
    rotations = np.empty((f, j, 4), dtype=np.float32)
    rotations[...] = (1.0, 0.0, 0.0, 0.0)
    root_pos = np.broadcast_to(skel.offsets[0].astype(np.float64), (f, 3)).copy()
    translations = None
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    col = 0
    for ji, chans in enumerate(skel.channels):
        pos_cols = [(col + k, "XYZ".index(c[0])) for k, c in enumerate(chans) if c.endswith("position")]
        rot_cols = [col + k for k, c in enumerate(chans) if c.endswith("rotation")]
        order = "".join(c[0] for c in chans if c.endswith("rotation"))
        col += len(chans)
        if pos_cols:
            if ji == 0:
                tgt = root_pos
            else:
                if translations is None:
                    translations = np.broadcast_to(skel.offsets.astype(np.float64), (f, j, 3)).copy()
                tgt = translations[:, ji]
            for c, axis in pos_cols:
                tgt[:, axis] = values[:, c]
        if len(order) == 3:
            joints, cols = by_order.setdefault(order, ([], []))
            joints.append(ji)
            cols.append(rot_cols)
        elif order:  # 1 or 2 rotation channels (rare): multiply the axis rotations in order
            q = quat.identity((f,), np.float64)
            for c, axis in zip(rot_cols, order):
                q = quat.multiply(q, quat.from_axis_angle(np.eye(3)[quat.AXIS_INDEX[axis]], np.radians(values[:, c])))
            rotations[:, ji] = q
    for order, (joints, cols) in by_order.items():
        rad = np.radians(values[:, np.array(cols)])
        # Wrap in float64 first (unwrapped files reach thousands of degrees), then compute in
        # float32, the storage precision: about 3e-7 rad, 4x the float32 rounding of the result.
        rad -= (2 * np.pi) * np.rint(rad * (1 / (2 * np.pi)))
        rotations[:, joints] = quat.from_euler(rad.astype(np.float32), order)
    rotations = quat.make_continuous(rotations, axis=0)
    if translations is not None:
        translations[:, 0] = root_pos
    return Motion(skel, fps, root_pos.astype(np.float32), rotations,
                  None if translations is None else translations.astype(np.float32), name=name,
                  meta={"header_frame_time": frame_time})


# --- writing ------------------------------------------------------------------------------
def _fmt_offset(v: np.float32) -> str:
    """6 decimals when that reads back as the same float32, else the shortest exact form."""
    s = f"{float(v):.6f}"
    if np.float32(s) != v:
        s = np.format_float_positional(np.float32(v), unique=True, trim="0")
    return "0.000000" if float(s) == 0 else s


def _fmt_frame_time(ft: float) -> str:
    # 10 decimals: 1/60 reads back within 2e-9 relative, so Blender's float32 fps_base is 1.0.
    s = f"{ft:.10f}".rstrip("0")
    return s + "0" if s.endswith(".") else s


def _hierarchy_text(skel: Skeleton) -> str:
    out = ["HIERARCHY"]
    kids = skel.children
    ends_of: dict[int, list[EndSite]] = {}
    for e in skel.end_sites:
        ends_of.setdefault(e.parent, []).append(e)
    # Depth-first with an explicit stack: ("open", joint, depth) or ("close", joint, depth).
    todo: list[tuple[str, int, int]] = [("open", 0, 0)]
    while todo:
        kind, j, depth = todo.pop()
        ind = "\t" * depth
        if kind == "close":
            for e in ends_of.get(j, []):
                out += [f"{ind}\tEnd Site", f"{ind}\t{{",
                        f"{ind}\t\tOFFSET " + " ".join(_fmt_offset(v) for v in np.float32(e.offset)), f"{ind}\t}}"]
            out.append(f"{ind}}}")
            continue
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(_fmt_offset(v) for v in skel.offsets[j]))
        # Always a CHANNELS line, "CHANNELS 0" included: Blender's importer reads the line
        # after OFFSET as the channel list whatever it holds.
        out.append(f"{ind}\tCHANNELS {len(skel.channels[j])}" + "".join(" " + c for c in skel.channels[j]))
        todo.append(("close", j, depth))
        todo.extend(("open", c, depth + 1) for c in reversed(kids[j]))
    return "\n".join(out) + "\n"


def _joint_euler(q: np.ndarray, order: str) -> np.ndarray:
    """``(F, len(order))`` degrees for a joint's rotation channels, continuous along time.

    Orders with 1 or 2 axes are completed to 3 axes; the solution is taken whose extra
    angles are (near) zero, which is exact for rotations built from those channels.
    """
    if len(order) == 3:
        return np.degrees(quat.to_euler_continuous(q.astype(np.float64), order))
    e = _partial_axes_euler(q, order)
    return np.degrees(np.unwrap(e, axis=0) if e.shape[0] > 1 else e)


def _partial_axes_euler(q: np.ndarray, order: str) -> np.ndarray:
    """``(F, len(order))`` radians of a 1- or 2-axis joint's channels, not unwrapped.

    The order is completed to 3 axes, and of the two Euler solutions the one whose extra
    angles are (near) zero is taken: exact for rotations built from those channels.
    """
    full = order + "".join(a for a in "XYZ" if a not in order)[: 3 - len(order)]
    e = quat.to_euler(q.astype(np.float64), full)
    alt = quat.euler_alternative(e)
    # With 1 channel both extra angles should vanish, with 2 the last one does.
    extra = np.abs(e[:, len(order):]).max(axis=1) if len(order) == 1 else np.abs(e[:, 2])
    extra_alt = np.abs(alt[:, len(order):]).max(axis=1) if len(order) == 1 else np.abs(alt[:, 2])
    return np.where((extra_alt < extra)[:, None], alt, e)[:, : len(order)]


def motion_channels(motion: Motion) -> np.ndarray:
    """``(F, C)`` float64 channel values of ``motion`` in its skeleton's channel layout.

    Rotations are Euler angles in degrees, continuous along time; positions in file units.
    Joints that share an Euler order are converted together.
    """
    skel = motion.skeleton
    f = motion.num_frames
    ncols = sum(len(c) for c in skel.channels)
    out = np.zeros((f, ncols), dtype=np.float64)
    trans = motion.local_translations() if motion.translations is not None else None
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    col = 0
    for ji, chans in enumerate(skel.channels):
        rot_cols = [col + k for k, c in enumerate(chans) if c.endswith("rotation")]
        order = "".join(c[0] for c in chans if c.endswith("rotation"))
        for k, c in enumerate(chans):
            if c.endswith("position"):
                axis = "XYZ".index(c[0])
                out[:, col + k] = (motion.root_positions[:, axis] if ji == 0 else
                                   trans[:, ji, axis] if trans is not None else skel.offsets[ji, axis])
        col += len(chans)
        if len(order) == 3:
            joints, cols = by_order.setdefault(order, ([], []))
            joints.append(ji)
            cols.append(rot_cols)
        elif order:
            out[:, rot_cols] = _joint_euler(motion.rotations[:, ji], order)
    rot = motion.rotations
    # Joints that never move (fingers and eyes in a render) are converted once, not per frame.
    still = np.all(rot == rot[:1], axis=(0, 2)) if f else np.zeros(skel.num_joints, bool)
    for order, (joints, cols) in by_order.items():
        joints, cols = np.array(joints), np.array(cols)
        moving = ~still[joints]
        if moving.any():
            _euler_columns(out, rot, joints[moving], cols[moving], order)
        if (~moving).any():
            eul = quat.to_euler(rot[0, joints[~moving]].astype(np.float64), order)
            out[:, cols[~moving]] = np.degrees(eul)[None]
    return out


#: Joints converted per task by :func:`_euler_columns`: a block's arrays stay in the caches.
EULER_BLOCK = 4


def _euler_columns(out: np.ndarray, rot: np.ndarray, joints: np.ndarray, cols: np.ndarray, order: str) -> None:
    """Fill ``out[:, cols]`` with the continuous Euler angles (degrees) of ``rot[:, joints]``.

    Joints are independent along time, so blocks of :data:`EULER_BLOCK` joints are converted
    on up to two threads (numpy releases the GIL); the result does not depend on the blocking.
    """
    def work(k: int) -> None:
        sl = slice(k, k + EULER_BLOCK)
        out[:, cols[sl]] = np.degrees(quat.to_euler_continuous(rot[:, joints[sl]].astype(np.float64), order))

    starts = range(0, len(joints), EULER_BLOCK)
    if rot.shape[0] * len(joints) < 50_000 or len(starts) < 2:
        for k in starts:
            work(k)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        list(pool.map(work, starts))


def format_bvh(motion: Motion, frame_time: float | None = None) -> str:
    """BVH text of ``motion`` in its skeleton's channel layout.

    ``frame_time`` (seconds) defaults to ``1 / motion.fps``. Values are written with 6
    decimals (degrees for angles), one frame per line; angles are continuous along time
    (no jumps of 360 degrees, none at gimbal lock).
    """
    return format_bvh_bytes(motion, frame_time).decode("utf-8")


def format_bvh_bytes(motion: Motion, frame_time: float | None = None) -> bytes:
    """:func:`format_bvh` as UTF-8 bytes (what a file gets; saves a copy of the text)."""
    values = motion_channels(motion)
    ft = 1.0 / motion.fps if frame_time is None else frame_time
    header = (_hierarchy_text(motion.skeleton)
              + f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {_fmt_frame_time(ft)}\n").encode("utf-8")
    if values.shape[0] == 0 or values.shape[1] == 0:
        return header + b"\n" * values.shape[0]
    return header + format_fixed_bytes(values)


def format_fixed(values: np.ndarray, decimals: int = 6) -> str:
    """Rows of numbers as text, ``decimals`` places, columns right-aligned, one row per line.

    Fields are separated by at least one space (BVH readers split on whitespace) and every
    line ends with a space, as the CMU files do. Values that round to zero are written
    without a sign. See :func:`format_fixed_bytes` for how.
    """
    return format_fixed_bytes(values, decimals).decode("ascii")


#: Values per block of :func:`format_fixed_bytes`: small enough that a block's working arrays
#: stay in the CPU caches, large enough that numpy's per-call overhead does not show.
FORMAT_BLOCK = 1 << 16


def format_fixed_bytes(values: np.ndarray, decimals: int = 6) -> bytes:
    """:func:`format_fixed` as ASCII bytes.

    Vectorized: the digits of every value are computed with integer arithmetic on whole
    blocks of rows and laid into byte buffers, more than 10x faster than ``%``-formatting
    millions of numbers one by one. Blocks of about :data:`FORMAT_BLOCK` values are
    formatted on up to two threads (numpy releases the GIL); every block uses the same field
    width, so the columns line up and the bytes do not depend on the blocking. (One width
    for all columns: per-column widths would save about 14 % of the bytes but need a byte
    scatter that doubles the time.)
    """
    v = np.asarray(values, dtype=np.float64)
    f, c = v.shape
    if not np.all(np.isfinite(v)):
        bad = np.argwhere(~np.isfinite(v))[0]
        raise ValueError(f"cannot write {v[tuple(bad)]!r} (row {bad[0]}, column {bad[1]}): BVH values must be finite")
    top = float(np.abs(v).max()) if v.size else 0.0
    return _format_rows(v, decimals, _integer_digits(top, decimals))


def _integer_digits(top: float, decimals: int) -> int:
    """Integer digits of the field that holds every value up to ``top`` in magnitude."""
    scale = 10 ** decimals
    if np.rint(top * scale) // scale >= 2**31:
        raise ValueError(f"cannot write {top:g}: BVH values must be below 2e9")
    return len(str(int(np.rint(top * scale) // scale)))


def _format_rows(v: np.ndarray, decimals: int, nint: int) -> bytes:
    """Rows of finite float64 ``v (F, C)`` in fields of ``nint`` integer digits, on up to two threads."""
    return b"".join(_format_chunks(v, decimals, nint))


def _format_chunks(v: np.ndarray, decimals: int, nint: int) -> list:
    """:func:`_format_rows` as consecutive bytes-like chunks (a file takes them without a join)."""
    f, c = v.shape
    rows = max(1, FORMAT_BLOCK // max(c, 1))
    spans = [(a, min(a + rows, f)) for a in range(0, f, rows)]
    work = lambda span: _format_block(v[span[0]:span[1]], decimals, nint)  # noqa: E731
    if len(spans) < 4:
        return list(map(work, spans))
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        return list(pool.map(work, spans))


_PIECE = {1: np.uint8, 2: np.uint16, 4: np.uint32}


@functools.cache
def _piece_tables(nint: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three byte tables of :func:`_format_block_tables` for fields of ``nint`` integer
    digits and 6 decimals, each entry one piece of a field read as an unsigned integer:

    - heads, index ``neg * 10**(nint-1) + ip // 10``: separator, sign and the integer digits
      but the last, right-aligned (``nint + 1`` bytes; ``nint`` bytes, without the separator,
      where ``nint + 1`` is not 1, 2 or 4 bytes);
    - mids, index ``(ip % 10) * 100 + fp // 10000``: last integer digit, point, 2 decimals;
    - tails, index ``fp % 10000``: the last 4 decimals.
    """
    def table(strings: list[str]) -> np.ndarray:
        w = len(strings[0])
        b = np.frombuffer("".join(strings).encode("ascii"), np.uint8).reshape(-1, w)
        return np.ascontiguousarray(b).view(_PIECE[w]).reshape(-1)

    q = 10 ** (nint - 1)
    heads = [" " + (("-" if neg else "") + (str(i) if i else "")).rjust(nint) for neg in (0, 1) for i in range(q)]
    if nint + 1 not in _PIECE:
        heads = [h[1:] for h in heads]
    return (table(heads), table([f"{d}.{i:02d}" for d in range(10) for i in range(100)]),
            table([f"{i:04d}" for i in range(10000)]))


def _format_block(v: np.ndarray, decimals: int, nint: int) -> bytes | memoryview:
    """Rows ``v (F, C)`` as fixed-width text: fields of separator, sign, ``nint`` integer
    digits, point and ``decimals`` digits; lines without the first field's separator, each
    ending with a space. :func:`_format_block_tables` where it applies (6 decimals, up to 4
    integer digits: every BVH a render writes), else :func:`_format_block_digits`; both give
    the same bytes (the first as a memoryview: no copy)."""
    if decimals == 6 and 1 <= nint <= 4 and v.shape[1]:
        return _format_block_tables(v, nint)
    return _format_block_digits(v, decimals, nint)


def _format_block_tables(v: np.ndarray, nint: int) -> memoryview:
    """:func:`_format_block` with 6 decimals and ``nint <= 4``: each field is three pieces of
    1 to 4 bytes looked up in :func:`_piece_tables` and stored as integers straight into the
    lines (about 2x faster than computing digit by digit: a lookup of 4 bytes costs about what
    one digit's division does)."""
    f, c = v.shape
    mag = np.rint(np.abs(v) * 1_000_000).astype(np.int64)
    neg = (v < 0) & (mag > 0)
    ip64, fp64 = np.divmod(mag, 1_000_000)
    ip, fp = ip64.astype(np.int32), fp64.astype(np.int32)  # int32 arithmetic is twice as fast
    heads, mids, tails = _piece_tables(nint)
    top, last = np.divmod(ip, 10)
    one = neg & (top == 0)  # a negative value of one integer digit: its sign is left of that digit
    top += (neg & ~one) * np.int32(10 ** (nint - 1))
    hi, lo = np.divmod(fp, 10000)
    width = nint + 9
    line = c * width + 1
    # Row r's fields fill flat[r*line : r*line + c*width], its closing space follows; the
    # first field's separator is overwritten by the previous line's newline and the text
    # starts one byte in.
    flat = np.empty(f * line + 1, dtype=np.uint8)
    rows = flat[: f * line].reshape(f, line)
    fields = rows[:, : c * width].reshape(f, c, width)
    hw = heads.dtype.itemsize
    fields[:, :, nint + 1 - hw: nint + 1].view(heads.dtype)[..., 0] = heads[top]
    if hw == nint:
        fields[:, :, 0] = ord(" ")
    fields[:, :, nint + 1: nint + 5].view(np.uint32)[..., 0] = mids[last * 100 + hi]
    fields[:, :, nint + 5:].view(np.uint32)[..., 0] = tails[lo]
    fields[:, :, nint][one] = ord("-")
    rows[:, -1] = ord(" ")
    rows[1:, 0] = ord("\n")
    flat[-1] = ord("\n")
    return memoryview(flat)[1:]


def _format_block_digits(v: np.ndarray, decimals: int, nint: int) -> bytes:
    """:func:`_format_block` for any field: built digit position by digit position (each a
    contiguous row of ``cols``) and transposed into place once at the end."""
    f, c = v.shape
    scale = 10 ** decimals
    mag = np.rint(np.abs(v) * scale).astype(np.int64)
    neg = (v < 0) & (mag > 0)
    ip64, fp64 = np.divmod(mag, scale)
    ip, fp = ip64.astype(np.int32), fp64.astype(np.int32)  # int32 arithmetic is twice as fast
    width = 2 + nint + 1 + decimals
    n = f * c
    ip, fp, neg = ip.reshape(n), fp.reshape(n), neg.reshape(n)
    cols = np.empty((width, n), dtype=np.uint8)
    cols[:2] = ord(" ")
    cols[2 + nint] = ord(".")
    zero = np.uint8(ord("0"))
    for k in range(decimals):  # last decimal first
        fp, d = np.divmod(fp, 10)
        np.add(d, zero, out=cols[2 + nint + decimals - k], casting="unsafe")
    ndig = np.ones(n, np.int8)
    rest = ip
    for k in range(nint):  # integer digits right to left; leading zeros are spaces
        rest, d = np.divmod(rest, 10)
        row = cols[1 + nint - k]
        np.add(d, zero, out=row, casting="unsafe")
        if k:
            lead = ip < 10 ** k
            ndig += ~lead
            row[lead] = ord(" ")
    idx = np.flatnonzero(neg)
    cols[1 + nint - ndig[idx].astype(np.int64), idx] = ord("-")  # just left of the first digit
    out = np.empty((f, c * width + 1), dtype=np.uint8)
    out[:, :-2] = cols.T.reshape(f, c * width)[:, 1:]
    out[:, -2] = ord(" ")
    out[:, -1] = ord("\n")
    return out.tobytes()


def _stack_carry(rows: list) -> quat.EulerCarry:
    """One :class:`corpus.quat.EulerCarry` of several joints from theirs."""
    return quat.EulerCarry(*(np.stack(f) for f in zip(*(_carry_fields(r) for r in rows))))


def _carry_row(carry: quat.EulerCarry, n: int) -> quat.EulerCarry:
    """Joint ``n``'s :class:`corpus.quat.EulerCarry` of a carry of several."""
    return quat.EulerCarry(*(np.array(f[n]) for f in _carry_fields(carry)))


def _carry_fields(carry: quat.EulerCarry) -> list:
    return [getattr(carry, f.name) for f in dataclasses.fields(carry)]


def write_bvh(motion: Motion, path: str | os.PathLike, frame_time: float | None = None) -> None:
    """Write ``motion`` to ``path`` as UTF-8 BVH, atomically (a failed write leaves no partial file)."""
    atomic_write_bytes(path, format_bvh_bytes(motion, frame_time))


class BVHWriter:
    """A BVH file written block by block of frames, in memory bounded by one block: the bytes
    :func:`format_bvh_bytes` gives for the whole motion.

    ::

        with BVHWriter(path, skeleton, num_frames, fps) as out:
            for block in blocks:          # Motions of consecutive frames, this skeleton
                out.write(block)

    Each block's channel values (:func:`motion_channels`, Euler angles continued from the
    previous block by :func:`corpus.quat.to_euler_continuous_block`) go to a scratch file
    beside ``path`` (8 bytes a value, :func:`corpus.atomic.scratch_path`). Leaving the
    ``with`` block formats them into ``path`` -- header first (``Frames:`` is ``num_frames``,
    known in advance), fields as wide as the largest value needs, as the whole-file writer
    makes them -- and removes the scratch file. Joints still so far (and away from gimbal
    lock) are not converted: those that never move get frame 0 converted once, as in the
    whole-file writer, and one that starts moving later gets its still frames' angles from
    two frames of frame 0 converted (about 60 % of a duet's joints, fingers and toes, never
    move). ``path`` is written in place: pass a temporary (:func:`corpus.atomic.atomic_path`) for an atomic write. Fewer or more frames
    than ``num_frames`` raise ``ValueError``.
    """

    #: Scratch bytes per channel value (float64).
    SCRATCH_BYTES = 8

    def __init__(self, path: str | os.PathLike, skeleton: Skeleton, num_frames: int, fps: float,
                 frame_time: float | None = None, scratch_beside: str | os.PathLike | None = None):
        self.path = Path(path)
        self.skeleton = skeleton
        self.num_frames = int(num_frames)
        self.frame_time = 1.0 / float(fps) if frame_time is None else float(frame_time)
        self.frames = 0
        self._beside = Path(scratch_beside) if scratch_beside is not None else self.path
        self._stack = None
        self._scratch = None
        self._fh = None
        layout = []  # (joint, columns of its channels, rotation order)
        col = 0
        for ji, chans in enumerate(skeleton.channels):
            layout.append((ji, list(range(col, col + len(chans))), "".join(c[0] for c in chans if c.endswith("rotation"))))
            col += len(chans)
        self.columns = col
        self._layout = layout
        self._orders: dict[str, tuple[list[int], list[list[int]]]] = {}
        for ji, cols, order in layout:
            chans = skeleton.channels[ji]
            if len(order) == 3:
                joints, rcols = self._orders.setdefault(order, ([], []))
                joints.append(ji)
                rcols.append([c for c, ch in zip(cols, chans) if ch.endswith("rotation")])
        self._carry: dict = {}
        self._jcarry: dict = {}    # 3-axis joint -> its quat.EulerCarry (a joint's row of one)
        self._prefix: list = []    # (columns, row, frames): a joint's constant row before it moved
        self._skippable = None
        self._first = None         # (J, 4) rotations of frame 0
        self._still = None         # (J,) joints equal to frame 0 so far
        self._top = np.zeros(col)  # largest magnitude of each column so far

    def __enter__(self) -> "BVHWriter":
        import contextlib

        from .atomic import scratch_path

        self._stack = contextlib.ExitStack()
        self._scratch = self._stack.enter_context(scratch_path(self._beside, ".values"))
        self._fh = self._stack.enter_context(open(self._scratch, "wb"))
        return self

    def write(self, motion: Motion) -> None:
        """Append the frames of ``motion`` (this writer's skeleton)."""
        if self._fh is None:
            raise RuntimeError("BVHWriter.write outside its with block")
        f = motion.num_frames
        if f == 0:
            return
        if self.frames + f > self.num_frames:
            raise ValueError(f"more frames than the {self.num_frames} announced")
        values = self._channels(motion)
        if not np.all(np.isfinite(values)):
            bad = np.argwhere(~np.isfinite(values))[0]
            raise ValueError(f"cannot write {values[tuple(bad)]!r} (row {self.frames + bad[0]}, column {bad[1]}): "
                             "BVH values must be finite")
        if values.size:
            np.maximum(self._top, np.abs(values).max(axis=0), out=self._top)
        values.tofile(self._fh)
        self.frames += f

    def _channels(self, motion: Motion) -> np.ndarray:
        """:func:`motion_channels` of one block, angles continued from the previous block."""
        skel = self.skeleton
        f = motion.num_frames
        out = np.zeros((f, self.columns), dtype=np.float64)
        trans = motion.local_translations() if motion.translations is not None else None
        rot = motion.rotations
        if self._first is None:
            self._first = rot[0].copy()
            self._still = np.ones(skel.num_joints, bool)
        self._still &= np.all(rot == self._first[None], axis=(0, 2))
        for ji, cols, order in self._layout:
            chans = skel.channels[ji]
            for k, c in enumerate(chans):
                if c.endswith("position"):
                    axis = "XYZ".index(c[0])
                    out[:, cols[k]] = (motion.root_positions[:, axis] if ji == 0 else
                                       trans[:, ji, axis] if trans is not None else skel.offsets[ji, axis])
            if order and len(order) < 3:
                rc = [c for c, ch in zip(cols, chans) if ch.endswith("rotation")]
                out[:, rc] = self._partial_euler(ji, rot[:, ji], order)
        # Joints still so far are not converted (their columns stay 0 in the scratch file):
        # _finish writes the still ones from frame 0 converted once, and a joint that starts
        # moving later gets its constant prefix from _start_moving.
        first = self.frames == 0
        if first:
            self._skippable = self._away_from_lock()
        tasks = []
        for order, (joints, _) in self._orders.items():
            idx = [i for i, ji in enumerate(joints) if not (self._still[ji] and self._skippable[ji])]
            for i in idx:
                if not first and joints[i] not in self._jcarry:
                    self._start_moving(order, i)
            tasks += [(order, idx[k:k + EULER_BLOCK]) for k in range(0, len(idx), EULER_BLOCK)]

        def work(task) -> None:  # as _euler_columns: a few joints at a time stay in the caches
            order, idx = task
            joints, rcols = self._orders[order]
            js = [joints[i] for i in idx]
            carry = None if first else _stack_carry([self._jcarry[j] for j in js])
            e, carry = quat.to_euler_continuous_block(rot[:, js], order, carry)  # float64 inside
            for n, j in enumerate(js):
                self._jcarry[j] = _carry_row(carry, n)
            out[:, np.array([rcols[i] for i in idx])] = np.degrees(e)

        if f * self.skeleton.num_joints < 50_000 or len(tasks) < 2:
            for t in tasks:
                work(t)
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
                list(pool.map(work, tasks))
        return out

    def _away_from_lock(self) -> np.ndarray:
        """(J,) whether frame 0 of each 3-axis joint is far from gimbal lock: a still prefix of
        such a joint converts to one row repeated, whatever its length (no lock fill)."""
        ok = np.zeros(self.skeleton.num_joints, bool)
        for order, (joints, _) in self._orders.items():
            e = quat.to_euler(self._first[np.array(joints)].astype(np.float64), order)
            ok[np.array(joints)] = np.cos(e[:, 1]) > 1e-3
        return ok

    def _start_moving(self, order: str, i: int) -> None:
        """Joint ``i`` of ``order`` moves from this block on, still before (so never converted):
        convert its constant prefix (two frames of frame 0 give the carry and the row of any
        length) and have _finish write that row over the prefix's frames."""
        joints, rcols = self._orders[order]
        ji = joints[i]
        q = np.repeat(self._first[None, [ji]], 2, axis=0).astype(np.float64)
        e, carry = quat.to_euler_continuous_block(q, order, None)
        self._jcarry[ji] = _carry_row(carry, 0)
        row = np.degrees(e[0, 0])
        self._prefix.append((np.array(rcols[i]), row, self.frames))
        self._top[rcols[i]] = np.maximum(self._top[rcols[i]], np.abs(row))

    def _partial_euler(self, ji: int, q: np.ndarray, order: str) -> np.ndarray:
        """:func:`_joint_euler` of a 1- or 2-axis joint, its unwrapping continued."""
        e = _partial_axes_euler(q, order)
        prev, corr = self._carry.get(ji, (None, None))
        up, corr = quat.unwrap_block(e, prev, corr)
        self._carry[ji] = (e[-1].copy(), corr)
        return np.degrees(up)

    def __exit__(self, kind, value, tb) -> None:
        try:
            self._fh.close()
            if kind is None:
                self._finish()
        finally:
            self._fh = None
            self._stack.__exit__(kind, value, tb)

    def _finish(self) -> None:
        if self.frames != self.num_frames:
            raise ValueError(f"{self.frames} frames written, {self.num_frames} announced")
        header = (_hierarchy_text(self.skeleton) + f"MOTION\nFrames: {self.num_frames}\n"
                  f"Frame Time: {_fmt_frame_time(self.frame_time)}\n").encode("utf-8")
        c = self.columns
        with open(self.path, "wb") as out:
            out.write(header)
            if self.frames == 0 or c == 0:
                out.write(b"\n" * self.frames)
                return
            # Joints that never moved get the value the whole-file writer gives them (converted once).
            fixed_cols, fixed = [], []
            for order, (joints, rcols) in self._orders.items():
                still = self._still[np.array(joints)]
                if still.any():
                    eul = quat.to_euler(self._first[np.array(joints)[still]].astype(np.float64), order)
                    fixed_cols.append(np.array(rcols)[still].ravel())
                    fixed.append(np.degrees(eul).ravel())
            top = self._top.copy()
            if fixed_cols:
                fixed_cols, fixed = np.concatenate(fixed_cols), np.concatenate(fixed)
                top[fixed_cols] = np.abs(fixed)
            nint = _integer_digits(float(top.max()), 6)
            rows = max(1, 16 * FORMAT_BLOCK // c)
            with open(self._scratch, "rb") as fh:
                for a in range(0, self.frames, rows):
                    n = min(rows, self.frames - a)
                    v = np.fromfile(fh, dtype=np.float64, count=n * c).reshape(n, c)
                    for cols, row, m in self._prefix:
                        if a < m:
                            v[: m - a, cols] = row
                    if len(fixed_cols):
                        v[:, fixed_cols] = fixed
                    out.writelines(_format_chunks(v, 6, nint))
