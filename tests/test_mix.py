"""The mixer on real grains: reconstruction, SLERP equivalence, order independence, root motion."""

from pathlib import Path

import numpy as np
import pytest

from corpus import quat, read_bvh
from corpus.fk import figure_height, fk_motion
from corpus.grains import cut_grains, integrate_root, motion_features, prepare_take
from engine.rendering.mix import BasePose, GrainBatch, GrainEvent, batches_from_events, mix
from engine.score.windows import window

DATA = Path(__file__).parent / "data" / "cmu_salsa"
FPS = 50.0


@pytest.fixture(scope="module")
def take():
    return prepare_take(read_bvh(DATA / "61_03_scaled.bvh", fps=60), FPS)


@pytest.fixture(scope="module")
def feats(take):
    return motion_features(take)


@pytest.fixture(scope="module")
def height(take):
    return figure_height(take.skeleton)


def _deg(a, b):
    return np.degrees(quat.angle_between(a.astype(np.float64), b.astype(np.float64)))


def _aligned_path(mixed, source, t0):
    """Mixed root path moved and turned so that frame t0 coincides with the source's."""
    yaw = quat.yaw(source.rotations[t0, 0].astype(np.float64)) - quat.yaw(mixed.rotations[t0, 0].astype(np.float64))
    rel = (mixed.root_positions - mixed.root_positions[t0]).astype(np.float64)
    return quat.rotate(quat.from_yaw(np.array(yaw)), rel) + source.root_positions[t0]


def _fields(m):
    return [m.rotations, m.root_height, m.root_velocity, m.yaw_rate, m.weight, m.base_weight]


def _same_bytes(a, b):
    return all(x.tobytes() == y.tobytes() and x.shape == y.shape for x, y in zip(_fields(a), _fields(b)))


# --- reconstruction -----------------------------------------------------------------------
@pytest.mark.parametrize("length, hop", [(32, 8), (8, 4), (64, 32)])
def test_mixing_grains_back_at_their_starts_reproduces_the_take(take, feats, height, length, hop):
    g = cut_grains(feats, length, hop)
    base = BasePose.rest(take.skeleton.num_joints, float(feats.root_height.mean()))  # far from the take
    res = mix(feats.num_frames, base, [GrainBatch.from_grains(g, g.starts, window("hann", length))], FPS)
    inner = slice(length, int(g.starts[-1]))  # frames where every overlapping grain is present
    err = _deg(res.rotations, feats.rotations)
    # Measured: 2e-5 degrees (float32 rounding); the base pose is 110 degrees away at the edges.
    assert err[inner].max() < 1e-3
    assert err.max() > 30  # where the windows leave room, the base pose shows: the test can fail
    assert np.all(res.base_weight[inner] == 0)
    np.testing.assert_allclose(res.root_height[inner], feats.root_height[inner], atol=1e-6 * height)
    np.testing.assert_allclose(res.root_velocity[inner], feats.root_velocity[inner], atol=1e-5 * height)
    mixed = res.to_motion(take.skeleton)
    path = _aligned_path(mixed, take, inner.start)
    drift = np.linalg.norm((path - take.root_positions)[inner][:, [0, 2]], axis=1).max() / height
    assert drift < 1e-5  # measured 2e-7 of the figure height


def test_two_voices_of_different_lengths_reproduce_the_take(feats):
    a = cut_grains(feats, 32, 8)
    b = cut_grains(feats, 64, 16)
    base = BasePose.rest(feats.rotations.shape[1], 0.9)
    res = mix(feats.num_frames, base, [GrainBatch.from_grains(b, b.starts, window("tukey", 64), gains=0.5),
                                       GrainBatch.from_grains(a, a.starts, window("hann", 32))], FPS)
    inner = slice(64, int(b.starts[-1]))
    assert _deg(res.rotations, feats.rotations)[inner].max() < 1e-3


def test_product_rule_leaks_the_base_into_covered_frames(feats):
    """Why the remainder rule is the default: the paper's sequential share prod(1 - a) keeps
    17 % base mid-way between Hann grains at hop L/2, 22 degrees off on these takes."""
    g = cut_grains(feats, 32, 16)
    base = BasePose.rest(feats.rotations.shape[1], 0.9)
    batch = [GrainBatch.from_grains(g, g.starts, window("hann", 32))]
    inner = slice(32, int(g.starts[-1]))
    prod = mix(feats.num_frames, base, batch, FPS, base_rule="product")
    rem = mix(feats.num_frames, base, batch, FPS)
    assert prod.base_weight[inner].max() > 0.15
    assert _deg(prod.rotations, feats.rotations)[inner].max() > 5
    assert _deg(rem.rotations, feats.rotations)[inner].max() < 1e-3


