"""Calibration from simulated static logs: values against the simulator's truth."""

import math

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2
import pytest

from tiltfusion import PRESETS, GyroModel, SensorProfile, simulate
from tiltfusion.tuning.calibrate import CalibrationError, apply_calibration, calibrate

PAPER = PRESETS["paper"]


@pytest.fixture(scope="module")
def cal60():
    log = simulate("static", PAPER, seed=11, duration_s=60)
    return calibrate(log.t, log.gyro, log.incl, PAPER)


def test_noise_levels_within_10_percent(cal60):
    """What is compared (docs/tuning.md): the gyro's per-sample white noise (the simulator's
    noise_std_dps; quantisation adds ~2.5 %) and the inclinometer's stationary noise
    standard deviation (noise_std_deg) with its correlation time (noise_corr_s)."""
    g, i = PAPER.gyro, PAPER.inclinometer
    assert cal60.gyro_noise_std_dps.value == pytest.approx(g.noise_std_dps, rel=0.10)
    assert cal60.incl_noise_std_deg.value == pytest.approx(i.noise_std_deg, rel=0.10)
    assert cal60.incl_corr_s.value == pytest.approx(i.noise_corr_s, rel=0.15)
    # the Allan reading of the gyro's angle random walk is sigma_g * sqrt(Ts)
    assert cal60.allan_gyro.white_density == pytest.approx(g.noise_std_dps * math.sqrt(0.02), rel=0.10)


def test_zero_offsets_and_drift_fit(cal60):
    g = PAPER.gyro
    assert abs(cal60.incl_zero_v.value - PAPER.inclinometer.zero_v) < 4 * cal60.incl_zero_v.std + 1e-4
    assert 0 < cal60.incl_zero_v.std < 1e-3
    d = cal60.drift
    assert not d.constant
    assert d.T_s.value == pytest.approx(g.drift_T_s, rel=0.1)
    assert d.c1_dps.value == pytest.approx(g.drift_c1_dps, abs=0.05)
    assert d.c2_dps.value == pytest.approx(g.drift_c2_dps, abs=0.05)
    assert d.rms_residual_dps == pytest.approx(cal60.gyro_noise_std_dps.value, rel=0.05)
    # the gyro mean at rest is the drift's mean over the log, relative to the datasheet zero
    assert cal60.gyro_offset_dps.value == pytest.approx(float(np.mean(g.drift(np.arange(3000) * 0.02))), abs=0.05)


def test_apply_calibration_sets_profile(cal60):
    prof = apply_calibration(PAPER, cal60)
    assert prof.source == "calibrated"
    assert prof.inclinometer.zero_v == cal60.incl_zero_v.value
    assert prof.gyro.drift_T_s == cal60.drift.T_s.value
    assert prof.gyro.zero_v == PAPER.gyro.zero_v  # the drift model carries the gyro's offset


def test_rate_random_walk_from_allan():
    prof = SensorProfile(name="rw", gyro=GyroModel(drift_rw_dps_per_sqrt_s=0.02, drift_c1_dps=0.0))
    log = simulate("static", prof, seed=2, duration_s=300)
    cal = calibrate(log.t, log.gyro, log.incl, prof)
    assert cal.allan_gyro.resolved_random_walk
    assert cal.allan_gyro.random_walk == pytest.approx(0.02, rel=0.35)


def test_constant_drift_when_no_transient():
    prof = SensorProfile(name="flat", gyro=GyroModel(drift_c1_dps=0.0, drift_c2_dps=2.0))
    log = simulate("static", prof, seed=4, duration_s=30)
    cal = calibrate(log.t, log.gyro, log.incl, prof)
    assert cal.drift.constant and math.isinf(cal.drift.T_s.value)
    assert cal.drift.c2_dps.value == pytest.approx(2.0, abs=0.02)
    assert any("no drift transient" in n for n in cal.notes)


def test_still_part_is_used_and_reported():
    log = simulate("static", PAPER, seed=5, duration_s=40)
    incl = log.incl.copy()
    incl[(log.t > 30) & (log.t < 32)] += 5.0  # someone bumps the robot near the end
    cal = calibrate(log.t, log.gyro, incl, PAPER)
    assert cal.still_to_s < 30.5 and any("motion detected" in n for n in cal.notes)


def test_moving_log_refused():
    log = simulate("dynamic", PAPER, seed=0)
    with pytest.raises(CalibrationError, match="not static.*held still"):
        calibrate(log.t, log.gyro, log.incl, PAPER)


