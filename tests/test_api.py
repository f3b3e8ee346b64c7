"""The public Python API: light imports, docs/api.md against __all__, helpers, API == CLI bytes,
and performances stepped from Python."""

from __future__ import annotations

import inspect
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import corpus
import engine
from engine.rendering.controllers import ControllerTimeline

ROOT = Path(__file__).resolve().parents[1]

CAUSAL_SCORE = """corpus default
fps 50
duration 3s
seed 11
dancer d {
  scale 8
  voice a {
    follow take "61_03" 2s..20s loop
    resolve match k=4 join=1
    density midi cc 1 ch 1 -> 2..40/s default 10
    gain midi cc 7 ch 2 -> 0.2..1 default 1
  }
}
"""


@pytest.fixture(scope="module")
def default_corpus():
    return corpus.open("default")


# ---- imports --------------------------------------------------------------------------------------

def test_importing_the_packages_and_checking_a_score_loads_neither_torch_nor_faiss():
    code = ("import sys, corpus, engine\n"
            "engine.load_score('scores/duet.gds')\n"
            "corpus.read_catalog('default')\n"
            "heavy = [m for m in ('torch', 'faiss') if m in sys.modules]\n"
            "assert not heavy, heavy\n"
            "corpus.GrainModel\n"  # a lazy name does load torch, on first use
            "assert 'torch' in sys.modules\n")
    out = subprocess.run([sys.executable, "-c", code], check=False, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_engine_render_is_the_function_whatever_is_imported():
    import importlib

    for layer in ("engine.score", "engine.rendering.offline", "engine.live.performance", "engine.views.report",
                  "engine.cli.main", "engine.api"):
        importlib.import_module(layer)
    assert inspect.isfunction(engine.render) and engine.render.__module__ == "engine.api"
    assert type(sys.modules["engine"]) is types.ModuleType  # a plain package, no class swapped in


# ---- docs/api.md and the names --------------------------------------------------------------------

def _documented(package: str) -> list[str]:
    text = (ROOT / "docs" / "api.md").read_text()
    return re.findall(rf"^\| `{package}\.([A-Za-z_][A-Za-z0-9_]*)` \|", text, flags=re.MULTILINE)


@pytest.mark.parametrize("package", [corpus, engine], ids=["corpus", "engine"])
def test_docs_api_lists_exactly_the_public_names(package):
    documented = _documented(package.__name__)
    assert len(documented) == len(set(documented)), "a name is listed twice in docs/api.md"
    assert set(documented) - set(package.__all__) == set(), "documented but not in __all__"
    assert set(package.__all__) - set(documented) == set(), "in __all__ but not in docs/api.md"


@pytest.mark.parametrize("package", [corpus, engine], ids=["corpus", "engine"])
def test_every_public_name_exists_has_a_docstring_and_typed_signature(package):
    for name in package.__all__:
        obj = getattr(package, name)
        assert (obj.__doc__ or "").strip(), f"{package.__name__}.{name} has no docstring"
        if inspect.isfunction(obj):
            sig = inspect.signature(obj)
            assert sig.return_annotation is not inspect.Signature.empty, f"{name}: no return type"
            untyped = [p for p in sig.parameters.values()
                       if p.annotation is inspect.Parameter.empty and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)]
            assert not untyped, f"{package.__name__}.{name}: untyped parameters {untyped}"


def test_old_corpus_names_still_work():
    for name in ("BVHError", "CorpusError", "EndSite", "GdanceError", "Motion", "Skeleton", "figure_height",
                 "fk_motion", "format_bvh", "forward_kinematics", "parse_bvh", "read_bvh", "write_bvh"):
        assert name in corpus.__all__
    from corpus import fk, quat  # submodules still import through the package

    assert callable(quat.multiply) and callable(fk.forward_kinematics)


# ---- corpus helpers -------------------------------------------------------------------------------

