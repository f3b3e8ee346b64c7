"""Shared helpers for the score-language tests (no tests here).

``salsa_catalog()`` is the catalog the default corpus will have, built by hand: 50 fps, scales
"8" and "64", and the twelve CMU salsa takes of tests/data/cmu_salsa with their real frame
counts (read from the BVH headers, 60 fps) resampled to 50 fps.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

from corpus.catalog import Catalog, ScaleInfo, TakeInfo

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "tests" / "data" / "cmu_salsa"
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
    for p in sorted(SALSA.glob("*_scaled.bvh")):
        name = p.stem.replace("_scaled", "")
        takes[name] = TakeInfo(name, int(_frames(p) * 50 / 60), 50.0)
    scales = {"8": ScaleInfo("8", 8, 2, 16), "64": ScaleInfo("64", 64, 16, 32)}
    return Catalog(fps=50.0, scales=scales, takes=takes, source="hand-built (tests)")


def shipped_scores() -> list[Path]:
    return sorted(SCORES.glob("*.gds"))
