"""Parameter signals (engine.score.signals): shapes, randomness, MIDI, bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.score import signals as S

T = np.linspace(0.0, 10.0, 101)


def rng(seed=0):
    return np.random.default_rng(seed)


# ---- constants, arithmetic, bounds -------------------------------------------------------------

def test_const_and_scalar_times():
    assert S.Const(3.5).evaluate(2.0).tolist() == [3.5]
    out = S.Const(2).evaluate(T)
    assert out.shape == T.shape and out.dtype == np.float64 and np.all(out == 2)


def test_arithmetic_and_interval_bounds():
    a = S.ramp(1, 3, 0, 10)
    b = S.BinOp("*", a, S.Const(-2))
    np.testing.assert_allclose(b.evaluate(T), -2 * a.evaluate(T))
    assert b.bounds() == (-6, -2)
    assert S.BinOp("-", a, S.Const(1)).bounds() == (0, 2)
    assert S.BinOp("/", S.Const(1), a).bounds() == (1 / 3, 1)
    assert S.BinOp("/", S.Const(1), S.ramp(-1, 1, 0, 10)).bounds() == (-math.inf, math.inf)
    assert S.Neg(a).bounds() == (-3, -1)
    clipped = S.Clip(S.Gauss(S.Const(0), S.Const(10)), -1, 1)
    v = clipped.evaluate(T, rng())
    assert v.min() >= -1 and v.max() <= 1 and clipped.bounds() == (-1, 1)
    assert S.Round(S.Const(2.6)).evaluate(0).tolist() == [3.0]


def test_random_signals_need_a_generator():
    with pytest.raises(ValueError, match="random"):
        S.Uniform(S.Const(0), S.Const(1)).evaluate(T)
    assert S.Uniform(S.Const(0), S.Const(1)).is_random and not S.ramp(0, 1, 0, 1).is_random
    assert S.BinOp("+", S.Const(1), S.Brown(0, 1, S.Const(0.1))).is_random


# ---- ramps, envelopes, curves -----------------------------------------------------------------

def test_ramp_holds_outside_its_span_and_is_linear_inside():
    r = S.ramp(0, 10, 2, 8)
    v = r.evaluate(np.array([0.0, 2.0, 5.0, 8.0, 9.0]))
    np.testing.assert_allclose(v, [0, 0, 5, 10, 10])


def test_exp_between_same_sign_values_is_geometric():
    r = S.ramp(2, 40, 0, 10, S.Curve("exp"))
    v = r.evaluate(np.array([0.0, 5.0, 10.0]))
    np.testing.assert_allclose(v, [2, math.sqrt(80), 40])
    down = S.ramp(40, 2, 0, 10, S.Curve("exp")).evaluate(np.array([5.0]))
    np.testing.assert_allclose(down, [math.sqrt(80)])


def test_exp_through_zero_bends_like_growth_or_decay():
    grow = S.ramp(0, 1.5, 0, 10, S.Curve("exp")).evaluate(np.array([0.0, 5.0, 10.0]))
    assert grow[0] == 0 and grow[2] == pytest.approx(1.5) and grow[1] < 0.75 / 2  # slow start
    decay = S.ramp(1.5, 0, 0, 10, S.Curve("exp")).evaluate(np.array([5.0]))
    assert decay[0] < 0.75  # falls fast first
    k = S.ramp(0, 1, 0, 1, S.Curve("exp", 3.0)).evaluate(np.array([0.5]))
    assert k[0] == pytest.approx((math.exp(1.5) - 1) / (math.exp(3) - 1))
    flat = S.ramp(0, 1, 0, 1, S.Curve("exp", 0.0)).evaluate(np.array([0.25]))
    assert flat[0] == pytest.approx(0.25)


def test_sine_and_step_curves():
    s = S.ramp(0, 1, 0, 1, S.Curve("sine")).evaluate(np.array([0.25, 0.5, 0.75]))
    np.testing.assert_allclose(s, [0.5 - 0.5 * math.cos(math.pi / 4), 0.5, 0.5 + 0.5 * math.cos(math.pi / 4)])
    step = S.ramp(0, 1, 0, 1, S.Curve("step")).evaluate(np.array([0.0, 0.5, 0.999, 1.0]))
    np.testing.assert_allclose(step, [0, 0, 0, 1])
    stairs = S.ramp(0, 1, 0, 1, S.Curve("step", 4)).evaluate(np.array([0.1, 0.3, 0.6, 0.9, 1.0]))
    np.testing.assert_allclose(stairs, [0, 0.25, 0.5, 0.75, 1])


def test_envelope_breakpoints_jumps_and_moving_levels():
    env = S.Env((0.0, 2.0, 2.0, 6.0), (S.Const(0), S.Const(1), S.Const(3), S.ramp(0, 10, 0, 10)))
    v = env.evaluate(np.array([1.0, 2.0, 4.0, 6.0, 10.0]))
    # 1: halfway 0->1; 2: the jump to 3; 4: halfway from 3 to the moving level (4 at t=4)
    np.testing.assert_allclose(v, [0.5, 3.0, 3.5, 6.0, 10.0])
    assert env.bounds() == (0, 10)


# ---- sequences ----------------------------------------------------------------------------------

def _items(*vals):
    return tuple(S.Const(v) for v in vals)


def test_seq_cycles_per_event_and_per_span():
    per_event = S.Seq(_items(1, 2, 3)).evaluate(np.zeros(7))
    assert per_event.tolist() == [1, 2, 3, 1, 2, 3, 1]
    per_span = S.Seq(_items(1, 2), every=2.0).evaluate(np.array([0.0, 1.9, 2.0, 3.0, 4.5]))
    assert per_span.tolist() == [1, 1, 2, 2, 1]


def test_seq_state_continues_across_calls():
    seq = S.Seq(_items(1, 2, 3))
    state: dict = {}
    first = seq.evaluate(np.zeros(2), state=state)
    second = seq.evaluate(np.zeros(3), state=state)
    assert first.tolist() + second.tolist() == [1, 2, 3, 1, 2]


def test_random_seq_is_seeded_and_norepeat_never_repeats():
    r = S.Seq(_items(1, 2, 3, 4), order="random")
    a, b = r.evaluate(np.zeros(200), rng(3)), r.evaluate(np.zeros(200), rng(3))
    assert a.tolist() == b.tolist() and set(a) == {1, 2, 3, 4}
    assert r.evaluate(np.zeros(200), rng(4)).tolist() != a.tolist()
    nr = S.Seq(_items(1, 2, 3), order="norepeat")
    v = nr.evaluate(np.zeros(500), rng(1))
    assert set(v) == {1, 2, 3} and np.all(v[1:] != v[:-1])
    spans = S.Seq(_items(1, 2, 3), order="norepeat", every=1.0).evaluate(np.arange(0, 300, 0.5), rng(2))
    per_span = spans[::2]
    assert np.all(spans[1::2] == per_span) and np.all(per_span[1:] != per_span[:-1])


def test_per_span_values_do_not_depend_on_which_times_are_asked():
    u = S.Uniform(S.Const(0), S.Const(1), every=1.0)
    full = u.evaluate(np.arange(0, 10, 0.25), rng(5))
    some = u.evaluate(np.array([3.5, 7.25]), rng(5))
    np.testing.assert_array_equal(some, full[[14, 29]])
    # held within a span
    assert np.all(full.reshape(10, 4) == full.reshape(10, 4)[:, :1])


# ---- random distributions ----------------------------------------------------------------------

def test_uniform_range_and_determinism():
    u = S.Uniform(S.Const(2), S.Const(5))
    v = u.evaluate(np.zeros(5000), rng(0))
    assert 2 <= v.min() and v.max() <= 5 and abs(v.mean() - 3.5) < 0.05
    np.testing.assert_array_equal(v, u.evaluate(np.zeros(5000), rng(0)))


def test_gauss_mean_and_deviation():
    g = S.Gauss(S.Const(10), S.Const(2))
    v = g.evaluate(np.zeros(20000), rng(1))
    assert abs(v.mean() - 10) < 0.05 and abs(v.std() - 2) < 0.05
    assert g.bounds() == (-math.inf, math.inf)
    assert S.Gauss(S.Const(3), S.Const(0)).bounds() == (3, 3)


def _reflecting_walk_loop(lo, hi, start, moves):
    """Reference, one step at a time: a walk that bounces off the bounds (and, bouncing, turns
    around, so the moves after a bounce point the other way)."""
    x, sign, out = start, 1.0, []
    for i, m in enumerate(moves):
        if i > 0:
            x += sign * m
            while x < lo or x > hi:
                x = 2 * lo - x if x < lo else 2 * hi - x
                sign = -sign
        out.append(x)
    return np.array(out)


def test_brown_equals_a_stepwise_reflecting_walk():
    b = S.Brown(0.0, 1.0, S.Const(0.3), start=0.2)
    v = b.evaluate(np.arange(400) * 0.1, rng(7))
    moves = 0.3 * rng(7).uniform(-1.0, 1.0, 400)
    np.testing.assert_allclose(v, _reflecting_walk_loop(0.0, 1.0, 0.2, moves), atol=1e-12)
    assert v[0] == 0.2 and 0 <= v.min() and v.max() <= 1
    assert np.all(np.abs(np.diff(v)) <= 0.3 + 1e-12)
    assert v.min() < 0.05 and v.max() > 0.95  # it does reach (and bounce off) both bounds


def test_brown_in_chunks_with_state_equals_one_call():
    b = S.Brown(-1.0, 1.0, S.ramp(0.1, 0.5, 0, 10))
    t = np.linspace(0, 10, 50)
    whole = b.evaluate(t, rng(9))
    g, state = rng(9), {}
    parts = [b.evaluate(t[i:i + 7], g, state=state) for i in range(0, 50, 7)]
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_brown_per_span_holds_and_walks():
    b = S.Brown(0.0, 10.0, S.Const(1.0), every=1.0)
    v = b.evaluate(np.arange(0, 20, 0.5), rng(2))
    assert v[0] == 5.0 and np.all(v[0::2] == v[1::2])
    assert np.all(np.abs(np.diff(v[0::2])) <= 1.0 + 1e-12)


# ---- oscillators and MIDI -------------------------------------------------------------------------

def test_lfo_shapes_start_low_and_follow_their_period():
    t = np.array([0.0, 1.0, 2.0, 3.0])  # rate 0.25: quarter cycles
    lo, hi = S.Const(1), S.Const(3)
    np.testing.assert_allclose(S.Lfo("sine", 0.25, lo, hi).evaluate(t), [1, 2, 3, 2])
    np.testing.assert_allclose(S.Lfo("triangle", 0.25, lo, hi).evaluate(t), [1, 2, 3, 2])
    np.testing.assert_allclose(S.Lfo("saw", 0.25, lo, hi).evaluate(t), [1, 1.5, 2, 2.5])
    np.testing.assert_allclose(S.Lfo("square", 0.25, lo, hi).evaluate(t), [1, 1, 3, 3])
    np.testing.assert_allclose(S.Lfo("sine", 0.25, lo, hi, phase=0.5).evaluate(t), [3, 2, 1, 2])


def test_midi_default_mapping_callable_and_arrays():
    m = S.Midi(1, 7, 2.0, 40.0, S.Curve("exp"), default=10.0)
    t = np.zeros(3)
    assert m.evaluate(t).tolist() == [10, 10, 10]
    assert m.evaluate(t, controllers={(1, 7): 127}).tolist() == [40, 40, 40]
    assert m.evaluate(t, controllers={(2, 7): 127}).tolist() == [10, 10, 10]  # another channel
    np.testing.assert_allclose(m.evaluate(t, controllers=lambda ch, cc: 63.5), math.sqrt(80))
    np.testing.assert_allclose(m.evaluate(t, controllers={(1, 7): np.array([0, 127, 500])}), [2, 40, 40])
    assert S.Midi(1, 1, 0.0, 1.0).evaluate(t).tolist() == [0, 0, 0]  # no default: the low end
    assert m.bounds() == (2, 40)


def test_midi_bindings_are_listed_once_in_order():
    a, b = S.Midi(1, 1, 0, 1), S.Midi(2, 5, 0, 1)
    sig = S.BinOp("+", S.BinOp("*", a, S.Seq((b, S.Const(1)))), a)
    assert sig.midi_bindings() == (a, b)
    assert S.ramp(0, 1, 0, 1).midi_bindings() == ()


# ---- a property: values stay within the static bounds --------------------------------------------

def _leaf():
    return st.one_of(
        st.floats(-5, 5).map(S.Const),
        st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.sampled_from(["linear", "exp", "sine", "step"]))
          .map(lambda a: S.ramp(a[0], a[1], 1.0, 8.0, S.Curve(a[2]))),
        st.tuples(st.floats(-5, 0), st.floats(0.1, 5)).map(lambda a: S.Uniform(S.Const(a[0]), S.Const(a[1]))),
        st.tuples(st.floats(-5, 0), st.floats(0.1, 5), st.floats(0, 2))
          .map(lambda a: S.Brown(a[0], a[1], S.Const(a[2]))),
        st.tuples(st.sampled_from(["sine", "triangle", "saw", "square"]), st.floats(0.1, 3))
          .map(lambda a: S.Lfo(a[0], a[1], S.Const(-1), S.Const(2))),
        st.integers(0, 127).map(lambda cc: S.Midi(1, cc, -2.0, 3.0, S.Curve("sine"), default=1.0)),
    )


def _tree():
    return st.recursive(_leaf(), lambda kids: st.one_of(
        st.tuples(st.sampled_from("+-*"), kids, kids).map(lambda a: S.BinOp(*a)),
        kids.map(S.Neg),
        st.lists(kids, min_size=1, max_size=3).map(lambda ks: S.Seq(tuple(ks), order="random")),
    ), max_leaves=6)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_tree(), st.integers(0, 2 ** 32 - 1), st.integers(0, 127))
def test_values_stay_within_bounds(sig, seed, knob):
    t = np.sort(np.random.default_rng(seed).uniform(0, 10, 64))
    v = sig.evaluate(t, rng(seed), {(1, c): knob for c in range(128)})
    lo, hi = sig.bounds()
    tol = 1e-9 * (1 + max(abs(lo), abs(hi)) if math.isfinite(lo) and math.isfinite(hi) else 1)
    assert np.all(np.isfinite(v)) and v.min() >= lo - tol and v.max() <= hi + tol
    np.testing.assert_array_equal(v, sig.evaluate(t, rng(seed), {(1, c): knob for c in range(128)}))
