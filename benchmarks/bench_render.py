"""Render speed: the duet as shipped (decode-heavy), a match-only variant, and a long duet,
against the paper's own rendering method measured in the same run.

Each case runs ``gdance render`` as a fresh process (so start-up, imports, corpus and model
loading count, as they do for a user) and reports wall time, real-time factor and peak memory
(max RSS of the child). Run from the repository root::

    python benchmarks/bench_render.py [--minutes 10] [--paper-seconds 20] [--json out.json]

The paper method (:func:`paper_method`): what the published Granular Dance code does, re-created
for timing -- every grain decoded on its own (batch of one) by a decoder of the paper's shapes
(two dense layers of 512, a two-layer LSTM of 512, latent 64: model128), then blended into the
dancer's timeline frame by frame and joint by joint with a Hann-windowed scalar SLERP in Python.
It renders ``--paper-seconds`` of one dancer with the long duet's own grains per second (of
64 frames, the duet's scale) and decodes as many of them as the duet does; its real-time factor
is per dancer. gdance's per-dancer factor is the duet's (two dancers) times two.

Targets (2 cores): the decode-heavy 10-minute duet end to end >= 80x the paper method's
per-dancer real-time factor; match-only 10 minutes >= 300x real time end to end.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def match_only(text: str) -> str:
    """The duet with every voice resolved by lookup (no decoding at all)."""
    text = re.sub(r"resolve decode", "resolve match k=8", text)
    return text


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """One quaternion SLERP on 4-vectors, as the published code calls it per joint."""
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        r = q0 + t * (q1 - q0)
        return r / np.linalg.norm(r)
    th = math.acos(d)
    return (math.sin((1.0 - t) * th) * q0 + math.sin(t * th) * q1) / math.sin(th)


def paper_method(seconds: float, grains_per_s: float, decode_share: float, joints: int, fps: float = 50.0,
                 length: int = 64, seed: int = 0) -> dict:
    """Time the paper's rendering method on ``seconds`` of one dancer (module docstring)."""
    import torch
    from torch import nn

    torch.manual_seed(seed)
    torch.set_num_threads(1)  # faster than two threads wherever another process holds a core
    latent, width, c = 64, 512, joints * 4

    class PaperDecoder(nn.Module):  # the paper's decoder: dense x2 -> LSTM x2 -> pose per frame
        def __init__(self):
            super().__init__()
            self.fc = nn.Sequential(nn.Linear(latent, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh())
            self.lstm = nn.LSTM(width, width, 2, batch_first=True)
            self.out = nn.Linear(width, c)

        def forward(self, z):
            h = self.fc(z).unsqueeze(1).expand(z.shape[0], length, width)
            return self.out(self.lstm(h)[0])

    dec = PaperDecoder().eval()
    rng = np.random.default_rng(seed)
    frames = int(round(seconds * fps))
    n = max(1, int(round(seconds * grains_per_s)))
    onsets = np.linspace(0, frames - length, n).astype(int)
    decode = rng.random(n) < decode_share
    stored = rng.normal(size=(length, joints, 4))
    stored /= np.linalg.norm(stored, axis=-1, keepdims=True)
    window = np.hanning(length)
    result = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (frames, joints, 1))  # the base pose
    t0 = time.perf_counter()
    for k in range(n):
        if decode[k]:
            with torch.no_grad():
                g = dec(torch.from_numpy(rng.normal(size=(1, latent)).astype(np.float32)))[0].numpy()
            g = g.reshape(length, joints, 4).astype(np.float64)
            g /= np.linalg.norm(g, axis=-1, keepdims=True)
        else:
            g = stored  # a lookup: a recorded grain
        o = onsets[k]
        for f in range(length):
            w = float(window[f])
            for j in range(joints):
                result[o + f, j] = _slerp(result[o + f, j], g[f, j], w)
    wall = time.perf_counter() - t0
    return {"case": "paper method (one dancer)", "seconds": seconds, "grains": n, "decoded": int(decode.sum()),
            "wall_s": round(wall, 2), "realtime_x_per_dancer": round(seconds / wall, 2)}


def _events(summary: str) -> tuple[int, int]:
    """(events, decodes) from a render's summary line."""
    m = re.search(r"(\d+) events \((\d+) lookups, (\d+) decodes\)", summary)
    if m is None:
        raise SystemExit(f"cannot read the event counts from: {summary}")
    return int(m.group(1)), int(m.group(3))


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
    ap.add_argument("--paper-seconds", type=float, default=20.0, help="seconds of one dancer the paper method renders")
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
    long_decode = next(r for r in rows if r["case"] == "duet (decode-heavy)" and r["minutes"] == args.minutes)
    long_match = next(r for r in rows if r["case"] == "duet match-only" and r["minutes"] == args.minutes)
    events, decodes = _events(long_decode["summary"])
    dancer_seconds = 2 * args.minutes * 60
    paper = paper_method(args.paper_seconds, events / dancer_seconds, decodes / events,
                         joints=_joints(), fps=50.0)
    rows.append(paper)
    print(f"{paper['case']:22s} {paper['seconds']:5.0f} s    {paper['wall_s']:7.2f} s  {paper['realtime_x_per_dancer']:7.2f}x  "
          f"per dancer ({paper['grains']} grains, {paper['decoded']} decoded one at a time, per-joint SLERP in Python)")
    ours = 2 * long_decode["realtime_x"]
    ratio = ours / paper["realtime_x_per_dancer"]
    print(f"decode-heavy duet, {args.minutes:g} min end to end: {ours:.1f}x real time per dancer = {ratio:.1f}x the paper "
          f"method (target >= 80x): {'ok' if ratio >= 80 else 'BELOW TARGET'}")
    print(f"match-only duet, {args.minutes:g} min end to end: {long_match['realtime_x']:.1f}x real time (target >= 300x): "
          f"{'ok' if long_match['realtime_x'] >= 300 else 'BELOW TARGET'}")
    rows.append({"case": "summary", "per_dancer_vs_paper": round(ratio, 1), "match_only_realtime_x": long_match["realtime_x"]})
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    print(f"(machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f})")


def _joints() -> int:
    """Joints of the default corpus's skeleton (the duet's)."""
    sys.path.insert(0, str(ROOT))
    import corpus

    return corpus.open("default").skeleton.num_joints


if __name__ == "__main__":
    main()
