"""The sensor's latency (tiltfusion.estimators.latency, `filter --tilt3d --latency-ms`): readings
that lag the motion by a known delay give the motion at each row's own time once it is
compensated, online (predicted with the gyro) and offline (the smoothed trajectory)."""

import csv

import numpy as np
import pytest

from test_cli import run
from tiltfusion.errors import ParameterError
from tiltfusion.estimators.latency import compensate_latency
from tiltfusion.estimators.tilt3d import Tilt3D
from tiltfusion.io.logs import write_csv
from tiltfusion.sim.imu import ImuMotion, simulate_imu, tilt_error_deg

RATE = 200.0
LAG = 3  # samples: 15 ms, an IMU's low-pass group delay plus a transport delay


def lagged_log(seed, lag=LAG, rate_dps=150.0):
    """A fast-turning simulated log whose readings are those of ``lag`` rows earlier (the
    truth stays at each row's time): what an IMU with a latency of lag / RATE records."""
    m = ImuMotion(rate_dps=rate_dps, sway_mps2=0.5, gyro_bias_dps=(0.3, -0.2, 0.1), gyro_noise_dps_per_sqrt_hz=0.005,
                  acc_noise_mps2_per_sqrt_hz=0.004)
    log = simulate_imu(30, RATE, m, seed=seed)
    idx = np.maximum(np.arange(len(log.t)) - lag, 0)
    log.gyro, log.acc = log.gyro[idx].copy(), log.acc[idx].copy()
    return log


def rmse(est, log):
    e = tilt_error_deg(est.up, log.up)[log.t > 3]
    return float(np.sqrt(np.mean(e ** 2)))


@pytest.mark.parametrize("offline", [False, True])
def test_a_known_latency_compensated_removes_its_error(offline):
    for seed in (5, 6):  # held out: the code was written looking at no log
        log = lagged_log(seed)
        run_ = (lambda: Tilt3D().smooth(log.t, log.gyro, log.acc)) if offline else (
            lambda: Tilt3D().run(log.t, log.gyro, log.acc))
        plain = rmse(run_(), log)
        fixed = rmse(compensate_latency(run_(), log.gyro, LAG / RATE, offline=offline), log)
        half = rmse(compensate_latency(run_(), log.gyro, 0.5 * LAG / RATE, offline=offline), log)
        # the lag's error is ~ rate x latency (150 deg/s x 15 ms ~ 2 deg); compensated, what is
        # left is the filter's own error; half the latency leaves about half of it
        assert fixed < 0.25 * plain, (seed, plain, fixed)
        assert fixed < half < plain, (seed, plain, half, fixed)


def test_offline_interpolates_the_smoothed_trajectory_exactly():
    """Offline, the latency of whole samples gives the smoothed attitude of the later row."""
    log = lagged_log(7)
    est = Tilt3D().smooth(log.t, log.gyro, log.acc)
    q = est.quat.copy()
    compensate_latency(est, log.gyro, 2 / RATE, offline=True)
    same = np.minimum(np.abs(est.quat[:-2] - q[2:]).max(axis=1), np.abs(est.quat[:-2] + q[2:]).max(axis=1))
    assert same.max() < 1e-9
    assert np.all(np.isfinite(est.pitch_roll))


def test_zero_changes_nothing_and_bad_values_are_refused():
    log = lagged_log(8)
    est = Tilt3D().run(log.t, log.gyro, log.acc)
    q = est.quat.copy()
    compensate_latency(est, log.gyro, 0.0, offline=False)
    assert np.array_equal(est.quat, q)
    for bad in (float("nan"), float("inf"), 2.0):
        with pytest.raises(ParameterError, match="latency"):
            compensate_latency(est, log.gyro, bad, offline=True)
    with pytest.raises(ParameterError, match="gyro"):
        compensate_latency(est, log.gyro[:-1], 0.01, offline=True)


def test_rows_before_the_first_tilt_stay_without_an_estimate():
    log = lagged_log(9)
    acc = log.acc.copy()
    acc[:5] = np.nan
    est = compensate_latency(Tilt3D().smooth(log.t, log.gyro, acc), log.gyro, 0.01, offline=True)
    assert np.all(np.isnan(est.up[:5])) and np.all(np.isfinite(est.up[5:]))


def _cols(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    data = np.array(rows[1:], dtype=float)
    return {h: data[:, k] for k, h in enumerate(rows[0])}


def test_cli_latency_ms(tmp_path):
    log = lagged_log(10)
    write_csv(tmp_path / "run.csv", log.as_columns())
    errs = {}
    for smooth in ([], ["--smooth"]):
        for lat in (None, "15"):
            out = tmp_path / "est.csv"
            res = run("filter", tmp_path / "run.csv", "--tilt3d", "--no-tune", *smooth,
                      *(["--latency-ms", lat] if lat else []), "--out", out)
            assert res.returncode == 0, res.stderr
            assert ("latency 15 ms compensated" in res.stderr) == bool(lat), res.stderr
            c = _cols(out)
            e = tilt_error_deg(np.c_[c["up_x"], c["up_y"], c["up_z"]], log.up)[log.t > 3]
            errs[bool(smooth), lat] = float(np.sqrt(np.mean(e ** 2)))
    for smooth in (False, True):
        assert errs[smooth, "15"] < 0.25 * errs[smooth, None], errs
    res = run("filter", tmp_path / "run.csv", "--axis", "y", "--latency-ms", "5", "--out", tmp_path / "x.csv")
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "--latency-ms applies with --tilt3d only" in res.stderr
    assert not (tmp_path / "x.csv").exists()


def test_the_simulator_lags_and_scales_the_readings():
    """ImuMotion(latency_s=...) reads the motion of a latency earlier (whole samples: exactly
    the rows before), gyro_scale multiplies each axis' rate; the truth stays where it was."""
    m = ImuMotion(rate_dps=120.0, sway_mps2=1.0)
    base = simulate_imu(5, RATE, m, seed=3)
    lag = simulate_imu(5, RATE, ImuMotion(rate_dps=120.0, sway_mps2=1.0, latency_s=LAG / RATE), seed=3)
    assert np.array_equal(lag.up, base.up)
    assert np.allclose(lag.gyro[LAG:], base.gyro[:-LAG], atol=1e-9)
    assert np.allclose(lag.acc[LAG:], base.acc[:-LAG], atol=1e-9)
    sc = simulate_imu(5, RATE, ImuMotion(rate_dps=120.0, sway_mps2=1.0, gyro_scale=(0.01, 0.0, -0.02)), seed=3)
    assert np.allclose(sc.gyro, base.gyro * [1.01, 1.0, 0.98], atol=1e-9) and np.array_equal(sc.acc, base.acc)
    with pytest.raises(ParameterError, match="latency_s"):
        ImuMotion(latency_s=-0.001)
    with pytest.raises(ParameterError, match="gyro_scale"):
        ImuMotion(gyro_scale=(0.0, 0.0))