def test_encode_decode_nearest_and_grains_to_motion_on_the_default_corpus(default_corpus):
    c = default_corpus
    ids = np.array([3, 40, 500])
    grains = c.grain_features("8", ids)
    z = corpus.encode(c, grains, "8")
    assert z.shape == (3, c.scale("8").latent_dim) and z.dtype == np.float32
    # The stored codes are what the embedded model gives for the same grains.
    np.testing.assert_allclose(z, c.latents("8")[ids], atol=1e-3)
    found = corpus.nearest(c, z[1], k=5, scale="8")
    assert found.ids.shape == (5,) and found.ids[0] == 40 and np.all(np.diff(found.distances) >= 0)
    back = corpus.decode(c, z, "8")
    assert back.rotations.shape == grains.rotations.shape
    np.testing.assert_allclose(np.linalg.norm(back.rotations, axis=-1), 1.0, atol=1e-4)
    m = corpus.grains_to_motion(back, c.skeleton, ids=[2, 0])
    assert m.num_frames == 2 * 8 and m.fps == c.fps
    np.testing.assert_allclose(m.root_positions[[0, 8]][:, [0, 2]], 0.0, atol=1e-6)  # each from the origin
    np.testing.assert_allclose(m.root_positions[8:, 1], back.root_height[0], rtol=1e-6)


# ---- rendering: API and CLI give the same bytes ----------------------------------------------------

