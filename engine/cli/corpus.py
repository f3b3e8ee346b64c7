"""``gdance corpus build|add|info|query``: make, grow, describe and search grain corpora.

``default`` names the embedded corpus (``corpus/data/default.h5``) wherever a corpus file is
expected. Heavy modules (torch, FAISS) are imported only by the commands that need them;
``info`` reads the file with h5py alone.
"""

from __future__ import annotations

from engine.cli.args import check_rate, parse_take_time

import argparse
import json
import re
import sys
import time


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("corpus", help="build, extend, describe and search grain corpora (.h5)",
                       description="Build, extend, describe and search grain corpora. 'default' names the "
                                   "embedded corpus wherever a corpus file is expected.")
    csub = p.add_subparsers(dest="corpus_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: _help(p))

    b = csub.add_parser("build", help="cut recordings into grains, encode and describe them, write FILE.h5")
    b.add_argument("inputs", nargs="+", metavar="BVH_OR_DIR", help="BVH files or folders of them")
    b.add_argument("-o", "--output", required=True, metavar="FILE.h5", help="corpus file to write (atomically)")
    b.add_argument("--model", action="append", default=None, metavar="default|PATH",
                   help="a model per grain scale (repeatable); 'default' = every embedded default model "
                        "(the default)")
    b.add_argument("--source-fps", type=float, default=None, metavar="N",
                   help="true frame rate of the recordings when their headers lie (CMU salsa takes: 60)")
    b.add_argument("--fps", type=float, default=None, metavar="N",
                   help="corpus frame rate (default: the models' frame rate)")
    b.add_argument("--trim-start", type=int, default=None, metavar="N",
                   help="source frames dropped from the start of each recording (default 8: the CMU blend-in)")
    b.add_argument("--hop", action="append", default=[], metavar="SCALE=N",
                   help="frames between grain starts for a scale (default: the model's hop)")
    b.add_argument("--quick", action="store_true",
                   help="fit linear (PCA) models on these recordings, one per default scale, in seconds, instead "
                        "of using trained models (also what happens, with a note, when the default models were "
                        "trained on another skeleton); 'gdance train' makes a full model later")
    b.add_argument("--keep-glitches", action="store_true",
                   help="keep every take as recorded (default: repair tracking glitches, short spikes in the "
                        "root's motion, and record which frames were repaired)")
    b.add_argument("--performer", default=None, metavar="NAME",
                   help="who danced every recording given (default: from the takes.csv beside each recording, "
                        "else the CMU name pattern SUBJECT_TRIAL, else unknown)")
    b.set_defaults(func=cmd_build)

    a = csub.add_parser("add", help="add recordings to a corpus (encodes only the new takes)",
                        description="Add recordings to a corpus, encoding only the new takes. The corpus is "
                                    "rewritten in place (keeping its permissions), or written to -o NEW.h5. "
                                    "The embedded default corpus and read-only files are never rewritten: "
                                    "give -o NEW.h5 for them.")
    a.add_argument("corpus", metavar="FILE.h5", help="corpus file to extend ('default' = the embedded one)")
    a.add_argument("inputs", nargs="+", metavar="BVH_OR_DIR", help="BVH files or folders of them")
    a.add_argument("-o", "--output", default=None, metavar="NEW.h5",
                   help="write the extended corpus here (atomically) and leave FILE.h5 as it is")
    a.add_argument("--source-fps", type=float, default=None, metavar="N",
                   help="true frame rate of the recordings when their headers lie")
    a.add_argument("--keep-glitches", action="store_true",
                   help="keep the new takes as recorded (default: repair tracking glitches)")
    a.add_argument("--performer", default=None, metavar="NAME",
                   help="who danced every new recording (default: takes.csv beside it, else its name)")
    a.set_defaults(func=cmd_add)

    i = csub.add_parser("info", help="takes, frames, scales and grains of a corpus")
    i.add_argument("corpus", metavar="FILE.h5", help="corpus file ('default' = the embedded one)")
    i.add_argument("--json", action="store_true", help="print a JSON object")
    i.add_argument("--takes", action="store_true", help="list every take")
    i.set_defaults(func=cmd_info)

    q = csub.add_parser("query", help="the grains nearest to a grain of a take")
    q.add_argument("corpus", metavar="FILE.h5", help="corpus file ('default' = the embedded one)")
    q.add_argument("--near", required=True, metavar="TAKE@TIME",
                   help="the grain of TAKE starting nearest TIME (seconds, '12.5s' or 'm:ss'), e.g. 61_03@10s")
    q.add_argument("-k", type=int, default=8, help="number of neighbours (default 8)")
    q.add_argument("--scale", default=None, metavar="NAME", help="grain scale (default: the shortest)")
    q.add_argument("--space", choices=("latent", "descriptor"), default="latent",
                   help="match latent codes (default) or standardized descriptors")
    q.add_argument("--taboo", type=float, default=0.0, metavar="SECONDS",
                   help="leave out grains of the same take starting within SECONDS of the query grain")
    q.add_argument("--take", action="append", default=None, metavar="NAME",
                   help="only neighbours from this take (repeatable)")
    q.add_argument("--json", action="store_true", help="print a JSON object")
    q.set_defaults(func=cmd_query)
    __import__("engine.cli.views", fromlist=["_"]).register_corpus_views(csub)  # corpus map, corpus vary


def _help(p: argparse.ArgumentParser) -> int:
    p.print_help()
    return 2


def _hops(items: list[str]) -> dict[str, int]:
    from corpus.errors import GdanceError

    out = {}
    for item in items:
        m = re.fullmatch(r"\s*([^=\s]+)\s*=\s*(\d+)\s*", item)
        if not m or int(m.group(2)) < 1:
            raise GdanceError(f"--hop expects SCALE=N with N >= 1, got {item!r}")
        out[m.group(1)] = int(m.group(2))
    return out


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def _summary(path, seconds: float) -> str:
    import os

    from corpus.store import read_catalog

    cat = read_catalog(path)
    frames = sum(t.frames for t in cat.takes.values())
    scales = "; ".join(f"scale {s.name}: {s.grains:,} grains (L {s.length}, hop {s.hop}, latent {s.latent_dim})"
                       for s in cat.scales.values())
    return (f"wrote {path}: {len(cat.takes)} takes, {frames:,} frames at {cat.fps:g} fps "
            f"({frames / cat.fps / 60:.1f} min); {scales}; {_mb(os.path.getsize(path))} in {seconds:.1f} s")


def _frame_ranges(frames: list[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"``."""
    out, i = [], 0
    while i < len(frames):
        k = i
        while k + 1 < len(frames) and frames[k + 1] == frames[k] + 1:
            k += 1
        out.append(str(frames[i]) if k == i else f"{frames[i]}-{frames[k]}")
        i = k + 1
    return ", ".join(out)


def _cleaning_summary(path, names: set[str] | None = None) -> str:
    """What glitch cleaning did to the takes ``names`` (default: all) of the corpus at ``path``."""
    from corpus.store import read_info

    takes = [t for t in read_info(path)["take_list"] if names is None or t["name"] in names]
    if not any(t["cleaned"] for t in takes):
        return "tracking glitches kept as recorded (--keep-glitches)"
    fixed = [t for t in takes if t["repaired_frames"]]
    head = (f"cleaned tracking glitches (--keep-glitches keeps takes as recorded): {len(fixed)} of {len(takes)} "
            f"take(s) repaired")
    lines = [f"  {t['name']}: {len(t['repaired_frames'])} frame(s) {_frame_ranges(t['repaired_frames'])}"
             for t in fixed]
    return "\n".join([head] + lines)


def cmd_build(args: argparse.Namespace) -> int:
    from corpus.errors import GdanceError
    from corpus.grains import DEFAULT_TRIM_START
    from corpus.store import build_corpus, load_scale_sources, resolve_corpus

    check_rate(args.source_fps, "--source-fps")
    check_rate(args.fps, "--fps")
    trim = DEFAULT_TRIM_START if args.trim_start is None else args.trim_start
    if trim < 0:
        raise GdanceError(f"--trim-start must be >= 0, got {trim}")
    t0 = time.perf_counter()
    if args.quick and args.model:
        raise GdanceError("--quick fits its own models: give --quick or --model, not both")
    hops = _hops(args.hop)
    if args.quick:
        sources = []
        if hops:
            raise GdanceError("--quick uses the default scales' hops; --hop goes with --model")
    else:
        try:
            sources = load_scale_sources(args.model or ["default"], hops)
        except GdanceError:
            if args.model:
                raise
            sources = []  # no default models in this installation: fit quick ones
    quick = True if args.quick or not sources else ("auto" if not args.model else False)
    out = resolve_corpus(args.output)
    build_corpus(args.inputs, out, sources, fps=args.fps, source_fps=args.source_fps, trim_start=trim,
                 progress=True, clean=not args.keep_glitches,
                 performer=args.performer, quick=quick)
    print(_summary(out, time.perf_counter() - t0))
    print(_cleaning_summary(out))
    return 0


def cmd_add(args: argparse.Namespace) -> int:
    from corpus.store import add_takes, check_add_target, read_catalog, resolve_corpus

    check_rate(args.source_fps, "--source-fps")
    t0 = time.perf_counter()
    path = resolve_corpus(args.corpus)
    out = path if args.output is None else resolve_corpus(args.output)
    check_add_target(path, out)  # before any work: the default corpus and read-only files stay as they are
    before = set(read_catalog(path).takes)
    add_takes(path, args.inputs, source_fps=args.source_fps, progress=True, output=out,
              clean=not args.keep_glitches, performer=args.performer)
    after = set(read_catalog(out).takes)
    print(f"added {len(after - before)} take(s); " + _summary(out, time.perf_counter() - t0))
    print(_cleaning_summary(out, after - before))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from corpus.latent_units import read_latent_units
    from corpus.store import read_info

    info = read_info(args.corpus)
    for name, unit in read_latent_units(args.corpus).items():  # what walk steps and offsets count in
        info["scales"][name]["latent_unit"] = round(unit, 6)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['file']}  (gdance corpus format {info['format_version']}, {_mb(info['size_bytes'])})")
    print(f"  takes    {info['takes']}, {info['frames']:,} frames at {info['fps']:g} fps "
          f"= {info['duration_s'] / 60:.1f} min")
    perf = ", ".join(f"{p['name']} ({p['takes']} take{'s' if p['takes'] != 1 else ''}, "
                     f"{p['duration_s'] / 60:.1f} min)" for p in info["performers"])
    unknown = sum(1 for t in info["take_list"] if not t["performer"])
    if unknown:
        perf += (", " if perf else "") + f"unknown ({unknown} take{'s' if unknown != 1 else ''})"
    print(f"  performers {perf}")
    for name, s in info["scales"].items():
        print(f"  scale {name:<4} {s['grains']:>8,} grains of {s['grain_length']} frames, hop {s['hop']}, "
              f"latent {s['latent_dim']}, latent unit {s['latent_unit']:.3g}")
    if args.takes:
        for t in info["take_list"]:
            print(f"  {t['name']:<12} {t['frames']:>7,} frames  {t['frames'] / info['fps']:8.2f} s  "
                  f"{t['performer'] or 'unknown':<12} {t['source_file']}")
    return 0


def cmd_query(args: argparse.Namespace) -> int:
    import numpy as np

    from corpus.errors import GdanceError
    from corpus.store import Corpus

    if args.k < 1:
        raise GdanceError(f"-k must be >= 1, got {args.k}")
    if args.taboo < 0:
        raise GdanceError(f"--taboo must be >= 0, got {args.taboo:g}")
    take, seconds = parse_take_time(args.near)
    c = Corpus.open(args.corpus)
    s = c.scale(args.scale)
    gid = c.grain_at(s.name, take, seconds)
    t = int(s.take[gid])
    exclude = None
    if args.taboo > 0:
        near = (s.take == t) & (np.abs(s.start - s.start[gid]) <= args.taboo * c.fps)
        exclude = np.nonzero(near)[0]
    takes = None if args.take is None else [c.take_index(n) for n in args.take]
    index = c.index(s.name, args.space)
    vec = s.latents[gid] if args.space == "latent" else c.standardized_descriptors(s.name)[gid]
    res = index.search(vec, args.k, exclude=exclude, takes=takes)
    rows = [
        {"rank": r + 1, "grain": int(i), "take": c.takes[int(s.take[i])].name,
         "time_s": round(float(s.start[i] / c.fps), 4), "distance": round(float(d), 6)}
        for r, (i, d) in enumerate(zip(res.ids, res.distances)) if i >= 0
    ]
    query = {"grain": gid, "take": c.takes[t].name, "time_s": round(float(s.start[gid] / c.fps), 4),
             "scale": s.name, "space": args.space}
    if args.json:
        print(json.dumps({"query": query, "neighbours": rows}, indent=2))
        return 0
    print(f"grain {gid} of scale {s.name}: take {query['take']} at {query['time_s']:.2f} s "
          f"({s.length} frames = {s.length / c.fps:.2f} s); nearest in {args.space} space:")
    print(f"  {'rank':>4}  {'take':<12} {'time (s)':>9}  {'grain':>7}  {'distance':>9}")
    for r in rows:
        print(f"  {r['rank']:>4}  {r['take']:<12} {r['time_s']:>9.2f}  {r['grain']:>7}  {r['distance']:>9.4f}")
    if not rows:
        print("  (no grain qualifies)", file=sys.stderr)
    return 0
