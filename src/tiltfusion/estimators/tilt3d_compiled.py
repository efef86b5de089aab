"""The 3-D tilt filter's step (:mod:`.tilt3d_step`) as numba compiles it: each entry point
flattened by :mod:`.flatten` and compiled on first use (cached on disk). Shared by the
filter (:mod:`.tilt3d`) and the smoother (:mod:`.tilt3d_smoother`).

Flattening takes seconds, so its output is kept on disk too (beside the compiled kernels,
keyed by the text of the files it is made from: :func:`kernel_files`). The batch loop and
the pitch/roll rows are also :class:`~.native.NativeKernel` s (:func:`batch_kernel`,
:func:`pitch_roll_kernel`): a `filter --tilt3d` run loads them without importing numba."""

from __future__ import annotations

import functools
import hashlib
import sys
import types

import numpy as np

from . import tilt3d_state as _s
from .native import NativeKernel, cache_dirs, text_key
from .rewrite import exec_named

_COMPILED: dict[tuple, object] = {}
_FLAT_HEAD = "# tiltfusion flattened kernel, sha256 "


@functools.cache
def kernel_files() -> tuple[str, ...]:
    """The files the flattened kernels are made from: the step, its state layout, this module,
    the flattener and every tiltfusion module those use (found from their names, so a new
    helper module of the flattener joins the key by itself)."""
    from . import flatten, tilt3d_step

    seen: set[str] = set()
    todo = [tilt3d_step, _s, flatten, sys.modules[__name__]]
    while todo:
        m = todo.pop()
        f = getattr(m, "__file__", None)
        if not f or f in seen:
            continue
        seen.add(f)
        for v in vars(m).values():
            mod = v if isinstance(v, types.ModuleType) else sys.modules.get(getattr(v, "__module__", None) or "")
            if mod is not None and mod.__name__.split(".")[0] == "tiltfusion":
                todo.append(mod)
    return tuple(sorted(seen))


def _flat_source(entry: str, fixed: dict) -> str:
    """:func:`.flatten.kernel_source` of ``entry``, read from disk when kept there (checked),
    else flattened and kept (whole or not at all; a read-only folder: the next one)."""
    from . import tilt3d_step

    name = f"tilt3d_{entry}-{text_key(kernel_files(), entry, sorted(fixed.items()))}.flat"
    paths = [d / name for d in cache_dirs(tilt3d_step.__file__)]
    for p in paths:
        try:
            head, _, src = p.read_text().partition("\n")
        except (OSError, UnicodeError):
            continue
        if head == _FLAT_HEAD + hashlib.sha256(src.encode()).hexdigest():
            return src
    from tiltfusion.files import atomic_write

    from .flatten import kernel_source

    src = kernel_source(tilt3d_step, entry, "buf", _s.BUF_NAMES, set(_s.STATE_NAMES) | set(_s.CONSTS), fixed,
                        name=entry)
    for p in paths:
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            with atomic_write(p) as f:
                f.write(_FLAT_HEAD + hashlib.sha256(src.encode()).hexdigest() + "\n" + src)
            break
        except Exception:  # a read-only install, a full disk: the next folder, else flatten next time
            continue
    return src


def compiled(entry: str, **fixed):
    """A function of :mod:`.tilt3d_step` as numba compiles it: flattened (:mod:`.flatten`: the
    calls inlined, the loops over the state unrolled, the buffer's slots in locals, the flags
    ``fixed``), compiled on first use and cached on disk (the name carries a hash of the code,
    so a changed step is compiled afresh)."""
    key = (entry, tuple(sorted(fixed.items())))
    if key not in _COMPILED:
        import numba

        fn = _flattened(entry, fixed)
        # IEEE division semantics: no zero-division checks (no step divides by zero)
        _COMPILED[key] = numba.njit(cache=True, error_model="numpy")(fn)
        _COMPILED[key].source = fn.source
    return _COMPILED[key]


def _flattened(entry: str, fixed: dict, pointers: bool = False):
    """The flattened Python function of ``entry`` (over pointers: :func:`pointer_source`) among
    :mod:`.tilt3d_step`'s globals, as numba's disk cache can keep it (:func:`.rewrite.exec_named`)."""
    from . import tilt3d_step

    src, env = _flat_source(entry, fixed), dict(vars(tilt3d_step))
    if pointers:
        from numba import uint8

        src, env["uint8"] = pointer_source(src, entry), uint8
    return exec_named(src, entry, tilt3d_step.__file__, env)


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
    _jit_update_one = numba.njit(error_model="numpy", inline="always")(_flattened("update_one", {}))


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
        _native_update = NativeKernel("tilt3d_update", _update_pointers, "p f8 f8 f8 f8 f8 f8 f8 p",
                                      kernel_files(), prepare=_prepare_native_update)
    return _native_update


