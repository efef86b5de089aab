"""Progress bars on stderr (tqdm) for the commands that can take a while, shown only when
stderr is a terminal or when asked (``--progress``), so pipes and logs stay clean; and
the one-line note before numba's first compilation of the filters."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Callable, Iterator

__all__ = ["Bar", "bar", "wanted", "compile_note", "COMPILE_NOTE"]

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


class Bar:
    """What :func:`bar` yields: ``bar(done)`` sets the amount done, ``bar.total(n)`` the total,
    ``bar.stage(what)`` counts one step and names it, ``bar.write(line)`` prints a line above
    the bar (to ``echo`` when there is no bar). Without a bar every call but ``write`` does
    nothing."""

    def __init__(self, tqdm=None, echo: Callable[[str], None] | None = None):
        self._t = tqdm
        self._echo = echo
        self._staged = False

    def __call__(self, done: float) -> None:
        if self._t is not None:
            self._t.update(done - self._t.n)
            if self._t.total is not None and done >= self._t.total:
                self._t.refresh()  # the last step is drawn, however soon after the one before

    def total(self, total: float) -> None:
        """Set the total (when the caller learns it only once the work starts)."""
        if self._t is not None and self._t.total != total:
            self._t.total = total
            self._t.refresh()

    def stage(self, what: str) -> None:
        if self._t is not None:
            if self._staged:  # the step before is done
                self._t.update(1)
            self._staged = True
            self._t.set_postfix_str(what)

    def write(self, line: str) -> None:
        if self._t is not None and self._echo is not None:  # through echo (it may reword), the bar kept whole
            with self._t.external_write_mode(file=sys.stderr):
                self._echo(line)
        elif self._t is not None:
            self._t.write(line, file=sys.stderr)
        elif self._echo is not None:
            self._echo(line)


@contextlib.contextmanager
def bar(total: float | None, desc: str, unit: str = "it", force: bool | None = None,
        scale: bool = False, echo: Callable[[str], None] | None = None) -> Iterator[Bar]:
    """A bar for ``total`` units (module doc); yields a :class:`Bar`."""
    if not wanted(force):
        yield Bar(echo=echo)
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit=unit, unit_scale=scale, file=sys.stderr, leave=False,
              dynamic_ncols=True, mininterval=0.2) as t:
        yield Bar(t, echo)


#: numba's cache files of the kernels a command compiles, by the module that holds them
#: (``filter``'s single-axis and 3-D loops are NativeKernels instead: estimators/native.py)
#: what a command says before it compiles a kernel (once per machine and source)
COMPILE_NOTE = "compiling the filters, first run only"
KERNELS = {"axis": ("estimators", "kalman"), "tune": ("tuning", "selftune"),
           "tilt3d": ("estimators", "tilt3d"), "balance": ("estimators", "tilt3d")}


def compile_note(echo: Callable[[str], None], kernels: str = "filter") -> None:
    """Say so before the filters of ``kernels`` (a key of :data:`KERNELS`; ``filter`` and
    ``filter3d``, the batch loops of `filter` and `filter --tilt3d`: just before one is) are compiled for
    the first time (they are kept on disk: later runs load them in a fraction of a second)."""
    if kernels in ("filter", "filter3d"):  # NativeKernels: said when one is compiled (estimators/native.py)
        from tiltfusion.estimators import native

        native.compile_hook = lambda: echo(COMPILE_NOTE)
        return
    room, module = KERNELS[kernels]
    here = Path(__file__).resolve().parent.parent / room / "__pycache__"  # tiltfusion/<room>, beside io/
    cache = Path(os.environ["NUMBA_CACHE_DIR"]) if os.environ.get("NUMBA_CACHE_DIR") else None
    for d in [here] + ([cache] if cache else []):
        with contextlib.suppress(OSError):
            if any(d.rglob(f"{module}*.nbi")):
                return
    echo(COMPILE_NOTE)
