"""What a corpus holds, cheaply: scales, takes, descriptor names. No torch, no FAISS.

The score checker (``gdance check``) validates a score against a :class:`Catalog`; it must
answer instantly, so the catalog is read from the corpus file with h5py alone (see
``corpus.store``) or built by hand in tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["ScaleInfo", "TakeInfo", "Catalog", "DESCRIPTOR_NAMES"]

#: Per-grain descriptors every corpus stores (units in docs/corpus-format.md).
DESCRIPTOR_NAMES = (
    "speed_mean",    # mean joint speed, figure heights per second
    "speed_peak",    # peak joint speed, heights/s
    "accel_mean",    # mean joint acceleration magnitude, heights/s^2
    "jerk_mean",     # mean joint jerk magnitude, heights/s^3
    "extent",        # bounding-box diagonal of the pose in the heading frame, heights
    "contraction",   # mean distance of joints to the body centroid, heights
    "root_height",   # mean root height above the take's floor, heights
    "root_travel",   # horizontal root path length over the grain, heights
    "root_turn",     # total absolute heading change over the grain, radians
    "energy_arms",   # mean squared speed of arm joints, (heights/s)^2
    "energy_legs",   # mean squared speed of leg joints, (heights/s)^2
    "energy_torso",  # mean squared speed of torso and head joints, (heights/s)^2
    "symmetry",      # mean left/right mirror distance of joint positions, heights (0 = symmetric)
)


@dataclass(frozen=True)
class ScaleInfo:
    """One grain scale of a corpus."""

    name: str          # e.g. "8" or "64": scores write `scale 8`
    length: int        # grain length in frames
    hop: int           # frames between consecutive grain starts in the corpus
    latent_dim: int
    grains: int = 0


@dataclass(frozen=True)
class TakeInfo:
    name: str          # e.g. "61_03"
    frames: int
    fps: float
    performer: str = ""  # who danced it, "" when unknown (corpus.store.performers)

    @property
    def duration(self) -> float:
        return self.frames / self.fps


@dataclass(frozen=True)
class Catalog:
    """Scales, takes and descriptor names of a corpus."""

    fps: float
    scales: dict[str, ScaleInfo] = field(default_factory=dict)
    takes: dict[str, TakeInfo] = field(default_factory=dict)
    descriptors: tuple[str, ...] = DESCRIPTOR_NAMES
    source: str = ""

    @property
    def performers(self) -> dict[str, tuple[str, ...]]:
        """Each known performer's take names, in take order (takes of unknown performer left out)."""
        out: dict[str, list[str]] = {}
        for t in self.takes.values():
            if t.performer:
                out.setdefault(t.performer, []).append(t.name)
        return {k: tuple(v) for k, v in out.items()}
