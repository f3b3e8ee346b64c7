"""The quick linear (PCA) models against the default models: fit time and reconstruction error.

    python benchmarks/bench_quick_model.py [--heldout BVH_OR_DIR ...] [--every N] [--threads 2]

Fits the quick models (``corpus.store.quick_sources``, what ``gdance corpus build --quick``
does) on the default corpus's 24 takes (tests/data/cmu_salsa and tests/data/cmu_salsa_lead, the
takes the default models were trained on), times the fit per scale, and reports the mean joint angle error of encoding and
decoding (``corpus.evaluate.evaluate_model``, every ``--every``-th grain at each scale's corpus
hop; the default models with their own encode-time refinement) for the quick and the default
models, on those takes and on held-out takes (``--heldout``: BVH files of the same skeleton
that neither saw; default: none). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from corpus.evaluate import evaluate_model
from corpus.grains import Grains
from corpus.model import load_default_models
from corpus.store import quick_sources
from corpus.train import load_takes, take_grains

DATA = [Path(__file__).resolve().parent.parent / "tests" / "data" / d for d in ("cmu_salsa", "cmu_salsa_lead")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--heldout", nargs="+", default=None, metavar="BVH_OR_DIR", help="BVH files the models never saw")
    ap.add_argument("--every", type=int, default=4, help="evaluate every N-th grain (default 4)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    takes = load_takes(DATA, 50.0, source_fps=60.0)
    held = load_takes(args.heldout, 50.0, source_fps=60.0) if args.heldout else []
    t0 = time.perf_counter()
    sources = quick_sources([t.features for t in takes], takes[0].motion.skeleton, 50.0)
    fit_s = time.perf_counter() - t0
    defaults = load_default_models()
    out: dict = {"train_takes": len(takes), "heldout_takes": len(held), "quick_fit_s_all_scales": round(fit_s, 2),
                 "load_average": os.getloadavg()[0], "scales": {}}
    for src in sources:
        quick, default = src.model, defaults[src.name]
        length, hop = quick.config.grain_length, quick.config.hop
        row = {"latent_dim": quick.config.latent_dim, "train_grains": quick.info.get("train_grains"),
               "default_refine_steps": default.config.refine_steps}
        for label, group in (("seen", takes), ("heldout", held)):
            if not group:
                continue
            g = take_grains(group, length, hop)
            pick = np.arange(0, len(g), args.every)
            g = Grains(g.rotations[pick], g.root_height[pick], g.root_velocity[pick], g.yaw_rate[pick],
                       g.starts[pick], g.fps)
            row[f"{label}_grains"] = int(len(g))
            with torch.no_grad():
                row[f"{label}_quick_angle_deg"] = round(evaluate_model(quick, g)["angle_error_deg"], 3)
            row[f"{label}_default_angle_deg"] = round(evaluate_model(default, g)["angle_error_deg"], 3)
        out["scales"][src.name] = row
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
