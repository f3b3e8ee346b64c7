"""`gdance inspect` and `gdance convert` run as real subprocesses."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from corpus import read_bvh

TAKE = "61_10_scaled.bvh"  # the shortest take (1197 frames)


def run(cmd: list[str], *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=60)


def test_inspect_text_and_json(gdance_cmd, salsa_dir):
    path = salsa_dir / TAKE
    out = run(gdance_cmd, "inspect", path, "--source-fps", "60")
    assert out.returncode == 0, out.stderr
    assert "43 (17 animated), 14 end sites, 132 channels, orders ZXY/ZYX" in out.stdout
    assert "1197 at 60 fps (header says 120.005) = 19.95 s" in out.stdout
    info = json.loads(run(gdance_cmd, "inspect", path, "--json").stdout)
    assert info["frames"] == 1197 and info["joints"] == 43 and info["animated_joints"] == 17
    assert info["fps"] == pytest.approx(120.0048, rel=1e-6) and info["header_fps"] == info["fps"]
    assert info["height"] == pytest.approx(1.1929, abs=1e-3)
    assert info["rotation_orders"] == ["ZXY", "ZYX"]


def test_convert_resamples_and_trims(gdance_cmd, salsa_dir, tmp_path):
    src = salsa_dir / TAKE
    out = tmp_path / "out50.bvh"
    res = run(gdance_cmd, "convert", src, out, "--source-fps", "60", "--fps", "50", "--trim-start", "8")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"wrote {out}: 991 frames at 50 fps"  # floor((1197 - 8 - 1) * 5 / 6) + 1
    m = read_bvh(out)
    assert m.num_frames == 991 and m.fps == pytest.approx(50, rel=1e-9)
    orig = read_bvh(src, fps=60)
    np.testing.assert_allclose(m.root_positions[0], orig.root_positions[8], atol=1e-6)
    np.testing.assert_allclose(m.root_positions[5], orig.root_positions[14], atol=1e-6)  # 0.1 s later
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out50.bvh"]


# --- bad input: one line on stderr naming the file and the line, no traceback ---------------
def _real_text(salsa_dir) -> str:
    return (salsa_dir / TAKE).read_text()


def _motion_data_line(text: str, k: int) -> int:
    """1-based file line number of frame line k (0-based)."""
    return text[: text.index("Frame Time:")].count("\n") + 2 + k


def _set_value(text: str, line: int, k: int, new: str) -> str:
    """``text`` with the k-th value on (1-based) line ``line`` replaced by ``new``."""
    lines = text.split("\n")
    values = lines[line - 1].split()
    values[k] = new
    lines[line - 1] = " ".join(values)
    return "\n".join(lines)


def make_bad(case: str, salsa_dir) -> tuple[bytes, int | None, str]:
    """(file content, expected line number or None for 'any', expected words)."""
    text = _real_text(salsa_dir)
    if case == "truncated":
        cut = text[: len(text) // 2]
        return cut.encode(), cut.count("\n") + 1, "truncated"
    if case == "header only":
        head = text[: text.index("Frame Time:")].split("\n")
        head = "\n".join(head[:-1]) + "\nFrame Time: 0.008333\n"
        return head.encode(), head.count("\n"), "no motion data"
    if case == "hierarchy only":
        head = text[: text.index("MOTION")]
        return head.encode(), head.rstrip().count("\n") + 1, "no MOTION section"
    if case == "non-numeric":
        line = _motion_data_line(text, 500)
        return _set_value(text, line, 7, "x12").encode(), line, "not a number: 'x12'"
    if case == "value count":
        line = _motion_data_line(text, 400)
        lines = text.split("\n")
        lines[line - 1] = lines[line - 1].rsplit(" ", 2)[0]
        return "\n".join(lines).encode(), line, "expected 132 values on a frame line, found 131"
    if case == "unclosed brace":
        lines = text.split("\n")
        del lines[lines.index("\t\t\t\t\t}")]  # the brace closing leftEye
        bad = "\n".join(lines)
        return bad.encode(), bad[: bad.index("MOTION")].count("\n"), "never closed"
    if case == "empty":
        return b"", 1, "empty file"
    if case == "nan":
        line = _motion_data_line(text, 10)
        return _set_value(text, line, 3, "nan").encode(), line, "value 'nan' is not finite (channel 4, hip Zrotation)"
    if case == "inf":
        line = _motion_data_line(text, 1196)
        return _set_value(text, line, 131, "-inf").encode(), line, "value '-inf' is not finite (channel 132, lFoot Yrotation)"
    if case == "binary garbage":
        rng = np.random.default_rng(7)
        return rng.integers(0, 256, 5000, dtype=np.uint8).tobytes(), None, "not a text file"
    if case == "invalid utf-8":
        data = text.encode()
        pos = data.index(b"JOINT rThigh")
        return data[:pos] + b"\xc3\x28" + data[pos:], text[: text.index("JOINT rThigh")].count("\n") + 1, "invalid UTF-8"
    if case == "frames header":
        return text.replace("Frames: 1197", "Frames: 1197.5").encode(), text[: text.index("Frames:")].count("\n") + 1, \
            "whole number"
    raise AssertionError(case)  # pragma: no cover


BAD_CASES = ["truncated", "header only", "hierarchy only", "non-numeric", "value count", "unclosed brace", "empty",
             "nan", "inf", "binary garbage", "invalid utf-8", "frames header"]


@pytest.mark.parametrize("command", ["inspect", "convert"])
@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_gives_one_line_naming_file_and_line(gdance_cmd, salsa_dir, tmp_path, case, command):
    data, line, words = make_bad(case, salsa_dir)
    if case == "value count":  # the shortened line must not still have 132 values
        assert len(data.decode().split("\n")[line - 1].split()) == 131
    path = tmp_path / "bad.bvh"
    path.write_bytes(data)
    out = tmp_path / "out.bvh"
    args = ["inspect", path] if command == "inspect" else ["convert", path, out]
    res = run(gdance_cmd, *args)
    assert res.returncode != 0
    assert "Traceback" not in res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    msg = lines[0]
    assert msg.startswith(f"gdance {command}: error: {path}:")
    assert words in msg
    if line is not None:
        assert msg.startswith(f"gdance {command}: error: {path}:{line}: "), msg
    else:
        assert msg.split(":")[3].strip().isdigit(), msg
    assert res.stdout == ""
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.bvh"]  # no partial output


@pytest.mark.parametrize("args,words", [
    (["--fps", "0"], "--fps must be a positive number, got 0"),
    (["--fps", "inf"], "--fps must be a positive number, got inf"),
    (["--source-fps", "-60"], "--source-fps must be a positive number, got -60"),
    (["--trim-start", "5000"], "--trim-start 5000 must be between 0 and 1196"),
])
def test_bad_options(gdance_cmd, salsa_dir, tmp_path, args, words):
    out = tmp_path / "o.bvh"
    res = run(gdance_cmd, "convert", salsa_dir / TAKE, out, *args)
    assert res.returncode != 0 and res.stderr.splitlines() == [f"gdance convert: error: {words}"]
    assert not out.exists()


def test_missing_input_and_unwritable_output(gdance_cmd, salsa_dir, tmp_path):
    res = run(gdance_cmd, "inspect", tmp_path / "missing.bvh")
    assert res.returncode != 0 and res.stderr.splitlines() == [f"gdance inspect: error: {tmp_path / 'missing.bvh'}: file not found"]
    target = tmp_path / "no_such_dir" / "o.bvh"
    res = run(gdance_cmd, "convert", salsa_dir / TAKE, target)
    assert res.returncode != 0 and res.stderr.splitlines() == [f"gdance convert: error: {target}: cannot write: No such file or directory"]
