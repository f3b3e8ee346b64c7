"""Rendering: a checked score program and a corpus in, one Motion per dancer out.

The steps, each its own module:

1. :mod:`engine.rendering.scheduler` -- grain onsets of every voice (phase accumulator + jitter);
2. per-event parameters -- gain, mix weight, window, match settings -- are the score's signals
   evaluated at the onsets (:mod:`engine.score.signals`);
3. :mod:`engine.rendering.latent` -- the latent target of every event, voices in dependency order;
4. :mod:`engine.rendering.resolve` -- ``match`` events pick corpus grains; ``decode`` events of each scale
   are decoded together in batches by that scale's model;
5. :mod:`engine.rendering.mix` -- each dancer's grains are mixed onto its timeline (order-independent
   windowed quaternion mixing, root integrated once), placed and turned as the score says;
6. the timeline runs at the corpus frame rate; if the score asks for another rate the finished
   motion is resampled, so the output has exactly ``duration x fps`` frames.

Randomness: every voice has its own generators derived from the score seed and the voice's
qualified name, so adding a voice does not change what the others do, and the same score,
corpus and seed give byte-identical output.
"""

from __future__ import annotations

import math
import os
import shutil
import time as _time
from pathlib import Path

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion
from corpus.progress import progress_bar
from corpus.store import Corpus
from engine.rendering.events import RenderResult, RenderStats, concat_events
from engine.rendering.stream import StreamRender
from engine.score import program as P

__all__ = ["RenderStats", "RenderResult", "render_program", "render_to_file", "Controllers", "RENDER_BLOCK",
           "BYTES_PER_POSE", "MEMORY_BUDGET", "MEMORY_BUDGET_ENV", "memory_budget", "check_memory",
           "DISK_BYTES_PER_VALUE", "check_disk"]

#: Controller values for MIDI-bound signals: None (defaults), a mapping {(ch, cc): value}, or a
#: recorded :class:`engine.rendering.controllers.ControllerTimeline` (values change over score time).
Controllers = object


def render_program(program: P.ScoreProgram, corpus: Corpus, *, seed: int | None = None,
                   duration: float | None = None, controllers: Controllers = None,
                   progress: bool = False) -> RenderResult:
    """Render a checked score program on an open corpus.

    Parameters
    ----------
    program : from :func:`engine.score.check_file` / ``check_text``.
    corpus : the :class:`corpus.store.Corpus` the program was checked against.
    seed : overrides the score's seed. duration : overrides its duration (seconds, > 0).
    controllers : MIDI controller values (see :data:`Controllers`); None uses binding defaults.
    progress : show a progress bar.

    Returns a :class:`RenderResult` with one Motion per dancer (``round(duration * fps)``
    frames at the score's fps) and the render's statistics.
    """
    dur, s = _resolved(program, corpus, seed, duration, in_memory=True)
    started = _time.perf_counter()
    stream = StreamRender(program, corpus, s, dur, controllers, keep_events=True)
    parts: dict[str, list] = {d.name: [] for d in program.dancers}
    for frames in _blocks(stream, progress):
        for name, f in frames.items():
            parts[name].append(f)
        for evs in stream.events.values():  # the mixer holds what it still needs of a block's grains
            evs[-1].decoded = None
    dancers = {}
    for d in program.dancers:
        pos = np.concatenate([p for p, _ in parts[d.name]])
        rot = np.concatenate([r for _, r in parts[d.name]])
        dancers[d.name] = Motion(corpus.skeleton, float(program.fps), pos, rot, name=d.name)
    stats = _finished(stream, dur, program, started)
    voices = [concat_events(evs) for evs in stream.events.values()]
    return RenderResult(dancers, stats, voices)


