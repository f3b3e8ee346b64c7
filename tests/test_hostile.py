"""Hostile input through the command line: huge and endless files, binary garbage, absurd
numbers, deep include chains, a 100,000-joint BVH, 10 MB lines, terminal escape codes.

Each case runs ``gdance`` in a subprocess under a 2 GiB address-space limit
(``RLIMIT_AS``) and must end within :data:`SECONDS` (the renderer's import included:
:data:`RENDER_SECONDS`) with the documented exit code (1 for a refused input, 2 for a file
that is not a score, 0 where the input is valid), one clear error line (``file:line: message``
or ``gdance CMD: error: ...``; only indented caret and "expected" lines may follow) and never
a traceback.
"""

from __future__ import annotations

import os
import random
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data" / "cmu_salsa"
SALSA = DATA / "61_01_scaled.bvh"
#: Seconds each case may take, the interpreter's start included.
SECONDS = 10.0
#: Cases that import the renderer (numpy, scipy, h5py and the corpus) may take this long.
RENDER_SECONDS = 20.0
#: The address-space limit every case runs under.
ADDRESS_SPACE = 2 << 30

HEAD = "corpus default\nfps 50\nduration 5s\n"
DANCER = 'dancer d at (0, 0, 0) { voice v { scale 8 follow take "61_03" 2s..8s resolve match } }\n'


def gdance_cmd() -> list[str]:
    exe = shutil.which("gdance")
    return [exe] if exe else [sys.executable, "-m", "engine"]


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def run(args: list, cwd: Path, seconds: float = SECONDS, env: dict | None = None) -> tuple[int, str, str, float]:
    t0 = time.monotonic()
    p = subprocess.run(gdance_cmd() + [str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                       errors="replace", timeout=seconds * 3, preexec_fn=_limit,
                       env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})})
    return p.returncode, p.stdout, p.stderr, time.monotonic() - t0


def one_clear_error(rc: int, err: str, seconds: float, expected_rc: int, *needles: str, limit: float = SECONDS):
    assert "Traceback" not in err and "MemoryError" not in err, err[-2000:]
    assert rc == expected_rc, (rc, err[-2000:])
    lines = err.rstrip("\n").split("\n")
    assert lines[0].strip() and not lines[0][0].isspace(), err
    assert all(line.startswith(" ") for line in lines[1:]), err  # only caret / expected lines follow
    assert len(lines) <= 4 and len(err) < 2000, err[:2000]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert seconds < limit, f"took {seconds:.1f} s"


