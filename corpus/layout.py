"""Foreign BVH layouts: what a corpus accepts, and the exact rewrites that make a file acceptable.

A corpus stores per frame the rotation of every joint and the motion of the root; the
skeleton's rest pose is what its figure height (the unit of every descriptor) is measured
on. Exported files often differ in three ways, each handled here the same way for
``gdance corpus build``, ``corpus add`` and ``gdance train`` (:func:`corpus_motion`):

* **Position channels on every joint** (Bandai-Namco, some MotionBuilder exports) that only
  repeat the joint's ``OFFSET``: a joint whose translation stays within
  :data:`STATIC_TRANSLATION_RTOL` x its bone's length of its offset on every frame is read
  as a rotation-only joint (:func:`static_translation_joints`), with a note. (A bone's
  length is its offset's norm, at least :data:`MIN_BONE_FRACTION` of the skeleton's longest
  bone, so that a zero-length bone tolerates the same noise as a short one.)
* **A joint other than the root whose position moves** (the hips under a static
  ``joint_Root``): the file is refused with the command that fixes it,
  ``gdance convert --root JOINT`` (:func:`reroot`), which makes that joint the root; nothing
  is dropped silently.
* **A rest pose that is not upright** (the figure lies along X when every rotation is
  zero): the animated frames say which way is up (:func:`frames_up_axis`: the world axis
  along which the figure is tallest, median over frames) and which axis of the rest pose
  points up while the figure dances (:func:`rest_up_direction`); the whole rest pose is then
  turned upright by one rotation (:func:`rotate_rest`), exactly: every frame's joint
  positions are unchanged, only the rest pose the rotations refer to turns. The figure
  height is then that of an upright rest pose. A world whose up axis is not Y is refused.

Every rewrite is vectorized over frames and joints and leaves world joint positions
unchanged (to float32 rounding), except :func:`drop_translations`, which discards what the
user asks it to.
"""

from __future__ import annotations

import numpy as np

from . import quat
from .errors import CorpusError
from .fk import end_site_positions, figure_height, forward_kinematics
from .motion import EndSite, Motion, Skeleton

__all__ = ["STATIC_TRANSLATION_RTOL", "MIN_BONE_FRACTION", "AXES", "bone_tolerances", "translation_deviation",
           "static_translation_joints", "moving_translation_joints", "drop_translations", "reroot",
           "frames_up_axis", "frames_height", "rest_up_direction", "upright_rotation", "rotate_rest",
           "corpus_motion", "layout_notes"]

#: A non-root joint's position channels that stay within this fraction of its bone's length
#: of its OFFSET on every frame only repeat the offset (measured: the Bandai-Namco files
#: carry 8.7e-6 cm of noise on bones of 5 to 45 cm, 1e-7 to 2e-6 of their length).
STATIC_TRANSLATION_RTOL = 1e-3
#: The shortest bone length the tolerance is measured on, as a fraction of the longest bone.
MIN_BONE_FRACTION = 1e-2
#: Axis names by index.
AXES = "XYZ"
#: Frames whose joints the up-axis and height estimates look at, at most (evenly spaced).
_SAMPLE_FRAMES = 600


def bone_tolerances(skeleton: Skeleton, rtol: float = STATIC_TRANSLATION_RTOL) -> np.ndarray:
    """``(J,)`` largest deviation (file units) of a joint's translation from its OFFSET that
    still counts as "only repeats the offset": ``rtol x max(|offset|, MIN_BONE_FRACTION x
    longest bone)``."""
    length = np.linalg.norm(skeleton.offsets.astype(np.float64), axis=1)
    longest = float(length[1:].max()) if skeleton.num_joints > 1 else 0.0
    return rtol * np.maximum(length, MIN_BONE_FRACTION * longest)


def _position_channel_joints(skeleton: Skeleton) -> np.ndarray:
    return np.array([j for j in range(1, skeleton.num_joints) if skeleton.has_position_channels(j)], np.int64)


def translation_deviation(motion: Motion) -> np.ndarray:
    """``(J,)`` largest distance (file units) over all frames between each joint's translation
    and its OFFSET; 0 for the root and for joints without position channels."""
    dev = np.zeros(motion.skeleton.num_joints)
    if motion.translations is None or motion.num_frames == 0:
        return dev
    js = _position_channel_joints(motion.skeleton)
    if js.size:
        d = motion.translations[:, js].astype(np.float64) - motion.skeleton.offsets[js].astype(np.float64)
        dev[js] = np.sqrt((d * d).sum(-1)).max(axis=0)
    return dev


