"""The block renderer (engine/stream.py): any partition into blocks gives the offline render's bits.

Real scores on the embedded corpus, no timing. What is checked:

* every shipped score and tests/data/live.gds, rendered in one block and in several partitions
  (1-frame blocks over a stretch, 7-frame blocks, random sizes), gives identical frames;
* a Performance driven frame by frame with many controller changes equals the offline render
  of its timeline, and re-renders at most one block per change;
* the pieces block invariance rests on: chunked random draws, chunked signals with nested
  random nodes, decoding rows independent of their batch, index search independent of the
  other queries of a batch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import engine
from engine.score import signals as S
from engine.api import open_corpus_for
from engine.rendering.controllers import ControllerTimeline
from engine.rendering.offline import render_program
from engine.rendering.stream import StreamRender

ROOT = Path(__file__).resolve().parents[1]
SCORES = sorted((ROOT / "scores").glob("*.gds")) + [ROOT / "tests" / "data" / "live.gds"]
SECONDS = 2.5


@pytest.fixture(scope="module")
def corpus():
    return open_corpus_for(engine.load_score(ROOT / "tests" / "data" / "live.gds"), None)


def live_timeline(n_frames: int = 300, every: int = 7) -> ControllerTimeline:
    """Density (ch 1 cc 1) changes every few frames, a sweep with jumps, at frame times."""
    tl = ControllerTimeline()
    for i, f in enumerate(range(3, n_frames, every)):
        tl.append(f / 50, 1, 1, (i * 37) % 128)
    return tl


def streamed(program, corpus, sizes, duration, controllers=None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    s = StreamRender(program, corpus, program.seed, duration, controllers)
    parts: dict[str, list] = {d.name: [] for d in program.dancers}
    i = 0
    expected_out = 0
    while not s.done:
        k0, frames = s.advance(int(sizes[min(i, len(sizes) - 1)]))
        assert k0 == expected_out
        for name, f in frames.items():
            parts[name].append(f)
        expected_out += next(iter(frames.values()))[0].shape[0]
        i += 1
    return {n: (np.concatenate([p for p, _ in v]), np.concatenate([r for _, r in v])) for n, v in parts.items()}


@pytest.mark.parametrize("score", SCORES, ids=lambda p: p.stem)
def test_any_partition_into_blocks_gives_the_offline_frames(score, corpus):
    program = engine.load_score(score)
    tl = live_timeline() if score.name == "live.gds" else None
    offline = render_program(program, corpus, duration=SECONDS, controllers=tl).dancers
    rng = np.random.default_rng(len(score.stem))
    partitions = {
        "1-frame blocks, then 7": [1] * 40 + [7],
        "random sizes": rng.integers(1, 40, 200),
    }
    for what, sizes in partitions.items():
        got = streamed(program, corpus, sizes, SECONDS, tl)
        for name, m in offline.items():
            pos, rot = got[name]
            assert pos.shape == m.root_positions.shape, (what, name)
            assert np.array_equal(pos, m.root_positions), f"{score.stem}/{name}: root differs ({what})"
            assert np.array_equal(rot, m.rotations), f"{score.stem}/{name}: rotations differ ({what})"


@pytest.mark.parametrize("first", [3, 5])  # 5: changes at output frames on a timeline frame (50 vs 60 fps)
def test_a_performance_with_many_changes_equals_the_offline_render_and_rerenders_one_block_each(corpus, first):
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, block=4)
    changes = {f: (i * 37) % 128 for i, f in enumerate(range(first, 300, 5))}
    while not perf.done:
        if perf.frame in changes:
            perf.set_controller(1, 1, changes[perf.frame])
        perf.next_frame()
    offline = render_program(program, corpus, controllers=perf.timeline).dancers["solo"]
    take = perf.motions()[0]
    assert np.array_equal(take.rotations, offline.rotations)
    assert np.array_equal(take.root_positions, offline.root_positions)
    n_changes = len(changes)
    # a change re-renders only where frames at or after its time were rendered already
    assert 1 + n_changes // 2 <= perf.renders <= 1 + n_changes
    # Bounded: each change re-renders at most one block (the one it falls in), never the score.
    assert perf.frames_rerendered <= n_changes * perf.block
    assert perf.frames_rendered <= perf.stream.num_frames + perf.frames_rerendered
    # and the changes really changed the motion
    still = render_program(program, corpus).dancers["solo"]
    assert not np.array_equal(still.rotations, offline.rotations)


def test_work_renders_ahead_and_a_delayed_change_takes_effect_one_frame_later(corpus):
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=2, control_delay=1, ahead=8)
    perf.work(deadline=float("inf"))
    assert len(perf.ready) >= 8
    for k in range(60):
        if k % 5 == 2:
            perf.set_controller(1, 1, (k * 11) % 128, time=(k + 1) / perf.fps)
        perf.next_frame()
        perf.work(deadline=float("inf"))
    while not perf.done:
        perf.next_frame()
    offline = render_program(program, corpus, duration=2, controllers=perf.timeline).dancers["solo"]
    assert np.array_equal(perf.motions()[0].rotations, offline.rotations)
    assert all(t == round(t * 50) / 50 for t in perf.timeline.times)


def test_numpy_draws_in_pieces_equal_one_long_draw():
    draws = {
        "random": lambda g, n: g.random(n),
        "uniform": lambda g, n: g.uniform(-1.0, 1.0, n),
        "standard_normal": lambda g, n: g.standard_normal(n),
        "standard_normal 2-D": lambda g, n: g.standard_normal((n, 3)),
        "integers": lambda g, n: g.integers(0, 5, n),
    }
    for name, f in draws.items():
        whole = f(np.random.default_rng(7), 120)
        g = np.random.default_rng(7)
        pieces = np.concatenate([f(g, n) for n in (1, 0, 7, 2, 50, 60)])
        assert np.array_equal(whole, pieces), name


def test_signals_in_chunks_equal_one_call_even_with_nested_random_nodes():
    sigs = [
        S.Uniform(S.Uniform(S.Const(0), S.Const(1)), S.Const(2)),
        S.BinOp("+", S.Gauss(S.Const(0), S.Const(1)), S.Seq((S.Const(1), S.Const(2), S.Const(3)), "norepeat")),
        S.ramp(S.Uniform(S.Const(0), S.Const(1)), S.Gauss(S.Const(3), S.Const(1)), 0.0, 5.0),
        S.Brown(0.0, 1.0, S.Uniform(S.Const(0), S.Const(0.1)), every=0.25),
        S.Seq((S.Const(1), S.Uniform(S.Const(0), S.Const(1))), "random", every=0.5),
    ]
    t = np.sort(np.random.default_rng(2).uniform(0, 10, 200))
    for sig in sigs:
        def fresh(sig=sig):
            g = np.random.Generator(np.random.PCG64(np.random.SeedSequence(11, spawn_key=(3,))))
            return g, S.assign_generators(sig, g, {})
        g, st = fresh()
        whole = sig.evaluate(t, g, None, st)
        g, st = fresh()
        chunks = np.concatenate([sig.evaluate(t[a:b], g, None, st) for a, b in
                                 [(0, 1), (1, 8), (8, 8), (8, 100), (100, 200)]])
        assert np.array_equal(whole, chunks), sig


def test_decoded_rows_do_not_depend_on_their_batch(corpus):
    from engine.rendering.decode import DECODE_MIN_ROWS, decode_latents

    rng = np.random.default_rng(4)
    for scale in ("8", "64"):
        model = corpus.decoder(scale)  # what a render decodes with
        lat = corpus.latents(scale)
        z = (lat[rng.integers(0, len(lat), 40)] + rng.normal(0, 0.3, (40, lat.shape[1]))).astype(np.float32)
        whole = decode_latents(model, z)
        least = model.invariant_rows(DECODE_MIN_ROWS)  # what a live performance pads to
        assert 1 <= least <= DECODE_MIN_ROWS
        for rows in sorted({DECODE_MIN_ROWS, least}):
            for a, b in [(0, 1), (5, 7), (20, 40), (13, 14), (3, 6)]:
                part = decode_latents(model, z[a:b], least=rows)
                assert np.array_equal(part.rotations, whole.rotations[a:b]), (scale, rows, a, b)
                assert np.array_equal(part.root_velocity, whole.root_velocity[a:b]), (scale, rows, a, b)
        assert DECODE_MIN_ROWS >= 12


def test_index_answers_do_not_depend_on_the_other_queries(corpus):
    index = corpus.index("8")
    lat = corpus.latents("8")
    rng = np.random.default_rng(9)
    q = (lat[rng.integers(0, len(lat), 64)] + rng.normal(0, 0.2, (64, lat.shape[1]))).astype(np.float32)
    batch = index.search(q, k=12)
    for i in (0, 17, 63):
        one = index.search(q[i], k=12)
        assert np.array_equal(one.ids, batch.ids[i]) and np.array_equal(one.distances, batch.distances[i])
    small = index.search(q[10:13], k=12)  # below FAISS's BLAS threshold and the flat-batch size
    assert np.array_equal(small.ids, batch.ids[10:13]) and np.array_equal(small.distances, batch.distances[10:13])


def test_approximate_index_answers_do_not_depend_on_the_other_queries(corpus):
    from corpus.index import GrainIndex

    lat = corpus.latents("8")
    index = GrainIndex(lat, kind="ivf", nlist=64, nprobe=4, seed=1)
    rng = np.random.default_rng(3)
    q = (lat[rng.integers(0, len(lat), 48)] + rng.normal(0, 0.2, (48, lat.shape[1]))).astype(np.float32)
    batch = index.search(q, k=10)  # 48 queries: FAISS would use BLAS for the coarse centroids
    for i in (0, 21, 47):
        one = index.search(q[i], k=10)
        assert np.array_equal(one.ids, batch.ids[i])


# ---- background mode: the render thread ----------------------------------------------------------

def test_a_performance_rendering_on_its_thread_equals_the_offline_render_of_its_changes(corpus):
    """The render thread races the caller: changes arrive while blocks render, frames are
    pulled as soon as they are ready (no pacing); the take is still the offline render's."""
    import time

    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=3, control_delay=2, live_ahead=6)
    perf.start()
    assert perf.running and perf.work(float("inf")) == 0  # the thread renders, not work()
    ready_at_start = len(perf.ready)
    changes = 0
    try:
        while not perf.done:
            k = perf.frame
            if k % 8 == 1:  # let the thread get ahead first, so the change has frames to drop
                end = time.monotonic() + 30
                while perf.stream.out < min(perf.num_frames, k + 4) and time.monotonic() < end:
                    time.sleep(0.001)
            if k % 4 == 1:  # and the other changes come while it renders
                perf.set_controller(1, 1, (37 * changes + 5) % 128, time=(k + perf.control_delay) / perf.fps)
                changes += 1
            perf.next_frame()
    finally:
        perf.stop()
    assert not perf.running and ready_at_start >= 6
    offline = render_program(program, corpus, duration=3, controllers=perf.timeline).dancers["solo"]
    take = perf.motions()[0]
    assert np.array_equal(take.rotations, offline.rotations)
    assert np.array_equal(take.root_positions, offline.root_positions)
    assert perf.renders > changes // 2  # changes really sent the renderer back
    still = render_program(program, corpus, duration=3).dancers["solo"]
    assert not np.array_equal(still.rotations, offline.rotations)


