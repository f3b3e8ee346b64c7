"""Shared helpers for the score-language tests.

``salsa_catalog()`` is the catalog the default corpus will have, built by hand: 50 fps, scales
"8" and "64", and the 24 CMU salsa takes of tests/data/cmu_salsa (performer follow) and
tests/data/cmu_salsa_lead (performer lead) with their real frame counts (read from the BVH
headers, 60 fps) resampled to 50 fps.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

from corpus.catalog import Catalog, ScaleInfo, TakeInfo

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "tests" / "data" / "cmu_salsa"
SALSA_LEAD = ROOT / "tests" / "data" / "cmu_salsa_lead"
SCORES = ROOT / "scores"
DOC = ROOT / "docs" / "score-language.md"


def _frames(path: Path) -> int:
    with open(path, "rb") as f:
        for line in f:
            m = re.match(rb"\s*Frames:\s*(\d+)", line)
            if m:
                return int(m.group(1))
    raise ValueError(f"no Frames: line in {path}")


@functools.lru_cache(maxsize=1)
def salsa_catalog() -> Catalog:
    takes = {}
    for folder, performer in ((SALSA, "follow"), (SALSA_LEAD, "lead")):  # as their takes.csv say
        for p in sorted(folder.glob("*_scaled.bvh")):
            name = p.stem.replace("_scaled", "")
            takes[name] = TakeInfo(name, int(_frames(p) * 50 / 60), 50.0, performer)
    scales = {"8": ScaleInfo("8", 8, 2, 16), "64": ScaleInfo("64", 64, 16, 32)}
    return Catalog(fps=50.0, scales=scales, takes=takes, source="hand-built (tests)")


def shipped_scores() -> list[Path]:
    return sorted(SCORES.glob("*.gds"))


# `gdance` in a subprocess, with corpus.store replaced by one that returns salsa_catalog():
# the commands run exactly as installed, against the catalog the default corpus will have.
_RUNNER = r'''
import os, sys, types
sys.path.insert(0, {tests!r})
from score_support import salsa_catalog
import corpus
store = types.ModuleType("corpus.store")
store.DEFAULT_CORPUS = {default!r}
store.read_catalog = lambda path: salsa_catalog()
sys.modules["corpus.store"] = store
corpus.store = store
from engine.cli.main import main
try:
    rc = main(sys.argv[1:])
finally:
    heavy = sorted(m for m in ("torch", "faiss") if m in sys.modules)
    with open(os.environ["GDANCE_TEST_MODULES"], "w") as f:
        f.write(",".join(heavy))
sys.exit(rc)
'''


def run_gdance(args: list[str], tmp_path: Path, cwd: Path | None = None):
    """Run ``gdance ARGS`` in a subprocess against the hand-built catalog.

    Returns (completed process, list of heavy modules (torch, faiss) the command imported).
    """
    import os
    import subprocess
    import sys

    default = tmp_path / "default.h5"
    default.write_bytes(b"")  # exists, so `corpus default` is found; its catalog comes from the stub
    runner = tmp_path / "run_gdance.py"
    runner.write_text(_RUNNER.format(tests=str(ROOT / "tests"), default=str(default)))
    modules = tmp_path / "modules.txt"
    env = dict(os.environ, GDANCE_TEST_MODULES=str(modules))
    r = subprocess.run([sys.executable, str(runner)] + args, capture_output=True, text=True, timeout=120,
                       cwd=str(cwd or ROOT), env=env)
    heavy = [m for m in modules.read_text().split(",") if m] if modules.exists() else None
    return r, heavy
