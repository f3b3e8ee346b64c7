"""Public names loaded on first use, so that importing a package stays light (no torch, no FAISS).

A package lists its heavy names as ``{name: (module, attribute)}`` and hands the table to
:func:`lazy_names`, which returns the package's module-level ``__getattr__`` and ``__dir__``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

__all__ = ["lazy_names"]


def lazy_names(package: str, namespace: dict[str, Any], table: dict[str, tuple[str, str]]
               ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` whose module globals are ``namespace``.

    ``__getattr__(name)`` imports ``table[name]``'s module the first time ``name`` is asked
    for and keeps the attribute in ``namespace`` (later lookups do not reach it again);
    ``__dir__`` lists the globals and the lazy names together.
    """

    def __getattr__(name: str) -> Any:
        if name in table:
            module, attr = table[name]
            value = getattr(importlib.import_module(module), attr)
            namespace[name] = value
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(table))

    return __getattr__, __dir__