#: the record buffers' columns per row (Tilt3D's _records): prior q, v, P, F, posterior v, P
RECORD_WIDTHS = (4, 2, len(_s.PAIRS), _s.N_F, 2, len(_s.PAIRS))
#: the columns of run_batch's 2-D arguments (the rest are 1-D)
_WIDTHS = {"gyro": 3, "acc": 3, "out_q": 4, "out_up": 3, "out_b": 3, "out_tc": 3, "out_bv": 3, "up": 3, "out": 2}
_BYTES = {"out_rest"}  # bool outputs: a byte pointer, stored as uint8 (numba stores no bool through a pointer)


def pointer_source(src: str, name: str) -> str:
    """A flattened kernel ``def entry(...)`` over pointers instead of arrays: ``n`` (the rows) first,
    ``a[i, j]`` read as ``a[W * i + j]`` (W: the columns, :data:`_WIDTHS`), ``a.shape[0]`` as n,
    a store to a bool output (:data:`_BYTES`) as ``uint8(value)``, ``min(a, b)``/``max(a, b)`` as
    Python's (and numba's) ``b if b < a else a`` / ``b if b > a else a`` (numba's builtin keeps a
    path that may raise, which would tie the kernel to numba's runtime).
    No array is made, so nothing in it can raise or allocate (a NativeKernel's rule)."""
    import ast

    tree = ast.parse(src)
    fn = tree.body[0]

    class Pointers(ast.NodeTransformer):
        def visit_Subscript(self, node):
            v = node.value
            if isinstance(v, ast.Attribute) and v.attr == "shape":
                return ast.Name("n", ast.Load())  # the only shape read: the rows
            self.generic_visit(node)
            if isinstance(node.slice, ast.Tuple) and isinstance(v, ast.Name):
                i, j = node.slice.elts
                node.slice = ast.BinOp(ast.BinOp(ast.Constant(_WIDTHS[v.id]), ast.Mult(), i), ast.Add(), j)
            return node

        def visit_Call(self, node):
            self.generic_visit(node)
            f = node.func
            if isinstance(f, ast.Name) and f.id in ("min", "max") and len(node.args) == 2 and not node.keywords:
                a, b = node.args
                op = ast.Lt() if f.id == "min" else ast.Gt()
                return ast.IfExp(ast.Compare(b, [op], [a]), b, a)
            return node

        def visit_Assign(self, node):
            self.generic_visit(node)
            t = node.targets[0]
            if isinstance(t, ast.Subscript) and isinstance(t.value, ast.Name) and t.value.id in _BYTES:
                node.value = ast.Call(ast.Name("uint8", ast.Load()), [node.value], [])
            return node

        def visit_Attribute(self, node):
            if isinstance(node.value, ast.Name) and node.value.id in {a.arg for a in fn.args.args}:
                raise AssertionError(f"{name}: {ast.unparse(node)} has no pointer form")
            return self.generic_visit(node)

    Pointers().visit(fn)
    if not isinstance(fn.body[-1], ast.Return):
        fn.body.append(ast.Return(ast.Constant(0)))  # a NativeKernel returns an int64
    fn.name = name
    fn.args.args.insert(0, ast.arg("n"))
    return ast.unparse(ast.fix_missing_locations(tree)) + "\n"


def _pointer_kernel(entry: str, label: str, args: str, **fixed) -> NativeKernel:
    """The flattened ``entry`` over pointers as a NativeKernel (kept on disk, loaded without numba)."""

    def build():  # its source only when it is compiled: a loaded kernel needs none
        return _flattened(entry, fixed, pointers=True)

    return NativeKernel(label, None, args, kernel_files(), prepare=build)


@functools.cache
def batch_kernel(loglik: bool, record: bool) -> NativeKernel:
    """:func:`.tilt3d_step.run_batch` (its flags fixed) over pointers: ``n``, then run_batch's
    arguments (Tilt3D._run's order; at_rest bool; the records flat, unused without
    ``record``). The same step as the dispatcher's, kept on disk as a NativeKernel."""
    return _pointer_kernel("run_batch", f"tilt3d_run_{int(loglik)}{int(record)}",
                           "i8 p p p p f8 p p p p p p p pb p p p p p p p", loglik=bool(loglik), record=bool(record))


@functools.cache
def pitch_roll_kernel() -> NativeKernel:
    """:func:`.tilt3d_step.pitch_roll_rows` over pointers: n, up (n, 3), out (n, 2)."""
    return _pointer_kernel("pitch_roll_rows", "tilt3d_pitch_roll", "i8 p p")


def pointers(*specs: tuple) -> list[int]:
    """The data pointers of (array, shape[, dtype]) for a NativeKernel, each checked C-contiguous
    of that shape and dtype (default float64): the kernel trusts them."""
    out = []
    for a, shape, *dt in specs:
        dtype = dt[0] if dt else np.float64
        if not (a.dtype == dtype and a.shape == shape and a.flags.c_contiguous):
            raise AssertionError(f"a native kernel takes C-contiguous {np.dtype(dtype)} arrays {shape}, got "
                                 f"{a.dtype} {a.shape}")
        out.append(a.ctypes.data)
    return out
