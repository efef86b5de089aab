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
        import numba

        fn, src = _flattened(entry, fixed)
        # IEEE division semantics: no zero-division checks (no step divides by zero)
        _COMPILED[key] = numba.njit(cache=True, error_model="numpy")(fn)
        _COMPILED[key].source = src
    return _COMPILED[key]


def _flattened(entry: str, fixed: dict):
    """The flattened Python function of ``entry`` and its source."""
    import hashlib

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
    return fn, src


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


# Tilt3D.update through the C extension (estimators/extension.py): the same compiled step as a C-callable
# function over pointers, which the extension calls with the seven floats (no numba unboxing per call)

_jit_update_one = None
N_UPDATE_OUT = 15  # TiltSample's fields


def _prepare_native_update() -> None:
    global _jit_update_one
    import numba

    # inlined into the kernel (numba's IR), which indexes the pointers as the step indexes its buffer
    _jit_update_one = numba.njit(error_model="numpy", inline="always")(_flattened("update_one", {})[0])


def _update_pointers(buf, gx, gy, gz, ax, ay, az, dt, out):
    r = _jit_update_one(buf, gx, gy, gz, ax, ay, az, dt)
    out[0], out[1], out[2], out[3], out[4], out[5], out[6] = r[0], r[1], r[2], r[3], r[4], r[5], r[6]
    out[7], out[8], out[9], out[10], out[11], out[12], out[13] = r[7], r[8], r[9], r[10], r[11], r[12], r[13]
    out[14] = 1.0 if r[14] else 0.0
    return 0


_native_update = None


def native_update():
    """update_one as a :class:`~.native.NativeKernel` ``(buf, gx, gy, gz, ax, ay, az, dt, out) -> 0``:
    numba's machine code, loaded from disk after the first build (no numba import then)."""
    global _native_update
    if _native_update is None:
        from pathlib import Path

        from .native import NativeKernel

        here = Path(__file__).resolve().parent
        _native_update = NativeKernel("tilt3d_update", _update_pointers, "p f8 f8 f8 f8 f8 f8 f8 p",
                                      [__file__] + [str(here / f) for f in ("tilt3d_step.py", "tilt3d_state.py",
                                                                           "flatten.py")],
                                      prepare=_prepare_native_update)
    return _native_update
