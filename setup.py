"""The optional C extension of the streaming step (tiltfusion.estimators._update); the rest of the
build is pyproject.toml. ``optional=True``: without a compiler the install still works, and
``TiltKalman.update`` runs the Python closure instead (same results, slower)."""

from setuptools import Extension, setup

setup(ext_modules=[Extension(
    "tiltfusion.estimators._update", ["src/tiltfusion/estimators/_update.c"],
    depends=["src/tiltfusion/estimators/_update_step.h"],
    # IEEE double as the closure and numba compute it: no fused multiply-adds, no fast-math
    extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
    optional=True,
)])
