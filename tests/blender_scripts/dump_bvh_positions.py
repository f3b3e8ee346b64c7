"""Blender-side half of the Blender integration tests (run by tests/test_blender.py).

Usage::

    blender -b --factory-startup --python dump_bvh_positions.py -- JOB.json

``JOB.json`` is ``{"files": [BVH paths], "out": directory}``. Every file is imported with
Blender's own BVH importer exactly as a user would (``global_scale=1``,
``rotate_mode='NATIVE'``, ``update_scene_fps=True``, default Y-up to Z-up axes
``axis_forward='-Z', axis_up='Y'``) into an emptied scene; every keyed frame is evaluated
with ``scene.frame_set`` and the world position (``matrix_world @ pose_bone.head`` and
``.tail``) of every bone is written as raw little-endian float32 (Blender's own precision)
to ``out/K.f32``, shape (frames, bones, head/tail, xyz), K being the file's index in the
job. ``out/result.json`` records per file the bone names, the frame range and keyframe
counts of the action, the scene frame rate the importer set (``render.fps``,
``render.fps_base``), and once the axis-conversion matrix, so that pytest (which has numpy;
Blender's Python does not) can compare.

Runs inside Blender's Python, so it uses only the standard library and bpy.
"""

import builtins
import json
import os
import sys
from array import array

import bpy
from bpy_extras.io_utils import axis_conversion

_open = builtins.open


def _open_without_u(file, mode="r", *args, **kwargs):
    # Debian's Blender 3.4 importer calls open(path, 'rU'); Python 3.11 removed 'U'
    # (universal newlines are the default in text mode anyway).
    if isinstance(mode, str) and "U" in mode:
        mode = mode.replace("U", "") or "r"
    return _open(file, mode, *args, **kwargs)


def _clear_scene():
    for ob in list(bpy.data.objects):
        bpy.data.objects.remove(ob, do_unlink=True)
    for act in list(bpy.data.actions):
        bpy.data.actions.remove(act)
    for arm in list(bpy.data.armatures):
        bpy.data.armatures.remove(arm)


def dump(path, out_path):
    scene = bpy.context.scene
    _clear_scene()
    builtins.open = _open_without_u
    try:
        res = bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, rotate_mode="NATIVE",
                                      update_scene_fps=True, update_scene_duration=True,
                                      axis_forward="-Z", axis_up="Y")
    finally:
        builtins.open = _open
    if "FINISHED" not in res:
        raise RuntimeError("import failed: %r" % (res,))
    arm = [ob for ob in scene.objects if ob.type == "ARMATURE"][0]
    action = arm.animation_data.action
    f0, f1 = (int(round(v)) for v in action.frame_range)
    keys = sorted({len(fc.keyframe_points) for fc in action.fcurves})
    mw = arm.matrix_world
    bones = list(arm.pose.bones)
    buf = array("f")
    for f in range(f0, f0 + max(keys, default=0)):  # every keyed frame
        scene.frame_set(f)
        for pb in bones:
            buf.extend(mw @ pb.head)
            buf.extend(mw @ pb.tail)
    if sys.byteorder != "little":
        buf.byteswap()
    with _open(out_path, "wb") as fh:
        buf.tofile(fh)
    return {
        "path": path,
        "data": os.path.basename(out_path),
        "bones": [pb.name for pb in bones],
        "frame_start": f0,
        "frame_end": f1,
        "keyframe_counts": keys,
        "scene_fps": scene.render.fps,
        "scene_fps_base": scene.render.fps_base,
        "scene_frame_end": scene.frame_end,
        "rotation_modes": sorted({pb.rotation_mode for pb in bones}),
        "matrix_world_is_identity": all(abs(mw[i][j] - (i == j)) < 1e-12 for i in range(4) for j in range(4)),
    }


def main():
    job_path = sys.argv[sys.argv.index("--") + 1]
    with _open(job_path) as fh:
        job = json.load(fh)
    conv = axis_conversion(from_forward="-Z", from_up="Y")
    results = []
    for k, path in enumerate(job["files"]):
        results.append(dump(path, os.path.join(job["out"], "%d.f32" % k)))
    with _open(os.path.join(job["out"], "result.json"), "w") as fh:
        json.dump({"files": results, "axis_conversion": [list(row) for row in conv],
                   "blender_version": bpy.app.version_string}, fh)


try:
    main()
except Exception as exc:  # make Blender exit non-zero (it exits 0 after a failing --python script)
    import traceback

    traceback.print_exc()
    sys.stderr.flush()
    os._exit(1)
sys.stdout.flush()
os._exit(0)