def test_stopping_the_thread_mid_run_goes_back_to_stepped_rendering(corpus):
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=1.5, control_delay=1)
    with perf:
        perf.start()
        for k in range(30):
            if k % 6 == 0:
                perf.set_controller(1, 1, 20 + 3 * k, time=(k + 1) / perf.fps)
            perf.next_frame()
    assert not perf.running  # leaving the with block stopped it
    perf.set_controller(1, 1, 99, time=perf.time)
    rest = len(list(perf.frames()))
    assert rest == perf.num_frames - 30
    offline = render_program(program, corpus, duration=1.5, controllers=perf.timeline).dancers["solo"]
    assert np.array_equal(perf.motions()[0].rotations, offline.rotations)


def test_an_error_in_the_render_thread_is_raised_by_next_frame_never_a_hang(corpus):
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=2, live_ahead=4)
    perf.start()
    calls = []

    def broken(n):
        calls.append(n)
        raise ValueError("decoder exploded")

    perf.stream.advance = broken
    with pytest.raises(RuntimeError, match="render thread failed: ValueError: decoder exploded"):
        for _ in range(perf.num_frames):
            perf.next_frame()
    assert calls and 4 <= perf.frame <= 12  # the frames rendered before the error were played
    with pytest.raises(RuntimeError, match="decoder exploded"):
        perf.next_frame()  # every later frame says so too
    perf.stop()  # already raised: stopping is quiet
    assert not perf.running


