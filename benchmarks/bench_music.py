"""Music analysis: the first analysis of a recording (in a fresh process with a cold cache,
imports included) and a second run that reads the cache.

    python benchmarks/bench_music.py [--file scores/music/no-frills-salsa.ogg] [--repeat 3] [--json out.json]

Target (2 cores): a 3-minute track analysed in <= 10 s; the second run reads the cache. Prints,
per run, the wall time inside the process (imports, reading, analysing, caching), the wall time
with the process's start, and the CPU time it used (user + system, all threads), which a busy
machine inflates less than wall time; the best of ``--repeat`` cold/cached pairs, and the load
average while it ran.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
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
print(time.perf_counter() - t0, a.duration, any(m in sys.modules for m in ('librosa', 'numba', 'scipy')))
"""


def run(path: str, cache: str) -> dict:
    """One child process analysing ``path`` with ``cache`` as its cache folder."""
    env = dict(os.environ, GDANCE_CACHE=cache)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _CHILD, path], env=env, capture_output=True, text=True, check=True,
                         cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    inner, duration, heavy = out.stdout.split()
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "analysis_s": float(inner), "cpu_s": cpu, "duration": float(duration),
            "imports_librosa_numba_or_scipy": heavy == "True"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default=str(ROOT / "scores" / "music" / "no-frills-salsa.ogg"))
    ap.add_argument("--repeat", type=int, default=1, help="cold/cached pairs; the best is reported")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    load_before = os.getloadavg()
    firsts, seconds = [], []
    for _ in range(max(1, args.repeat)):
        with tempfile.TemporaryDirectory() as cache:
            firsts.append(run(args.file, cache))
            seconds.append(run(args.file, cache))
    load_after = os.getloadavg()
    first = min(firsts, key=lambda r: r["analysis_s"])
    second = min(seconds, key=lambda r: r["analysis_s"])
    rows = {"file": args.file, "recording_s": first["duration"], "repeat": len(firsts),
            "first_analysis_s": round(first["analysis_s"], 2), "first_wall_s": round(first["wall_s"], 2),
            "first_cpu_s": round(first["cpu_s"], 2),
            "first_analysis_all_s": [round(r["analysis_s"], 2) for r in firsts],
            "cached_analysis_s": round(second["analysis_s"], 3), "cached_wall_s": round(second["wall_s"], 2),
            "cached_cpu_s": round(second["cpu_s"], 2),
            "first_imports_librosa_numba_or_scipy": first["imports_librosa_numba_or_scipy"],
            "cached_imports_librosa_numba_or_scipy": second["imports_librosa_numba_or_scipy"],
            "load_average_1min": [round(load_before[0], 2), round(load_after[0], 2)]}
    print(f"{Path(args.file).name} ({first['duration']:.0f} s of music), best of {len(firsts)}: "
          f"first analysis {first['analysis_s']:.2f} s ({first['wall_s']:.2f} s with the process, "
          f"{first['cpu_s']:.2f} s CPU), cached {second['analysis_s'] * 1000:.0f} ms "
          f"({second['wall_s']:.2f} s with the process, {second['cpu_s']:.2f} s CPU); "
          f"librosa/numba/scipy imported: {first['imports_librosa_numba_or_scipy']}/"
          f"{second['imports_librosa_numba_or_scipy']}; load average {load_before[0]:.2f} -> {load_after[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
