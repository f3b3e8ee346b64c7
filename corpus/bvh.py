"""BVH reading and writing.

The reader accepts what real files contain: any Euler order per joint, 0, 3 or 6 channels on
any joint (position channels on a non-root joint replace its OFFSET, Bandai-Namco style),
End Sites, unwrapped angles beyond +-180 degrees, tabs, CRLF and trailing spaces. The MOTION
block is parsed in one vectorized numpy pass; only when that fails does a slow scan run to
name the offending line.

Every problem raises :class:`~corpus.errors.BVHError` with the file and line number.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from . import quat
from .atomic import atomic_write_bytes
from .errors import BVHError
from .motion import EndSite, Motion, Skeleton

__all__ = ["read_bvh", "parse_bvh", "write_bvh", "format_bvh"]

_VALID_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")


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
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise BVHError("file not found", str(path)) from None
    except IsADirectoryError:
        raise BVHError("is a directory, not a BVH file", str(path)) from None
    except OSError as e:
        raise BVHError(f"cannot read: {e.strerror}", str(path)) from None
    return parse_bvh(data, source=str(path), fps=fps, name=path.stem if name is None else name)


def _decode(data: bytes, source: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise BVHError("not a text file (invalid UTF-8 byte)", source, line) from None


def parse_bvh(data: bytes | str, source: str = "<string>", fps: float | None = None, name: str = "") -> Motion:
    """Parse BVH text (``bytes`` or ``str``) into a :class:`Motion`; see :func:`read_bvh`."""
    text = _decode(data, source) if isinstance(data, (bytes, bytearray)) else data
    if "\x00" in text:
        raise BVHError("not a text file (contains NUL bytes)", source, text[: text.index("\x00")].count("\n") + 1)
    if not text.strip():
        raise BVHError("empty file", source, 1)
    m = re.search(r"^[ \t]*MOTION[ \t]*\r?$", text, flags=re.MULTILINE)
    if m is None:
        nlines = text.count("\n") + 1
        if "HIERARCHY" not in text[:200]:
            raise BVHError("not a BVH file: expected 'HIERARCHY' at the start", source, 1)
        raise BVHError("no MOTION section: the file ends inside or after the hierarchy", source, nlines)
    head = text[: m.start()]
    skel = _parse_hierarchy(head, source)
    motion_line = head.count("\n") + 1
    return _parse_motion(text[m.end():], motion_line, skel, source, fps, name)


# --- hierarchy ----------------------------------------------------------------------------
class _Tokens:
    def __init__(self, text: str, source: str):
        self.items: list[tuple[str, int]] = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            for t in _TOKEN.findall(line):
                self.items.append((t, lineno))
        self.pos = 0
        self.source = source
        self.last_line = max(1, text.count("\n") + 1)

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def line(self) -> int:
        return self.items[self.pos][1] if self.pos < len(self.items) else self.last_line

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise BVHError(f"unexpected end of hierarchy, expected {what} (unclosed brace?)", self.source, self.last_line)
        t = self.items[self.pos][0]
        self.pos += 1
        return t

    def expect(self, word: str) -> None:
        line = self.line()
        t = self.next(f"'{word}'")
        if t != word:
            raise BVHError(f"expected '{word}', found '{t}'", self.source, line)

    def number(self, what: str) -> float:
        line = self.line()
        t = self.next(what)
        try:
            v = float(t)
        except ValueError:
            raise BVHError(f"expected a number for {what}, found '{t}'", self.source, line) from None
        if not np.isfinite(v):
            raise BVHError(f"{what} is not finite ({t})", self.source, line)
        return v


def _parse_hierarchy(head: str, source: str) -> Skeleton:
    tk = _Tokens(head, source)
    tk.expect("HIERARCHY")
    line = tk.line()
    if tk.next("'ROOT'") != "ROOT":
        raise BVHError("expected 'ROOT' after HIERARCHY", source, line)
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[tuple[str, ...]] = []
    ends: list[EndSite] = []

    def joint(parent: int) -> None:
        line = tk.line()
        name = tk.next("a joint name")
        if name in ("{", "}"):
            raise BVHError("expected a joint name", source, line)
        if name in names:
            raise BVHError(f"duplicate joint name '{name}'", source, line)
        index = len(names)
        names.append(name)
        parents.append(parent)
        tk.expect("{")
        tk.expect("OFFSET")
        offsets.append(tuple(tk.number(f"OFFSET of '{name}'") for _ in range(3)))
        chans: tuple[str, ...] = ()
        if tk.peek() == "CHANNELS":
            tk.next("CHANNELS")
            cline = tk.line()
            n = tk.number(f"channel count of '{name}'")
            if n != int(n) or not 0 <= n <= 6:
                raise BVHError(f"channel count of '{name}' must be 0 to 6, found {n:g}", source, cline)
            chans = tuple(tk.next("a channel name") for _ in range(int(n)))
            bad = [c for c in chans if c not in _VALID_CHANNELS]
            if bad:
                raise BVHError(f"unknown channel '{bad[0]}' on '{name}' (expected X/Y/Z position or rotation)", source, cline)
            if len(set(chans)) != len(chans):
                raise BVHError(f"repeated channel on '{name}'", source, cline)
        channels.append(chans)
        while True:
            line = tk.line()
            t = tk.next(f"'}}' closing joint '{name}'")
            if t == "}":
                return
            if t == "JOINT":
                joint(index)
            elif t == "End":
                if tk.peek() == "Site":
                    tk.next("Site")
                tk.expect("{")
                tk.expect("OFFSET")
                off = tuple(tk.number(f"End Site OFFSET under '{name}'") for _ in range(3))
                tk.expect("}")
                ends.append(EndSite(index, off))
            else:
                raise BVHError(f"expected JOINT, End Site or '}}' inside '{name}', found '{t}'", source, line)

    joint(-1)
    if tk.peek() is not None:
        raise BVHError(f"unexpected '{tk.peek()}' after the root joint's closing brace (a second ROOT is not supported)",
                       source, tk.line())
    return Skeleton(tuple(names), np.array(parents), np.array(offsets, dtype=np.float32), tuple(channels), tuple(ends))


# --- motion -------------------------------------------------------------------------------
def _header_value(lines: list[str], idx: int, key: str, base_line: int, source: str) -> str:
    if idx >= len(lines):
        raise BVHError(f"file ends before '{key}'", source, base_line + idx)
    line = lines[idx].strip()
    if not line.startswith(key):
        raise BVHError(f"expected '{key}', found '{line[:40]}'", source, base_line + idx)
    return line[len(key):].strip()


def _parse_motion(body: str, motion_line: int, skel: Skeleton, source: str, fps: float | None, name: str) -> Motion:
    # body starts right after "MOTION" on motion_line.
    nl = body.find("\n")
    body = body[nl + 1:] if nl >= 0 else ""
    first = motion_line + 1  # line number of body's first line
    # The two header lines; skip blank lines between them (seen in hand-edited files).
    header: list[str] = []
    offset = 0
    pos = 0
    while len(header) < 2:
        end = body.find("\n", pos)
        raw = body[pos:] if end < 0 else body[pos:end]
        if raw.strip() or end < 0:
            header.append(raw)
        pos = len(body) if end < 0 else end + 1
        offset += 1
        if end < 0 and len(header) < 2:
            raise BVHError("file ends inside the MOTION header (expected 'Frames:' and 'Frame Time:')", source, first + offset - 1)
    frames_s = _header_value([header[0]], 0, "Frames:", first, source)
    try:
        nframes = int(frames_s)
    except ValueError:
        raise BVHError(f"'Frames:' must be a whole number, found '{frames_s}'", source, first) from None
    ft_line = first + offset - 1
    ft_s = _header_value([header[1]], 0, "Frame Time:", ft_line, source)
    try:
        frame_time = float(ft_s)
    except ValueError:
        raise BVHError(f"'Frame Time:' must be a number, found '{ft_s}'", source, ft_line) from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise BVHError(f"'Frame Time:' must be positive, found '{ft_s}'", source, ft_line)
    if nframes < 0:
        raise BVHError(f"'Frames:' must not be negative, found {nframes}", source, first)
    data_first_line = ft_line + 1
    block = body[pos:]

    nchan = sum(len(c) for c in skel.channels)
    values = _parse_block(block, nframes, nchan, data_first_line, source)
    true_fps = float(fps) if fps is not None else 1.0 / frame_time
    if fps is not None and not (np.isfinite(true_fps) and true_fps > 0):
        raise BVHError(f"fps must be positive, got {fps}", source)
    return _channels_to_motion(values, skel, true_fps, name, frame_time)


def _parse_block(block: str, nframes: int, nchan: int, first_line: int, source: str) -> np.ndarray:
    """``(nframes, nchan)`` float64 from the data lines, vectorized; precise errors otherwise."""
    raw = np.frombuffer(block.encode("ascii", errors="replace"), dtype=np.uint8)
    if raw.size == 0:
        if nframes == 0:
            return np.zeros((0, nchan))
        raise BVHError(f"no motion data: 'Frames:' says {nframes} but the file ends", source, first_line)
    newline = raw == 10
    space = (raw == 32) | (raw == 9) | (raw == 13) | newline
    start = ~space & np.concatenate([[True], space[:-1]])
    line_of = np.cumsum(newline) - newline  # line index (0-based) of every byte
    counts = np.bincount(line_of[start], minlength=int(line_of[-1]) + 1)
    data_lines = np.nonzero(counts)[0]
    if data_lines.size < nframes:
        last = first_line + (int(data_lines[-1]) if data_lines.size else 0)
        raise BVHError(f"truncated: 'Frames:' says {nframes} but only {data_lines.size} frame lines follow", source, last)
    if data_lines.size > nframes:
        extra = first_line + int(data_lines[nframes])
        raise BVHError(f"more frame lines than 'Frames:' says ({nframes})", source, extra)
    wrong = counts[data_lines] != nchan
    if np.any(wrong):
        k = int(np.argmax(wrong))
        raise BVHError(f"expected {nchan} values on a frame line, found {int(counts[data_lines[k]])}",
                       source, first_line + int(data_lines[k]))
    try:
        values = np.array(block.split(), dtype=np.float64)
    except ValueError:
        lines = block.split("\n")
        for li in data_lines:
            for tok in lines[li].split():
                try:
                    float(tok)
                except ValueError:
                    raise BVHError(f"not a number: '{tok[:30]}'", source, first_line + int(li)) from None
        raise BVHError("unreadable motion data", source, first_line)  # pragma: no cover
    values = values.reshape(nframes, nchan)
    bad = ~np.isfinite(values)
    if np.any(bad):
        row, col = np.argwhere(bad)[0]
        raise BVHError(f"value {values[row, col]} is not finite (channel {col + 1})", source, first_line + int(data_lines[row]))
    return values


def _channels_to_motion(values: np.ndarray, skel: Skeleton, fps: float, name: str, frame_time: float) -> Motion:
    f = values.shape[0]
    j = skel.num_joints
    rotations = np.empty((f, j, 4), dtype=np.float64)
    root_pos = np.broadcast_to(skel.offsets[0].astype(np.float64), (f, 3)).copy()
    translations = None
    col = 0
    for ji, chans in enumerate(skel.channels):
        block = values[:, col: col + len(chans)]
        col += len(chans)
        pos_cols = [(k, "XYZ".index(c[0])) for k, c in enumerate(chans) if c.endswith("position")]
        rot_cols = [k for k, c in enumerate(chans) if c.endswith("rotation")]
        if pos_cols:
            if ji == 0:
                tgt = root_pos
            else:
                if translations is None:
                    translations = np.broadcast_to(skel.offsets.astype(np.float64), (f, j, 3)).copy()
                tgt = translations[:, ji]
            for k, axis in pos_cols:
                tgt[:, axis] = block[:, k]
        order = "".join(chans[k][0] for k in rot_cols)
        rad = np.radians(block[:, rot_cols])
        if len(order) == 3 and order in quat.ORDERS:
            rotations[:, ji] = quat.from_euler(rad, order)
        else:  # 0, 1, 2 rotation channels or a repeated axis: multiply axis rotations in order
            q = quat.identity((f,), np.float64)
            for k, axis in enumerate(order):
                q = quat.multiply(q, quat.from_axis_angle(np.eye(3)[quat._AXIS[axis]], rad[:, k]))
            rotations[:, ji] = q
    rotations = quat.make_continuous(rotations, axis=0)
    if translations is not None:
        translations[:, 0] = root_pos
    return Motion(skel, fps, root_pos.astype(np.float32), rotations.astype(np.float32),
                  None if translations is None else translations.astype(np.float32), name=name,
                  meta={"header_frame_time": frame_time})


# --- writing ------------------------------------------------------------------------------
def _fmt(v: float) -> str:
    s = f"{v:.6f}"
    return "0.000000" if s == "-0.000000" else s


def _hierarchy_text(skel: Skeleton) -> str:
    out = ["HIERARCHY"]
    kids = skel.children
    ends_of: dict[int, list[EndSite]] = {}
    for e in skel.end_sites:
        ends_of.setdefault(e.parent, []).append(e)

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(_fmt(v) for v in skel.offsets[j]))
        if skel.channels[j]:
            out.append(f"{ind}\tCHANNELS {len(skel.channels[j])} " + " ".join(skel.channels[j]))
        for c in kids[j]:
            emit(c, depth + 1)
        for e in ends_of.get(j, []):
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET " + " ".join(_fmt(v) for v in e.offset))
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    emit(0, 0)
    return "\n".join(out) + "\n"


def _euler_continuous(q: np.ndarray, order: str) -> np.ndarray:
    """Euler angles (degrees) along time, unwrapped so consecutive frames never jump by 360."""
    e = quat.to_euler(q.astype(np.float64), order)
    return np.degrees(np.unwrap(e, axis=0)) if e.shape[0] > 1 else np.degrees(e)


def motion_channels(motion: Motion) -> np.ndarray:
    """``(F, C)`` float64 channel values of ``motion`` in its skeleton's channel layout."""
    skel = motion.skeleton
    f = motion.num_frames
    cols = []
    trans = motion.local_translations() if motion.translations is not None else None
    for ji, chans in enumerate(skel.channels):
        if not chans:
            continue
        order = "".join(c[0] for c in chans if c.endswith("rotation"))
        if order and order not in quat.ORDERS:
            raise ValueError(f"cannot write joint '{skel.names[ji]}' with rotation channels {order}")
        eul = _euler_continuous(motion.rotations[:, ji], order) if order else None
        pos = motion.root_positions if ji == 0 else (trans[:, ji] if trans is not None else
                                                     np.broadcast_to(skel.offsets[ji], (f, 3)))
        k = 0
        for c in chans:
            if c.endswith("position"):
                cols.append(pos[:, "XYZ".index(c[0])].astype(np.float64))
            else:
                cols.append(eul[:, k])
                k += 1
    return np.stack(cols, axis=1) if cols else np.zeros((f, 0))


def format_bvh(motion: Motion, frame_time: float | None = None) -> str:
    """BVH text of ``motion`` in its skeleton's channel layout.

    ``frame_time`` defaults to ``1 / motion.fps``. Angles are written in degrees with 6
    decimals, unwrapped along time so that no channel jumps by 360 degrees.
    """
    values = motion_channels(motion)
    values = np.where(np.abs(values) < 5e-7, 0.0, values)  # no "-0.000000"
    ft = 1.0 / motion.fps if frame_time is None else frame_time
    header = _hierarchy_text(motion.skeleton) + f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {ft:.8f}\n"
    if values.shape[0] == 0:
        return header
    row = " ".join(["%.6f"] * values.shape[1]) + "\n"
    # One C-level formatting call for the whole block (no Python loop per frame).
    return header + (row * values.shape[0]) % tuple(values.ravel().tolist())


def write_bvh(motion: Motion, path: str | os.PathLike, frame_time: float | None = None) -> None:
    """Write ``motion`` to ``path`` as BVH, atomically (a failed write leaves no partial file)."""
    atomic_write_bytes(path, format_bvh(motion, frame_time).encode("ascii"))
