"""``gdance render``: a score and a corpus in, a BVH (or .npz) out."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render a score to BVH (or .npz)",
                       description="Render a .gds score on a corpus into one BVH holding every dancer.")
    p.add_argument("score", help="score file (.gds)")
    p.add_argument("-o", "--output", required=True, help="output file: .bvh (all dancers) or .npz (arrays)")
    p.add_argument("--seed", type=int, default=None, help="override the score's seed")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="override the score's duration")
    p.add_argument("--corpus", default=None, help="corpus file, or 'default' (overrides the score's corpus line)")
    p.add_argument("--split", action="store_true", help="one BVH file per dancer (OUT_<dancer>.bvh)")
    p.add_argument("--midi-file", default=None, metavar="FILE.mid",
                   help="apply a MIDI file's controller stream as if it were played live (the score's "
                        "duration is rendered: past the file's end each controller holds its last value; "
                        "--duration renders a recorded take at its own length)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--watch", action="store_true",
                   help="keep running: render again every time the score (or a file it includes) is saved; "
                        "a score with errors prints them and leaves the last output as it was")
    # Hidden, for tests: stop --watch after N renders (successful or not) / after T seconds.
    p.add_argument("--watch-renders", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--watch-seconds", type=float, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_render)


#: How often ``--watch`` looks at the score's files (seconds).
WATCH_POLL_S = 0.2


def cmd_watch(args: argparse.Namespace) -> int:
    """``gdance render --watch``: render, then render again on every save of the score's files.

    A render that fails (a syntax or meaning error, a bad corpus) prints its errors as a plain
    render would and leaves the output file as it was (outputs are written atomically); the
    watch goes on. Ctrl-C stops it.
    """
    import os
    import time

    from corpus.errors import GdanceError
    from engine.cli.args import printable
    from engine.score.loading import file_stamps, score_files

    once = argparse.Namespace(**{**vars(args), "watch": False})
    renders, started = 0, time.monotonic()
    seen = file_stamps(score_files(args.score))  # as they were when this render read them
    while True:
        try:
            cmd_render(once)
        except GdanceError as e:
            print(f"gdance render: error: {printable(str(e))}", file=sys.stderr)
            if e.detail:
                print(e.detail, file=sys.stderr)
            print(f"gdance render: {args.output} is left as it was; watching {args.score}", file=sys.stderr)
        renders += 1
        sys.stdout.flush()
        sys.stderr.flush()
        files = score_files(args.score)  # includes may have come or gone
        seen = {p: seen[p] if p in seen else file_stamps([p])[p] for p in files}
        while True:
            if args.watch_renders is not None and renders >= args.watch_renders:
                return 0
            if args.watch_seconds is not None and time.monotonic() - started > args.watch_seconds:
                return 0
            if file_stamps(files) != seen:
                time.sleep(WATCH_POLL_S / 2)  # let an editor finish writing the file
                seen = file_stamps(files)
                print(f"gdance render: {os.path.basename(args.score)} changed: rendering again", file=sys.stderr)
                break
            time.sleep(WATCH_POLL_S)


def cmd_render(args: argparse.Namespace) -> int:
    if getattr(args, "watch", False):
        return cmd_watch(args)
    from engine.api import load_score, open_corpus_for
    from engine.rendering.output import check_output_path
    from engine.rendering.offline import render_to_file

    from engine.cli.args import check_seed

    check_seed(args.seed)
    check_output_path(args.output, args.split)
    program = load_score(args.score, corpus=args.corpus)
    corpus = open_corpus_for(program, args.corpus)
    controllers = None
    duration = args.duration
    if args.midi_file:
        from engine.rendering.controllers import read_midi_file

        bound = [(b.channel, b.cc) for b in program.midi_bindings()]
        controllers = read_midi_file(args.midi_file, fps=program.fps, bound=bound)
        note = midi_length_note(args.midi_file, controllers.end_time(), program.duration, args.duration,
                                program.fps)
        if note:
            print(note, file=sys.stderr)
    # Frames go to the file as they are rendered: memory does not grow with the duration.
    paths, stats = render_to_file(program, corpus, args.output, split=args.split, seed=args.seed, duration=duration,
                                  controllers=controllers, progress=not args.no_progress and sys.stderr.isatty())
    for path in paths:
        print(f"wrote {path}")
    print(stats.summary())
    return 0



def midi_length_note(path: str, midi_seconds: float, score_seconds: float, duration: float | None,
                     fps: float) -> str | None:
    """The stderr line of ``--midi-file`` when the file's length is not what is rendered
    (``duration`` when given, else the score's), compared in whole frames at ``fps``; ``None``
    when they agree, or when the file is longer than an explicit ``--duration``."""
    rendered = score_seconds if duration is None else float(duration)
    f_midi, f_out = round(midi_seconds * fps), round(rendered * fps)
    if f_midi == f_out:
        return None
    what = "the score" if duration is None else "--duration"
    if f_midi < f_out:
        return (f"{path} is {midi_seconds:g} s long, {what} {rendered:g} s: rendering {rendered:g} s, every "
                f"controller holding its last value from {midi_seconds:g} s")
    if duration is None:
        return (f"{path} is {midi_seconds:g} s long, the score {rendered:g} s: rendering the score's "
                f"{rendered:g} s (--duration {midi_seconds:g} renders all of the file)")
    return None
