"""Things of one kind by the name the command line, the profiles and the tables use: one
:class:`Registry` per concept (sensor presets, robot presets, scenarios of a log, of the
closed loop, held-out logs, estimators of the closed loop, the benchmark's entrants), each
with the same lookup and the same error for a name it does not hold.
The bottom layer (it imports only :mod:`tiltfusion.errors`)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, TypeVar

from .errors import ParameterError

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(dict):
    """A dict of one ``kind`` of thing by name; ``registry[name]`` of a name it does not hold
    raises :class:`ParameterError` ``unknown KIND 'name'WHERE (LABEL: a, b, c HINT)``."""

    def __init__(self, kind: str, items=(), *, label: str = "known", where: str = "", hint: str = ""):
        super().__init__(items)
        self.kind, self.label, self.where, self.hint = kind, label, where, hint

    def __missing__(self, name):
        raise ParameterError(f"unknown {self.kind} '{name}'{self.where} ({self.label}: {', '.join(self)}{self.hint})")

    def add(self, name: str, thing: T) -> T:
        """Register ``thing`` under ``name`` (what the command line then finds) and return it."""
        self[name] = thing
        return thing

    def named_or_file(self, key: str | Path, load: Callable[[Path], T]) -> T:
        """The thing named ``key``, or ``load(path)`` of the TOML file ``key`` (a ``.toml``
        name, or a file that exists); else the unknown-name error."""
        key = str(key)
        if key in self:
            return self[key]
        p = Path(key)
        if p.suffix.lower() == ".toml" or p.exists():
            return load(p)
        return self[key]