def test_a_rerender_that_changes_a_played_frame_is_caught(corpus):
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=1, block=4)  # stepped
    list(perf.frames(10))  # blocks 0-3, 4-7, 8-11 rendered; frame 10 is next
    perf._roots[0][9] = perf._roots[0][9] + 1.0  # pretend frame 9 had gone out differently
    perf.set_controller(1, 1, 77)  # at frame 10's time: back to the snapshot at 8, frames 8, 9 again
    with pytest.raises(AssertionError, match="changed frame 9, which was already played"):
        perf.next_frame()


# ---- background mode: the render process (gdance live) --------------------------------------------

def test_a_performance_rendering_in_a_process_equals_the_offline_render_of_its_changes(corpus):
    """The child process races the caller as the thread does; frames in flight when a change
    is set must be dropped (the child re-sends them), and the take is the offline render's."""
    import time

    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=3, control_delay=2, live_ahead=6, process=True)
    with perf:
        perf.start()
        assert perf.running and perf._thread is None and perf.work(float("inf")) == 0
        assert len(perf.ready) >= 6  # start() waits until the child is that far ahead
        changes = 0
        while not perf.done:
            k = perf.frame
            if k % 8 == 1:  # let the child get ahead, so that the change has frames to drop
                time.sleep(0.05)
                perf.work(0.0)
            if k % 4 == 1:
                perf.set_controller(1, 1, (37 * changes + 5) % 128, time=(k + perf.control_delay) / perf.fps)
                changes += 1
            perf.next_frame()
    assert not perf.running
    offline = render_program(program, corpus, duration=3, controllers=perf.timeline).dancers["solo"]
    take = perf.motions()[0]
    assert np.array_equal(take.rotations, offline.rotations)
    assert np.array_equal(take.root_positions, offline.root_positions)
    assert perf.renders > changes // 2  # the child went back for the changes (its counters)
    still = render_program(program, corpus, duration=3).dancers["solo"]
    assert not np.array_equal(still.rotations, offline.rotations)


