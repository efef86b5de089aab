"""Output-path safety: every file a command will write is checked before any work starts.

A command names its outputs (files, and folders with the names it will write into them)
and its inputs (logs, profiles it reads). :func:`check_outputs` refuses, with one line:

* an output that is one of the inputs (the same file by device and inode, so a symlink
  or a hard link to an input counts too), unless that input is one the command updates
  in place (``tune --profile robot.toml --out robot.toml``; written atomically);
* two outputs that are the same file;
* an output file that is a folder, or whose folder is missing, not a folder, or not
  writable; an output folder that is a file, or cannot be created.

Nothing is created here: a refused command leaves no file and no folder behind.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError

__all__ = ["Output", "OutputFolder", "check_outputs"]


@dataclass(frozen=True)
class Output:
    """A file a command will write. ``label`` names it in messages (an option such as
    ``--plot``); ``may_update`` is an input label it may replace in place."""

    path: str | os.PathLike | None
    label: str
    may_update: str | None = None


@dataclass(frozen=True)
class OutputFolder:
    """A folder a command writes into (created with its parents if missing), and the
    names (relative paths) of the files it will write there."""

    path: str | os.PathLike | None
    label: str
    names: tuple[str, ...] = field(default_factory=tuple)


def _identity(path: Path) -> tuple:
    """What makes two paths the same file: device and inode where it exists (follows
    symlinks; a hard link has the same inode), else the resolved path."""
    try:
        st = path.stat()
    except (FileNotFoundError, NotADirectoryError):
        return ("path", str(path.resolve()))
    except OSError:
        return ("path", str(path.absolute()))
    return ("inode", st.st_dev, st.st_ino)


def _writable_folder(folder: Path, what: str, file: str) -> None:
    if not folder.exists():
        raise InputError(file, f"cannot write {what}: folder '{folder}' does not exist")
    if not folder.is_dir():
        raise InputError(file, f"cannot write {what}: '{folder}' is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(file, f"cannot write {what}: folder '{folder}' is not writable")


def _check_file(path: Path, label: str) -> None:
    if path.is_dir():
        raise InputError(str(path), f"is a folder; {label} needs a file name")
    parent = path.parent if str(path.parent) else Path(".")
    _writable_folder(parent, label, str(path))


def _check_folder(path: Path, label: str) -> None:
    if path.exists():
        if not path.is_dir():
            raise InputError(str(path), f"exists and is not a folder ({label} needs a folder)")
        if not os.access(path, os.W_OK | os.X_OK):
            raise InputError(str(path), f"cannot write {label}: folder is not writable")
        return
    ancestor = path.absolute().parent
    while not ancestor.exists():  # the nearest existing ancestor decides whether it can be created
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputError(str(path), f"cannot create {label}: '{ancestor}' is not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise InputError(str(path), f"cannot create {label}: folder '{ancestor}' is not writable")


def check_outputs(outputs: list[Output | OutputFolder], inputs: dict[str, str | os.PathLike | None]) -> None:
    """Refuse (``InputError``) any output that would overwrite an input or another
    output, or that cannot be written; see the module doc. ``inputs`` maps a label
    (e.g. ``"the input log"``, ``"the profile"``) to a path; None entries, and names that
    are no file (a preset name), are skipped."""
    ins: dict[tuple, tuple[str, str]] = {}
    for label, p in inputs.items():
        if p is None or not Path(p).is_file():
            continue
        ins.setdefault(_identity(Path(p)), (label, str(p)))
    planned: dict[tuple, str] = {}

    def claim(path: Path, label: str, may_update: str | None) -> None:
        ident = _identity(path)
        if ident in ins:
            in_label, in_path = ins[ident]
            if in_label != may_update:
                same = "" if str(path) == in_path else f" ('{in_path}')"
                raise InputError(str(path), f"{label} would overwrite {in_label}{same}: choose another file")
        if ident in planned:
            raise InputError(str(path), f"{label} and {planned[ident]} are the same file: choose two")
        planned[ident] = label

    for o in outputs:
        if o.path is None:
            continue
        path = Path(o.path)
        if isinstance(o, OutputFolder):
            _check_folder(path, o.label)
            for name in o.names:
                claim(path / name, f"{o.label}'s {name}", None)
        else:
            _check_file(path, o.label)
            claim(path, o.label, o.may_update)
