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
    p.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> int:
    from engine.api import load_score, open_corpus_for
    from engine.rendering.output import check_output_path, write_output
    from engine.rendering.offline import render_program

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
    result = render_program(program, corpus, seed=args.seed, duration=duration,
                            controllers=controllers, progress=not args.no_progress and sys.stderr.isatty())
    paths = write_output(args.output, result.dancers, split=args.split)
    for path in paths:
        print(f"wrote {path}")
    print(result.stats.summary())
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
