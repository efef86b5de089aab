"""Tuning the filters of a 6-axis log from the log alone (tiltfusion.tuning.tune3d), the profile's
[tilt3d] table, and the CLI journey tune --tilt3d / --axis -> filter --profile."""

import math
import tomllib

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2
import pytest

from test_cli import run
from test_imu import read, write_imu
from tiltfusion.errors import InputError, ParameterError
from tiltfusion.estimators.tilt3d import Tilt3D, Tilt3DParams
from tiltfusion.sim.imu import ImuMotion, simulate_imu
from tiltfusion.io.robot_profile import Profile, read_profile, tilt3d_params, tilt3d_table, tilt3d_tuning_table, write_profile
from tiltfusion.sensors.models import get_profile
from tiltfusion.tuning.tune3d import quiet_noise, read_imu_log, rest_thresholds, tune_axis, tune_tilt3d

NOISE = dict(gyro_bias_dps=(0.4, -0.3, 0.2), gyro_noise_dps_per_sqrt_hz=0.005, acc_noise_mps2_per_sqrt_hz=0.004,
             gyro_bias_rw_dps_per_sqrt_s=0.0005)


def still_then_moving(seed=0, hz=200):
    """4 s still, then 30 s of motion with bumps (one log, continuous truth)."""
    still = simulate_imu(4, hz, ImuMotion(rate_dps=0, q0=(0.98, 0.1, 0.17, 0.0), **NOISE), seed=seed)
    move = simulate_imu(30, hz, ImuMotion(rate_dps=60, bumps_per_s=0.5, bump_mps=0.5, **NOISE), seed=seed + 1)
    return still, move


@pytest.mark.parametrize("hz", [100, 400])
def test_the_noise_of_the_quietest_second(hz):
    still, move = still_then_moving(hz=hz)
    t = np.concatenate([move.t, move.t[-1] + 1 / hz + still.t])
    g = np.concatenate([move.gyro, still.gyro])
    a = np.concatenate([move.acc, still.acc])
    ng, na, _ = quiet_noise(t, g, a)  # (second differences: a smooth motion is quiet too)
    assert ng == pytest.approx(0.005, rel=0.15) and na == pytest.approx(0.004, rel=0.15)
    r = rest_thresholds(t, g, a)
    assert 0.2 <= r["rest_gyro_dps"] < 2.0 and 0.05 <= r["rest_acc_mps2"] <= 0.5


def test_tune_tilt3d_from_the_log_alone():
    log = simulate_imu(40, 200, ImuMotion(rate_dps=60, bumps_per_s=0.5, bump_mps=0.5, sway_mps2=0.5, **NOISE),
                       seed=5)
    res = tune_tilt3d(log.t, log.gyro, log.acc)
    w = res.estimates["acc_mag_weight"]
    assert w.identified and w.low < w.value < w.high and w.high / w.low < 3
    assert res.loglik >= res.loglik_defaults
    assert res.params.acc_mag_weight == w.value
    assert res.params.gyro_noise_dps_per_sqrt_hz == pytest.approx(0.005, rel=0.3)
    assert res.n == len(log) and res.evaluations > 5
    # more fields: the ones the likelihood cannot pin down say so
    more = tune_tilt3d(log.t, log.gyro, log.acc, fields=("acc_mag_weight", "vel_noise_mps_per_sqrt_hz"))
    assert set(more.estimates) >= {"acc_mag_weight", "vel_noise_mps_per_sqrt_hz"}
    with pytest.raises(ParameterError, match="cannot tune"):
        tune_tilt3d(log.t, log.gyro, log.acc, fields=("gravity_mps2",))
    with pytest.raises(ParameterError, match="at least 5 s"):
        tune_tilt3d(log.t[:100], log.gyro[:100], log.acc[:100])
    with pytest.raises(ParameterError, match=r"gyro and acc \(n, 3\)"):  # Tilt3D's own check
        tune_tilt3d(log.t, log.gyro[:, :2], log.acc)


