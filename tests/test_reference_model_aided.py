"""ModelAidedTilt's fast paths (numba batch, streaming, exported C) held to its plain dense-matrix
reference (tiltfusion.reference.ReferenceModelAided) per step, on noisy logs where the tilt
update, the chi-square gate, the encoder and gyro filters and the correction all act."""

from __future__ import annotations

import inspect
import subprocess
import textwrap

import numpy as np
import pytest
from c_double import GCC, build_double, csv_text, read_csv

from helpers import assert_close
from tiltfusion.estimators import model_aided, model_aided_step
from tiltfusion.estimators.kalman import KalmanParams
from tiltfusion.estimators.model_aided import ModelAidedTilt
from tiltfusion.export.c import export_c
from tiltfusion.reference import ReferenceModelAided
from tiltfusion.reference.model_aided import _params, robot_log
from tiltfusion.sensors.models import get_profile

TOL = 1e-9
FIELDS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")
EXTRA = ("axle_acc_mps2", "correction_deg", "correction_var")
CASES = _params()


def _close(a, b, what):
    assert_close(a, b, what, TOL)


def _stream(p, t, gy, ax, az, w):
    f = ModelAidedTilt(p)
    rows = []
    for i in range(len(t)):
        e = f.update(gy[i], ax[i], az[i], w[i], 0.0 if i == 0 else t[i] - t[i - 1])
        rows.append(tuple(e) + tuple(f.last_correction))
    return np.array(rows)


@pytest.fixture(scope="module")
def closed_loop():
    """A held-out log: the simulated robot in closed loop (pushes), its MEMS IMU and encoders."""
    from helpers import recorded_balance
    from tiltfusion.sim.robot.imu import get_imu
    from tiltfusion.sim.robot.imu_loop import model_aided_for
    from tiltfusion.sim.robot.model import RobotParams

    imu = get_imu("mpu6050", height_m=0.15)
    run, d = recorded_balance("push", imu, seed=21)
    return (run.t, d[:, 0], d[:, 1], d[:, 2], d[:, 3]), model_aided_for(imu, RobotParams())


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("seed", [1, 8])
def test_batch_and_streaming_equal_the_reference(case, seed):
    p = CASES[case]
    log = robot_log(seed)
    ref = ReferenceModelAided(p)
    r = ref.run(*log)
    assert ref.counts["updates"] > 2000 and ref.counts["gated"] > 5, ref.counts
    b = ModelAidedTilt(p).run(*log)
    s = _stream(p, *log)
    for k, name in enumerate(FIELDS + EXTRA):
        _close(getattr(b, name), getattr(r, name), f"run {name}")
        _close(s[:, k], getattr(r, name), f"update {name}")


def test_closed_loop_log_equals_the_reference(closed_loop):
    log, p = closed_loop
    ref = ReferenceModelAided(p)
    r = ref.run(*log)
    assert ref.counts["updates"] > 1000
    b = ModelAidedTilt(p).run(*log)
    for name in FIELDS + EXTRA:
        _close(getattr(b, name), getattr(r, name), name)


def test_the_papers_timing_integrates_the_previous_sample():
    """With gyro_timing="previous" each step integrates the sample before it (it once kept
    the first sample's rate for ever): the error stays near the current timing's."""
    t, gy, ax, az, w = robot_log(3)
    truth = 3.0 * np.sin(1.3 * t) + 1.5 * np.sin(4.1 * t)
    p = CASES["defaults"]
    rms = {}
    for timing in ("current", "previous"):
        q = p.replace(kalman=p.kalman.replace(gyro_timing=timing))
        rms[timing] = np.sqrt(np.mean((ModelAidedTilt(q).run(t, gy, ax, az, w).angle - truth)[400:] ** 2))
    assert rms["previous"] < 1.5 * rms["current"] + 0.05, rms


