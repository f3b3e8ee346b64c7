"""Walk the latent space around one grain, decode every step, and lay the poses out on a sheet.

    python examples/03_latent_walk_sheet.py [OUT_DIR] [--take 61_07] [--at 12] [--steps 16] [--step 0.1]

Takes the grain of ``--take`` starting nearest ``--at`` seconds (64-frame grains, 1.28 s),
walks ``--steps`` random steps of length ``--step`` latent units (the scale's median distance
between consecutive grains of a take, :mod:`corpus.latent_units`) from its latent code (a seeded numpy
Generator: the same seed, the same walk), decodes every point with the scale's autoencoder,
and writes:

* ``OUT_DIR/latent_walk.png``: a contact sheet of the middle pose of each decoded grain
  (:func:`engine.views.preview.render_contact_sheet`);
* ``OUT_DIR/latent_walk.bvh``: the decoded grains end to end, each from the origin.

It also prints, for each step, the corpus grain nearest the walk (which take, when).
OUT_DIR defaults to a new temporary folder.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

import corpus
from corpus.latent_units import latent_units
from engine.views.preview import render_contact_sheet


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out_dir", nargs="?", help="output folder (default: a new temporary folder)")
    ap.add_argument("--take", default="61_07")
    ap.add_argument("--at", type=float, default=12.0, help="seconds into the take")
    ap.add_argument("--scale", default="64", help="grain scale (grain length in frames)")
    ap.add_argument("--steps", type=int, default=16)
    ap.add_argument("--step", type=float, default=0.1,
                    help="length of each step in latent units of the scale (gdance corpus info prints them)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    out = Path(args.out_dir or tempfile.mkdtemp(prefix="gdance-example-"))
    out.mkdir(parents=True, exist_ok=True)

    c = corpus.open("default")
    start = c.grain_at(args.scale, args.take, args.at)
    z0 = c.latents(args.scale)[start].astype(np.float64)
    rng = np.random.default_rng(args.seed)
    moves = rng.standard_normal((args.steps, z0.size))
    step = args.step * latent_units(c)[c.scale(args.scale).name]  # latent units -> latent distance
    moves *= step / np.linalg.norm(moves, axis=1, keepdims=True)  # steps of exactly --step units
    walk = z0 + np.concatenate([np.zeros((1, z0.size)), np.cumsum(moves, axis=0)])  # (steps + 1, D)

    grains = corpus.decode(c, walk.astype(np.float32), args.scale)  # (steps + 1, L, J, 4)
    clip = corpus.grains_to_motion(grains, c.skeleton, name="latent walk")
    corpus.write_bvh(clip, out / "latent_walk.bvh")
    mid = np.arange(len(grains)) * grains.length + grains.length // 2  # the middle frame of every grain
    # One pose per cell at "1 fps", so the time written under each pose is its step number.
    poses = corpus.Motion(c.skeleton, 1.0, clip.root_positions[mid], clip.rotations[mid], name="latent walk")
    sheet = render_contact_sheet(poses, out / "latent_walk.png", every=1, columns=min(9, len(mid)))
    print(f"wrote {sheet.path} ({sheet.width}x{sheet.height}, {sheet.frames} poses) and {out / 'latent_walk.bvh'}")

    found = corpus.nearest(c, walk.astype(np.float32), k=1, scale=args.scale)
    for i, (g, d) in enumerate(zip(found.ids[:, 0], found.distances[:, 0])):
        take = c.take_names[int(c.grain_takes(args.scale, [g])[0])]
        print(f"step {i:2d}: {np.linalg.norm(walk[i] - z0):5.2f} from the start; nearest grain {take} "
              f"@ {c.grain_times(args.scale, [g])[0]:6.2f} s (distance {d:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
