"""Draw docs/figures/learning-curve-64.png: the long scale's held-out ratio against minutes of training takes.

The points are the learning-curve runs of docs/models.md ("How much recording the long scale
needs"): the shipped scale-64 recipe trained on subsets of a split's training takes and
validated on its two held-out takes with 20 refinement steps, best epoch of each run. Run from the
repository root: ``python docs/figures/learning_curve.py``.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

# Per held-out split: (training takes, minutes of recording at 60 fps, model / PCA angle
# error, max per-dimension |mean|).
RUNS = {
    "seed 0: held out 61_06 + 61_13": [
        ("61_01-05", 162.0 / 60, 0.8407, 0.577),
        ("61_07, 09, 10, 11, 15", 168.2 / 60, 0.8032, 0.326),
        ("61_01-05, 07, 09", 239.5 / 60, 0.7949, 0.410),
        ("61_01-05, 07, 09, 10, 11", 294.6 / 60, 0.7562, 0.354),
        ("all 10", 330.2 / 60, 0.7523, 0.341),
    ],
    "seed 2: held out 61_05 + 61_07": [
        ("61_01-04, 06", 163.6 / 60, 0.8125, 0.400),
        ("61_09, 10, 11, 13, 15", 171.5 / 60, 0.7937, 0.869),
        ("all 10", 335.1 / 60, 0.7705, 0.559),
    ],
}
#: the 20-step ratio that corresponds to 0.70 with the model's 50 steps (50 / 20 steps = 0.988
#: on the shipped epoch)
TARGET_20 = 0.7085


def main(out: str = "docs/figures/learning-curve-64.png") -> None:
    grid = np.linspace(2.5, 25, 200)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6), dpi=110)
    for k, (split, runs) in enumerate(RUNS.items()):
        t = np.array([r[1] for r in runs])
        ratio = np.array([r[2] for r in runs])
        mean = np.array([r[3] for r in runs])
        slope, icpt = np.polyfit(np.log(t), np.log(ratio), 1)
        needed = float(np.exp((np.log(TARGET_20) - icpt) / slope))
        c = f"C{k}"
        a.plot(t, ratio, "o", color=c, label=split)
        a.plot(grid, np.exp(icpt) * grid ** slope, "-", color=c, alpha=0.5,
               label=f"fit {np.exp(icpt):.3f} · min^{slope:.3f}: 0.70 at ≈ {needed:.0f} min")
        b.plot(t, mean, "o", color=c, label=split)
        print(f"{split}: 0.70 with 50 steps at about {needed:.1f} minutes (slope {slope:.3f})")
    a.axhline(TARGET_20, color="C3", ls="--", lw=1, label="0.70 with the model's 50 steps")
    a.set_xlabel("minutes of training takes")
    a.set_ylabel("angle error, model / PCA (20 steps)")
    a.set_title("scale 64: held-out error against data")
    a.set_ylim(0.69, 0.86)
    a.legend(fontsize=6.5, loc="upper right")
    b.axhline(0.25, color="C3", ls="--", lw=1, label="target 0.25")
    b.set_xlabel("minutes of training takes")
    b.set_ylabel("held-out max |mean| of a latent dimension")
    b.set_title("prior fit: which takes, more than how many")
    b.legend(fontsize=6.5)
    b.set_xlim(2.3, 6.0)
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)


if __name__ == "__main__":
    main()
