"""A picture of what a score hears in a recording: its features over time, beats and downbeats."""

from __future__ import annotations

import os

import numpy as np

from engine.music.analysis import FEATURE_RATE, FEATURES, MusicAnalysis

__all__ = ["draw_music"]


def draw_music(a: MusicAnalysis, path: str | os.PathLike, width: int = 1600, height: int = 900) -> None:
    """Write a PNG: one lane per feature (0..1) over the recording's time, beats as ticks and
    downbeats as lines, the local tempo in the last lane."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from corpus.atomic import atomic_path

    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    FigureCanvasAgg(fig)
    lanes = list(FEATURES) + ["tempo"]
    axes = fig.subplots(len(lanes), 1, sharex=True)
    t = np.arange(a.features[FEATURES[0]].shape[0]) / FEATURE_RATE
    for ax, name in zip(axes, lanes):
        if name == "tempo":
            mids = (a.beats[1:] + a.beats[:-1]) / 2
            ax.plot(mids, 60.0 / np.diff(a.beats), color="#1f5fa8", lw=1.0)
            ax.set_ylabel("BPM", rotation=0, ha="right", va="center")
        else:
            ax.fill_between(t, a.features[name], color="#1f5fa8", alpha=0.35, lw=0)
            ax.plot(t, a.features[name], color="#1f5fa8", lw=0.6)
            ax.set_ylim(0, 1.05)
            ax.set_ylabel(name, rotation=0, ha="right", va="center")
        for d in a.downbeats:
            ax.axvline(d, color="#d1344b", lw=0.5, alpha=0.5)
        ax.set_yticks([])
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
    axes[0].vlines(a.beats, 1.0, 1.05, color="#333333", lw=0.6)
    axes[-1].set_xlabel("seconds (red: downbeats; ticks on the top lane: beats)")
    axes[0].set_title(f"{os.path.basename(a.source)}: {a.tempo:.1f} BPM, {len(a.beats)} beats", loc="left")
    fig.subplots_adjust(left=0.09, right=0.99, top=0.95, bottom=0.06, hspace=0.15)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
