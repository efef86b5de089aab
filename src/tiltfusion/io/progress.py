"""Progress bars on stderr (tqdm) for the commands that can take a while, shown only when
stderr is a terminal or when asked (``--progress``), so pipes and logs stay clean; and
the one-line note before numba's first compilation of the filters."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Callable, Iterator

__all__ = ["bar", "wanted", "compile_note"]

#: set by --progress: draw bars even when stderr is not a terminal
FORCE = False


def wanted(force: bool | None = None) -> bool:
    """Whether to draw a bar: asked for, or stderr is a terminal."""
    if force or FORCE:
        return True
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def bar(total: float | None, desc: str, unit: str = "it", force: bool | None = None,
        scale: bool = False) -> Iterator[Callable[[float], None]]:
    """A bar for ``total`` units; yields ``set(done)``, to call with the amount done so far
    (a no-op when no bar is wanted)."""
    if not wanted(force):
        yield lambda done: None
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit=unit, unit_scale=scale, file=sys.stderr, leave=False,
              dynamic_ncols=True, mininterval=0.2) as t:
        def set_done(done: float) -> None:
            t.update(done - t.n)

        yield set_done


def compile_note(echo: Callable[[str], None]) -> None:
    """Say so before the batch filters are compiled for the first time (numba caches them
    on disk: later runs load them in a fraction of a second)."""
    here = Path(__file__).resolve().parent.parent / "estimators"  # tiltfusion/estimators, beside io/
    cache = Path(os.environ["NUMBA_CACHE_DIR"]) if os.environ.get("NUMBA_CACHE_DIR") else None
    dirs = [here / "__pycache__"] + ([cache] if cache else [])
    for d in dirs:
        with contextlib.suppress(OSError):
            if any(d.rglob("kalman*run_kernel*.nbi")):
                return
    echo("compiling the filters, first run only")
