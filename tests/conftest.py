"""Shared pytest fixtures and the ``blender`` marker policy.

Fixtures (generic; any test module may use them):

* ``salsa_dir``   -- ``Path`` of tests/data/cmu_salsa (the real CMU salsa takes).
* ``salsa_paths`` -- sorted list of the take files in it (12 ``.bvh`` files).
* ``salsa_take``  -- ``Motion`` of 61_01 read at its true 60 fps, session-scoped: treat it
  as read-only (call ``.copy()`` before changing it).
* ``gdance_cmd``  -- argv prefix that runs the real ``gdance`` command line in a subprocess.
* ``blender_exe`` -- path of the ``blender`` executable (tests using it must be marked
  ``@pytest.mark.blender``).

Tests marked ``@pytest.mark.blender`` are skipped with a reason when ``blender`` is not on
PATH, unless ``GDANCE_REQUIRE_BLENDER=1`` (CI), where a missing Blender fails them.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

DATA_DIR = Path(__file__).resolve().parent / "data"
SALSA_DIR = DATA_DIR / "cmu_salsa"
#: the CMU salsa headers say 120 fps; the takes are 60 fps (see tests/data/cmu_salsa/README.md)
SALSA_FPS = 60.0


def _blender_required() -> bool:
    return os.environ.get("GDANCE_REQUIRE_BLENDER", "") == "1"


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("blender") is None or shutil.which("blender"):
        return
    if _blender_required():
        pytest.fail("GDANCE_REQUIRE_BLENDER=1 but `blender` is not on PATH (apt-get install -y blender)",
                    pytrace=False)
    pytest.skip("Blender is not installed (`blender` not on PATH; apt-get install -y blender); "
                "set GDANCE_REQUIRE_BLENDER=1 to make this a failure")


@pytest.fixture(scope="session")
def salsa_dir() -> Path:
    return SALSA_DIR


@pytest.fixture(scope="session")
def salsa_paths(salsa_dir: Path) -> list[Path]:
    paths = sorted(salsa_dir.glob("*.bvh"))
    assert paths, f"no BVH files in {salsa_dir}"
    return paths


@pytest.fixture(scope="session")
def salsa_take(salsa_dir: Path):
    from corpus import read_bvh

    return read_bvh(salsa_dir / "61_01_scaled.bvh", fps=SALSA_FPS)


@pytest.fixture(scope="session")
def gdance_cmd() -> list[str]:
    # The console script of this Python's environment (pip install -e .), else the module.
    exe = Path(sys.executable).with_name("gdance")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "engine"]


@pytest.fixture(scope="session")
def blender_exe() -> str:
    exe = shutil.which("blender")
    if exe is None:  # pytest_runtest_setup already skipped or failed marked tests
        pytest.skip("Blender is not installed")
    return exe


@pytest.fixture(scope="session")
def corpus():
    """The embedded default corpus, opened once per test process."""
    from corpus.store import Corpus

    return Corpus.open("default")


@pytest.fixture(scope="session")
def height(corpus) -> float:
    """The default corpus figure's height (scene units)."""
    from corpus import fk

    return fk.figure_height(corpus.skeleton)
