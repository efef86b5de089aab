"""The 3-D tilt filter's step (:mod:`.tilt3d_step`) as numba compiles it: each entry point
flattened by :mod:`.flatten` and compiled on first use (cached on disk). Shared by the
filter (:mod:`.tilt3d`) and the smoother (:mod:`.tilt3d_smoother`)."""

from __future__ import annotations

import numpy as np

from . import tilt3d_state as _s

_COMPILED: dict[tuple, object] = {}


def compiled(entry: str, **fixed):
    """A function of :mod:`.tilt3d_step` as numba compiles it: flattened (:mod:`.flatten`: the
    calls inlined, the loops over the state unrolled, the buffer's slots in locals, the flags
    ``fixed``), compiled on first use and cached on disk (the name carries a hash of the code,
    so a changed step is compiled afresh)."""
    key = (entry, tuple(sorted(fixed.items())))
    if key not in _COMPILED:
        import hashlib

        import numba

        from . import tilt3d_step
        from .flatten import kernel_source

        src = kernel_source(tilt3d_step, entry, "buf", _s.BUF_NAMES, set(_s.STATE_NAMES) | set(_s.CONSTS),
                            fixed, name="f")
        name = f"{entry}_{hashlib.sha1(src.encode()).hexdigest()[:10]}"
        src = src.replace("def f(", f"def {name}(", 1)
        ns = dict(vars(tilt3d_step))
        # compiled under the step's file name, so that numba's disk cache can locate it (and
        # drops it when that file changes)
        exec(compile(src, tilt3d_step.__file__, "exec"), ns)
        fn = ns[name]
        fn.__module__ = tilt3d_step.__name__
        # IEEE division semantics: no zero-division checks (no step divides by zero)
        _COMPILED[key] = numba.njit(cache=True, error_model="numpy")(fn)
        _COMPILED[key].source = src
    return _COMPILED[key]


_update_entry = None


def compiled_update():
    """The compiled one-sample step, called past numba's dispatcher (its argument types are
    fixed: one float64 array and seven floats), which saves about a third of a call."""
    global _update_entry
    if _update_entry is None:
        update_one = compiled("update_one")
        update_one(np.zeros(_s.N_BUF), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # compiles (or loads the cache)
        entry = getattr(update_one.overloads.get(update_one.signatures[0]), "entry_point", None)
        _update_entry = entry if callable(entry) else update_one
    return _update_entry
