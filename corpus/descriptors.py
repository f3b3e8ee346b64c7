"""Per-grain movement descriptors: speed, acceleration, jerk, shape, root motion, limb energy, symmetry.

Every descriptor is a number per grain, computed from world joint positions (forward
kinematics) over the grain's ``L`` frames and expressed in **figure heights**
(:func:`corpus.fk.figure_height`), so two skeletons of different size give comparable
values. The names, their order and their units are :data:`corpus.catalog.DESCRIPTOR_NAMES`
and :data:`DESCRIPTOR_UNITS`; ``docs/corpus-format.md`` defines each one.

The grain's place and facing in the room do not matter: speeds, accelerations, path
length and turn are invariant to a rigid motion of the whole grain, and the shape
descriptors (extent, contraction, symmetry) are measured per frame in the dancer's own
*heading frame* (origin below the root, ``+z`` the facing direction, ``+x`` the dancer's
side, ``y`` up), then averaged over the grain's frames.

Two entry points give the same numbers (to float rounding):

* :func:`grain_descriptors` for any :class:`~corpus.grains.Grains` (decoded grains too):
  each grain is placed at the origin facing ``+z`` and its root path integrated from its
  velocities;
* :func:`take_descriptors` for the grains of one recording: forward kinematics runs once
  over the take's frames and the grains are windows of it (what the corpus store uses).

Descriptors use a subset of *body joints* (:class:`BodyParts`), by default every joint; the
store uses the joints the recordings animate, so that the 20 rigid finger joints of the CMU
skeleton do not outweigh the rest of the body.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from . import quat
from .catalog import DESCRIPTOR_NAMES
from .errors import CorpusError
from .fk import end_site_positions, figure_height, forward_kinematics
from .grains import Grains, integrate_root
from .motion import Motion, Skeleton

__all__ = [
    "DESCRIPTOR_UNITS",
    "LIMB_PATTERNS",
    "BodyParts",
    "body_parts",
    "mirror_indices",
    "limb_groups",
    "finite_difference",
    "joint_speed",
    "mean_speed",
    "peak_speed",
    "mean_acceleration",
    "mean_jerk",
    "heading_frame",
    "extent",
    "contraction",
    "root_height",
    "root_travel",
    "root_turn",
    "limb_energy",
    "symmetry",
    "descriptors_from_positions",
    "grain_positions",
    "grain_descriptors",
    "take_descriptors",
    "take_floor",
    "MIN_GRAIN_LENGTH",
]

#: Units of each descriptor ("heights" = figure heights of the skeleton's rest pose).
DESCRIPTOR_UNITS: dict[str, str] = {
    "speed_mean": "heights/s",
    "speed_peak": "heights/s",
    "accel_mean": "heights/s^2",
    "jerk_mean": "heights/s^3",
    "extent": "heights",
    "contraction": "heights",
    "root_height": "heights",
    "root_travel": "heights",
    "root_turn": "rad",
    "energy_arms": "(heights/s)^2",
    "energy_legs": "(heights/s)^2",
    "energy_torso": "(heights/s)^2",
    "symmetry": "heights",
}
assert tuple(DESCRIPTOR_UNITS) == DESCRIPTOR_NAMES

#: Jerk is a third difference: a grain needs at least this many frames.
MIN_GRAIN_LENGTH = 4

#: Case-insensitive substrings that put a joint into a limb group, tried in this order
#: (the first group that matches wins). They cover the CMU names (lShldr, lForeArm, lHand,
#: lThigh, lShin, lFoot, abdomen, chest, neck, head; root "hip"), the full CMU ones
#: (LHipJoint, LeftUpLeg, LowerBack, ...) and the common Mixamo, Bandai, Unreal and Blender
#: ones (LeftArm, UpperLeg_L, thigh_l, upper_arm.L, Spine, Hips, pelvis, ...).
LIMB_PATTERNS: dict[str, tuple[str, ...]] = {
    "arms": ("collar", "clavicle", "shldr", "shoulder", "arm", "elbow", "wrist", "hand"),
    "legs": ("buttock", "hipjoint", "thigh", "upleg", "leg", "knee", "shin", "calf", "ankle", "foot", "toe"),
    "torso": ("hip", "pelvis", "root", "abdomen", "spine", "back", "waist", "chest", "torso",
              "neck", "head"),
}

# Left/right naming conventions: (regex on the name, replacement giving the counterpart).
_MIRROR_RULES = (
    (re.compile(r"^l(?=[A-Z0-9_])"), "r"), (re.compile(r"^r(?=[A-Z0-9_])"), "l"),
    (re.compile(r"^L(?=[A-Z0-9_])"), "R"), (re.compile(r"^R(?=[A-Z0-9_])"), "L"),
    (re.compile(r"^left"), "right"), (re.compile(r"^right"), "left"),
    (re.compile(r"^Left"), "Right"), (re.compile(r"^Right"), "Left"),
    (re.compile(r"^LEFT"), "RIGHT"), (re.compile(r"^RIGHT"), "LEFT"),
    (re.compile(r"Left$"), "Right"), (re.compile(r"Right$"), "Left"),
    (re.compile(r"left$"), "right"), (re.compile(r"right$"), "left"),
    (re.compile(r"([._])l$"), r"\1r"), (re.compile(r"([._])r$"), r"\1l"),
    (re.compile(r"([._])L$"), r"\1R"), (re.compile(r"([._])R$"), r"\1L"),
)


def mirror_indices(names: tuple[str, ...] | list[str]) -> np.ndarray:
    """Index of each joint's left/right counterpart (itself when it has none).

    Counterparts are found by name: ``lX``/``rX``, ``LX``/``RX`` (next character upper-case,
    a digit or ``_``), ``left*``/``right*``, ``*Left``/``*Right`` and ``*.L``/``*.R``,
    ``*_l``/``*_r`` -- the CMU (``lShldr``, ``LeftUpLeg``, ``LHipJoint``), Mixamo and Bandai
    (``LeftArm``, ``Shoulder_L``), Unreal (``thigh_l``) and Blender (``forearm.L``) schemes --
    after a namespace prefix ending in ``:`` (``mixamorig:LeftArm``), which is kept. A pair
    is formed only when both names exist.

    Returns
    -------
    ``(J,)`` int64, ``m[m] == arange(J)``.
    """
    index = {n: i for i, n in enumerate(names)}
    out = np.arange(len(names), dtype=np.int64)
    for i, name in enumerate(names):
        # A namespace prefix ("mixamorig:LeftArm", "lead:lHand") is kept as is; the rules
        # apply to the name after it.
        cut = name.rfind(":") + 1
        prefix, base = name[:cut], name[cut:]
        for pattern, repl in _MIRROR_RULES:
            if pattern.search(base):
                other = prefix + pattern.sub(repl, base, count=1)
                if other in index and other != name:
                    out[i] = index[other]
                    break
    # Keep only symmetric pairs (a <-> b), so the mapping is an involution.
    bad = out[out] != np.arange(len(names))
    out[bad] = np.nonzero(bad)[0]
    return out


def limb_groups(names: tuple[str, ...] | list[str]) -> dict[str, np.ndarray]:
    """Indices (into ``names``) of the arm, leg and torso joints, by :data:`LIMB_PATTERNS`.

    Raises
    ------
    CorpusError
        If any group is empty: per-limb energy cannot be computed for such a skeleton, and
        the message lists the names it looked for.
    """
    groups: dict[str, list[int]] = {g: [] for g in LIMB_PATTERNS}
    for i, name in enumerate(names):
        low = name.lower()
        for group, patterns in LIMB_PATTERNS.items():
            if any(p in low for p in patterns):
                groups[group].append(i)
                break
    missing = [g for g, idx in groups.items() if not idx]
    if missing:
        wanted = "; ".join(f"{g}: {', '.join(LIMB_PATTERNS[g])}" for g in missing)
        raise CorpusError(
            f"cannot find the {' and '.join(missing)} joints of this skeleton for the limb-energy "
            f"descriptors (joint names containing {wanted}; the skeleton has {', '.join(names)})")
    return {g: np.asarray(idx, dtype=np.int64) for g, idx in groups.items()}


@dataclass(frozen=True)
class BodyParts:
    """Which joints the descriptors look at, and how they group.

    Attributes
    ----------
    joints : ``(P,)`` skeleton indices of the body joints used; the root (0) is first.
    arms, legs, torso : indices into ``joints`` of each limb group.
    mirror : ``(P,)`` index into ``joints`` of each joint's left/right counterpart.
    height : figure height of the skeleton (file units) that positions are divided by.
    """

    joints: np.ndarray
    arms: np.ndarray
    legs: np.ndarray
    torso: np.ndarray
    mirror: np.ndarray
    height: float


def body_parts(skeleton: Skeleton, joints: np.ndarray | list[int] | None = None) -> BodyParts:
    """:class:`BodyParts` of ``skeleton`` over ``joints`` (default: every joint).

    The root is always included (as the first body joint); a joint whose mirror
    counterpart is not among ``joints`` counts as unpaired.
    """
    if joints is None:
        sel = np.arange(skeleton.num_joints, dtype=np.int64)
    else:
        sel = np.unique(np.asarray(joints, dtype=np.int64))
        if sel.size and (sel.min() < 0 or sel.max() >= skeleton.num_joints):
            raise ValueError(f"joint indices must be in 0..{skeleton.num_joints - 1}")
        sel = np.union1d(sel, [0]).astype(np.int64)
    names = [skeleton.names[j] for j in sel]
    groups = limb_groups(names)
    return BodyParts(sel, groups["arms"], groups["legs"], groups["torso"], mirror_indices(names),
                     figure_height(skeleton))


# ----------------------------------------------------------------------------------------
# Single descriptors. Positions are (..., T, P, 3) with time on axis -3, in any length unit;
# each function returns one value per leading index (...,) in that unit.
# ----------------------------------------------------------------------------------------

def finite_difference(positions: np.ndarray, fps: float, order: int = 1) -> np.ndarray:
    """``order``-th time derivative by forward differences.

    Parameters
    ----------
    positions : ``(..., T, P, 3)``, length units.
    fps : frames per second.
    order : 1 velocity, 2 acceleration, 3 jerk.

    Returns
    -------
    ``(..., T - order, P, 3)`` in units/s^order.
    """
    return np.diff(positions, n=order, axis=-3) * float(fps) ** order


def joint_speed(positions: np.ndarray, fps: float) -> np.ndarray:
    """``(..., T - 1, P)`` speed of every joint between consecutive frames (units/s)."""
    return np.linalg.norm(finite_difference(positions, fps, 1), axis=-1)


def mean_speed(positions: np.ndarray, fps: float) -> np.ndarray:
    """``(...)`` mean joint speed over the ``T - 1`` steps and ``P`` joints (units/s)."""
    return joint_speed(positions, fps).mean(axis=(-2, -1))


def peak_speed(positions: np.ndarray, fps: float) -> np.ndarray:
    """``(...)`` largest speed of any joint at any step (units/s)."""
    return joint_speed(positions, fps).max(axis=(-2, -1))


def mean_acceleration(positions: np.ndarray, fps: float) -> np.ndarray:
    """``(...)`` mean magnitude of the second difference over ``T - 2`` steps and joints (units/s^2)."""
    return np.linalg.norm(finite_difference(positions, fps, 2), axis=-1).mean(axis=(-2, -1))


def mean_jerk(positions: np.ndarray, fps: float) -> np.ndarray:
    """``(...)`` mean magnitude of the third difference over ``T - 3`` steps and joints (units/s^3)."""
    return np.linalg.norm(finite_difference(positions, fps, 3), axis=-1).mean(axis=(-2, -1))


def heading_frame(positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """Positions in the dancer's per-frame heading frame.

    Parameters
    ----------
    positions : ``(..., T, P, 3)`` world positions; joint 0 is the root.
    headings : ``(..., T)`` root heading (radians about +y, 0 = facing +z).

    Returns
    -------
    ``(..., T, P, 3)``: each frame translated so the root is above the origin (its height is
    kept) and turned so the dancer faces +z; +x is the dancer's side.
    """
    shift = positions[..., :1, :].copy()
    shift[..., 1] = 0.0
    unyaw = quat.from_yaw(-np.asarray(headings, dtype=positions.dtype))[..., None, :]
    return quat.rotate(unyaw, positions - shift)


def extent(local_positions: np.ndarray) -> np.ndarray:
    """``(...)`` mean over frames of the diagonal of the joints' axis-aligned bounding box.

    ``local_positions``: ``(..., T, P, 3)`` in the heading frame (:func:`heading_frame`), so
    the box is aligned with the dancer, not the room.
    """
    span = local_positions.max(axis=-2) - local_positions.min(axis=-2)
    return np.linalg.norm(span, axis=-1).mean(axis=-1)


def contraction(positions: np.ndarray) -> np.ndarray:
    """``(...)`` mean distance of the joints to their centroid, averaged over frames."""
    centroid = positions.mean(axis=-2, keepdims=True)
    return np.linalg.norm(positions - centroid, axis=-1).mean(axis=(-2, -1))


def root_height(root_y: np.ndarray, floor: np.ndarray | float = 0.0) -> np.ndarray:
    """``(...)`` mean root height above ``floor`` over the frames; ``root_y`` is ``(..., T)``."""
    return root_y.mean(axis=-1) - np.asarray(floor, dtype=root_y.dtype)


def root_travel(root_positions: np.ndarray) -> np.ndarray:
    """``(...)`` horizontal (x, z) path length of the root over ``(..., T, 3)`` positions."""
    step = np.diff(root_positions[..., [0, 2]], axis=-2)
    return np.linalg.norm(step, axis=-1).sum(axis=-1)


def root_turn(headings: np.ndarray) -> np.ndarray:
    """``(...)`` total absolute heading change (radians) over ``(..., T)`` headings.

    Each step is wrapped to ``(-pi, pi]``, so a half-turn per frame is the most one step adds.
    """
    d = np.diff(np.asarray(headings), axis=-1)
    return np.abs((d + np.pi) % (2 * np.pi) - np.pi).sum(axis=-1)


def limb_energy(positions: np.ndarray, fps: float, joints: np.ndarray) -> np.ndarray:
    """``(...)`` mean squared speed of the given joints over the ``T - 1`` steps ((units/s)^2)."""
    return np.square(joint_speed(positions[..., np.asarray(joints), :], fps)).mean(axis=(-2, -1))


def symmetry(local_positions: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """``(...)`` mean distance of each joint to the mirror image of its counterpart.

    ``local_positions`` ``(..., T, P, 3)`` are in the heading frame; the mirror is the
    dancer's sagittal plane ``x = 0`` (x -> -x). ``mirror`` ``(P,)`` gives each joint's
    counterpart (itself if unpaired, so a centre joint off the plane counts too). 0 for a
    pose whose left side mirrors its right.
    """
    img = local_positions[..., np.asarray(mirror), :] * np.array([-1.0, 1.0, 1.0], local_positions.dtype)
    return np.linalg.norm(local_positions - img, axis=-1).mean(axis=(-2, -1))


# ----------------------------------------------------------------------------------------
# All descriptors at once
# ----------------------------------------------------------------------------------------

def descriptors_from_positions(
    positions: np.ndarray,
    headings: np.ndarray,
    fps: float,
    parts: BodyParts,
    floor: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Every descriptor of :data:`~corpus.catalog.DESCRIPTOR_NAMES` for ``N`` grains.

    Parameters
    ----------
    positions : ``(N, L, P, 3)`` world positions (file units) of the body joints
        ``parts.joints`` (the root first), in any fixed world frame.
    headings : ``(N, L)`` root heading per frame, radians about +y.
    fps : frames per second.
    parts : :class:`BodyParts` (its ``height`` converts file units to heights).
    floor : scalar or ``(N,)`` floor height (file units) that ``root_height`` is measured from.

    Returns
    -------
    ``(N, K)`` float32, columns in :data:`DESCRIPTOR_NAMES` order, units in
    :data:`DESCRIPTOR_UNITS`.
    """
    if positions.ndim != 4 or positions.shape[-1] != 3:
        raise ValueError(f"positions must be (N, L, P, 3), got {positions.shape}")
    if positions.shape[1] < MIN_GRAIN_LENGTH:
        raise ValueError(f"descriptors need grains of at least {MIN_GRAIN_LENGTH} frames (jerk is a third "
                         f"difference), got {positions.shape[1]}")
    p = np.asarray(positions, dtype=np.float64) / parts.height
    local = heading_frame(p, headings)
    floor = np.asarray(floor, dtype=np.float64) / parts.height
    cols = {
        "speed_mean": mean_speed(p, fps),
        "speed_peak": peak_speed(p, fps),
        "accel_mean": mean_acceleration(p, fps),
        "jerk_mean": mean_jerk(p, fps),
        "extent": extent(local),
        "contraction": contraction(p),
        "root_height": root_height(p[..., 0, 1], floor),
        "root_travel": root_travel(p[..., 0, :]),
        "root_turn": root_turn(headings),
        "energy_arms": limb_energy(p, fps, parts.arms),
        "energy_legs": limb_energy(p, fps, parts.legs),
        "energy_torso": limb_energy(p, fps, parts.torso),
        "symmetry": symmetry(local, parts.mirror),
    }
    return np.stack([cols[n] for n in DESCRIPTOR_NAMES], axis=-1).astype(np.float32)


