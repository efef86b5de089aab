"""The compiled single-axis loop kept on disk (estimators/native.py): a later process runs it
without importing numba, with the same bits; a damaged or foreign file is compiled afresh."""

import os
import subprocess
import sys

import numpy as np
import pytest

from tiltfusion import TiltKalman
from tiltfusion.estimators.kalman import native_kernel
from tiltfusion.estimators.native import NativeKernel

RUN = """
import sys, numpy as np
from tiltfusion import TiltKalman
from tiltfusion.estimators.kalman import native_kernel
rng = np.random.default_rng(4)
t = np.cumsum(rng.uniform(0.005, 0.015, 5000)); g = rng.normal(0, 2, 5000); i = rng.normal(0, 1, 5000)
i[::7] = np.nan
e = TiltKalman(q_angle=0.002, r=0.05, drift_T_s=30.0).run(t, g, i)
np.save(sys.argv[1], np.stack([e.angle, e.rate, e.drift, e.angle_var, e.drift_var, e.innovation]))
print(native_kernel(True, False).origin, "numba" in sys.modules)
"""


def _run(tmp_path, out: str) -> list[str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    res = subprocess.run([sys.executable, "-c", RUN, str(tmp_path / out)], capture_output=True, text=True,
                         env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout.split()


def test_a_second_process_loads_the_loop_without_numba_and_gets_the_same_bits(tmp_path):
    assert _run(tmp_path, "a.npy") == ["compiled", "True"]
    files = list((tmp_path / "cache" / "tiltfusion").glob("kalman_run_10-*.native"))
    assert len(files) == 1
    assert _run(tmp_path, "b.npy") == ["loaded", "False"]  # numba is never imported
    assert np.array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"), equal_nan=True)
    # a damaged file (a flipped byte) fails its checksum: compiled afresh and rewritten
    data = bytearray(files[0].read_bytes())
    data[-100] ^= 0xFF
    files[0].write_bytes(bytes(data))
    assert _run(tmp_path, "c.npy") == ["compiled", "True"]
    assert _run(tmp_path, "d.npy") == ["loaded", "False"]
    assert np.array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "d.npy"), equal_nan=True)


def test_the_loop_is_the_streaming_filter_to_the_bit():
    rng = np.random.default_rng(11)
    n = 3000
    t = np.cumsum(rng.uniform(0.005, 0.02, n))
    g, i = rng.normal(0, 3, n), rng.normal(0, 2, n)
    i[rng.random(n) < 0.1] = np.nan
    for timing in ("current", "previous"):
        kf = TiltKalman(q_angle=0.003, q_drift=0.01, r=0.04, drift_T_s=20.0, drift_c1_dps=0.3, gyro_timing=timing)
        est = kf.run(t, g, i)
        ref = TiltKalman(kf.params)
        rows = [ref.update(g[0], i[0], 0.0)] + [ref.update(g[k], i[k], t[k] - t[k - 1]) for k in range(1, n)]
        assert np.array_equal(est.angle, [r.angle for r in rows]) and np.array_equal(est.rate, [r.rate for r in rows])
        assert np.array_equal(est.angle_var, [r.angle_var for r in rows])
    assert native_kernel(True, True).origin in ("loaded", "compiled")


def test_a_kernel_that_needs_numbas_runtime_is_refused(tmp_path):
    def raises(n, x):
        if n < 0:
            raise ValueError("no")  # an exception needs numba's runtime: not a NativeKernel
        return n

    k = NativeKernel("raises_test", raises, "i8 p", [__file__])
    with pytest.raises(RuntimeError, match="numba's runtime"):
        k.compile()
    with pytest.raises(ValueError, match="unknown argument type"):
        NativeKernel("bad", raises, "i8 f4", [__file__])
