"""``gdance check`` and ``gdance fmt``: check scores against the corpus, print them canonically.

Both answer at once: they need only the parser and the corpus catalog (h5py), never torch.
"""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="check scores (syntax and meaning) against the corpus catalog",
                       description="Check each score: syntax, names, units, time ranges and value ranges, "
                                   "against the catalog of the corpus the score names. Errors print as "
                                   "file:line:col: message, warnings as file:line:col: warning: message (they "
                                   "do not fail the check). Exit code 0 clean, 1 meaning errors, 2 syntax errors.")
    p.add_argument("scores", nargs="+", metavar="SCORE.gds", help="score files")
    p.add_argument("--corpus", metavar="PATH|default", default=None,
                   help="check against this corpus instead of the one the score's corpus line names")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing for scores that check clean")
    p.add_argument("--json", action="store_true",
                   help="print every diagnostic (errors and warnings) as one JSON list on stdout, for editors: "
                        "file, line, col, end_line, end_col (1-based, end exclusive), severity, message, hint")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("fmt", help="print scores in canonical form (or rewrite them)",
                       description="Print each score in canonical form. Comments are kept. "
                                   "Exit code 2 on a syntax error; with --check, 1 if a score would change.")
    p.add_argument("scores", nargs="+", metavar="SCORE.gds", help="score files")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="change nothing; exit 1 if a score is not canonical")
    mode.add_argument("--write", action="store_true", help="rewrite scores that are not canonical, atomically")
    p.set_defaults(func=cmd_fmt)


def _report(command: str, err) -> int:
    from engine.score import ScoreError

    if isinstance(err, ScoreError):
        print(err.render(), file=sys.stderr)
    else:
        from engine.cli.args import printable

        print(f"gdance {command}: error: {printable(str(err))}", file=sys.stderr)
        if getattr(err, "detail", None):
            print(err.detail, file=sys.stderr)
    return getattr(err, "exit_code", 1)


def cmd_check(args: argparse.Namespace) -> int:
    from corpus.errors import GdanceError
    from engine.score import ScoreError, catalog_for, compile_score, load

    rc = 0
    catalogs: dict = {}
    found: list[dict] = []  # for --json
    for path in args.scores:
        try:
            loaded = load(path)
            key = args.corpus if args.corpus is not None else _corpus_key(loaded)
            if key not in catalogs:
                catalogs[key] = catalog_for(loaded, args.corpus)
            prog = compile_score(loaded, catalogs[key], args.corpus)
        except GdanceError as e:
            if args.json:
                rc = max(rc, getattr(e, "exit_code", 1))
                if isinstance(e, ScoreError):
                    found.extend(d.to_json() for d in e.diagnostics)
                else:
                    found.append(_error_json(path, e))
            else:
                rc = max(rc, _report("check", e))
            continue
        if args.json:
            found.extend(w.to_json() for w in getattr(prog, "warnings", ()))
            continue
        for w in getattr(prog, "warnings", ()):  # warnings never fail the check
            print(w.render(), file=sys.stderr)
        if not args.quiet:
            voices = sum(len(d.voices) for d in prog.dancers)
            print(f"{path}: ok ({len(prog.dancers)} dancer{'s' * (len(prog.dancers) != 1)}, "
                  f"{voices} voice{'s' * (voices != 1)}, {prog.duration:g} s at {prog.fps:g} fps)")
    if args.json:
        import json

        print(json.dumps(found, indent=1))
    return rc


def _error_json(path: str, err) -> dict:
    """A GdanceError that is not about a place in a score (a file that cannot be read), for --json."""
    line, col = getattr(err, "line", None) or 1, getattr(err, "column", None) or 1
    return {"file": getattr(err, "path", None) or path, "line": line, "col": col, "end_line": line,
            "end_col": col + 1, "severity": "error", "message": getattr(err, "message", str(err)),
            "hint": getattr(err, "detail", None)}


def _corpus_key(loaded) -> tuple:
    from engine.score import ast

    header = next((it for it in loaded.items if isinstance(it, ast.Header) and it.key == "corpus"), None)
    if header is None or header.value is None:
        return ("default",)
    return (header.pos.path, header.value)


def cmd_fmt(args: argparse.Namespace) -> int:
    from corpus.atomic import atomic_write_bytes
    from corpus.errors import GdanceError
    from engine.score import format_score, parse
    from engine.score.limits import read_score_bytes
    from engine.score.parser import decode_source

    rc = 0
    for path in args.scores:
        try:
            try:
                data = read_score_bytes(path)
            except OSError as e:
                raise GdanceError(f"cannot read score: {e.strerror or e}", path=path) from None
            text = decode_source(data, path)
            pretty = format_score(parse(text, path))
        except GdanceError as e:
            rc = max(rc, _report("fmt", e))
            continue
        if args.check:
            if pretty != text:
                print(f"{path}: not in canonical form (gdance fmt --write {path})", file=sys.stderr)
                rc = max(rc, 1)
        elif args.write:
            if pretty != text:
                try:
                    atomic_write_bytes(path, pretty.encode("utf-8"))
                except OSError as e:
                    rc = max(rc, _report("fmt", GdanceError(f"cannot write: {e.strerror or e}", path=path)))
                    continue
                print(f"formatted {path}")
        else:
            sys.stdout.write(pretty)
    return rc
