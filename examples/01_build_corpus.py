"""Build a grain corpus from a folder of BVH recordings, then look inside it.

    python examples/01_build_corpus.py [OUT_DIR] [--bvh-dir DIR] [--takes N] [--source-fps 60]

Reads the first ``--takes`` recordings of ``--bvh-dir`` (default: 2 CMU salsa takes from
tests/data/cmu_salsa, whose headers say 120 fps but which are 60 fps: ``--source-fps 60``),
cuts them into grains at every scale of the default models (8 and 64 frames at 50 fps),
encodes and describes the grains, and writes ``OUT_DIR/my_corpus.h5``. Then it opens the
corpus, prints what it holds and the neighbours of one grain, and writes them to
``OUT_DIR/neighbours.json``. OUT_DIR defaults to a new temporary folder.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import corpus

SALSA = Path(__file__).resolve().parents[1] / "tests" / "data" / "cmu_salsa"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out_dir", nargs="?", help="output folder (default: a new temporary folder)")
    ap.add_argument("--bvh-dir", type=Path, default=SALSA, help="folder of BVH recordings")
    ap.add_argument("--takes", type=int, default=2, help="how many recordings of the folder to use (sorted by name)")
    ap.add_argument("--source-fps", type=float, default=60.0,
                    help="true frame rate of the recordings when their headers lie (CMU salsa: 60)")
    args = ap.parse_args(argv)
    out = Path(args.out_dir or tempfile.mkdtemp(prefix="gdance-example-"))
    out.mkdir(parents=True, exist_ok=True)

    takes = sorted(args.bvh_dir.glob("*.bvh"))[: args.takes]
    models = corpus.load_scale_sources(["default"])  # one model per grain scale, embedded in the file
    t0 = time.perf_counter()
    path = corpus.build_corpus(takes, out / "my_corpus.h5", models, source_fps=args.source_fps)
    print(f"built {path} from {len(takes)} takes in {time.perf_counter() - t0:.1f} s")

    c = corpus.open(path)
    print(c)
    scale = c.scale()  # the shortest grains
    take = c.take_names[0]
    grain = c.grain_at(scale.name, take, 5.0)  # the grain of the first take starting nearest 5 s
    found = corpus.nearest(c, c.latents(scale.name)[grain], k=6, scale=scale.name)
    rows = [{"grain": int(g), "take": c.take_names[int(c.grain_takes(scale.name, [g])[0])],
             "start_s": round(float(c.grain_times(scale.name, [g])[0]), 3), "distance": round(float(d), 4)}
            for g, d in zip(found.ids, found.distances)]
    for r in rows:
        print(f"  grain {r['grain']:5d}  {r['take']:>14}  @ {r['start_s']:7.2f} s   distance {r['distance']:.3f}")
    (out / "neighbours.json").write_text(json.dumps({"corpus": str(path), "scale": scale.name, "query": int(grain),
                                                     "takes": c.take_names, "neighbours": rows}, indent=2))
    print(f"wrote {out / 'neighbours.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
