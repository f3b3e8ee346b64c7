"""What a model file holds besides its tensors: the format name and version, the skeleton as
JSON, and the check of a safetensors header before anything is loaded from it."""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

from ..errors import CorpusError
from ..motion import EndSite, Skeleton

__all__ = ["MODEL_FORMAT", "MODEL_FORMAT_VERSION", "read_model_file", "read_model_metadata", "skeleton_to_dict", "skeleton_from_dict",
           "read_safetensors_metadata", "canonical_safetensors"]

#: Value of the ``format`` metadata key every model file carries.
MODEL_FORMAT = "gdance-raae"
#: Version this code writes and the only one it reads.
MODEL_FORMAT_VERSION = 1


def skeleton_to_dict(sk: Skeleton) -> dict[str, Any]:
    """The skeleton as the JSON-ready dict a model file stores (its ``skeleton`` metadata)."""
    return {
        "names": list(sk.names),
        "parents": sk.parents.tolist(),
        "offsets": sk.offsets.astype(float).tolist(),
        "channels": [list(c) for c in sk.channels],
        "end_sites": [[e.parent, list(e.offset)] for e in sk.end_sites],
    }


def skeleton_from_dict(d: dict[str, Any]) -> Skeleton:
    """The skeleton of a :func:`skeleton_to_dict` dict."""
    return Skeleton(
        names=tuple(d["names"]),
        parents=np.asarray(d["parents"], dtype=np.int64),
        offsets=np.asarray(d["offsets"], dtype=np.float32),
        channels=tuple(tuple(c) for c in d["channels"]),
        end_sites=tuple(EndSite(int(p), tuple(float(v) for v in o)) for p, o in d["end_sites"]),
    )


def read_safetensors_metadata(data: bytes, source: str = "<bytes>") -> dict[str, str]:
    """The ``__metadata__`` of a safetensors blob, checking the header's framing first."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CorpusError(f"model data must be bytes, got {type(data).__name__}", path=source)
    data = bytes(data)
    if len(data) < 8:
        raise CorpusError("not a safetensors model file (too short)", path=source)
    (n,) = struct.unpack("<Q", data[:8])
    if n == 0 or 8 + n > len(data) or data[8:9] != b"{":
        raise CorpusError("not a safetensors model file (bad header)", path=source)
    try:
        header = json.loads(data[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorpusError(f"not a safetensors model file (header is not JSON: {e})", path=source) from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict):
        raise CorpusError("safetensors file has no gdance model metadata", path=source)
    return meta


def canonical_safetensors(data: bytes) -> bytes:
    """``data`` (a safetensors blob) with its JSON header written with sorted keys.

    The safetensors writer lays out the header's keys in hash-map order, which changes from
    run to run; the tensors' bytes and offsets do not. Sorted, the same model gives the same
    bytes (and the same checksum in a corpus) every time. The header stays padded with
    spaces to a multiple of 8 bytes, as the format asks.
    """
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n].decode("utf-8"))
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + bytes(data[8 + n:])


def read_model_metadata(data: bytes, source: str = "<model bytes>") -> dict[str, str]:
    """A model file's safetensors metadata, checked to be a gdance model of this format
    version (:class:`CorpusError` naming ``source`` otherwise): what both loaders, torch's
    :meth:`corpus.model.GrainModel.from_bytes` and the numpy decoder's, read first."""
    meta = read_safetensors_metadata(data, source)
    if meta.get("format") != MODEL_FORMAT:
        raise CorpusError(f"not a gdance model (format {meta.get('format')!r})", path=source)
    if meta.get("format_version") != str(MODEL_FORMAT_VERSION):
        raise CorpusError(f"unsupported model format version {meta.get('format_version')!r}", path=source)
    return meta


def read_model_file(path) -> bytes:
    """The bytes of a model file, size-limited; :class:`CorpusError` if missing or unreadable."""
    from pathlib import Path

    from ..limits import MAX_MODEL_BYTES, read_limited

    path = Path(path)
    try:
        return read_limited(path, MAX_MODEL_BYTES, "model file", CorpusError)
    except FileNotFoundError:
        raise CorpusError("model file not found", path=str(path)) from None
    except IsADirectoryError:
        raise CorpusError("is a directory, not a model file", path=str(path)) from None
    except OSError as e:
        raise CorpusError(f"cannot read model file: {e.strerror or e}", path=str(path)) from None