# --- one grain: the paper's SLERP ---------------------------------------------------------
@pytest.mark.parametrize("amount", [0.2, 0.5, 0.8, 1.0])
@pytest.mark.parametrize("base_rule", ["remainder", "product"])
def test_single_grain_is_slerp_within_nlerp_error(feats, amount, base_rule):
    base = BasePose.from_features(feats, 0)
    g = cut_grains(feats, 16, 16, starts=np.array([700]))
    t_len = 40
    res = mix(t_len, base, [GrainBatch.from_grains(g, np.array([10]), window("rectangle", 16), gains=amount)],
              FPS, base_rule=base_rule)
    q0 = np.broadcast_to(base.rotations, (16,) + base.rotations.shape).astype(np.float64)
    q1 = g.rotations[0].astype(np.float64)
    sign = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    nlerp = quat.normalize((1 - amount) * q0 + amount * sign * q1)
    got = res.rotations[10:26].astype(np.float64)
    assert _deg(got, nlerp).max() < 1e-4  # it is the normalized lerp...
    slerp = quat.slerp(q0, q1, amount)
    half = np.arccos(np.clip(np.abs(np.sum(q0 * q1, axis=-1)), 0, 1))
    phi = np.arctan2(amount * np.sin(half), (1 - amount) + amount * np.cos(half))
    bound = np.degrees(2 * np.abs(phi - amount * half))  # nlerp's angle error against slerp
    assert np.all(_deg(got, slerp) <= bound + 1e-4)  # ...so within the nlerp error of slerp
    assert half.max() > np.radians(10)  # the two poses differ: the comparison means something
    # Outside the grain the base is untouched; the root follows the same weights.
    assert _deg(res.rotations[:10], q0[:10]).max() < 1e-4
    expected_height = (1 - amount) * base.height + amount * g.root_height[0]
    np.testing.assert_allclose(res.root_height[10:26], expected_height, atol=1e-6)
    np.testing.assert_allclose(res.root_velocity[10:26], amount * g.root_velocity[0], atol=1e-6)
    np.testing.assert_allclose(res.yaw_rate[10:26], amount * g.yaw_rate[0], atol=1e-6)
    assert np.all(res.root_velocity[:10] == 0) and np.all(res.root_height[:10] == np.float32(base.height))


def test_full_amount_hides_the_base(feats):
    base = BasePose.rest(feats.rotations.shape[1], 0.5)
    g = cut_grains(feats, 8, 8, starts=np.array([300]))
    res = mix(8, base, [GrainBatch.from_grains(g, np.array([0]), window("rectangle", 8), gains=2.0)], FPS)
    assert np.all(res.base_weight == 0) and np.all(res.weight == 2)
    assert _deg(res.rotations, g.rotations[0]).max() < 1e-4
    np.testing.assert_allclose(res.root_height, g.root_height[0], atol=1e-6)


# --- determinism --------------------------------------------------------------------------
def _events(feats, rng, n=60):
    """Real grains of two lengths at random, partly repeated starts, windows and gains."""
    g8, g32 = cut_grains(feats, 8, 4), cut_grains(feats, 32, 8)
    names = ["hann", "tukey", "triangle", "gaussian"]
    events = []
    for k in range(n):
        g = g8 if k % 3 else g32
        i = int(rng.integers(len(g)))
        start = int(rng.choice([5, 17, 40])) if k % 4 == 0 else int(rng.integers(-20, 200))
        events.append(GrainEvent(start, g.rotations[i], g.root_height[i], g.root_velocity[i], g.yaw_rate[i],
                                 window(names[k % 4], g.length), float(rng.uniform(0.2, 1.5))))
    events.append(events[0])  # an identical duplicate
    dup = events[1]
    events.append(GrainEvent(dup.start, dup.rotations, dup.root_height, dup.root_velocity, dup.yaw_rate,
                             dup.window, dup.gain * 0.5))  # same start and data, other gain
    return events


