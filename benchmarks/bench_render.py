"""Render speed: the duet as shipped (decode-heavy), a match-only variant, and a long duet.

Each case runs ``gdance render`` as a fresh process (so start-up, imports, corpus and model
loading count, as they do for a user) and reports wall time, real-time factor and peak memory
(max RSS of the child). Run from the repository root::

    python benchmarks/bench_render.py [--minutes 10] [--json out.json]

Targets (2 cores): >= 500x real time match-only, >= 100x decode-heavy (10 minutes of
duet in <= 6 s end to end including start-up).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def match_only(text: str) -> str:
    """The duet with every voice resolved by lookup (no decoding at all)."""
    text = re.sub(r"resolve decode", "resolve match k=8", text)
    return text


def run(score: Path, minutes: float, out: Path) -> dict:
    cmd = [sys.executable, "-m", "engine.cli.main", "render", str(score), "-o", str(out), "--duration", str(minutes * 60),
           "--no-progress"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise SystemExit(p.stderr)
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    summary = p.stdout.strip().splitlines()[-1]
    return {"minutes": minutes, "wall_s": round(wall, 2), "realtime_x": round(minutes * 60 / wall, 1),
            "peak_rss_mb": round(max(rss, before) / 1024, 1), "summary": summary}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the long renders")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    duet = ROOT / "scores" / "duet.gds"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mo = tmp / "duet-match.gds"
        mo.write_text(match_only(duet.read_text()))
        cases = [("duet (decode-heavy)", duet, 1.0), ("duet (decode-heavy)", duet, args.minutes),
                 ("duet match-only", mo, 1.0), ("duet match-only", mo, args.minutes)]
        rows = []
        for name, score, minutes in cases:
            r = run(score, minutes, tmp / "out.bvh")
            r["case"] = name
            rows.append(r)
            print(f"{name:22s} {minutes:5.1f} min  {r['wall_s']:7.2f} s  {r['realtime_x']:7.1f}x  "
                  f"{r['peak_rss_mb']:7.1f} MB   {r['summary']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    print(f"(machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
