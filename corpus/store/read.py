"""Reading a corpus file: whole (every table, checked) or only its catalog (h5py alone).

* **Integrity.** Every dataset carries a Fletcher-32 checksum and the metadata is checksummed,
  so flipped or overwritten bytes raise :class:`~corpus.errors.CorpusError` naming the file
  (truncated, checksum mismatch, ...) instead of giving wrong numbers.
* **Whole reads.** :func:`read_corpus_tables` reads every table into memory at once (row-wise
  reads of compressed chunks are 20-40x slower) and closes the file.
* **Cheap catalog.** :func:`read_catalog` and :func:`read_info` read only attributes and the
  small take tables, with h5py alone (no torch, no FAISS), for ``gdance check``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..catalog import DESCRIPTOR_NAMES, Catalog, ScaleInfo, TakeInfo
from ..errors import CorpusError
from ..motion import EndSite, Skeleton
from .fileformat import FORMAT_NAME, FORMAT_VERSION, check_model_blob
from .paths import DEFAULT_CORPUS, resolve_corpus
from .records import Scale, Take

__all__ = ["read_catalog", "read_info", "read_corpus_tables"]


def _h5():
    import h5py

    return h5py


def _open_h5(path: Path):
    """Open ``path`` read-only, turning every way that can fail into one CorpusError."""
    h5py = _h5()
    if not path.exists():
        hint = " (build it: gdance corpus build ... -o FILE.h5; see docs/corpus.md)" if path == DEFAULT_CORPUS else ""
        raise CorpusError(f"corpus file not found{hint}", path=str(path))
    if path.is_dir():
        raise CorpusError("is a directory, not a corpus file", path=str(path))
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as e:
        raise CorpusError(f"cannot read: {e.strerror}", path=str(path)) from None
    if head != b"\x89HDF\r\n\x1a\n":
        raise CorpusError("not a corpus file (not HDF5: wrong signature)", path=str(path))
    try:
        f = h5py.File(path, "r", locking=False)
    except Exception as e:  # h5py raises OSError/RuntimeError with HDF5's message
        raise CorpusError(f"damaged or truncated corpus file ({_damage(e)})", path=str(path)) from None
    try:
        _check_format(f, path)
    except CorpusError:
        f.close()
        raise
    except Exception as e:
        f.close()
        raise CorpusError(f"damaged corpus file ({_damage(e)})", path=str(path)) from None
    return f


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _attr(obj, name: str, path: Path, kind: type | None = None):
    try:
        v = obj.attrs[name]
    except KeyError:
        raise CorpusError(f"missing attribute {name!r} on {obj.name}", path=str(path)) from None
    except Exception as e:
        raise CorpusError(f"unreadable attribute {name!r} on {obj.name} ({_first_line(e)})", path=str(path)) from None
    if isinstance(v, (bytes, np.bytes_)):
        v = bytes(v).decode("utf-8")
    elif isinstance(v, np.ndarray) and v.dtype.kind == "S":
        v = [bytes(x).decode("utf-8") for x in v]
    if kind is not None:
        try:
            v = kind(v)
        except (TypeError, ValueError):
            raise CorpusError(f"attribute {name!r} on {obj.name} has an invalid value {v!r}", path=str(path)) from None
    return v


def _check_format(f, path: Path) -> int:
    fmt = f.attrs.get("format")
    if fmt is not None and isinstance(fmt, (bytes, np.bytes_)):
        fmt = bytes(fmt).decode("utf-8", "replace")
    if fmt != FORMAT_NAME:
        raise CorpusError("an HDF5 file, but not a gdance corpus (no 'format' attribute "
                          f"equal to {FORMAT_NAME!r})", path=str(path))
    version = _attr(f, "format_version", path, int)
    if version > FORMAT_VERSION:
        raise CorpusError(f"corpus format version {version} is newer than this gdance reads "
                          f"(up to {FORMAT_VERSION}); upgrade gdance", path=str(path))
    if version < 1:
        raise CorpusError(f"invalid corpus format version {version}", path=str(path))
    return version


def _damage(e: BaseException) -> str:
    """HDF5's reason for a failed read, in words a user can act on."""
    msg = _first_line(e)
    m = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", msg)
    if m:
        return f"truncated: {int(m.group(1)):,} of {int(m.group(2)):,} bytes"
    if "filter returned failure" in msg:
        return "checksum mismatch: overwritten or corrupted bytes"
    if "checksum" in msg:
        return "metadata checksum mismatch: overwritten or corrupted bytes"
    return msg


