"""Speed of the motion core: BVH parsing, SLERP, BVH writing (not part of the test run).

Usage::

    python benchmarks/bench_motion.py [--repeat N] [--json results.json]

Measures, in one run on the same machine:

* BVH parse: ``corpus.read_bvh`` against ``bvhio.readAsBvh`` (its fastest reader; it also
  builds per-frame quaternions) and ``bvhio.readAsHierarchy``, on the same CMU salsa take,
  in frames per second. Target: ours >= 10x ``readAsBvh``.
* SLERP: ``corpus.quat.slerp`` on 30,000 frames x 29 joints of real rotations in float32
  (consecutive-frame pairs, as resampling uses it, and shuffled pairs), against scipy's
  ``Rotation`` path (``r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * t)``,
  vectorized over all pairs) and ``scipy.spatial.transform.Slerp`` (one per joint), in
  quaternion slerps per second. Target: ours >= 20 M/s.
* ``write_bvh`` and ``forward_kinematics`` of the take, in frames per second.

Timings are the median of ``--repeat`` runs (default 7) after one warm-up; numpy runs these
single-threaded. The machine's other load shows up as noise (10-30 % on shared machines).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corpus import fk_motion, quat, read_bvh, write_bvh  # noqa: E402

TAKE = ROOT / "tests" / "data" / "cmu_salsa" / "61_01_scaled.bvh"
SLERP_FRAMES, SLERP_JOINTS = 30_000, 29


#: CPU seconds of this process per run, by benchmark row (filled by median_time)
_CPU: list[float] = []


def median_time(fn, repeat: int) -> float:
    """Median wall-clock seconds of ``fn()``; its median CPU seconds go to ``_CPU``.

    On a shared machine the two differ by the time other processes held the cores: CPU time
    is then closer to what an idle machine would show (all of this is single-threaded).
    """
    fn()  # warm-up (imports, caches, page faults)
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    _CPU.append(float(np.median(cpu)))
    return float(np.median(wall))


def _with_cpu(rows: list[dict], first: int) -> None:
    for r, c in zip(rows, _CPU[first:]):
        r["cpu_seconds"] = c


def bench_parse(repeat: int) -> list[dict]:
    frames = read_bvh(TAKE).num_frames
    first = len(_CPU)
    rows = [{"what": "parse BVH", "impl": "gdance read_bvh", "seconds": median_time(lambda: read_bvh(TAKE, fps=60), repeat)}]
    try:
        import bvhio
    except ImportError:  # pragma: no cover - optional benchmark dependency
        print("bvhio is not installed (pip install bvhio): no comparison", file=sys.stderr)
    else:
        rows.append({"what": "parse BVH", "impl": f"bvhio {_version('bvhio')} readAsBvh",
                     "seconds": median_time(lambda: bvhio.readAsBvh(str(TAKE)), repeat)})
        rows.append({"what": "parse BVH", "impl": f"bvhio {_version('bvhio')} readAsHierarchy",
                     "seconds": median_time(lambda: bvhio.readAsHierarchy(str(TAKE)), max(1, repeat // 3))})
    _with_cpu(rows, first)
    for r in rows:
        r["rate"] = frames / r["seconds"]
        r["cpu_rate"] = frames / r["cpu_seconds"]
        r["unit"] = "frames/s"
    return rows


def slerp_inputs(seed: int = 0):
    """Real rotations: all salsa takes, 29 joints, tiled to 30,000 frames; pairs and amounts."""
    takes = [read_bvh(p, fps=60).rotations[:, :SLERP_JOINTS] for p in sorted(TAKE.parent.glob("*.bvh"))]
    rot = np.concatenate(takes)
    idx = np.arange(SLERP_FRAMES) % (len(rot) - 1)
    q0 = np.ascontiguousarray(rot[idx])
    q1 = np.ascontiguousarray(rot[idx + 1])
    rng = np.random.default_rng(seed)
    t = rng.random((SLERP_FRAMES, 1), dtype=np.float32)
    shuffled = np.ascontiguousarray(q1[rng.permutation(SLERP_FRAMES)])
    return q0, q1, shuffled, t


def bench_slerp(repeat: int) -> list[dict]:
    from scipy.spatial.transform import Rotation, Slerp

    q0, q1, shuffled, t = slerp_inputs()
    n = q0.shape[0] * q0.shape[1]
    first = len(_CPU)
    rows = [
        {"impl": "gdance quat.slerp float32, consecutive frames",
         "seconds": median_time(lambda: quat.slerp(q0, q1, t), repeat)},
        {"impl": "gdance quat.slerp float32, shuffled pairs",
         "seconds": median_time(lambda: quat.slerp(q0, shuffled, t), repeat)},
        {"impl": "gdance quat.slerp float64, consecutive frames",
         "seconds": median_time(lambda: quat.slerp(q0.astype(np.float64), q1.astype(np.float64), t), repeat)},
    ]

    def scipy_rotation_path():
        r0 = Rotation.from_quat(q0.reshape(-1, 4)[:, [1, 2, 3, 0]])
        r1 = Rotation.from_quat(q1.reshape(-1, 4)[:, [1, 2, 3, 0]])
        tt = np.repeat(t[:, 0], q0.shape[1])[:, None]
        return r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * tt)

    def scipy_slerp_class():
        # The resampling use: per joint, a Slerp over key times evaluated at fractional times.
        keys = np.arange(q0.shape[0] + 1, dtype=np.float64)
        times = np.arange(q0.shape[0]) + t[:, 0].astype(np.float64)
        for j in range(q0.shape[1]):
            seq = np.concatenate([q0[:, j], q1[-1:, j]])[:, [1, 2, 3, 0]]
            Slerp(keys, Rotation.from_quat(seq))(times)

    rows.append({"impl": f"scipy {_version('scipy')} Rotation path",
                 "seconds": median_time(scipy_rotation_path, max(1, repeat // 2))})
    rows.append({"impl": f"scipy {_version('scipy')} Slerp (per joint)",
                 "seconds": median_time(scipy_slerp_class, max(1, repeat // 2))})
    _with_cpu(rows, first)
    # agreement with scipy, so the speed is of the same computation
    ours = quat.slerp(q0, q1, t).reshape(-1, 4)[:, [1, 2, 3, 0]].astype(np.float64)
    ref = scipy_rotation_path()
    err = float(np.max((ref.inv() * Rotation.from_quat(ours)).magnitude()))
    for r in rows:
        r.update(what="SLERP 30000x29", rate=n / r["seconds"], cpu_rate=n / r["cpu_seconds"], unit="slerps/s")
    rows[0]["max_angle_diff_vs_scipy_rad"] = err
    return rows


def bench_write_fk(repeat: int) -> list[dict]:
    m = read_bvh(TAKE, fps=60)
    first = len(_CPU)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.bvh"
        rows = [{"what": "write BVH", "impl": "gdance write_bvh", "seconds": median_time(lambda: write_bvh(m, out), repeat)}]
    rows.append({"what": "forward kinematics", "impl": "gdance fk_motion", "seconds": median_time(lambda: fk_motion(m), repeat)})
    # The live loop's FK: one pose of a duet per frame (engine.live.osc.FrameEncoder.world).
    from engine.live.osc import FrameEncoder

    enc = FrameEncoder([m.skeleton, m.skeleton])
    poses = [[(m.root_positions[k], m.rotations[k]), (m.root_positions[k + 1], m.rotations[k + 1])]
             for k in range(0, 400, 2)]
    rows.append({"what": "FK, one duet pose", "impl": "gdance FrameEncoder.world (200 frames)",
                 "seconds": median_time(lambda: [enc.world(p) for p in poses], repeat)})
    _with_cpu(rows, first)
    for r in rows:
        n = len(poses) if r["what"] == "FK, one duet pose" else m.num_frames
        r["rate"] = n / r["seconds"]
        r["cpu_rate"] = n / r["cpu_seconds"]
        r["unit"] = "frames/s"
    return rows


def _version(pkg: str) -> str:
    from importlib.metadata import version

    try:
        return version(pkg)
    except Exception:  # pragma: no cover
        return "?"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)

    rows = bench_parse(args.repeat) + bench_slerp(args.repeat) + bench_write_fk(args.repeat)
    print(f"{'what':<19} {'implementation':<47} {'wall':>9} {'rate (wall)':>20} {'rate (CPU time)':>20}")
    for r in rows:
        print(f"{r['what']:<19} {r['impl']:<47} {r['seconds'] * 1e3:>7.1f}ms {r['rate']:>10.3g} {r['unit']:<9} "
              f"{r['cpu_rate']:>10.3g} {r['unit']}")
    parse = {r["impl"]: r for r in rows if r["what"] == "parse BVH"}
    ours_parse = parse["gdance read_bvh"]["rate"]
    summary = {}
    bvhio_rows = [r for k, r in parse.items() if k.endswith("readAsBvh")]
    if bvhio_rows:
        summary["parse_speedup_vs_bvhio_readAsBvh"] = ours_parse / bvhio_rows[0]["rate"]
    slerp = next(r for r in rows if r["impl"].startswith("gdance quat.slerp float32, consecutive"))
    summary["slerp_float32_M_per_s"] = slerp["rate"] / 1e6
    summary["slerp_float32_M_per_cpu_s"] = slerp["cpu_rate"] / 1e6
    summary["slerp_speedup_vs_scipy_rotation_path"] = slerp["rate"] / next(
        r["rate"] for r in rows if r["impl"].endswith("Rotation path"))
    summary["slerp_max_angle_diff_vs_scipy_rad"] = slerp["max_angle_diff_vs_scipy_rad"]
    print()
    if "parse_speedup_vs_bvhio_readAsBvh" in summary:
        s = summary["parse_speedup_vs_bvhio_readAsBvh"]
        print(f"parse: {s:.1f}x bvhio readAsBvh (target >= 10x): {'ok' if s >= 10 else 'BELOW TARGET'}")
    s = summary["slerp_float32_M_per_s"]
    print(f"slerp: {s:.1f} M slerps/s wall, {summary['slerp_float32_M_per_cpu_s']:.1f} M per CPU second "
          f"(target >= 20): {'ok' if s >= 20 else 'BELOW TARGET'}; "
          f"{summary['slerp_speedup_vs_scipy_rotation_path']:.0f}x scipy Rotation path; "
          f"max difference from scipy {summary['slerp_max_angle_diff_vs_scipy_rad']:.1e} rad")
    if args.json:
        args.json.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                                         "numpy": np.__version__, "rows": rows, "summary": summary}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
