"""The compiled single-axis loop kept on disk (estimators/native.py): a later process runs it
without importing numba, with the same bits; a damaged or foreign file is compiled afresh. And
numba's disk cache of the other single-axis kernels (the adaptive run, the smoother's forward
pass): hit by a later process, never stale when only kalman_equations.py changes."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import tiltfusion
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
    shared = files[0].with_suffix(".so")
    if shared.exists():  # linked by the C compiler: loaded by ctypes; without it, the object by llvmlite
        shared.unlink()
        assert _run(tmp_path, "b2.npy") == ["loaded", "False"]
        assert np.array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b2.npy"), equal_nan=True)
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


STEP_EDITED = """
import sys, numpy as np, tiltfusion
from tiltfusion import AdaptiveTiltKalman, TiltKalman
from tiltfusion.estimators import kalman
assert tiltfusion.__file__.startswith(sys.argv[1]), tiltfusion.__file__
rng = np.random.default_rng(5)
t = np.cumsum(rng.uniform(0.005, 0.015, 400)); g = rng.normal(0, 2, 400); i = rng.normal(0, 1, 400)
i[::5] = np.nan
batch = AdaptiveTiltKalman().run(t, g, i).angle
f = AdaptiveTiltKalman()
stream = [f.update(g[0], i[0], 0.0).angle] + [f.update(g[k], i[k], t[k] - t[k - 1]).angle for k in range(1, 400)]
post = TiltKalman().run_record(t, g, i).posterior[:, 0]
f = TiltKalman()
plain = [f.update(g[0], i[0], 0.0).angle] + [f.update(g[k], i[k], t[k] - t[k - 1]).angle for k in range(1, 400)]
hits = [sum(k.stats.cache_hits.values()) for k in (kalman._kernel(False, False, True), kalman._record_kernel(False, False))]
print(np.array_equal(batch, stream), np.array_equal(post, plain), *hits)
"""


def test_numba_kernels_follow_an_edited_step_and_hit_the_cache_otherwise(tmp_path):
    # a copy of the package, as a user's edit of kalman_equations.py meets numba's disk cache
    src = tmp_path / "src"
    shutil.copytree(os.path.dirname(tiltfusion.__file__), src / "tiltfusion",
                    ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.nbi", "*.nbc"))
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run() -> list[str]:
        res = subprocess.run([sys.executable, "-c", STEP_EDITED, str(src)], capture_output=True, text=True,
                             env=env, timeout=600)
        assert res.returncode == 0, res.stderr
        return res.stdout.split()

    assert run() == ["True", "True", "0", "0"]  # compiled: the batch kernels are the streaming step
    assert run() == ["True", "True", "1", "1"]  # a second process loads both from the disk cache
    # the step alone changes (the drift's process noise doubled): kalman.py, numba's cache key, is untouched
    equations = src / "tiltfusion" / "estimators" / "kalman_equations.py"
    text = equations.read_text()
    assert text.count("p11 = a * a * p11 + q_drift * dt") == 1
    equations.write_text(text.replace("p11 = a * a * p11 + q_drift * dt", "p11 = a * a * p11 + 2.0 * q_drift * dt"))
    assert run() == ["True", "True", "0", "0"]  # compiled afresh with the new step, not a stale kernel


LOG3D = """
import numpy as np
rng = np.random.default_rng(5)
n = 4000
t = np.cumsum(rng.uniform(0.004, 0.012, n))
g = rng.normal(0, 20, (n, 3)); g[:1500] = rng.normal(0, 0.3, (1500, 3))  # a rest first: at_rest set
a = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.5, (n, 3)); a[:1500] = [0.0, 0.0, 9.81] + rng.normal(0, 0.05, (1500, 3))
a[2000::50] = np.nan  # rows without a reading (after the rest)
"""
RUN3D = LOG3D + """
import sys
from tiltfusion.estimators.tilt3d import Tilt3D
from tiltfusion.estimators.tilt3d_compiled import batch_kernel
e = Tilt3D().run(t, g, a, loglik=True)
np.save(sys.argv[1], np.column_stack([e.quat, e.up, e.bias, e.tilt_cov_rad2, e.tilt_extra_rad2, e.bias_var_rad2,
                                      e.nis, e.at_rest, e.loglik, e.pitch_roll]))
