"""How long `gdance preview` takes for a 60 s duet MP4 (target: <= 60 s on 2 cores).

The duet is a two-dancer BVH built from four real CMU salsa takes (two back to back per
dancer, the second continuing from where the first ended), resampled to 50 fps: 3000 frames,
2 dancers x 43 joints. Reading the file is timed apart from rendering. The CPU seconds of this process (drawing)
and of ffmpeg (encoding, in parallel on the other core) show what the wall time would be on
an idle machine: about the larger of the two.

    python benchmarks/bench_preview.py [--seconds 60] [--width 960 --height 540] [--repeat 1]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from corpus import read_bvh, write_bvh
from corpus.resample import resample

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "cmu_salsa"


def _duet_motion():
    """``tests/test_preview.duet_motion`` (one builder for tests and benchmark)."""
    spec = importlib.util.spec_from_file_location("_test_preview", ROOT / "tests" / "test_preview.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.duet_motion


def back_to_back(a, b):
    """Take ``b`` after take ``a``, its root moved to continue from ``a``'s last floor position."""
    shift = a.root_positions[-1] - b.root_positions[0]
    shift[1] = 0.0
    return a.copy(rotations=np.concatenate([a.rotations, b.rotations]),
                  root_positions=np.concatenate([a.root_positions, b.root_positions + shift]))


def build_duet(path: Path, seconds: float, fps: float = 50.0) -> None:
    takes = {k: read_bvh(DATA / f"61_{k}_scaled.bvh", fps=60) for k in ("01", "02", "05", "07")}
    lead = resample(back_to_back(takes["01"], takes["02"]), fps)
    follow = resample(back_to_back(takes["05"], takes["07"]), fps)
    n = int(round(seconds * fps))
    if min(lead.num_frames, follow.num_frames) < n:
        raise SystemExit(f"the takes give only {min(lead.num_frames, follow.num_frames) / fps:.1f} s")
    duet = _duet_motion()([lead.slice(0, n), follow.slice(0, n)], ["lead", "follow"], [(0, 0, 0), (1.2, 0, 0)])
    write_bvh(duet, path)


def cpu(a, b) -> float:
    """CPU seconds (user + system) between two ``getrusage`` results."""
    return (b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--keep", default=None, help="also copy the MP4 here")
    args = ap.parse_args()

    from engine.views.preview import preview

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "duet.bvh"
        build_duet(src, args.seconds)
        for _ in range(args.repeat):
            ru0, rc0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            m = read_bvh(src)
            t1 = time.perf_counter()
            out = Path(tmp) / "duet.mp4"
            r = preview(m, out, width=args.width, height=args.height, progress=False)
            t2 = time.perf_counter()
            ru1, rc1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
            load = os.getloadavg()[0]
            print(f"{r.frames} frames, {len(m.skeleton.names)} joints, {r.width}x{r.height} at {r.fps:g} fps: "
                  f"read {t1 - t0:.2f} s, render {t2 - t1:.2f} s ({(t2 - t1) / r.frames * 1000:.1f} ms/frame), "
                  f"{out.stat().st_size / 1e6:.1f} MB; "
                  f"CPU: python {cpu(ru0, ru1):.1f} s, ffmpeg {cpu(rc0, rc1):.1f} s; "
                  f"load average {load:.2f} on {os.cpu_count()} cores")
            if args.keep:
                Path(args.keep).write_bytes(out.read_bytes())


if __name__ == "__main__":
    main()
