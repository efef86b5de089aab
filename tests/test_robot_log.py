"""Robot logs with wheel encoders end to end: `filter`, `tune` and `export-c --filter
model-aided` from the command line, and the exported C against the Python filter (gcc)."""

import subprocess

import numpy as np
import pytest
from test_cli import one_error_line, run
from test_export_c import FLOAT32_ONLY, GCC, STRICT

from helpers import recorded_balance
from tiltfusion.estimators.model_aided import ModelAidedTilt
from tiltfusion.sim.robot.imu import get_imu
from tiltfusion.sim.robot.imu_loop import model_aided_for
from tiltfusion.sim.robot.model import RobotParams
from tiltfusion.sim.robot.robot_log import load_model_aided, read_robot_log


def ok(*args):
    """`tiltfusion ARGS` run as a user runs it, that must succeed (its stderr shown if not)."""
    res = run(*args)
    assert res.returncode == 0, res.stderr
    return res


@pytest.fixture(scope="module")
def robot_log(tmp_path_factory):
    """A `stream`-style robot log of the `stop` run (t, gyro, ax, az, wheel) and the truth."""
    run_, d = recorded_balance("stop", get_imu("mpu6050", height_m=0.12), seed=11)
    path = tmp_path_factory.mktemp("robot") / "robot.csv"
    with open(path, "w") as f:
        f.write("t,gyro,ax,az,wheel,temp\n")
        for t, g, ax, az, w in zip(run_.t, *d[:, :4].T):
            f.write(f"{t:.6f},{g:.6f},{ax:.6f},{az:.6f},{w:.8f},25\n")
    return path, run_.t, d


def test_filter_a_robot_log_from_the_cli(robot_log, tmp_path):
    path, t, d = robot_log
    out = tmp_path / "est.csv"
    res = ok("filter", path, "--out", out, "--imu-height", "0.12")
    assert "model-aided" in res.stderr
    est = np.genfromtxt(out, delimiter=",", names=True)
    assert list(est.dtype.names) == ["t", "angle", "rate", "drift", "angle_std", "drift_std", "axle_acc",
                                     "correction"]
    err = est["angle"] - d[:, 4]
    assert np.sqrt(np.mean(err ** 2)) < 0.2
    # the same numbers as the library on the same rows
    log = read_robot_log(path)
    ref = ModelAidedTilt(model_aided_for(get_imu("mpu6050"), RobotParams())).run(log.t, log.gyro, log.ax, log.az,
                                                                                log.enc)
    np.testing.assert_allclose(est["angle"], ref.angle, rtol=1e-9, atol=1e-9)


def test_tune_then_filter_then_export(robot_log, tmp_path):
    path, t, d = robot_log
    prof = tmp_path / "ma.toml"
    res = ok("tune", path, "--out", prof, "--imu-height", "0.084")
    assert "identified h =" in res.stdout
    p = load_model_aided(str(prof))
    assert p.encoder_scale == pytest.approx(1.0, abs=0.03)
    assert p.height_m == pytest.approx(0.12, rel=0.1)  # the log's true height, from 30 % low
    assert 0 < p.height_std_m < 0.03
    out = tmp_path / "est.csv"
    ok("filter", path, "--out", out, "--model-aided", prof)
    err = np.genfromtxt(out, delimiter=",", names=True)["angle"] - d[:, 4]
    assert np.sqrt(np.mean(err ** 2)) < 0.2
    fw = tmp_path / "fw"
    ok("export-c", "--filter", "model-aided", "--model-aided", prof, "--out", fw)
    assert (fw / "tf_model_aided.h").exists() and (fw / "extras" / "tf_log_model_aided.c").exists()


def test_tune_gyro_scale_std_widens_the_sigmas(robot_log, tmp_path):
    """--gyro-scale-std reaches identify_geometry: a less well known gyro, wider σ of h and of the
    encoder scale in the profile written; a value outside [0, 0.5) is one line naming the flag."""
    import tomllib

    path = robot_log[0]
    fits = {}
    for frac in ("0", "0.03"):
        prof = tmp_path / f"ma{frac}.toml"
        ok("tune", path, "--out", prof, "--gyro-scale-std", frac)
        fits[frac] = tomllib.loads(prof.read_text())["geometry_fit"]
    assert fits["0.03"]["encoder_scale"] == fits["0"]["encoder_scale"]  # the estimate is the same, its σ not:
    assert fits["0.03"]["encoder_scale_std"] > 0.9 * 0.03 > 10 * fits["0"]["encoder_scale_std"]  # ~1:1 (docs)
    assert fits["0.03"]["height_std_m"] > fits["0"]["height_std_m"]
    one_error_line(run("tune", path, "--out", tmp_path / "bad.toml", "--gyro-scale-std", "0.7"),
                   "--gyro-scale-std", "[0, 0.5)")
    assert not (tmp_path / "bad.toml").exists()
    plain = tmp_path / "plain.csv"  # no encoder column: the option has nothing to act on
    plain.write_text("t,gyro,incl\n" + "".join(f"{0.02 * i:.2f},0.1,0.5\n" for i in range(50)))
    one_error_line(run("tune", plain, "--out", tmp_path / "p.toml", "--gyro-scale-std", "0.01"),
                   "--gyro-scale-std", "robot log")


