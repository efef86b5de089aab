"""Tilt3D's fast paths (the numba batch loop, the compiled streaming step, the exported C)
equal the plain dense-matrix reference (tiltfusion.reference.ReferenceTilt3D) per step to
1e-9, on noisy 6-axis logs where every part acts: the accelerometer update and its gate,
the velocity pseudo-measurement, the rest detector's bias measurements, missing readings.
And the step's functions (estimators/tilt3d_step.py) are what runs: run in Python they give
the compiled kernel's bits; the predicted covariance is the dense F P F' + Q."""

import math
import re
import subprocess

import numpy as np
import pytest

from tiltfusion import KalmanParams, Tilt3D, Tilt3DParams, get_profile
from tiltfusion.estimators import tilt3d_state as ts
from tiltfusion.estimators import tilt3d_step as st
from tiltfusion.export.c import export_c
from tiltfusion.geometry import GRAVITY_MPS2, quat_matrix
from tiltfusion.io.logs import write_csv
from tiltfusion.reference import ReferenceTilt3D, compare, noisy_imu_log

CASES = {"defaults": Tilt3DParams(),
         "direction only, fixed r": Tilt3DParams.fixed_r(vel_noise_mps_per_sqrt_hz=math.inf, rest_time_s=1.0),
         "velocity gated, shocks": Tilt3DParams(vel_gate=4.0, vel_noise_mps_per_sqrt_hz=0.003, acc_gate=6.0,
                                                shock_mps2=5.0)}


def assert_equal(fast, ref, tol=1e-9):
    ok = np.isfinite(ref.up[:, 0])
    assert np.array_equal(ok, np.isfinite(fast.up[:, 0]))
    for name in ("quat", "bias", "tilt_cov", "bias_var", "tilt_extra"):
        a, b = getattr(fast, name), getattr(ref, name)
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(1.0, np.max(np.abs(b))), err_msg=name)
    np.testing.assert_allclose(fast.up[ok], ref.up[ok], rtol=0, atol=tol)
    np.testing.assert_array_equal(fast.at_rest, ref.at_rest)
    np.testing.assert_allclose(fast.nis, ref.nis, rtol=tol, atol=tol, equal_nan=True)


@pytest.fixture(scope="module", params=[0, 7], ids=lambda s: f"seed{s}")
def log(request):
    return noisy_imu_log(request.param)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_batch_and_stream_equal_the_reference_where_every_update_acts(case, log):
    t, gyro, acc = log
    p = CASES[case]
    ref = ReferenceTilt3D(p).run(t, gyro, acc, loglik=True)
    # the log exercises what it should: rest (bias readings), the gate, missing readings
    assert ref.at_rest.sum() > 100 and np.isnan(acc[:, 0]).sum() >= 10
    assert np.sum(ref.nis > p.acc_gate) >= 5 or math.isinf(p.acc_gate)
    jumps = np.linalg.norm(np.diff(acc[np.isfinite(acc[:, 0])], axis=0), axis=1)
    assert np.sum(jumps > p.shock_mps2) >= 10 or p.shock_mps2 > 6  # ... and the shock model (one case)
    fast = Tilt3D(p).run(t, gyro, acc, loglik=True)
    assert_equal(fast, ref)
    np.testing.assert_allclose(fast.loglik, ref.loglik, rtol=0, atol=1e-9 * np.max(np.abs(ref.loglik)))
    f = Tilt3D(p)
    dt = np.diff(t, prepend=t[0])
    s = np.array([f.update(*gyro[i], *acc[i], dt[i])[:13] for i in range(len(t))])
    np.testing.assert_allclose(s[:, 5:9], ref.quat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s[:, 9:12], ref.bias, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s[:, 12], ref.tilt_std ** 2, rtol=1e-9)


def test_the_comparison_can_fail():
    """A fast filter 1 % off in one parameter misses the 1e-9 comparison by orders of magnitude."""
    t, gyro, acc = noisy_imu_log(0)
    ref = ReferenceTilt3D().run(t, gyro, acc)
    off = Tilt3D(acc_tilt_noise_deg_per_sqrt_hz=0.505).run(t, gyro, acc)
    assert np.max(np.abs(off.quat - ref.quat)) > 1e-6


def test_python_module_reference_lists_tilt3d_below_1e9():
    diffs = {k: v for k, v in compare(seed=2).items() if k.startswith("Tilt3D")}
    assert len(diffs) == 4 and max(diffs.values()) < 1e-9, diffs


def test_the_step_functions_run_in_python_give_the_kernels_bits():
    """tilt3d_step.py run as written (Python) and as compiled (flattened, numba): the same bits
    but for the last bit of libm's sin/cos/atan2 (numba calls the same libm: equal here)."""
    t, gyro, acc = noisy_imu_log(3, n=700)
    f = Tilt3D()
    fast = f.run(t, gyro, acc, loglik=True)
    buf = np.zeros(ts.N_BUF)
    buf[ts.QW] = 1.0
    buf[ts.K0:ts.K0 + ts.N_CONST] = Tilt3DParams().constants()
    n = len(t)
    out = [np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty((n, 3)),
           np.empty(n), np.empty(n, dtype=bool), np.empty(n)]
    rec = [np.empty(0)] * 6
    assert st.run_batch(t, gyro, acc, buf, math.nan, *out, *rec, True, False) == -1
    np.testing.assert_allclose(out[0], fast.quat, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out[2], fast.bias, rtol=0, atol=1e-13)
    np.testing.assert_allclose(out[8], fast.loglik, rtol=1e-13)
    np.testing.assert_allclose(buf[:ts.N_STATE], f._state, rtol=1e-13, atol=1e-18)


