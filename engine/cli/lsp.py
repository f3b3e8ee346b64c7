"""``gdance lsp``: a language server for scores (the Language Server Protocol over stdio).

Built on pygls (the optional extra ``gdance[lsp]``, imported only when the command runs). It
gives the checker's diagnostics as the composer types (every syntax mistake, then the meaning
problems, with ranges), completion of keywords, take names and descriptor names from the
corpus the score names (its catalog is read once, lazily; never the model, never torch), and
hover help from the language reference (docs/score-language.md). docs/editors.md says how to
plug it into an editor.
"""

from __future__ import annotations

import argparse
import re
import sys
from functools import lru_cache
from pathlib import Path

_DOC = Path(__file__).resolve().parents[2] / "docs" / "score-language.md"
_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lsp", help="a language server for scores (diagnostics, completion, hover) over stdio",
                       description="Speak the Language Server Protocol on stdin/stdout: diagnostics as you type, "
                                   "completion of keywords, takes and descriptors, hover help. Needs the "
                                   "optional extra: pip install 'gdance[lsp]'. See docs/editors.md.")
    p.set_defaults(func=cmd_lsp)


def cmd_lsp(args: argparse.Namespace) -> int:
    try:
        server = make_server()
    except ImportError:
        print("gdance lsp: error: the language server needs pygls: pip install 'gdance[lsp]'", file=sys.stderr)
        return 1
    server.start_io()
    return 0


# ---- what the server knows -----------------------------------------------------------------------

def diagnostics_for(text: str, path: str, catalogs: dict) -> list[dict]:
    """Every diagnostic of a score's text (as ``Diagnostic.to_json``); the catalog of its corpus
    is read once per corpus and kept in ``catalogs``."""
    from corpus.errors import GdanceError
    from engine.score import ScoreError, catalog_for, compile_score, load_text
    from engine.cli.score import _corpus_key as corpus_key

    try:
        loaded = load_text(text, path)
        key = corpus_key(loaded)
        if key not in catalogs:
            catalogs[key] = catalog_for(loaded)
        program = compile_score(loaded, catalogs[key])
    except ScoreError as e:
        return [d.to_json() for d in e.diagnostics if (d.path or path) == path]
    except GdanceError as e:
        return [{"file": path, "line": 1, "col": 1, "end_line": 1, "end_col": 2, "severity": "error",
                 "message": str(e), "hint": None}]
    return [w.to_json() for w in getattr(program, "warnings", ()) if (w.path or path) == path]


def completions(catalog) -> list[tuple[str, str, str]]:
    """(label, kind, detail) for every keyword, and the catalog's takes and descriptors."""
    from engine.score.parser import KEYWORDS
    from engine.score.signatures import SIGNATURES

    out = [(k, "keyword", SIGNATURES.get(k, "keyword")) for k in sorted(KEYWORDS)]
    if catalog is not None:
        out += [(name, "take", "a take of the corpus") for name in sorted(catalog.takes)]
        out += [(name, "descriptor", "a descriptor (match target/weights)") for name in catalog.descriptors]
    return out


@lru_cache(maxsize=1)
def _sections() -> dict[str, str]:
    """Heading word -> its section's first paragraph, from the language reference."""
    out: dict[str, str] = {}
    try:
        text = _DOC.read_text(encoding="utf-8")
    except OSError:
        return out
    for m in re.finditer(r"^#{2,3} (.+)\n+((?:(?!#|```).+\n)+)", text, re.M):
        heading, para = m.group(1), m.group(2).strip()
        for word in _WORD.findall(heading.split(":")[0]):
            out.setdefault(word, f"**{heading}**\n\n{para}")
    return out


def hover_text(word: str) -> str | None:
    """Help on ``word``: its signature if it is a function, and its section of the reference."""
    from engine.score.signatures import SIGNATURES

    parts = [f"`{SIGNATURES[word]}`"] if word in SIGNATURES else []
    section = _sections().get(word)
    if section:
        parts.append(section)
    return "\n\n".join(parts) or None


def word_at(text: str, line: int, character: int) -> str | None:
    """The word under a 0-based (line, character) position."""
    lines = text.split("\n")
    if not 0 <= line < len(lines):
        return None
    for m in _WORD.finditer(lines[line]):
        if m.start() <= character <= m.end():
            return m.group()
    return None


# ---- the server ----------------------------------------------------------------------------------

def make_server():
    """The pygls server (raises ImportError without pygls)."""
    from lsprotocol import types as t
    from pygls.lsp.server import LanguageServer
    from pygls.uris import to_fs_path

    server = LanguageServer("gdance", "1")
    catalogs: dict = {}
    severity = {"error": t.DiagnosticSeverity.Error, "warning": t.DiagnosticSeverity.Warning}

    def publish(uri: str) -> None:
        doc = server.workspace.get_text_document(uri)
        path = to_fs_path(uri) or uri
        found = []
        for d in diagnostics_for(doc.source, path, catalogs):
            rng = t.Range(t.Position(d["line"] - 1, d["col"] - 1), t.Position(d["end_line"] - 1, d["end_col"] - 1))
            message = d["message"] + (f"\nexpected {d['hint']}" if d["hint"] else "")
            found.append(t.Diagnostic(range=rng, message=message, severity=severity[d["severity"]], source="gdance"))
        server.text_document_publish_diagnostics(t.PublishDiagnosticsParams(uri=uri, diagnostics=found,
                                                                             version=doc.version))

    @server.feature(t.TEXT_DOCUMENT_DID_OPEN)
    def did_open(ls, params: t.DidOpenTextDocumentParams):
        publish(params.text_document.uri)

    @server.feature(t.TEXT_DOCUMENT_DID_CHANGE)
    def did_change(ls, params: t.DidChangeTextDocumentParams):
        publish(params.text_document.uri)

    @server.feature(t.TEXT_DOCUMENT_DID_SAVE)
    def did_save(ls, params: t.DidSaveTextDocumentParams):
        publish(params.text_document.uri)

    kinds = {"keyword": t.CompletionItemKind.Keyword, "take": t.CompletionItemKind.Value,
             "descriptor": t.CompletionItemKind.Property}

    @server.feature(t.TEXT_DOCUMENT_COMPLETION, t.CompletionOptions(trigger_characters=['"', "("]))
    def completion(ls, params: t.CompletionParams):
        catalog = next(iter(catalogs.values()), None)
        if catalog is None:  # no score checked yet: the default corpus
            try:
                from engine.score import read_catalog

                catalog = catalogs.setdefault(("default",), read_catalog("default"))
            except Exception:  # noqa: BLE001  (no corpus: keywords only)
                catalog = None
        items = [t.CompletionItem(label=label, kind=kinds[kind], detail=detail)
                 for label, kind, detail in completions(catalog)]
        return t.CompletionList(is_incomplete=False, items=items)

    @server.feature(t.TEXT_DOCUMENT_HOVER)
    def hover(ls, params: t.HoverParams):
        doc = server.workspace.get_text_document(params.text_document.uri)
        word = word_at(doc.source, params.position.line, params.position.character)
        text = hover_text(word) if word else None
        if text is None:
            return None
        return t.Hover(contents=t.MarkupContent(kind=t.MarkupKind.Markdown, value=text))

    return server
