"""The ``gdance`` command line.

Each group of commands lives in its own ``engine.cli_*`` module with a ``register(sub)``
function that adds its subparsers; handlers import heavy modules (torch, faiss) only when
they run, so ``gdance check`` and ``gdance inspect`` start instantly.

User errors (:class:`corpus.errors.GdanceError`) print one line and exit non-zero; there is
never a traceback for them.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from corpus.errors import GdanceError

#: Modules that contribute subcommands, in the order ``gdance --help`` lists them.
COMMAND_MODULES = [
    "engine.cli.motion",
    "engine.cli.train",
    "engine.cli.preview",
    "engine.cli.score",
    "engine.cli.corpus",
    "engine.cli.render",
    "engine.cli.live",
    "engine.cli.views",
    "engine.cli.music",
    "engine.cli.lsp",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gdance",
        description="Granular synthesis for dance: render text scores into motion from a mocap corpus.",
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


class _VersionAction(argparse.Action):
    """``--version``: the installed version, looked up only when asked for (reading the package
    metadata imports ``importlib.metadata`` and ``email`` and scans the install: tens of ms that
    every other command would pay at start-up)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0,
                         help=help or "show program's version number and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"gdance {_version()}")  # on stdout, as argparse's own version action
        parser.exit()


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("gdance")
    except Exception:  # not installed (running from a checkout)
        return "0+unknown"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
        return 0 if rc is None else int(rc)
    except GdanceError as e:
        from engine.cli.args import printable  # messages quote names read from files: never raw escapes

        print(f"gdance {args.command}: error: {printable(str(e))}", file=sys.stderr)
        if e.detail:
            print(e.detail, file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"gdance {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # Output piped into `head` and closed early: not an error worth a traceback.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as e:
        # A file that cannot be written or read (read-only, disk full, ...) where a command has
        # no message of its own: one line too.
        from engine.cli.args import printable

        where = f"{e.filename}: " if e.filename else ""
        print(f"gdance {args.command}: error: {printable(where + (e.strerror or str(e)))}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
