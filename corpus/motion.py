"""The two types every module shares: :class:`Skeleton` and :class:`Motion`.

A ``Skeleton`` is the static hierarchy (names, parents, rest offsets, BVH channel layout,
end sites). A ``Motion`` is a skeleton animated over time: root positions and local joint
rotations as unit quaternions (w, x, y, z), one row per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import quat

__all__ = ["Skeleton", "Motion", "EndSite"]

@dataclass(frozen=True)
class EndSite:
    """A BVH ``End Site``: a leaf point ``offset`` away from joint ``parent``."""

    parent: int
    offset: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy.

    Attributes
    ----------
    names : tuple[str, ...]
        Joint names, length ``J``.
    parents : np.ndarray
        ``(J,)`` int, parent index of each joint, ``-1`` for the root. Topologically ordered:
        ``parents[j] < j`` for every non-root joint.
    offsets : np.ndarray
        ``(J, 3)`` float32 rest offset of each joint from its parent (file units).
    channels : tuple[tuple[str, ...], ...]
        Per joint, its BVH channel names in file order (e.g. ``("Zrotation", "Xrotation",
        "Yrotation")``). Joints may have 0, 3 or 6 channels.
    end_sites : tuple[EndSite, ...]
        End sites in file order.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[EndSite, ...] = ()

    def __post_init__(self) -> None:
        parents = np.asarray(self.parents, dtype=np.int64)
        offsets = np.asarray(self.offsets, dtype=np.float32).reshape(-1, 3)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "channels", tuple(tuple(c) for c in self.channels))
        j = len(self.names)
        if parents.shape != (j,) or offsets.shape != (j, 3) or len(self.channels) != j:
            raise ValueError("names, parents, offsets and channels must all have one entry per joint")
        if j == 0 or parents[0] != -1:
            raise ValueError("joint 0 must be the root (parent -1)")
        if np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, j)):
            raise ValueError("parents must be topologically ordered (parents[j] < j) with a single root")

    # --- derived properties -------------------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the joint called ``name``; ``KeyError`` naming the joint if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r}") from None

    def rotation_order(self, j: int) -> str:
        """Euler order of joint ``j``'s rotation channels, e.g. ``"ZXY"``; ``""`` if none."""
        return "".join(c[0] for c in self.channels[j] if c.endswith("rotation"))

    def has_position_channels(self, j: int) -> bool:
        return any(c.endswith("position") for c in self.channels[j])

    @property
    def children(self) -> list[list[int]]:
        kids: list[list[int]] = [[] for _ in self.names]
        for j, p in enumerate(self.parents[1:], start=1):
            kids[p].append(j)
        return kids

    def same_hierarchy(self, other: "Skeleton", atol: float = 1e-5) -> bool:
        """True if ``other`` has the same joints, parents and (within ``atol``) offsets."""
        return (
            self.names == other.names
            and np.array_equal(self.parents, other.parents)
            and np.allclose(self.offsets, other.offsets, atol=atol)
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Skeleton):
            return NotImplemented
        return (
            self.names == other.names
            and np.array_equal(self.parents, other.parents)
            and np.array_equal(self.offsets, other.offsets)
            and self.channels == other.channels
            and self.end_sites == other.end_sites
        )

    __hash__ = None  # type: ignore[assignment]

    def with_channels(self, channels: tuple[tuple[str, ...], ...]) -> "Skeleton":
        return replace(self, channels=channels)


@dataclass(eq=False)
class Motion:
    """A skeleton animated over ``F`` frames.

    Attributes
    ----------
    skeleton : Skeleton
    fps : float
        Frames per second.
    root_positions : np.ndarray
        ``(F, 3)`` float32 position of the root joint in world space (file units).
    rotations : np.ndarray
        ``(F, J, 4)`` float32 local joint rotations, unit quaternions (w, x, y, z), relative
        to the parent joint (the root's is relative to the world).
    translations : np.ndarray or None
        ``(F, J, 3)`` float32 local translations for files whose non-root joints carry position
        channels (they replace the joint's OFFSET frame by frame); ``None`` when only the root
        moves, which is the usual case. Rows of joints without position channels hold offsets.
    name : str
        A label, usually the take name (file stem).
    """

    skeleton: Skeleton
    fps: float
    root_positions: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray | None = None
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.root_positions = np.ascontiguousarray(self.root_positions, dtype=np.float32)
        self.rotations = np.ascontiguousarray(self.rotations, dtype=np.float32)
        f = self.rotations.shape[0]
        j = self.skeleton.num_joints
        if self.rotations.shape != (f, j, 4):
            raise ValueError(f"rotations must have shape (F, {j}, 4), got {self.rotations.shape}")
        if self.root_positions.shape != (f, 3):
            raise ValueError(f"root_positions must have shape ({f}, 3), got {self.root_positions.shape}")
        if self.translations is not None:
            self.translations = np.ascontiguousarray(self.translations, dtype=np.float32)
            if self.translations.shape != (f, j, 3):
                raise ValueError(f"translations must have shape ({f}, {j}, 3)")
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise ValueError(f"fps must be a positive number, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def duration(self) -> float:
        """Length in seconds (``num_frames / fps``)."""
        return self.num_frames / self.fps

    def local_translations(self) -> np.ndarray:
        """``(F, J, 3)`` local translation of every joint (offsets unless animated); root row
        holds the root position."""
        if self.translations is not None:
            t = self.translations.copy()
        else:
            t = np.broadcast_to(self.skeleton.offsets, (self.num_frames,) + self.skeleton.offsets.shape).copy()
        t[:, 0] = self.root_positions
        return t

    def copy(self, **changes) -> "Motion":
        """A copy with the given fields replaced (arrays are copied)."""
        base = dict(
            skeleton=self.skeleton,
            fps=self.fps,
            root_positions=self.root_positions.copy(),
            rotations=self.rotations.copy(),
            translations=None if self.translations is None else self.translations.copy(),
            name=self.name,
            meta=dict(self.meta),
        )
        base.update(changes)
        return Motion(**base)

    def slice(self, start: int, stop: int | None = None) -> "Motion":
        """Frames ``start:stop`` as a new Motion (copies)."""
        sl = slice(start, stop)
        return self.copy(
            root_positions=self.root_positions[sl].copy(),
            rotations=self.rotations[sl].copy(),
            translations=None if self.translations is None else self.translations[sl].copy(),
        )

    def animated_joints(self, tol_deg: float = 1e-3) -> np.ndarray:
        """Indices of joints whose rotation changes by more than ``tol_deg`` over the motion."""
        if self.num_frames < 2:
            return np.zeros(0, dtype=np.int64)
        ref = self.rotations[:1]
        dev = quat.angle_between(ref, self.rotations).max(axis=0)
        return np.nonzero(np.degrees(dev) > tol_deg)[0]