def _read(f, name: str, path: Path) -> np.ndarray:
    try:
        ds = f[name]
    except KeyError as e:
        if "not found" in str(e) or "doesn't exist" in str(e):
            raise CorpusError(f"missing dataset /{name}", path=str(path)) from None
        raise CorpusError(f"damaged corpus file at /{name} ({_damage(e)})", path=str(path)) from None
    except Exception as e:
        raise CorpusError(f"damaged corpus file at /{name} ({_damage(e)})", path=str(path)) from None
    try:
        return ds[()]
    except Exception as e:
        raise CorpusError(f"damaged dataset /{name} ({_damage(e)})", path=str(path)) from None


def _strings(a: np.ndarray) -> list[str]:
    return [bytes(x).decode("utf-8") for x in np.asarray(a).reshape(-1)]


def _expect(cond: bool, what: str, path: Path) -> None:
    if not cond:
        raise CorpusError(f"inconsistent corpus file: {what}", path=str(path))


def read_catalog(path_or_default: str | os.PathLike) -> Catalog:
    """Scales, takes and descriptor names of a corpus file, read with h5py only (fast).

    Reads attributes and the take tables; no torch, no FAISS, no frame data.
    """
    path = resolve_corpus(path_or_default)
    f = _open_h5(path)
    try:
        fps = _attr(f, "fps", path, float)
        names = _strings(_read(f, "takes/name", path))
        counts = _read(f, "takes/frame_count", path)
        _expect(len(counts) == len(names), "takes/frame_count length differs from takes/name", path)
        scales = {}
        for sname in _scale_names(f, path):
            g = f["scales"][sname]
            try:
                n = int(g["take"].shape[0])
                d = int(g["latents"].shape[1])
            except Exception as e:
                raise CorpusError(f"corrupt scale {sname!r} ({_first_line(e)})", path=str(path)) from None
            scales[sname] = ScaleInfo(sname, _attr(g, "length", path, int), _attr(g, "hop", path, int), d, n)
        performers = _read_performers(f, path, names)
        takes = {n: TakeInfo(n, int(c), fps, pf) for n, c, pf in zip(names, counts, performers)}
        return Catalog(fps=fps, scales=scales, takes=takes, descriptors=DESCRIPTOR_NAMES, source=str(path))
    finally:
        f.close()


def read_info(path_or_default: str | os.PathLike) -> dict[str, Any]:
    """A JSON-ready summary of a corpus file (h5py only, no frame data read).

    Keys: ``file``, ``format_version``, ``fps``, ``takes`` (count), ``frames``,
    ``duration_s``, ``size_bytes``, ``trim_start``, ``writer``, ``scales`` (per name:
    ``grains``, ``latent_dim``, ``grain_length``, ``hop``, ``model_sha256``) and
    ``performers`` (per known performer: ``name``, ``takes``, ``frames``, ``duration_s``) and
    ``take_list`` (per take: ``name``, ``frames``, ``source_file``, ``source_sha256``, ``performer``,
    ``cleaned``: whether glitches were looked for, ``repaired_frames``: the source frames
    glitch cleaning changed).
    """
    path = resolve_corpus(path_or_default)
    cat = read_catalog(path)
    f = _open_h5(path)
    try:
        version = _check_format(f, path)
        files = _strings(_read(f, "takes/source_file", path))
        shas = _strings(_read(f, "takes/source_sha256", path))
        repairs = _read_repairs(f, path, len(files))
        cleaned = _read_cleaned(f, path, len(files))
        scales = {}
        for name, s in cat.scales.items():
            scales[name] = {"grains": s.grains, "latent_dim": s.latent_dim, "grain_length": s.length,
                            "hop": s.hop, "model_sha256": _attr(f["scales"][name], "model_sha256", path, str)}
        frames = sum(t.frames for t in cat.takes.values())
        return {
            "file": str(path),
            "format_version": version,
            "fps": cat.fps,
            "takes": len(cat.takes),
            "frames": frames,
            "duration_s": frames / cat.fps,
            "size_bytes": path.stat().st_size,
            "trim_start": _attr(f, "trim_start", path, int),
            "writer": _attr(f, "writer", path, str),
            "scales": scales,
            "performers": [{"name": who, "takes": len(names), "frames": sum(cat.takes[n].frames for n in names),
                            "duration_s": sum(cat.takes[n].frames for n in names) / cat.fps}
                           for who, names in cat.performers.items()],
            "take_list": [{"name": t.name, "frames": t.frames, "source_file": fl, "source_sha256": sh,
                           "performer": t.performer, "cleaned": bool(cl), "repaired_frames": np.unique(rp[:, 0]).astype(int).tolist()}
                          for t, fl, sh, rp, cl in zip(cat.takes.values(), files, shas, repairs, cleaned)],
        }
    finally:
        f.close()


