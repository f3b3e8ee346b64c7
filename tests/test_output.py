"""Render output: several dancers in one BVH, split files, .npz; reading them back."""

import zipfile
from pathlib import Path

import numpy as np
import pytest

from corpus import GdanceError, parse_bvh, quat, read_bvh
from corpus.fk import figure_height, fk_motion
from engine.rendering.output import (
    OutputStream, combine_dancers, dancers_npz_bytes, format_dancers_bvh, read_dancers_bvh, read_dancers_npz,
    split_dancers, split_paths, write_dancers_bvh, write_output,
)

DATA = Path(__file__).parent / "data" / "cmu_salsa"


def _place(m, x, z, yaw):
    """A copy of ``m`` turned by ``yaw`` about the origin and moved by (x, 0, z)."""
    turn = quat.from_yaw(np.array(yaw))
    rot = m.rotations.astype(np.float64).copy()
    rot[:, 0] = quat.multiply(turn, rot[:, 0])
    pos = quat.rotate(turn, m.root_positions.astype(np.float64)) + [x, 0.0, z]
    return m.copy(root_positions=pos, rotations=rot)


@pytest.fixture(scope="module")
def duet():
    lead = read_bvh(DATA / "61_01_scaled.bvh", fps=60).slice(200, 260)
    follow = _place(read_bvh(DATA / "61_05_scaled.bvh", fps=60).slice(300, 360), 1.5, -0.5, 2.0)
    return {"lead": lead, "follow": follow}


def test_layout_one_static_root_and_a_prefixed_subtree_per_dancer(duet):
    c = combine_dancers(duet)
    sk = c.skeleton
    assert sk.names[0] == "stage" and sk.channels[0] == ()
    assert sk.num_joints == 1 + 2 * 43
    lead_root, follow_root = sk.index("lead:hip"), sk.index("follow:hip")
    assert sk.parents[lead_root] == 0 and sk.parents[follow_root] == 0
    assert sk.channels[lead_root][:3] == ("Xposition", "Yposition", "Zposition") and len(sk.channels[lead_root]) == 6
    assert all(n.startswith(("lead:", "follow:")) for n in sk.names[1:])
    assert len(sk.end_sites) == 28
    text = format_dancers_bvh(duet)
    # "CHANNELS 0" must be written: Blender's importer takes the line after OFFSET as channels.
    assert text.startswith("HIERARCHY\nROOT stage\n{\n\tOFFSET 0.000000 0.000000 0.000000\n\tCHANNELS 0\n")
    assert "\tJOINT follow:hip\n" in text
    frames = text.split("Frame Time: ")[1].split("\n", 1)[1].strip().split("\n")
    assert len(frames) == 60 and len(frames[0].split()) == 2 * (6 + 42 * 3)  # nothing for the stage


def test_bvh_round_trip_per_dancer(duet):
    text = format_dancers_bvh(duet)
    back = split_dancers(parse_bvh(text, fps=60))
    assert list(back) == ["lead", "follow"]
    for name, m in duet.items():
        got = back[name]
        assert got.skeleton.names == m.skeleton.names and got.skeleton.same_hierarchy(m.skeleton)
        assert got.skeleton.channels == m.skeleton.channels and got.skeleton.end_sites == m.skeleton.end_sites
        h = figure_height(m.skeleton)
        np.testing.assert_allclose(fk_motion(got), fk_motion(m), atol=1e-5 * h)  # 6-decimal text
        assert np.degrees(quat.angle_between(got.rotations, m.rotations)).max() < 1e-3
        assert got.fps == 60 and got.num_frames == 60
    assert format_dancers_bvh(duet) == text  # deterministic


def test_reading_folds_a_moving_stage_into_each_dancer(duet):
    """A file whose shared root is rotated (not ours, but valid BVH) still gives world poses."""
    c = combine_dancers(duet)
    turned = c.rotations.copy()
    turned[:, 0] = quat.from_yaw(np.full(60, 0.5))
    moved = c.copy(rotations=turned)
    world = fk_motion(moved)
    back = split_dancers(moved)
    follow_joints = [i for i, n in enumerate(c.skeleton.names) if n.startswith("follow:")]
    np.testing.assert_allclose(fk_motion(back["follow"]), world[:, follow_joints], atol=1e-5)


def test_a_plain_take_is_one_dancer(duet):
    m = duet["lead"]
    only = split_dancers(m)
    assert list(only) == [m.name] and only[m.name] is m
    assert list(split_dancers(m, default_name="solo")) == ["solo"]


