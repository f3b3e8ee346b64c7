"""Two of scipy's compiled kernels, without importing the scipy packages that hold them.

A render needs a first-order IIR filter (``scipy.signal.lfilter``: the latent walks'
smoothing, the tether's spring, the personal-space push's direction) and a sparse x dense
product (``scipy.sparse.csr_matrix @ array``: the mixer's weighted sums). Importing
``scipy.signal`` takes 1.5-3 s on a 2-core machine (it imports ``scipy.stats`` and parses
hundreds of docstrings) and ``scipy.sparse`` about 0.6 s, several times what a one-minute
match-only render takes. The kernels themselves are two small extension modules that import
nothing but numpy, so they are loaded from their files directly (well under a millisecond)
and called exactly as scipy's own Python wrappers call them: same C code, same arguments,
same bits. Where the files are not found (another scipy layout) the public functions are
used instead, with the same results, only a slower start.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys
from functools import lru_cache

import numpy as np

__all__ = ["lfilter", "csr_matmul"]


@lru_cache(maxsize=None)
def _extension(package: str, name: str):
    """The extension module ``package.name`` loaded from its file without importing
    ``package``, or None where it cannot be found or loaded."""
    full = f"{package}.{name}"
    if full in sys.modules:
        return sys.modules[full]
    try:
        top = importlib.util.find_spec("scipy")  # finds the package's folder; runs nothing
        if top is None or not top.submodule_search_locations:
            return None
        folder = os.path.join(top.submodule_search_locations[0], *package.split(".")[1:])
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            path = os.path.join(folder, name + suffix)
            if os.path.isfile(path):
                # The module's name must end in ``.name``: its init function is found by it.
                spec = importlib.util.spec_from_file_location(full, path)
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
                sys.modules[full] = module  # scipy, if imported later, finds and reuses it
                return module
    except Exception:  # noqa: BLE001 -- any failure: the public path below
        return None
    return None


def lfilter(b, a, x: np.ndarray, axis: int = -1, zi: np.ndarray | None = None):
    """``scipy.signal.lfilter(b, a, x, axis, zi)`` for a recursive filter (``len(a) > 1``)
    and float64 ``x``; ``zi``, if given, of the full expected shape (no broadcasting).

    Returns ``y`` (``zi`` None) or ``(y, zf)``, bit for bit what scipy returns.
    """
    if len(a) < 2:
        raise ValueError("lfilter here is for recursive filters (len(a) >= 2)")
    sig = _extension("scipy.signal", "_sigtools")
    x = np.asarray(x, dtype=np.float64)
    if sig is None:
        from scipy.signal import lfilter as public

        return public(b, a, x, axis=axis) if zi is None else public(b, a, x, axis=axis, zi=zi)
    b = np.asarray(b, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    if zi is None:
        return sig._linear_filter(b, a, x, axis)
    zi = np.asarray(zi, dtype=np.float64)
    expected = list(x.shape)
    expected[axis] = max(len(a), len(b)) - 1
    if zi.shape != tuple(expected):
        raise ValueError(f"zi has shape {zi.shape}, expected {tuple(expected)}")
    return sig._linear_filter(b, a, x, axis, zi)


def csr_matmul(data: np.ndarray, indices: np.ndarray, indptr: np.ndarray, shape: tuple[int, int],
               dense: np.ndarray) -> np.ndarray:
    """``scipy.sparse.csr_matrix((data, indices, indptr), shape) @ dense`` for a 2-D ``dense``
    ``(shape[1], K)`` with ``K >= 2``: ``(shape[0], K)`` in the common dtype of ``data`` and
    ``dense``, bit for bit what scipy returns (each row's products summed in stored order)."""
    m, n = int(shape[0]), int(shape[1])
    dense = np.asarray(dense)
    if dense.ndim != 2 or dense.shape[0] != n or dense.shape[1] < 2:
        raise ValueError(f"dense must be ({n}, K >= 2), got {dense.shape}")
    tools = _extension("scipy.sparse", "_sparsetools")
    if tools is None:
        import scipy.sparse as sp

        return sp.csr_matrix((data, indices, indptr), shape=(m, n)) @ dense
    # The index dtype scipy picks: 32-bit where every index and the shape fit.
    big = max(m, n, int(indptr[-1]) if len(indptr) else 0) > np.iinfo(np.int32).max
    itype = np.int64 if big else np.int32
    indptr = np.ascontiguousarray(indptr, dtype=itype)
    indices = np.ascontiguousarray(indices, dtype=itype)
    if len(indptr) != m + 1:
        raise ValueError(f"indptr has {len(indptr)} entries, expected {m + 1}")
    # What scipy's constructor checks, so that the C loop never reads out of bounds.
    if indptr[0] != 0 or indptr[-1] != len(indices) or len(data) != len(indices) or (np.diff(indptr) < 0).any():
        raise ValueError("indptr must rise from 0 to the number of entries, one datum per index")
    if len(indices) and (indices.min() < 0 or indices.max() >= n):
        raise ValueError(f"column indices must lie in 0..{n - 1}")
    data = np.asarray(data)
    # Called as scipy's own ``_matmul_multivector`` calls it.
    out = np.zeros((m, dense.shape[1]), dtype=np.result_type(data.dtype, dense.dtype))
    tools.csr_matvecs(m, n, dense.shape[1], indptr, indices, data, dense.ravel(), out.ravel())
    return out