def _read_repairs(f, path: Path, nt: int) -> list[np.ndarray]:
    """Per take, its ``(R, 2)`` glitch repairs; empty for every take of a file without them."""
    if "repair_count" not in f["takes"]:
        return [np.zeros((0, 2), np.int32) for _ in range(nt)]
    counts = _read(f, "takes/repair_count", path).astype(np.int64)
    rows = _read(f, "takes/repairs", path).reshape(-1, 2).astype(np.int32)
    _expect(counts.shape == (nt,) and counts.min(initial=0) >= 0 and int(counts.sum()) == len(rows),
            "takes/repair_count does not add up to takes/repairs", path)
    return np.split(rows, np.cumsum(counts)[:-1]) if nt else []


def _read_performers(f, path: Path, names: list[str]) -> list[str]:
    """Per take, its performer; for files without the table, what the take's name implies."""
    from .performers import performer_from_name

    if "performer" not in f["takes"]:
        return [performer_from_name(n) for n in names]
    out = _strings(_read(f, "takes/performer", path))
    _expect(len(out) == len(names), f"takes/performer has {len(out)} rows for {len(names)} takes", path)
    return out


def _read_cleaned(f, path: Path, nt: int) -> np.ndarray:
    """Per take, whether the build cleaned its glitches (all False for older files)."""
    if "cleaned" not in f["takes"]:
        return np.zeros(nt, bool)
    c = _read(f, "takes/cleaned", path)
    _expect(c.shape == (nt,), f"takes/cleaned has {c.shape} rows for {nt} takes", path)
    return c.astype(bool)


def _scale_names(f, path: Path) -> list[str]:
    if "scales" not in f:
        raise CorpusError("missing group /scales", path=str(path))
    order = _attr(f["scales"], "order", path)
    order = [order] if isinstance(order, str) else list(order)
    _expect(sorted(order) == sorted(f["scales"].keys()), "/scales order attribute does not list its groups", path)
    return order


def read_corpus_tables(path: Path) -> dict[str, Any]:
    """Every table of the corpus file at ``path``, checked, as the keyword arguments of
    :class:`~corpus.store.corpus.Corpus` (what :meth:`Corpus.open` builds it from).

    Raises :class:`CorpusError` with the file name for a missing, non-HDF5, corrupt,
    truncated, inconsistent or newer-format file, and for a model blob that is not safetensors.
    """
    f = _open_h5(path)
    try:
        return _read_open(f, path)
    except CorpusError:
        raise
    except Exception as e:  # any other failure inside a damaged file: still one clear line
        raise CorpusError(f"damaged corpus file ({_damage(e)})", path=str(path)) from None
    finally:
        f.close()

