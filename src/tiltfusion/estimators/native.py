"""Compiled kernels that start without numba.

A numba kernel loaded from numba's own cache still costs ``import numba`` and the start of
its CPU target (scipy's BLAS included): together more than a `tiltfusion filter` run on a
million rows takes without them (benchmarks/bench_io.py). A :class:`NativeKernel` is a loop
over raw pointers that numba compiles once into a C-callable function (``numba.cfunc``); its
machine code is kept on disk, and later processes load it with llvmlite (a fraction of
numba's start) and call it through ctypes, never importing numba. The code that runs is numba's either way, so the results are the same to the bit.

The file is keyed by the text of the source files the kernel is built from, its argument
types, the platform and the host CPU (name and features: the code uses what this CPU has),
so an edit, another machine or another CPU compiles afresh. A file that fails its checksum
or does not load is compiled again. Where it lives: ``$NUMBA_CACHE_DIR/tiltfusion`` when that is
set (as numba, only there), else the ``__pycache__`` beside the kernel's module, else
``~/.cache/tiltfusion``.

A kernel may not raise, allocate or call back into Python (a ``cfunc`` with
``error_model="numpy"``): the compiled object must reference no symbol of numba's runtime,
which :meth:`NativeKernel.compile` checks.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import platform
import sys
import threading
from pathlib import Path
from typing import Callable, Iterable

__all__ = ["NativeKernel", "cache_dirs", "text_key"]

#: argument type codes: numba's type name, ctypes' type
_TYPES = {"i8": ("int64", ctypes.c_int64), "f8": ("float64", ctypes.c_double), "b1": ("boolean", ctypes.c_bool),
          "p": ("float64", ctypes.c_void_p), "pb": ("uint8", ctypes.c_void_p)}  # p, pb: pointers (arrays' data; a bool is a byte)
_FORMAT = b"tiltfusion-native 1\n"

#: called once, just before the first kernel this process compiles (the command line's "first
#: run only" note: said only when a compilation happens, not on a run that fails before one)
compile_hook: Callable[[], None] | None = None


def cache_dirs(module_file: str) -> list[Path]:
    """Where compiled kernels are looked for and written, in order (module doc)."""
    if os.environ.get("NUMBA_CACHE_DIR"):  # as numba: that folder only
        return [Path(os.environ["NUMBA_CACHE_DIR"]) / "tiltfusion"]
    dirs = [Path(module_file).resolve().parent / "__pycache__"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    dirs.append(Path(base) / "tiltfusion")
    return dirs


def text_key(files: Iterable[str], *extra) -> str:
    """A key of the text of ``files`` and ``extra`` (its repr): an edit of any changes it."""
    h = hashlib.sha256()
    for f in files:
        h.update(Path(f).read_bytes())
    h.update(repr(extra).encode())
    return h.hexdigest()[:24]


class NativeKernel:
    """A kernel ``py_func`` over pointers, loaded from disk or compiled on first call.

    ``args``: its argument types, codes of ``i8`` (int64), ``f8`` (float64), ``b1`` (bool),
    ``p`` (pointer to float64) and ``pb`` (pointer to bool, stored as bytes: a kernel writes
    ``uint8(flag)``); it returns an int64. ``prepare()``
    runs before numba compiles it (it binds the jitted functions the kernel calls, as module
    globals); where it returns a function, that is the kernel (``py_func`` None: made only
    when it is compiled). ``sources``: the files whose text the compiled code depends on (the key)."""

    def __init__(self, name: str, py_func: Callable | None, args: str, sources: Iterable[str],
                 prepare: Callable[[], None] | None = None):
        self.name = name
        self.py_func = py_func
        self.args = tuple(args.split())
        for a in self.args:
            if a not in _TYPES:
                raise ValueError(f"unknown argument type {a!r} (known: {', '.join(_TYPES)})")
        self.sources = tuple(sources)
        self.prepare = prepare
        self._fn = None
        self._keep = None  # what must outlive the function pointer (llvmlite's engine, numba's cfunc)
        self._lock = threading.Lock()
        self.origin = None  # "loaded" (from disk) or "compiled" (by numba, in this process)

    def __call__(self, *args) -> int:
        fn = self._fn or self._load_or_compile()
        return fn(*args)

    def address(self) -> int:
        """The machine code's address (loaded or compiled first), for a C caller (estimators/_update.c)."""
        fn = self._fn or self._load_or_compile()
        return ctypes.cast(fn, ctypes.c_void_p).value

    # ------------------------------------------------------------------ key and files
    def key(self) -> str:
        return text_key(self.sources + (__file__,), self.name, self.args, sys.platform, platform.machine(), _host_id())

    def files(self) -> list[Path]:
        """The candidate files of this kernel on this machine (the first that exists is used)."""
        return [d / f"{self.name}-{self.key()}.native" for d in cache_dirs(self.sources[0])]

    def cached(self) -> bool:
        """Whether a compiled copy is on disk (so the first call will not compile)."""
        try:
            return any(f.is_file() for f in self.files())
        except OSError:
            return False

    # ------------------------------------------------------------------ load, compile
    def _load_or_compile(self):
        with self._lock:
            if self._fn is None:
                paths = self.files()
                for p in paths:
                    if self._load(p):
                        self.origin = "loaded"
                        break
                else:
                    global compile_hook
                    hook, compile_hook = compile_hook, None
                    if hook is not None:
                        hook()
                    obj, symbol, so = self.compile()
                    self.origin = "compiled"
                    for p in paths:
                        if _save(p, obj, symbol, so):
                            break
        return self._fn

    def _prototype(self):
        return ctypes.CFUNCTYPE(ctypes.c_int64, *(_TYPES[a][1] for a in self.args))

    def _load(self, path: Path) -> bool:
        try:
            data = path.read_bytes()
        except OSError:
            return False
        if not data.startswith(_FORMAT):
            return False
        head, _, obj = data[len(_FORMAT):].partition(b"\n")
        try:
            meta = json.loads(head)
        except ValueError:
            return False
        if hashlib.sha256(obj).hexdigest() != meta.get("sha256"):
            return False  # damaged: compiled afresh (and rewritten)
        if meta.get("so") and self._load_shared(path.with_suffix(".so"), meta):
            return True
        try:
            import llvmlite.binding as llvm

            llvm.initialize_native_target()
            llvm.initialize_native_asmprinter()
            cpu, features = _llvm_host()
            tm = llvm.Target.from_default_triple().create_target_machine(cpu=cpu, features=features, jit=True)
            engine = llvm.create_mcjit_compiler(llvm.parse_assembly(""), tm)
            engine.add_object_file(llvm.ObjectFileRef.from_data(obj))
            engine.finalize_object()
            addr = engine.get_function_address(meta["symbol"])
        except Exception:  # an object this llvmlite cannot take: compiled afresh
            return False
        if not addr:
            return False
        self._keep = engine
        self._fn = self._prototype()(addr)
        return True

    def _load_shared(self, path: Path, meta: dict) -> bool:
        """The kernel as a shared library beside the object (ctypes alone: no llvmlite to import)."""
        try:
            if hashlib.sha256(path.read_bytes()).hexdigest() != meta["so"]:
                return False
            lib = ctypes.CDLL(str(path))
            fn = self._prototype()(ctypes.cast(lib[meta["symbol"]], ctypes.c_void_p).value)
        except (OSError, AttributeError, KeyError):
            return False
        self._keep, self._fn = lib, fn
        return True

    def compile(self) -> tuple[bytes, str, bytes | None]:
        """Compile with numba (this process then calls numba's function); returns the object
        code, its symbol and the same as a shared library (None without a C compiler to link
        it), for the disk."""
        import numba
        from numba import types

        made = self.prepare() if self.prepare is not None else None
        py_func = made or self.py_func
        sig = types.int64(*(types.CPointer(getattr(types, _TYPES[a][0])) if a.startswith("p") else
                            getattr(types, _TYPES[a][0]) for a in self.args))
        cf = numba.cfunc(sig, error_model="numpy")(py_func)
        lib = cf._library
        module = lib._final_module
        undefined = sorted(f.name for f in module.functions if f.is_declaration and not f.name.startswith("llvm."))
        if any(n.startswith(("NRT_", "numba_", "Py")) for n in undefined):
            raise RuntimeError(f"kernel {self.name} calls numba's runtime ({', '.join(undefined)}): it must not "
                               f"raise, allocate or call Python")
        obj = lib._codegen._tm.emit_object(module)
        self._keep = cf
        self._fn = self._prototype()(cf.address)
        return obj, cf.native_name, _shared_library(module)


