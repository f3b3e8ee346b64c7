"""Music analysis: the first analysis of a recording (in a fresh process, librosa's import
included) and a second run that reads the cache.

    python benchmarks/bench_music.py [--file scores/music/no-frills-salsa.ogg] [--json out.json]

Target (2 cores): a 3-minute track analysed in <= 10 s; the second run reads the cache.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = """
import sys, time
t0 = time.perf_counter()
from engine.music.cache import analyze
a = analyze(sys.argv[1])
print(time.perf_counter() - t0, a.duration, 'librosa' in sys.modules)
"""


def run(path: str, cache: str) -> tuple[float, float, float, bool]:
    env = dict(os.environ, GDANCE_CACHE=cache)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _CHILD, path], env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    inner, duration, librosa = out.stdout.split()
    return wall, float(inner), float(duration), librosa == "True"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default=str(ROOT / "scores" / "music" / "no-frills-salsa.ogg"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        first = run(args.file, cache)
        second = run(args.file, cache)
    rows = {"file": args.file, "recording_s": first[2],
            "first_wall_s": round(first[0], 2), "first_analysis_s": round(first[1], 2),
            "cached_wall_s": round(second[0], 2), "cached_analysis_s": round(second[1], 3),
            "cached_imports_librosa": second[3]}
    print(f"{Path(args.file).name} ({first[2]:.0f} s of music): first analysis {first[1]:.2f} s "
          f"({first[0]:.2f} s with the process), cached {second[1] * 1000:.0f} ms "
          f"({second[0]:.2f} s with the process; librosa imported: {second[3]})")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
