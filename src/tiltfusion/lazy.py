"""A package's public names imported on first use (PEP 562), so a command imports only the
rooms it runs: :func:`lazy_names` gives the package's ``__getattr__`` and ``__dir__``.
The bottom layer (it imports nothing of tiltfusion)."""

from __future__ import annotations

import importlib
import sys
from typing import Callable

__all__ = ["lazy_names"]


def lazy_names(package: str, lazy: dict[str, tuple[str, ...]]) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for the package named ``package`` (its ``__name__``), where
    ``lazy`` maps a (relative) module to the names it provides. A name is imported once, then
    kept in the package's namespace (so ``__getattr__`` is not asked again)."""
    where = {name: mod for mod, names in lazy.items() for name in names}

    def __getattr__(name: str):
        mod = where.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod, package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