def _read_open(f, path: Path) -> dict[str, Any]:
    version = _check_format(f, path)
    fps = _attr(f, "fps", path, float)
    _expect(fps > 0 and np.isfinite(fps), f"fps {fps}", path)
    trim = _attr(f, "trim_start", path, int)
    r = lambda name: _read(f, name, path)  # noqa: E731
    names = _strings(r("skeleton/names"))
    channels = tuple(tuple(c.split()) for c in _strings(r("skeleton/channels")))
    es_par = r("skeleton/end_site_parents")
    es_off = r("skeleton/end_site_offsets").reshape(-1, 3)
    try:
        skeleton = Skeleton(
            names=tuple(names), parents=r("skeleton/parents").astype(np.int64), offsets=r("skeleton/offsets"),
            channels=channels,
            end_sites=tuple(EndSite(int(p), tuple(float(v) for v in o)) for p, o in zip(es_par, es_off)),
        )
    except ValueError as e:
        raise CorpusError(f"invalid skeleton ({e})", path=str(path)) from None
    j = skeleton.num_joints

    t_names = _strings(r("takes/name"))
    t_files = _strings(r("takes/source_file"))
    t_sha = _strings(r("takes/source_sha256"))
    t_fps = r("takes/source_fps")
    t_off = r("takes/frame_offset")
    t_cnt = r("takes/frame_count")
    t_floor = r("takes/floor")
    const = r("takes/constant_rotations")
    nt = len(t_names)
    for arr, what in ((t_files, "source_file"), (t_sha, "source_sha256"), (t_fps, "source_fps"),
                      (t_off, "frame_offset"), (t_cnt, "frame_count"), (t_floor, "floor")):
        _expect(len(arr) == nt, f"takes/{what} has {len(arr)} rows for {nt} takes", path)
    _expect(const.shape == (nt, j, 4), f"takes/constant_rotations shape {const.shape}", path)
    _expect(len(set(t_names)) == nt, "duplicate take names", path)

    animated = r("frames/animated_joints").astype(np.int64)
    rot = r("frames/rotations")
    nf = rot.shape[0]
    _expect(rot.shape == (nf, len(animated), 4), f"frames/rotations shape {rot.shape}", path)
    _expect(animated.size == 0 or (animated.min() >= 0 and animated.max() < j), "frames/animated_joints out of range", path)
    cols = {}
    for name, shape in (("root_height", (nf,)), ("root_velocity", (nf, 3)), ("yaw_rate", (nf,)),
                        ("root_position", (nf, 3)), ("root_heading", (nf,))):
        cols[name] = r(f"frames/{name}")
        _expect(cols[name].shape == shape, f"frames/{name} shape {cols[name].shape}, expected {shape}", path)
    expected_off = np.concatenate([[0], np.cumsum(t_cnt)[:-1]]) if nt else np.zeros(0)
    _expect(np.array_equal(t_off, expected_off) and int(np.sum(t_cnt)) == nf,
            "take frame offsets/counts do not tile the frame tables", path)
    repairs = _read_repairs(f, path, nt)
    cleaned = _read_cleaned(f, path, nt)
    performers = _read_performers(f, path, t_names)
    takes = [Take(n, fl, sh, float(sf), int(c), int(o), float(fo), rp, bool(cl), pf)
             for n, fl, sh, sf, c, o, fo, rp, cl, pf in zip(t_names, t_files, t_sha, t_fps, t_cnt, t_off, t_floor,
                                                           repairs, cleaned, performers)]
    desc_joints = r("descriptor_joints").astype(np.int64)

    scales: dict[str, Scale] = {}
    for sname in _scale_names(f, path):
        g = f["scales"][sname]
        pre = f"scales/{sname}"
        length = _attr(g, "length", path, int)
        hop = _attr(g, "hop", path, int)
        take = r(f"{pre}/take").astype(np.int64)
        start = r(f"{pre}/start").astype(np.int64)
        lat = r(f"{pre}/latents")
        desc = r(f"{pre}/descriptors")
        n = take.shape[0]
        _expect(length >= 1 and hop >= 1, f"scale {sname!r} length {length} / hop {hop}", path)
        _expect(start.shape == (n,) and lat.ndim == 2 and lat.shape[0] == n, f"scale {sname!r} table sizes", path)
        _expect(desc.shape == (n, len(DESCRIPTOR_NAMES)), f"scale {sname!r} descriptors shape {desc.shape}", path)
        dnames = _attr(g["descriptors"], "names", path)
        _expect(list(dnames) == list(DESCRIPTOR_NAMES), f"scale {sname!r} descriptor names {dnames}", path)
        if n:
            _expect(take.min() >= 0 and take.max() < nt, f"scale {sname!r} take index out of range", path)
            ends = start + length
            _expect(start.min() >= 0 and np.all(ends <= t_cnt[take]), f"scale {sname!r} grain past its take's end", path)
        blob = r(f"{pre}/model")
        _expect(blob.dtype == np.uint8 and blob.ndim == 1, f"scale {sname!r} model blob is not bytes", path)
        blob_bytes = blob.tobytes()
        sha = _attr(g, "model_sha256", path, str)
        check_model_blob(blob_bytes, sha, sname, str(path))
        scales[sname] = Scale(
            name=sname, length=length, hop=hop, take=take, start=start,
            latents=np.ascontiguousarray(lat, dtype=np.float32),
            descriptors=np.ascontiguousarray(desc, dtype=np.float32),
            descriptor_mean=r(f"{pre}/descriptor_mean").astype(np.float64),
            descriptor_std=r(f"{pre}/descriptor_std").astype(np.float64),
            model_blob=blob_bytes, model_sha256=sha, model_config=_attr(g, "model_config", path, str),
        )
    return dict(fps=fps, skeleton=skeleton, takes=takes, trim_start=trim, animated_joints=animated,
                constant_rotations=const.astype(np.float32), rotations=rot.astype(np.float32),
                descriptor_joints=desc_joints, scales=scales, path=path, format_version=version,
                **{k: v.astype(np.float32) for k, v in cols.items()})