def _save(path: Path, obj: bytes, symbol: str, so: bytes | None = None) -> bool:
    """Write a compiled kernel (whole or not at all), its shared library first (``so``, beside
    it as ``.so``: the object names its checksum); False where the folder is not writable."""
    from tiltfusion.files import atomic_write

    meta = {"symbol": symbol, "sha256": hashlib.sha256(obj).hexdigest()}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if so is not None:
            with atomic_write(path.with_suffix(".so"), "wb") as f:
                f.write(so)
            meta["so"] = hashlib.sha256(so).hexdigest()
        with atomic_write(path, "wb") as f:
            f.write(_FORMAT + json.dumps(meta).encode() + b"\n" + obj)
        return True
    except Exception:  # a read-only install, a full disk: try the next folder, else compile next time
        return False


@functools.cache
def _host_id() -> str:
    """This CPU as the key sees it: the model and feature flags the kernel may use. Read from
    /proc/cpuinfo where there is one (importing llvmlite to ask costs more than the rest of a run), else llvmlite's."""
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read(1 << 16).split("\n\n")[0]
        keep = [ln for ln in info.splitlines() if ln.split(":")[0].strip() in ("vendor_id", "model name", "flags",
                                                                             "Features", "CPU part")]
        if keep:
            return "\n".join(keep)
    except OSError:
        pass
    return repr(_llvm_host())


def _llvm_host() -> tuple[str, str]:
    import llvmlite.binding as llvm

    return llvm.get_host_cpu_name(), llvm.get_host_cpu_features().flatten()


def _shared_library(module) -> bytes | None:
    """The compiled module as a shared library: position-independent code linked by the C
    compiler (``cc``); None where there is none or it fails (the object is then loaded by llvmlite)."""
    import shutil
    import subprocess
    import tempfile

    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return None
    try:
        import llvmlite.binding as llvm

        cpu, features = _llvm_host()
        tm = llvm.Target.from_default_triple().create_target_machine(cpu=cpu, features=features, reloc="pic",
                                                                     codemodel="default")
        with tempfile.TemporaryDirectory(prefix="tiltfusion-native.") as d:
            o, so = Path(d) / "k.o", Path(d) / "k.so"
            o.write_bytes(tm.emit_object(module))
            subprocess.run([cc, "-shared", "-o", str(so), str(o), "-lm"], check=True, capture_output=True, timeout=120)
            return so.read_bytes()
    except Exception:  # no linker, an odd platform: the object alone
        return None