def test_too_short_refused():
    log = simulate("static", PAPER, seed=0, duration_s=3)
    with pytest.raises(CalibrationError, match="too short.*at least 10 s"):
        calibrate(log.t, log.gyro, log.incl, PAPER)


# ---------------------------------------------------------------------------- 6-axis IMUs

from tiltfusion.tuning.calibrate import calibrate_imu  # noqa: E402
from tiltfusion.sim.imu import ImuMotion, get_imu_sensor, simulate_imu  # noqa: E402

FACES = np.vstack([np.eye(3), -np.eye(3)])  # up along +x, +y, +z, -x, -y, -z


def six_face_log(part, seed, seconds=20.0, rate=100.0):
    """The classic calibration: the IMU lying still on each of its six faces in turn, the
    first second of each face spent turning it (gyro and accelerometer shaken). One still
    simulated log gives the sensor's errors (bias continuous over the faces, independent
    noise); gravity is turned onto each face."""
    log = simulate_imu(6 * seconds, rate, ImuMotion(rate_dps=0.0, q0=(1, 0, 0, 0), sensor=part), seed=seed)
    g, a = log.gyro.copy(), log.acc - [0.0, 0.0, GRAVITY_MPS2]
    per = int(seconds * rate)
    for k, up in enumerate(FACES):
        seg = slice(k * per, (k + 1) * per + (1 if k == 5 else 0))
        a[seg] += GRAVITY_MPS2 * up
        shake = slice(k * per, k * per + int(rate))
        tt = log.t[shake] - log.t[k * per]
        g[shake] += 90 * np.sin(2 * np.pi * tt)[:, None]
        a[shake] += 2.0 * np.sin(2 * np.pi * 3 * tt)[:, None]
    return log.t, g, a, log


def test_imu_calibration_one_pose_against_truth():
    """One still pose of a BMI160 (not the part the code was shaped on): gyro bias per axis,
    both noise densities, the offset along gravity only, the Allan N of each axis."""
    part = get_imu_sensor("bmi160")
    log = simulate_imu(120, 200, ImuMotion(rate_dps=0.0, q0=(1, 0, 0, 0), sensor=part), seed=21)
    cal = calibrate_imu(log.t, log.gyro, log.acc)
    for k in range(3):
        b = cal.gyro_bias_dps[k]
        assert abs(b.value - log.bias[:, k].mean()) < 4 * b.std + 1e-4
        assert abs(b.value - log.bias[0, k]) < 0.03  # near the turn-on bias (instability 0.005)
        assert cal.gyro_noise_dps_per_sqrt_hz[k].value == pytest.approx(part.gyro_noise_dps_per_sqrt_hz, rel=0.05)
        assert cal.acc_noise_mps2_per_sqrt_hz[k].value == pytest.approx(part.acc_noise_mps2_per_sqrt_hz, rel=0.05)
        assert cal.allan_gyro[k].white_density == pytest.approx(part.gyro_noise_dps_per_sqrt_hz, rel=0.1)
        assert cal.allan_acc[k].white_density == pytest.approx(part.acc_noise_mps2_per_sqrt_hz, rel=0.1)
    z = cal.acc_bias_mps2[2]
    assert abs(z.value - log.acc_bias[2]) < 3 * z.std and cal.acc_bias_determined == (False, False, True)
    assert math.isnan(cal.acc_bias_mps2[0].value) and any("six faces" in n for n in cal.notes)


def test_imu_calibration_six_faces_sphere_fit():
    """On six faces the accelerometer's three offsets are found, within their sigma; the
    shaking between faces is skipped."""
    part = get_imu_sensor("mpu6050")
    t, g, a, log = six_face_log(part, seed=7)
    cal = calibrate_imu(t, g, a)
    assert len(cal.poses) == 6 and all(cal.acc_bias_determined)
    for k in range(3):
        m = cal.acc_bias_mps2[k]
        assert abs(m.value - log.acc_bias[k]) < 4 * m.std and m.std < 0.01
        assert abs(cal.gyro_bias_dps[k].value - log.bias[:, k].mean()) < 0.01
    assert any("moved" in n for n in cal.notes)


def test_imu_calibration_sigmas_are_honest():
    """NEES of the gyro bias (against the log's mean true bias) and of the six-face
    offsets over held-out seeds: mean z^2 near 1."""
    part = get_imu_sensor("mpu6050")
    zg, za = [], []
    for seed in range(30, 36):
        t, g, a, log = six_face_log(part, seed=seed, seconds=10.0)
        cal = calibrate_imu(t, g, a)
        still = np.concatenate([np.arange(round(p.from_s * 100), round(p.from_s * 100) + p.samples) for p in cal.poses])
        for k in range(3):
            zg.append((cal.gyro_bias_dps[k].value - log.bias[still, k].mean()) / cal.gyro_bias_dps[k].std)
            za.append((cal.acc_bias_mps2[k].value - log.acc_bias[k]) / cal.acc_bias_mps2[k].std)
    print(np.mean(np.square(zg)), np.mean(np.square(za)))
    assert 0.4 < np.mean(np.square(zg)) < 2.0
    assert 0.3 < np.mean(np.square(za)) < 2.0