def test_the_tilt3d_table_round_trips_and_is_checked(tmp_path):
    log = simulate_imu(20, 100, ImuMotion(rate_dps=40, **NOISE), seed=2)
    res = tune_tilt3d(log.t, log.gyro, log.acc)
    prof = Profile(get_profile("paper"), tilt3d=tilt3d_table(res.params), tilt3d_tuning=tilt3d_tuning_table(res, "x.csv"))
    write_profile(prof, tmp_path / "p.toml")
    assert tilt3d_params(tmp_path / "p.toml") == res.params
    back = read_profile(tmp_path / "p.toml")
    assert back.tilt3d_tuning["acc_mag_weight"]["unit"] == "rad^2"
    assert tilt3d_params("paper") is None and tilt3d_params(None) is None
    (tmp_path / "bad.toml").write_text('[tilt3d]\nacc_gate = 13.8\nwobble = 1\n')
    with pytest.raises(InputError, match="unknown key 'wobble'"):
        tilt3d_params(tmp_path / "bad.toml")
    (tmp_path / "neg.toml").write_text('[tilt3d]\nvel_tau_s = -1.0\n')
    with pytest.raises(InputError, match="vel_tau_s"):
        tilt3d_params(tmp_path / "neg.toml")
    (tmp_path / "str.toml").write_text('[tilt3d]\nrest = "yes"\n')
    with pytest.raises(InputError, match="rest"):
        tilt3d_params(tmp_path / "str.toml")


def test_cli_tune_tilt3d_then_filter_with_the_profile(tmp_path):
    still, move = still_then_moving(seed=3)
    t = np.concatenate([still.t, still.t[-1] + 0.005 + move.t])
    g, a = np.concatenate([still.gyro, move.gyro]), np.concatenate([still.acc, move.acc])
    write_imu(tmp_path / "imu.csv", t, g, a)
    res = run("tune", tmp_path / "imu.csv", "--tilt3d", "--out", tmp_path / "robot.toml")
    assert res.returncode == 0, res.stderr
    assert "acc_mag_weight" in res.stdout and "95 % CI" in res.stdout
    table = tomllib.loads((tmp_path / "robot.toml").read_text())
    assert set(table["tilt3d"]) == set(Tilt3DParams().to_dict())
    assert table["tilt3d_tuning"]["method"].startswith("innovation likelihood")
    res = run("filter", tmp_path / "imu.csv", "--tilt3d", "--profile", tmp_path / "robot.toml",
              "--out", tmp_path / "e.csv")
    assert res.returncode == 0 and "tuned on the log" not in res.stderr
    _, data = read(tmp_path / "e.csv")
    t, g, a, _ = read_imu_log(str(tmp_path / "imu.csv"))  # the CSV's rounding moves a rest onset by a sample
    est = Tilt3D(Tilt3DParams(**table["tilt3d"])).run(t, g, a)
    np.testing.assert_allclose(data[:, 3:6], est.up, atol=1e-8)
    # the profile must not overwrite the log
    res = run("tune", tmp_path / "imu.csv", "--tilt3d", "--out", tmp_path / "imu.csv")
    assert res.returncode == 2 and "overwrite the input log" in res.stderr
    res = run("tune", tmp_path / "imu.csv", "--out", tmp_path / "x.toml")
    assert res.returncode == 2 and "--tilt3d" in res.stderr


def test_cli_tune_axis_then_filter_axis(tmp_path):
    rng = np.random.default_rng(4)
    hz = 200
    t = np.arange(60 * hz + 1) / hz
    angle = 15 * np.sin(2 * np.pi * 0.3 * t) + 5 * np.sin(2 * np.pi * 1.1 * t)  # tilt about y, z up [deg]
    rate = np.gradient(angle, t)
    gyro = np.zeros((len(t), 3))
    gyro[:, 1] = rate + 0.7 + 0.005 * math.sqrt(hz) * rng.standard_normal(len(t))
    acc = np.stack([-GRAVITY_MPS2 * np.sin(np.radians(angle)), np.zeros_like(t), GRAVITY_MPS2 * np.cos(np.radians(angle))], 1)
    acc += 0.004 * math.sqrt(hz) * rng.standard_normal(acc.shape)
    write_imu(tmp_path / "y.csv", t, gyro, acc)
    api = tune_axis(*read_imu_log(str(tmp_path / "y.csv"))[:3], "y")  # on what the CLI reads (the CSV rounds)
    res = run("tune", tmp_path / "y.csv", "--axis", "y", "--out", tmp_path / "y.toml")
    assert res.returncode == 0, res.stderr
    table = tomllib.loads((tmp_path / "y.toml").read_text())
    assert table["tuning"]["imu_axis"] == "y"
    assert table["filter"]["r"] == pytest.approx(api.params.r, rel=1e-6)
    res = run("filter", tmp_path / "y.csv", "--axis", "y", "--profile", tmp_path / "y.toml", "--out", tmp_path / "e.csv")
    assert res.returncode == 0, res.stderr
    assert f"r={api.params.r:g}" in res.stderr
    _, data = read(tmp_path / "e.csv")
    assert np.sqrt(np.mean((data[t > 10, 1] - angle[t > 10]) ** 2)) < 0.5