def render_to_file(program: P.ScoreProgram, corpus: Corpus, path: str | os.PathLike, *, split: bool = False,
                   seed: int | None = None, duration: float | None = None, controllers: Controllers = None,
                   progress: bool = False) -> tuple[list[Path], RenderStats]:
    """Render a checked score program straight into its output file(s), block by block.

    Arguments as :func:`render_program`; ``path`` and ``split`` as
    :func:`engine.rendering.output.write_output`, whose bytes the files get. Each block of
    :data:`RENDER_BLOCK` timeline frames goes to the output as it is finished
    (:class:`engine.rendering.output.OutputStream`), so the render's memory does not grow with
    its length; it needs disk space instead (:func:`check_disk`: refused up front when the
    output's folder lacks it). Returns the written paths and the statistics.
    """
    from engine.rendering.output import OutputStream, check_output_path

    suffix = check_output_path(path, split)
    dur, s = _resolved(program, corpus, seed, duration, in_memory=False)
    check_disk(program, corpus, dur, path, overridden=duration is not None)
    started = _time.perf_counter()
    stream = StreamRender(program, corpus, s, dur, controllers)
    fps = float(program.fps)
    names = [d.name for d in program.dancers]
    with OutputStream(path, corpus.skeleton, names, stream.out_frames, fps, split=split) as out:
        for frames in _blocks(stream, progress):
            if next(iter(frames.values()))[0].shape[0]:
                out.write({n: Motion(corpus.skeleton, fps, p, r, name=n) for n, (p, r) in frames.items()})
    return out.paths, _finished(stream, dur, program, started)


def _blocks(stream: StreamRender, progress: bool):
    """The output frames of ``stream``, block after block (:data:`RENDER_BLOCK` timeline frames each)."""
    bar = progress_bar(total=stream.num_frames, desc="render", unit="frame", enabled=progress)
    try:
        while not stream.done:
            before = stream.frame
            _, frames = stream.advance(RENDER_BLOCK)
            yield frames
            bar.update(stream.frame - before)
    finally:
        bar.close()


def _finished(stream: StreamRender, dur: float, program: P.ScoreProgram, started: float) -> RenderStats:
    stats = stream.stats
    stats.frames = int(round(dur * program.fps))
    if stats.frames != stream.out:  # cannot happen: the timeline is rounded up
        raise AssertionError(f"rendered {stream.out} frames, needs {stats.frames}")
    stats.seconds = _time.perf_counter() - started
    return stats


def _resolved(program: P.ScoreProgram, corpus: Corpus, seed, duration, in_memory: bool) -> tuple[float, int]:
    """The render's duration and seed, checked (and its memory, for a render kept in memory)."""
    dur = program.duration if duration is None else float(duration)
    if not (np.isfinite(dur) and dur > 0):
        raise GdanceError(f"duration must be a positive number of seconds, got {dur:g}")
    if dur > 24 * 3600:
        raise GdanceError(f"duration {dur:g} s is longer than 24 hours")
    if in_memory:
        check_memory(program, corpus, dur, overridden=duration is not None)
    if seed is not None:
        from engine.score.params import PARAMS

        p = PARAMS["seed"]
        try:
            whole = int(seed) == seed
        except (OverflowError, ValueError, TypeError):
            whole = False
        if not (whole and p.lo <= seed <= p.hi):
            raise GdanceError(f"seed must be a whole number {p.words()}, got {seed}")
    s = program.seed if seed is None else int(seed)

    return dur, s


#: Timeline frames per block of the offline render (a minute at 60 fps): big enough that per-block
#: overhead does not count, small enough that a block's decoded grains and mixing arrays stay
#: tens of MB. The frames do not depend on it (engine.rendering.stream).
RENDER_BLOCK = 60 * 60


#: Bytes of memory an offline render needs per frame, dancer and joint, all stages and the
#: written BVH together (measured: 200-250 on 43-joint renders of 4 to 16 minutes).
BYTES_PER_POSE = 256
#: Memory an offline render may need before it is refused up front (bytes): 16 GiB, about
#: 8 hours of one 43-joint dancer at 50 fps, 2 hours of four.
MEMORY_BUDGET = 16 << 30
#: Environment variable that sets another budget, in GiB (e.g. ``GDANCE_MEMORY_BUDGET=64``).
MEMORY_BUDGET_ENV = "GDANCE_MEMORY_BUDGET"


def memory_budget() -> int:
    """The render memory budget in bytes: :data:`MEMORY_BUDGET_ENV` if set, else :data:`MEMORY_BUDGET`."""
    value = os.environ.get(MEMORY_BUDGET_ENV)
    if value is None or not value.strip():
        return MEMORY_BUDGET
    try:
        gib = float(value)
    except ValueError:
        gib = math.nan
    if not (math.isfinite(gib) and gib > 0):
        raise GdanceError(f"{MEMORY_BUDGET_ENV} must be a positive number of GiB, got {value!r}")
    return int(gib * (1 << 30))