def grain_positions(grains: Grains, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions of grains, each placed at the origin facing +z at its first frame.

    Returns
    -------
    positions : ``(N, L, J, 3)`` float64, file units. The root height is ``root_height`` frame
        by frame; the horizontal path and heading are integrated from the velocities.
    headings : ``(N, L)`` float64 radians.
    """
    root, headings = integrate_root(grains.root_velocity, grains.yaw_rate, grains.fps)
    root[..., 1] = grains.root_height
    rot = np.asarray(grains.rotations, dtype=np.float64).copy()
    rot[:, :, 0] = quat.multiply(quat.from_yaw(headings), rot[:, :, 0])
    pos, _ = forward_kinematics(skeleton.parents, rot, skeleton.offsets.astype(np.float64), root)
    return pos, headings


def grain_descriptors(
    grains: Grains,
    skeleton: Skeleton,
    parts: BodyParts | None = None,
    floor: float = 0.0,
    batch_size: int = 2048,
) -> np.ndarray:
    """``(N, K)`` float32 descriptors of any grains (e.g. decoded ones), batch by batch.

    ``floor`` (file units) is the height ``root_height`` is measured from; ``parts``
    defaults to :func:`body_parts` over every joint.
    """
    parts = body_parts(skeleton) if parts is None else parts
    out = np.zeros((len(grains), len(DESCRIPTOR_NAMES)), dtype=np.float32)
    for i in range(0, len(grains), batch_size):
        sl = slice(i, i + batch_size)
        sub = Grains(grains.rotations[sl], grains.root_height[sl], grains.root_velocity[sl],
                     grains.yaw_rate[sl], grains.starts[sl], grains.fps)
        pos, head = grain_positions(sub, skeleton)
        out[sl] = descriptors_from_positions(pos[:, :, parts.joints], head, grains.fps, parts, floor)
    return out


def take_floor(motion: Motion) -> float:
    """Floor height of a recording (file units): the lowest any joint or end site gets."""
    pos, g = _fk64(motion)
    ends = end_site_positions(motion.skeleton, pos, g)
    return float(min(pos[..., 1].min(), ends[..., 1].min() if ends.size else np.inf))


def take_descriptors(
    motion: Motion,
    starts: np.ndarray,
    length: int,
    parts: BodyParts | None = None,
    floor: float | None = None,
) -> np.ndarray:
    """``(N, K)`` float32 descriptors of the grains ``motion[s : s + length]`` for ``s`` in ``starts``.

    Forward kinematics runs once over the take; each grain is a window of it. ``floor``
    defaults to :func:`take_floor` of the motion. Equal to :func:`grain_descriptors` of the
    same grains cut with :func:`corpus.grains.cut_grains` (to float rounding).
    """
    parts = body_parts(motion.skeleton) if parts is None else parts
    floor = take_floor(motion) if floor is None else floor
    starts = np.asarray(starts, dtype=np.int64)
    if starts.size == 0:
        return np.zeros((0, len(DESCRIPTOR_NAMES)), dtype=np.float32)
    if starts.min() < 0 or starts.max() + length > motion.num_frames:
        raise ValueError(f"grains of {length} frames at starts {starts.min()}..{starts.max()} do not fit "
                         f"a take of {motion.num_frames} frames")
    pos, _ = _fk64(motion)
    heading = quat.yaw(motion.rotations[:, 0].astype(np.float64))
    idx = starts[:, None] + np.arange(length)
    return descriptors_from_positions(pos[:, parts.joints][idx], heading[idx], motion.fps, parts, floor)


def _fk64(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World positions and rotations of a motion, computed in float64."""
    t = motion.translations if motion.translations is not None else motion.skeleton.offsets
    return forward_kinematics(motion.skeleton.parents, motion.rotations.astype(np.float64),
                              np.asarray(t, np.float64), motion.root_positions.astype(np.float64))
