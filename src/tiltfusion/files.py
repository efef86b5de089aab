"""Whole-or-nothing file writes: :func:`atomic_write` (a temp file beside the target, renamed
over it on success, removed on any error), the clean-up of temp files a killed writer left,
:func:`jsonable` (the values every JSON output holds), and the one TOML reader and writer
(:func:`read_toml`, :func:`write_toml`: profiles, robot files, model-aided files).
The bottom layer (it imports only :mod:`tiltfusion.errors`), so a sensor profile, a log and a C
export are all written the same way."""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ["atomic_write", "remove_stale_temps", "jsonable", "read_toml", "toml_text", "write_toml", "toml_table"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_prefix(path: Path, pid: int | None = None) -> str:
    return f".{path.name}.{os.getpid() if pid is None else pid}."


def remove_stale_temps(path: str | os.PathLike) -> list[str]:
    """Remove the hidden temporary files of ``path`` left by writers that no longer run
    (a ``kill -9``, a power cut): ``.NAME.PID.XXXXXXXX.tmp`` whose PID is gone. A live
    writer's temp file is left alone. Returns the files removed."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    head = f".{path.name}."
    removed = []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for name in names:
        if not (name.startswith(head) and name.endswith(".tmp")):
            continue
        parts = name[len(head):-4].split(".")
        if len(parts) != 2 or not parts[0].isdigit():
            continue  # another file's temp (NAME.x), or not ours
        pid = int(parts[0])
        if pid == os.getpid() or _alive(pid):
            continue
        with contextlib.suppress(OSError):
            os.unlink(directory / name)
            removed.append(str(directory / name))
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True  # someone else's process: leave its file
    return True


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w"):
    """Open a temporary file beside ``path``; on success rename it over ``path``, on any
    error (also SIGTERM, which the command line turns into an exception) remove it, so a
    reader never sees half a file. A symlink is followed: the file it points to is
    replaced, the link stays. The temp file carries the writer's PID, so the next
    write of the same ``path`` removes one a killed writer left. An I/O error (a full
    disk) is raised naming ``path``."""
    shown = str(path)
    path = Path(os.path.realpath(path)) if os.path.islink(path) else Path(path)  # a link: update its file
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise InputError(shown, f"cannot write: directory '{directory}' does not exist")
    remove_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=directory)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a user expects an ordinary file
        try:
            with os.fdopen(fd, mode, **({"newline": ""} if "b" not in mode else {})) as f:
                yield f
            os.replace(tmp, path)
        except OSError as e:
            if e.filename:
                raise
            raise OSError(e.errno, f"cannot write: {e.strerror or e}", shown) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def jsonable(x):
    """Plain Python values for json (every JSON tiltfusion writes): numpy scalars to float/int,
    nan to None, +-inf to the strings "inf"/"-inf" (JSON holds neither)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    return x


def read_toml(path: str | os.PathLike, kind: str = "profile") -> dict:
    """Parse a TOML file (a ``kind`` of file: profile, robot file, model-aided file), every
    defect of it as one :class:`InputError` naming the file: missing, a folder, not UTF-8,
    not TOML."""
    import tomllib

    path = Path(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise InputError(str(path), f"no such {kind} file") from None
    except IsADirectoryError:
        raise InputError(str(path), f"is a folder, not a {kind} file") from None
    except UnicodeDecodeError as e:
        raise InputError(str(path), f"not a UTF-8 text file (byte 0x{e.object[e.start]:02x} at offset "
                                    f"{e.start}): a {kind} file is TOML text") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(str(path), f"not valid TOML: {e}") from None


def toml_text(data: dict, header: str = "") -> str:
    """``data`` as TOML text after the comment lines ``header`` (what :func:`write_toml` writes)."""
    import tomli_w

    return header + tomli_w.dumps(data)


def write_toml(path: str | os.PathLike, data: dict, header: str = "") -> None:
    """Write ``data`` as TOML after the comment lines ``header``, whole or not at all."""
    with atomic_write(path, "w") as f:
        f.write(toml_text(data, header))


_KINDS = {bool: "true or false", str: "a string", int: "a whole number", float: "a number"}


def toml_table(data: dict, name: str, cls, file: str | None) -> dict[str, Any]:
    """The ``[name]`` table of parsed TOML ``data`` ({} if absent) checked against the fields
    of the dataclass ``cls``: every key one of them, every value of its default's type (a
    field without a default takes a number); floats as float. Each defect is one
    :class:`InputError` naming the file, the table and the key."""
    import dataclasses

    table = data.get(name, {})
    if not isinstance(table, dict):
        raise InputError(file, f"[{name}] must be a table, got {name} = {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for key, value in table.items():
        if key not in fields:
            raise InputError(file, f"unknown key '{key}' in [{name}] (known: {', '.join(fields)})")
        default = fields[key].default
        kind = type(default) if type(default) in _KINDS else float
        if kind is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        elif kind is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = isinstance(value, kind)
        if not ok:
            raise InputError(file, f"[{name}] {key} = {value!r} is not {_KINDS[kind]}")
        out[key] = float(value) if kind is float and not isinstance(default, int) else value
    return out
