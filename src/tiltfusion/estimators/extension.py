"""The optional C extension ``tiltfusion.estimators._update`` (setup.py builds it where a compiler is):
``TiltKalman.update`` / ``AdaptiveTiltKalman.update`` with their step in C (``kalman_step`` translated,
export/update_ext.py) and ``Tilt3D.update`` calling numba's machine code for the 3-D step from C. Where it
is not built, or ``$TILTFUSION_NO_EXTENSION`` is set (to anything but "" or "0") when a filter is made or
reset, the filters bind their Python closures: the same results to the bit, slower (docs/model.md)."""

from __future__ import annotations

import os

__all__ = ["ext", "enabled", "NO_EXTENSION_ENV"]

try:
    from . import _update as ext
except ImportError:  # installed without a compiler
    ext = None

NO_EXTENSION_ENV = "TILTFUSION_NO_EXTENSION"


def enabled() -> bool:
    """Whether the filters bind the extension's update (it is built and not switched off)."""
    return ext is not None and os.environ.get(NO_EXTENSION_ENV, "") in ("", "0")