def bvh_text(joints: int, frames: int = 2, name=lambda i: f"j{i}") -> str:
    out = ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0 0 0",
           "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for i in range(1, joints):
        out += [f"\tJOINT {name(i)}", "\t{", "\t\tOFFSET 0 1 0", "\t\tCHANNELS 3 Zrotation Xrotation Yrotation", "\t}"]
    out += ["}", "MOTION", f"Frames: {frames}", "Frame Time: 0.01"]
    nchan = 6 + 3 * (joints - 1)
    out += [" ".join(str((f + c) % 7) for c in range(nchan)) for f in range(frames)]
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("hostile")
    rnd = random.Random(23)
    (d / "lib").mkdir()
    (d / "zero.gds").write_text(HEAD + 'include "/dev/zero"\n' + DANCER)
    (d / "passwd.gds").write_text(HEAD + 'include "/etc/passwd"\n' + DANCER)
    (d / "up.gds").write_text(HEAD + 'include "../../../../../etc/passwd.gds"\n' + DANCER)
    (d / "txt.gds").write_text(HEAD + 'include "lib/notes.txt"\n' + DANCER)
    (d / "lib" / "notes.txt").write_text("root:x:0:0:root:/root:/bin/bash\n")
    os.symlink("/dev/zero", d / "lib" / "zero.gds")
    (d / "zlink.gds").write_text(HEAD + 'include "lib/zero.gds"\n' + DANCER)
    for i in range(1, 60):
        (d / "lib" / f"c{i}.gds").write_text(f'include "c{i + 1}.gds"\n')
    (d / "deep.gds").write_text(HEAD + 'include "lib/c1.gds"\n' + DANCER)
    (d / "big.gds").write_text("# a comment line of a score that is far too long\n" * 100_000)  # 5 MB
    with open(d / "sparse.gds", "wb") as fh:
        fh.truncate(100 << 30)  # 100 GB of nothing
    with open(d / "sparse.bvh", "wb") as fh:
        fh.truncate(100 << 30)
    (d / "garbage.gds").write_bytes(bytes(rnd.randrange(256) for _ in range(200_000)))
    (d / "garbage.bvh").write_bytes(b"HIERARCHY\n" + bytes(rnd.randrange(1, 256) for _ in range(200_000)))
    (d / "line.gds").write_text(HEAD + "let x = " + "1" * 3_000_000 + "\n" + DANCER)
    (d / "notscore.txt").write_text("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/bin/false\n")
    for name, head in [("dur", HEAD.replace("duration 5s", "duration 1e308s")),
                       ("fps", HEAD.replace("fps 50", "fps 1e9")),
                       ("seed", HEAD + "seed -1\n"), ("seedbig", HEAD + "seed 1e30\n")]:
        (d / f"absurd-{name}.gds").write_text(head + DANCER)
    (d / "day.gds").write_text(HEAD.replace("duration 5s", "duration 24h") + DANCER)
    (d / "ok.gds").write_text(HEAD + DANCER)
    (d / "joints100k.bvh").write_text(bvh_text(100_000, frames=1))
    three = bvh_text(3)
    (d / "longname.bvh").write_text(three.replace("JOINT j1", "JOINT " + "a" * 10_000_000))
    (d / "longframe.bvh").write_text(three + " ".join(["1.5"] * 2_500_000) + "\n")
    (d / "frametime.bvh").write_text(three.replace("Frame Time: 0.01", "Frame Time: 1e-300"))
    (d / "frames0.bvh").write_text(three.replace("Frames: 2", "Frames: 0"))
    (d / "frameshuge.bvh").write_text(three.replace("Frames: 2", "Frames: " + "9" * 5000))
    (d / "escape.bvh").write_text(bvh_text(3, name=lambda i: f"\x1b[31mred{i}\x1b]0;owned\x07"))
    return d


SCORE_CASES = [
    # (id, arguments, exit code, what the error line says)
    ("check-dev-zero", ["check", "/dev/zero"], 1, "score file is too large"),
    ("include-dev-zero", ["check", "zero.gds"], 1, 'cannot include "/dev/zero": include paths are relative'),
    ("include-link-to-dev-zero", ["check", "zlink.gds"], 1, "not a regular file"),
    ("include-etc-passwd", ["check", "passwd.gds"], 1, "include paths are relative"),
    ("include-leaving-the-folder", ["check", "up.gds"], 1, "it leaves the score's folder"),
    ("include-not-a-score", ["check", "txt.gds"], 1, "only score files (.gds) are included"),
    ("include-chain-60-deep", ["check", "deep.gds"], 1, "more than 32 files deep"),
    ("score-of-5-mb", ["check", "big.gds"], 1, "score file is too large"),
    ("score-of-100-gb", ["check", "sparse.gds"], 1, "score file is too large"),
    ("fmt-of-100-gb", ["fmt", "sparse.gds"], 1, "score file is too large"),
    ("binary-garbage-score", ["check", "garbage.gds"], 2, "garbage.gds:"),
    ("line-of-3-mb", ["check", "line.gds"], 1, "line is too long"),
    ("not-a-score", ["check", "notscore.txt"], 2, "not a score"),
    ("duration-1e308", ["check", "absurd-dur.gds"], 1, "duration must be"),
    ("fps-1e9", ["check", "absurd-fps.gds"], 1, "fps must be"),
    ("seed-minus-1", ["check", "absurd-seed.gds"], 1, "seed must be"),
    ("seed-1e30", ["check", "absurd-seedbig.gds"], 1, "seed must be"),
]


