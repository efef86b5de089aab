"""The compiled-kernel files on disk (`tiltfusion cache [--clean]`): where they are, how many, how big.

Three kinds are written on first use and kept between runs:

* ``.native`` (and its ``.so``): the pointer loops loaded without numba (:mod:`.estimators.native`),
  named ``<kernel>-<key>`` with a key of their sources' text, the platform and the CPU;
* ``.flat``: the flattened 3-D step (:func:`.estimators.tilt3d_compiled.kernel_files` keys it);
* ``.nbi`` / ``.nbc``: numba's own disk cache (its index and its compiled code), for the
  copies :func:`.estimators.rewrite.compile_for_numba` names by a hash of their code.

An edit of the package, a new numba or another CPU writes new files under new names and
leaves the old ones. They live in the package's ``__pycache__`` folders, else in
:func:`.estimators.native.cache_dirs`' fallback (``~/.cache/tiltfusion``, or
``$NUMBA_CACHE_DIR/tiltfusion``) and numba's (``$NUMBA_CACHE_DIR`` or its user-wide folder,
in a subfolder per source folder). :func:`clean` deletes them all: telling a current file
from an old one would need every variant's key, most of them only made by compiling; the
next run of a command compiles what it uses again, once (its "first run only" note).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["KERNEL_SUFFIXES", "CacheFolder", "kernel_cache", "clean"]

#: the suffixes of the kernel files (a ``.so`` in a ``__pycache__`` is a ``.native``'s sibling)
KERNEL_SUFFIXES = (".native", ".so", ".flat", ".nbi", ".nbc")
_PACKAGE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class CacheFolder:
    """One folder's kernel files: ``files`` (sorted), their ``size_bytes`` in all."""

    folder: Path
    files: tuple[Path, ...]
    size_bytes: int

    def counts(self) -> dict[str, int]:
        """Files per suffix, in :data:`KERNEL_SUFFIXES` order (only those present)."""
        out = {s: sum(f.suffix == s for f in self.files) for s in KERNEL_SUFFIXES}
        return {s: n for s, n in out.items() if n}


def _numba_folders(source_dir: Path) -> list[Path]:
    """Where numba keeps the cache of the functions of ``source_dir``'s files, asked of numba's
    own locators: ``$NUMBA_CACHE_DIR``'s copy of the folder when set, its ``__pycache__``, and
    numba's user-wide folder (used where ``__pycache__`` is read-only)."""
    from numba.core import caching, config

    def probe():  # the locators take a function; only its file matters
        pass

    kinds = [caching.InTreeCacheLocator, caching.UserWideCacheLocator]
    if config.CACHE_DIR:
        kinds.insert(0, caching.UserProvidedCacheLocator)
    return [Path(k(probe, str(source_dir / "__init__.py")).get_cache_path()) for k in kinds]


def _folders() -> list[Path]:
    from tiltfusion.estimators.native import cache_dirs

    found: list[Path] = []
    sources = sorted({f.parent for f in _PACKAGE.rglob("*.py") if "__pycache__" not in f.parts})
    for d in sources:
        found += _numba_folders(d)
    found += cache_dirs(str(_PACKAGE / "__init__.py"))  # the .native and .flat files' (module doc)
    return [d for d in dict.fromkeys(found) if d.is_dir()]


def kernel_cache() -> list[CacheFolder]:
    """The folders that hold kernel files, each with its files (folders without any left out)."""
    out = []
    for d in _folders():
        files = tuple(sorted(f for f in d.iterdir() if f.suffix in KERNEL_SUFFIXES and f.is_file()))
        if files:
            out.append(CacheFolder(d, files, sum(f.stat().st_size for f in files)))
    return out


def clean() -> tuple[int, int]:
    """Delete every kernel file (module doc); returns (files deleted, bytes freed). A file
    another process removed meanwhile is skipped; one that cannot be removed raises OSError."""
    n = size = 0
    for folder in kernel_cache():
        for f in folder.files:
            try:
                s = f.stat().st_size
                f.unlink()
            except FileNotFoundError:
                continue
            n += 1
            size += s
    return n, size
