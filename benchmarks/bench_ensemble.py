"""Ensembles: a group of 16 dancers x 60 s against one dancer x 60 s (the same group, N = 1).

Each case runs ``gdance render`` as a fresh process (start-up, imports, corpus and model
loading count, as they do for a user) and reports wall time and the render's own time (the
summary line's "rendered in"), for a group that flocks around a followed take with every
member resolved by ``match`` and, separately, by ``decode``. Run from the repository root::

    python benchmarks/bench_ensemble.py [--seconds 60] [--members 16] [--json out.json]

Target (2 cores): 16 dancers x 60 s within 10x the time of 1 dancer x 60 s.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCORE = """corpus default
fps 50
duration {seconds}s
seed 16
scale {scale}

group chorus {members} {{
  place circle radius 3 facing center
  around follow take "61_03" 2s..28s loop
  cohesion 1.5
  alignment 0.6
  separation 0.5
  spread 1
  unison
  density {density}/s

  voice v {{ resolve {resolve} }}
}}
"""


def run(score: Path, out: Path) -> dict:
    cmd = [sys.executable, "-m", "engine.cli.main", "render", str(score), "-o", str(out), "--no-progress"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise SystemExit(p.stderr)
    summary = p.stdout.strip().splitlines()[-1]
    render = float(re.search(r"rendered in ([0-9.]+) s", summary).group(1))
    return {"wall_s": round(wall, 2), "render_s": render, "summary": summary}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--members", type=int, default=16)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    cases = [("match", "match k=4", "8", 20), ("decode", "decode", "64", 4)]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, resolve, scale, density in cases:
            row = {"resolve": label}
            for n in (1, args.members):
                score = Path(tmp) / f"group{n}.gds"
                score.write_text(SCORE.format(seconds=f"{args.seconds:g}", members=n, resolve=resolve, scale=scale,
                                              density=density))
                row[n] = run(score, Path(tmp) / f"out{n}.bvh")
            row["ratio_render"] = round(row[args.members]["render_s"] / row[1]["render_s"], 2)
            row["ratio_wall"] = round(row[args.members]["wall_s"] / row[1]["wall_s"], 2)
            results.append(row)
            print(f"{label}: 1 dancer {row[1]['wall_s']} s wall (render {row[1]['render_s']} s); "
                  f"{args.members} dancers {row[args.members]['wall_s']} s wall (render "
                  f"{row[args.members]['render_s']} s): {row['ratio_wall']}x wall, {row['ratio_render']}x render")
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"results": results, "load": load}, indent=2, default=str))


if __name__ == "__main__":
    main()
