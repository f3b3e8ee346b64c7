"""The shipped scores: each checks clean and does what its comment says."""

from __future__ import annotations

import numpy as np
import pytest

from engine.score import (DecodeSpec, FollowSource, InterpolateSource, MatchSpec, OffsetSource, WalkSource, check_file,
                          parse)
from score_support import SCORES, salsa_catalog, shipped_scores


def prog(name: str):
    return check_file(SCORES / name, catalog=salsa_catalog())


def at(t, sig):
    return float(sig.evaluate(np.array([float(t)]), np.random.default_rng(0))[0])


def test_there_are_a_duet_and_at_least_five_more():
    names = {p.name for p in shipped_scores()}
    assert {"duet.gds", "reconstruction.gds", "random-walk.gds", "offset.gds", "interpolation.gds",
            "extrapolation.gds", "midi.gds"} <= names


@pytest.mark.parametrize("path", shipped_scores(), ids=lambda p: p.name)
def test_every_shipped_score_checks_clean(path):
    p = check_file(path, catalog=salsa_catalog())
    assert p.dancers and all(d.voices for d in p.dancers)
    assert p.corpus == "default" and p.fps == 50
    assert parse(path.read_text()).comments, "every shipped score explains itself"


def test_duet():
    p = prog("duet.gds")
    assert p.duration == 60 and p.fps == 50 and [d.name for d in p.dancers] == ["lead", "follow"]
    lead = p.voice("lead.phrase")
    assert isinstance(lead.source, OffsetSource) and isinstance(lead.source.source, FollowSource)
    assert at(0, lead.source.amount) == 0 and at(30, lead.source.amount) > 0 and at(60, lead.source.amount) == 1.5
    follow = p.dancers[1]
    kinds = {v.name: type(v.resolve) for v in follow.voices}
    assert MatchSpec in kinds.values() and DecodeSpec in kinds.values()
    between = p.voice("follow.between")
    assert isinstance(between.source, InterpolateSource)
    assert at(20, between.source.t) == 0 and at(50, between.source.t) == 1
    assert isinstance(p.voice("follow.dream").source, WalkSource)
    assert p.voice_order.index("lead.phrase") < p.voice_order.index("follow.dream")
    weights = {m.voice: (at(0, m.weight), at(60, m.weight)) for m in follow.mix}
    assert weights["look"] == (1, 0) and weights["between"] == (0, 1)


def test_reconstruction_follows_a_take_and_matches_exactly():
    (v,) = prog("reconstruction.gds").voices()
    assert isinstance(v.source, FollowSource) and isinstance(v.resolve, MatchSpec) and at(0, v.resolve.k) == 1


def test_random_walk_offset_interpolation_extrapolation():
    walks = [v.source for v in prog("random-walk.gds").voices()]
    assert {w.smooth for w in walks} == {"position", "velocity"} and all(w.limit is not None for w in walks)
    offsets = [v.source for v in prog("offset.gds").voices() if isinstance(v.source, OffsetSource)]
    assert any(not isinstance(o.amount, tuple) and at(0, o.amount) == 2 for o in offsets)
    assert any(isinstance(o.amount, tuple) and len(o.amount) == 16 for o in offsets)
    interp = prog("interpolation.gds").voice("blend.both").source
    assert isinstance(interp, InterpolateSource) and at(0, interp.t) == 0 and at(30, interp.t) == 1
    ex = prog("extrapolation.gds")
    more, less = ex.voice("beyond_second.more").source, ex.voice("beyond_first.less").source
    assert at(30, more.t) == 2.5 and at(30, less.t) == -1  # beyond b; beyond a


def test_midi_binds_density_and_other_parameters():
    p = prog("midi.gds")
    bindings = {(b.channel, b.cc): b.used_by for b in p.midi_bindings()}
    assert len(bindings) >= 3
    a = p.voice("player.a")
    assert a.density.midi_bindings() and at(0, a.density) == 16  # the default until the knob moves
    assert a.density.evaluate(np.zeros(1), None, {(1, 1): 127}).tolist() == [40]
    assert any("player.ab" in users for users in bindings.values())
