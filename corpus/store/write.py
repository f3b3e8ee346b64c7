"""Writing a corpus file: checksummed, atomic and reproducible.

* **Integrity.** Every dataset is chunked with a Fletcher-32 checksum and the file's metadata
  is checksummed (HDF5 1.10 object headers). Strings are fixed-length (stored inside the
  checksummed chunks, not in a global heap).
* **Atomic writes.** The file is written beside the target and moved into place
  (:mod:`corpus.atomic`); ``kill -9`` leaves the previous file intact.
* **Reproducible.** No timestamps (``track_times=False``), fixed write order, deterministic
  gzip: the same inputs and models give a byte-identical file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ..atomic import atomic_path
from ..catalog import DESCRIPTOR_NAMES
from ..errors import CorpusError
from .corpus import Corpus
from .fileformat import FORMAT_NAME, FORMAT_VERSION
from .records import Scale

__all__ = ["write_corpus"]

_LIBVER = ("v110", "v110")  # readable by HDF5 >= 1.10; checksummed metadata
_CHUNK_BYTES = 1 << 20
_GZIP_LEVEL = 6


def _put(g, name: str, data: np.ndarray, compress: bool = False):
    """A checksummed dataset; ``compress``: gzip + shuffle (for the frame tables)."""
    data = np.ascontiguousarray(data)
    if data.size == 0:
        return g.create_dataset(name, data=data, track_times=False)
    row = max(1, int(data.nbytes // max(data.shape[0], 1)))
    n = data.shape[0]
    # Equal chunks of at most ~1 MB: a partly filled last chunk would still take full space.
    pieces = -(-n // max(1, _CHUNK_BYTES // row))
    rows = -(-n // pieces)
    kw: dict[str, Any] = dict(chunks=(rows,) + data.shape[1:], fletcher32=True, track_times=False)
    if compress:
        kw.update(compression="gzip", compression_opts=_GZIP_LEVEL, shuffle=True)
    return g.create_dataset(name, data=data, **kw)


def _fixed_strings(values: Sequence[str]) -> np.ndarray:
    """Fixed-length UTF-8 byte strings (kept inside the checksummed chunk, unlike vlen strings)."""
    enc = [v.encode("utf-8") for v in values]
    width = max([len(e) for e in enc] + [1])
    return np.array(enc, dtype=f"S{width}")


def _set_attr(obj, name: str, value) -> None:
    if isinstance(value, str):
        obj.attrs[name] = np.bytes_(value.encode("utf-8"))
    elif isinstance(value, (list, tuple)) and value and isinstance(value[0], str):
        obj.attrs[name] = _fixed_strings(value)
    else:
        obj.attrs[name] = value


def _writer_version() -> str:
    try:
        from importlib.metadata import version

        return f"gdance {version('gdance')}"
    except Exception:
        return "gdance"


def _write_header(f, c: Corpus) -> None:
    """Everything but the scales, in a fixed order."""
    _set_attr(f, "format", FORMAT_NAME)
    f.attrs["format_version"] = np.int64(FORMAT_VERSION)
    f.attrs["fps"] = np.float64(c.fps)
    f.attrs["trim_start"] = np.int64(c.trim_start)
    f.attrs["up_axis"] = np.int64(1)
    from ..fk import figure_height

    f.attrs["figure_height"] = np.float64(figure_height(c.skeleton))
    _set_attr(f, "writer", _writer_version())
    _set_attr(f, "descriptor_names", list(DESCRIPTOR_NAMES))

    sk = c.skeleton
    g = f.create_group("skeleton", track_order=False)
    _put(g, "names", _fixed_strings(sk.names))
    _put(g, "parents", sk.parents.astype(np.int32))
    _put(g, "offsets", sk.offsets.astype(np.float32))
    _put(g, "channels", _fixed_strings([" ".join(ch) for ch in sk.channels]))
    _put(g, "end_site_parents", np.array([e.parent for e in sk.end_sites], dtype=np.int32))
    _put(g, "end_site_offsets", np.array([e.offset for e in sk.end_sites], dtype=np.float32).reshape(-1, 3))

    g = f.create_group("takes")
    _put(g, "name", _fixed_strings([t.name for t in c.takes]))
    _put(g, "source_file", _fixed_strings([t.source_file for t in c.takes]))
    _put(g, "source_sha256", _fixed_strings([t.source_sha256 for t in c.takes]))
    _put(g, "source_fps", np.array([t.source_fps for t in c.takes], dtype=np.float64))
    _put(g, "frame_offset", np.array([t.frame_offset for t in c.takes], dtype=np.int64))
    _put(g, "frame_count", np.array([t.frames for t in c.takes], dtype=np.int64))
    _put(g, "floor", np.array([t.floor for t in c.takes], dtype=np.float32))
    _put(g, "constant_rotations", c.constant_rotations.astype(np.float32), compress=True)
    # Glitch repairs (optional in the format: older files have none): per take a count, and
    # every take's (source frame, joint) rows end to end.
    reps = [np.asarray(t.repairs, dtype=np.int32).reshape(-1, 2) for t in c.takes]
    _put(g, "performer", _fixed_strings([t.performer for t in c.takes]))
    _put(g, "cleaned", np.array([bool(t.cleaned) for t in c.takes], dtype=np.uint8))
    _put(g, "repair_count", np.array([len(r) for r in reps], dtype=np.int64))
    _put(g, "repairs", np.concatenate(reps + [np.zeros((0, 2), np.int32)]), compress=True)

    g = f.create_group("frames")
    _put(g, "animated_joints", c.animated_joints.astype(np.int32))
    _put(g, "rotations", c.rotations.astype(np.float32), compress=True)
    _put(g, "root_height", c.root_height.astype(np.float32), compress=True)
    _put(g, "root_velocity", c.root_velocity.astype(np.float32), compress=True)
    _put(g, "yaw_rate", c.yaw_rate.astype(np.float32), compress=True)
    _put(g, "root_position", c.root_position.astype(np.float32), compress=True)
    _put(g, "root_heading", c.root_heading.astype(np.float32), compress=True)
    _put(f, "descriptor_joints", c.descriptor_joints.astype(np.int32))
    sg = f.create_group("scales")
    sg.attrs["order"] = _fixed_strings(list(c.scales))


def _write_scale(f, s: Scale) -> None:
    from ..descriptors import DESCRIPTOR_UNITS

    g = f["scales"].create_group(s.name)
    g.attrs["length"] = np.int64(s.length)
    g.attrs["hop"] = np.int64(s.hop)
    g.attrs["latent_dim"] = np.int64(s.latent_dim)
    _set_attr(g, "model_sha256", s.model_sha256)
    _set_attr(g, "model_config", s.model_config)
    _put(g, "take", s.take.astype(np.int32))
    _put(g, "start", s.start.astype(np.int32))
    _put(g, "latents", s.latents.astype(np.float32))
    d = _put(g, "descriptors", s.descriptors.astype(np.float32))
    _set_attr(d, "names", list(DESCRIPTOR_NAMES))
    _set_attr(d, "units", [DESCRIPTOR_UNITS[n] for n in DESCRIPTOR_NAMES])
    _put(g, "descriptor_mean", np.asarray(s.descriptor_mean, dtype=np.float64))
    _put(g, "descriptor_std", np.asarray(s.descriptor_std, dtype=np.float64))
    _put(g, "model", np.frombuffer(s.model_blob, dtype=np.uint8))


def write_corpus(corpus: Corpus, path: str | os.PathLike,
                 scales: Iterable[Scale] | None = None) -> Path:
    """Write ``corpus`` to ``path`` atomically and return the path.

    ``scales`` (default ``corpus.scales.values()``) may be a generator that computes each
    scale while the file is being written (the file grows as they arrive); the names in
    ``corpus.scales`` fix the order. Nothing replaces ``path`` unless every scale is written.
    """
    import h5py

    path = Path(path)
    if path.parent and not path.parent.exists():
        raise CorpusError("output folder does not exist", path=str(path))
    scales = corpus.scales.values() if scales is None else scales
    with atomic_path(path, suffix=".h5") as tmp:
        with h5py.File(tmp, "w", libver=_LIBVER, track_order=False) as f:
            _write_header(f, corpus)
            for s in scales:
                _write_scale(f, s)
            missing = set(corpus.scales) - set(f["scales"].keys())
            if missing:
                raise CorpusError(f"scales {sorted(missing)} were not written", path=str(path))
    return path
