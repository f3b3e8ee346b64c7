"""Make ``bandai_style.bvh``: a CMU salsa take written in the Bandai-Namco research layout.

The Bandai-Namco research motion set (and other exporters) write BVH files that differ from
the CMU takes in every way a corpus build cares about. This script takes five seconds of the
follow dancer of ``tests/data/cmu_salsa/61_01_scaled.bvh`` and rewrites them in that layout,
keeping every frame's world joint positions (centimetres instead of the take's units):

* a static ``joint_Root`` at the origin above ``Hips``, whose position channels carry the
  hip motion (the take's root);
* 6 channels on every joint (``Xposition Yposition Zposition Zrotation Yrotation
  Xrotation``); every joint below the hips writes its OFFSET in its position channels plus
  seeded Gaussian noise of 1e-5 file units;
* centimetres (offsets and positions x 100), 30 fps (SLERP-resampled from 60);
* Bandai-like joint names (``Hips``, ``Spine``, ``Chest``, ``Neck``, ``Head``,
  ``Shoulder_L``, ``UpperArm_L``, ``LowerArm_L``, ``Hand_L``, ``UpperLeg_L``, ...), 22
  joints: the CMU fingers and eyes are left out (the hands and head end in End Sites);
* a rest pose lying along +X: the whole rest pose turned by one rotation (up -> +X,
  left-right -> +Z) and every rotation changed to match (:func:`corpus.layout.rotate_rest`),
  so that every frame's joint positions are those of the take; with all rotations zero the
  figure lies on its side, as in files whose rest pose is not upright.

Run from the repository root: ``python tests/data/foreign/make_bandai_style.py``. The output
is deterministic (seeded noise, fixed formatting).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))  # the repository root, when run as a script
from corpus import quat, read_bvh, write_bvh  # noqa: E402
from corpus.layout import rotate_rest  # noqa: E402
from corpus.motion import EndSite, Motion, Skeleton  # noqa: E402
from corpus.resample import resample  # noqa: E402

HERE = Path(__file__).resolve().parent
SOURCE = HERE.parent / "cmu_salsa" / "61_01_scaled.bvh"
OUTPUT = HERE / "bandai_style.bvh"
START_S, SECONDS, FPS, CM, NOISE = 10.0, 5.0, 30.0, 100.0, 1e-5
#: CMU joint -> Bandai-like name, in hierarchy order (parents before children).
NAMES = {
    "hip": "Hips", "abdomen": "Spine", "chest": "Chest", "neck": "Neck", "head": "Head",
    "lCollar": "Shoulder_L", "lShldr": "UpperArm_L", "lForeArm": "LowerArm_L", "lHand": "Hand_L",
    "rCollar": "Shoulder_R", "rShldr": "UpperArm_R", "rForeArm": "LowerArm_R", "rHand": "Hand_R",
    "lButtock": "Hip_L", "lThigh": "UpperLeg_L", "lShin": "LowerLeg_L", "lFoot": "Foot_L",
    "rButtock": "Hip_R", "rThigh": "UpperLeg_R", "rShin": "LowerLeg_R", "rFoot": "Foot_R",
}
SIX = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")


def bandai_style(take: Motion) -> Motion:
    sk = take.skeleton
    kept = [j for j in range(sk.num_joints) if sk.names[j] in NAMES]
    new_of = {j: i + 1 for i, j in enumerate(kept)}  # index 0 is joint_Root
    parents = [-1] + [0 if sk.parents[j] < 0 else new_of[int(sk.parents[j])] for j in kept]
    offsets = np.zeros((len(kept) + 1, 3), np.float32)
    offsets[1:] = sk.offsets[kept] * CM
    offsets[1] = np.round(take.root_positions[0] * CM, 4)  # the hips' rest position above joint_Root
    ends = [EndSite(new_of[e.parent], tuple(float(v) * CM for v in e.offset)) for e in sk.end_sites
            if e.parent in new_of]
    for cmu, child in (("head", "leftEye"), ("lHand", "lMid1"), ("rHand", "rMid1")):  # their children are left out
        o = sk.offsets[sk.index(child)] * CM
        ends.append(EndSite(new_of[sk.index(cmu)], (0.0 if cmu == "head" else float(o[0]), float(o[1]), float(o[2]))))
    ends.sort(key=lambda e: e.parent)
    skel = Skeleton(("joint_Root",) + tuple(NAMES[sk.names[j]] for j in kept), np.array(parents), offsets,
                    (SIX,) * (len(kept) + 1), tuple(ends))
    f = take.num_frames
    rot = np.empty((f, skel.num_joints, 4), np.float32)
    rot[:, 0] = quat.identity()
    rot[:, 1:] = take.rotations[:, kept]
    trans = np.broadcast_to(offsets, (f,) + offsets.shape).astype(np.float64).copy()
    trans[:, 1] = take.root_positions * CM
    return Motion(skel, take.fps, np.zeros((f, 3), np.float32), rot, trans.astype(np.float32), name="bandai_style")


def main() -> None:
    take = read_bvh(SOURCE, fps=60.0)
    a = int(START_S * 60)
    take = take.slice(a, a + int(SECONDS * 60) + 1)
    # Rest pose along +X: up (+Y) -> +X, left-right (+X) -> +Z, forward (+Z) -> +Y: the
    # rotation by -120 degrees about (1, 1, 1), applied below joint_Root (which stays still).
    r = quat.from_axis_angle(np.ones(3) / np.sqrt(3.0), np.array(-2 * np.pi / 3))
    take = rotate_rest(take, r)
    sk = take.skeleton
    # Offsets to 1e-6 (the turn leaves 1e-16 residues where a coordinate was 0).
    ends = tuple(EndSite(e.parent, tuple(round(v, 6) for v in e.offset)) for e in sk.end_sites)
    take = take.copy(skeleton=Skeleton(sk.names, sk.parents, np.round(sk.offsets, 6), sk.channels, ends))
    m = resample(bandai_style(take), FPS)
    rng = np.random.default_rng(20261221)
    trans = m.local_translations().astype(np.float64)
    below = np.arange(2, m.skeleton.num_joints)
    trans[:, below] = m.skeleton.offsets[below] + rng.normal(0.0, NOISE, (m.num_frames, below.size, 3))
    m = m.copy(translations=trans.astype(np.float32))
    write_bvh(m, OUTPUT)
    print(f"wrote {OUTPUT.name}: {m.skeleton.num_joints} joints, {m.num_frames} frames at {m.fps:g} fps, "
          f"{OUTPUT.stat().st_size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
