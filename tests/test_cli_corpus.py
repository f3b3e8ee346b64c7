"""``gdance corpus``: build, info, query, add; atomic under kill -9; one-line errors for bad input."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from corpus import read_bvh
from corpus.latent_units import latent_units
from corpus.store import Corpus
from engine.cli.main import main

DATA = Path(__file__).parent / "data" / "cmu_salsa"
TAKES = [DATA / "61_10_scaled.bvh", DATA / "61_05_scaled.bvh"]
EXTRA = DATA / "61_03_scaled.bvh"


def gdance_cmd() -> list[str]:
    exe = shutil.which("gdance")
    return [exe] if exe else [sys.executable, "-m", "engine"]


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    """Two small random-init models saved as files, as a user would pass them to --model."""
    import torch

    from corpus.model import GrainModel, preset, save_model

    torch.set_num_threads(1)
    m = read_bvh(TAKES[0], fps=60)
    joints = [int(j) for j in m.animated_joints()]
    d = tmp_path_factory.mktemp("models")
    m8 = GrainModel.create(preset("8").replace(joint_indices=joints, hidden=16, dense=16), m.skeleton, seed=1)
    m32 = GrainModel.create(preset("64").replace(name="32", grain_length=32, hop=8, latent_dim=8, hidden=16,
                                                 dense=16, joint_indices=joints), m.skeleton, seed=2)
    save_model(m8, d / "m8.safetensors")
    save_model(m32, d / "m32.safetensors")
    return [d / "m8.safetensors", d / "m32.safetensors"]


@pytest.fixture(scope="module")
def built(tmp_path_factory, model_files):
    """A corpus built by a real `gdance corpus build` process."""
    out = tmp_path_factory.mktemp("cli") / "small.h5"
    cmd = gdance_cmd() + ["corpus", "build", *map(str, TAKES), "-o", str(out), "--source-fps", "60", "--fps", "50"]
    for m in model_files:
        cmd += ["--model", str(m)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert p.returncode == 0, p.stderr
    assert "wrote" in p.stdout and "2 takes" in p.stdout
    return out


def run(capsys, *args) -> tuple[int, str, str]:
    rc = main(["corpus", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def test_info_json(built, capsys):
    rc, out, _ = run(capsys, "info", built, "--json")
    assert rc == 0
    info = json.loads(out)
    c = Corpus.open(built)
    assert info["takes"] == 2 and info["frames"] == c.num_frames and info["fps"] == 50
    assert info["format_version"] == 1
    assert info["scales"]["8"] == {"grains": len(c.scale("8")), "latent_dim": 16, "grain_length": 8, "hop": 2,
                                   "model_sha256": c.scale("8").model_sha256,
                                   "latent_unit": round(latent_units(c)["8"], 6)}
    assert info["scales"]["32"]["grain_length"] == 32 and info["scales"]["32"]["latent_dim"] == 8
    rc, out, _ = run(capsys, "info", built, "--takes")
    assert rc == 0 and "61_05" in out and "scale 32" in out


def test_embedded_model_is_the_file_given(built, model_files):
    c = Corpus.open(built)
    assert c.scale("8").model_blob == model_files[0].read_bytes()
    assert c.scale("8").model_sha256 == hashlib.sha256(model_files[0].read_bytes()).hexdigest()


def test_query_lists_the_grain_itself_first(built, capsys):
    rc, out, _ = run(capsys, "query", built, "--near", "61_05@10s", "-k", "5", "--json")
    assert rc == 0
    res = json.loads(out)
    q, rows = res["query"], res["neighbours"]
    assert q["take"] == "61_05" and abs(q["time_s"] - 10.0) <= 0.02
    assert len(rows) == 5 and rows[0]["grain"] == q["grain"] and rows[0]["distance"] == 0.0
    assert [r["distance"] for r in rows] == sorted(r["distance"] for r in rows)
    # A taboo of 2 s around the query removes it and its neighbours in time.
    rc, out, _ = run(capsys, "query", built, "--near", "61_05@10", "--taboo", "2", "--scale", "32", "--json")
    rows = json.loads(out)["neighbours"]
    assert all(not (r["take"] == "61_05" and abs(r["time_s"] - 10.0) <= 2.0) for r in rows)
    rc, out, _ = run(capsys, "query", built, "--near", "61_10@0:05", "--take", "61_05", "--space", "descriptor")
    assert rc == 0 and "61_10 " not in out.split("\n", 2)[-1] and "distance" in out


def test_default_names_the_embedded_corpus(built, capsys, monkeypatch):
    import corpus.store.paths as paths  # what resolve_corpus reads

    monkeypatch.setattr(paths, "DEFAULT_CORPUS", built)
    rc, out, _ = run(capsys, "info", "default", "--json")
    assert rc == 0 and json.loads(out)["file"] == str(built)
    rc, out, _ = run(capsys, "query", "default", "--near", "61_10@1", "-k", "2")
    assert rc == 0 and "61_10" in out


def one_line_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gdance corpus: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, err)


def test_bad_corpus_files_give_one_clear_error(built, tmp_path, capsys):
    text = tmp_path / "notes.h5"
    text.write_text("not a corpus\n")
    one_line_error(*run(capsys, "info", text)[::2], str(text), "not HDF5")

    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(built.read_bytes()[:50000])
    one_line_error(*run(capsys, "query", truncated, "--near", "61_10@1")[::2], "truncated")

    damaged = tmp_path / "damaged.h5"
    shutil.copy(built, damaged)
    with h5py.File(built, "r") as f:
        off = f["frames/rotations"].id.get_chunk_info(0).byte_offset + 64
    with open(damaged, "r+b") as fh:
        fh.seek(off)
        fh.write(b"\xff" * 32)
    one_line_error(*run(capsys, "query", damaged, "--near", "61_10@1")[::2], "checksum")

    newer = tmp_path / "newer.h5"
    shutil.copy(built, newer)
    with h5py.File(newer, "r+") as f:
        f.attrs["format_version"] = np.int64(99)
    one_line_error(*run(capsys, "info", newer)[::2], "version 99 is newer")

    one_line_error(*run(capsys, "info", tmp_path / "missing.h5")[::2], "not found")


def test_bad_queries_give_one_clear_error(built, capsys):
    one_line_error(*run(capsys, "query", built, "--near", "61_77@1")[::2], "no take named '61_77'")
    one_line_error(*run(capsys, "query", built, "--near", "61_10@999")[::2], "outside take")
    one_line_error(*run(capsys, "query", built, "--near", "61_10")[::2], "TAKE@TIME")
    one_line_error(*run(capsys, "query", built, "--near", "61_10@1", "--scale", "5")[::2], "no grain scale '5'")


def test_add_errors_and_exit_codes(built, tmp_path, capsys):
    target = tmp_path / "c.h5"
    shutil.copy(built, target)
    before = target.read_bytes()
    one_line_error(*run(capsys, "add", target, TAKES[0], "--source-fps", "60")[::2], "duplicate take '61_10'")
    other = tmp_path / "61_98_scaled.bvh"
    other.write_text(EXTRA.read_text().replace("JOINT rShin", "JOINT rShinbone", 1))
    one_line_error(*run(capsys, "add", target, other, "--source-fps", "60")[::2], "skeleton differs")
    one_line_error(*run(capsys, "add", target, tmp_path / "nope.bvh")[::2], "not found")
    assert target.read_bytes() == before


def test_a_real_process_prints_no_traceback(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 200)  # an HDF5 signature and nothing else
    p = subprocess.run(gdance_cmd() + ["corpus", "info", str(bad)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr and str(bad) in p.stderr


def test_kill_9_during_add_leaves_the_corpus_intact(built, tmp_path):
    target = tmp_path / "live.h5"
    shutil.copy(built, target)
    before = hashlib.sha256(target.read_bytes()).hexdigest()
    proc = subprocess.Popen(gdance_cmd() + ["corpus", "add", str(target), str(EXTRA), "--source-fps", "60"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # Wait until the new file is being written beside the old one (its temporary has data).
    deadline = time.monotonic() + 120
    temp = None
    while time.monotonic() < deadline and proc.poll() is None:
        temps = [p for p in tmp_path.glob(".live.h5.*.tmp") if p.stat().st_size > 0]
        if temps:
            temp = temps[0]
            break
        time.sleep(0.002)
    assert temp is not None, f"no temporary file appeared (exit code {proc.poll()})"
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL
    assert hashlib.sha256(target.read_bytes()).hexdigest() == before
    c = Corpus.open(target)
    assert c.take_names == ["61_10", "61_05"]
    # The killed writer's temporary is left behind under a hidden name with its pid (not the
    # corpus) ...
    assert temp.exists() and f".tmp-{proc.pid}-" in temp.name
    # ... until the same add, run to the end afterwards: it works and removes the stale one.
    from corpus.store import add_takes

    add_takes(target, [EXTRA], source_fps=60)
    assert Corpus.open(target).take_names == ["61_10", "61_05", "61_03"]
    assert not temp.exists() and not list(tmp_path.glob(".live.h5.*.tmp"))