print(batch_kernel(True, False).origin, "numba" in sys.modules)
"""


def test_the_3d_loop_loads_without_numba_and_equals_the_dispatcher_to_the_bit(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    outs = []
    for k in range(2):
        res = subprocess.run([sys.executable, "-c", RUN3D, str(tmp_path / f"{k}.npy")], capture_output=True,
                             text=True, env=env, timeout=900)
        assert res.returncode == 0, res.stderr
        outs.append(res.stdout.split())
    assert outs == [["compiled", "True"], ["loaded", "False"]]  # the second process never imports numba
    native = np.load(tmp_path / "1.npy")
    assert native[:, 18].sum() > 100  # the rest was detected: the bool output is written

    # the same log through numba's dispatcher of the same flattened step, in this process
    from tiltfusion.estimators import tilt3d_state as _s
    from tiltfusion.estimators.tilt3d import Tilt3D, TiltEstimates, _records
    from tiltfusion.estimators.tilt3d_compiled import compiled

    log: dict = {}
    exec(LOG3D, log)
    n, t, g, a = log["n"], log["t"], log["g"], log["a"]
    f, e = Tilt3D(), TiltEstimates.empty(n)
    e.loglik = np.empty(n)
    bad = compiled("run_batch", loglik=True, record=False)(
        t, g, a, f._buf, np.nan, e.quat, e.up, e.bias, e.tilt_cov_rad2, e.tilt_extra_rad2, e.bias_var_rad2, e.nis,
        e.at_rest, e.loglik, *(r.reshape(-1) for r in _records(0)))
    assert bad == -1 and f._buf.shape == (_s.N_BUF,)
    pr = np.empty((n, 2))
    compiled("pitch_roll_rows")(e.up, pr)
    ref = np.column_stack([e.quat, e.up, e.bias, e.tilt_cov_rad2, e.tilt_extra_rad2, e.bias_var_rad2, e.nis,
                           e.at_rest, e.loglik, pr])
    assert np.array_equal(native, ref, equal_nan=True)


def test_the_3d_loop_is_the_streaming_step_with_records_to_the_bit():
    from tiltfusion.estimators.tilt3d import Tilt3D

    rng = np.random.default_rng(6)
    n = 600
    t = np.cumsum(rng.uniform(0.005, 0.015, n))
    g, a = rng.normal(0, 15, (n, 3)), np.array([1.0, -2.0, 9.5]) + rng.normal(0, 0.4, (n, 3))
    est = Tilt3D().run(t, g, a, full_cov=True)
    f = Tilt3D()
    rows = [f.update(*g[0], *a[0], 0.0)] + [f.update(*g[k], *a[k], t[k] - t[k - 1]) for k in range(1, n)]
    assert np.array_equal(est.up, [[r.up_x, r.up_y, r.up_z] for r in rows])
    assert np.array_equal(est.at_rest, [r.at_rest for r in rows]) and np.array_equal(est.P[-1], f.P)


def test_the_first_run_note_is_said_only_when_a_kernel_is_compiled(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))  # nothing compiled yet
    bad = tmp_path / "bad.csv"
    bad.write_text("t,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.01,0,0,0,0,0,9.8\n0.01,0,0,0,0,0,9.8\n")
    res = subprocess.run([sys.executable, "-m", "tiltfusion", "filter", str(bad), "--tilt3d", "--out",
                          str(tmp_path / "x.csv")], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0, res.stderr  # the error alone
    assert "repeats the previous time stamp" in res.stderr and not (tmp_path / "x.csv").exists()
    log = tmp_path / "log.csv"
    log.write_text("t,gyro,incl\n" + "".join(f"{k / 100},0.5,{k / 1000}\n" for k in range(200)))
    res = subprocess.run([sys.executable, "-m", "tiltfusion", "filter", str(log), "--out", str(tmp_path / "e.csv"),
                          "--q-angle", "0.001", "--q-drift", "0.003", "--r", "0.03"], capture_output=True, text=True,
                         env=env, timeout=600)
    assert res.returncode == 0 and res.stderr.startswith("compiling the filters, first run only\n"), res.stderr
