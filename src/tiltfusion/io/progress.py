"""Progress bars on stderr (tqdm) for the commands that can take a while, shown only when
stderr is a terminal or when asked (``--progress``), so pipes and logs stay clean; and
the one-line note before numba's first compilation of the filters."""

from __future__ import annotations

import contextlib
import sys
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
    """Say so before the batch filter is compiled for the first time (it is kept on disk:
    later runs load it in a fraction of a second, see estimators/native.py)."""
    from tiltfusion.estimators.kalman import BATCH_KERNEL

    if not BATCH_KERNEL.cached():
        echo("compiling the filters, first run only")
