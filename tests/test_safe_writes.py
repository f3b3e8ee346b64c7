"""Writes that never surprise: the shipped corpus and read-only files are not rewritten, a
replaced file keeps its permissions, a killed writer's temporary is cleaned by the next write."""

from __future__ import annotations

import hashlib
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import corpus.store.paths as store_paths
from corpus.atomic import atomic_path, atomic_write_bytes, stale_temporaries
from corpus.errors import CorpusError
from corpus.store import add_takes, build_corpus
from engine.cli.main import main

DATA = Path(__file__).parent / "data" / "cmu_salsa"
TAKE = DATA / "61_10_scaled.bvh"


def fingerprint(p: Path) -> tuple[str, int]:
    return hashlib.sha256(p.read_bytes()).hexdigest(), stat.S_IMODE(p.stat().st_mode)


@pytest.fixture
def shipped(tmp_path, monkeypatch) -> Path:
    """A copy of the shipped corpus standing in for it (``default`` names the copy)."""
    copy = tmp_path / "package" / "default.h5"
    copy.parent.mkdir()
    copy.write_bytes(store_paths.DEFAULT_CORPUS.read_bytes())
    monkeypatch.setattr(store_paths, "DEFAULT_CORPUS", copy)
    return copy


def test_corpus_add_never_rewrites_the_shipped_corpus(shipped, tmp_path, capsys):
    before = fingerprint(shipped)
    for target in ("default", str(shipped)):
        assert main(["corpus", "add", target, str(TAKE), "--source-fps", "60"]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "embedded default corpus is never rewritten" in err and "-o NEW.h5" in err
    # -o naming the shipped corpus itself is refused too
    assert main(["corpus", "add", str(tmp_path / "x.h5"), str(TAKE), "-o", "default"]) == 1
    assert "never rewritten" in capsys.readouterr().err
    with pytest.raises(CorpusError, match="never rewritten"):
        add_takes("default", [TAKE], source_fps=60)
    assert fingerprint(shipped) == before
    assert list(shipped.parent.iterdir()) == [shipped]  # no temporary left beside it


def test_corpus_add_refuses_a_read_only_corpus(shipped, tmp_path, capsys):
    target = tmp_path / "mine.h5"
    target.write_bytes(shipped.read_bytes())
    target.chmod(0o444)
    before = fingerprint(target)
    assert main(["corpus", "add", str(target), str(TAKE), "--source-fps", "60"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "read-only" in err and "-o NEW.h5" in err
    assert fingerprint(target) == before == (before[0], 0o444)
    with pytest.raises(CorpusError, match="read-only"):  # nor is a build over it
        build_corpus([TAKE], target, models=[object()])
    assert fingerprint(target) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.h5", "package"]


def test_a_read_only_file_is_never_replaced(tmp_path):
    p = tmp_path / "out.bvh"
    p.write_bytes(b"old")
    p.chmod(0o444)
    with pytest.raises(PermissionError, match="read-only"):
        atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"old" and stat.S_IMODE(p.stat().st_mode) == 0o444
    assert list(tmp_path.iterdir()) == [p]


@pytest.mark.parametrize("mode", [0o600, 0o640, 0o664, 0o755])
def test_a_replaced_file_keeps_its_permissions(tmp_path, mode):
    p = tmp_path / "take.bvh"
    p.write_bytes(b"old")
    p.chmod(mode)
    atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"new" and stat.S_IMODE(p.stat().st_mode) == mode
    fresh = tmp_path / "fresh.bvh"
    atomic_write_bytes(fresh, b"x")
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o644


def _dead_pid() -> int:
    """The pid of a process that has ended."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_stale_temporary_is_removed_by_the_next_write(tmp_path):
    target = tmp_path / "c.h5"
    target.write_bytes(b"corpus")
    dead = tmp_path / f".c.h5.tmp-{_dead_pid()}-abc123.h5.tmp"
    dead.write_bytes(b"half a corpus")
    alive = tmp_path / f".c.h5.tmp-{os.getpid()}-def456.h5.tmp"  # a writer still running: kept
    alive.write_bytes(b"being written")
    other = tmp_path / ".other.h5.tmp-1-x.tmp"  # another target's: not this write's business
    other.write_bytes(b"")
    assert stale_temporaries(target) == [dead]
    with atomic_path(target, suffix=".h5") as tmp:
        assert tmp.name.startswith(f".c.h5.tmp-{os.getpid()}-") and tmp.name.endswith(".h5.tmp")
        tmp.write_bytes(b"new corpus")
    assert target.read_bytes() == b"new corpus"
    assert not dead.exists() and alive.exists() and other.exists()


def test_a_failed_write_leaves_neither_temporary_nor_change(tmp_path):
    target = tmp_path / "c.h5"
    target.write_bytes(b"corpus")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("killed")
    assert target.read_bytes() == b"corpus" and list(tmp_path.iterdir()) == [target]


def test_corpus_add_writes_a_new_corpus_with_output(shipped, tmp_path, capsys):
    from corpus import read_bvh, write_bvh
    from corpus.store import read_catalog

    before = fingerprint(shipped)
    new_take = tmp_path / "61_98.bvh"  # a take the shipped corpus does not have
    write_bvh(read_bvh(TAKE, fps=60).slice(0, 240), new_take)
    out = tmp_path / "mine.h5"
    assert main(["corpus", "add", "default", str(new_take), "--source-fps", "60", "-o", str(out)]) == 0
    assert "added 1 take(s)" in capsys.readouterr().out
    assert "61_98" in read_catalog(out).takes and "61_98" not in read_catalog(shipped).takes
    assert fingerprint(shipped) == before


def test_commands_refuse_a_read_only_output_in_one_line(tmp_path, capsys):
    out = tmp_path / "out.bvh"
    out.write_bytes(b"keep me")
    out.chmod(0o444)
    score = tmp_path / "s.gds"
    score.write_text('corpus default\nduration 1s\ndancer d at (0, 0, 0) { voice v { scale 8 '
                     'follow take "61_03" 2s..8s resolve match } }\n')
    for argv in (["render", str(score), "-o", str(out)], ["convert", str(TAKE), str(out)]):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "read-only file" in err and str(out) in err
    assert fingerprint(out)[1] == 0o444 and out.read_bytes() == b"keep me"