@pytest.mark.skipif(GCC is None, reason="needs gcc")
@pytest.mark.parametrize("case", list(CASES))
def test_exported_c_equals_the_reference(tmp_path, case):
    """The C export's translated step, built in double, per sample to 1e-9 of the reference."""
    p = CASES[case]
    t, gy, ax, az, w = robot_log(4)
    export_c(tmp_path, KalmanParams(), get_profile("paper"), filters=("model-aided",), model_aided_params=p)
    exe = build_double(tmp_path, ["extras/tf_log_model_aided.c", "tf_model_aided.c"])
    out = subprocess.run([str(exe)], input=csv_text("t,gyro,ax,az,enc", t, gy, ax, az, w), check=True,
                         capture_output=True, text=True).stdout
    c = read_csv(out)
    r = ReferenceModelAided(p).run(t, gy, ax, az, w)
    _close(c["angle"], r.angle, "C angle")
    _close(c["drift"], r.drift, "C drift")
    _close(c["angle_std"] ** 2, r.angle_var, "C angle_var")
    _close(c["axle_acc"], r.axle_acc_mps2, "C axle_acc")


MUTATIONS = [  # plausible slips in the equations, each somewhere else in the step
    ("g11 = g11 - k1 * g01", "g11 = g11 - k1 * g00"),                       # the gyro filter's update
    ("e01 = r01 + dt * r02 + q_jerk * dt2 * dt2 / 8.0", "e01 = r01 + dt * r02 + q_jerk * dt2 * dt2 / 6.0"),
    ("cx = acc * cth + h * al - d * om * om", "cx = acc * cth - h * al - d * om * om"),  # the tangential sign
    ("r = y * y / chi2_gate - p00", "r = y * y / chi2_gate"),              # the gate (in kalman_step)
    ("p11 = a * a * p11 + q_drift * dt", "p11 = a * p11 + q_drift * dt"),   # the drift's variance (kalman_step)
]


@pytest.mark.parametrize("text, mutant", MUTATIONS)
def test_a_mutated_step_fails_the_comparison(monkeypatch, text, mutant):
    from tiltfusion.estimators import kalman_equations

    # the slip in the step or in the kalman_step it calls (its [angle, drift] part), run as written
    step_src = textwrap.dedent(inspect.getsource(model_aided_step.model_aided_step))
    kalman_src = textwrap.dedent(inspect.getsource(kalman_equations.kalman_step))
    assert (text in step_src) != (text in kalman_src)
    kns = dict(vars(kalman_equations))
    exec(compile(kalman_src.replace(text, mutant), "<mutant>", "exec"), kns)
    ns = dict(vars(model_aided_step), kalman_step=kns["kalman_step"])
    exec(compile(step_src.replace(text, mutant), "<mutant>", "exec"), ns)
    monkeypatch.setattr(model_aided, "_stream_step", ns["model_aided_step"])
    p = CASES["dynamics, previous timing"]
    log = robot_log(1, n=1500)
    s = _stream(p, *log)
    r = ReferenceModelAided(p).run(*log)
    worst = max(np.nanmax(np.abs(s[:, 0] - r.angle)), np.nanmax(np.abs(s[:, 3] / r.angle_var - 1)))
    assert worst > 1e-6


def test_the_tilt_step_is_the_adaptive_filters():
    """The [angle, drift] part of the model-aided step is AdaptiveTiltKalman's step: with
    nothing to subtract (no height, no offset, a still travel encoder) it gives the adaptive
    filter's estimates on the accelerometer's tilt with the correction's variance as extra_var,
    to the bit (it calls kalman_step: the equations are written once)."""
    from tiltfusion.estimators.adaptive import AdaptiveTiltKalman

    t, gy, ax, az, _ = robot_log(2)
    for timing, T in (("current", np.inf), ("previous", 20.0)):
        base = CASES["defaults"]
        p = base.replace(height_m=0.0, offset_m=0.0, encoder="x",
                         kalman=base.kalman.replace(gyro_timing=timing, drift_T_s=T, drift_c1_dps=0.5))
        ma = ModelAidedTilt(p).run(t, gy, ax, az, np.zeros_like(t))
        assert np.all(ma.correction_var[1:] > 0)
        incl = np.degrees(np.arctan2(-ax, az))
        ad = AdaptiveTiltKalman(p.kalman, chi2_gate=p.chi2_gate).run(t, gy, incl, extra_var=ma.correction_var)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(ma, name), getattr(ad, name), err_msg=name)
