"""6-axis logs (tiltfusion.io.imu_logs), the adaptive single-axis filter, and `tiltfusion filter`
on 6-axis logs end to end, bad input included."""

import csv
import math

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2
import pytest

from test_cli import one_error_line, run
from tiltfusion import KalmanParams, TiltKalman
from tiltfusion.errors import ParameterError
from tiltfusion.estimators.adaptive import AdaptiveTiltKalman
from tiltfusion.estimators.tilt3d import Tilt3D
from tiltfusion.io.imu_logs import TiltUnwrapper, accel_tilt_deg, disturbance_var_deg2, read_imu_chunks
from tiltfusion.sim.imu import ImuMotion, quat_exp, quat_up, simulate_imu
from tiltfusion.io.logs import write_csv

AXES = "xyz"




def write_imu(path, t, gyro, acc, **extra):
    cols = {"t": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
            "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2], **extra}
    write_csv(path, cols)


def read(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def turned_about(axis, up, angle_deg):
    """Accelerometer rows of a sensor whose axis ``up`` points up at 0 and that is then
    turned by ``angle_deg`` about its axis ``axis`` (at rest: it reads the up vector)."""
    e_up = np.eye(3)[AXES.index(up)]
    e_ax = np.eye(3)[AXES.index(axis)]
    # the sensor's attitude: R0 takes sensor 'up' to earth z, then the turn about the sensor axis
    r0 = np.cross(e_up, [0, 0, 1.0])
    th0 = math.atan2(np.linalg.norm(r0), e_up[2])
    q0 = quat_exp(r0 / np.linalg.norm(r0) * th0) if np.linalg.norm(r0) > 0 else np.array([1.0, 0, 0, 0])
    if e_up[2] < -0.5:
        q0 = np.array([0.0, 1.0, 0, 0])
    from tiltfusion.sim.imu import quat_mul

    q = quat_mul(np.broadcast_to(q0, (len(angle_deg), 4)), quat_exp(np.radians(angle_deg)[:, None] * e_ax))
    return GRAVITY_MPS2 * quat_up(q)


@pytest.mark.parametrize("axis,up", [(a, u) for a in AXES for u in AXES if a != u])
def test_accel_tilt_over_the_full_circle(axis, up):
    angle = np.linspace(-179.0, 179.0, 73)
    got = accel_tilt_deg(turned_about(axis, up, angle), axis, up)
    np.testing.assert_allclose(got, angle, atol=1e-9)


def test_unwrapped_in_chunks_beyond_half_a_turn():
    angle = np.linspace(-400.0, 500.0, 901)
    acc = turned_about("y", "z", angle)
    u = TiltUnwrapper()
    got = np.concatenate([u(accel_tilt_deg(acc[a:b], "y")) for a, b in ((0, 10), (10, 500), (500, 901))])
    np.testing.assert_allclose(got, angle - 360 * round(angle[0] / 360), atol=1e-9)
    with pytest.raises(ParameterError, match="up"):
        accel_tilt_deg(acc, "z", "z")


def test_disturbance_variance():
    assert disturbance_var_deg2(np.array([[0, 0, GRAVITY_MPS2]]))[0] == 0.0
    np.testing.assert_allclose(disturbance_var_deg2(np.array([[0, 0, 2 * GRAVITY_MPS2]])), [math.degrees(1) ** 2])


def test_adaptive_filter_is_tiltkalman_without_gate_and_streams_like_batch(synth):
    t, gyro, incl, _, _ = synth(1500, seed=2, dt=None, missing=0.1)
    for p in (KalmanParams(), KalmanParams.paper(), KalmanParams(gyro_timing="previous")):
        a = TiltKalman(p).run(t, gyro, incl)
        b = AdaptiveTiltKalman(p, chi2_gate=math.inf).run(t, gyro, incl)
        for k in ("angle", "drift", "angle_var", "drift_var", "innovation", "innovation_var"):
            assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    extra = np.random.default_rng(0).uniform(0, 3, len(t))
    b = AdaptiveTiltKalman(KalmanParams.paper()).run(t, gyro, incl, extra_var=extra)
    k = AdaptiveTiltKalman(KalmanParams.paper())
    dt = np.diff(t, prepend=t[0])
    s = np.array([k.update(gyro[i], incl[i], dt[i], extra[i]) for i in range(len(t))])
    assert np.array_equal(s[:, 0], b.angle) and np.array_equal(s[:, 3], b.angle_var)


def accel_axis_log(seed, bumps=True):
    """A robot tilting about y, its accelerometer disturbed by bumps (3-D velocity pulses)."""
    m = ImuMotion(rate_dps=0.0, bumps_per_s=0.5 if bumps else 0.0, bump_mps=0.5, gyro_noise_dps_per_sqrt_hz=0.05,
                  acc_noise_mps2_per_sqrt_hz=0.005, q0=(1, 0, 0, 0))
    log = simulate_imu(60, 200, m, seed=seed)
    rng = np.random.default_rng(seed)
    angle = 20 * np.sin(2 * np.pi * 0.2 * log.t) + 8 * np.sin(2 * np.pi * 0.7 * log.t + 1)
    rate = np.diff(angle, prepend=angle[0]) / np.diff(log.t, prepend=log.t[0] - 1)  # exact over each step
    rot = quat_exp(np.radians(angle)[:, None] * np.array([0, 1.0, 0]))
    up = quat_up(rot)
    # specific force in the sensor frame: gravity plus the bumps of the earth-frame log
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    lin = log.lin_acc
    lin_sensor = np.stack([c * lin[:, 0] - s * lin[:, 2], lin[:, 1], s * lin[:, 0] + c * lin[:, 2]], 1)
    acc = GRAVITY_MPS2 * up + lin_sensor + rng.standard_normal((len(log), 3)) * 0.005 * math.sqrt(200)
    gyro = np.zeros((len(log), 3))
    gyro[:, 1] = rate + 0.5 + rng.standard_normal(len(log)) * 0.05 * math.sqrt(200)
    return log.t, gyro, acc, angle


def test_single_axis_nees_near_one_with_disturbances_fixed_r_many_times_over():
    r = (0.005 * math.sqrt(200) / GRAVITY_MPS2 * 180 / math.pi) ** 2  # the accelerometer's own noise, deg^2
    p = KalmanParams(q_angle=(0.05 ** 2), q_drift=1e-4, r=r)
    for seed in (0, 1):
        t, gyro, acc, angle = accel_axis_log(seed)
        incl = accel_tilt_deg(acc, "y")
        adaptive = AdaptiveTiltKalman(p).run(t, gyro[:, 1], incl, extra_var=disturbance_var_deg2(acc))
        fixed = TiltKalman(p).run(t, gyro[:, 1], incl)
        late = t > 2
        nees_a = np.mean((adaptive.angle - angle)[late] ** 2 / adaptive.angle_var[late])
        nees_f = np.mean((fixed.angle - angle)[late] ** 2 / fixed.angle_var[late])
        assert 0.5 < nees_a < 1.6, nees_a
        assert nees_f > 100, nees_f


@pytest.fixture(scope="module")
def imu_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("imu")
    log = simulate_imu(10, 200, ImuMotion(rate_dps=60, sway_mps2=0.5, gyro_bias_dps=(0.5, -0.3, 0.2),
                                          gyro_noise_dps_per_sqrt_hz=0.01, acc_noise_mps2_per_sqrt_hz=0.002,
                                          q0=(1, 0, 0, 0)), seed=3)
    write_imu(d / "imu.csv", log.t, log.gyro, log.acc)
    return d, log


def test_cli_tilt2d_matches_the_python_api(imu_logs, tmp_path):
    d, log = imu_logs
    res = run("filter", d / "imu.csv", "--tilt2d", "--out", tmp_path / "e.csv", "--chunk-rows", 300,
              "--plot", tmp_path / "e.png")
    assert res.returncode == 0, res.stderr
    header, data = read(tmp_path / "e.csv")
    assert header[:6] == ["t", "pitch", "roll", "up_x", "up_y", "up_z"]
    assert len(data) == len(log)
    # no profile with a [tilt3d] table: it tunes itself on the log first, and says so
    from tiltfusion.tuning.tune3d import read_imu_log, tune_tilt3d

    assert "no [tilt3d] table" in res.stderr and "acc_mag_weight" in res.stderr
    t, g, a, _ = read_imu_log(str(d / "imu.csv"))
    est = Tilt3D(tune_tilt3d(t, g, a).params).run(log.t, log.gyro, log.acc)
    np.testing.assert_allclose(data[:, 3:6], est.up, atol=1e-8)
    np.testing.assert_allclose(data[:, 1], est.pitch, atol=1e-6)
    assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"
    res = run("filter", d / "imu.csv", "--tilt3d", "--smooth", "--no-tune", "--out", tmp_path / "s.csv")
    assert res.returncode == 0 and "smoother" in res.stderr
    _, sm = read(tmp_path / "s.csv")
    np.testing.assert_allclose(sm[:, 3:6], Tilt3D().smooth(log.t, log.gyro, log.acc).up, atol=1e-8)


def test_cli_axis_full_circle_in_g(tmp_path):
    t = np.arange(4001) * 0.005
    angle = 400 * np.sin(2 * np.pi * 0.1 * t)
    acc = turned_about("y", "z", angle) / 9.80665
    gyro = np.zeros((len(t), 3))
    gyro[:, 1] = np.gradient(angle, t)
    write_imu(tmp_path / "y.csv", t, gyro, acc)
    res = run("filter", tmp_path / "y.csv", "--axis", "y", "--acc-unit", "g", "--out", tmp_path / "e.csv")
    assert res.returncode == 0, res.stderr
    header, data = read(tmp_path / "e.csv")
    assert header == ["t", "angle", "rate", "drift", "angle_std", "drift_std"]
    assert np.abs(data[:, 1] - angle).max() < 0.2


def test_cli_bad_acc_predict_repairs_with_a_warning(imu_logs, tmp_path):
    d, log = imu_logs
    acc = log.acc.copy()
    acc[100] = np.nan
    acc[200] = 0.0
    write_imu(tmp_path / "bad.csv", log.t, log.gyro, acc)
    res = run("filter", tmp_path / "bad.csv", "--tilt2d", "--bad-acc", "predict", "--out", tmp_path / "e.csv")
    assert res.returncode == 0, res.stderr
    assert "2 row(s)" in res.stderr and "gyro alone" in res.stderr
    assert len(read(tmp_path / "e.csv")[1]) == len(log)


def _rows(n=400, acc=(0.0, 0.0, GRAVITY_MPS2), gyro=(0.0, 0.0, 0.0)):
    t = np.arange(n) * 0.01
    return t, np.tile(gyro, (n, 1)), np.tile(acc, (n, 1))


def _bad_cases(tmp_path):
    t, g, a = _rows()
    cases = {}
    a0 = a.copy()
    a0[5] = 0.0
    cases["zero"] = ((t, g, a0), ["--tilt2d"], ["bad.csv:7", "reads zero", "--bad-acc predict"])
    an = a.copy()
    an[9, 1] = np.nan
    cases["nan"] = ((t, g, an), ["--axis", "y"], ["bad.csv:11", "column 'ay'", "no reading", "--bad-acc predict"])
    cases["in_g"] = ((t, g, a / GRAVITY_MPS2), ["--tilt2d"], ["looks like it is in g", "--acc-unit g"])
    cases["in_ms2_said_g"] = ((t, g, a), ["--tilt2d", "--acc-unit", "g"], ["--acc-unit m/s2"])
    cases["counts"] = ((t, g, a * 1670), ["--tilt2d"], ["raw counts"])
    cases["counts_small"] = ((t, g, a * 3), ["--tilt2d"], ["neither", "raw counts"])
    # turning about x at 90 deg/s, the gyro written in rad/s
    ang = np.radians(90 * t)
    turn = np.stack([np.zeros_like(t), GRAVITY_MPS2 * np.sin(ang), GRAVITY_MPS2 * np.cos(ang)], 1)
    rad = np.zeros((len(t), 3))
    rad[:, 0] = math.radians(90)
    cases["rad_s"] = ((t, rad, turn), ["--tilt2d"], ["looks like rad/s", "--gyro-unit rad/s"])
    cases["no_mode"] = ((t, g, a), [], ["--axis", "--tilt3d"])
    cases["axis_up"] = ((t, g, a), ["--axis", "z"], ["--up"])
    cases["both"] = ((t, g, a), ["--axis", "x", "--tilt2d"], ["exclude"])
    tb = t.copy()
    tb[20] = tb[19]
    cases["time"] = ((tb, g, a), ["--tilt2d"], ["bad.csv:22", "'t'", "repeats"])
    cases["smooth_axis"] = ((t, g, a), ["--axis", "y", "--smooth"], ["--tilt3d --smooth"])
    # values no MEMS IMU reads, and non-finite ones, in any axis: one line naming file:row: column
    for name, arr, k, v, words in (("gx_1e200", g, 0, 1e200, ["beyond what a MEMS gyro reads", "--bad-gyro skip"]),
                                   ("gy_spike", g, 1, -1e4, ["-10000.0 deg/s", "4000"]),
                                   ("gz_inf", g, 2, np.inf, ["not a finite number"]),
                                   ("gy_nan", g, 1, np.nan, ["nan is not allowed"]),
                                   ("ax_1e200", a, 0, 1e200, ["MEMS accelerometer", "--bad-acc predict"]),
                                   ("az_inf", a, 2, -np.inf, ["not a finite number"])):
        bad = arr.copy()
        bad[30, k] = v
        col = ("g" if arr is g else "a") + "xyz"[k]
        vals = (t, bad, a) if arr is g else (t, g, bad)
        for mode in (["--tilt2d"], ["--axis", "y"]):
            cases[f"{name}{mode[0]}"] = (vals, mode, ["bad.csv:32", f"column '{col}'", *words])
    tl = t.copy()
    tl[-1] = 1e308  # the reader refuses a time stamp beyond +-1e10 s (the estimate could not stay finite)
    cases["t_1e308"] = ((tl, g, a), ["--tilt2d"], ["bad.csv:401", "column 't'", "time stamp 1e+308 s"])
    cases["t_1e308_axis"] = ((tl, g, a), ["--axis", "y"], ["bad.csv:401", "column 't'", "time stamp 1e+308 s"])
    return cases


BAD_VALUES = [f"{n}{m}" for n in ("gx_1e200", "gy_spike", "gz_inf", "gy_nan", "ax_1e200", "az_inf")
              for m in ("--tilt2d", "--axis")]


@pytest.mark.parametrize("case", ["zero", "nan", "in_g", "in_ms2_said_g", "counts", "counts_small", "rad_s",
                                  "no_mode", "axis_up", "both", "time", "smooth_axis", "t_1e308", "t_1e308_axis",
                                  *BAD_VALUES])
def test_cli_bad_input_one_line_no_output(tmp_path, case):
    (t, g, a), args, words = _bad_cases(tmp_path)[case]
    write_imu(tmp_path / "bad.csv", t, g, a)
    out = tmp_path / "e.csv"
    one_error_line(run("filter", tmp_path / "bad.csv", *args, "--out", out), *words)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.csv"]  # no output, no temporary


@pytest.mark.parametrize("mode", [["--tilt2d"], ["--tilt2d", "--smooth"], ["--axis", "x"]])
def test_cli_repairs_wild_values_predicting_through_them(imu_logs, tmp_path, mode):
    """--bad-gyro skip drops a row whose gyro no MEMS part reads (the filter predicts
    through it), --bad-acc predict filters a wild accelerometer row by the gyro alone:
    every estimate finite, close to the clean log's, and a warning line with the counts."""
    d, log = imu_logs
    gyro, acc = log.gyro.copy(), log.acc.copy()
    gyro[150, 0] = 1e200
    gyro[400, 1] = 1e4  # the audit's spike, that left roll 49 deg off
    acc[600, 2] = -1e200
    write_imu(tmp_path / "bad.csv", log.t, gyro, acc)
    res = run("filter", tmp_path / "bad.csv", *mode, "--bad-gyro", "skip", "--bad-acc", "predict",
              "--out", tmp_path / "e.csv")
    assert res.returncode == 0, res.stderr
    assert "2 row(s) whose gyro read beyond +-4000 deg/s (lines 152, 402) were skipped" in res.stderr
    assert "1 row(s) whose accelerometer read nan, zero or beyond +-32 g (lines 602)" in res.stderr
    header, data = read(tmp_path / "e.csv")
    assert np.isfinite(data).all() and len(data) == len(log) - 2
    keep = np.ones(len(log), bool)
    keep[[150, 400]] = False
    np.testing.assert_allclose(data[:, 0], log.t[keep], rtol=0, atol=1e-9)
    assert run("filter", d / "imu.csv", *mode, "--out", tmp_path / "clean.csv").returncode == 0
    _, clean = read(tmp_path / "clean.csv")
    cols = [1, 2] if "--tilt2d" in mode else [1]  # pitch, roll; or the angle
    assert np.abs(data[:, cols] - clean[keep][:, cols]).max() < 0.5


def test_reader_limits_are_parameters(tmp_path):
    from tiltfusion.io.imu_logs import ImuLimits, ImuReport

    t, g, a = _rows(50)
    g[10, 2] = 2500.0  # a +-2000 deg/s part cannot read this
    write_imu(tmp_path / "l.csv", t, g, a)
    assert sum(len(c.t) for c in read_imu_chunks(tmp_path / "l.csv")) == 50
    with pytest.raises(Exception, match="l.csv:12: column 'gz'.*2000 deg/s"):
        list(read_imu_chunks(tmp_path / "l.csv", limits=ImuLimits(gyro_dps=2000)))
    rep = ImuReport(file="l.csv")
    chunks = list(read_imu_chunks(tmp_path / "l.csv", limits=ImuLimits(gyro_dps=2000), bad_gyro="skip",
                                  report=rep, chunk_rows=7))
    lines = np.concatenate([c.lines for c in chunks])
    assert rep.bad_gyro_count == 1 and 12 not in lines and len(lines) == 49 and chunks[1].first_row == 9
    assert "skipped" in rep.warnings()[0]
    one_error_line(run("filter", tmp_path / "l.csv", "--tilt2d", "--gyro-range", 2000, "--out", tmp_path / "e.csv"),
                   "l.csv:12", "'gz'", "2000 deg/s")
    res = run("filter", tmp_path / "l.csv", "--tilt2d", "--gyro-range", 2000, "--bad-gyro", "skip",
              "--out", tmp_path / "e.csv")
    assert res.returncode == 0 and "1 row(s) whose gyro read beyond +-2000 deg/s (lines 12)" in res.stderr


def test_reader_names_missing_columns(tmp_path):
    (tmp_path / "m.csv").write_text("t,gx,gy,gz,ax,ay\n0,0,0,0,0,0\n")
    with pytest.raises(Exception, match="'az'"):
        list(read_imu_chunks(tmp_path / "m.csv"))
    one_error_line(run("filter", tmp_path / "m.csv", "--tilt2d", "--out", tmp_path / "e.csv"), "missing column", "az")


def _gyro_only_up(t, gyro, up0):
    """The up vector carried by the gyro alone from the true first one (no accelerometer)."""
    from tiltfusion.sim.imu import quat_mul

    q = np.empty((len(t), 4))
    # a quaternion whose up is up0: rotate e_z onto up0 (sensor to earth, so the inverse)
    v = np.cross(up0, [0, 0, 1.0])
    ang = math.atan2(np.linalg.norm(v), up0[2])
    q[0] = quat_exp(v / max(np.linalg.norm(v), 1e-12) * ang)
    steps = quat_exp(np.radians(gyro) * np.diff(t, prepend=t[0])[:, None])
    for k in range(1, len(t)):
        q[k] = quat_mul(q[k - 1], steps[k])
    return quat_up(q)


def test_simulate_imu_log_filters_end_to_end(tmp_path):
    """`tiltfusion simulate imu` writes a real sensor's 6-axis log (noise, bias, offsets)
    with truth that `filter --tilt2d` reads; the gyro alone drifts far off on it, so the
    filter's accuracy is the accelerometer fusion's, not the gyro's."""
    from tiltfusion.sim.imu import tilt_error_deg

    log = tmp_path / "imu.csv"
    res = run("simulate", "imu", "--out", log, "--duration", 10, "--seed", 2)
    assert res.returncode == 0, res.stderr
    with open(log) as f:
        rows = list(csv.reader(f))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    col = {h: data[:, k] for k, h in enumerate(header)}
    assert header[:7] == ["t", "gx", "gy", "gz", "ax", "ay", "az"] and "true_pitch" in header
    assert len(data) == 1001
    t = col["t"]
    gyro = np.c_[col["gx"], col["gy"], col["gz"]]
    acc = np.c_[col["ax"], col["ay"], col["az"]]
    up_true = np.c_[col["true_up_x"], col["true_up_y"], col["true_up_z"]]
    # the sensor is real: biased, noisy, quantised, and the body accelerates
    bias = np.c_[col["true_bias_x"], col["true_bias_y"], col["true_bias_z"]]
    assert np.max(np.abs(bias[0])) > 0.5 and np.ptp(bias, axis=0).min() > 0
    assert np.std(np.linalg.norm(acc, axis=1)) > 0.05
    lsb = 2 * 500 / 2 ** 16
    assert np.allclose(gyro / lsb, np.round(gyro / lsb), atol=1e-6)
    res = run("filter", log, "--tilt2d", "--out", tmp_path / "est.csv")
    assert res.returncode == 0, res.stderr
    with open(tmp_path / "est.csv") as f:
        est_rows = list(csv.reader(f))
    est = np.array(est_rows[1:], dtype=float)
    h = est_rows[0]
    up_est = est[:, [h.index("up_x"), h.index("up_y"), h.index("up_z")]]
    settled = t > 2.0
    rms = lambda e: float(np.sqrt(np.mean(e[settled] ** 2)))  # noqa: E731
    filt = rms(tilt_error_deg(up_est, up_true))
    gyro_only = rms(tilt_error_deg(_gyro_only_up(t, gyro, up_true[0]), up_true))
    assert filt < 4.0  # the floor is the accelerometer's zero-g offset (30 mg: ~1.7 deg an axis)
    assert gyro_only > 3 * filt, (gyro_only, filt)
    one_error_line(run("simulate", "imu", "--out", tmp_path / "x.csv", "--duration", -1), "duration")


def test_imu_sensor_preset_noise_offsets_quantisation():
    """The MPU-6050 preset's noise densities, offsets, range and ADC step are in the log."""
    from tiltfusion.sim.imu import get_imu_sensor

    part = get_imu_sensor("MPU-6050")
    m = ImuMotion(rate_dps=0.0, q0=(1, 0, 0, 0), sensor=part)
    log = simulate_imu(100, 200, m, seed=11)
    # white noise: first differences cancel the slow bias; density = std * sqrt(dt)
    dens_g = np.std(np.diff(log.gyro, axis=0), axis=0) / math.sqrt(2) * math.sqrt(1 / 200)
    dens_a = np.std(np.diff(log.acc, axis=0), axis=0) / math.sqrt(2) * math.sqrt(1 / 200)
    assert np.allclose(dens_g, 0.005, rtol=0.08), dens_g
    assert np.allclose(dens_a, 400e-6 * 9.80665, rtol=0.08), dens_a
    # the mean at rest is gravity plus the zero-g offset, and the turn-on bias
    assert np.allclose(log.acc.mean(0), [0, 0, GRAVITY_MPS2] + log.acc_bias, atol=2e-3)
    assert np.allclose(log.gyro.mean(0), log.bias.mean(0), atol=2e-3)
    assert 0.05 < np.max(np.abs(log.acc_bias)) < 2 and np.max(np.abs(log.bias[0])) > 0.2
    # other seeds draw other offsets
    assert not np.allclose(simulate_imu(1, 200, m, seed=12).acc_bias, log.acc_bias)
    # saturation at the selected range, quantisation to its step
    fast = simulate_imu(2, 200, ImuMotion(rate_dps=3000, sensor=get_imu_sensor("mpu6050", 250, 2)), seed=1)
    assert fast.gyro.max() <= 250 and fast.gyro.min() >= -250 and np.isclose(np.abs(fast.gyro).max(), 250, atol=0.01)
    step = 500 / 2 ** 16
    assert np.allclose(fast.gyro / step, np.round(fast.gyro / step), atol=1e-6)
    with pytest.raises(ParameterError, match="range"):
        get_imu_sensor("mpu6050", 300)
    with pytest.raises(ParameterError, match="known: mpu6050"):
        get_imu_sensor("lsm9000")


def test_imu_rest_phases_vibration_one_axis():
    """Rest phases hold the body still (and the velocity stays the integral of the
    acceleration); vibration is on the accelerometer; turn_axes='y' turns about y only."""
    m = ImuMotion(rate_dps=60, sway_mps2=0.8, bumps_per_s=1.0, vibration_mps2=0.5, rest_s=((2.0, 4.0),),
                  turn_axes="y", q0=(1, 0, 0, 0))
    log = simulate_imu(8, 400, m, seed=5)
    still = (log.t >= 2.0) & (log.t <= 4.0)
    assert np.abs(log.gyro[still]).max() < 1e-9 and np.abs(log.lin_acc[still]).max() < 1e-9
    assert np.allclose(log.acc[still], log.acc[still][0], atol=1e-9)  # gravity only, fixed attitude
    assert np.abs(log.gyro[~still][:, 1]).max() > 10 and np.abs(log.gyro[:, [0, 2]]).max() < 1e-9
    # velocity = integral of acceleration: back to ~0 at rest (sway fades, no bump)
    vel = np.cumsum(log.lin_acc * np.diff(log.t, prepend=0)[:, None], axis=0)
    moving = simulate_imu(8, 400, ImuMotion(rate_dps=60, sway_mps2=0.8, turn_axes="y", q0=(1, 0, 0, 0)), seed=5)
    assert np.abs(vel[still]).max() < 0.05
    # the vibration shows in the accelerometer at its frequency
    spec = np.abs(np.fft.rfft(log.acc[log.t > 4.5, 0] - log.acc[log.t > 4.5, 0].mean()))
    f = np.fft.rfftfreq(int((log.t > 4.5).sum()), 1 / 400)
    assert 20 < f[np.argmax(spec * (f > 5))] < 26
    assert len(moving) == len(log)
    with pytest.raises(ParameterError, match="rest_s"):
        ImuMotion(rest_s=((3.0, 1.0),))


@pytest.mark.parametrize("motion,warns", [("free", True), ("axis", False), ("still", False)])
def test_axis_checks_its_premise(tmp_path, motion, warns):
    """--axis on free 3-D motion warns and points to --tilt3d (it used to run past 1000 deg
    without a word); on turns about the axis alone, or at rest, it says nothing."""
    log = tmp_path / "imu.csv"
    assert run("simulate", "imu", "--motion", motion, "--out", log, "--duration", 15, "--seed", 4,
               "--rate", 200).returncode == 0
    res = run("filter", log, "--axis", "y", "--out", tmp_path / "e.csv")
    assert res.returncode == 0, res.stderr
    assert ("does not turn about y alone" in res.stderr and "--tilt3d" in res.stderr) == warns, res.stderr


def test_axis_premise_api_figures():
    """AxisPremise's figures: turns about the vertical (yaw) do not count; a roll does."""
    from tiltfusion.filtering import AxisPremise

    yaw = simulate_imu(20, 200, ImuMotion(rate_dps=80, turn_axes="z", q0=(1, 0, 0, 0)), seed=3)
    p = AxisPremise("y")
    p.add(yaw.t, yaw.gyro, yaw.acc)
    assert p.off_axis_rms_dps < 1e-6 and p.verdict("f") is None
    roll = simulate_imu(20, 200, ImuMotion(rate_dps=40, turn_axes="xy", q0=(1, 0, 0, 0)), seed=3)
    p = AxisPremise("y")
    for k in range(0, len(roll), 997):  # chunk by chunk, as filter reads
        p.add(roll.t[k:k + 997], roll.gyro[k:k + 997], roll.acc[k:k + 997])
    assert p.off_axis_rms_dps > 10 and "use `tilt3d`" in p.verdict("f")
