"""Reading a score and the files it includes (``include``), and the catalog of the corpus it names."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from corpus.catalog import Catalog
from corpus.errors import GdanceError

from . import ast
from .diagnostics import MEANING, Diagnostic
from .parser import parse

__all__ = ["Loaded", "diagnostic", "load", "load_text", "read_catalog"]


@dataclass
class Loaded:
    """A score and everything it includes, parsed; ``items`` is the merged top level."""

    main: ast.Score
    files: dict[str, ast.Score]  # path -> parsed file, main first
    texts: dict[str, str]  # path -> text (for caret lines)
    items: list = field(default_factory=list)
    diagnostics: list[Diagnostic] = field(default_factory=list)  # include problems

    @property
    def path(self) -> str | None:
        return self.main.path


def _read_file(path: str) -> bytes:
    return Path(path).read_bytes()


def load(path: str | os.PathLike, read: Callable[[str], bytes] | None = None) -> Loaded:
    """Parse ``path`` and, recursively, the files it includes (each once; a cycle is an error).

    ``read`` maps a path to its bytes (default: the file system), so tests and editors can supply
    unsaved text. A syntax error in any file raises ScoreError (exit code 2); a missing main file
    raises GdanceError.
    """
    read = read or _read_file
    path = str(path)
    try:
        data = read(path)
    except (OSError, ValueError) as e:
        raise GdanceError(f"cannot read score: {getattr(e, 'strerror', None) or e}", path=path) from None
    return _load(parse(data, path), data, read)


def load_text(text: str | bytes, path: str | None = None, read: Callable[[str], bytes] | None = None) -> Loaded:
    """Like :func:`load` for text in memory; includes are resolved relative to ``path`` (or the cwd)."""
    return _load(parse(text, path), text, read or _read_file)


def _load(main: ast.Score, data, read) -> Loaded:
    from .parser import decode_source

    key = main.path or "<score>"
    loaded = Loaded(main, {key: main}, {key: decode_source(data, main.path)})
    active = [_norm(main.path) if main.path else None]
    loaded.items = _expand(main, loaded, read, active)
    return loaded


def _norm(p: str) -> str:
    return os.path.normcase(os.path.abspath(p))


def _expand(score: ast.Score, loaded: Loaded, read, active: list) -> list:
    out = []
    base = os.path.dirname(score.path) if score.path else os.getcwd()
    for item in score.items:
        if not isinstance(item, ast.Include):
            out.append(item)
            continue
        target = os.path.join(base, item.path)
        norm = _norm(target)
        if norm in active:
            chain = [os.path.basename(p) for p in active if p] + [os.path.basename(target)]
            loaded.diagnostics.append(diagnostic(loaded.texts, item.pos, f"include cycle: {' -> '.join(chain)}",
                                            "an include chain that never comes back to a file already including it"))
            continue
        if any(_norm(p) == norm for p in loaded.files if p != "<score>"):
            continue  # already included elsewhere: each file's definitions are made once
        try:
            data = read(target)
        except (OSError, ValueError) as e:  # ValueError: a path the system cannot name (NUL)
            reason = getattr(e, "strerror", None) or str(e)
            loaded.diagnostics.append(diagnostic(loaded.texts, item.pos, f"cannot include \"{item.path}\": {reason}",
                                            f"a score file relative to {base or '.'}"))
            continue
        sub = parse(data, target)
        from .parser import decode_source

        loaded.files[target] = sub
        loaded.texts[target] = decode_source(data, target)
        out.extend(_expand(sub, loaded, read, active + [norm]))
    return out


def diagnostic(texts: dict, pos: ast.Pos, message: str, expected: str | None = None) -> Diagnostic:
    text = texts.get(pos.path or "<score>")
    line = None
    if text is not None and pos.line:
        lines = text.split("\n")
        line = lines[pos.line - 1] if pos.line <= len(lines) else ""
    return Diagnostic(message, pos.path or "<score>", pos.line or None, pos.column or None, line, expected, MEANING)



def read_catalog(corpus: str, base_dir: str | None = None) -> Catalog:
    """The catalog of a corpus: ``default`` (the embedded corpus) or a path (relative to ``base_dir``).

    Uses ``corpus.store.read_catalog`` (h5py only). A missing store module or file is a GdanceError.
    """
    try:
        from corpus import store  # lazy: h5py only, but not needed to parse or format
    except ImportError as e:
        raise GdanceError(f"cannot read the corpus catalog: the corpus store is not available ({e})") from None
    if corpus == "default":
        path = getattr(store, "DEFAULT_CORPUS", None)
        if path is None or not os.path.exists(str(path)):
            raise GdanceError("the embedded default corpus is missing (build it, or pass --corpus PATH)",
                              path=None if path is None else str(path))
    else:
        path = corpus if os.path.isabs(corpus) or base_dir is None else os.path.join(base_dir, corpus)
        if not os.path.exists(path):
            raise GdanceError("corpus file not found", path=path)
    return store.read_catalog(str(path))
