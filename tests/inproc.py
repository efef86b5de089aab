"""The command line in-process (much faster than a subprocess), for the reliability table
and the fuzz suite: exit code, stdout, stderr, and snapshots of a folder's files."""

from __future__ import annotations

import contextlib
import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

from tiltfusion.cli import main
from tiltfusion.io.progress import COMPILE_NOTE


@dataclass
class Result:
    code: int
    out: str
    err: str

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.err.splitlines() if ln.strip()]

    @property
    def error_lines(self) -> list[str]:
        """stderr less `stream`'s progress notices (it says what it reads before the rows come)
        and the note a kernel's first compilation prints (once per machine: which test meets it
        depends on the order the tests run in)."""
        return [ln for ln in self.lines if (not ln.startswith("tiltfusion stream: ") or ": error: " in ln)
                and ln != COMPILE_NOTE]


def cli(*args, cwd: str | os.PathLike | None = None) -> Result:
    """Run ``tiltfusion ARGS`` in this process. An exception that main() does not turn
    into an exit code (a traceback, for a user) propagates and fails the test."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.ExitStack() as stack:
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        stack.enter_context(warnings.catch_warnings())
        warnings.simplefilter("default")
        code = main([str(a) for a in args])
    return Result(code, out.getvalue(), err.getvalue())


def snapshot(folder: str | os.PathLike) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too; symlinks as their target text)."""
    root = Path(folder)
    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                snap[rel] = b"->" + os.readlink(p).encode()
            elif p.is_file():
                snap[rel] = p.read_bytes()
            else:
                snap[rel] = b"<dir>"
    return snap


def assert_refused(res: Result, before: dict, after: dict, *words: str) -> str:
    """Exit 2 with one line naming ``words``, no traceback, every file as it was and none new."""
    assert res.code == 2, (res.code, res.err)
    assert "Traceback" not in res.err
    lines = res.error_lines
    assert len(lines) == 1, res.err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert after == before, f"files changed: {sorted(set(after) ^ set(before)) or 'contents'}"
    return lines[0]


def assert_clean_exit(res: Result, before: dict, after: dict, allowed: set[str] = frozenset()) -> None:
    """Exit 0 or 2, no traceback; exit 2 as :func:`assert_refused`; exit 0 changes only
    the ``allowed`` files and leaves no hidden temp file."""
    assert res.code in (0, 2), (res.code, res.err)
    assert "Traceback" not in res.err
    if res.code == 2:
        assert_refused(res, before, after)
        return
    changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
    allowed = set(allowed) | {f"{a}.json" for a in allowed}  # an estimate file's units sidecar goes with it
    assert changed <= set(allowed), f"changed beyond {sorted(allowed)}: {sorted(changed - set(allowed))}"
    assert not [k for k in after if Path(k).name.startswith(".") and k.endswith(".tmp")]
