"""Model-aided tilt: streaming = batch to the bit, the encoder filter's acceleration on a
constant-acceleration run, honest variance (NEES) and the geometry fit, on held-out runs."""

import math

import numpy as np
import pytest

from tiltfusion.errors import ParameterError
from tiltfusion.estimators.model_aided import ModelAidedParams, ModelAidedTilt, identify_geometry
from tiltfusion.robot import simulate_balance
from tiltfusion.robot.imu import get_imu
from tiltfusion.robot.imu_loop import model_aided_for
from tiltfusion.robot.model import RobotParams


class _Recorder:
    """Balances on the true state and records what the IMU and encoders gave."""

    name = "recorder"

    def reset(self):
        self.rows = []

    def step(self, s, dt, truth):
        self.rows.append((s.gy, s.ax, s.az, s.wheel_rad, truth[0]))
        return truth


@pytest.fixture(scope="module")
def log():
    rec = _Recorder()
    run = simulate_balance("stop", rec, "lqr", "small", get_imu("mpu6050", height_m=0.15), seed=7)
    d = np.array(rec.rows)
    return run.t, d[:, 0], d[:, 1], d[:, 2], d[:, 3], d[:, 4]


def test_streaming_equals_batch_to_the_bit(log):
    t, gy, ax, az, w, _ = log
    p = model_aided_for(get_imu("mpu6050", height_m=0.15), RobotParams())
    batch = ModelAidedTilt(p).run(t, gy, ax, az, w)
    chunked = ModelAidedTilt(p)
    parts = [chunked.run(t[a:b], gy[a:b], ax[a:b], az[a:b], w[a:b]) for a, b in ((0, 500), (500, len(t)))]
    f = ModelAidedTilt(p)
    stream = np.array([tuple(f.update(gy[i], ax[i], az[i], w[i], 0.0 if i == 0 else t[i] - t[i - 1]))
                       for i in range(len(t))])
    for k, name in enumerate(("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")):
        a = getattr(batch, name)
        assert np.array_equal(stream[:, k], a, equal_nan=True), name
        assert np.array_equal(np.concatenate([getattr(q, name) for q in parts]), a, equal_nan=True), name


def test_encoder_acceleration_on_a_constant_acceleration_run():
    # travel x = a t^2 / 2 read through a 0.13 mm quantiser, no dynamics model: the filter's
    # acceleration settles on a
    dt, a = 0.005, 0.8
    t = np.arange(0, 4, dt)
    q = 1.3e-4
    x = np.floor(0.5 * a * t ** 2 / q) * q
    n = len(t)
    p = ModelAidedParams(encoder="x", encoder_noise_m=q / math.sqrt(12), jerk_psd=1.0)
    est = ModelAidedTilt(p).run(t, np.zeros(n), np.full(n, a), np.full(n, 9.81), x)
    late = t > 2
    assert np.mean(est.axle_acc_mps2[late]) == pytest.approx(a, abs=0.02)
    assert np.sqrt(np.mean((est.axle_acc_mps2[late] - a) ** 2)) < 0.2  # quantisation noise twice differentiated
    # and the accelerometer, which reads the acceleration as a 4.7 deg lean, is corrected
    # back towards upright (the first sample, taken as at rest, set the start to -4.7 deg)
    raw = math.degrees(math.atan2(-a, 9.81))
    assert abs(raw) > 4 and np.max(np.abs(est.angle[late])) < abs(raw) / 5


def test_variance_is_honest_on_a_held_out_run(log):
    t, gy, ax, az, w, th = log
    est = ModelAidedTilt(model_aided_for(get_imu("mpu6050", height_m=0.15), RobotParams())).run(t, gy, ax, az, w)
    err = est.angle - th
    nees = np.mean(err[400:] ** 2 / est.angle_var[400:])
    assert 0.4 < nees < 2.5, nees
    assert np.sqrt(np.mean(err ** 2)) < 0.25


@pytest.fixture(scope="module")
def held_out():
    rec = _Recorder()
    run = simulate_balance("drive", rec, "lqr", "small", get_imu("mpu6050", height_m=0.15), seed=9)
    d = np.array(rec.rows)
    return run.t, d[:, 0], d[:, 1], d[:, 2], d[:, 3], d[:, 4]


def test_tuning_from_a_log_with_h_30_percent_wrong(log, held_out):
    # the encoders read 10 % high and the height is guessed 30 % low: tune on one log,
    # filter another; the error is within 10 % of the filter that knows both
    t, gy, ax, az, w, _ = log
    imu = get_imu("mpu6050", height_m=0.15)
    true = model_aided_for(imu, RobotParams())
    fit = identify_geometry(t, gy, ax, az, w * 1.1, model_aided_for(imu, RobotParams(), height_m=0.105))
    assert fit.encoder_scale == pytest.approx(1 / 1.1, rel=0.02)
    assert 0.0 < fit.height_m < 0.3 and fit.height_std_m > 0
    tuned = true.replace(height_m=fit.height_m, encoder_scale=fit.encoder_scale * 1.1)
    t, gy, ax, az, w, th = held_out

    def rms(p):
        return float(np.sqrt(np.mean((ModelAidedTilt(p).run(t, gy, ax, az, w).angle - th) ** 2)))

    assert rms(tuned) < 1.1 * rms(true)
    assert rms(true.replace(encoder_scale=1.3)) > 1.1 * rms(true)  # the scale matters: the check can fail


def test_bad_inputs_are_refused():
    f = ModelAidedTilt()
    with pytest.raises(ParameterError, match="encoder"):
        ModelAidedParams(encoder="ticks")
    with pytest.raises(ParameterError, match="need a reading"):
        f.run([0.0, 0.01], [0.0, 0.0], [0.0, 0.0], [9.8, 9.8], [0.0, math.nan])
    with pytest.raises(ParameterError, match="time stamps must increase"):
        f.run([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [9.8, 9.8], [0.0, 0.0])