def static_translation_joints(motion: Motion, rtol: float = STATIC_TRANSLATION_RTOL) -> np.ndarray:
    """Non-root joints with position channels that only repeat their OFFSET (within
    :func:`bone_tolerances`), as sorted indices."""
    js = _position_channel_joints(motion.skeleton)
    if not js.size:
        return js
    dev = translation_deviation(motion)
    return js[dev[js] <= bone_tolerances(motion.skeleton, rtol)[js]]


def moving_translation_joints(motion: Motion, rtol: float = STATIC_TRANSLATION_RTOL) -> np.ndarray:
    """Non-root joints whose position channels move beyond :func:`bone_tolerances`, sorted."""
    js = _position_channel_joints(motion.skeleton)
    return np.setdiff1d(js, static_translation_joints(motion, rtol)).astype(np.int64)


def drop_translations(motion: Motion, joints: np.ndarray | list[int] | None = None) -> Motion:
    """``motion`` without the position channels of ``joints`` (default: every non-root joint).

    Their translations become their OFFSETs (what a rotation-only joint has); the root keeps
    its position channels. ``translations`` is ``None`` once no non-root joint has position
    channels left.
    """
    sk = motion.skeleton
    drop = set(range(1, sk.num_joints) if joints is None else (int(j) for j in joints if int(j) != 0))
    channels = tuple(tuple(c for c in ch if not c.endswith("position")) if j in drop else ch
                     for j, ch in enumerate(sk.channels))
    skel = sk.with_channels(channels)
    trans = None
    if motion.translations is not None and any(skel.has_position_channels(j) for j in range(1, sk.num_joints)):
        trans = motion.translations.copy()
        idx = np.array(sorted(drop), np.int64)
        if idx.size:
            trans[:, idx] = sk.offsets[idx]
    return motion.copy(skeleton=skel, translations=trans)


def reroot(motion: Motion, joint: str) -> Motion:
    """``motion`` with joint ``joint`` as its root: that joint and the joints below it, the
    new root's world position and rotation on every frame taken from forward kinematics.

    Joints not below ``joint`` (a static ``joint_Root`` above the hips) are dropped. The new
    root gets the position channels ``Xposition Yposition Zposition`` before its rotation
    channels (``Zrotation Yrotation Xrotation`` when it had none); its OFFSET is its rest
    position. World positions of the joints kept are unchanged.
    """
    sk = motion.skeleton
    try:
        k = sk.index(joint)
    except KeyError:
        raise CorpusError(f"no joint named {joint!r} (the joints are {', '.join(sk.names)})") from None
    if k == 0:
        return motion.copy()
    keep = np.zeros(sk.num_joints, bool)
    keep[k] = True
    for j in range(k + 1, sk.num_joints):  # topological order: parents come first
        keep[j] = keep[sk.parents[j]]
    idx = np.nonzero(keep)[0]
    new_of = np.full(sk.num_joints, -1, np.int64)
    new_of[idx] = np.arange(idx.size)
    t = motion.local_translations()
    pos, world = forward_kinematics(sk.parents, motion.rotations.astype(np.float64), t.astype(np.float64),
                                    motion.root_positions.astype(np.float64))
    rest, _ = forward_kinematics(sk.parents, quat.identity((sk.num_joints,), np.float64),
                                 sk.offsets.astype(np.float64))
    parents = np.where(idx == k, -1, new_of[sk.parents[idx]])
    offsets = sk.offsets[idx].copy()
    offsets[0] = rest[k]
    rot_ch = tuple(c for c in sk.channels[k] if c.endswith("rotation")) or ("Zrotation", "Yrotation", "Xrotation")
    channels = (("Xposition", "Yposition", "Zposition") + rot_ch,) + tuple(sk.channels[j] for j in idx[1:])
    ends = tuple(EndSite(int(new_of[e.parent]), e.offset) for e in sk.end_sites if keep[e.parent])
    skel = Skeleton(tuple(sk.names[j] for j in idx), parents, offsets, channels, ends)
    rotations = motion.rotations[:, idx].copy()
    rotations[:, 0] = world[:, k]
    trans = None
    if any(skel.has_position_channels(j) for j in range(1, skel.num_joints)):
        trans = t[:, idx].copy()
        trans[:, 0] = pos[:, k]
    return Motion(skel, motion.fps, pos[:, k].astype(np.float32), quat.make_continuous(rotations, axis=0),
                  trans, name=motion.name, meta=dict(motion.meta))


