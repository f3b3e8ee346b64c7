"""``gdance music analyze``: what a score hears in a recording (tempo, beats, features), with a plot."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    m = sub.add_parser("music", help="analyse music a score can dance to",
                       description="Music a score names (`music \"song.ogg\"`) is analysed once and cached by "
                                   "its content: tempo, beats, downbeats, onsets and smooth 0..1 features "
                                   "(docs/music.md).")
    msub = m.add_subparsers(dest="music_command", metavar="SUBCOMMAND")
    a = msub.add_parser("analyze", help="print a recording's tempo, beats and features; plot them",
                        description="Analyse a recording (or read its cached analysis) and print its tempo, "
                                    "beats and the range of every feature.")
    a.add_argument("file", help="music file (WAV, FLAC, Ogg Vorbis/Opus, MP3)")
    a.add_argument("-o", "--output", metavar="PLOT.png", default=None, help="also draw the features and beats")
    a.add_argument("--json", action="store_true", help="print the analysis as JSON (beats and onsets in seconds)")
    a.add_argument("--no-cache", action="store_true", help="analyse again even if a cached analysis exists")
    a.set_defaults(func=cmd_analyze)
    m.set_defaults(func=lambda args: (m.print_help(), 2)[1])


def cmd_analyze(args: argparse.Namespace) -> int:
    import json
    import time

    from engine.music.analysis import FEATURES
    from engine.music.cache import analyze

    t0 = time.perf_counter()
    a = analyze(args.file, use_cache=not args.no_cache)
    seconds = time.perf_counter() - t0
    if args.output:
        from engine.views.music import draw_music

        draw_music(a, args.output)
    if args.json:
        print(json.dumps({"file": args.file, "sha256": a.sha256, "duration": a.duration, "tempo": a.tempo,
                          "beats": [round(float(x), 4) for x in a.beats],
                          "downbeats": [round(float(x), 4) for x in a.downbeats],
                          "onsets": [round(float(x), 4) for x in a.onsets],
                          "features": {n: {"mean": float(a.features[n].mean()), "max": float(a.features[n].max())}
                                       for n in FEATURES}}, indent=1))
        return 0
    bpm = 60.0 / (a.beats[1:] - a.beats[:-1])
    print(f"{args.file}: {a.duration:.1f} s, tempo {a.tempo:.1f} BPM (local {bpm.min():.0f}..{bpm.max():.0f}), "
          f"{len(a.beats)} beats, {len(a.downbeats)} downbeats, {len(a.onsets)} onsets ({seconds:.2f} s)")
    print("first beats: " + ", ".join(f"{x:.2f}" for x in a.beats[:8]) + " s")
    for n in FEATURES:
        f = a.features[n]
        print(f"  {n:<11} mean {f.mean():.2f}  10%..90% {float(_q(f, 10)):.2f}..{float(_q(f, 90)):.2f}")
    if args.output:
        print(f"wrote {args.output}")
    return 0


def _q(x, q):
    import numpy as np

    return np.percentile(x, q)
