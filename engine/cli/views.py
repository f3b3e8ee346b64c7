"""``gdance corpus map``, ``gdance corpus vary`` and ``gdance report``: pictures and numbers.

``corpus map`` and ``corpus vary`` are subcommands of the ``corpus`` group:
:mod:`engine.cli.corpus` calls :func:`register_corpus_views` with its sub-parser action.
``report`` is a top-level command (:func:`register`, listed in ``engine.cli.main.COMMAND_MODULES``).
Heavy modules (torch, matplotlib, scikit-learn) are imported only when a command runs.
"""

from __future__ import annotations

import argparse


def register_corpus_views(csub: argparse._SubParsersAction) -> None:
    """Add ``map`` and ``vary`` to the ``corpus`` group's subparsers."""
    m = csub.add_parser("map", help="a picture of every grain's latent code in 2-D, a render's grains on top",
                        description="Draw every grain of a scale as a dot at its latent code projected to 2-D "
                                    "(t-SNE, UMAP or PCA), consecutive grains of a take joined by thin lines, "
                                    "coloured by take or by a descriptor. --render encodes a rendered motion "
                                    "with the corpus's model and draws its grains on top, joined in time.")
    m.add_argument("corpus", metavar="FILE.h5", help="corpus file ('default' = the embedded one)")
    m.add_argument("-o", "--output", required=True, metavar="MAP.png", help="PNG to write")
    m.add_argument("--scale", default=None, metavar="NAME", help="grain scale (default: the shortest)")
    m.add_argument("--method", choices=("tsne", "umap", "pca"), default="tsne",
                   help="projection (default tsne; falls back to pca without scikit-learn; umap needs umap-learn)")
    m.add_argument("--color", default="take", metavar="take|DESCRIPTOR",
                   help="colour dots by take (default) or by a descriptor, e.g. speed_mean")
    m.add_argument("--render", default=None, metavar="OUT.bvh|OUT.npz",
                   help="a render from this corpus whose grains are highlighted")
    m.add_argument("--seed", type=int, default=0, help="seed of the t-SNE/UMAP layout (default 0)")
    m.add_argument("--width", type=int, default=1400, help="pixels (default 1400)")
    m.add_argument("--height", type=int, default=1000, help="pixels (default 1000)")
    m.set_defaults(func=cmd_map)

    v = csub.add_parser("vary", help="poses as single latent dimensions are swept (a row per dimension)",
                        description="Take the latent code of one grain, move single dimensions through negative "
                                    "and positive offsets, decode each with the scale's model and draw the "
                                    "middle frame of each decoded grain: a row per dimension, the centre in red.")
    v.add_argument("corpus", metavar="FILE.h5", help="corpus file ('default' = the embedded one)")
    v.add_argument("--take", required=True, metavar="TAKE@TIME",
                   help="the grain of TAKE starting nearest TIME (seconds, '12.5s' or 'm:ss'), e.g. 61_03@10s")
    v.add_argument("--dims", default="0-3", metavar="LIST", help="dimensions, e.g. 0-3 or 0,2,5 (default 0-3)")
    v.add_argument("--steps", type=int, default=7, help="poses per row, odd (default 7)")
    v.add_argument("--spread", type=float, default=2.0,
                   help="largest offset, in standard deviations of the dimension over the corpus (default 2)")
    v.add_argument("--scale", default=None, metavar="NAME", help="grain scale (default: the shortest)")
    v.add_argument("--width", type=int, default=1400, help="pixels (default 1400; the height follows)")
    v.add_argument("-o", "--output", required=True, metavar="VARY.png", help="PNG to write")
    v.set_defaults(func=cmd_vary)


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("report", help="quality report of a render: seams, foot skating, floor, novelty (HTML)",
                       description="Measure a rendered motion against its corpus -- joint speed percentiles "
                                   "(seam pops), horizontal foot speed at floor height (skating), joints below "
                                   "the floor and latent distance to the nearest corpus grain (novelty) -- give "
                                   "each measure a verdict against the corpus's own takes, print them, and write "
                                   "one self-contained HTML page with the numbers and figures.")
    r.add_argument("file", metavar="OUT.bvh|OUT.npz", help="a render (or any take) on the corpus's skeleton")
    r.add_argument("--corpus", default="default", metavar="FILE.h5", help="corpus (default: the embedded one)")
    r.add_argument("--scale", default=None, metavar="NAME", help="grain scale for novelty (default: the shortest)")
    r.add_argument("-o", "--output", default=None, metavar="REPORT.html",
                   help="HTML file to write (needed unless --json)")
    r.add_argument("--json", action="store_true", help="print the numbers and verdicts as one JSON object")
    r.add_argument("--refine", action="store_true",
                   help="novelty with the model's encode-time refinement against the stored latents "
                        "(minutes for a long render; default: the plain encoder on both sides)")
    r.set_defaults(func=cmd_report)


def _need_matplotlib():
    from corpus.errors import GdanceError

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise GdanceError("pictures need matplotlib: pip install 'gdance[preview]'") from None


def _output(path: str, suffix: str) -> None:
    from pathlib import Path

    from corpus.errors import GdanceError

    if Path(path).suffix.lower() != suffix:
        raise GdanceError(f"the output must end in {suffix}", path)
    parent = Path(path).parent
    if str(parent) and not parent.is_dir():
        raise GdanceError("the output folder does not exist", str(parent))


def cmd_map(args: argparse.Namespace) -> int:
    _output(args.output, ".png")
    _need_matplotlib()
    from corpus.store import Corpus
    from engine.views.maps import render_map

    corpus = Corpus.open(args.corpus)
    info = render_map(corpus, args.output, args.scale, method=args.method, color=args.color,
                      render_path=args.render, seed=args.seed, width=args.width, height=args.height)
    extra = "".join(f"; {n}: {k} rendered grains" for n, k in info["rendered"].items())
    print(f"wrote {args.output}: {info['grains']:,} grains{extra}, {info['width']}x{info['height']}")
    return 0


def cmd_vary(args: argparse.Namespace) -> int:
    _output(args.output, ".png")
    from engine.cli.args import parse_take_time

    take, time = parse_take_time(args.take, "--take")
    _need_matplotlib()
    from corpus.store import Corpus
    from engine.views.maps import render_vary

    corpus = Corpus.open(args.corpus)
    info = render_vary(corpus, args.output, take, time, args.dims, steps=args.steps, spread=args.spread,
                       scale=args.scale, width=args.width)
    print(f"wrote {args.output}: dimensions {', '.join(map(str, info['dims']))} x {info['steps']} steps, "
          f"{info['width']}x{info['height']}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from corpus.errors import GdanceError

    if args.output is None and not args.json:
        raise GdanceError("give -o REPORT.html (the HTML report) or --json (the numbers)")
    if args.output is not None:
        _output(args.output, ".html")
        _need_matplotlib()
    import json

    from corpus.store import Corpus
    from engine.views import report

    corpus = Corpus.open(args.corpus)
    rep = report.build_report(args.file, corpus, args.scale, refine=args.refine)
    if args.output is not None:
        report.write_report(args.output, rep, corpus)
    if args.json:
        print(json.dumps(report.report_json(rep), indent=2))
        return 0
    for line in report.summary_lines(rep):
        print(line)
    print(f"wrote {args.output}")
    return 0