def _sampled_positions(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World positions of joints and end sites ``(S, P, 3)`` and root rotations ``(S, 4)`` of
    up to :data:`_SAMPLE_FRAMES` evenly spaced frames."""
    f = motion.num_frames
    sel = np.unique(np.linspace(0, max(f - 1, 0), min(f, _SAMPLE_FRAMES)).round().astype(np.int64))
    sk = motion.skeleton
    t = motion.local_translations()[sel].astype(np.float64)
    pos, world = forward_kinematics(sk.parents, motion.rotations[sel].astype(np.float64), t,
                                    motion.root_positions[sel].astype(np.float64))
    pts = np.concatenate([pos, end_site_positions(sk, pos, world)], axis=1)
    return pts, world[:, 0]


def frames_up_axis(motion: Motion) -> int:
    """The world up axis of the animated frames (0, 1, 2 for X, Y, Z): the axis along which
    the figure (joints and end sites) is tallest, median over frames. A standing or dancing
    figure is taller than it is wide or deep on most frames, whatever its rest pose."""
    pts, _ = _sampled_positions(motion)
    extent = np.median(pts.max(axis=1) - pts.min(axis=1), axis=0)
    return int(np.argmax(extent))


def frames_height(motion: Motion, up_axis: int | None = None) -> float:
    """The figure's height in its animated frames (file units): the median over frames of
    its extent along ``up_axis`` (default :func:`frames_up_axis`)."""
    pts, _ = _sampled_positions(motion)
    axis = frames_up_axis(motion) if up_axis is None else int(up_axis)
    return float(np.median(pts[..., axis].max(axis=1) - pts[..., axis].min(axis=1)))


def rest_up_direction(motion: Motion, up_axis: int = 1) -> np.ndarray:
    """``(3,)``: the axis of the rest pose (``+-X``, ``+-Y`` or ``+-Z``, a unit vector) that
    points up while the figure dances: the world up axis seen from the root joint, averaged
    over frames and rounded to the nearest axis. ``(0, 1, 0)`` for an upright rest pose."""
    _, root = _sampled_positions(motion)
    up = np.zeros(3)
    up[up_axis] = 1.0
    local = quat.rotate(quat.conjugate(root), up).mean(axis=0)
    a = int(np.argmax(np.abs(local)))
    out = np.zeros(3)
    out[a] = 1.0 if local[a] >= 0 else -1.0
    return out


def upright_rotation(direction: np.ndarray) -> np.ndarray:
    """``(4,)`` float64 quaternion of the quarter or half turn taking the unit axis vector
    ``direction`` to ``+Y`` (the identity for ``+Y``)."""
    d = np.asarray(direction, np.float64)
    y = np.array([0.0, 1.0, 0.0])
    if np.allclose(d, y):
        return quat.identity((), np.float64)
    if np.allclose(d, -y):
        return quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi)
    axis = np.cross(d, y)
    return quat.from_axis_angle(axis / np.linalg.norm(axis), np.pi / 2)


def rotate_rest(motion: Motion, r: np.ndarray) -> Motion:
    """``motion`` with its rest pose turned by the rotation ``r`` ``(4,)``, every frame's
    joint positions unchanged.

    Offsets and end sites become ``r o``; non-root rotations ``r q r^-1``; the root's
    ``q r^-1``; animated non-root translations ``r t``. (Forward kinematics then gives every
    joint's world rotation times ``r^-1`` and the same world positions.)
    """
    sk = motion.skeleton
    r = np.asarray(r, np.float64)
    ri = quat.conjugate(r)
    offsets = sk.offsets.astype(np.float64).copy()
    offsets[1:] = quat.rotate(r, offsets[1:])
    ends = tuple(EndSite(e.parent, tuple(float(v) for v in np.float32(quat.rotate(r, np.asarray(e.offset, np.float64)))))
                 for e in sk.end_sites)
    skel = Skeleton(sk.names, sk.parents, offsets.astype(np.float32), sk.channels, ends)
    q = motion.rotations.astype(np.float64)
    out = np.empty_like(q)
    out[:, 0] = quat.multiply(q[:, 0], ri)
    if sk.num_joints > 1:
        out[:, 1:] = quat.multiply(quat.multiply(r, q[:, 1:]), ri)
    trans = None
    if motion.translations is not None:
        trans = motion.translations.astype(np.float64).copy()
        trans[:, 1:] = quat.rotate(r, trans[:, 1:])
        trans[:, 0] = motion.root_positions
    return Motion(skel, motion.fps, motion.root_positions.copy(), quat.make_continuous(out.astype(np.float32), axis=0),
                  None if trans is None else trans.astype(np.float32), name=motion.name, meta=dict(motion.meta))


def _fmt_direction(d: np.ndarray) -> str:
    a = int(np.argmax(np.abs(d)))
    return ("+" if d[a] > 0 else "-") + AXES[a]


def _file_name(source: str | None) -> str:
    """The file a hint names: its base name, quoted when it has spaces; ``FILE`` without one."""
    if not source:
        return "FILE"
    name = source.replace("\\", "/").rsplit("/", 1)[-1]
    return f"'{name}'" if " " in name else name


def layout_notes(motion: Motion, source: str | None = None) -> dict:
    """What :func:`corpus_motion` would do with ``motion``, for ``gdance inspect``.

    Returns a dict: ``static_translation_joints`` and ``moving_translation_joints`` (names),
    ``up_axis`` (``"X"``, ``"Y"`` or ``"Z"``, from the frames), ``frames_height`` (file units),
    ``rest_up`` (the rest pose's axis that points up, e.g. ``"+Y"``) and ``notes`` (one line
    each; ``source``, the file's path, is named in the command a note suggests).
    """
    sk = motion.skeleton
    static = static_translation_joints(motion)
    moving = moving_translation_joints(motion)
    flat = drop_translations(motion, static) if static.size else motion
    notes = _translation_notes(motion, static, moving, source)
    up = frames_up_axis(flat) if motion.num_frames else 1
    rest_up = rest_up_direction(flat, up) if motion.num_frames and not moving.size else np.array([0.0, 1.0, 0.0])
    if up != 1:
        notes.append(f"the figure stands along {AXES[up]} in its frames: a corpus needs Y up")
    elif rest_up[1] != 1.0:
        notes.append(f"rest pose is not upright (its {_fmt_direction(rest_up)} points up while dancing): "
                     "a corpus turns it upright, every frame unchanged")
    return {"static_translation_joints": [sk.names[j] for j in static],
            "moving_translation_joints": [sk.names[j] for j in moving],
            "up_axis": AXES[up], "frames_height": frames_height(flat, up) if motion.num_frames else 0.0,
            "rest_up": _fmt_direction(rest_up), "notes": notes}


def _translation_notes(motion: Motion, static: np.ndarray, moving: np.ndarray, source: str | None = None
                       ) -> list[str]:
    sk = motion.skeleton
    notes = []
    if static.size:
        notes.append(f"{static.size} joint(s) have position channels that only repeat their OFFSET (within "
                     f"{STATIC_TRANSLATION_RTOL:g} x bone length): read as rotation-only joints")
    if moving.size:
        dev = translation_deviation(motion)
        j = int(moving[np.argmax(dev[moving])])
        others = f" and {moving.size - 1} more" if moving.size > 1 else ""
        notes.append(f"joint {sk.names[j]!r}{others} moves by its position channels (up to {dev[j]:.4g} file units "
                     f"from its OFFSET); a corpus stores rotations and root motion only: make it the root with "
                     f"'gdance convert {_file_name(source)} OUT.bvh --root {sk.names[j]}'")
    return notes


def corpus_motion(motion: Motion, source: str | None = None) -> tuple[Motion, list[str]]:
    """``motion`` as a corpus and training take it: rotation-only joints, an upright rest pose.

    The one check ``corpus build``, ``corpus add`` and ``train`` share (module doc). Returns
    the motion (``motion`` itself when nothing changes) and the notes of what changed, one
    line each. Raises :class:`CorpusError` (with ``source`` as its path) for a non-root joint
    whose position moves or a world whose up axis is not Y.
    """
    static = static_translation_joints(motion)
    moving = moving_translation_joints(motion)
    notes = _translation_notes(motion, static, moving, source)
    if moving.size:
        raise CorpusError(notes[-1], path=source)
    if static.size:
        motion = drop_translations(motion, static)
    if motion.num_frames < 2:
        return motion, notes
    up = frames_up_axis(motion)
    if up != 1:
        raise CorpusError(f"the figure stands along {AXES[up]} in its frames; the corpus needs Y up "
                          "(export the recording Y-up)", path=source)
    d = rest_up_direction(motion, up)
    if d[1] != 1.0:
        before = figure_height(motion.skeleton)
        motion = rotate_rest(motion, upright_rotation(d))
        notes.append(f"rest pose is not upright (its {_fmt_direction(d)} points up while dancing): turned upright, "
                     f"every frame unchanged (figure height {before:.4g} -> {figure_height(motion.skeleton):.4g})")
    return motion, notes

