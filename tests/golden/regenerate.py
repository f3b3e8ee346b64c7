"""Regenerate the golden renders: ``python tests/golden/regenerate.py``.

Renders the first GOLDEN_SECONDS of every shipped score on the embedded default corpus and
writes ``tests/golden/<score>.npz`` (engine.rendering.output's .npz layout). Review before committing:
``python tests/golden/regenerate.py --diff`` prints, per score and dancer, how far the new
render is from the committed golden (max geodesic degrees, max root offset / figure height),
and writes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
GOLDEN_DIR = Path(__file__).resolve().parent
SCORES = sorted((ROOT / "scores").glob("*.gds"))
#: Seconds of each score kept as its golden render.
GOLDEN_SECONDS = 4.0


def render_short(score: Path):
    from engine.api import load_score, render

    program = load_score(score)
    return render(program, duration=GOLDEN_SECONDS)


def differences(new: dict, old: dict, height: float) -> dict[str, tuple[float, float]]:
    """Per dancer: (max geodesic angle in degrees, max root distance / height)."""
    from corpus import quat

    out = {}
    for name in sorted(set(new) | set(old)):
        if name not in new or name not in old or new[name].rotations.shape != old[name].rotations.shape:
            out[name] = (float("inf"), float("inf"))
            continue
        ang = np.degrees(quat.angle_between(new[name].rotations.astype(np.float64),
                                            old[name].rotations.astype(np.float64))).max()
        root = np.abs(new[name].root_positions - old[name].root_positions).max() / height
        out[name] = (float(ang), float(root))
    return out


def main(argv: list[str] | None = None) -> int:
    from corpus.fk import figure_height
    from engine.rendering.output import read_dancers_npz, write_dancers_npz

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diff", action="store_true", help="compare with the committed goldens, write nothing")
    args = ap.parse_args(argv)
    for score in SCORES:
        dancers = render_short(score)
        path = GOLDEN_DIR / f"{score.stem}.npz"
        if args.diff:
            if not path.exists():
                print(f"{score.stem}: no golden yet")
                continue
            old = read_dancers_npz(path)
            h = figure_height(next(iter(dancers.values())).skeleton)
            for name, (ang, root) in differences(dancers, old, h).items():
                print(f"{score.stem}/{name}: max {ang:.6f} deg, root {root:.2e} of height")
        else:
            write_dancers_npz(path, dancers)
            print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