def test_event_order_and_batching_do_not_change_a_single_byte(feats):
    rng = np.random.default_rng(7)
    events = _events(feats, rng)
    base = BasePose.from_features(feats, 0)
    ref = mix(180, base, batches_from_events(events), FPS)
    assert ref.weight.max() > 2  # events overlap
    for seed in range(3):
        perm = np.random.default_rng(seed).permutation(len(events))
        shuffled = [events[i] for i in perm]
        assert _same_bytes(ref, mix(180, base, batches_from_events(shuffled), FPS))
        # Split into several batches of the same length, in another order.
        parts = batches_from_events(shuffled[: len(events) // 2]) + batches_from_events(shuffled[len(events) // 2:])
        assert _same_bytes(ref, mix(180, base, parts[::-1], FPS))


def test_sign_of_input_quaternions_does_not_matter(feats):
    rng = np.random.default_rng(3)
    events = _events(feats, rng)
    base = BasePose.from_features(feats, 0)
    ref = mix(180, base, batches_from_events(events), FPS)
    flipped = []
    for ev in events:
        sign = np.where(rng.random(ev.rotations.shape[:2]) < 0.5, -1, 1).astype(np.float32)[..., None]
        flipped.append(GrainEvent(ev.start, ev.rotations * sign, ev.root_height, ev.root_velocity, ev.yaw_rate,
                                  ev.window, ev.gain))
    res = mix(180, base, batches_from_events(flipped), FPS)
    assert _deg(res.rotations, ref.rotations).max() < 1e-3
    # Flip one joint (the chest) in every other event: the sign chain must put those events back
    # on the others' hemisphere.
    flip_chest = np.where(np.arange(43) == 2, -1, 1).astype(np.float32)[:, None]
    chest = [GrainEvent(ev.start, ev.rotations * flip_chest, ev.root_height, ev.root_velocity, ev.yaw_rate,
                        ev.window, ev.gain) for ev in events[::2]]
    res = mix(180, base, batches_from_events(chest + events[1::2]), FPS)
    assert _deg(res.rotations, ref.rotations).max() < 1e-3
    # The output is continuous along time: consecutive frames share a hemisphere.
    assert np.all(np.sum(res.rotations[1:] * res.rotations[:-1], axis=-1) >= 0)


def test_frames_outside_the_timeline_are_dropped(feats):
    g = cut_grains(feats, 32, 32, starts=np.array([400]))
    base = BasePose.from_features(feats, 0)
    w = window("hann", 32)
    early = mix(30, base, [GrainBatch.from_grains(g, np.array([-10]), w)], FPS)
    inside = GrainBatch(np.array([0]), g.rotations[:, 10:], g.root_height[:, 10:], g.root_velocity[:, 10:],
                        g.yaw_rate[:, 10:], w[10:])
    np.testing.assert_allclose(mix(30, base, [inside], FPS).rotations, early.rotations, atol=1e-6)
    late = mix(30, base, [GrainBatch.from_grains(g, np.array([25]), w)], FPS)
    assert np.all(late.weight[:25] == 0) and np.all(late.weight[25:] > 0)
    gone = mix(30, base, [GrainBatch.from_grains(g, np.array([30]), w), GrainBatch.from_grains(g, np.array([-32]), w)],
               FPS)
    assert np.all(gone.weight == 0)


def test_no_events_holds_the_base_pose_at_the_placement(take, feats):
    base = BasePose.from_features(feats, 100)
    res = mix(20, base, [], FPS)
    assert np.all(res.base_weight == 1) and np.all(res.weight == 0)
    assert _deg(res.rotations, np.broadcast_to(base.rotations, res.rotations.shape)).max() < 1e-4
    m = res.to_motion(take.skeleton, x=1.0, z=-2.0, facing=0.7)
    np.testing.assert_allclose(m.root_positions, np.broadcast_to([1.0, base.height, -2.0], (20, 3)), atol=1e-6)
    np.testing.assert_allclose(quat.yaw(m.rotations[:, 0].astype(np.float64)), 0.7, atol=1e-5)
    assert mix(0, base, [], FPS).rotations.shape == (0, take.skeleton.num_joints, 4)


# --- root motion --------------------------------------------------------------------------
def test_root_travels_continuously_across_seams(take, feats, height):
    """Two grains from far-apart places of the take, back to back: the dancer carries on
    from where the first grain ended (no jump back to the origin)."""
    g = cut_grains(feats, 40, 40, starts=np.array([150, 1000]))
    base = BasePose.from_features(feats, 0)
    res = mix(80, base, [GrainBatch.from_grains(g, np.array([0, 40]), window("rectangle", 40))], FPS)
    m = res.to_motion(take.skeleton, x=0.3, z=0.4, facing=0.0)
    pos, _ = integrate_root(np.concatenate(g.root_velocity), np.concatenate(g.yaw_rate), FPS, [0.3, 0.0, 0.4], 0.0)
    np.testing.assert_allclose(m.root_positions[:, [0, 2]], pos[:, [0, 2]], atol=1e-5 * height)
    steps = np.linalg.norm(np.diff(m.root_positions[:, [0, 2]], axis=0), axis=1)
    grain_speed = np.linalg.norm(g.root_velocity[..., [0, 2]], axis=-1).max() / FPS
    assert steps.max() <= grain_speed * 1.001  # no step is longer than the grains' own steps
    travel = np.linalg.norm(m.root_positions[-1, [0, 2]] - m.root_positions[0, [0, 2]])
    assert travel > 0.05 * height  # the dancer really moves


def test_facing_turns_the_whole_path(take, feats, height):
    g = cut_grains(feats, 32, 8)
    base = BasePose.from_features(feats, 0)
    res = mix(feats.num_frames, base, [GrainBatch.from_grains(g, g.starts, window("hann", 32))], FPS)
    a = res.to_motion(take.skeleton, x=0.0, z=0.0, facing=0.0)
    b = res.to_motion(take.skeleton, x=2.0, z=1.0, facing=np.pi / 2)
    turned = quat.rotate(quat.from_yaw(np.array(np.pi / 2)), a.root_positions.astype(np.float64)) + [2.0, 0.0, 1.0]
    np.testing.assert_allclose(b.root_positions, turned, atol=1e-4 * height)
    assert np.abs(a.root_positions[:, [0, 2]]).max() > 0.5 * height
    np.testing.assert_allclose(fk_motion(b)[:, :, 1], fk_motion(a)[:, :, 1], atol=1e-4 * height)


@pytest.mark.parametrize("length, cut_hop, place_hop, name", [(32, 8, 10, "hann"), (32, 8, 16, "hann"),
                                                              (64, 16, 20, "hann"), (32, 8, 8, "triangle")])
def test_overlapping_real_grains_are_not_faster_than_the_source(take, feats, height, length, cut_hop, place_hop, name):
    """Consecutive grains of a take laid out at another hop (a granular time-stretch): the
    crossfades between neighbouring material add no seam pops. Measured ratios of the largest
    frame-to-frame joint speed, mix / source: 0.84, 0.90, 0.86, 1.00."""
    g = cut_grains(feats, length, cut_hop)
    starts = np.arange(len(g)) * place_hop
    res = mix(int(starts[-1]) + length, BasePose.from_features(feats, 0),
              [GrainBatch.from_grains(g, starts, window(name, length))], FPS)
    def speed(m):
        return np.linalg.norm(np.diff(fk_motion(m).astype(np.float64), axis=0), axis=-1) / height
    mixed = speed(res.to_motion(take.skeleton))[length:-length]
    assert mixed.max() <= speed(take).max() * 1.001


# --- errors -------------------------------------------------------------------------------
def test_bad_input_is_named(feats, take):
    g = cut_grains(feats, 8, 8, starts=np.array([0, 8]))
    base = BasePose.from_features(feats, 0)
    w = window("hann", 8)
    good = GrainBatch.from_grains(g, g.starts, w)

    def bad(**changes):
        fields = dict(starts=good.starts, rotations=good.rotations, root_height=good.root_height,
                      root_velocity=good.root_velocity, yaw_rate=good.yaw_rate, windows=good.windows, gains=1.0)
        fields.update(changes)
        return GrainBatch(**fields)

    cases = [
        (bad(rotations=good.rotations[:, :, :10]), "grains have 10 joints, the base pose 43"),
        (bad(windows=w * 2), "window values must be in [0, 1]"),
        (bad(windows=w[:4]), "windows must have shape (8,) or (2, 8)"),
        (bad(gains=-1.0), "gains must be finite and >= 0"),
        (bad(starts=np.array([0.5, 1.0])), "start frames must be whole numbers"),
        (bad(root_velocity=good.root_velocity[..., :2]), "root_velocity must have shape (2, 8, 3)"),
        (bad(yaw_rate=np.full((2, 8), np.nan, np.float32)), "yaw_rate has non-finite values (event 0)"),
        (bad(rotations=np.where(np.arange(2)[:, None, None, None] == 1, np.nan, good.rotations)),
         "grain batch 0: rotations of event 1 are not finite"),
    ]
    for batch, message in cases:
        with pytest.raises(ValueError) as e:
            mix(20, base, [batch], FPS)
        assert message in str(e.value)
    with pytest.raises(ValueError, match="base_rule must be one of remainder, product"):
        mix(20, base, [good], FPS, base_rule="max")
    with pytest.raises(ValueError, match="num_frames"):
        mix(-1, base, [good], FPS)
    with pytest.raises(TypeError, match="batches_from_events"):
        mix(20, base, [GrainEvent(0, g.rotations[0], g.root_height[0], g.root_velocity[0], g.yaw_rate[0], w)], FPS)
    res = mix(20, base, [good], FPS)
    with pytest.raises(ValueError, match="skeleton has 43 joints, the mix 10"):
        mix(20, BasePose.rest(10, 1.0), [], FPS).to_motion(take.skeleton)
    assert res.to_motion(take.skeleton).num_frames == 20
