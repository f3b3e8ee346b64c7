"""``gdance inspect`` and ``gdance convert``: look at and rewrite BVH files."""

from __future__ import annotations

from engine.cli.args import check_rate, printable

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="show joints, frames, fps, duration, height and suspected tracking "
                                       "glitches of a BVH file")
    p.add_argument("file", help="BVH file")
    p.add_argument("--trim-start", type=int, default=None, metavar="N",
                   help="frames before N are not searched for glitches (default 8, as corpus build trims)")
    p.add_argument("--source-fps", type=float, default=None, help="true frame rate when the header lies")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("convert", help="rewrite a BVH file, optionally resampled and trimmed")
    p.add_argument("input", help="BVH file to read")
    p.add_argument("output", help="BVH file to write (atomically)")
    p.add_argument("--source-fps", type=float, default=None,
                   help="true frame rate of the input when its header lies (CMU salsa takes: 60)")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate")
    p.add_argument("--trim-start", type=int, default=0, metavar="N",
                   help="drop the first N frames (before resampling), e.g. a T-pose blend-in")
    p.add_argument("--root", default=None, metavar="JOINT",
                   help="make JOINT the root (its world motion per frame; joints not below it are dropped), "
                        "e.g. Hips under a static joint_Root")
    p.add_argument("--rotation-only", action="store_true",
                   help="drop the position channels of every joint but the root (their motion is discarded)")
    p.add_argument("--upright", action="store_true",
                   help="turn a rest pose that is not upright upright, every frame's joint positions unchanged "
                        "(as corpus build does)")
    p.set_defaults(func=cmd_convert)


def cmd_inspect(args: argparse.Namespace) -> int:
    from corpus import figure_height, read_bvh
    from corpus.errors import GdanceError
    from corpus.glitches import find_glitches
    from corpus.grains import DEFAULT_TRIM_START
    from corpus.layout import layout_notes

    check_rate(args.source_fps, "--source-fps")
    m = read_bvh(args.file, fps=args.source_fps)
    sk = m.skeleton
    trim = DEFAULT_TRIM_START if args.trim_start is None else args.trim_start
    if trim < 0:
        raise GdanceError(f"--trim-start must be >= 0, got {trim}")
    glitches = [{"frames": [g.start, g.stop - 1], "score": round(g.score, 1), "jump": round(g.jump, 5),
                 "offset": round(g.offset, 5), "joints": [sk.names[j] for j in g.joints]}
                for g in find_glitches(m, start=trim)]
    animated = [sk.names[j] for j in m.animated_joints()]
    layout = {"layout_" + k: v for k, v in layout_notes(m, args.file).items()}
    info = {
        "file": args.file,
        "joints": sk.num_joints,
        "joint_names": list(sk.names),
        "animated_joints": len(animated),
        "animated_joint_names": animated,
        "end_sites": len(sk.end_sites),
        "channels": sum(len(c) for c in sk.channels),
        "rotation_orders": sorted({sk.rotation_order(j) for j in range(sk.num_joints) if sk.rotation_order(j)}),
        "frames": m.num_frames,
        "fps": m.fps,
        "header_fps": 1.0 / m.meta["header_frame_time"],
        "duration_s": m.duration,
        "height": figure_height(sk),
        **layout,
        "glitches": glitches,
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(printable(args.file))
    print(f"  joints      {info['joints']} ({info['animated_joints']} animated), {info['end_sites']} end sites, "
          f"{info['channels']} channels, orders {'/'.join(info['rotation_orders'])}")
    fps_note = "" if args.source_fps is None else f" (header says {info['header_fps']:g})"
    print(f"  frames      {info['frames']} at {info['fps']:g} fps{fps_note} = {info['duration_s']:.2f} s")
    print(f"  height      {info['height']:.4f} (rest pose, file units); {info['layout_frames_height']:.4f} "
          f"in the frames (median, {info['layout_up_axis']} up)")
    # Names come from the file: escape codes in them are printed as escapes, never sent raw.
    print(f"  animated    {', '.join(printable(n) for n in animated)}")
    for n in info["layout_notes"]:
        print(f"  note        {printable(n)}")
    if not glitches:
        print(f"  glitches    none suspected (from frame {trim})")
    for g in glitches:
        a, b = g["frames"]
        where = f"frame {a}" if a == b else f"frames {a}-{b}"
        spread = f", offset {g['offset']:.4f} spread around it" if g["offset"] else ""
        print(f"  glitch      {where}: root step {g['jump']:.4f} ({g['jump'] / info['height']:.1%} of the height), "
              f"score {g['score']:g}{spread}; rotations off: {', '.join(printable(n) for n in g['joints'])}")
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    from corpus import read_bvh, write_bvh
    from corpus.errors import GdanceError
    from corpus.resample import resample, trim

    check_rate(args.source_fps, "--source-fps")
    check_rate(args.fps, "--fps")
    m = read_bvh(args.input, fps=args.source_fps)
    if not 0 <= args.trim_start < max(m.num_frames, 1):
        raise GdanceError(f"--trim-start {args.trim_start} must be between 0 and {m.num_frames - 1}")
    if args.trim_start:
        m = trim(m, args.trim_start)
    if args.root is not None:
        from corpus.layout import reroot

        m = reroot(m, args.root)
    if args.rotation_only:
        from corpus.layout import drop_translations

        m = drop_translations(m)
    if args.upright:
        from corpus.layout import AXES, frames_up_axis, rest_up_direction, rotate_rest, upright_rotation

        up = frames_up_axis(m)
        if up != 1:
            raise GdanceError(f"--upright: the figure stands along {AXES[up]} in its frames; it needs Y up")
        m = rotate_rest(m, upright_rotation(rest_up_direction(m, up)))
    if args.fps is not None:
        from corpus.limits import MAX_JOINT_FRAMES
        from corpus.resample import resample_frames

        n = resample_frames(m.num_frames, m.fps, args.fps)
        if n * m.skeleton.num_joints > MAX_JOINT_FRAMES:
            raise GdanceError(f"--fps {args.fps:g} would make {n:,} frames of {m.skeleton.num_joints} joints, more "
                              f"than a BVH file may hold ({MAX_JOINT_FRAMES:,} joint poses)")
        m = resample(m, args.fps)
    try:
        write_bvh(m, args.output)
    except OSError as e:
        raise GdanceError(f"cannot write: {e.strerror or e}", args.output) from None
    print(f"wrote {args.output}: {m.num_frames} frames at {m.fps:g} fps")
    return 0
