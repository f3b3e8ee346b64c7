"""``gdance preview``: a stick-figure video (MP4, GIF) or contact sheet (PNG) of a BVH file."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "preview",
        help="render a BVH file as a stick-figure video (.mp4, .gif) or contact sheet (.png)",
        description="Render every dancer of a BVH file as stick figures on a floor grid. A .mp4 or .gif "
                    "output is a video whose camera follows the dancers; a .png output is a contact sheet "
                    "of poses every N frames, side by side in rows.",
    )
    p.add_argument("file", help="BVH file (one dancer, or a gdance render holding several)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output file: .mp4, .gif or .png")
    p.add_argument("--source-fps", type=float, default=None,
                   help="true frame rate of the file when its header lies (CMU salsa takes: 60)")
    p.add_argument("--fps", type=float, default=None,
                   help="video frame rate (default the motion's; a GIF plays at most 50 fps)")
    p.add_argument("--start", type=float, default=None, metavar="SECONDS", help="first moment to show")
    p.add_argument("--end", type=float, default=None, metavar="SECONDS", help="last moment to show")
    p.add_argument("--width", type=int, default=None, help="pixels (default 960 for MP4, 640 for GIF, 1600 for PNG)")
    p.add_argument("--height", type=int, default=None,
                   help="pixels (default 16:9 of the width for videos; what the rows need for PNG)")
    p.add_argument("--every", type=int, default=None, metavar="N",
                   help="PNG: a pose every N frames of the motion (default: about 24 poses)")
    p.add_argument("--columns", type=int, default=None,
                   help="PNG: poses per row (default 8; for an ensemble, as many as keep each body 110 px tall)")
    p.add_argument("--azimuth", type=float, default=None,
                   help="view angle about the vertical in degrees, 0 = from +Z (default 20)")
    p.add_argument("--elevation", type=float, default=None,
                   help="view angle above the floor in degrees (default 20 for videos, 0 for PNG)")
    p.add_argument("--music", metavar="FILE", default=None,
                   help="MP4: mux this recording in, in sync (the motion's time 0 is --music-from into it)")
    p.add_argument("--music-from", type=float, default=None, metavar="SECONDS",
                   help="where in the recording the motion starts (default 0, or the score's `music ... from`)")
    p.add_argument("--score", metavar="SCORE.gds", default=None,
                   help="MP4: mux the music the score dances to (its `music` line), in sync")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_preview)


def cmd_preview(args: argparse.Namespace) -> int:
    from corpus import read_bvh
    from corpus.errors import GdanceError

    try:
        from engine.views.figures import DEFAULT_AZIMUTH
        from engine.views.preview import output_format, preview
    except ImportError as e:  # matplotlib missing
        raise GdanceError(f"preview needs matplotlib and imageio-ffmpeg: pip install 'gdance[preview]' ({e})") from None

    output_format(args.output)  # a bad extension fails before the file is read
    if args.source_fps is not None and not args.source_fps > 0:
        raise GdanceError(f"--source-fps must be a positive number, got {args.source_fps:g}")
    audio, audio_start = _music(args)
    motion = read_bvh(args.file, fps=args.source_fps)
    extra = {} if audio is None else {"audio": audio, "audio_start": audio_start}
    result = preview(
        motion, args.output, every=args.every, columns=args.columns, progress=not args.no_progress,
        fps=args.fps, start=args.start, end=args.end, width=args.width, height=args.height,
        azimuth=DEFAULT_AZIMUTH if args.azimuth is None else args.azimuth, elevation=args.elevation, **extra,
    )
    if audio is not None:
        print(f"muxed {audio} from {audio_start:g} s")
    if result.format == "png":
        print(f"wrote {args.output}: {result.frames} poses, {result.width}x{result.height}")
    else:
        print(f"wrote {args.output}: {result.frames} frames at {result.fps:g} fps, {result.width}x{result.height}")
    return 0


def _music(args: argparse.Namespace) -> tuple[str | None, float]:
    """The recording to mux and where in it the motion starts: ``--music`` or the score's."""
    from corpus.errors import GdanceError

    if args.music and args.score:
        raise GdanceError("give either --music FILE or --score SCORE, not both")
    start = 0.0 if args.music_from is None else float(args.music_from)
    if args.music_from is not None and not (start >= 0 and start < float("inf")):
        raise GdanceError(f"--music-from must be a time >= 0 seconds, got {args.music_from:g}")
    if args.music:
        return args.music, start
    if args.score:
        from engine.score import check_file

        program = check_file(args.score)
        if program.music is None:
            raise GdanceError("the score has no music line", args.score)
        return program.music.path, program.music.start if args.music_from is None else start
    if args.music_from is not None:
        raise GdanceError("--music-from needs --music FILE")
    return None, 0.0
