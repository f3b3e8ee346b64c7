"""A render's decoder, numpy against torch: the decode-heavy duet end to end, side by side.

    python benchmarks/bench_decoders.py [--minutes 10] [--repeat 2]

Renders ``scores/duet.gds`` for ``--minutes`` in fresh processes, alternating the decoder a
render uses (:class:`corpus.model.NumpyDecoder`, no torch) with the model's own torch decoder
(``Corpus.decoder`` replaced by ``Corpus.model`` in that process: the same grains to float32
rounding), and prints the wall time and peak RSS of each run, with the load average.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TORCH = "import corpus.store.corpus as c; c.Corpus.decoder = c.Corpus.model; "
RENDER = ("import resource, sys; from engine.cli.main import main; rc = main(['render', 'scores/duet.gds', '-o', {out!r}, "
          "'--duration', '{seconds}', '--no-progress']); "
          "print('peak_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); sys.exit(rc)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the render (default 10)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per decoder (default 2)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            for name, pre in (("numpy", ""), ("torch", TORCH)):
                code = pre + RENDER.format(out=str(Path(tmp) / "out.bvh"), seconds=args.minutes * 60)
                t0 = time.perf_counter()
                p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
                wall = time.perf_counter() - t0
                if p.returncode:
                    raise SystemExit(p.stderr)
                peak = int(p.stderr.split("peak_kb")[-1].split()[0]) / 1024
                print(f"{name}  {args.minutes:g} min  {wall:6.2f} s  peak {peak:6.1f} MB", flush=True)
    print(f"(machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
