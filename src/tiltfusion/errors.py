"""Errors a user can cause, each rendered as one line that says where and what."""

from __future__ import annotations

import re


class TiltfusionError(Exception):
    """Base of the errors the command line turns into one line and exit code 2."""


class InputError(TiltfusionError):
    """A defect in a user's file: which file, which row and column, and what is wrong.

    ``row`` is the 1-based line number in the file (the header is line 1), so an
    editor's "go to line" lands on it.
    """

    def __init__(self, file: str | None, message: str, row: int | None = None,
                 column: str | None = None):
        self.file = file
        self.row = row
        self.column = column
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        where = str(self.file) if self.file is not None else "<input>"
        if self.row is not None:
            where += f":{self.row}"
        if self.column is not None:
            where += f": column '{self.column}'"
        return f"{where}: {self.message}"


class ParameterError(TiltfusionError, ValueError):
    """A parameter (of a sensor, a filter, a scenario) that cannot be right."""


class OptionError(ParameterError):
    """Settings of a command that do not go together (`up` without `axis`): the command line
    shows it as a usage error, with its --help hint."""


class TiltfusionWarning(UserWarning):
    """A setting or input that works but gives a result a user should know about (a
    filter that ignores a sensor); the command line prints it as one line."""


def setting(name: str, value: object = None) -> str:
    """A library setting as a message names it: `` `name` `` or `` `name='value'` `` (the
    keyword argument of the function that takes it). The command line shows each as its own
    flag (:func:`as_flags`), so the library's messages need not know the command line."""
    return f"`{name}`" if value is None else f"`{name}={value!r}`"


_SETTING = re.compile(r"`([a-z][A-Za-z0-9_]*)(?:=('[^'`]*'|[^`']*))?`")


def as_flags(text: str, flags: dict[str, str]) -> str:
    """``text`` with every :func:`setting` whose name ``flags`` knows written as that flag
    (`bad_acc='predict'` -> --bad-acc predict; a key ``name=value`` maps a setting with that
    value to a flag of its own); the others are left as they are."""
    def flag(m: re.Match) -> str:
        name, value = m.group(1), m.group(2)
        if value is not None and f"{name}={value}" in flags:  # a flag of its own: view=False -> --no-view
            return flags[f"{name}={value}"]
        if name not in flags:
            return m.group(0)
        if value is None:
            return flags[name]
        return f"{flags[name]} {value[1:-1] if value.startswith(chr(39)) else value}"

    return _SETTING.sub(flag, text)
