"""Reading a score and the files it includes (``include``), and the catalog of the corpus it names."""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from typing import Callable

from corpus.catalog import Catalog
from corpus.errors import GdanceError
from corpus.limits import format_size

from . import ast
from .diagnostics import MEANING, SYNTAX, Diagnostic, ScoreError
from .limits import (MAX_INCLUDE_DEPTH, MAX_INCLUDES, MAX_SCORE_BYTES, MAX_TOTAL_BYTES, SCORE_PATH_ENV, check_size,
                     library_folders, read_score_bytes, too_large)
from .parser import parse

__all__ = ["Loaded", "diagnostic", "file_stamps", "include_roots", "load", "load_text", "read_catalog", "score_files"]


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
    return read_score_bytes(path)


def _read_include(path: str) -> bytes:
    """An included file from the file system: a regular file only (never a device or a pipe)."""
    if not stat.S_ISREG(os.stat(path).st_mode):
        raise ValueError("not a regular file")
    return read_score_bytes(path)


def _is_score_name(path: str) -> bool:
    return path.lower().endswith(".gds")


def load(path: str | os.PathLike, read: Callable[[str], bytes] | None = None) -> Loaded:
    """Parse ``path`` and, recursively, the files it includes (each once; a cycle is an error).

    ``read`` maps a path to its bytes (default: the file system), so tests and editors can supply
    unsaved text. A syntax error in any file raises ScoreError (exit code 2); a missing main file
    raises GdanceError. Includes follow the rules of :func:`include_roots`; sizes and depths
    the bounds of :mod:`engine.score.limits`.
    """
    path = str(path)
    try:
        data = (read or _read_file)(path)
    except (OSError, ValueError) as e:
        raise GdanceError(f"cannot read score: {getattr(e, 'strerror', None) or e}", path=path) from None
    check_size(data, path)
    try:
        main = parse(data, path)
    except ScoreError as e:
        if _is_score_name(path) or e.exit_code != 2:
            raise
        # Not named as a score and not one: say so without showing what the file holds.
        d = e.diagnostics[0]
        raise ScoreError(Diagnostic(f"not a score (it does not parse at line {d.line}, column {d.column}, "
                                    "and its name does not end in .gds)", path, None, None, None,
                                    "a score file (NAME.gds)", SYNTAX)) from None
    return _load(main, data, read or _read_include, os.path.dirname(os.path.abspath(path)))


def load_text(text: str | bytes, path: str | None = None, read: Callable[[str], bytes] | None = None) -> Loaded:
    """Like :func:`load` for text in memory; includes are resolved relative to ``path`` (or the cwd)."""
    check_size(text, path)
    root = os.path.dirname(os.path.abspath(path)) if path else os.getcwd()
    return _load(parse(text, path), text, read or _read_include, root)


def include_roots(score_folder: str) -> list[str]:
    """The folders whose trees a score may include files from: its own folder, then the
    library folders of :data:`~engine.score.limits.SCORE_PATH_ENV`.

    An ``include`` path is relative (never absolute), ends in ``.gds`` and names a file
    relative to the including file's folder; if there is none there (or the path leaves the
    allowed trees) each library folder is tried in turn. A path that leaves every tree
    (``../../etc/x.gds``) is refused.
    """
    return [os.path.abspath(score_folder)] + library_folders()


def _load(main: ast.Score, data, read, root: str) -> Loaded:
    from .parser import decode_source

    key = main.path or "<score>"
    loaded = Loaded(main, {key: main}, {key: decode_source(data, main.path)})
    active = [_norm(main.path) if main.path else None]
    state = {"roots": include_roots(root), "bytes": len(data)}
    loaded.items = _expand(main, loaded, read, active, state)
    return loaded


def _norm(p: str) -> str:
    return os.path.normcase(os.path.abspath(p))


def _inside(path: str, root: str) -> bool:
    p, r = _norm(path), _norm(root)
    try:
        return os.path.commonpath([p, r]) == r
    except ValueError:  # another drive
        return False


