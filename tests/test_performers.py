"""Performers: who danced each take (takes.csv, the CMU name pattern, --performer), stored in the
corpus, listed by `corpus info`, and a score restricted to one performer's grains."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from corpus.errors import CorpusError
from corpus.store import Corpus, build_corpus, read_catalog, read_info
from corpus.store.performers import performer_from_name, performer_of
from engine.rendering.offline import render_program
from engine.score import check_text
from engine.score.diagnostics import ScoreError

DATA = Path(__file__).parent / "data"
LEAD_TAKE = DATA / "cmu_salsa_lead" / "60_10_scaled.bvh"
FOLLOW_TAKE = DATA / "cmu_salsa" / "61_10_scaled.bvh"  # the same recorded duet, the other dancer


@pytest.fixture(scope="module")
def couple(tmp_path_factory) -> Path:
    """A corpus of one recorded duet, both dancers; performers from takes.csv. Small random
    models encode it (the default models' encode-time refinement takes minutes on 2 cores;
    which grains a restriction allows does not depend on the model)."""
    from corpus import read_bvh

    from test_store import tiny_models

    folder = tmp_path_factory.mktemp("couple")
    for p in (LEAD_TAKE, FOLLOW_TAKE):
        shutil.copy(p, folder / p.name)
    (folder / "takes.csv").write_text("file,performer,notes\n60_*.bvh,lead,subject 60\n61_*.bvh,follow,\n")
    out = folder / "couple.h5"
    m = read_bvh(LEAD_TAKE, fps=60)
    build_corpus([folder], out, tiny_models(m.skeleton, m.animated_joints()), fps=50, source_fps=60)
    return out


def score(path: Path, body: str) -> str:
    return f'corpus "{path}"\nduration 6s\nseed 3\nscale 8\n{body}\n'


def takes_used(result, corpus: Corpus, dancer: str) -> set[str]:
    s = corpus.scales["8"]
    used = set()
    for ev in result.voices:
        if ev.voice.dancer == dancer and ev.grains is not None:
            g = ev.grains[ev.grains >= 0]
            used |= {corpus.takes[int(t)].name for t in np.unique(s.take[g])}
    return used


def test_performers_come_from_the_manifest_and_are_listed(couple, gdance_cmd):
    cat = read_catalog(couple)
    assert cat.performers == {"lead": ("60_10",), "follow": ("61_10",)}
    info = json.loads(subprocess.run(gdance_cmd + ["corpus", "info", str(couple), "--json"], capture_output=True,
                                     text=True, check=True).stdout)
    assert [p["name"] for p in info["performers"]] == ["lead", "follow"]
    assert {t["name"]: t["performer"] for t in info["take_list"]} == {"60_10": "lead", "61_10": "follow"}
    text = subprocess.run(gdance_cmd + ["corpus", "info", str(couple)], capture_output=True, text=True,
                          check=True).stdout
    assert "performers lead (1 take" in text


def test_a_score_restricted_to_the_lead_uses_only_lead_takes(couple):
    c = Corpus.open(couple)
    body = """
