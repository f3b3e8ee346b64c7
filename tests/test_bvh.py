"""BVH reading and writing: real files, handwritten edge cases, round trips, error messages."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest

from corpus import BVHError, figure_height, fk_motion, format_bvh, parse_bvh, quat, read_bvh, write_bvh
from corpus.bvh import motion_channels
from corpus.motion import EndSite

# Every Euler order once, End Sites (one named), a joint without channels, angles far beyond
# +-180 degrees, tabs, trailing spaces, a blank line inside MOTION, a name with a space.
MIXED = """HIERARCHY
ROOT Hips
{
\tOFFSET 0.0 0.0 0.0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Chest
\t{
\t\tOFFSET 0.0 10.5 0.25
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tJOINT Left Arm
\t\t{
\t\t\tOFFSET 4.0 2.0 0.0
\t\t\tCHANNELS 3 Xrotation Zrotation Yrotation
\t\t\tJOINT LeftHand
\t\t\t{
\t\t\t\tOFFSET 5.0 0.0 0.0
\t\t\t\tCHANNELS 3 Yrotation Xrotation Zrotation
\t\t\t\tEnd Site fingertip
\t\t\t\t{
\t\t\t\t\tOFFSET 2.0 0.0 0.0
\t\t\t\t}
\t\t\t}
\t\t}
\t\tJOINT Neck
\t\t{
\t\t\tOFFSET 0.0 3.0 0.0
\t\t\tCHANNELS 0
\t\t\tJOINT Head
\t\t\t{
\t\t\t\tOFFSET 0.0 2.5 0.5
\t\t\t\tCHANNELS 3 Yrotation Zrotation Xrotation
\t\t\t\tEnd Site
\t\t\t\t{
\t\t\t\t\tOFFSET 0.0 3.0 0.0
\t\t\t\t}
\t\t\t}
\t\t}
\t}
\tJOINT LeftLeg
\t{
\t\tOFFSET 2.0 -1.0 0.0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0.0 -9.0 0.0
\t\t}
\t}
}
MOTION
Frames: 4
Frame Time: 0.0333333
1.0 20.0 -3.0 150.0 20.0 -150.0   -40.0 50.0 -60.0  70.0 80.0 90.0  5.0 -15.0 25.0  30.0 -45.0 60.0  -20.0 10.0 5.0 \t
1.5 20.5 -2.5 210.0 15.0 -210.0   -40.0 89.5 -60.0  75.0 86.0 95.0  5.0 -15.0 25.0  32.0 -45.0 60.0  -25.0 15.0 5.0