def _expand(score: ast.Score, loaded: Loaded, read, active: list, state: dict) -> list:
    out = []
    base = os.path.dirname(score.path) if score.path else os.getcwd()
    roots = state["roots"]
    for item in score.items:
        if not isinstance(item, ast.Include):
            out.append(item)
            continue

        def problem(message: str, expected: str, pos: ast.Pos = item.pos) -> None:
            loaded.diagnostics.append(diagnostic(loaded.texts, pos, message, expected))

        rule = "a relative path of a .gds file in the score's folder tree (or a folder of " + SCORE_PATH_ENV + ")"
        if os.path.isabs(item.path) or item.path.startswith(("/", "\\")):
            problem(f"cannot include \"{item.path}\": include paths are relative, not absolute", rule)
            continue
        if not _is_score_name(item.path):
            problem(f"cannot include \"{item.path}\": only score files (.gds) are included", rule)
            continue
        if len(active) > MAX_INCLUDE_DEPTH:
            problem(f"cannot include \"{item.path}\": the include chain is more than {MAX_INCLUDE_DEPTH} files deep",
                    "a shorter chain of includes")
            continue
        here = os.path.normpath(os.path.join(base, item.path))
        candidates = [here] if any(_inside(here, r) for r in roots) else []
        for lib in roots[1:]:  # then the library folders, each for paths that stay inside it
            c = os.path.normpath(os.path.join(lib, item.path))
            if _inside(c, lib) and c not in candidates:
                candidates.append(c)
        if not candidates:
            problem(f"cannot include \"{item.path}\": it leaves the score's folder", rule)
            continue
        target, data, reason = None, None, None
        for c in candidates:
            norm = _norm(c)
            if norm in active:
                target = c
                break
            if any(_norm(p) == norm for p in loaded.files if p != "<score>"):
                target = c
                break
            try:
                data = read(c)
                target = c
                break
            except (OSError, ValueError) as e:  # ValueError: not a regular file, a path with NUL
                if reason is None:
                    reason = getattr(e, "strerror", None) or str(e)
            except GdanceError as e:  # too large
                reason = e.message
                break
        if target is None:
            problem(f"cannot include \"{item.path}\": {reason}", f"a score file relative to {base or '.'}")
            continue
        norm = _norm(target)
        if norm in active:
            chain = [os.path.basename(p) for p in active if p] + [os.path.basename(target)]
            problem(f"include cycle: {' -> '.join(chain)}",
                    "an include chain that never comes back to a file already including it")
            continue
        if data is None:
            continue  # already included elsewhere: each file's definitions are made once
        if len(loaded.files) > MAX_INCLUDES:
            problem(f"cannot include \"{item.path}\": the score includes more than {MAX_INCLUDES} files",
                    "fewer files")
            continue
        state["bytes"] += len(data)
        if len(data) > MAX_SCORE_BYTES or state["bytes"] > MAX_TOTAL_BYTES:
            problem(f"cannot include \"{item.path}\": "
                    + (too_large(None).message if len(data) > MAX_SCORE_BYTES else
                       f"the score and its includes hold more than {format_size(MAX_TOTAL_BYTES)}"),
                    "smaller files")
            continue
        sub = parse(data, target)
        from .parser import decode_source

        loaded.files[target] = sub
        loaded.texts[target] = decode_source(data, target)
        out.extend(_expand(sub, loaded, read, active + [norm], state))
    return out


def diagnostic(texts: dict, pos: ast.Pos, message: str, expected: str | None = None) -> Diagnostic:
    text = texts.get(pos.path or "<score>")
    line = None
    if text is not None and pos.line:
        lines = text.split("\n")
        line = lines[pos.line - 1] if pos.line <= len(lines) else ""
    return Diagnostic(message, pos.path or "<score>", pos.line or None, pos.column or None, line, expected, MEANING,
                      pos.end_line or None, pos.end_column or None)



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


def score_files(path: str) -> list[str]:
    """The score at ``path`` and every file it includes; just ``path`` when it does not load.

    What a ``--watch`` looks at: a score with errors is watched by its own file, since the next
    save may fix it.
    """
    try:
        return list(load(path).files) or [path]
    except (GdanceError, OSError):
        return [path]


def file_stamps(paths) -> dict:
    """``{path: (mtime_ns, size)}`` of each file, ``None`` for one that is missing.

    Two equal results mean no file was saved in between (as far as the file system tells).
    """
    out = {}
    for p in paths:
        try:
            st = os.stat(p)
            out[p] = (st.st_mtime_ns, st.st_size)
        except OSError:
            out[p] = None
    return out
