"""The gdance score language: ``.gds`` text -> syntax tree -> checked voice programs.

::

    from engine.score import check_file, parse, format_score

    program = check_file("scores/duet.gds")        # reads the corpus catalog named by the score
    program = check_file("x.gds", catalog=catalog)  # or check against a Catalog you have
    tree = parse(text, "x.gds")                     # syntax only
    text = format_score(tree)                       # canonical text (what `gdance fmt` prints)

Every problem a user can cause raises :class:`ScoreError` (a ``corpus.errors.GdanceError``)
whose diagnostics read ``file:line:col: message`` with the line, a caret and what was expected.
The grammar is ``gds.lark`` beside this file; the language is described in
docs/score-language.md. Nothing in this package imports torch or FAISS.
"""

from __future__ import annotations

import os

from corpus.catalog import Catalog
from corpus.errors import GdanceError

from . import ast
from .diagnostics import MEANING, Diagnostic, ScoreError
from .format import format_score, format_source, format_value
from .parser import parse, parse_file
from .program import (DancerProgram, DecodeSpec, FollowSource, InterpolateSource, MatchSpec, MidiBinding, MixEntry,
                      OffsetSource, OriginSource, PointSource, RootMode, ScoreProgram, VoiceProgram, VoiceSource,
                      WalkSource, WindowSpec)
from .loading import Loaded, load, load_text, read_catalog
from .validate import compile_score

__all__ = [
    "ast", "parse", "parse_file", "load", "load_text", "compile_score", "check_file", "check_text",
    "catalog_for", "read_catalog", "format_score", "format_value", "format_source", "ScoreError", "Diagnostic",
    "Loaded", "ScoreProgram", "DancerProgram", "RootMode", "VoiceProgram", "MixEntry", "MidiBinding", "WindowSpec",
    "MatchSpec", "DecodeSpec", "FollowSource", "PointSource", "OriginSource", "WalkSource", "OffsetSource",
    "InterpolateSource", "VoiceSource",
]


def catalog_for(loaded: Loaded, corpus: str | None = None) -> Catalog:
    """The catalog of the corpus a score names (``corpus`` overrides its ``corpus`` line).

    A corpus file that cannot be found is reported at the score's ``corpus`` line when the
    score named it, so the message points where the fix goes.
    """
    header = next((it for it in loaded.items if isinstance(it, ast.Header) and it.key == "corpus"), None)
    if corpus is not None:
        return read_catalog(corpus, None)
    spec = "default" if header is None or header.value is None else header.value
    base = os.path.dirname(header.pos.path) if header is not None and header.pos.path else None
    try:
        return read_catalog(spec, base)
    except GdanceError as e:
        if header is None:
            raise
        text = loaded.texts.get(header.pos.path or "<score>", "")
        lines = text.split("\n")
        line = lines[header.pos.line - 1] if 0 < header.pos.line <= len(lines) else None
        where = f" ({e.path})" if e.path else ""
        raise ScoreError(Diagnostic(f"{e.message}{where}", header.pos.path or "<score>", header.pos.line,
                                    header.pos.column, line, "`corpus default` or the path of a corpus file "
                                    "(or pass --corpus)", MEANING)) from None


def check_file(path: str | os.PathLike, catalog: Catalog | None = None, corpus: str | None = None,
               read=None) -> ScoreProgram:
    """Parse, include, check and resolve a score file into its program (raises ScoreError)."""
    loaded = load(path, read)
    if catalog is None:
        catalog = catalog_for(loaded, corpus)
    return compile_score(loaded, catalog, corpus)


def check_text(text: str | bytes, catalog: Catalog, path: str | None = None, read=None) -> ScoreProgram:
    """Like :func:`check_file` for text in memory, against a given catalog."""
    return compile_score(load_text(text, path, read), catalog)
