"""``gdance live`` (play a score in real time under MIDI control) and ``gdance midi list|learn``."""

from __future__ import annotations

from engine.cli.args import duration

import argparse
import sys

def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "live",
        help="play a score in real time: MIDI controllers move it, frames stream out over OSC",
        description="Render SCORE in real time at its frame rate. Control changes from a MIDI input move the "
                    "parameters the score binds with `midi cc N ch C -> lo..hi`; every frame goes out as one OSC "
                    "bundle (docs/live.md). Stops after --duration, at the end of the score, or on Ctrl-C, and "
                    "then writes the take (-o) and the controller changes (--record) so that "
                    "`gdance render SCORE --midi-file take.mid` replays it exactly.",
    )
    p.add_argument("score", nargs="?", help="the score (.gds)")
    p.add_argument("--midi-in", metavar="NAME",
                   help="listen to the first MIDI input port whose name contains NAME (see `gdance midi list`)")
    p.add_argument("--virtual", action="store_true",
                   help="open a new MIDI input port called NAME (from --midi-in) for controllers to connect to")
    p.add_argument("--midi-file", metavar="FILE.mid",
                   help="play the controller changes of a MIDI file (e.g. a --record'ed take) instead of a port")
    p.add_argument("--osc", metavar="HOST[:PORT]",
                   help="send every frame as an OSC bundle to HOST:PORT over UDP (port default 9004)")
    p.add_argument("--duration", type=duration, metavar="T",
                   help="stop after T (seconds, or 90s, 2min; default: the score's duration)")
    p.add_argument("-o", "--output", metavar="TAKE.bvh", help="write the take here (.bvh or .npz)")
    p.add_argument("--record", metavar="TAKE.mid", help="write the applied controller changes to this MIDI file")
    p.add_argument("--corpus", metavar="FILE", help="corpus to render from (default: the score's)")
    p.add_argument("--seed", type=int, help="seed (default: the score's)")
    p.add_argument("--no-status", action="store_true", help="no status line")
    p.add_argument("--watch", action="store_true",
                   help="live coding: when the score is saved, play the new version from the next frames (voices "
                        "with unchanged names keep their state); a version with errors prints them and the old one "
                        "plays on. Renders in the loop's thread (docs/live.md, 'Live coding')")
    p.add_argument("--rt", action="store_true",
                   help="run the frame loop with real-time scheduling (Linux, needs root or CAP_SYS_NICE): "
                        "steadier frames on a busy machine")
    # Hidden, for tests and benchmarks: replay a BVH take instead of rendering a score.
    p.add_argument("--replay-bvh", metavar="FILE", help=argparse.SUPPRESS)
    p.add_argument("--replay-fps", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--replay-start", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--play-music", action="store_true",
                   help="play the score's music through JACK (ports gdance-music:out_1/2), in sync with the frames")
    p.add_argument("--offline", action="store_true", help=argparse.SUPPRESS)  # no clock: as fast as possible
    p.set_defaults(func=cmd_live)

    m = sub.add_parser("midi", help="MIDI ports: list them, or show which controller a knob sends",
                       description="Inspect MIDI input. The backend is mido's: set MIDO_BACKEND (e.g. "
                                   "mido.backends.rtmidi/UNIX_JACK under JACK); see docs/live.md.")
    msub = m.add_subparsers(dest="midi_command", metavar="SUBCOMMAND")
    ml = msub.add_parser("list", help="list MIDI input and output ports")
    ml.set_defaults(func=cmd_midi_list)
    mlearn = msub.add_parser("learn", help="print channel, controller number and value as knobs move",
                             description="Print every control change that arrives (channel, cc, value) with the "
                                         "score binding that listens to it, until Ctrl-C or --duration.")
    mlearn.add_argument("--midi-in", metavar="NAME", default=None,
                        help="listen to the first input port whose name contains NAME "
                             "(default: a virtual port named gdance-learn)")
    mlearn.add_argument("--virtual", action="store_true", help="open a virtual port named NAME instead")
    mlearn.add_argument("--duration", type=duration, metavar="T", help="stop after T")
    mlearn.set_defaults(func=cmd_midi_learn)
    m.set_defaults(func=lambda args: (m.print_help(), 2)[1])


# ---- gdance live ---------------------------------------------------------------------------------

def _score_source(score: str, corpus: str | None, seed: int | None):
    """The source ``gdance live`` plays: :func:`engine.live.performance.live_performance`."""
    from engine.live.performance import live_performance

    return live_performance(score, corpus, seed)


