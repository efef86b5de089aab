"""The whole 6-axis journey from the command line, as a new user with an MPU-6050 takes it:
simulate (or record) -> calibrate a still log -> tune a run -> filter -> stream -> export-c,
with --tilt3d and with --axis; each step uses what the one before wrote."""

import csv
import tomllib

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2
import pytest

from test_cli import run
from tiltfusion.sim.imu import tilt_error_deg


def cols(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    data = np.array(rows[1:], dtype=float)
    return {h: data[:, k] for k, h in enumerate(rows[0])}


class _Res:
    def __init__(self, code, out, err):
        self.returncode, self.stdout, self.stderr = code, out, err


@pytest.fixture
def ok(capsys):
    """Run a command in this process (as `tiltfusion ...`; no interpreter start-up) and
    check it succeeds; returns its exit code, stdout and stderr."""
    from tiltfusion.cli import main

    def go(*args, expect=0):
        capsys.readouterr()
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        assert expect is None or code == expect, err
        return _Res(code, out, err)

    return go


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("journey")
    ok = lambda *a: run(*a)  # noqa: E731  (the CLI in its own process, once)
    ok("simulate", "imu", "--motion", "still", "--duration", 30, "--seed", 32, "--out", d / "still.csv")  # the same part
    ok("simulate", "imu", "--duration", 25, "--seed", 32, "--out", d / "free.csv")
    ok("simulate", "imu", "--motion", "axis", "--duration", 25, "--seed", 33, "--out", d / "axis.csv")
    return d


def test_journey_tilt3d(logs, tmp_path, ok):
    d = logs
    res = ok("calibrate", d / "still.csv", "--out", tmp_path / "cal.toml")
    assert "gyro bias [deg/s]" in res.stdout
    res = ok("tune", d / "free.csv", "--tilt3d", "--profile", tmp_path / "cal.toml", "--out", tmp_path / "imu.toml")
    prof = tomllib.loads((tmp_path / "imu.toml").read_text())
    assert prof["calibration"]["kind"] == "imu" and "tilt3d" in prof and "tilt3d_tuning" in prof  # both kept
    ok("filter", d / "free.csv", "--tilt3d", "--profile", tmp_path / "imu.toml", "--out", tmp_path / "est.csv")
    truth, est = cols(d / "free.csv"), cols(tmp_path / "est.csv")
    up = lambda c, p: np.c_[c[p + "x"], c[p + "y"], c[p + "z"]]  # noqa: E731
    err = tilt_error_deg(up(est, "up_"), up(truth, "true_up_"))
    assert np.sqrt(np.mean(err[truth["t"] > 3] ** 2)) < 3.0  # zero-g offsets of ~1.7 deg an axis are the floor
    ok("stream", "--replay", d / "free.csv", "--tilt3d", "--profile", tmp_path / "imu.toml", "--speed", 0,
       "--no-view", "--no-readout", "--out", tmp_path / "live.csv")
    assert (tmp_path / "live.csv").read_bytes() == (tmp_path / "est.csv").read_bytes()
    res = ok("export-c", "--profile", tmp_path / "imu.toml", "--filter", "tilt3d", "--out", tmp_path / "fw")
    header = (tmp_path / "fw" / "tf_tilt3d.h").read_text()
    g = prof["tilt3d"]["gyro_noise_dps_per_sqrt_hz"]
    assert f"TF_TILT3D_GYRO_NOISE_DPS_PER_SQRT_HZ     {g!r}f" in header and "[tilt3d] table of" in header
    assert g != 0.01  # tuned, not the default


def test_journey_axis(logs, tmp_path, ok):
    d = logs
    res = ok("tune", d / "axis.csv", "--axis", "y", "--out", tmp_path / "axis.toml")
    assert "does not turn about" not in res.stderr
    # the log as a robot with its axle along x and y up would see it (x' = y, y' = z, z' = x)
    rot = tmp_path / "axis_xy.csv"
    with open(d / "axis.csv") as f, open(rot, "w", newline="") as g:
        r, w = csv.reader(f), csv.writer(g)
        head = next(r)
        k = {h: i for i, h in enumerate(head)}
        w.writerow(head[:7])
        for row in r:
            w.writerow([row[0], row[k["gy"]], row[k["gz"]], row[k["gx"]], row[k["ay"]], row[k["az"]], row[k["ax"]]])
    ok("tune", rot, "--axis", "x", "--up", "y", "--out", tmp_path / "xy.toml")
    ok("export-c", "--profile", tmp_path / "xy.toml", "--filter", "tilt", "--out", tmp_path / "fw_xy")
    sketch = (tmp_path / "fw_xy/examples/tiltfusion_tilt_mpu6050/tiltfusion_tilt_mpu6050.ino").read_text()
    assert "#define TILT_AXIS 0" in sketch and "#define UP_AXIS 1" in sketch  # the axes tune --axis tuned for
    prof = tomllib.loads((tmp_path / "axis.toml").read_text())
    q = prof["filter"]["q_angle"]
    ok("filter", d / "axis.csv", "--axis", "y", "--profile", tmp_path / "axis.toml", "--out", tmp_path / "e.csv")
    truth, est = cols(d / "axis.csv"), cols(tmp_path / "e.csv")
    err = (est["angle"] - truth["true_pitch"])[truth["t"] > 3]
    # the accelerometer's zero-g offset along x tilts the reading by -b/g: a constant no
    # log can tell from the tilt (calibrate on six faces measures it); the rest is the filter's
    offset_deg = -np.degrees(truth["true_acc_bias_x"][0] / GRAVITY_MPS2)
    assert abs(err.mean() - offset_deg) < 0.3 and err.std() < 1.0, (err.mean(), offset_deg, err.std())
    ok("stream", "--replay", d / "axis.csv", "--axis", "y", "--profile", tmp_path / "axis.toml", "--speed", 0,
       "--no-view", "--no-readout", "--out", tmp_path / "live.csv")
    assert (tmp_path / "live.csv").read_bytes() == (tmp_path / "e.csv").read_bytes()
    ok("export-c", "--profile", tmp_path / "axis.toml", "--filter", "tilt", "--axis", "y", "--out", tmp_path / "fw")
    assert f"TF_TILT_Q_ANGLE       {q!r}f" in (tmp_path / "fw" / "tf_tilt.h").read_text()
    sketch = (tmp_path / "fw/examples/tiltfusion_tilt_mpu6050/tiltfusion_tilt_mpu6050.ino").read_text()
    assert "#define TILT_AXIS 1" in sketch and "#define UP_AXIS 2" in sketch
    # tuning --axis on free 3-D motion warns, as filter does (the tuning itself may then fail)
    res = ok("tune", d / "free.csv", "--axis", "y", "--out", tmp_path / "bad.toml", expect=None)
    assert "does not turn about y alone" in res.stderr and "--tilt3d" in res.stderr


def test_six_face_calibration_removes_the_zero_g_offset(tmp_path, ok):
    """The offsets a six-face `calibrate` measures are subtracted by `filter` and `stream`
    (--tilt3d and --axis) with that profile: the inclination error, ~1.7 deg an axis from
    the MPU-6050's zero-g offset, falls to a fraction of a degree; stream equals filter."""
    from test_calibration import six_face_log
    from tiltfusion.sim.imu import cli_motion, get_imu_sensor, simulate_imu
    from tiltfusion.io.logs import write_csv

    part = get_imu_sensor("mpu6050")
    t, g, a, _ = six_face_log(part, seed=61)
    write_csv(tmp_path / "faces.csv", {"t": t, "gx": g[:, 0], "gy": g[:, 1], "gz": g[:, 2],
                                       "ax": a[:, 0], "ay": a[:, 1], "az": a[:, 2]})
    ok("calibrate", tmp_path / "faces.csv", "--out", tmp_path / "cal.toml")
    for mode, motion in ((["--tilt3d", "--no-tune"], "free"), (["--axis", "y"], "axis")):
        run_log = simulate_imu(30, 100, cli_motion(motion, 30), seed=61)  # the same part (seed): its offsets
        write_csv(tmp_path / "run.csv", run_log.as_columns())
        late = run_log.t > 3
        errs = []
        for prof in ("paper", tmp_path / "cal.toml"):
            out = tmp_path / "est.csv"
            res = ok("filter", tmp_path / "run.csv", *mode, "--profile", prof, "--out", out)
            assert ("offset" in res.stderr) == (prof != "paper")
            est = cols(out)
            if motion == "free":
                e = tilt_error_deg(np.c_[est["up_x"], est["up_y"], est["up_z"]], run_log.up)
            else:
                e = est["angle"] - run_log.as_columns()["true_pitch"]
            errs.append(float(np.median(np.abs(e[late]))))
        assert errs[1] < 0.3 * errs[0], (mode, errs)
        live = tmp_path / "live.csv"
        ok("stream", "--replay", tmp_path / "run.csv", *mode[:2] if motion == "axis" else mode[:1], "--profile",
           tmp_path / "cal.toml", "--speed", 0, "--no-view", "--no-readout", "--out", live)
        assert live.read_bytes() == out.read_bytes()
        print(mode, errs)
