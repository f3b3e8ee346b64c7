"""Start-up that matches the score: a render imports no torch (it decodes with numpy) and, when
it never decodes, none of scipy's heavy packages; it gives the same bytes as one that has them
all imported."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCORES = ROOT / "scores"
HEAVY = ("torch", "scipy.signal", "scipy.sparse", "scipy.stats")


def _match_only(tmp_path: Path) -> Path:
    """The shipped duet with every voice resolved by lookup: it never decodes."""
    text = (SCORES / "duet.gds").read_text().replace("resolve decode", "resolve match k=8")
    assert "resolve decode" not in text and text.count("resolve match") == 4
    path = tmp_path / "duet-match.gds"
    path.write_text(text)
    return path


def _render_in_subprocess(score: Path, out: Path, seconds: float, preload: str = "") -> list[str]:
    """Render with the real command line in a fresh interpreter; the heavy modules it loaded."""
    code = (f"import sys\n{preload}"
            "from engine.cli.main import main\n"
            f"rc = main(['render', {str(score)!r}, '-o', {str(out)!r}, '--duration', '{seconds}', '--no-progress'])\n"
            "assert rc == 0, rc\n"
            f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=str(ROOT))
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()[-1].split()


def test_a_match_only_render_imports_no_torch_and_no_scipy_package_and_keeps_its_bytes(tmp_path):
    score = _match_only(tmp_path)
    light, heavy = tmp_path / "light.bvh", tmp_path / "heavy.bvh"
    assert _render_in_subprocess(score, light, 6) == []
    # The same render with torch and scipy's packages imported first (the public scipy path).
    loaded = _render_in_subprocess(score, heavy, 6, preload="import torch, scipy.signal, scipy.sparse\n")
    assert loaded == list(HEAVY)
    assert light.read_bytes() == heavy.read_bytes()
    assert light.stat().st_size > 100_000


def test_a_decoding_render_imports_no_torch_and_keeps_its_bytes(tmp_path):
    """The shipped duet decodes (its `resolve decode` voices) with the numpy decoder: no torch,
    and the same bytes as with torch imported first."""
    assert "resolve decode" in (SCORES / "duet.gds").read_text()
    light, heavy = tmp_path / "light.npz", tmp_path / "heavy.npz"
    assert "torch" not in _render_in_subprocess(SCORES / "duet.gds", light, 2)
    assert "torch" in _render_in_subprocess(SCORES / "duet.gds", heavy, 2, preload="import torch\n")
    with np.load(light) as a, np.load(heavy) as b:
        assert a.files == b.files
        rot = [a[k] for k in a.files if "rot" in k]
        assert all(np.array_equal(a[k], b[k]) for k in a.files)
    assert rot and all(np.isfinite(r).all() and r.shape[0] == 100 for r in rot)


def test_the_kernels_give_scipys_bits_and_leave_scipy_importable():
    from engine.rendering.kernels import csr_matmul, lfilter

    rng = np.random.default_rng(5)
    x, zi = rng.normal(size=(500, 3)), rng.normal(size=(1, 3))
    ours_y, ours_z = lfilter([0.25], [1.0, -0.75], x, axis=0, zi=zi)
    plain = lfilter([1.0], [1.0, -0.9], x[:, 0], axis=0)
    m, n, k, nnz = 200, 300, 12, 2000
    rows = np.sort(rng.integers(0, m, nnz))
    cols = rng.integers(0, n, nnz)
    data = rng.random(nnz).astype(np.float32)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=m))])
    dense = rng.normal(size=(n, k)).astype(np.float32)
    ours_p = csr_matmul(data, cols, indptr, (m, n), dense)

    import scipy.signal
    import scipy.sparse

    y, z = scipy.signal.lfilter([0.25], [1.0, -0.75], x, axis=0, zi=zi)
    assert np.array_equal(ours_y, y) and np.array_equal(ours_z, z)
    assert np.array_equal(plain, scipy.signal.lfilter([1.0], [1.0, -0.9], x[:, 0]))
    theirs = scipy.sparse.csr_matrix((data, cols, indptr), shape=(m, n)) @ dense
    assert ours_p.dtype == theirs.dtype == np.float32 and np.array_equal(ours_p, theirs)