dancer lead_d {
  performer lead
  voice v { walk from origin step 3 }
}
dancer free {
  voice v { walk from origin step 3 }
}
dancer follow_d {
  performer follow
  voice v { walk from take "61_10" @ 5s step 3 }
}"""
    result = render_program(check_text(score(couple, body), read_catalog(couple)), c)
    assert takes_used(result, c, "lead_d") == {"60_10"}
    assert takes_used(result, c, "follow_d") == {"61_10"}
    # The same walk unrestricted lands on both dancers' grains.
    assert takes_used(result, c, "free") == {"60_10", "61_10"}


def test_a_performer_the_corpus_lacks_is_a_check_error_with_a_suggestion(couple):
    with pytest.raises(ScoreError) as e:
        check_text(score(couple, 'dancer d {\n  performer leed\n  voice v { follow take "60_10" }\n}'),
                   read_catalog(couple))
    msg = e.value.render()
    assert "no performer leed" in msg and "did you mean lead" in msg and ":6:3" in msg


def test_a_voice_cannot_follow_another_performers_take(couple):
    with pytest.raises(ScoreError) as e:
        check_text(score(couple, 'dancer d {\n  performer lead\n  voice v { follow take "61_10" }\n}'),
                   read_catalog(couple))
    assert "61_10" in e.value.render() and "follow's" in e.value.render()


def test_performer_round_trips_through_fmt(couple):
    from engine.score.format import format_score
    from engine.score.parser import parse

    text = score(couple, 'performer lead\ndancer d {\n  performer "subject 60"\n  voice v { follow take "60_10" }\n}')
    once = format_score(parse(text))
    assert "performer lead" in once and 'performer "subject 60"' in once
    assert format_score(parse(once)) == once


def test_name_pattern_option_and_old_corpora(tmp_path):
    assert performer_from_name("60_03") == "60" and performer_from_name("take_a") == ""
    p = tmp_path / "x" / "60_03_scaled.bvh"
    p.parent.mkdir()
    assert performer_of(p, "60_03") == "60"
    assert performer_of(p, "60_03", override="Ana") == "Ana"
    (p.parent / "takes.csv").write_text("file,performer\n*,Bo\n")
    assert performer_of(p, "60_03") == "Bo"
    (p.parent / "takes.csv").write_text("name,who\nx,y\n")
    with pytest.raises(CorpusError, match="file and performer"):
        performer_of(p, "60_03")
    with pytest.raises(CorpusError, match="invalid performer"):
        performer_of(p, "60_03", override=" ")
    # The embedded default corpus: both partners of the CMU couple, named by the takes.csv
    # files of tests/data/cmu_salsa (follow) and tests/data/cmu_salsa_lead (lead).
    trials = (1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 13, 15)
    assert read_catalog("default").performers == {"follow": tuple(f"61_{k:02d}" for k in trials),
                                                  "lead": tuple(f"60_{k:02d}" for k in trials)}
    assert [(p["name"], p["takes"]) for p in read_info("default")["performers"]] == [("follow", 12), ("lead", 12)]


def test_the_recorded_couple_is_the_duet_reference(tmp_path):
    from corpus import figure_height, quat, read_bvh
    from corpus.duet import pair_relation, recorded_couples, relation_summary

    assert recorded_couples(["60_10", "61_10", "61_11", "x"], [5, 5, 5, 5], ["lead", "follow", "follow", ""]) == [(0, 1)]
    assert recorded_couples(["60_10", "61_10"], [5, 6], ["lead", "follow"]) == []  # not captured together
    a, b = read_bvh(LEAD_TAKE, fps=60), read_bvh(FOLLOW_TAKE, fps=60)
    yaw = lambda m: quat.yaw(m.rotations[8:, 0].astype(np.float64))  # noqa: E731
    d, f = pair_relation(a.root_positions[8:], yaw(a), b.root_positions[8:], yaw(b))
    r = relation_summary(d, f, figure_height(a.skeleton))
    # tests/data/cmu_salsa_lead/README.md: the partners' hips are about 0.6 units (half a height) apart
    assert 0.3 < r["distance_p50"] < 0.7 and r["distance_p10"] > 0.15
    assert r["face_to_face"] > 0.3  # salsa partners mostly face each other


def test_report_on_a_duet_compares_with_the_recorded_couple(couple, tmp_path):
    from engine.rendering.offline import render_to_file
    from engine.views.report import build_report, report_json, summary_lines

    c = Corpus.open(couple)
    body = """
dancer lead_d at (0, 0, 0) {
  performer lead
  voice v { follow take "60_10" 0s..10s }
}
dancer follow_d at (0.6, 0, 0) facing 180 {
  performer follow
  voice v { follow take "61_10" 0s..10s }
}"""
    out = tmp_path / "duet.bvh"
    render_to_file(check_text(score(couple, body), read_catalog(couple)), c, out)
    rep = build_report(out, c, "8")
    j = report_json(rep)["duet"]
    assert j["dancers"] == ["lead_d", "follow_d"] and j["recorded_couples"] == ["60_10+61_10"]
    assert j["render"]["frames"] > 0 and j["recorded"]["distance_p50"] > 0
    assert any(line.startswith("duet lead_d + follow_d") for line in summary_lines(rep))
