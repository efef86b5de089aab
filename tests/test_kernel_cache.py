"""`tiltfusion cache [--clean]`: the compiled-kernel files of a package, listed per folder and
deleted (tiltfusion.kernel_cache), on a copy of the package's layout in a temporary folder."""

import hashlib

import pytest

from tiltfusion import kernel_cache
from tiltfusion.cli import main


@pytest.fixture
def package(tmp_path, monkeypatch):
    """A package tree with kernel files where tiltfusion and numba write them, beside files
    that are not kernels (sources, bytecode); the user cache in the temporary folder."""
    pkg = tmp_path / "pkg"
    (pkg / "estimators" / "__pycache__").mkdir(parents=True)
    (pkg / "__pycache__").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "estimators" / "kalman.py").write_text("")
    monkeypatch.setattr(kernel_cache, "_PACKAGE", pkg)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    kernels = {pkg / "estimators" / "__pycache__" / n: 1000 for n in (
        "kalman_run_00-0123456789abcdef01234567.native", "kalman_run_00-0123456789abcdef01234567.so",
        "kalman._run_loop_2a45091a41-1.py311.nbi", "kalman._run_loop_2a45091a41-1.py311.1.nbc")}
    kernels[pkg / "__pycache__" / "tilt3d_update_one-0123456789abcdef01234567.flat"] = 500_000
    kernels[tmp_path / "xdg" / "tiltfusion" / "tilt3d_update-0123456789abcdef01234567.native"] = 2000
    others = [pkg / "estimators" / "__pycache__" / "kalman.cpython-311.pyc", pkg / "estimators" / "kalman.py"]
    for f, size in kernels.items():
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"x" * size)
    others[0].write_bytes(b"pyc")
    return pkg, kernels, others


def test_lists_then_cleans_the_kernel_files_only(package, capsys):
    pkg, kernels, others = package
    assert main(["cache"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert f"{pkg / 'estimators' / '__pycache__'}: 4 files, 0.0 MB (1 .native, 1 .so, 1 .nbi, 1 .nbc)" in out
    assert f"{pkg / '__pycache__'}: 1 files, 0.5 MB (1 .flat)" in out
    assert any(line.endswith("tiltfusion: 1 files, 0.0 MB (1 .native)") for line in out)
    assert out[-1] == "6 kernel files, 0.5 MB"
    assert all(f.exists() for f in kernels)  # listing deletes nothing

    assert main(["cache", "--clean"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "deleted 6 files, 0.5 MB"
    assert not any(f.exists() for f in kernels)
    assert all(f.exists() for f in others)
    assert main(["cache"]) == 0
    assert capsys.readouterr().out.splitlines() == ["0 kernel files, 0.0 MB"]


def test_numba_cache_dir_is_where_numba_and_the_native_kernels_write(package, tmp_path, monkeypatch, capsys):
    """With $NUMBA_CACHE_DIR numba keeps each source folder's cache in a subfolder of it (named
    by numba), and the native kernels in its tiltfusion/: both are listed and cleaned."""
    from numba.core import config

    pkg = package[0]
    cache = tmp_path / "numba-cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    monkeypatch.setattr(config, "CACHE_DIR", str(cache))
    src = str(pkg / "estimators")
    mirrored = cache / f"estimators_{hashlib.sha1(src.encode()).hexdigest()}"  # numba's own naming
    files = [mirrored / "kalman._run_loop_2a45091a41-1.py311.nbi", mirrored / "kalman._run_loop_2a45091a41-1.py311.1.nbc",
             cache / "tiltfusion" / "kalman_run_00-0123456789abcdef01234567.native"]
    for f in files:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"x")
    listed = {f.folder: f.counts() for f in kernel_cache.kernel_cache()}
    assert listed[mirrored] == {".nbi": 1, ".nbc": 1}
    assert listed[cache / "tiltfusion"] == {".native": 1}
    assert kernel_cache.clean()[0] == 3 + 5  # these and the package's own
    assert not any(f.exists() for f in files)