def check_memory(program: P.ScoreProgram, corpus: Corpus, duration: float, overridden: bool = False) -> None:
    """Refuse, before any work, a render whose frames x dancers x joints would need more
    memory than :func:`memory_budget`; the error names the score's duration line (or the
    override: ``--duration``, a MIDI file's length)."""
    fps = max(float(program.fps), float(corpus.fps))  # the timeline runs at the corpus rate
    frames = int(math.ceil(duration * fps))
    dancers = max(1, len(program.dancers))
    joints = corpus.skeleton.num_joints
    need = frames * dancers * joints * BYTES_PER_POSE
    budget = memory_budget()
    if need <= budget:
        return
    why = (f"a render of {_seconds(duration)} would need about {_gb(need)} of memory ({frames:,} frames x {dancers} "
           f"dancer{'s' * (dancers != 1)} x {joints} joints), more than the budget of {_gb(budget)}: render it in "
           f"parts (--duration), to a file (`gdance render` writes frames as it renders), or set "
           f"{MEMORY_BUDGET_ENV} (GiB)")
    _refuse(program, duration, overridden, why)


#: Disk bytes a streamed render needs per value and frame: for ``.bvh`` per channel value, the
#: value waiting in the scratch file (8) and its text in the file (12: a separator, a sign,
#: three integer digits, the point and six decimals; more where values pass 999); for ``.npz``
#: per float32 of root positions and rotations, 4 in the scratch file and 4 in the file.
DISK_BYTES_PER_VALUE = {".bvh": 20, ".npz": 8}


def check_disk(program: P.ScoreProgram, corpus: Corpus, duration: float, path: str | os.PathLike,
               overridden: bool = False) -> None:
    """Refuse, before any work, a render to ``path`` (``.bvh`` or ``.npz``) the output's folder
    has no room for (:data:`DISK_BYTES_PER_VALUE` per value and frame, against the free space);
    the error names the score's duration line (or the override), as :func:`check_memory` does."""
    frames = int(math.ceil(duration * float(program.fps)))
    if Path(path).suffix.lower() == ".npz":
        values = 3 + 4 * corpus.skeleton.num_joints
        per = DISK_BYTES_PER_VALUE[".npz"]
    else:
        values = sum(max(len(c), 6) if j == 0 else len(c) for j, c in enumerate(corpus.skeleton.channels))
        per = DISK_BYTES_PER_VALUE[".bvh"]
    values *= max(1, len(program.dancers))
    need = frames * values * per
    parent = Path(path).parent if str(Path(path).parent) else Path(".")
    try:
        free = shutil.disk_usage(parent).free
    except OSError:
        return  # check_output_path has refused a folder that is not there
    if need <= free:
        return
    why = (f"a render of {_seconds(duration)} would need about {_gb(need)} of disk space in {parent} ({frames:,} "
           f"frames x {values} values, the file and its scratch files), and {_gb(free)} is free: render "
           f"it in parts (--duration) or to a folder with room")
    _refuse(program, duration, overridden, why)


def _gb(n: float) -> str:
    return f"{n / (1 << 30):.3g} GiB"


def _refuse(program: P.ScoreProgram, duration: float, overridden: bool, why: str) -> None:
    pos = None if overridden else _duration_position(program)
    if pos is None:
        raise GdanceError(f"duration {duration:g} s (given for this render): {why}" if overridden
                          else f"duration: {why}", path=program.path)
    raise GdanceError(f"duration: {why}", path=pos.path, line=pos.line, column=pos.column)


def _seconds(s: float) -> str:
    return f"{s / 3600:.3g} h" if s >= 3600 else f"{s / 60:.3g} min" if s >= 60 else f"{s:.3g} s"


def _duration_position(program: P.ScoreProgram):
    """Where the score sets its duration (its file may be an include), or None."""
    if not program.path:
        return None
    try:
        from engine.score import ast, load

        loaded = load(program.path)
    except Exception:  # noqa: BLE001 -- only for the message: the file may have changed
        return None
    header = next((it for it in loaded.items if isinstance(it, ast.Header) and it.key == "duration"), None)
    return None if header is None else header.pos