def test_tune_subtracts_the_calibrated_accelerometer_offset(tmp_path, capsys):
    """`tune --tilt3d` and `filter --tilt3d`'s own tuning run on the readings the filter will
    see: less the offset a six-face `calibrate` wrote into the profile. The tuning equals
    tune_tilt3d on the log less that offset, bit for bit, and differs from the raw log's."""
    from test_calibration import six_face_log
    from tiltfusion.cli import main
    from tiltfusion.io.logs import write_csv
    from tiltfusion.sim.imu import cli_motion, get_imu_sensor
    from tiltfusion.tuning.calibrate import imu_acc_offset

    part = get_imu_sensor("mpu6050")
    t, g, a, _ = six_face_log(part, seed=71)
    write_csv(tmp_path / "faces.csv", {"t": t, "gx": g[:, 0], "gy": g[:, 1], "gz": g[:, 2],
                                       "ax": a[:, 0], "ay": a[:, 1], "az": a[:, 2]})
    assert main(["calibrate", str(tmp_path / "faces.csv"), "--out", str(tmp_path / "cal.toml")]) == 0
    off = imu_acc_offset(tmp_path / "cal.toml")
    assert off is not None and np.max(np.abs(off)) > 0.1  # the MPU-6050's zero-g offset, tens of mg
    run_log = simulate_imu(20, 100, cli_motion("free", 20), seed=71)  # the same part (seed): its offsets
    write_csv(tmp_path / "run.csv", run_log.as_columns())
    capsys.readouterr()
    assert main(["tune", str(tmp_path / "run.csv"), "--tilt3d", "--profile", str(tmp_path / "cal.toml"),
                 "--out", str(tmp_path / "imu.toml")]) == 0
    err = capsys.readouterr().err
    assert "offset" in err and "subtracted" in err, err
    got = tilt3d_params(tmp_path / "imu.toml")
    tt, gg, aa, _ = read_imu_log(str(tmp_path / "run.csv"))
    want = tune_tilt3d(tt, gg, aa - off).params
    raw = tune_tilt3d(tt, gg, aa).params
    assert got.acc_mag_weight == pytest.approx(want.acc_mag_weight, rel=1e-9)
    assert got.acc_mag_weight != pytest.approx(raw.acc_mag_weight, rel=1e-3)
    # filter --tilt3d without a [tilt3d] table tunes itself on the same readings
    assert main(["filter", str(tmp_path / "run.csv"), "--tilt3d", "--profile", str(tmp_path / "cal.toml"),
                 "--out", str(tmp_path / "est.csv")]) == 0
    err = capsys.readouterr().err
    assert f"acc_mag_weight = {want.acc_mag_weight:.4g}" in err, err


def test_a_short_calm_log_s_nis_below_one_is_explained_as_the_direction_floor():
    # `filter --tilt3d` on a 20-s `simulate imu` log printed "NIS per dof 0.22" with no word:
    # the direction's variance (acc_tilt_noise, not tuned) is a floor for the body's
    # accelerations, ~20x the accelerometer's white noise, so a calm log's NIS sits below 1
    from tiltfusion.sim.imu import cli_motion
    from tiltfusion.tuning.tune3d import summary

    log = simulate_imu(20, 100, cli_motion("free", 20), seed=0)
    res = tune_tilt3d(log.t, log.gyro, log.acc)
    assert res.nis_mean < 0.5
    white = math.degrees(res.params.acc_noise_mps2_per_sqrt_hz / GRAVITY_MPS2)
    assert res.params.acc_tilt_noise_deg_per_sqrt_hz / white > 10
    line = summary(res)[0]
    assert "below 1: acc_tilt_noise" in line and "x the accelerometer's noise" in line
