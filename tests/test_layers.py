"""The import layers of docs/architecture.md, as import-linter contracts (pyproject.toml).

``lint-imports`` must pass on the tree, and must fail when a lower layer imports a higher one:
the second test adds such an import to a copy of the packages and checks the contract breaks.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    exe = shutil.which("lint-imports")
    if exe is None:
        pytest.fail("lint-imports is missing: pip install -e '.[test]' installs import-linter")
    # The copy's packages come first on the path, and the cache is off: grimp reads the copy.
    env = dict(os.environ, PYTHONPATH=str(cwd))
    return subprocess.run([exe, "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_the_layers_hold():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "BROKEN" not in r.stdout
    assert r.stdout.count("KEPT") == 3


def _copy(tmp_path: Path) -> Path:
    for name in ("corpus", "engine"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("data", "__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


@pytest.mark.parametrize("module, back_import, contract", [
    ("engine/score/ast.py", "import engine.rendering.mix", "engine layers"),
    ("engine/rendering/mix.py", "from engine.live import clock", "engine layers"),
    ("engine/live/clock.py", "import engine.views.figures", "engine layers"),
    ("corpus/quat.py", "import engine.score", "corpus never imports engine"),
    ("engine/rendering/scheduler.py", "import engine.rendering.stream", "no import cycles"),
])
def test_a_back_import_breaks_a_contract(tmp_path, module, back_import, contract):
    tree = _copy(tmp_path)
    path = tree / module
    path.write_text(path.read_text() + f"\n{back_import}  # deliberately against the layers\n")
    r = _lint(tree)
    assert r.returncode != 0, r.stdout
    broken = [line for line in r.stdout.splitlines() if line.endswith("BROKEN")]
    assert any(line.startswith(contract) for line in broken), r.stdout
