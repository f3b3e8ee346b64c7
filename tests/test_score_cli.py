"""`gdance check` and `gdance fmt` as a user runs them (subprocesses)."""

from __future__ import annotations

import subprocess
import sys

from score_support import ROOT, SCORES, run_gdance, shipped_scores


def test_check_passes_every_shipped_score_without_torch_or_faiss(tmp_path):
    paths = [str(p) for p in shipped_scores()]
    r, heavy = run_gdance(["check"] + paths, tmp_path)
    assert r.returncode == 0, r.stderr
    assert heavy == [], f"gdance check imported {heavy}"
    lines = r.stdout.splitlines()
    assert len(lines) == len(paths) and all(": ok (" in line for line in lines)
    assert any("duet.gds: ok (2 dancers, 4 voices, 60 s at 50 fps)" in line for line in lines)


def test_the_real_command_line_imports_no_torch_for_check(tmp_path):
    code = (
        "import sys\n"
        "from engine.cli.main import main\n"
        f"rc = main(['check', '--corpus', {str(tmp_path / 'missing.h5')!r}, {str(SCORES / 'duet.gds')!r}])\n"
        "assert rc == 1, rc\n"
        "import corpus.store\n"
        "heavy = [m for m in ('torch', 'faiss') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=str(ROOT))
    assert r.returncode == 0, r.stderr
    assert "gdance check: error: " in r.stderr and "corpus file not found" in r.stderr


def test_check_reports_every_problem_and_exits_1(tmp_path):
    bad = tmp_path / "bad.gds"
    line = '  voice v { scale 8 follow take "61_08" gain 2 }'
    bad.write_text(f"fps 50\nduration 60s\ndancer d {{\n{line}\n}}\n")
    r, _ = run_gdance(["check", str(bad), str(SCORES / "duet.gds")], tmp_path)
    assert r.returncode == 1
    err = r.stderr.splitlines()
    col = line.index("follow") + 1
    assert err[0] == f'{bad}:4:{col}: unknown take "61_08"'
    assert err[1] == "    " + line
    assert err[2] == "    " + " " * (col - 1) + "^"
    assert err[3].startswith("  expected a take of the corpus: 60_01, 60_02")
    assert err[4] == f"{bad}:4:{line.index('2 }') + 1}: gain must be between 0 and 1, got 2"
    assert "duet.gds: ok" in r.stdout


def test_syntax_errors_exit_2(tmp_path):
    bad = tmp_path / "bad.gds"
    bad.write_text("fps 50\ndancer d { voice v { density 8/s window hann( } }\n")
    r, _ = run_gdance(["check", "-q", str(bad)], tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines()[0] == f"{bad}:2:47: unexpected '}}': 'hann(' opened at line 2 is not closed"
    assert "  expected ')', 'alpha', 'floor' or 'sigma'" in r.stderr.splitlines()


def test_fmt_prints_checks_and_writes(tmp_path):
    messy = tmp_path / "messy.gds"
    messy.write_text("fps 50 duration 10s  # short\ndancer d{voice v{scale 8 source origin}}\n")
    r, _ = run_gdance(["fmt", str(messy)], tmp_path)
    assert r.returncode == 0
    assert r.stdout == ("fps 50\nduration 10s  # short\n\ndancer d {\n  voice v {\n    scale 8\n    source origin\n"
                        "  }\n}\n")
    r, _ = run_gdance(["fmt", "--check", str(messy)], tmp_path)
    assert r.returncode == 1 and "not in canonical form" in r.stderr
    r, _ = run_gdance(["fmt", "--write", str(messy)], tmp_path)
    assert r.returncode == 0 and messy.read_text().startswith("fps 50\nduration 10s  # short\n")
    r, _ = run_gdance(["fmt", "--check", str(messy)] + [str(p) for p in shipped_scores()], tmp_path)
    assert r.returncode == 0, r.stderr
    broken = tmp_path / "broken.gds"
    broken.write_bytes(b"fps (\n")
    r, _ = run_gdance(["fmt", "--write", str(broken)], tmp_path)
    assert r.returncode == 2 and broken.read_bytes() == b"fps (\n"


def test_check_reports_every_syntax_mistake_and_json_for_editors(tmp_path):
    import json

    six = ROOT / "tests" / "data" / "six_mistakes.gds"
    r, heavy = run_gdance(["check", str(six)], tmp_path)
    assert r.returncode == 2 and heavy == [] and "Traceback" not in r.stderr
    located = [line for line in r.stderr.splitlines() if line.startswith(str(six) + ":")]
    assert [tuple(map(int, line.split(":")[1:3])) for line in located] == [
        (10, 5), (11, 25), (15, 23), (16, 16), (20, 1), (21, 25)]
    r, _ = run_gdance(["check", "--json", str(six), str(SCORES / "duet.gds")], tmp_path)
    assert r.returncode == 2 and r.stderr == ""
    found = json.loads(r.stdout)
    assert [(d["line"], d["col"]) for d in found] == [(10, 5), (11, 25), (15, 23), (16, 16), (20, 1), (21, 25)]
    assert found[0] == {"file": str(six), "line": 10, "col": 5, "end_line": 10, "end_col": 11, "severity": "error",
                        "message": "unexpected name 'densty' (did you mean 'density'?)", "hint": found[0]["hint"]}
    assert "density" in found[0]["hint"]
    bad = tmp_path / "bad.gds"
    bad.write_text('fps 50\nduration 60s\ndancer d {\n  voice v { scale 8 follow take "61_08" gain 2 }\n}\n')
    r, _ = run_gdance(["check", "--json", str(bad)], tmp_path)
    found = json.loads(r.stdout)
    assert r.returncode == 1 and [(d["line"], d["col"], d["end_col"]) for d in found] == [(4, 21, 40), (4, 46, 47)]