def test_api_render_and_cli_render_write_identical_bvh(tmp_path: Path, gdance_cmd):
    score = ROOT / "scores" / "duet.gds"
    cli_out = tmp_path / "cli.bvh"
    run = subprocess.run([*gdance_cmd, "render", str(score), "-o", str(cli_out), "--seed", "5", "--duration", "2",
                          "--no-progress"], check=False, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    dancers = engine.render(score, seed=5, duration=2)
    api_out = engine.write_output(tmp_path / "api.bvh", dancers)[0]
    assert api_out.read_bytes() == cli_out.read_bytes()
    assert list(dancers) == ["lead", "follow"] and all(m.num_frames == 100 for m in dancers.values())
    other = engine.render(score, seed=6, duration=2)
    assert any(not np.array_equal(other[n].rotations, dancers[n].rotations) for n in dancers)  # the seed is used


def test_render_takes_text_programs_and_paths_alike():
    text = (ROOT / "scores" / "reconstruction.gds").read_text()
    from_text = engine.render(text, duration=1)
    from_path = engine.render(ROOT / "scores" / "reconstruction.gds", duration=1)
    from_program = engine.render(engine.score_from_text(text), duration=1)
    for a, b in ((from_text, from_path), (from_text, from_program)):
        assert list(a) == list(b)
        for n in a:
            assert np.array_equal(a[n].rotations, b[n].rotations)
    result = engine.render_result(text, duration=1)
    assert isinstance(result, engine.RenderResult) and result.stats.frames == 50


# ---- performances ---------------------------------------------------------------------------------

def test_a_performance_stepped_from_python_equals_the_offline_render_of_its_controllers():
    perf = engine.Performance(CAUSAL_SCORE)
    from engine.live.loop import LiveSource

    assert isinstance(perf, LiveSource) and perf.bindings() == {(1, 1), (2, 7)}
    values = []
    perf.set((2, 7), 1.0)
    for k in range(perf.num_frames):
        if k % 15 == 0:
            values.append(perf.set((1, 1), 12 + 10 * np.sin(k / 20)))
        if k == 90:
            perf.set((2, 7), 0.5)
        poses = perf.next_frame()
        assert len(poses) == 1 and poses[0][1].shape == (corpus.open("default").skeleton.num_joints, 4)
    assert perf.done and len(set(values)) > 3
    take = perf.motions()[0]
    offline = engine.render(CAUSAL_SCORE, controllers=perf.timeline)["d"]
    assert np.array_equal(take.rotations, offline.rotations)
    assert np.array_equal(take.root_positions, offline.root_positions)
    plain = engine.render(CAUSAL_SCORE)["d"]
    assert not np.array_equal(take.rotations, plain.rotations)  # the controllers did something
    assert perf.renders <= len(perf.timeline)
    with pytest.raises(corpus.GdanceError, match="over"):
        perf.next_frame()


def test_performance_costs_nothing_without_changes_and_refuses_the_past():
    perf = engine.Performance(CAUSAL_SCORE, duration=1)
    perf.set((1, 1), 20.0)
    perf.set((2, 7), 1.0)
    list(perf.frames(10))
    assert perf.renders == 1
    v = perf.set((1, 1), 20.0)  # the same controller value again: no new render
    list(perf.frames(5))
    assert perf.renders == 1 and perf.frame == 15
    assert abs(perf.bound_parameters()["ch 1 cc 1"] - 20.0) < 0.6 and 0 <= v <= 127
    with pytest.raises(corpus.GdanceError, match="already played"):
        perf.set_controller(1, 1, 3, time=0.1)
    with pytest.raises(corpus.GdanceError, match="binds no parameter"):
        perf.set((3, 3), 1.0)
    with pytest.raises(corpus.GdanceError, match="0..127"):
        perf.set_controller(1, 1, 200)


def test_a_performance_plays_in_the_live_loop(tmp_path: Path):
    from engine.live.loop import TimelinePlayer, run_live

    first = engine.Performance(CAUSAL_SCORE, duration=1)
    first.set_controller(1, 1, 90)
    first.set_controller(2, 7, 127)
    list(first.frames())
    played = engine.Performance(CAUSAL_SCORE, duration=1)
    result = run_live(played, midi_in=TimelinePlayer(first.timeline), realtime=False, status=False,
                      take_path=tmp_path / "take.bvh")
    assert result.frames == 50
    back = engine.read_dancers_bvh(tmp_path / "take.bvh")["d"]
    assert back.num_frames == 50
    assert np.array_equal(played.motions()[0].rotations, first.motions()[0].rotations)


def test_a_real_time_loop_renders_on_the_performances_thread_and_the_take_replays(tmp_path: Path):
    """run_live in real time renders on the performance's own thread (started before the clock,
    stopped after the loop), and the take is still the offline render of what was applied."""
    import threading

    from engine.live.loop import TimelinePlayer, run_live

    score = CAUSAL_SCORE.replace("duration 3s", "duration 1s")
    sweep = ControllerTimeline([(j / 50, 1, 1, (j * 29) % 128) for j in range(3, 50, 4)])
    played = engine.Performance(score, control_delay=2)
    result = run_live(played, midi_in=TimelinePlayer(sweep), realtime=True, status=False,
                      take_path=tmp_path / "take.bvh")
    assert result.frames == 50 and not played.running
    assert not [t for t in threading.enumerate() if t.name == "gdance-render"]
    assert list(result.timeline) == list(sweep)  # applied at the times they were recorded with
    assert played.blocks > 0 and played.renders > 1
    offline = engine.render(score, controllers=result.timeline)["d"]
    take = engine.read_dancers_bvh(tmp_path / "take.bvh")["d"]
    assert np.array_equal(played.motions()[0].rotations, offline.rotations)
    assert take.num_frames == 50


def test_a_controller_first_set_after_the_start_keeps_its_default_before():
    perf = engine.Performance(CAUSAL_SCORE, duration=1.5)
    list(perf.frames(20))
    assert perf.renders == 1
    perf.set((1, 1), 30.0)  # first message at 0.4 s: the binding's default (10/s) holds before it
    assert len(list(perf.frames())) == 55 and perf.renders <= 2  # 2 if frames at 0.4 s were rendered ahead
    offline = engine.render(CAUSAL_SCORE, duration=1.5, controllers=perf.timeline)["d"]
    plain = engine.render(CAUSAL_SCORE, duration=1.5)["d"]
    take = perf.motions()[0]
    assert np.array_equal(take.rotations, offline.rotations)
    assert np.array_equal(take.rotations[:20], plain.rotations[:20])
    assert not np.array_equal(take.rotations, plain.rotations)
