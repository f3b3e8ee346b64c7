"""Peak memory of a render against its length: the decode-heavy duet, 10 and 60 minutes.

Each render runs ``gdance render`` to a ``.bvh`` file in a fresh process; its peak memory is
the child's maximum resident set size (``os.wait4``'s ``ru_maxrss``). A render streams its
frames to the file block by block, so the peak should not grow with the duration: the
benchmark prints the ratio of the longest render's peak to the shortest's (the target is at
most 1.5). Run from the repository root::

    python benchmarks/bench_memory.py [--minutes 10 60] [--score scores/duet.gds] [--json out.json]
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


def peak_of_render(score: Path, minutes: float, out: Path) -> dict:
    """Wall time and peak RSS (MB) of one ``gdance render`` child process."""
    cmd = [sys.executable, "-m", "engine.cli.main", "render", str(score), "-o", str(out), "--duration",
           str(minutes * 60), "--no-progress"]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=fo, stderr=fe)
        _, status, usage = os.wait4(p.pid, 0)  # this child's own rusage (ru_maxrss in KiB)
        p.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        fo.seek(0)
        fe.seek(0)
        stdout, stderr = fo.read(), fe.read()
    if p.returncode:
        raise SystemExit(stderr)
    return {"minutes": minutes, "wall_s": round(wall, 1), "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
            "output_mb": round(out.stat().st_size / 1e6, 1), "summary": stdout.strip().splitlines()[-1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0], help="render lengths")
    ap.add_argument("--score", default=str(ROOT / "scores" / "duet.gds"))
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(dir=ROOT) as tmp:
        for minutes in args.minutes:
            r = peak_of_render(Path(args.score), minutes, Path(tmp) / "out.bvh")
            rows.append(r)
            print(f"{minutes:6.1f} min  peak {r['peak_rss_mb']:7.1f} MB  {r['wall_s']:7.1f} s  "
                  f"file {r['output_mb']:8.1f} MB   {r['summary']}", flush=True)
    ratio = rows[-1]["peak_rss_mb"] / rows[0]["peak_rss_mb"]
    print(f"peak ratio {args.minutes[-1]:g} min / {args.minutes[0]:g} min: {ratio:.2f} (target <= 1.5)")
    print(f"(machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f})")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "ratio": ratio}, indent=2))


if __name__ == "__main__":
    main()
