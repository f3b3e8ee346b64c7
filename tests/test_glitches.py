"""Glitch cleaning on real recordings: the lead's listed tracking glitches are found and
repaired; the follow takes, which have none, come out unchanged; the corpus keeps the repairs."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from corpus import read_bvh
from corpus.glitches import clean_motion, find_glitches, repaired_pairs

DATA = Path(__file__).parent / "data"
LEAD = DATA / "cmu_salsa_lead"
FOLLOW = DATA / "cmu_salsa"
TRIM = 8
#: tests/data/cmu_salsa_lead/README.md: frames whose root step is over 4 cm
LISTED = {"60_03": [916], "60_04": [346, 347, 350], "60_06": [1008], "60_09": [387, 393, 394, 395],
          "60_10": [317, 356, 361, 366], "60_13": [625, 626, 627, 628, 635], "60_15": [733]}


def _steps(m) -> np.ndarray:
    p = m.root_positions.astype(np.float64)[TRIM:]
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


@pytest.mark.parametrize("take", sorted(LISTED))
def test_every_listed_lead_glitch_is_found_and_repaired(take):
    m = read_bvh(LEAD / f"{take}_scaled.bvh", fps=60)
    assert _steps(m).max() > 0.04  # the recording as it is: a jump of over 4 cm (the README's list)
    cleaned, glitches = clean_motion(m, start=TRIM)
    spiking = set(np.concatenate([g.frames for g in glitches]).tolist())
    assert set(LISTED[take]) <= spiking
    steps = _steps(cleaned)
    assert steps.max() <= 2.0 * np.percentile(steps, 99.9)
    assert steps.max() < 0.025  # under the follow takes' largest real step (2.6 cm)
    # Only the repaired frames changed, and the repair record names each of them.
    pairs = repaired_pairs(glitches)
    pos_changed = np.flatnonzero(np.any(cleaned.root_positions != m.root_positions, axis=1))
    assert set(pos_changed.tolist()) <= set(pairs[pairs[:, 1] == -1, 0].tolist())
    rot_changed = np.argwhere(np.any(cleaned.rotations != m.rotations, axis=2))
    assert {tuple(r) for r in rot_changed.tolist()} <= {tuple(r) for r in pairs[pairs[:, 1] >= 0].tolist()}
    assert 0 in glitches[0].joints  # the hip's rotation jumps with its position


@pytest.mark.parametrize("path", sorted(FOLLOW.glob("*.bvh")), ids=lambda p: p.stem[:5])
def test_follow_takes_are_left_exactly_as_recorded(path):
    m = read_bvh(path, fps=60)
    cleaned, glitches = clean_motion(m, start=TRIM)
    assert glitches == []
    assert np.array_equal(cleaned.root_positions, m.root_positions)
    assert np.array_equal(cleaned.rotations, m.rotations)


def test_a_single_frame_spike_is_interpolated_away(salsa_take):
    m = salsa_take.copy()
    p = m.root_positions.copy()
    p[500] += np.array([0.0, 0.05, 0.03], np.float32)  # a 6 cm jump out and back
    m.root_positions = p
    glitches = find_glitches(m, start=TRIM)
    assert len(glitches) == 1 and glitches[0].start <= 500 < glitches[0].stop
    assert glitches[0].offset == 0.0
    cleaned, _ = clean_motion(m, start=TRIM)
    err = np.linalg.norm(cleaned.root_positions[500] - salsa_take.root_positions[500])
    assert err < 0.005  # back within half a typical step of the true position


def test_build_cleans_by_default_and_keeps_takes_on_request(tmp_path, gdance_cmd):
    from corpus.store import Corpus, read_info

    from test_store import tiny_models

    takes = [LEAD / "60_15_scaled.bvh", FOLLOW / "61_15_scaled.bvh"]
    m = read_bvh(takes[0], fps=60)
    models = tiny_models(m.skeleton, m.animated_joints())
    from corpus.store import build_corpus

    clean = build_corpus(takes, tmp_path / "clean.h5", models, fps=50, source_fps=60)
    kept = build_corpus(takes, tmp_path / "kept.h5", models, fps=50, source_fps=60, clean=False)
    c, k = Corpus.open(clean), Corpus.open(kept)
    t = c.take_index("60_15")
    assert c.takes[t].cleaned and 733 in c.takes[t].repaired_frames.tolist()
    assert not k.takes[t].cleaned and k.takes[t].repairs.shape == (0, 2)
    assert c.takes[1].cleaned and c.takes[1].repairs.shape == (0, 2)  # the follow take: nothing to repair
    # The corpus's root motion: the jump is gone from the cleaned one only.
    def largest_step(corpus, ti):
        tk = corpus.takes[ti]
        p = corpus.root_position[tk.frame_offset:tk.frame_offset + tk.frames]
        return np.linalg.norm(np.diff(p, axis=0), axis=1).max()
    assert largest_step(k, t) > 0.1 and largest_step(c, t) < 0.03
    np.testing.assert_array_equal(c.rotations[c.takes[1].frame_offset:], k.rotations[k.takes[1].frame_offset:])
    info = read_info(clean)
    assert info["take_list"][0]["repaired_frames"][:1] and info["take_list"][1]["repaired_frames"] == []


def test_inspect_lists_suspected_glitches(gdance_cmd):
    out = subprocess.run(gdance_cmd + ["inspect", str(LEAD / "60_10_scaled.bvh"), "--source-fps", "60", "--json"],
                         capture_output=True, text=True, check=True).stdout
    glitches = json.loads(out)["glitches"]
    assert len(glitches) == 2 and all("hip" in g["joints"] for g in glitches)
    text = subprocess.run(gdance_cmd + ["inspect", str(FOLLOW / "61_10_scaled.bvh")],
                          capture_output=True, text=True, check=True).stdout
    assert "none suspected" in text
