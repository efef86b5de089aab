"""The robot's geometry from its log (tuning/geometry_fit.py): h and the encoders' scale, and
a standard error for h that holds over held-out seeds, heights and rates on pushes (it was
about 5x too small: RMS z 7.4 over the benchmark's 18 push logs, 1.1 now), and an unbiased
scale whose standard error holds (it came out 0.5-1.6 % low, z -2 to -5)."""

import numpy as np
import pytest

from helpers import recorded_balance
from tiltfusion.errors import ParameterError
from tiltfusion.sim.robot.imu import get_imu
from tiltfusion.sim.robot.imu_loop import model_aided_for
from tiltfusion.sim.robot.model import RobotParams
from tiltfusion.sim.robot.robot_log import robot_dynamics
from tiltfusion.tuning.geometry_fit import identify_geometry


def _fit(scenario, h, rate, seed, scale=1.0, guess=0.7):
    imu = get_imu("mpu6050", height_m=h, rate_hz=rate)
    run, d = recorded_balance(scenario, imu, seed=seed)
    return identify_geometry(run.t, d[:, 0], d[:, 1], d[:, 2], d[:, 3] * scale,
                             model_aided_for(imu, RobotParams(), height_m=guess * h),
                             dynamics=robot_dynamics("small"))


def test_height_standard_error_covers_the_error_on_pushes():
    # held-out seeds (the benchmark uses 1, 2), heights and rates; before: z of -26 to -2
    z = []
    for h, rate, seed in ((0.08, 200.0, 31), (0.12, 100.0, 32), (0.12, 200.0, 33), (0.15, 500.0, 34),
                          (0.2, 100.0, 35), (0.2, 200.0, 36)):
        f = _fit("push", h, rate, seed)
        assert f.height_m == pytest.approx(h, rel=0.1)
        z.append((f.height_m - h) / f.height_std_m)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.3 < rms < 2.0, z
    assert max(abs(v) for v in z) < 3.5, z


def test_encoder_scale_from_the_equations_of_motion():
    # encoders reading 10 % high: the scale is found within 1.5 % (1.1 % here) from the robot's own
    # equations of motion (the pushes are rows beyond 3 robust sigma; an RMS sigma left the
    # smaller pushes in and took it 2-5 % low)
    f = _fit("push", 0.12, 200.0, 37, scale=1.1)
    assert f.encoder_scale == pytest.approx(1 / 1.1, rel=0.015)
    assert f.encoder_scale_std > 0


@pytest.mark.parametrize("scenario, h, rate, seed", [("stop", 0.2, 100.0, 43), ("stop", 0.2, 500.0, 44),
                                                     ("push", 0.15, 500.0, 45)])
def test_encoder_scale_unbiased_within_its_standard_error(scenario, h, rate, seed):
    # held-out seeds; the encoders are exact (scale 1). Before: 0.985, 0.989 and 0.992 with
    # sigmas 0.002-0.005 (z -3 to -5): the counts' noise in the smoothed acceleration
    # (errors in variables) and the filter's tilt erring with the acceleration
    f = _fit(scenario, h, rate, seed)
    assert abs(f.encoder_scale - 1.0) < 0.006, f
    assert abs(f.encoder_scale - 1.0) < 3.0 * f.encoder_scale_std, f
    assert f.encoder_scale_std < 0.01, f


def test_encoder_counts_noise_is_taken_out_of_the_fit():
    # a travel read through 1920 counts a turn of 0.04 m wheels, regressed on itself through
    # the scale fit's smoothed derivative: the counts' noise in the regressor pulls the plain
    # coefficient 1.7 % low (errors in variables); with its covariance subtracted it is 1
    import math

    from tiltfusion.tuning.geometry_fit import _encoder_noise, _gauss_kernels, _trimmed_lstsq

    dt, q = 0.01, 2 * math.pi / 1920 * 0.04
    t = np.arange(0, 120, dt)
    trav = 0.003 * np.sin(2 * np.pi * 0.8 * t) + 0.001 * np.sin(2 * np.pi * 2.1 * t + 1) + 0.05 * t
    k0, k1, _ = _gauss_kernels(dt, 0.025)
    counted = np.floor(trav / q) * q
    inner = slice(len(k0), -len(k0))
    A = np.column_stack([np.convolve(np.gradient(counted, t), k1, "same"), np.convolve(counted, k1, "same"),
                         np.ones_like(t), t - t.mean()])[inner]
    y = np.convolve(np.gradient(trav, t), k1, "same")[inner]
    noise = _encoder_noise(q / math.sqrt(12), dt, k0, k1, np.ones(len(y)), np.zeros(len(y)))
    assert _trimmed_lstsq(A, y, 30)[0][0] < 0.99
    assert _trimmed_lstsq(A, y, 30, noise=noise)[0][0] == pytest.approx(1.0, abs=0.004)


def test_gyro_scale_error_is_in_the_scale_standard_error():
    # a gyro reading 2 % high (an MPU-6050 uncalibrated is within 3 %): the balancing sways'
    # tilt is the gyro's, and the scale came out 1.7-2 % high with σ 0.1-0.4 % (z +4 to
    # +22); stated as known to 2 %, the σ carries it
    imu = get_imu("mpu6050", height_m=0.15, rate_hz=200.0, gyro_scale_error=0.02)
    run, d = recorded_balance("stop", imu, seed=46)
    args = (run.t, *d[:, :4].T, model_aided_for(imu, RobotParams(), height_m=0.105))
    f = identify_geometry(*args, dynamics=robot_dynamics("small"), gyro_scale_std=0.02)
    assert f.encoder_scale > 1.01, f  # the bias is there: the σ, not the fit, takes it
    assert abs(f.encoder_scale - 1.0) < 2.0 * f.encoder_scale_std < 0.05, f
    with pytest.raises(ParameterError, match="gyro_scale_std"):
        identify_geometry(*args, dynamics=robot_dynamics("small"), gyro_scale_std=-0.01)


def test_height_and_scale_at_1000_hz_after_a_stop():
    # at 1000 Hz the model-aided filter's tilt drifts 2-3 deg after a stop; taken as h's tilt
    # (and as the anchor of the gyro's integral) it had h refused (σ 0.1 m) and the scale
    # 0.2 % high (z +2.5). Now both fits' tilt is the gyro's integral held to the accelerometer
    f = _fit("stop", 0.2, 1000.0, 47)
    assert f.height_m == pytest.approx(0.2, rel=0.05), f
    assert abs(f.height_m - 0.2) < 3.0 * f.height_std_m < 0.03, f
    assert abs(f.encoder_scale - 1.0) < 0.006, f