2.0 21.0 -2.0 270.0 10.0 -270.0   -41.0 90.0 -60.0  80.0 92.0 100.0 6.0 -16.0 26.0  34.0 -45.0 60.0  -30.0 20.0 5.0 \t
2.5 21.5 -1.5 330.0 5.0 -330.0  -42.0 90.5 -61.0  85.0 98.0 105.0 7.0 -17.0 27.0  36.0 -45.0 60.0  -35.0 25.0 5.0
"""
MIXED_VALUES = np.loadtxt(io.StringIO(MIXED[MIXED.index("Frame Time"):].split("\n", 1)[1]))

# Bandai-Namco style: every joint has 6 channels; position channels replace OFFSET per frame.
BANDAI = """HIERARCHY
ROOT joint_Root
{
  OFFSET 0.000000 0.000000 0.000000
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Hips
  {
    OFFSET 0.000000 96.000000 0.000000
    CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
    JOINT Spine
    {
      OFFSET 0.000000 8.000000 -1.000000
      CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0.000000 20.000000 0.000000
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.033333
0.0 0.0 0.0 0.0 0.0 0.0 1.0 95.0 2.0 10.0 5.0 -3.0 0.0 8.5 -1.0 20.0 -10.0 4.0
0.5 0.0 1.0 90.0 0.0 0.0 1.5 94.0 2.5 15.0 6.0 -4.0 0.1 8.4 -1.1 25.0 -12.0 5.0
1.0 0.0 2.0 180.0 0.0 0.0 2.0 93.0 3.0 20.0 7.0 -5.0 0.2 8.3 -1.2 30.0 -14.0 6.0
"""

# Fewer than three rotation channels, and no CHANNELS line at all on a joint.
PARTIAL = """HIERARCHY
ROOT base
{
OFFSET 0 0 0
CHANNELS 4 Xposition Zposition Yrotation Xrotation
JOINT arm
{
OFFSET 0 5 0
CHANNELS 1 Zrotation
JOINT wrist
{
OFFSET 0 4 0
End Site
{
OFFSET 0 1 0
}
}
}
}
MOTION
Frames: 3
Frame Time: 0.02
1 2 30 40 15
1 3 100 140 -100
2 3 170 200 -190
"""


def bvh_text_values(text: str) -> np.ndarray:
    """The frame lines of a BVH text as an array (an independent, simple reader)."""
    lines = text.replace("\r", "\n").split("\n")
    i = next(k for k, s in enumerate(lines) if s.strip().lower().startswith("frame time"))
    return np.array([[float(v) for v in s.split()] for s in lines[i + 1:] if s.strip()])


def axis_matrix(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    m = {"X": [[o, z, z], [z, c, -s], [z, s, c]], "Y": [[c, z, s], [z, o, z], [-s, z, c]],
         "Z": [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return np.moveaxis(np.array(m), (0, 1), (-2, -1))


def channel_matrix(chans: tuple[str, ...], vals: np.ndarray) -> np.ndarray:
    """Rotation matrices of one joint's channel values, multiplied in file order."""
    m = np.broadcast_to(np.eye(3), vals.shape[:1] + (3, 3))
    for k, c in enumerate(chans):
        if c.endswith("rotation"):
            m = m @ axis_matrix(c[0], vals[:, k])
    return m


def assert_same_motion(a, b, pos_tol: float = 1e-6) -> None:
    """Same skeleton and, frame by frame, the same rotations and world positions."""
    assert a.skeleton == b.skeleton
    assert a.num_frames == b.num_frames
    assert float(quat.angle_between(a.rotations.astype(np.float64), b.rotations.astype(np.float64)).max()) < 2e-6
    h = figure_height(a.skeleton)
    err = np.abs(fk_motion(a).astype(np.float64) - fk_motion(b)).max() if a.num_frames else 0.0
    assert err <= pos_tol * h, f"world positions differ by {err / h:.2e} of height"


# --- handwritten files ----------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["lf", "crlf", "cr", "bom_lower_keywords"])
def test_mixed_orders_parse_to_the_right_rotations(variant):
    text = MIXED
    if variant == "crlf":
        text = text.replace("\n", "\r\n")
    elif variant == "cr":
        text = text.replace("\n", "\r")
    elif variant == "bom_lower_keywords":
        for w in ("HIERARCHY", "ROOT", "JOINT", "OFFSET", "CHANNELS", "End Site", "MOTION", "Frames:", "Frame Time:",
                  "Zrotation"):
            text = text.replace(w, w.lower())
        text = "\ufeff" + text
    m = parse_bvh(text.encode("utf-8"), fps=None, name="mixed")
    sk = m.skeleton
    assert sk.names == ("Hips", "Chest", "Left_Arm", "LeftHand", "Neck", "Head", "LeftLeg")
    assert sk.parents.tolist() == [-1, 0, 1, 2, 1, 4, 0]
    assert [sk.rotation_order(j) for j in range(7)] == ["ZYX", "XYZ", "XZY", "YXZ", "", "YZX", "ZXY"]
    assert sk.end_sites == (EndSite(3, (2.0, 0.0, 0.0)), EndSite(5, (0.0, 3.0, 0.0)), EndSite(6, (0.0, -9.0, 0.0)))
    np.testing.assert_array_equal(sk.offsets[1], np.float32([0.0, 10.5, 0.25]))
    assert m.fps == pytest.approx(1 / 0.0333333) and m.num_frames == 4
    np.testing.assert_allclose(m.root_positions, MIXED_VALUES[:, :3], atol=1e-6)
    col = 0
    for j, chans in enumerate(sk.channels):
        vals = MIXED_VALUES[:, col: col + len(chans)]
        col += len(chans)
        np.testing.assert_allclose(quat.to_matrix(m.rotations[:, j].astype(np.float64)),
                                   channel_matrix(chans, vals), atol=2e-6, err_msg=sk.names[j])
    # the reader keeps every joint's quaternions in one hemisphere along time
    assert np.all(np.sum(m.rotations[1:] * m.rotations[:-1], axis=-1) >= 0)


def test_mixed_round_trip_keeps_rotations_and_the_unwrapped_angles():
    m = parse_bvh(MIXED)
    text = format_bvh(m)
    m2 = parse_bvh(text)
    assert_same_motion(m, m2)
    written = bvh_text_values(text)
    # Angles continue past +-180 degrees as in the file (root Z: 150 -> 210 -> 270 -> 330),
    # middle angles cross 90 degrees without jumps (Left_Arm: 86 -> 92 -> 98), also through
    # exact gimbal lock (Chest: 89.5 -> 90 -> 90.5, keeping its last angle at -60 there).
    # (1e-3 degrees: next to gimbal lock, float32 rotations split into the two outer angles
    # only to about 1e-7 rad / cos(middle angle).)
    np.testing.assert_allclose(written, MIXED_VALUES, atol=1e-3)
    assert "CHANNELS 0" in text  # Blender's importer needs a CHANNELS line on every joint


def test_bandai_namco_position_channels_replace_offsets():
    m = parse_bvh(BANDAI.replace("\n", "\r\n"))
    vals = bvh_text_values(BANDAI)
    assert m.translations is not None
    np.testing.assert_allclose(m.translations[:, 1], vals[:, 6:9], atol=1e-6)  # Hips positions
    np.testing.assert_allclose(m.translations[:, 2], vals[:, 12:15], atol=1e-6)  # Spine positions
    np.testing.assert_allclose(m.root_positions, vals[:, :3], atol=1e-6)
    # Spine's world position: root (rotated about Z) -> Hips translation -> Spine translation
    pos = fk_motion(m)
    r0 = channel_matrix(("Zrotation", "Yrotation", "Xrotation"), vals[:, 3:6])
    r1 = channel_matrix(("Zrotation", "Yrotation", "Xrotation"), vals[:, 9:12])
    hips = vals[:, :3] + np.einsum("fij,fj->fi", r0, vals[:, 6:9])
    spine = hips + np.einsum("fij,fj->fi", r0 @ r1, vals[:, 12:15])
    np.testing.assert_allclose(pos[:, 1], hips, atol=1e-4)
    np.testing.assert_allclose(pos[:, 2], spine, atol=1e-4)
    m2 = parse_bvh(format_bvh(m))
    assert_same_motion(m, m2)
    np.testing.assert_allclose(m2.translations, m.translations, atol=1e-6)
    np.testing.assert_allclose(bvh_text_values(format_bvh(m)), vals, atol=1e-4)


def test_partial_channels_and_missing_channels_line_round_trip():
    m = parse_bvh(PARTIAL)
    vals = bvh_text_values(PARTIAL)
    assert m.skeleton.channels[2] == ()
    # missing position channels keep the OFFSET value (here Y = 0)
    np.testing.assert_allclose(m.root_positions, np.c_[vals[:, 0], np.zeros(3), vals[:, 1]])
    np.testing.assert_allclose(quat.to_matrix(m.rotations[:, 0].astype(np.float64)),
                               axis_matrix("Y", vals[:, 2]) @ axis_matrix("X", vals[:, 3]), atol=2e-6)
    text = format_bvh(m)
    assert_same_motion(m, parse_bvh(text))
    # the written angles are the file's own (continuous, 140 -> 200 degrees without a jump)
    np.testing.assert_allclose(bvh_text_values(text), vals, atol=1e-4)
    assert text.count("CHANNELS") == 3


def test_blank_lines_and_spacing_in_the_motion_header():
    text = MIXED.replace("MOTION\nFrames: 4\nFrame Time: 0.0333333\n",
                         "MOTION\n\n  frames:4  \n\n\tFRAME   TIME:\t0.0333333 \n\n")
    assert_same_motion(parse_bvh(MIXED), parse_bvh(text))


def test_zero_frames_absurd_frame_times_and_the_fps_override():
    head = MIXED[: MIXED.index("Frames:")]
    line = head.count("\n") + 1
    for frames, frame_time, message, at in [("0", "0.01", "'Frames:' must be at least 1", line),
                                            ("-0", "0.01", "'Frames:' must be at least 1", line),
                                            ("1", "1e-300", "is not a frame rate of 0.01 to 10000 fps", line + 1),
                                            ("1", "1e300", "is not a frame rate of 0.01 to 10000 fps", line + 1),
                                            ("9" * 5000, "0.01", "is more than a BVH file may hold", line)]:
        with pytest.raises(BVHError, match=message) as e:
            parse_bvh(head + f"Frames: {frames}\nFrame Time: {frame_time}\n" + "0 " * 20 + "\n")
        assert e.value.line == at
    with pytest.raises(BVHError, match="between 0.01 and 10000"):
        parse_bvh(MIXED, fps=1e9)
    m = parse_bvh(MIXED, fps=60)
    assert m.fps == 60 and m.meta["header_frame_time"] == pytest.approx(0.0333333)


# --- the writer -----------------------------------------------------------------------------
def test_writer_offsets_frame_time_and_names_read_back_exactly(tmp_path):
    m = parse_bvh(MIXED)
    offsets = m.skeleton.offsets.copy()
    offsets[2] = np.float32([0.1234567, -1e-7, 12345.678])  # not representable in 6 decimals
    sk = type(m.skeleton)(tuple(n if n != "Neck" else "Nacken_ß" for n in m.skeleton.names), m.skeleton.parents,
                          offsets, m.skeleton.channels, m.skeleton.end_sites)
    m = m.copy(skeleton=sk)
    m.fps = 60.0
    path = tmp_path / "out.bvh"
    write_bvh(m, path)
    back = read_bvh(path)
    np.testing.assert_array_equal(back.skeleton.offsets, offsets)
    assert back.skeleton.names == sk.names
    assert abs(back.meta["header_frame_time"] * 60 - 1) < 1e-8  # Blender sets fps_base 1.0 from this
    text = path.read_text("utf-8")
    assert re.search(r"-0\.0+(?![0-9])", text) is None  # no negative zeros
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]  # no temporary left behind


@pytest.mark.parametrize("index", range(12))
def test_real_takes_round_trip(salsa_paths, index):
    path = salsa_paths[index]
    m = read_bvh(path, fps=60)
    text = format_bvh(m)
    back = parse_bvh(text, fps=None)
    assert back.fps == pytest.approx(60, rel=1e-8)
    assert_same_motion(m, back)
    orig = bvh_text_values(path.read_text())
    ours = motion_channels(m)
    assert ours.shape == orig.shape
    np.testing.assert_allclose(ours[:, :3], orig[:, :3], atol=1e-6)  # root position

    def steps(v):  # per frame and joint: length of the Euler-angle step, each angle mod 360
        d = np.radians(np.diff(v[:, 3:], axis=0)).reshape(len(v) - 1, -1, 3)
        return np.sqrt(np.sum((d - 2 * np.pi * np.rint(d / (2 * np.pi))) ** 2, axis=-1))

    # The writer's angles are never less continuous than the source file's, step by step.
    assert np.all(steps(ours) <= steps(orig) + 1e-3)
    # Mostly they are the file's own values, up to whole turns; elsewhere the file took the
    # other Euler solution at a gimbal-lock crossing (both are the same rotations, checked above).
    turns = (ours[:, 3:] - orig[:, 3:]) / 360.0
    assert np.mean(np.abs(turns - np.rint(turns)) * 360 < 2e-3) > 0.95


def test_real_take_properties(salsa_take, salsa_paths):
    m = salsa_take
    sk = m.skeleton
    assert sk.num_joints == 43 and len(sk.end_sites) == 14
    assert sum(len(c) for c in sk.channels) == 132
    assert sk.rotation_order(0) == "ZYX" and all(sk.rotation_order(j) == "ZXY" for j in range(1, 43))
    assert m.num_frames == 2242 and m.fps == 60
    assert m.meta["header_frame_time"] == pytest.approx(0.008333)
    assert len(m.animated_joints()) == 17
    assert 1.1 < figure_height(sk) < 1.3


# --- errors (API level; the command-line messages are tested in test_cli_motion.py) ---------
def _mixed_lines() -> list[str]:
    return MIXED.split("\n")


def _motion_line() -> int:
    return _mixed_lines().index("MOTION") + 1


BAD = {
    "empty": ("", 1, "empty file"),
    "blank": ("  \n\n", 1, "empty file"),
    "not bvh": ("hello world\n", 1, "expected 'HIERARCHY'"),
    "hierarchy only": (MIXED[: MIXED.index("MOTION")], None, "no MOTION section"),
    "truncated hierarchy": (MIXED[: MIXED.index("JOINT Neck")], None, "never closed"),
    "header only": (MIXED[: MIXED.index("Frames:")], None, "file ends after MOTION"),
    "no frame time": (MIXED[: MIXED.index("Frame Time")], None, "file ends before 'Frame Time:'"),
    "no data": (MIXED[: MIXED.index("1.0 20.0")], None, "no motion data"),
    "unclosed brace": (MIXED.replace("\t\t\t\t}\n\t\t\t}\n\t\t}\n\t\tJOINT Neck", "\t\t\t\t}\n\t\t\t}\n\t\tJOINT Neck"),
                       "motion", "never closed"),
    "bad channel": (MIXED.replace("Yrotation Xrotation Zrotation", "Yrotation Xrot Zrotation"), 17, "unknown channel"),
    "bad offset": (MIXED.replace("OFFSET 4.0 2.0 0.0", "OFFSET 4.0 2,0 0.0"), 12, "expected a number"),
    "nan offset": (MIXED.replace("OFFSET 4.0 2.0 0.0", "OFFSET 4.0 nan 0.0"), 12, "not finite"),
    "bad frames": (MIXED.replace("Frames: 4", "Frames: four"), "motion+1", "whole number"),
    "bad frame time": (MIXED.replace("Frame Time: 0.0333333", "Frame Time: 0"), "motion+2", "positive"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_structural_errors_name_the_line(case):
    text, line, words = BAD[case]
    with pytest.raises(BVHError) as info:
        parse_bvh(text.encode("utf-8"), source="f.bvh")
    e = info.value
    assert words in e.message
    assert e.path == "f.bvh" and e.line is not None
    if isinstance(line, int):
        assert e.line == line
    elif line == "motion":  # the end of the hierarchy: the line before MOTION
        assert e.line == text.split("\n").index("MOTION")
    elif line is not None:
        assert e.line == _motion_line() + int(line.split("+")[1])
    else:
        assert 1 <= e.line <= text.count("\n") + 1
    assert "\n" not in str(e)


def _with_frame_line(k: int, new: str) -> str:
    lines = _mixed_lines()
    start = lines.index("Frame Time: 0.0333333") + 1
    data = [i for i in range(start, len(lines)) if lines[i].strip()]
    lines[data[k]] = new
    return "\n".join(lines), data[k] + 1


@pytest.mark.parametrize("case,k,new,words", [
    ("non-numeric", 2, "2.0 21.0 -2.0 370.0 -30.0 x70.0 -41.0 90.0 -60.0 80.0 90.0 100.0 6 -16 26 34 -45 60 -30 20 5",
     "not a number: 'x70.0'"),
    ("too few", 1, "1.5 20.5 -2.5 190.0", "expected 21 values on a frame line, found 4"),
    ("too many", 3, " ".join(["1"] * 22), "expected 21 values on a frame line, found 22"),
    ("nan", 2, "2 21 -2 370 -30 770 -41 90 -60 80 90 100 6 -16 26 34 -45 nan -30 20 5", "not finite (channel 18, Head Xrotation)"),
    ("inf", 0, "1 20 -3 150 20 -inf -40 50 -60 70 80 90 5 -15 25 30 -45 60 -20 10 5", "not finite (channel 6, Hips Xrotation)"),
])
def test_motion_value_errors_name_the_line(case, k, new, words):
    text, line = _with_frame_line(k, new)
    with pytest.raises(BVHError) as info:
        parse_bvh(text, source="f.bvh")
    assert words in info.value.message
    assert info.value.line == line


def test_truncated_and_overlong_motion():
    cut = MIXED[: MIXED.rindex("-42.0 90.5")]
    with pytest.raises(BVHError, match=r"truncated: the file ends inside frame 4 of 4 \(6 of 21 values\)") as info:
        parse_bvh(cut, source="f.bvh")
    assert info.value.line == cut.count("\n") + 1
    with pytest.raises(BVHError, match="truncated: 'Frames:' says 4 but only 3"):
        parse_bvh(MIXED[: MIXED.rindex("2.5 21.5")], source="f.bvh")
    with pytest.raises(BVHError, match=r"more frame lines than 'Frames:' says \(3\)") as info:
        parse_bvh(MIXED.replace("Frames: 4", "Frames: 3"), source="f.bvh")
    assert info.value.line == MIXED.rstrip("\n").count("\n") + 1


@pytest.mark.parametrize("data,words", [
    (b"HIERARCHY\nROOT a\n{\n\xff\xfe OFFSET\n", "invalid UTF-8 byte 0xff"),
    (b"HIERARCHY\n\x00\x01\x02", "contains NUL bytes"),
    (bytes(range(256)) * 4, "contains NUL bytes"),
])
def test_binary_garbage(data, words):
    with pytest.raises(BVHError, match=words) as info:
        parse_bvh(data, source="g.bvh")
    assert info.value.line in (1, 2, 4)


def test_read_bvh_missing_file(tmp_path):
    with pytest.raises(BVHError, match="file not found"):
        read_bvh(tmp_path / "nope.bvh")
    with pytest.raises(BVHError, match="is a directory"):
        read_bvh(tmp_path)


def test_fixed_point_writer_matches_percent_formatting():
    from corpus.bvh import format_fixed

    rng = np.random.default_rng(5)
    v = np.concatenate([rng.normal(0, 400, (50, 9)), np.array([[0.0, -4e-7, 9.9999996, 1000.0, -1467.5, 99.0,
                                                                 100.0, -0.5, 5e-7]])])
    text = format_fixed(v)
    back = np.array(text.split(), dtype=np.float64).reshape(v.shape)
    assert np.abs(back - v).max() <= 5e-7 + 1e-12
    ref = np.array(" ".join("%.6f" % x for x in v.ravel()).split(), dtype=np.float64).reshape(v.shape)
    assert np.abs(back - ref).max() <= 1e-6
    assert "-0.000000" not in text and all(line.endswith(" ") for line in text.splitlines())


@pytest.mark.parametrize("nint", [1, 2, 3, 4])
def test_fixed_point_text_is_the_same_for_every_field_width(nint):
    # the writer looks fields up in byte tables (up to 4 integer digits); the digit-by-digit
    # formatter, which wider fields use, must give the same text, and both the values
    from corpus.bvh import _format_block_digits, format_fixed

    rng = np.random.default_rng(nint)
    top = 10.0 ** nint - 1e-3
    v = rng.normal(0, 10.0 ** rng.uniform(-7, nint, (40, 1)), (40, 13))
    v[rng.random(v.shape) < 0.1] = 0.0
    v.ravel()[:12] = [-4e-7, 4e-7, -5e-7, 5e-7, -9.9999996, 9.9999994, -0.5, -1.0, top, -top, -0.0, 1e-6]
    v = np.clip(v, -top, top)
    text = format_fixed(v)
    assert text == _format_block_digits(v, 6, nint).decode("ascii")
    lines = text.splitlines()
    assert len({len(line) for line in lines}) == 1 and len(lines[0]) == 13 * (nint + 9)  # one width: the largest's
    back = np.array(text.split(), dtype=np.float64).reshape(v.shape)
    assert np.abs(back - v).max() <= 5e-7 + 1e-12
    assert "-0.000000" not in text and all(line.endswith(" ") for line in lines)


def test_joints_that_start_moving_late_are_written_as_one_write_writes_them(tmp_path, salsa_take):
    # the block writer does not convert joints while they are still; one that starts moving in a
    # later block (or late in one) must still get the angles the whole-file conversion gives
    from corpus.bvh import BVHWriter, format_bvh_bytes

    m = salsa_take.slice(0, 1200)
    rot = m.rotations.copy()
    for joint, frames in ((3, 2), (6, 400), (9, 450), (12, 1199)):
        rot[:frames, joint] = rot[0, joint]
    rot[:, 15] = rot[0, 15]  # never moves
    m = m.copy(rotations=rot)
    whole = format_bvh_bytes(m)
    out = tmp_path / "out.bvh"
    for cuts in ([1, 400, 800], [300, 301, 1100], [600]):
        with BVHWriter(out, m.skeleton, m.num_frames, m.fps) as w:
            for a, b in zip([0, *cuts], [*cuts, m.num_frames]):
                w.write(m.slice(a, b))
        assert out.read_bytes() == whole, cuts


def test_a_file_written_block_by_block_has_the_bytes_of_one_write(tmp_path, salsa_take):
    from corpus.bvh import BVHWriter, format_bvh_bytes

    m = salsa_take.slice(0, 1500)
    still = m.rotations.copy()
    still[:, 5] = still[0, 5]  # a joint that never moves is written from one conversion, as in one write
    m = m.copy(rotations=still)
    for doc, motion in (("real take", m), ("partial channels", parse_bvh(PARTIAL)), ("mixed", parse_bvh(MIXED))):
        whole = format_bvh_bytes(motion)
        f = motion.num_frames
        cuts = sorted({1, f // 3, f // 3 + 1, f - 1} - {0, f})
        out = tmp_path / "out.bvh"
        with BVHWriter(out, motion.skeleton, f, motion.fps) as w:
            for a, b in zip([0, *cuts], [*cuts, f]):
                w.write(motion.slice(a, b))
            assert [q.suffixes[-2:] for q in tmp_path.glob(".out.bvh.*")] == [[".values", ".tmp"]]  # waiting beside it
        assert out.read_bytes() == whole, doc
        assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]  # the scratch file is gone
    with pytest.raises(ValueError, match="1499 frames written, 1500 announced"):
        with BVHWriter(out, m.skeleton, 1500, m.fps) as w:
            w.write(m.slice(1))
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]