def test_split_and_npz_files(tmp_path, duet):
    out = tmp_path / "out.bvh"
    paths = write_output(out, duet, split=True)
    assert paths == [tmp_path / "out_lead.bvh", tmp_path / "out_follow.bvh"] == split_paths(out, duet)
    for p, (name, m) in zip(paths, duet.items()):
        got = read_bvh(p, fps=60)
        assert got.skeleton == m.skeleton  # the dancer's own skeleton, names unprefixed
        np.testing.assert_allclose(got.root_positions, m.root_positions, atol=1e-6)
    assert not out.exists()
    npz = tmp_path / "out.npz"
    write_output(npz, duet)
    raw = npz.read_bytes()
    assert raw == dancers_npz_bytes(duet) == dancers_npz_bytes(dict(duet))  # content-only bytes
    with zipfile.ZipFile(npz) as z:
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    with np.load(npz, allow_pickle=False) as z:
        assert z["dancers"].tolist() == ["lead", "follow"]
        assert z["follow/rotations"].shape == (60, 43, 4) and z["follow/fps"] == 60.0
        assert z["lead/joint_names"][0] == "hip" and z["lead/parents"][0] == -1
    back = read_dancers_npz(npz)
    for name, m in duet.items():
        assert back[name].skeleton == m.skeleton
        assert np.array_equal(back[name].rotations, m.rotations)
        assert np.array_equal(back[name].root_positions, m.root_positions)
    combined = tmp_path / "all.bvh"
    write_dancers_bvh(combined, duet)
    assert list(read_dancers_bvh(combined, fps=60)) == ["lead", "follow"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["all.bvh", "out.npz", "out_follow.bvh", "out_lead.bvh"]


def test_failed_multi_file_write_leaves_nothing(tmp_path, duet, monkeypatch):
    calls = []
    real = Path.write_bytes

    def failing(self, data):
        calls.append(self)
        if len(calls) == 2:
            raise OSError("disk full")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", failing)
    with pytest.raises(OSError, match="disk full"):
        write_output(tmp_path / "out.bvh", duet, split=True)
    assert list(tmp_path.iterdir()) == []  # neither the first file nor any temporary file


@pytest.mark.parametrize("split", [False, True])
def test_streamed_output_is_the_whole_write_and_a_bad_block_leaves_nothing(tmp_path, duet, split):
    # blocks are written on a worker thread: an error in any block, the last included,
    # still fails the with block, and nothing (no output, no scratch file) is left
    names = list(duet)
    sk = duet["lead"].skeleton
    blocks = [{n: m.slice(a, a + 20) for n, m in duet.items()} for a in (0, 20, 40)]
    with OutputStream(tmp_path / "s.bvh", sk, names, 60, 60.0, split=split) as out:
        for b in blocks:
            out.write(b)
    whole = write_output(tmp_path / "w.bvh", duet, split=split)
    assert [p.read_bytes() for p in out.paths] == [p.read_bytes() for p in whole]
    for bad in range(3):
        d = tmp_path / f"bad{bad}"
        d.mkdir()
        with pytest.raises(ValueError, match="must be finite"):
            with OutputStream(d / "s.bvh", sk, names, 60, 60.0, split=split) as out:
                for k, b in enumerate(blocks):
                    if k == bad:
                        pos = b["lead"].root_positions.copy()
                        pos[3, 0] = np.inf
                        b = {**b, "lead": b["lead"].copy(root_positions=pos)}
                    out.write(b)
        assert list(d.iterdir()) == []


def test_output_errors(tmp_path, duet):
    with pytest.raises(GdanceError, match="output must end in .bvh or .npz"):
        write_output(tmp_path / "out.fbx", duet)
    with pytest.raises(GdanceError, match="--split applies to .bvh"):
        write_output(tmp_path / "out.npz", duet, split=True)
    with pytest.raises(GdanceError, match="output folder does not exist"):
        write_output(tmp_path / "nope" / "out.bvh", duet)
    with pytest.raises(GdanceError, match="dancer name 'a b' cannot be used"):
        format_dancers_bvh({"a b": duet["lead"]})
    with pytest.raises(GdanceError, match="longer than Blender's 63 bytes"):
        format_dancers_bvh({"x" * 60: duet["lead"]})
    with pytest.raises(ValueError, match="same frame count and fps"):
        combine_dancers({"lead": duet["lead"], "follow": duet["follow"].slice(0, 30)})
    with pytest.raises(GdanceError, match="not a gdance .npz file"):
        (tmp_path / "x.npz").write_bytes(b"not a zip")
        read_dancers_npz(tmp_path / "x.npz")
    assert list(p.name for p in tmp_path.iterdir()) == ["x.npz"]
