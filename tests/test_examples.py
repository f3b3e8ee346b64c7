"""The scripts in examples/ run (as a user runs them: a subprocess, an output folder) and write
what they say they write."""

from __future__ import annotations

import importlib.util
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_example(name: str, *args: str, timeout: float = 120) -> str:
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *args], check=False, cwd=ROOT, capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, f"{name} failed:\n{out.stdout}\n{out.stderr}"
    return out.stdout


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(name.removesuffix(".py").replace("-", "_"), EXAMPLES / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_there_are_at_least_four_examples_and_each_says_what_it_does():
    scripts = sorted(EXAMPLES.glob("[0-9][0-9]_*.py"))
    assert len(scripts) >= 4
    for s in scripts:
        text = s.read_text()
        assert text.startswith('"""') and "OUT_DIR" in text, f"{s.name}: no docstring naming its output folder"


def test_01_build_corpus(tmp_path: Path):
    from corpus import open as open_corpus
    from corpus import read_catalog

    # The default models refine every encoding (corpus/refine.py): a build of two takes takes
    # about a minute on 2 cores, more while other tests share them.
    run_example("01_build_corpus.py", str(tmp_path), timeout=600)
    cat = read_catalog(tmp_path / "my_corpus.h5")
    assert sorted(cat.takes) == ["61_01", "61_02"] and sorted(cat.scales, key=int) == ["8", "64"]
    assert cat.fps == 50
    # 60 fps recordings (--source-fps 60) resampled to 50 fps: 5/6 of the frames after the 8-frame trim.
    from corpus import read_bvh

    sources = sorted((ROOT / "tests" / "data" / "cmu_salsa").glob("*.bvh"))[:2]
    expected = sum((read_bvh(p, fps=60).num_frames - 8) * 50 / 60 for p in sources)
    c = open_corpus(tmp_path / "my_corpus.h5")
    assert abs(c.num_frames - expected) <= 4
    report = json.loads((tmp_path / "neighbours.json").read_text())
    first = report["neighbours"][0]
    assert first["grain"] == report["query"] and first["distance"] == 0.0
    assert len(report["neighbours"]) == 6 and all(n["take"] in cat.takes for n in report["neighbours"])


def test_02_parameter_sweep(tmp_path: Path):
    from engine import read_dancers_bvh

    run_example("02_parameter_sweep.py", str(tmp_path), "--values", "0", "1", "2", "--seconds", "2")
    files = sorted(tmp_path.glob("offset_*.bvh"))
    assert [f.name for f in files] == ["offset_0.bvh", "offset_1.bvh", "offset_2.bvh"]
    takes = {f.stem: read_dancers_bvh(f)["pushed"] for f in files}
    assert all(m.num_frames == 100 and m.fps == 50 for m in takes.values())
    # Further offsets move further from the unpushed trajectory.
    d = {k: float(np.abs(m.rotations - takes["offset_0"].rotations).mean()) for k, m in takes.items()}
    assert d["offset_0"] == 0.0 < d["offset_1"] < d["offset_2"]


def test_03_latent_walk_sheet(tmp_path: Path):
    from PIL import Image

    from corpus import read_bvh

    stdout = run_example("03_latent_walk_sheet.py", str(tmp_path), "--steps", "8")
    with Image.open(tmp_path / "latent_walk.png") as im:
        assert im.format == "PNG" and im.size[0] == 1600 and 200 < im.size[1] < 2000
        pixels = np.asarray(im.convert("L"))
    assert (pixels < 128).mean() > 0.002  # figures were drawn, not a blank page
    clip = read_bvh(tmp_path / "latent_walk.bvh")
    assert clip.num_frames == 9 * 64
    assert "step  8" in stdout


def test_04_live_from_python_streams_osc_and_its_take_replays_offline(tmp_path: Path):
    from pythonosc.osc_bundle import OscBundle

    import engine
    from engine.rendering.controllers import read_midi_file

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        run_example("04_live_from_python.py", str(tmp_path), "--port", str(port), "--seconds", "2")
        sock.setblocking(False)
        datagrams = []
        while True:
            try:
                datagrams.append(sock.recv(65536))
            except BlockingIOError:
                break
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames"] == 100 and summary["osc_sent"] == 100 and summary["osc_errors"] == 0
    assert summary["renders"] >= 5
    assert datagrams, "no OSC bundle arrived"
    frames = []
    for dgram in datagrams:
        bundle = OscBundle(dgram)
        head = bundle.content(0)
        assert head.address == "/gdance/frame"
        frames.append(head.params[0])
        pos = bundle.content(1)
        assert pos.address == "/mocap/0/joint/pos_world" and len(pos.params) % 3 == 0
    assert frames == sorted(frames) and frames[0] == 0 and max(frames) <= 99

    # The recorded controllers re-rendered offline give the very bytes of the take.
    score = load_example("04_live_from_python.py").SCORE.format(seconds="2")
    timeline = read_midi_file(tmp_path / "take.mid", fps=50)
    assert len(timeline) == summary["controller_changes"]
    again = engine.write_output(tmp_path / "again.bvh", engine.render(score, controllers=timeline))[0]
    assert again.read_bytes() == (tmp_path / "take.bvh").read_bytes()


@pytest.mark.parametrize("name", ["01_build_corpus.py", "02_parameter_sweep.py", "03_latent_walk_sheet.py",
                                  "04_live_from_python.py"])
def test_examples_explain_themselves(name: str):
    out = subprocess.run([sys.executable, str(EXAMPLES / name), "--help"], check=False, cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "OUT_DIR" in out.stdout.upper()