@pytest.mark.parametrize("case", SCORE_CASES, ids=[c[0] for c in SCORE_CASES])
def test_hostile_scores(files, case):
    _, args, code, needle = case
    rc, out, err, seconds = run(args, files)
    one_clear_error(rc, err, seconds, code, needle)
    assert "root:" not in err and "daemon" not in err  # nothing of a file that is not a score


BVH_CASES = [
    ("inspect-dev-zero", ["inspect", "/dev/zero"], "not a text file (contains NUL bytes)"),
    ("inspect-100-gb", ["inspect", "sparse.bvh"], "BVH file is too large"),
    ("binary-garbage-bvh", ["inspect", "garbage.bvh"], "garbage.bvh:"),
    ("100k-joints", ["inspect", "joints100k.bvh"], "more than 10,000 joints"),
    ("10-mb-name-line", ["inspect", "longname.bvh"], "line is too long for a BVH hierarchy"),
    ("10-mb-frame-line", ["inspect", "longframe.bvh"], "line is too long for a frame of 12 values"),
    ("frame-time-1e-300", ["inspect", "frametime.bvh"], "is not a frame rate of 0.01 to 10000 fps"),
    ("frames-0", ["inspect", "frames0.bvh"], "'Frames:' must be at least 1"),
    ("frames-5000-digits", ["inspect", "frameshuge.bvh"], "is more than a BVH file may hold"),
    ("convert-fps-1e9", ["convert", SALSA, "out.bvh", "--fps", "1e9"], "--fps must be between 0.01 and 10000"),
    ("inspect-source-fps-1e9", ["inspect", SALSA, "--source-fps", "1e9"], "--source-fps must be between"),
    ("build-source-fps-1e9", ["corpus", "build", SALSA, "-o", "x.h5", "--source-fps", "1e9"],
     "--source-fps must be between 0.01 and 10000"),
]


@pytest.mark.parametrize("case", BVH_CASES, ids=[c[0] for c in BVH_CASES])
def test_hostile_bvh_files(files, case):
    _, args, needle = case
    rc, out, err, seconds = run(args, files)
    one_clear_error(rc, err, seconds, 1, needle)
    assert not (files / "out.bvh").exists() and not (files / "x.h5").exists()


def test_frame_lines_name_their_line(files):
    rc, _, err, seconds = run(["inspect", "longframe.bvh"], files)
    one_clear_error(rc, err, seconds, 1, "longframe.bvh:22:")  # the line after the two frames


def test_escape_codes_in_joint_names_are_printed_escaped(files):
    rc, out, err, seconds = run(["inspect", "escape.bvh"], files)
    assert rc == 0 and seconds < SECONDS, err
    assert "\x1b" not in out and "\x07" not in out
    assert "\\x1b[31mred1\\x1b]0;owned\\x07" in out


def test_a_day_long_render_held_in_memory_is_refused_up_front_at_its_duration_line(files):
    # The Python API returns whole motions (`gdance render` writes frames as it renders: below).
    import engine
    from corpus.errors import GdanceError
    from engine.rendering.inputs import open_corpus_for
    from engine.rendering.offline import render_program

    program = engine.load_score(files / "day.gds")
    with pytest.raises(GdanceError, match="would need about .* GDANCE_MEMORY_BUDGET") as e:
        render_program(program, open_corpus_for(program, None))
    assert (e.value.path, e.value.line, e.value.column) == (str(files / "day.gds"), 3, 1)
    assert "writes frames as it renders" in str(e.value)


def test_a_day_long_bvh_render_is_refused_up_front_where_the_disk_has_no_room_for_it(files, monkeypatch):
    import shutil

    import engine
    from corpus.errors import GdanceError
    from engine.rendering.inputs import open_corpus_for
    from engine.rendering.offline import render_to_file

    program = engine.load_score(files / "day.gds")
    corpus = open_corpus_for(program, None)
    usage = shutil.disk_usage(files)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=4 << 30))  # 4 GiB free
    for out, size in (("day.bvh", r"10\.6"), ("day.npz", r"5\.63")):  # text and scratch / float32 twice
        with pytest.raises(GdanceError, match=rf"24 h would need about {size} GiB of disk space .* 4 GiB is free") as e:
            render_to_file(program, corpus, files / out)
        assert (e.value.path, e.value.line, e.value.column) == (str(files / "day.gds"), 3, 1)
        assert not (files / out).exists()