@pytest.mark.skipif(GCC is None, reason="needs gcc")
def test_exported_c_matches_python(robot_log, tmp_path):
    from tiltfusion import KalmanParams, get_profile
    from tiltfusion.export.c import export_c

    path, t, d = robot_log
    p = model_aided_for(get_imu("mpu6050"), RobotParams())
    export_c(tmp_path, KalmanParams(), get_profile("paper"), filters=("model-aided",), model_aided_params=p)
    subprocess.run([GCC, *STRICT, *FLOAT32_ONLY, "-c", "tf_model_aided.c", "-o", "core.o"], cwd=tmp_path,
                   check=True, capture_output=True)
    subprocess.run([GCC, *STRICT, "-I.", "extras/tf_log_model_aided.c", "core.o", "-lm", "-o", "lf"], cwd=tmp_path,
                   check=True, capture_output=True)
    log = read_robot_log(path)
    rows = "".join(f"{a!r},{b!r},{c!r},{e!r},{f!r}\n" for a, b, c, e, f in
                   zip(*(x.tolist() for x in (log.t, log.gyro, log.ax, log.az, log.enc))))
    res = subprocess.run([str(tmp_path / "lf")], input="t,gyro,ax,az,enc\n" + rows, capture_output=True, text=True,
                         check=True)
    c = np.array([[float(v) for v in ln.split(",")] for ln in res.stdout.splitlines()[1:]])
    ref = ModelAidedTilt(p).run(log.t, log.gyro, log.ax, log.az, log.enc)
    assert len(c) == len(ref)
    assert np.max(np.abs(c[:, 1] - ref.angle)) < 2e-3  # float32 against float64 over 16 s at 200 Hz
    assert np.max(np.abs(c[:, 2] - ref.rate)) < 2e-3
    assert np.max(np.abs(c[:, 5] - ref.axle_acc_mps2)) < 0.02


@pytest.mark.parametrize("body, words", [
    ("t,gyro,ax,az,wheel\n0,1,0,9.8,0\n0.01,x,0,9.8,0\n", ("robot.csv:3", "column 'gyro'", "'x' is not a number")),
    ("t,gyro,ax,az,wheel\n0,1,0,9.8,0\n0,1,0,9.8,0\n", ("robot.csv:3", "column 't'", "repeats")),
    ("t,gyro,wheel\n0,1,0\n", ("robot.csv:1", "ax, az or incl")),
    ("t,gyro,ax,az,wheel\n0,1,0,9.8,\n", ("robot.csv:2", "column 'wheel'", "empty field")),
])
def test_bad_robot_logs_are_one_line(tmp_path, body, words):
    path = tmp_path / "robot.csv"
    path.write_text(body)
    out = tmp_path / "est.csv"
    res = run("filter", path, "--out", out)
    line = one_error_line(res, *words)
    assert line.startswith("tiltfusion filter: error: ")
    assert not out.exists()


def test_incl_and_travel_columns(robot_log, tmp_path):
    # the same run as t, gyro, incl [deg], x [m]: the axle's travel r (wheel + theta)
    path, t, d = robot_log
    alt = tmp_path / "alt.csv"
    incl = np.degrees(np.arctan2(-d[:, 1], d[:, 2]))
    x = 0.04 * (d[:, 3] + np.radians(d[:, 4]))
    with open(alt, "w") as f:
        f.write("x,incl,gyro,t\n")
        for row in zip(x, incl, d[:, 0], t):
            f.write(",".join(f"{v:.9g}" for v in row) + "\n")
    out = tmp_path / "est.csv"
    res = ok("filter", alt, "--out", out, "--imu-height", "0.12")
    assert "encoder 'x'" in res.stderr and "incl" in res.stderr
    err = np.genfromtxt(out, delimiter=",", names=True)["angle"] - d[:, 4]
    assert np.sqrt(np.mean(err ** 2)) < 0.25