def test_stopping_the_render_process_goes_back_to_stepped_rendering(corpus):
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=1.5, control_delay=1, process=True)
    perf.start()
    for k in range(30):
        if k % 6 == 0:
            perf.set_controller(1, 1, 20 + 3 * k, time=(k + 1) / perf.fps)
        perf.next_frame()
    perf.stop()
    assert not perf.running
    perf.set_controller(1, 1, 99, time=perf.time)
    rest = len(list(perf.frames()))  # stepped: renders from frame 0 again, checking the 30 played
    assert rest == perf.num_frames - 30
    offline = render_program(program, corpus, duration=1.5, controllers=perf.timeline).dancers["solo"]
    assert np.array_equal(perf.motions()[0].rotations, offline.rotations)


def test_a_render_process_that_cannot_open_its_corpus_says_why(corpus, tmp_path):
    import shutil

    from corpus.errors import GdanceError

    path = tmp_path / "mine.h5"
    shutil.copy(corpus.source, path)
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, str(path), duration=1, process=True)
    path.write_bytes(b"not a corpus")  # broken after this side opened it: the child cannot
    with pytest.raises(GdanceError, match="mine.h5"):
        perf.start()
    assert not perf.running


def test_a_render_process_that_dies_is_an_error_never_a_hang(corpus):
    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=4, live_ahead=4, process=True)
    perf.start()
    perf._proc.proc.kill()
    with pytest.raises(RuntimeError, match="render process stopped"):
        for _ in range(perf.num_frames):
            perf.next_frame()
    assert 1 <= perf.frame <= 20  # what had arrived was played
    perf.stop()  # already raised: stopping is quiet
    assert not perf.running


def test_the_render_process_gives_up_a_block_that_a_change_reaches(corpus):
    """The child's loop in this process, its pipe scripted: a change arrives between the stages
    of the block in flight; the block is given up, and the frames the child sends (the last
    version of each) are the offline render of that change."""
    from engine.live.render_process import RenderChild

    class Pipe:  # the child's end: a change at the 4th poll (inside the second block), then stop
        def __init__(self, script):
            self.script, self.polls, self.sent = list(script), 0, []

        def poll(self, timeout=None):
            self.polls += 1
            if timeout is None and not self.script:
                self.script.append((0, ("stop",)))
            return bool(self.script) and self.polls >= self.script[0][0]

        def recv(self):
            return self.script.pop(0)[1]

        def send(self, msg):
            self.sent.append(msg)

    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=2, block=4, live_ahead=8)
    perf.prepare()  # frames 0-3
    t = 3 / perf.fps
    pipe = Pipe([(4, ("set", t, 1, 1, 99, 1))])
    child = RenderChild(pipe, perf, 0)
    child.run()
    assert child.aborted == 1
    frames = {}
    for msg in pipe.sent:
        if msg[0] == "frames":
            _, gen, k0, roots, rots, _ = msg
            for i in range(roots.shape[0]):
                frames[k0 + i] = (gen, roots[i, 0], rots[i, 0])
    assert sorted(frames) == list(range(8)) and all(frames[k][0] == 1 for k in range(3, 8))
    tl = ControllerTimeline()
    tl.append(t, 1, 1, 99)
    offline = render_program(program, corpus, duration=2, controllers=tl).dancers["solo"]
    for k, (_, root, rot) in frames.items():
        assert np.array_equal(rot, offline.rotations[k]) and np.array_equal(root, offline.root_positions[k]), k


def test_ctrl_c_reaches_the_loop_not_the_render_process(corpus):
    """A terminal's Ctrl-C goes to the whole process group; the loop stops the child itself."""
    import os
    import signal
    import time

    program = engine.load_score(ROOT / "tests" / "data" / "live.gds")
    perf = engine.Performance(program, corpus, duration=1, process=True)
    with perf:
        perf.start()
        os.kill(perf._proc.proc.pid, signal.SIGINT)
        time.sleep(0.3)
        assert perf._proc.proc.is_alive()
        frames = list(perf.frames())
    assert len(frames) == perf.num_frames