def test_the_predicted_covariance_is_the_dense_f_p_ft_plus_q():
    rng = np.random.default_rng(0)
    for _ in range(5):
        buf = np.zeros(ts.N_BUF)
        L = rng.normal(size=(7, 7))
        P = L @ L.T * 1e-3
        buf[ts.P0:ts.P0 + 49] = P.ravel()
        q = rng.normal(size=4)
        R = quat_matrix(q / np.linalg.norm(q))[:2]
        dt, phi, g0 = 0.01, 0.999, GRAVITY_MPS2
        st.transition(buf, ts.WF, dt, phi, g0, *R.ravel())
        F = np.eye(7)  # the transition of the module doc of estimators/tilt3d.py, written out here
        F[0:2, 2:5] = -dt * R
        F[5, 5] = F[6, 6] = phi
        F[5, 1], F[6, 0] = phi * dt * g0, -phi * dt * g0
        dense = np.empty((7, 7))
        st.transition_matrix(buf[ts.WF:ts.WF + ts.N_F], dense)
        np.testing.assert_array_equal(dense, F)
        qg, qb, qv = 1e-7, 1e-9, 4e-6
        st.predict_covariance(buf, buf, qg, qb, qv, dt)
        Q = np.diag([qg, qg, qb, qb, qb, qv, qv]) * dt
        got = buf[ts.P0:ts.P0 + 49].reshape(7, 7)
        np.testing.assert_allclose(got, F @ P @ F.T + Q, rtol=0, atol=2e-16 * np.abs(P).max())
        np.testing.assert_array_equal(got, got.T)


def c_double_build(folder):
    """The exported C, compiled with double for float (the same translated statements in the
    same order; libm's sin, cos, exp for the float32 polynomials): what the translation
    computes, free of float32's rounding, to hold to the reference at 1e-9."""
    for name in ("tf_tilt3d.h", "tf_tilt3d.c", "extras/tf_log_filter3d.c"):
        path = folder / name
        text = path.read_text()
        for fn in ("sinf", "cosf", "expf"):  # the float32 polynomials stay, unused
            text = text.replace(f"static float tf3_{fn}(", f"static float tf3_{fn}_f32(")
        for a, b in (("sqrtf(", "sqrt("), ("atan2f(", "atan2("), ("tf3_sinf(", "sin("), ("tf3_cosf(", "cos("),
                     ("tf3_expf(", "exp("), ("%.9g", "%.17g"), ("%.10g", "%.17g")):
            text = text.replace(a, b)
        text = re.sub(r"\bfloat\b", "double", text)
        text = re.sub(r"\b(\d[\d.]*(?:[eE][+-]?\d+)?)f\b", r"\1", text)
        path.write_text(text)


@pytest.mark.skipif(__import__("shutil").which("gcc") is None, reason="needs gcc")
def test_exported_c_equals_the_reference(tmp_path):
    t, gyro, acc = noisy_imu_log(5)
    cols = {"t": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2], "ax": acc[:, 0], "ay": acc[:, 1],
            "az": acc[:, 2]}
    write_csv(tmp_path / "imu.csv", cols)
    x = np.loadtxt(tmp_path / "imu.csv", delimiter=",", skiprows=1)  # the values the C reads
    t, gyro, acc = x[:, 0], x[:, 1:4], x[:, 4:7]
    export_c(tmp_path, KalmanParams(), get_profile("paper"), filters=("tilt3d",))
    c_double_build(tmp_path)
    exe = tmp_path / "run3d"
    subprocess.run(["gcc", "-std=c99", "-O2", f"-I{tmp_path}", str(tmp_path / "extras/tf_log_filter3d.c"),
                    str(tmp_path / "tf_tilt3d.c"), "-lm", "-o", str(exe)], check=True, capture_output=True, text=True)
    lines = subprocess.run([str(exe), str(tmp_path / "imu.csv")], capture_output=True, text=True,
                           check=True).stdout.splitlines()
    c = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    ref = ReferenceTilt3D().run(t, gyro, acc)
    ok = np.isfinite(ref.up[:, 0])
    assert ref.at_rest.sum() > 100 and np.sum(ref.nis > 13.8) >= 5
    np.testing.assert_allclose(c[ok, 6:10], ref.quat[ok], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c[ok, 3:6], ref.up[ok], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c[ok, 10:13], ref.bias[ok], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c[ok, 13], ref.tilt_std[ok], rtol=1e-9)
    np.testing.assert_array_equal(c[ok, 17] > 0.5, ref.at_rest[ok])
