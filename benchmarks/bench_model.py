"""Grain-model speed: training step time and decode throughput per preset.

    python benchmarks/bench_model.py [--threads 2] [--presets 8 64 model8 model128] [--steps 20]
                                     [--refine-steps 20]

For each preset: median time of one training step (discriminator + autoencoder update, the
preset's batch size), decode frames per second for batches of 1, 64 and 1024 latents (median
of repeated calls, the real decode path to full-skeleton unit quaternions) with torch
(``GrainModel.decode``, torch.no_grad) and with numpy (``NumpyDecoder.decode``, what a render
uses; ``decode_numpy_...``), and encode grains per second of one take's grains (``GrainModel.encode``,
plain and with ``--refine-steps`` steps of encode-time refinement, see corpus/refine.py).
The model is initialized from one real take (statistics + PCA) but not trained: speed does
not depend on the weights.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from corpus.model import NumpyDecoder, preset
from corpus.train import build_trainer, load_takes

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "cmu_salsa"


def _median_time(fn, repeat: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def bench(name: str, steps: int, refine_steps: int = 20) -> dict:
    takes = load_takes([DATA / "61_09_scaled.bvh", DATA / "61_10_scaled.bvh"], 50, 60)
    cfg = preset(name).replace(val_fraction=0.5)
    tr = build_trainer(takes, cfg, seed=0)
    step_s = _median_time(tr.train_step, steps)
    model = tr.model
    rng = np.random.default_rng(0)
    out = {"preset": name, "grain_length": cfg.grain_length, "latent_dim": cfg.latent_dim, "hidden": cfg.hidden,
           "batch_size": cfg.batch_size, "train_step_ms": round(step_s * 1000, 2),
           }
    numpy_decoder = NumpyDecoder.from_bytes(model.to_bytes())
    for b in (1, 64, 1024):
        z = rng.standard_normal((b, cfg.latent_dim)).astype(np.float32)
        repeat = max(3, 200 // b if cfg.grain_length <= 16 else 20 // max(b // 16, 1))
        for key, dec in (("decode", model), ("decode_numpy", numpy_decoder)):
            t = _median_time(lambda dec=dec: dec.decode(z), repeat)
            out[f"{key}_frames_per_s_batch{b}"] = round(b * cfg.grain_length / t)
    grains = tr.val_grains
    for r in (0, refine_steps):
        t = _median_time(lambda r=r: model.encode(grains, refine_steps=r), 1 if r else 3)
        out[f"encode_grains_per_s_refine{r}"] = round(len(grains) / t, 1)
    out["encode_grains"] = len(grains)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--presets", nargs="+", default=["8", "64", "model8", "model128"])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--refine-steps", type=int, default=20, help="refinement steps for the encode timing")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    for name in args.presets:
        print(json.dumps(bench(name, args.steps, args.refine_steps)), flush=True)


if __name__ == "__main__":
    main()
