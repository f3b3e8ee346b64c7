"""Render output: several dancers in one BVH file, one file per dancer, or ``.npz`` for programs.

One BVH holds every dancer (:func:`write_dancers_bvh`), laid out so that Blender's importer
(and any BVH reader) shows all of them at once as one armature::

    ROOT stage                      CHANNELS 0: a static shared root at the origin
        JOINT lead:hip              6 channels: the dancer's world position + rotation
            JOINT lead:abdomen ...  the dancer's own joints, names prefixed "<dancer>:"
        JOINT follow:hip            6 channels
            ...

* The shared root has no channels. It must still have a ``CHANNELS 0`` line (which
  :func:`corpus.bvh.format_bvh` writes): Blender 3.4's importer reads the line after
  ``OFFSET`` as the channel line, so without it the first dancer's top joint disappears.
  Blender and bvhio 1.5 both read ``CHANNELS 0`` (checked).
* A dancer's top joint is the dancer's own root (its ``OFFSET`` kept) with position channels:
  in BVH, position channels on a joint replace its offset, so its channel values are the
  dancer's world root position (the stage sits at the origin, unrotated).
* Joint names are ``"<dancer>:<joint>"``; Blender keeps ``:`` in bone names (checked by
  tests/test_output_blender.py), as do this project's reader and its preview
  (:func:`engine.views.figures.find_dancers`). Bone names are limited to 63 bytes in Blender.

:func:`read_dancers_bvh` / :func:`split_dancers` take such a file apart again. With
``split=True`` each dancer goes to its own file (``out.bvh`` -> ``out_lead.bvh``,
``out_follow.bvh``) with the dancer's skeleton unchanged (no prefixes, the dancer's root
is the file's root). ``.npz`` files (:func:`write_dancers_npz`) hold, per dancer ``d``,
``d/root_positions`` ``(F, 3)`` float32, ``d/rotations`` ``(F, J, 4)`` float32 (w, x, y, z,
local), ``d/fps`` float64, ``d/joint_names`` ``(J,)`` str, ``d/parents`` ``(J,)`` int64,
``d/offsets`` ``(J, 3)`` float32, ``d/channels`` ``(J,)`` str (BVH channel names joined by
spaces), ``d/end_site_parents`` ``(E,)`` int64, ``d/end_site_offsets`` ``(E, 3)`` float64 (and
``d/translations`` ``(F, J, 3)`` when non-root joints move), plus ``dancers``: the names in
order. ``numpy.load(path)`` reads it without pickle; the bytes depend only on the content.

Every file is written atomically (:mod:`corpus.atomic`); a multi-file write moves its files into
place only after all of them were written. :class:`OutputStream` writes the same files block by
block of frames as a render finishes them (a BVH's memory is one block; the bytes are those of
:func:`write_output`).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import zipfile
from pathlib import Path
from typing import Iterable, Mapping, Union

import numpy as np

from corpus import quat
from corpus.atomic import atomic_path
from corpus.bvh import format_bvh, format_bvh_bytes, read_bvh
from corpus.errors import GdanceError
from corpus.motion import EndSite, Motion, Skeleton

__all__ = [
    "read_render",
    "Dancers",
    "STAGE_JOINT",
    "SEPARATOR",
    "combine_dancers",
    "split_dancers",
    "format_dancers_bvh",
    "write_dancers_bvh",
    "write_split_bvh",
    "split_paths",
    "write_dancers_npz",
    "dancers_npz_bytes",
    "read_dancers_npz",
    "read_dancers_bvh",
    "write_output",
    "OutputStream",
]

#: Name of the shared static root joint of a multi-dancer BVH.
STAGE_JOINT = "stage"
#: Between a dancer's name and a joint's name in a multi-dancer BVH.
SEPARATOR = ":"
_STAGE_CHANNELS: tuple[str, ...] = ()  # see the module docstring
_POSITION = ("Xposition", "Yposition", "Zposition")
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_\-]*$")
_BLENDER_MAX_NAME = 63  # bytes; Blender truncates longer bone names

#: Dancers to write: name -> Motion, or (name, Motion) pairs, in file order.
Dancers = Union[Mapping[str, Motion], Iterable[tuple[str, Motion]]]


def _dancer_items(dancers: Dancers) -> list[tuple[str, Motion]]:
    items = list(dancers.items()) if isinstance(dancers, Mapping) else [tuple(x) for x in dancers]
    if not items:
        raise ValueError("no dancers to write")
    seen = set()
    for name, m in items:
        if not isinstance(name, str) or not _NAME.match(name):
            raise GdanceError(f"dancer name {name!r} cannot be used in a file: use letters, digits, '_' and '-'")
        if name in seen:
            raise GdanceError(f"two dancers are called {name!r}")
        seen.add(name)
        if not isinstance(m, Motion):
            raise TypeError(f"dancer {name!r}: expected a Motion, got {type(m).__name__}")
    return items


def combine_dancers(dancers: Dancers) -> Motion:
    """One :class:`Motion` holding every dancer under a static root (module docstring layout).

    ``dancers``: name -> Motion (or ``(name, Motion)`` pairs), in the order they appear in the
    file. All must have the same frame count and fps. The result has ``translations`` set (the
    dancers' roots are non-root joints with position channels).
    """
    items = _dancer_items(dancers)
    frames = {m.num_frames for _, m in items}
    rates = {float(m.fps) for _, m in items}
    if len(frames) != 1 or len(rates) != 1:
        detail = ", ".join(f"{n}: {m.num_frames} frames at {m.fps:g} fps" for n, m in items)
        raise ValueError(f"dancers must have the same frame count and fps ({detail})")
    f = frames.pop()
    names = [STAGE_JOINT]
    parents = [-1]
    offsets = [np.zeros(3, np.float32)]
    channels: list[tuple[str, ...]] = [_STAGE_CHANNELS]
    ends: list[EndSite] = []
    rot_blocks = [quat.identity((f, 1))]
    trans_blocks = [np.zeros((f, 1, 3), np.float32)]
    for dancer, m in items:
        sk = m.skeleton
        base = len(names)
        for j, jn in enumerate(sk.names):
            full = f"{dancer}{SEPARATOR}{jn}"
            if len(full.encode("utf-8")) > _BLENDER_MAX_NAME:
                raise GdanceError(f"joint name {full!r} is longer than Blender's {_BLENDER_MAX_NAME} bytes:"
                                  f" use a shorter dancer name than {dancer!r}")
            names.append(full)
            parents.append(0 if j == 0 else base + int(sk.parents[j]))
            chans = sk.channels[j]
            if j == 0 and not (set(_POSITION) <= set(chans) and len(chans) == 6):
                # The dancer's root must carry its world position (and a rotation).
                rot = tuple(c for c in chans if c.endswith("rotation")) or ("Zrotation", "Xrotation", "Yrotation")
                chans = _POSITION + rot
            channels.append(chans)
        offsets.extend(sk.offsets)
        ends.extend(EndSite(base + e.parent, e.offset) for e in sk.end_sites)
        rot_blocks.append(m.rotations)
        trans_blocks.append(m.local_translations())
    skel = Skeleton(tuple(names), np.array(parents), np.array(offsets, np.float32), tuple(channels), tuple(ends))
    return Motion(skel, rates.pop(), np.zeros((f, 3), np.float32), np.concatenate(rot_blocks, axis=1),
                  np.concatenate(trans_blocks, axis=1), name="+".join(n for n, _ in items))


def split_dancers(motion: Motion, default_name: str = "") -> dict[str, Motion]:
    """The dancers of a (possibly multi-dancer) motion, in joint order: name -> Motion.

    A dancer is the subtree under a joint with position channels that has no ancestor with
    position channels (as in :func:`engine.views.figures.find_dancers`); joints above (the static
    stage) belong to nobody, and their transform is folded into each dancer's root. The name
    is the root joint's prefix before ``:``, which is stripped from the dancer's joint names.
    A motion without such a prefix is one dancer named ``default_name`` (default: the
    motion's name, else ``"dancer"``).
    """
    sk = motion.skeleton
    n = sk.num_joints
    owner = np.full(n, -1, dtype=np.int64)
    roots: list[int] = []
    for j in range(n):  # parents[j] < j: parents are seen first
        p = sk.parents[j]
        if p >= 0 and owner[p] >= 0:
            owner[j] = owner[p]
        elif sk.has_position_channels(j):
            owner[j] = j
            roots.append(j)
    if not roots or roots == [0]:
        return {default_name or motion.name or "dancer": motion}
    trans = motion.local_translations()
    out: dict[str, Motion] = {}
    for r in roots:
        joints = np.flatnonzero(owner == r)
        prefix = sk.names[r].split(SEPARATOR, 1)[0] + SEPARATOR if SEPARATOR in sk.names[r] else ""
        name = prefix[:-1] if prefix else sk.names[r]
        if name in out:
            raise GdanceError(f"two dancers are called {name!r}")
        local = {int(g): k for k, g in enumerate(joints)}
        names = tuple(sk.names[g][len(prefix):] if prefix and sk.names[g].startswith(prefix) else sk.names[g]
                      for g in joints)
        parents = np.array([-1] + [local[int(sk.parents[g])] for g in joints[1:]])
        ends = tuple(EndSite(local[e.parent], e.offset) for e in sk.end_sites if e.parent in local)
        sub = Skeleton(names, parents, sk.offsets[joints], tuple(sk.channels[g] for g in joints), ends)
        # World transform of the root: compose the static joints above it (usually just the stage).
        chain = []
        p = int(sk.parents[r])
        while p >= 0:
            chain.append(p)
            p = int(sk.parents[p])
        g_rot = quat.identity((motion.num_frames,), np.float64)
        g_pos = np.zeros((motion.num_frames, 3))
        for a in reversed(chain):  # from the top down
            g_pos = g_pos + quat.rotate(g_rot, trans[:, a].astype(np.float64))
            g_rot = quat.multiply(g_rot, motion.rotations[:, a].astype(np.float64))
        root_pos = g_pos + quat.rotate(g_rot, trans[:, r].astype(np.float64))
        rot = motion.rotations[:, joints].copy()
        rot[:, 0] = quat.multiply(g_rot, rot[:, 0].astype(np.float64))
        moving = [k for k, g in enumerate(joints) if k and sk.has_position_channels(int(g))]
        sub_trans = None
        if moving:
            sub_trans = trans[:, joints].copy()
            sub_trans[:, 0] = root_pos
        out[name] = Motion(sub, motion.fps, root_pos, quat.make_continuous(rot, axis=0), sub_trans, name=name,
                           meta=dict(motion.meta))
    return out


def format_dancers_bvh(dancers: Dancers) -> str:
    """BVH text of all dancers in one file (:func:`combine_dancers`, then :func:`corpus.bvh.format_bvh`)."""
    return format_bvh(combine_dancers(dancers))


def write_dancers_bvh(path: str | os.PathLike, dancers: Dancers) -> Path:
    """Write every dancer into one BVH file at ``path``, atomically. Returns the path."""
    data = format_bvh_bytes(combine_dancers(dancers))
    path = Path(path)
    with _atomic_files([path]) as (tmp,):
        tmp.write_bytes(data)
    return path


def split_paths(path: str | os.PathLike, names: Iterable[str]) -> list[Path]:
    """Per-dancer file names for ``path``: ``out.bvh`` -> ``out_lead.bvh``, ``out_follow.bvh``."""
    p = Path(path)
    return [p.with_name(f"{p.stem}_{n}{p.suffix}") for n in names]


def write_split_bvh(path: str | os.PathLike, dancers: Dancers) -> list[Path]:
    """One BVH per dancer (:func:`split_paths`), each with the dancer's own skeleton.

    All files are formatted first and moved into place together at the end. Returns the paths.
    """
    items = _dancer_items(dancers)
    paths = split_paths(path, [n for n, _ in items])
    texts = [format_bvh_bytes(m) for _, m in items]
    with _atomic_files(paths) as tmps:
        for tmp, data in zip(tmps, texts):
            tmp.write_bytes(data)
    return paths


def dancers_npz_bytes(dancers: Dancers) -> bytes:
    """The ``.npz`` file (module docstring) as bytes: an uncompressed zip with fixed timestamps,
    so the same motions always give the same bytes."""
    arrays = _npz_arrays(_dancer_items(dancers))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for key, arr in arrays.items():
            info = zipfile.ZipInfo(key + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            member = io.BytesIO()
            np.lib.format.write_array(member, np.array(arr, order="C", copy=None), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def _npz_arrays(items) -> dict[str, np.ndarray]:
    """The ``.npz`` file's entries, in file order, for ``(name, Motion)`` pairs."""
    items = list(items)
    arrays: dict[str, np.ndarray] = {"dancers": np.array([n for n, _ in items], dtype=str)}
    for name, m in items:
        sk = m.skeleton
        arrays[f"{name}/root_positions"] = m.root_positions.astype(np.float32)
        arrays[f"{name}/rotations"] = m.rotations.astype(np.float32)
        arrays[f"{name}/fps"] = np.array(float(m.fps))
        arrays[f"{name}/joint_names"] = np.array(sk.names, dtype=str)
        arrays[f"{name}/parents"] = sk.parents.astype(np.int64)
        arrays[f"{name}/offsets"] = sk.offsets.astype(np.float32)
        arrays[f"{name}/channels"] = np.array([" ".join(c) for c in sk.channels], dtype=str)
        arrays[f"{name}/end_site_parents"] = np.array([e.parent for e in sk.end_sites], dtype=np.int64)
        arrays[f"{name}/end_site_offsets"] = np.array([e.offset for e in sk.end_sites], dtype=np.float64).reshape(-1, 3)
        if m.translations is not None:
            arrays[f"{name}/translations"] = m.translations.astype(np.float32)
    return arrays


def write_dancers_npz(path: str | os.PathLike, dancers: Dancers) -> Path:
    """Write the dancers as ``.npz`` (module docstring) at ``path``, atomically. Returns the path."""
    data = dancers_npz_bytes(dancers)
    path = Path(path)
    with _atomic_files([path]) as (tmp,):
        tmp.write_bytes(data)
    return path


def read_dancers_npz(path: str | os.PathLike) -> dict[str, Motion]:
    """Read a file written by :func:`write_dancers_npz` back into name -> Motion."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise GdanceError("file not found", str(path)) from None
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise GdanceError(f"not a gdance .npz file ({e})", str(path)) from None
    if "dancers" not in data:
        raise GdanceError("not a gdance .npz file (no 'dancers' entry)", str(path))
    out = {}
    for name in data["dancers"].tolist():
        try:
            ep = data[f"{name}/end_site_parents"]
            eo = data[f"{name}/end_site_offsets"]
            sk = Skeleton(tuple(data[f"{name}/joint_names"].tolist()), data[f"{name}/parents"],
                          data[f"{name}/offsets"],
                          tuple(tuple(c.split()) for c in data[f"{name}/channels"].tolist()),
                          tuple(EndSite(int(p), tuple(float(v) for v in o)) for p, o in zip(ep, eo)))
            out[name] = Motion(sk, float(data[f"{name}/fps"]), data[f"{name}/root_positions"],
                               data[f"{name}/rotations"], data.get(f"{name}/translations"), name=name)
        except KeyError as e:
            raise GdanceError(f"dancer {name!r} lacks the entry {e.args[0]!r}", str(path)) from None
        except ValueError as e:
            raise GdanceError(f"dancer {name!r}: {e}", str(path)) from None
    return out


def read_dancers_bvh(path: str | os.PathLike, fps: float | None = None) -> dict[str, Motion]:
    """Read a BVH file (multi-dancer or ordinary) into name -> Motion (:func:`split_dancers`)."""
    m = read_bvh(path, fps=fps)
    return split_dancers(m)


def write_output(path: str | os.PathLike, dancers: Dancers,
                 split: bool = False) -> list[Path]:
    """Write a render's dancers by the file extension of ``path``.

    ``.bvh``: one file with every dancer, or with ``split`` one file per dancer;
    ``.npz``: the arrays for programs (``split`` is not allowed). Returns the written paths.
    """
    suffix = check_output_path(path, split)
    if suffix == ".bvh":
        return write_split_bvh(path, dancers) if split else [write_dancers_bvh(path, dancers)]
    return [write_dancers_npz(path, dancers)]


def check_output_path(path: str | os.PathLike, split: bool = False) -> str:
    """The output's kind (``".bvh"`` or ``".npz"``), or a :class:`GdanceError` saying why ``path``
    cannot be written -- called before a render starts, so a typo costs no render time."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".bvh", ".npz"):
        raise GdanceError(f"output must end in .bvh or .npz (found '{suffix or 'no extension'}')", str(path))
    if suffix == ".npz" and split:
        raise GdanceError("--split applies to .bvh output; an .npz file already keeps dancers apart", str(path))
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise GdanceError("output folder does not exist", str(parent))
    if not split:
        from corpus.atomic import check_writable

        try:
            check_writable(p)  # a read-only file is never replaced
        except PermissionError as e:
            raise GdanceError(e.strerror, str(path)) from None
    return suffix


@contextlib.contextmanager
def _atomic_files(paths: list[Path]):
    """Temporary paths beside ``paths``; all moved into place only if the block succeeds."""
    for p in paths:
        parent = p.parent if str(p.parent) else Path(".")
        if not parent.is_dir():
            raise GdanceError("output folder does not exist", str(parent))
    with contextlib.ExitStack() as stack:
        tmps = [stack.enter_context(atomic_path(p)) for p in paths]
        yield tmps


def read_render(path: str | os.PathLike) -> dict[str, Motion]:
    """The dancers of a rendered ``.bvh`` (or any BVH) or ``.npz`` file: name -> Motion."""
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        return read_dancers_npz(path)
    if suffix == ".bvh":
        if not Path(path).is_file():
            raise GdanceError("file not found", str(path))
        return read_dancers_bvh(path)
    raise GdanceError(f"a render is a .bvh or .npz file (found '{suffix or 'no extension'}')", str(path))


class OutputStream:
    """A render's output files written as its blocks of frames finish: the bytes
    :func:`write_output` gives for the whole render.

    ::

        with OutputStream("out.bvh", skeleton, ["lead", "follow"], frames, fps) as out:
            out.write({"lead": motion_block, "follow": motion_block})  # consecutive frames
        out.paths  # the written files

    Memory is two blocks whatever the length: each block is written on a worker thread while
    the caller renders the next one (:meth:`write` first waits for the previous block, and an
    error writing it is raised there or when the ``with`` block ends). ``.bvh`` output (one
    file, or one per dancer with ``split``) goes through :class:`corpus.bvh.BVHWriter` (frame
    values wait in a scratch file beside the output, 8 bytes a value, until the last block
    fixes the column width); ``.npz`` output keeps each dancer's root positions and rotations
    in scratch files beside it (float32, as the file holds them) and copies them into the zip at
    the end. Files move into place, together, only when the ``with`` block ends without an
    error; otherwise nothing is written. The blocks' arrays must not change after
    :meth:`write` (the renderer's never do: each block is new arrays).
    """

    def __init__(self, path: str | os.PathLike, skeleton: Skeleton, names: Iterable[str], num_frames: int,
                 fps: float, split: bool = False):
        self.path = Path(path)
        self.skeleton = skeleton
        self.names = list(names)
        self.num_frames = int(num_frames)
        self.fps = float(fps)
        self.split = bool(split)
        self.suffix = check_output_path(path, split)
        self.paths = split_paths(path, self.names) if split else [self.path]
        self.frames = 0
        self._stack: contextlib.ExitStack | None = None
        self._writers: list = []
        self._scratch: dict[str, tuple] = {}  # .npz: dancer -> (positions file, rotations file)
        self._pool = None      # the worker thread that writes the blocks
        self._pending = None   # the future of the block it is writing

    def __enter__(self) -> "OutputStream":
        from corpus.atomic import scratch_path
        from corpus.bvh import BVHWriter

        one = {n: Motion(self.skeleton, self.fps, np.zeros((1, 3), np.float32),
                         quat.identity((1, self.skeleton.num_joints)).astype(np.float32), name=n) for n in self.names}
        _dancer_items(one)  # names usable in a file, none twice
        stack = contextlib.ExitStack()
        try:
            self._tmps = stack.enter_context(_atomic_files(self.paths))
            if self.suffix == ".bvh":
                skels = ([m.skeleton for m in one.values()] if self.split else [combine_dancers(one).skeleton])
                self._writers = [stack.enter_context(BVHWriter(tmp, sk, self.num_frames, self.fps, scratch_beside=p))
                                 for tmp, sk, p in zip(self._tmps, skels, self.paths)]
            else:
                for n in self.names:
                    files = [stack.enter_context(scratch_path(self.path, f".{n}.{what}")) for what in ("pos", "rot")]
                    self._scratch[n] = tuple(stack.enter_context(open(f, "w+b")) for f in files)
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        return self

    def write(self, dancers: Mapping[str, Motion]) -> None:
        """Append the next frames of every dancer (``name -> Motion``, the same frame count each)."""
        f = dancers[self.names[0]].num_frames
        if self.frames + f > self.num_frames:
            raise ValueError(f"more frames than the {self.num_frames} announced")
        # The Euler conversion and the scratch file of a block run beside the rendering of the
        # next one (numpy releases the interpreter lock): the two cores both work.
        self._wait()
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gdance-output")
        self._pending = self._pool.submit(self._write_block, dict(dancers))
        self.frames += f

    def _wait(self) -> None:
        """Wait for the block being written; its error, if any, is raised here."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def _write_block(self, dancers: Mapping[str, Motion]) -> None:
        if self.suffix == ".npz":
            for n in self.names:
                pos, rot = self._scratch[n]
                np.ascontiguousarray(dancers[n].root_positions, np.float32).tofile(pos)
                np.ascontiguousarray(dancers[n].rotations, np.float32).tofile(rot)
        elif self.split:
            for w, n in zip(self._writers, self.names):
                w.write(dancers[n])
        else:
            self._writers[0].write(combine_dancers([(n, dancers[n]) for n in self.names]))

    def __exit__(self, kind, value, tb) -> bool:
        stack, self._stack = self._stack, None
        pool, self._pool = self._pool, None
        failed = None
        try:
            self._wait()  # before any file closes
        except BaseException as e:
            failed = e
        finally:
            if pool is not None:
                pool.shutdown()
        if failed is not None and kind is None:  # the last block's error: nothing moves into place
            stack.__exit__(type(failed), failed, failed.__traceback__)
            raise failed
        if kind is None and self.suffix == ".npz":
            try:
                if self.frames != self.num_frames:
                    raise ValueError(f"{self.frames} frames written, {self.num_frames} announced")
                with open(self._tmps[0], "wb") as fh:
                    _write_npz(fh, self.skeleton, self.fps, self.names, self.num_frames, self._scratch)
            except BaseException:
                import sys

                if not stack.__exit__(*sys.exc_info()):
                    raise
                return False
        return bool(stack.__exit__(kind, value, tb))


def _write_npz(fh, skeleton: Skeleton, fps: float, names: list[str], frames: int, scratch: dict) -> None:
    """The bytes of :func:`dancers_npz_bytes` for dancers whose positions and rotations lie in
    scratch files: the zip members are written as ``ZipFile.writestr`` writes them (the size
    known up front), the big arrays copied in chunks."""
    j = skeleton.num_joints
    small = {n: Motion(skeleton, fps, np.zeros((1, 3), np.float32), quat.identity((1, j)).astype(np.float32), name=n)
             for n in names}
    layout = _npz_arrays(small.items())
    shapes = {"root_positions": (frames, 3), "rotations": (frames, j, 4)}
    with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_STORED) as zf:
        for key, arr in layout.items():
            name, _, field = key.partition("/")
            info = zipfile.ZipInfo(key + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            if field in shapes:
                header = io.BytesIO()
                d = np.lib.format.header_data_from_array_1_0(np.zeros((0,) + shapes[field][1:], np.float32))
                d["shape"] = shapes[field]
                np.lib.format.write_array_header_1_0(header, d)
                src = scratch[name][0 if field == "root_positions" else 1]
                size = int(np.prod(shapes[field])) * 4
                info.file_size = header.tell() + size
                src.flush()
                src.seek(0)
                with zf.open(info, "w") as dest:
                    dest.write(header.getvalue())
                    while True:
                        chunk = src.read(16 << 20)
                        if not chunk:
                            break
                        dest.write(chunk)
            else:
                member = io.BytesIO()
                np.lib.format.write_array(member, np.array(arr, order="C", copy=None), allow_pickle=False)
                zf.writestr(info, member.getvalue())