def cmd_live(args: argparse.Namespace) -> int:
    from corpus.errors import GdanceError
    from engine.live import loop as live, midi_ports as midi

    if args.virtual and not args.midi_in:
        raise GdanceError("--virtual needs --midi-in NAME: the name of the port to open")
    if args.midi_file and args.midi_in:
        raise GdanceError("use either --midi-in (a port) or --midi-file (recorded controllers), not both")
    if args.score and args.replay_bvh:
        raise GdanceError("give either SCORE or --replay-bvh, not both")
    from engine.cli.args import check_seed

    check_seed(args.seed)
    osc = None
    if args.osc:
        from engine.live.osc import parse_host_port

        try:
            osc = parse_host_port(args.osc)
        except ValueError as e:
            raise GdanceError(f"--osc {args.osc}: {e}") from None
    if args.output:
        live.check_take_path(args.output)
    if args.record:
        live.check_record_path(args.record)

    music = None
    if args.play_music:
        if not args.score:
            raise GdanceError("--play-music plays the score's music: give the SCORE")
        if args.offline:
            raise GdanceError("--play-music plays in real time; it cannot run --offline")
    # Open the port first: a missing port should fail before a corpus loads.
    midi_in = None
    if args.midi_in:
        midi_in = midi.open_input(args.midi_in, virtual=args.virtual)
    try:
        if args.replay_bvh:
            from corpus import read_bvh

            source = live.ReplaySource(read_bvh(args.replay_bvh, fps=args.replay_fps), start=args.replay_start)
        elif args.score and getattr(args, "watch", False):
            from engine.live.watch import WatchedPerformance

            source = WatchedPerformance(args.score, args.corpus, args.seed)
        elif args.score:
            source = _score_source(args.score, args.corpus, args.seed)
        else:
            raise GdanceError("give the SCORE to play")
        duration = args.duration
        if args.midi_file:
            from engine.rendering.controllers import read_midi_file

            timeline = read_midi_file(args.midi_file, fps=source.fps, bound=set(source.bindings()))
            midi_in = live.TimelinePlayer(timeline)
            if duration is None and source.duration is None:
                duration = timeline.duration
        if duration is None and source.duration is None and args.offline:
            raise GdanceError("--offline needs --duration (or --midi-file, whose length it takes)")
        if args.rt:
            from engine.live.clock import request_realtime_priority

            why = request_realtime_priority()
            if why:
                print(f"gdance live: warning: {why}", file=sys.stderr)
        if args.play_music:
            music = _music_player(source)
        _announce(source, midi_in, osc, args)
        result = live.run_live(source, duration=duration, midi_in=midi_in, osc_out=osc, record_path=args.record,
                               take_path=args.output, status=False if args.no_status else None,
                               realtime=not args.offline, music=music)
    finally:
        if midi_in is not None:
            midi_in.close()
        if music is not None:
            music.close()
    print(f"gdance live: {result.summary()}", flush=True)
    return 0


def _announce(source, midi_in, osc, args) -> None:
    where = "no MIDI input" if midi_in is None else f"MIDI from {midi_in.name!r}"
    to = f", OSC to {osc[0]}:{osc[1]}" if osc else ""
    bound = sorted(source.bindings())
    b = ", ".join(f"ch {c} cc {n}" for c, n in bound) or "no controllers"
    mode = "offline" if args.offline else "live"
    print(f"gdance live: started ({mode}, {source.fps:g} fps, {where}{to}; listening to {b})", flush=True)


# ---- gdance midi -------------------------------------------------------------------------------------

def cmd_midi_list(args: argparse.Namespace) -> int:
    from engine.live import midi_ports as midi

    inputs, outputs = midi.list_ports()
    print(f"backend: {midi.backend_name()}")
    print("input ports (gdance live --midi-in NAME):")
    for n in inputs or ["(none)"]:
        print(f"  {n}")
    print("output ports:")
    for n in outputs or ["(none)"]:
        print(f"  {n}")
    return 0


def cmd_midi_learn(args: argparse.Namespace) -> int:
    import time

    from corpus.errors import GdanceError
    from engine.live import midi_ports as midi
    from engine.rendering.controllers import MessageCounts, classify_message

    if args.virtual and not args.midi_in:
        raise GdanceError("--virtual needs --midi-in NAME: the name of the port to open")
    name, virtual = (args.midi_in, args.virtual) if args.midi_in else ("gdance-learn", True)
    counts = MessageCounts()
    with midi.open_input(name, virtual=virtual) as inp:
        print(f"listening on {'virtual port ' if virtual else ''}{inp.name!r}: move a knob (Ctrl-C stops)", flush=True)
        end = None if args.duration is None else time.monotonic() + args.duration
        try:
            while end is None or time.monotonic() < end:
                for item in inp.drain():
                    kind, ev = classify_message(item)
                    counts.add(kind)
                    if ev is not None:
                        ch, cc, v = ev
                        print(f"ch {ch:2d}  cc {cc:3d}  value {v:3d}    score: midi cc {cc} ch {ch} -> 0..1", flush=True)
                    else:
                        print(f"  ({'not a controller' if kind == 'other' else 'malformed'}: {_describe(item)})",
                              flush=True)
                time.sleep(0.005)
        except KeyboardInterrupt:
            pass
    print(f"{counts.total} messages: {counts.summary()}", file=sys.stderr)
    return 0


def _describe(item) -> str:
    """A message for humans: mido's text, or the bytes in hex."""
    try:
        import mido

        return str(mido.Message.from_bytes(list(item))) if not isinstance(item, mido.Message) else str(item)
    except (TypeError, ValueError, KeyError, IndexError):
        try:
            return " ".join(f"{int(b):02x}" for b in item)
        except (TypeError, ValueError):
            return repr(item)


def _music_player(source):
    """A JACK player of the score's music, from its ``from`` time (engine.live.audio)."""
    from corpus.errors import GdanceError
    from engine.live.audio import MusicPlayer

    program = getattr(source, "program", None)
    spec = None if program is None else program.music
    if spec is None:
        raise GdanceError("--play-music: the score has no music line")
    return MusicPlayer(spec.path, spec.start)
