"""Mixer and output speed on a 10-minute timeline of real grains.

    python benchmarks/bench_mix.py [--minutes 10] [--repeat 3] [--json]

Timeline: 50 fps, the CMU salsa skeleton (43 joints), real grains cut from four takes.
Scenarios, as the render issue sizes them:

* ``short``: 8-frame grains at 25 grains/s (Hann) -- about 4 grains on every frame;
* ``long``: 64-frame grains at 4 grains/s (Hann) -- about 5 grains on every frame;
* ``both``: the two voices on one dancer (about 9 grains on every frame);
* ``duet``: two dancers, each with both voices (what a 10-minute duet render mixes);
* ``sparse``: 8-frame grains at 4 grains/s -- gaps between the grains, which the mixer fills
  with the held mix and inertializes (docs/mixing.md);
* ``thin``: 8-frame grains at 10 grains/s -- thin overlaps, every entry inertialized;
* ``sparse long``: 64-frame grains at 1 grain/s -- thin overlaps of the long grains.

For each: the median wall time and CPU time (``time.process_time``; the machine is shared, so
CPU time is the steadier number) of :func:`engine.rendering.mix.mix`, throughput in frames x joints
per second, and the time of :meth:`Mix.to_motion` (root integration). Then the output of the
duet: combining the dancers, :func:`corpus.bvh.format_bvh` split into its channel
conversion and its text formatting, the atomic file write, and the ``.npz`` write. Last, the
random walk with a reflecting limit: steps per second and the share of steps that reflect.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from corpus import read_bvh
from corpus.bvh import format_bvh, motion_channels
from corpus.grains import cut_grains, motion_features, prepare_take
from engine.rendering.mix import BasePose, GrainBatch, mix
from engine.rendering.navigate import random_walk
from engine.rendering.output import combine_dancers, write_dancers_bvh, write_dancers_npz
from engine.score.windows import window

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "cmu_salsa"
FPS = 50.0
TAKES = ("61_01", "61_03", "61_05", "61_09")


def _timed(fn, repeat: int) -> tuple[float, float, object]:
    """Median wall and CPU seconds of ``fn()`` over ``repeat`` runs (after one warm-up)."""
    out = fn()
    walls, cpus = [], []
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus), out


def _grain_tables():
    feats = [motion_features(prepare_take(read_bvh(DATA / f"{t}_scaled.bvh", fps=60), FPS)) for t in TAKES]
    tables = {}
    for length, hop in ((8, 4), (64, 16)):
        gs = [cut_grains(f, length, hop) for f in feats]
        tables[length] = gs
    return feats, tables


def _voice(rng, tables, length, rate, frames):
    """Events of one voice: ``rate`` grains/s at jittered regular times, random real grains."""
    n = int(rate * frames / FPS)
    starts = np.round(np.arange(n) * FPS / rate + rng.uniform(-2, 2, n)).astype(np.int64) - length // 2
    gs = tables[length]
    take = rng.integers(len(gs), size=n)
    rot = np.empty((n, length) + gs[0].rotations.shape[2:], np.float32)
    h = np.empty((n, length), np.float32)
    v = np.empty((n, length, 3), np.float32)
    y = np.empty((n, length), np.float32)
    for t, g in enumerate(gs):  # gather per source take (a corpus lookup returns grain rows)
        sel = np.flatnonzero(take == t)
        idx = rng.integers(len(g), size=sel.size)
        rot[sel], h[sel], v[sel], y[sel] = g.rotations[idx], g.root_height[idx], g.root_velocity[idx], g.yaw_rate[idx]
    return GrainBatch(starts, rot, h, v, y, window("hann", length), 1.0)


def bench_mix(minutes: float, repeat: int) -> dict:
    frames = int(minutes * 60 * FPS)
    feats, tables = _grain_tables()
    rng = np.random.default_rng(0)
    base = BasePose.from_features(feats[0], 0)
    short = [_voice(rng, tables, 8, 25.0, frames)]
    long = [_voice(rng, tables, 64, 4.0, frames)]
    other = [_voice(rng, tables, 8, 25.0, frames), _voice(rng, tables, 64, 4.0, frames)]
    sparse = [_voice(rng, tables, 8, 4.0, frames)]
    thin = [_voice(rng, tables, 8, 10.0, frames)]
    sparse_long = [_voice(rng, tables, 64, 1.0, frames)]
    joints = base.num_joints
    results = {"frames": frames, "joints": joints}
    skeleton = read_bvh(DATA / "61_01_scaled.bvh", fps=60).skeleton
    for name, dancers in (("short", [short]), ("long", [long]), ("both", [short + long]),
                          ("duet", [short + long, other]), ("sparse", [sparse]), ("thin", [thin]),
                          ("sparse long", [sparse_long])):
        def run():
            return [mix(frames, base, b, FPS) for b in dancers]
        wall, cpu, mixes = _timed(run, repeat)
        contributions = sum(len(b) * b.length for bs in dancers for b in bs)
        results[name] = {
            "events": sum(len(b) for bs in dancers for b in bs),
            "grain_frames": contributions,
            "mix_wall_s": wall,
            "mix_cpu_s": cpu,
            "frames_x_joints_per_s": len(dancers) * frames * joints / wall,
            "mean_grains_per_frame": contributions / len(dancers) / frames,
        }
        if name == "duet":
            w, c, motions = _timed(lambda: [m.to_motion(skeleton, x=1.5 * k) for k, m in enumerate(mixes)], repeat)
            results["to_motion_duet"] = {"wall_s": w, "cpu_s": c}
            results["_duet_motions"] = motions
    return results


def bench_output(motions, repeat: int) -> dict:
    dancers = {"lead": motions[0], "follow": motions[1]}
    out = {}
    w, c, combined = _timed(lambda: combine_dancers(dancers), repeat)
    out["combine"] = {"wall_s": w, "cpu_s": c}
    w, c, values = _timed(lambda: motion_channels(combined), repeat)
    out["channels (euler conversion)"] = {"wall_s": w, "cpu_s": c}
    w, c, text = _timed(lambda: format_bvh(combined), repeat)
    out["format_bvh total"] = {"wall_s": w, "cpu_s": c, "megabytes": len(text) / 1e6}
    with tempfile.TemporaryDirectory() as tmp:
        w, c, _ = _timed(lambda: write_dancers_bvh(os.path.join(tmp, "duet.bvh"), dancers), repeat)
        out["write_dancers_bvh (combine + format + atomic write)"] = {"wall_s": w, "cpu_s": c}
        w, c, _ = _timed(lambda: write_dancers_npz(os.path.join(tmp, "duet.npz"), dancers), repeat)
        out["write_dancers_npz"] = {"wall_s": w, "cpu_s": c,
                                    "megabytes": os.path.getsize(os.path.join(tmp, "duet.npz")) / 1e6}
    return out


def bench_walk(repeat: int) -> dict:
    out = {}
    for mode in ("position", "velocity", "acceleration"):
        steps, d, step, limit = 6000, 16, 0.3, 2.0
        w, c, path = _timed(lambda: random_walk(np.zeros(d), steps, step, np.random.default_rng(1), limit, mode),
                            repeat)
        free = random_walk(np.zeros(d), steps, step, np.random.default_rng(1), None, mode)
        moves_free = np.diff(free, axis=0)
        moves = np.diff(path, axis=0)
        # A step reflected (or clamped) wherever the limited walk's move differs from the drawn one
        # (only comparable step by step in position mode, where moves do not carry over).
        reflected = float(np.mean(np.any(np.abs(moves - moves_free) > 1e-12, axis=1))) if mode == "position" else None
        wf, cf, _ = _timed(lambda: random_walk(np.zeros(d), steps, step, np.random.default_rng(1), None, mode), repeat)
        out[mode] = {"steps": steps, "limited_wall_s": w, "limited_steps_per_s": steps / w,
                     "free_wall_s": wf, "reflected_share": reflected,
                     "at_limit_share": float(np.mean(np.linalg.norm(path, axis=1) > 0.9 * limit))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = bench_mix(args.minutes, args.repeat)
    motions = res.pop("_duet_motions")
    res["output_duet"] = bench_output(motions, max(1, args.repeat - 1))
    res["random_walk"] = bench_walk(args.repeat)
    res["load_average"] = os.getloadavg()
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"timeline: {res['frames']} frames x {res['joints']} joints at {FPS:g} fps "
          f"(load average {res['load_average'][0]:.1f})")
    for name in ("short", "long", "both", "duet", "sparse", "thin", "sparse long"):
        r = res[name]
        print(f"  mix {name:11s} {r['events']:6d} events, {r['mean_grains_per_frame']:.1f} grains per frame: "
              f"wall {r['mix_wall_s']:.3f} s, cpu {r['mix_cpu_s']:.3f} s, "
              f"{r['frames_x_joints_per_s'] / 1e6:.1f} M frames x joints / s")
    t = res["to_motion_duet"]
    print(f"  to_motion (root integration, 2 dancers): wall {t['wall_s']:.3f} s, cpu {t['cpu_s']:.3f} s")
    print("output of the duet:")
    for k, v in res["output_duet"].items():
        size = f", {v['megabytes']:.0f} MB" if "megabytes" in v else ""
        print(f"  {k:52s} wall {v['wall_s']:.3f} s, cpu {v['cpu_s']:.3f} s{size}")
    print("random walk (16-D, step 0.3, limit 2.0):")
    for mode, v in res["random_walk"].items():
        refl = f", {100 * v['reflected_share']:.0f} % of steps reflect" if v["reflected_share"] is not None else ""
        print(f"  {mode:12s} {v['limited_steps_per_s']:8.0f} steps/s with the limit "
              f"(free walk: {v['free_wall_s'] * 1e3:.1f} ms for {v['steps']}){refl}, "
              f"{100 * v['at_limit_share']:.0f} % of the time beyond 0.9 x limit")


if __name__ == "__main__":
    main()
