"""Render one score, written inline, for several values of one parameter: one BVH per value.

    python examples/02_parameter_sweep.py [OUT_DIR] [--values 0 0.5 1 2] [--seconds 4]

The score follows the latent trajectory of a salsa take and pushes it ``offset`` away from
the recording (the paper's trajectory-offset experiment), decoding every grain with the
autoencoder. Each value gives ``OUT_DIR/offset_<value>.bvh``; the script prints how far each
render's poses are from the unpushed one (mean joint rotation difference, degrees).
OUT_DIR defaults to a new temporary folder.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

import engine

SCORE = """\
corpus default
fps 50
duration {seconds}s
seed 5

dancer pushed at (0, 0, 0) {{
  voice steps {{
    scale 8
    follow take "61_09" 5s..35s
    offset {offset}
    density 12/s
    resolve decode
  }}
}}
"""


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Mean geodesic angle between unit quaternions ``a`` and ``b`` ``(F, J, 4)``, degrees."""
    dot = np.clip(np.abs(np.sum(a.astype(np.float64) * b, axis=-1)), 0.0, 1.0)
    return float(np.degrees(2 * np.arccos(dot)).mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out_dir", nargs="?", help="output folder (default: a new temporary folder)")
    ap.add_argument("--values", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0], help="offsets to render")
    ap.add_argument("--seconds", type=float, default=4.0, help="length of each render")
    args = ap.parse_args(argv)
    out = Path(args.out_dir or tempfile.mkdtemp(prefix="gdance-example-"))
    out.mkdir(parents=True, exist_ok=True)

    reference = None
    for value in args.values:
        program = engine.score_from_text(SCORE.format(seconds=f"{args.seconds:g}", offset=f"{value:g}"))
        dancers = engine.render(program)
        path = engine.write_output(out / f"offset_{value:g}.bvh", dancers)[0]
        rot = dancers["pushed"].rotations
        reference = rot if reference is None else reference
        print(f"offset {value:<4g} -> {path}  ({len(rot)} frames, {angle_deg(rot, reference):5.1f} deg from the first)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
