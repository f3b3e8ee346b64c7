"""The corpus format's name and version, and the check every embedded model blob passes.

Layout, units and the format-version policy are in ``docs/corpus-format.md``. A corpus holds
data, never code: a model is its safetensors blob stored as bytes, and anything else (a
pickle, a ``torch.save`` zip) is refused before it could be loaded.
"""

from __future__ import annotations

import hashlib
import json
import struct

from ..errors import CorpusError

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "check_model_blob"]

#: Value of the ``format`` attribute of every corpus file.
FORMAT_NAME = "gdance-corpus"
#: Version this code writes and the newest it reads (see docs/corpus-format.md).
FORMAT_VERSION = 1


def check_model_blob(blob: bytes, sha256: str, scale: str, source: str | None) -> None:
    """Refuse anything but an intact safetensors blob (never unpickle, never run code)."""
    where = f"model of scale {scale!r}"
    if blob[:2] == b"PK" or (len(blob) >= 2 and blob[0] == 0x80 and blob[1] <= 5):
        kind = "a zip archive (torch.save)" if blob[:2] == b"PK" else "a pickle stream"
        raise CorpusError(f"{where} is {kind}, not safetensors; refusing to load it (a corpus holds data, "
                          "never code)", path=source)
    if len(blob) < 10:
        raise CorpusError(f"{where} is not a safetensors blob (too short)", path=source)
    (n,) = struct.unpack("<Q", blob[:8])
    if n == 0 or 8 + n > len(blob) or blob[8:9] != b"{":
        raise CorpusError(f"{where} is not a safetensors blob (bad header); refusing to load it", path=source)
    try:
        json.loads(blob[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CorpusError(f"{where} is not a safetensors blob (header is not JSON)", path=source) from None
    if hashlib.sha256(blob).hexdigest() != sha256:
        raise CorpusError(f"{where} does not match its sha256 (damaged or altered file)", path=source)