def test_seed_out_of_range_on_the_command_line_is_refused_like_in_a_score(files):
    rc, _, err, seconds = run(["render", "ok.gds", "-o", "ok.bvh", "--seed", "-1"], files, RENDER_SECONDS)
    one_clear_error(rc, err, seconds, 1, "--seed must be between 0 and 9.22337e+18", limit=RENDER_SECONDS)
    rc, _, score_err, _ = run(["check", "absurd-seed.gds"], files)
    assert "seed must be between 0 and 9.22337e+18" in score_err  # the same range in the same words


def test_the_valid_score_beside_them_checks_clean(files):
    rc, out, err, seconds = run(["check", "ok.gds"], files)
    assert rc == 0 and "ok (1 dancer" in out and seconds < SECONDS, err


def test_a_library_folder_may_be_included_from(files, tmp_path):
    lib = tmp_path / "library"
    lib.mkdir()
    (lib / "shared.gds").write_text("let g = 0.5\n")
    (files / "uselib.gds").write_text(HEAD + 'include "shared.gds"\n' + DANCER.replace("match }", "match gain g }"))
    rc, _, err, _ = run(["check", "uselib.gds"], files)
    assert rc == 1 and 'cannot include "shared.gds"' in err
    rc, out, err, _ = run(["check", "uselib.gds"], files, env={"GDANCE_SCORE_PATH": str(lib)})
    assert rc == 0, err


def test_the_memory_budget_can_be_set_and_the_api_checks_seeds(files, monkeypatch):
    import engine
    from corpus.errors import GdanceError
    from engine.rendering.inputs import open_corpus_for
    from engine.rendering.offline import render_program

    program = engine.load_score(files / "ok.gds")
    corpus = open_corpus_for(program, None)
    monkeypatch.setenv("GDANCE_MEMORY_BUDGET", "0.001")  # 1 MiB: not even 5 seconds fit
    with pytest.raises(GdanceError, match="more than the budget of 0.001 GiB") as e:
        render_program(program, corpus)
    assert (e.value.path, e.value.line, e.value.column) == (str(files / "ok.gds"), 3, 1)
    with pytest.raises(GdanceError, match=r"duration 2 s \(given for this render\)"):
        render_program(program, corpus, duration=2)
    monkeypatch.setenv("GDANCE_MEMORY_BUDGET", "lots")
    with pytest.raises(GdanceError, match="must be a positive number of GiB"):
        render_program(program, corpus)
    monkeypatch.delenv("GDANCE_MEMORY_BUDGET")
    for seed in (-1, 2 ** 63, 1.5, 10 ** 400):
        with pytest.raises(GdanceError, match="seed must be a whole number between 0 and"):
            render_program(program, corpus, seed=seed)


def test_midi_files_are_read_within_their_bound(tmp_path):
    from corpus.errors import GdanceError
    from engine.rendering.controllers import read_midi_file

    huge = tmp_path / "huge.mid"
    with open(huge, "wb") as fh:  # a header, a track that says it is 4 GB long, 10 GB of nothing
        fh.write(b"MThd\x00\x00\x00\x06\x00\x00\x00\x01\x01\xe0MTrk\xff\xff\xff\xff")
        fh.truncate(10 << 30)
    t0 = time.monotonic()
    with pytest.raises(GdanceError, match="MIDI file is too large"):
        read_midi_file(huge)
    with pytest.raises(GdanceError, match="MIDI file is too large|not a readable MIDI file"):
        read_midi_file("/dev/zero")
    assert time.monotonic() - t0 < SECONDS