def test_imu_calibrate_cli_end_to_end(tmp_path):
    """simulate imu --motion still -> calibrate: the profile's [calibration] kind imu, with
    the values printed; a moving log is refused in one line, nothing written."""
    import tomllib

    from test_cli import one_error_line, run

    from tiltfusion.sim.imu import cli_motion
    from tiltfusion.io.logs import write_csv

    log = tmp_path / "still.csv"  # what `simulate imu --motion still --duration 30` writes
    write_csv(log, simulate_imu(30, 100, cli_motion("still", 30), seed=0).as_columns())
    res = run("calibrate", log, "--out", tmp_path / "imu.toml", "--plot", tmp_path / "allan.png")
    assert res.returncode == 0, res.stderr
    assert "gyro bias [deg/s]: x" in res.stdout and "Allan, accelerometer" in res.stdout
    prof = tomllib.loads((tmp_path / "imu.toml").read_text())
    c = prof["calibration"]
    assert c["kind"] == "imu" and set("xyz") <= set(c["gyro_bias_dps"]) and "z" in c["acc_bias_mps2"]
    assert c["tilt3d"]["gyro_noise_dps_per_sqrt_hz"] == pytest.approx(0.005, rel=0.05)
    assert (tmp_path / "allan.png").stat().st_size > 10000
    moving = tmp_path / "moving.csv"
    write_csv(moving, simulate_imu(12, 100, cli_motion("free", 12, rest=False), seed=0).as_columns())
    one_error_line(run("calibrate", moving, "--out", tmp_path / "m.toml"), "not still", "moving.csv")
    assert not (tmp_path / "m.toml").exists()


def test_imu_calibrate_on_a_partial_log(tmp_path):
    """calibrate on what `filter --axis y` reads (t,gy,ax,az): the three columns there are
    calibrated as on the full log (the same values), the others are not written, and one
    line says what was skipped; the Allan plot draws the axes there are."""
    import tomllib

    from test_cli import run

    from tiltfusion.io.logs import write_csv
    from tiltfusion.sim.imu import cli_motion

    cols = simulate_imu(30, 100, cli_motion("still", 30), seed=0).as_columns()
    full, part = tmp_path / "full.csv", tmp_path / "part.csv"
    write_csv(full, cols)
    write_csv(part, {k: cols[k] for k in ("t", "gy", "ax", "az")})
    res = run("calibrate", part, "--out", tmp_path / "part.toml", "--plot", tmp_path / "allan.png")
    assert res.returncode == 0, res.stderr
    skipped = [ln for ln in (res.stdout + res.stderr).splitlines() if "no gx, gz, ay" in ln]
    assert len(skipped) == 1 and "calibrated gy, ax, az only" in skipped[0], res.stdout + res.stderr
    assert "does not use them" not in res.stdout + res.stderr  # the filter's note is not calibrate's
    assert run("calibrate", full, "--out", tmp_path / "full.toml").returncode == 0
    c = tomllib.loads((tmp_path / "part.toml").read_text())["calibration"]
    f = tomllib.loads((tmp_path / "full.toml").read_text())["calibration"]
    assert set(c["gyro_bias_dps"]) & set("xyz") == {"y"} and c["gyro_bias_dps"]["y"] == f["gyro_bias_dps"]["y"]
    assert set(c["acc_noise_mps2_per_sqrt_hz"]) & set("xyz") == {"x", "z"}
    assert c["acc_noise_mps2_per_sqrt_hz"]["z"] == f["acc_noise_mps2_per_sqrt_hz"]["z"]
    assert set(c["allan_gyro"]) == {"y", "unit"} and set(c["allan_acc"]) == {"x", "z", "unit"}
    # z points up in the still log: its offset is still told (|a| over ax, az; ay was ~0)
    assert c["acc_bias_mps2"]["z"] == pytest.approx(f["acc_bias_mps2"]["z"], abs=3 * f["acc_bias_mps2"]["z_std"])
    assert c["tilt3d"]["gyro_noise_dps_per_sqrt_hz"] == pytest.approx(0.005, rel=0.05)
    assert (tmp_path / "allan.png").stat().st_size > 10000
