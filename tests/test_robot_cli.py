"""`tiltfusion balance` end to end, in a subprocess, as a user runs it."""

import json

import pytest
from PIL import Image

import test_cli


def run(*args, cwd=None):
    return test_cli.run("balance", *args, cwd=cwd)


def one_error_line(res, *words):
    line = test_cli.one_error_line(res, *words)
    assert line.startswith("tiltfusion balance: error: "), line
    return line


@pytest.fixture(scope="module")
def stand(tmp_path_factory):
    out = tmp_path_factory.mktemp("balance") / "out"
    res = run("--scenario", "stand", "--out", out)
    assert res.returncode == 0, res.stderr
    return out, res


def test_balance_writes_metrics_table_plots_and_gif(stand):
    out, res = stand
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics) == ["stand"]
    assert list(metrics["stand"]) == ["kalman", "complementary", "inclinometer", "gyro"]
    for est, m in metrics["stand"].items():
        assert isinstance(m["survived"], bool), est
        for key in ("time_up_s", "rms_tilt_deg", "rms_wheel_travel_m", "peak_voltage_v"):
            assert isinstance(m[key], float), (est, key)
        assert m["largest_push_survived_ns"] is None
    assert metrics["stand"]["kalman"]["survived"] is True
    assert metrics["stand"]["inclinometer"]["survived"] is False
    settings = json.loads((out / "settings.json").read_text())
    assert settings["settings"]["controller"] == "lqr" and "rms_tilt_deg" in settings["definitions"]
    for name in ("table.md", "robot.toml", "balance_stand.png", "balance_stand.gif"):
        assert (out / name).stat().st_size > 0, name
        assert f"wrote {out / name}" in res.stdout
    with Image.open(out / "balance_stand.png") as im:
        assert im.size[0] >= 800
    with Image.open(out / "balance_stand.gif") as im:
        assert im.n_frames > 50
    # the table on stdout, the progress on stderr, nothing left half-written
    assert "| stand    | kalman" in res.stdout and "kept the robot up in 1 of 1" in res.stdout
    assert "stand: kalman + lqr: stayed up" in res.stderr
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_the_written_robot_file_runs_again_with_pid(stand, tmp_path):
    out, _ = stand
    res = run("--scenario", "dropout", "--estimator", "kalman,gyro", "--controller", "pid",
              "--robot", out / "robot.toml", "--animate", "none", "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert list(metrics["dropout"]) == ["kalman", "gyro"]
    assert metrics["dropout"]["kalman"]["survived"] is True
    assert not (tmp_path / "balance_dropout.gif").exists()


@pytest.mark.parametrize("args, words", [
    (("--estimator", "kalmann"), ("unknown estimator 'kalmann'", "kalman, complementary")),
    (("--scenario", "sit"), ("unknown scenario 'sit'", "stand, push")),
    (("--controller", "mpc"), ("unknown controller 'mpc'", "lqr, pid")),
    (("--robot", "huge"), ("unknown robot preset 'huge'",)),
    (("--sensors", "cheap"), ("unknown sensor preset 'cheap'",)),
    (("--scenario", "stand", "--animate", "push"), ("cannot animate scenario 'push'",)),
])
def test_unknown_names_are_one_line_and_exit_2(args, words, tmp_path):
    one_error_line(run(*args, "--out", tmp_path / "o"), *words)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("body, words", [
    ("[robot]\nbody_mass_kg = -1.0\n", ("bad.toml", "body_mass_kg must be > 0")),
    ("[robot]\nwheel_radius_m = 0\n", ("bad.toml", "wheel_radius_m must be > 0")),
    ("[robot]\n[lqr]\ntilt_deg = -3\n", ("bad.toml", "tilt_deg must be a positive number")),
    ("[robot]\n[pid]\ntilt_kd_v_per_dps = 0.0\n", ("bad.toml", "[pid]", "unstable controller gains")),
])
def test_impossible_robots_and_unstable_gains_are_one_line(body, words, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(body)
    one_error_line(run("--robot", bad, "--controller", "pid" if "[pid]" in body else "lqr", "--out", tmp_path / "o"),
                   *words)


def test_balance_on_the_mems_imu(tmp_path):
    out = tmp_path / "imu"
    res = run("--sensors", "mpu6050", "--imu-height", "0.12", "--scenario", "stop",
              "--estimator", "model-aided,adaptive,perfect", "--animate", "none", "--out", out)
    assert res.returncode == 0, res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    per = metrics["stop"]
    assert list(per) == ["model-aided", "adaptive", "perfect"]
    for m in per.values():
        for key in ("rms_tilt_error_deg", "peak_tilt_error_deg"):
            assert isinstance(m[key], float)
    assert per["perfect"]["rms_tilt_error_deg"] == 0.0
    assert per["model-aided"]["rms_tilt_error_deg"] < 0.5 * per["adaptive"]["rms_tilt_error_deg"]
    settings = json.loads((out / "settings.json").read_text())["settings"]
    assert settings["control_period_s"] == pytest.approx(0.005) and settings["imu"]["height_m"] == 0.12
    assert "RMS tilt error [deg]" in res.stdout and (out / "balance_stop.png").exists()


@pytest.mark.parametrize("args, words", [
    (("--sensors", "mpu6050", "--estimator", "vqf"), ("unknown estimator 'vqf'", "on an IMU", "model-aided")),
    (("--estimator", "tilt3d"), ("unknown estimator 'tilt3d'", "need --sensors mpu6050")),  # model-aided is offered
    (("--imu-height", "0.1"), ("needs a MEMS IMU",)),
    (("--sensors", "mpu6050", "--imu-height", "-1"), ("height_m",)),
])
def test_balance_imu_mistakes_are_one_line(tmp_path, args, words):
    res = run(*args, "--scenario", "stand", "--out", tmp_path / "x")
    one_error_line(res, *words)
    assert not (tmp_path / "x" / "metrics.json").exists()
