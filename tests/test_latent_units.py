"""Latent units: a score's walk steps and limits and offsets count in the scale's median distance
between consecutive grains of a take, so ``step 1`` moves one grain's move per event and
visibly moves the dancer, and the documented offsets keep the body above the floor and within
the recordings' speeds. Checked from the output: the events' latent targets, the rendered
motion and ``gdance report``'s measures; and ``gdance corpus info`` prints the unit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from corpus.errors import CorpusError
from corpus.fk import figure_height, fk_motion
from corpus.latent_units import latent_unit, latent_units
from engine.api import load_score, score_from_text
from engine.api import render_result as render
from engine.cli.main import main
from engine.rendering.output import write_output
from engine.views import report as rp

ROOT = Path(__file__).resolve().parents[1]


def score(body: str, duration: str = "10s") -> str:
    return f"corpus default\nfps 50\nduration {duration}\nseed 3\n{body}\n"


def pose_speed(m) -> float:
    """Mean speed of the joints relative to the hips, figure heights per second: how much the
    body moves, wherever it stands."""
    pos = fk_motion(m.copy(rotations=m.rotations.astype(np.float64), root_positions=m.root_positions.astype(np.float64)))
    rel = pos - pos[:, :1]
    return float(np.linalg.norm(np.diff(rel, axis=0), axis=-1).mean() * m.fps / figure_height(m.skeleton))


def test_the_unit_is_the_median_distance_between_consecutive_grains_of_a_take():
    # take 0: 3 grains 0.5 apart; take 1: 4 grains 2 apart, 10 away from take 0 (not a hop)
    x = np.array([0, 0.5, 1.0, 11, 13, 15, 17])
    z = np.stack([x, np.zeros(7)], axis=1)
    takes = np.array([0, 0, 0, 1, 1, 1, 1])
    assert latent_unit(z, takes) == 2.0  # median of 0.5, 0.5, 2, 2, 2
    # only pairs one hop apart: grains 0 -> 1 of take 1 are 4 frames apart at hop 2
    starts = np.array([0, 2, 4, 0, 4, 6, 8])
    assert latent_unit(z, takes, starts, hop=2) == 1.25  # median of 0.5, 0.5, 2, 2
    assert latent_unit(z[:3], takes[:3], starts[:3], hop=2) == 0.5
    with pytest.raises(CorpusError, match="no take has two grains"):
        latent_unit(z[[0, 3]], takes[[0, 3]])


def test_corpus_info_prints_the_unit_of_every_scale(corpus, capsys):
    units = latent_units(corpus)
    assert units["8"] == pytest.approx(0.6232, abs=1e-3) and units["64"] == pytest.approx(5.4866, abs=1e-3)
    s = corpus.scale("64")
    same = s.take[1:] == s.take[:-1]
    assert units["64"] == np.median(np.linalg.norm(np.diff(s.latents.astype(np.float64), axis=0), axis=1)[same])
    assert main(["corpus", "info", "default", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {k: v["latent_unit"] for k, v in info["scales"].items()} == {k: round(v, 6) for k, v in units.items()}
    assert main(["corpus", "info", "default"]) == 0
    out = capsys.readouterr().out
    assert "latent unit 0.623" in out and "latent unit 5.49" in out


WALK = """dancer w at (0, 0, 0) {{
  voice v {{
    scale {scale}
    walk from take "61_07" @ 12s step {step}{limit}
    resolve decode
    density {density}
  }}
}}"""


@pytest.mark.parametrize("scale, density", [("8", "12/s"), ("64", "4/s")])
def test_walk_step_1_moves_one_unit_per_event_and_moves_the_dancer(corpus, scale, density):
    unit = latent_units(corpus)[scale]
    free = render(score_from_text(score(WALK.format(scale=scale, step=1, limit="", density=density))), corpus)
    (ev,) = free.voices
    moves = np.linalg.norm(np.diff(ev.z, axis=0), axis=1)
    assert ev.z.shape[0] > 30 and np.allclose(moves, unit, rtol=1e-9)  # position steps: exactly one unit each
    half = render(score_from_text(score(WALK.format(scale=scale, step=0.5, limit="", density=density))), corpus)
    assert np.allclose(np.linalg.norm(np.diff(half.voices[0].z, axis=0), axis=1), 0.5 * unit, rtol=1e-9)
    # The body moves: within a limit of 2 units, as much as the recordings' bodies do, over twice
    # what a walk of step 0.05 does (which barely moves).
    walk = render(score_from_text(score(WALK.format(scale=scale, step=1, limit=" limit 2", density=density))), corpus)
    still = render(score_from_text(score(WALK.format(scale=scale, step=0.05, limit=" limit 2",
                                                     density=density))), corpus)
    recorded = np.mean([pose_speed(corpus.motion(t)) for t in range(len(corpus.takes))])
    moving = pose_speed(walk.dancers["w"])
    assert moving > 0.5 * recorded and moving > 2 * pose_speed(still.dancers["w"])
    away = np.linalg.norm(walk.voices[0].z - walk.voices[0].z[0], axis=1)
    assert away.max() <= 2 * unit * (1 + 1e-9) and away.max() > unit  # the limit, in units too


OFFSETS = """dancer d at (0, 0, 0) {{
  scale {scale}
  resolve decode
  overlap 4
  voice a {{ follow take "61_09" 5s..15s }}
  voice b = offset(a, 1)
  voice c = offset(a, [{vector}])
  mix a, b, c
}}"""


@pytest.mark.parametrize("scale, dim", [("8", 16), ("64", 32)])
def test_offsets_are_latent_units_along_the_diagonal_or_along_each_dimension(corpus, scale, dim):
    unit = latent_units(corpus)[scale]
    vector = ", ".join(["2", "-0.5"] + ["0"] * (dim - 2))
    r = render(score_from_text(score(OFFSETS.format(scale=scale, vector=vector), "3s")), corpus)
    z = {ev.voice.name: ev.z for ev in r.voices}
    diag = z["b"] - z["a"]
    assert np.allclose(diag, unit / np.sqrt(dim)) and np.allclose(np.linalg.norm(diag, axis=1), unit)
    along = z["c"] - z["a"]
    assert np.allclose(along[:, :2], [2 * unit, -0.5 * unit]) and np.allclose(along[:, 2:], 0)


def check_plausible(result, corpus, tmp_path: Path, name: str) -> None:
    """No joint below the floor beyond the report's tolerance, joint speeds within its limit."""
    path = tmp_path / f"{name}.npz"
    write_output(path, result.dancers)
    rep = rp.build_report(path, corpus)
    for d in rep.dancers:
        status = {v.measure: v.status for v in d.verdicts}
        assert d.floor.frames == 0, (name, d.name, d.floor)
        assert status["speed"] == "OK" and status["novelty"] != "TOO FAR", (name, d.name, status)


def test_the_documented_offsets_keep_the_body_plausible(corpus, tmp_path):
    # the shipped offset score: 2 units along the diagonal, and a swinging vector
    check_plausible(render(load_score(ROOT / "scores" / "offset.gds"), corpus, duration=15), corpus, tmp_path,
                    "offset")
    # score-language.md's ramp to 2 units, and the top of midi.gds's offset knob (2.5 units)
    for offset in ("ramp(0 -> 2, 0s..15s, curve=exp)", "2.5"):
        text = score(f'dancer p at (0, 0, 0) {{\n  voice v {{\n    scale 8\n    follow take "61_09" 5s..35s\n'
                     f'    offset {offset}\n    resolve decode\n  }}\n}}', "15s")
        check_plausible(render(score_from_text(text), corpus), corpus, tmp_path, "ramp")
    # the duet's lead, offset up to 1.5 units at scale 64 by 50 s
    check_plausible(render(load_score(ROOT / "scores" / "duet.gds"), corpus), corpus, tmp_path, "duet")
