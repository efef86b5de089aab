"""The 3-D tilt filter (tiltfusion.estimators.tilt3d) on synthetic IMU data with exact truth."""

import math

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2
import pytest

from tiltfusion.errors import ParameterError
from tiltfusion.estimators.tilt3d import Tilt3D, Tilt3DParams, pitch_roll_deg
from tiltfusion.sim.imu import ImuMotion, quat_exp, quat_mul, quat_up, simulate_imu, tilt_error_deg

NOISY = ImuMotion(rate_dps=60, gyro_bias_dps=(0.5, -0.3, 0.2), gyro_noise_dps_per_sqrt_hz=0.01,
                  acc_noise_mps2_per_sqrt_hz=0.002, gyro_bias_rw_dps_per_sqrt_s=0.001)
# the classic direction-only filter (no velocity model) with the accelerometer's true noise:
# where the adaptive weight carries the whole burden of the body's accelerations
MEKF = dict(vel_noise_mps_per_sqrt_hz=math.inf, acc_tilt_noise_deg_per_sqrt_hz=0.012)


def tilt_error_vec(est_quat, true_quat):
    """Rotation (earth x, y) [rad] taking the estimate onto the truth."""
    dq = quat_mul(true_quat, est_quat * np.array([1, -1, -1, -1]))
    dq *= np.sign(dq[:, :1])
    sn = np.linalg.norm(dq[:, 1:], axis=1)
    f = np.where(sn > 1e-15, 2 * np.arctan2(sn, dq[:, 0]) / np.maximum(sn, 1e-300), 2.0)
    return dq[:, 1:3] * f[:, None]


def nees(est, log, skip_s=2.0):
    """Mean normalised estimation error squared of the tilt, per degree of freedom."""
    d = tilt_error_vec(est.quat, log.quat)
    c = est.tilt_cov_rad2  # [rad^2], as d
    det = c[:, 0] * c[:, 2] - c[:, 1] ** 2
    val = (d[:, 0] ** 2 * c[:, 2] - 2 * d[:, 0] * d[:, 1] * c[:, 1] + d[:, 1] ** 2 * c[:, 0]) / det / 2
    return float(val[log.t > skip_s].mean())


@pytest.mark.parametrize("q0", [None, (0.0, 1.0, 0.0, 0.0), (0.0, 0.6, 0.8, 0.0), (0.3, 0.0, 0.0, 0.95)])
def test_exact_for_any_rotation_large_angles_upside_down_irregular_dt(q0):
    log = simulate_imu(20, 200, ImuMotion(rate_dps=300, jitter=0.4, q0=q0), seed=1)
    assert np.ptp(log.up[:, 2]) > 0.9  # far round (and the q0 of a half turn starts upside down)
    est = Tilt3D().run(log.t, log.gyro, log.acc)
    assert tilt_error_deg(est.up, log.up).max() < 1e-8
    np.testing.assert_allclose(est.up, quat_up(est.quat), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(est.up, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(est.pitch_roll, pitch_roll_deg(log.up), atol=1e-6)


def test_streaming_equals_batch_bit_for_bit_and_chunks():
    log = simulate_imu(8, 250, ImuMotion(rate_dps=80, sway_mps2=1.0, bumps_per_s=1.0, jitter=0.3,
                                         gyro_bias_dps=(1, -2, 0.5), gyro_noise_dps_per_sqrt_hz=0.01,
                                         acc_noise_mps2_per_sqrt_hz=0.002), seed=2)
    log.acc[50] = np.nan
    log.acc[60] = 0.0
    log.gyro[:400] = log.gyro[:400] * 0.01 + np.array([1, -2, 0.5])  # a still start: the rest detector acts
    log.acc[:400] = log.acc[0]
    est = Tilt3D().run(log.t, log.gyro, log.acc)
    assert est.at_rest.any()
    f = Tilt3D()
    dt = np.diff(log.t, prepend=log.t[0])
    s = np.array([f.update(*log.gyro[i], *log.acc[i], dt[i])[:14] for i in range(len(log))])
    assert np.array_equal(s[:, 5:9], est.quat)
    assert np.array_equal(s[:, 2:5], est.up)
    assert np.array_equal(s[:, 0:2], est.pitch_roll)
    assert np.array_equal(s[:, 9:12], est.bias)
    r2d = 180 / math.pi
    assert np.array_equal(s[:, 12], (est.tilt_cov_rad2[:, 0] + est.tilt_cov_rad2[:, 2] + est.tilt_extra_rad2) * r2d * r2d)
    g = Tilt3D()
    parts = [g.run(log.t[a:b], log.gyro[a:b], log.acc[a:b]) for a, b in ((0, 1), (1, 333), (333, len(log)))]
    assert np.array_equal(np.concatenate([p.quat for p in parts]), est.quat)
    np.testing.assert_array_equal(g.P, f.P)
    assert f.tilt_extra == est.tilt_extra_rad2[-1] and est.tilt_extra[-1] == est.tilt_extra_rad2[-1] * r2d * r2d


def test_bias_converges_in_motion():
    log = simulate_imu(60, 200, NOISY, seed=3)
    est = Tilt3D(rest=False).run(log.t, log.gyro, log.acc)
    late = log.t > 40
    assert np.abs(est.bias[late] - log.bias[late]).max() < 0.08
    assert np.sqrt(np.mean(tilt_error_deg(est.up, log.up)[late] ** 2)) < 0.15


def test_rest_detection_learns_the_bias_of_every_axis():
    m = ImuMotion(rate_dps=0.0, gyro_bias_dps=(0.5, -0.4, 0.3), gyro_noise_dps_per_sqrt_hz=0.01,
                  acc_noise_mps2_per_sqrt_hz=0.002, q0=(1, 0, 0, 0))
    log = simulate_imu(8, 200, m, seed=4)
    on = Tilt3D().run(log.t, log.gyro, log.acc)
    off = Tilt3D(rest=False).run(log.t, log.gyro, log.acc)
    assert on.at_rest[-1] and not off.at_rest.any()
    np.testing.assert_allclose(on.bias[-1], [0.5, -0.4, 0.3], atol=0.02)
    assert abs(off.bias[-1, 2]) < 0.05  # about the up axis, gravity cannot tell
    assert on.bias_std[-1, 2] < 0.1 * off.bias_std[-1, 2]


def test_sampling_rate_does_not_change_the_tuning():
    errs = []
    for rate in (100, 400):
        log = simulate_imu(40, rate, NOISY, seed=5)
        est = Tilt3D().run(log.t, log.gyro, log.acc)
        errs.append(np.sqrt(np.mean(tilt_error_deg(est.up, log.up)[log.t > 10] ** 2)))
    assert max(errs) < 2.0 * min(errs)


def test_nees_near_one_with_disturbances_where_fixed_r_understates_many_times():
    m = ImuMotion(rate_dps=60, bumps_per_s=0.5, bump_mps=0.5, gyro_bias_dps=(0.5, -0.3, 0.2),
                  gyro_noise_dps_per_sqrt_hz=0.01, acc_noise_mps2_per_sqrt_hz=0.002)
    for seed in (0, 1):
        log = simulate_imu(60, 200, m, seed=seed)
        adaptive = Tilt3D(Tilt3DParams(**MEKF)).run(log.t, log.gyro, log.acc)
        fixed = Tilt3D(Tilt3DParams.fixed_r(**MEKF)).run(log.t, log.gyro, log.acc)
        assert 0.4 < nees(adaptive, log) < 2.0
        assert nees(fixed, log) > 100
        e_a = np.sqrt(np.mean(tilt_error_deg(adaptive.up, log.up) ** 2))
        e_f = np.sqrt(np.mean(tilt_error_deg(fixed.up, log.up) ** 2))
        assert e_a < 0.1 * e_f  # nor does it follow the bumps


def test_consistent_without_disturbances():
    log = simulate_imu(60, 200, NOISY, seed=6)
    assert 0.4 < nees(Tilt3D(Tilt3DParams(**MEKF)).run(log.t, log.gyro, log.acc), log) < 2.0


def test_smoother_exact_and_better_than_the_filter():
    log = simulate_imu(10, 200, ImuMotion(rate_dps=200, jitter=0.2, q0=(0, 1, 0, 0)), seed=7)
    s = Tilt3D().smooth(log.t, log.gyro, log.acc)
    assert tilt_error_deg(s.up, log.up).max() < 1e-7
    log = simulate_imu(40, 200, ImuMotion(rate_dps=60, sway_mps2=0.5, gyro_bias_dps=(0.5, -0.3, 0.2),
                                          gyro_noise_dps_per_sqrt_hz=0.02, acc_noise_mps2_per_sqrt_hz=0.01),
                       seed=8)
    f = Tilt3D().run(log.t, log.gyro, log.acc)
    s = Tilt3D().smooth(log.t, log.gyro, log.acc)
    rms = [np.sqrt(np.mean(tilt_error_deg(e.up, log.up) ** 2)) for e in (f, s)]
    assert rms[1] < 0.7 * rms[0]
    assert np.all(s.tilt_std <= f.tilt_std + 1e-12)
    assert s.P.shape == (len(log), 7, 7)
    np.testing.assert_allclose(s.P[:, 0, 0], s.tilt_cov_rad2[:, 0])  # P in rad, tilt_cov in deg^2
    np.testing.assert_allclose(s.tilt_cov[:, 0], s.tilt_cov_rad2[:, 0] * (180 / math.pi) ** 2)


def test_no_accelerometer_first_rows_and_full_cov():
    log = simulate_imu(2, 100, ImuMotion(rate_dps=30), seed=9)
    log.acc[:5] = np.nan
    est = Tilt3D().run(log.t, log.gyro, log.acc, full_cov=True)
    assert np.isnan(est.up[:5]).all() and np.isfinite(est.up[5:]).all()
    assert est.P.shape == (len(log), 7, 7)
    with pytest.raises(ParameterError, match="full covariance"):
        _ = Tilt3D().run(log.t, log.gyro, log.acc).P


@pytest.mark.parametrize("kwargs", [dict(gyro_noise_dps_per_sqrt_hz=0), dict(vel_tau_s=-1), dict(acc_gate=0),
                                    dict(rest="yes"), dict(acc_mag_weight=math.nan), dict(gravity_mps2=math.inf)])
def test_bad_parameters(kwargs):
    with pytest.raises(ParameterError):
        Tilt3DParams(**kwargs)


@pytest.mark.parametrize("t, bad", [([0, 1, 1], 2), ([0, 1, 0.5], 2), ([math.nan, 1, 2], 0), ([0, math.nan, 2], 1)])
def test_time_stamps_must_increase(t, bad):
    # the batch loop's rule is the kernels' shared next_dt (estimators/base.py): a repeat, a step
    # back, a nan first or later stamp are each refused at their row, the state left as it was
    f = Tilt3D()
    with pytest.raises(ParameterError, match=rf"increase: t\[{bad}\]"):
        f.run(t, np.zeros((3, 3)), np.tile([0, 0, GRAVITY_MPS2], (3, 1)))
    assert np.array_equal(f.P, Tilt3D().P, equal_nan=True)


def test_update_refuses_a_zero_step():
    f = Tilt3D()
    f.update(0, 0, 0, 0, 0, GRAVITY_MPS2, 0.0)
    with pytest.raises(ParameterError, match="dt"):
        f.update(0, 0, 0, 0, 0, GRAVITY_MPS2, 0.0)


def steady_turn(rate_dps, axis, sway_deg, seconds=60.0, hz=100.0, bias=(0.3, -0.2, 0.4), still_s=0.0, seed=0):
    """A level sensor turning steadily about sensor axis ``axis`` (after ``still_s`` still),
    optionally swaying +-sway_deg at 0.25 Hz about the next axis; MPU-6050-like noise."""
    rng = np.random.default_rng(seed)
    n = int(seconds * hz) + 1
    t = np.arange(n) / hz
    w = np.zeros((n, 3))
    w[:, axis] = np.where(t >= still_s, rate_dps, 0.0)
    if sway_deg:
        w[:, (axis + 1) % 3] += sway_deg * 2 * math.pi * 0.25 * np.cos(2 * math.pi * 0.25 * t)
    q = np.empty((n, 4))
    q[0] = (1, 0, 0, 0)
    steps = quat_exp(np.radians(w[1:]) / hz)
    for i in range(1, n):
        q[i] = quat_mul(q[i - 1], steps[i - 1])
    up = quat_up(q)
    gyro = w + np.array(bias) + 0.005 * math.sqrt(hz) * rng.standard_normal((n, 3))
    acc = GRAVITY_MPS2 * up + 0.004 * math.sqrt(hz) * rng.standard_normal((n, 3))
    return t, gyro, acc, up, np.array(bias)


@pytest.mark.parametrize("sway", [0.0, 30.0])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_steady_turn_is_not_rest(axis, sway):
    """Issue 10: rest = small rate AND small change. The old detector (small change only)
    took a 20 deg/s turn about the vertical for rest and learnt it as bias."""
    p = Tilt3DParams()
    for rate in (1, 5, 20, 50, 200):
        t, gyro, acc, up, bias = steady_turn(rate, axis, sway, seed=rate)
        est = Tilt3D().run(t, gyro, acc)
        late = t > 30
        err = np.abs(est.bias[-1] - bias)
        assert np.sqrt(np.mean(tilt_error_deg(est.up, up)[late] ** 2)) < 0.5, rate
        assert np.all(np.abs(est.bias) <= p.bias_max_dps + 0.5), rate  # a rest never moves it further
        if axis == 2 and not sway:
            # level and turning about the vertical: no sensor sees the z bias. Rest must not
            # fire on a turn faster than the plausible bias range, and the error stays within sigma
            # (a turn slower than that range is a still gyro's bias to any detector: the test below)
            assert err[:2].max() < 0.5, rate
            if rate > p.bias_max_dps:
                assert not est.at_rest.any(), rate
                assert err[2] < 3 * est.bias_std[-1, 2], rate
        else:
            assert not est.at_rest.any(), rate
            assert err.max() < 0.5, rate


def test_a_slow_turn_after_rest_is_not_rest():
    """1 deg/s about the vertical from a cold start is what a still gyro with that bias
    reads (nothing can tell them apart); after a rest has taught the bias it is a turn."""
    t, gyro, acc, up, bias = steady_turn(1.0, 2, 0.0, still_s=5.0)
    est = Tilt3D().run(t, gyro, acc)
    assert est.at_rest[(t > 2) & (t < 5)].all() and not est.at_rest[t > 7].any()
    # the low-pass needs ~0.5 s to see the turn: the rest takes ~0.15 deg/s of it
    np.testing.assert_allclose(est.bias[-1], bias, atol=0.25)


def test_the_state_stays_finite_whatever_comes_in():
    log = simulate_imu(6, 100, NOISY, seed=12)
    g, a, t = log.gyro.copy(), log.acc.copy(), log.t.copy()
    g[100] = (1e200, 0, 0)
    g[150, 1] = np.nan
    g[160, 2] = -np.inf
    g[170] = 1e308
    a[200] = (1e200, 1e200, 0)
    a[210] = -np.inf
    a[220] = 1e-320
    t[-1] = 1e308  # a gap so long that the covariance overflows
    est = Tilt3D().run(t, g, a)
    assert np.isfinite(est.quat).all() and np.isfinite(est.tilt_cov).all() and np.isfinite(est.bias).all()
    # the steps that would have made it non-finite are dropped, their rows say so (nan up)
    dropped = {100, 150, 160, 170, len(t) - 1}
    assert set(np.flatnonzero(~np.isfinite(est.up).all(axis=1))) == dropped
    f = Tilt3D()
    dt = np.diff(t, prepend=t[0])
    for i in range(len(t)):
        s = f.update(*g[i], *a[i], float(dt[i]))
        assert all(math.isfinite(v) for v in s[5:13]), i
        assert math.isfinite(s.pitch) == (i not in dropped), i
    f.update(0, 0, 0, 0, 0, GRAVITY_MPS2, 1e154)
    f.update(1e300, 1e300, 1e300, 1e300, 1e300, 1e300, 1e-300)
    assert np.isfinite(f.P).all() and np.isfinite(f._get_state()).all()
    # it still filters: the tilt follows the rest of the log
    # and it kept filtering: a dropped step loses its turn (0.6 deg here), the accelerometer
    # brings it back
    err = tilt_error_deg(est.up, log.up)
    assert np.nanmax(err) < 3.0 and np.sqrt(np.mean(err[300:-1] ** 2)) < 0.5


SENSOR = dict(gyro_bias_dps=(0.5, -0.3, 0.2), gyro_noise_dps_per_sqrt_hz=0.005, acc_noise_mps2_per_sqrt_hz=0.004,
              gyro_bias_rw_dps_per_sqrt_s=0.0005)
CONDITIONS = {"still": ImuMotion(rate_dps=0, q0=(0.98, 0.1, 0.17, 0.0), **SENSOR),
              "moving": ImuMotion(rate_dps=60, sway_mps2=0.5, **SENSOR),
              "bumped": ImuMotion(rate_dps=60, bumps_per_s=0.5, bump_mps=0.5, **SENSOR),
              "vibrating": ImuMotion(rate_dps=30, **SENSOR)}


def real_sensor_log(name, seed, seconds=40):
    """A simulated log with what a real MEMS part adds beyond noise and gyro bias: the
    residual accelerometer bias and gyro scale factor of Tilt3DParams' defaults (1 sigma per
    axis, random signs), and for "vibrating" a 25 Hz, 3 m/s^2 vibration."""
    log = simulate_imu(seconds, 200, CONDITIONS[name], seed=seed)
    rng = np.random.default_rng(1000 + seed)
    p = Tilt3DParams()
    if name == "vibrating":
        d = rng.standard_normal(3)
        log.acc += 3.0 * np.sin(2 * np.pi * 25 * log.t)[:, None] * d / np.linalg.norm(d)
    log.acc += p.acc_bias_mps2 * rng.choice([-1.0, 1.0], 3)
    log.gyro += p.gyro_scale_std * rng.choice([-1.0, 1.0], 3) * (log.gyro - log.bias)
    return log


def tilt_nees(est, log, skip_s=5.0):
    """Mean squared tilt-error angle over the mean tilt_std^2 (the expected squared angle)."""
    k = log.t > skip_s
    return float(np.mean(tilt_error_deg(est.up, log.up)[k] ** 2) / np.mean(est.tilt_std[k] ** 2))


@pytest.mark.parametrize("name", list(CONDITIONS))
def test_tilt_std_is_honest_with_the_defaults_and_tuned(name):
    from tiltfusion.tuning.tune3d import tune_tilt3d

    seeds = range(6)
    logs = [real_sensor_log(name, s) for s in seeds]
    d = np.mean([tilt_nees(Tilt3D().run(g.t, g.gyro, g.acc), g) for g in logs])
    t = np.mean([tilt_nees(Tilt3D(tune_tilt3d(g.t, g.gyro, g.acc).params).run(g.t, g.gyro, g.acc), g)
                 for g in logs])
    # (without the errors it does not estimate in tilt_std, NEES is 23-58 here)
    assert 0.7 < d < 1.4, d
    assert 0.7 < t < 1.4, t


def with_impacts(log, seed, per_s=1.0, peak_g=12.0, peak_dps=200.0):
    """Taps on a log: a sample whose accelerometer and gyro jump (the sampled peak of a short
    impact, up to peak_g and peak_dps in random directions) and a rebound on the next one
    (the sensor ringing). Neither is motion, so the log's truth stays the truth."""
    rng = np.random.default_rng([seed, 25])
    n = len(log.t)
    idx = np.flatnonzero(rng.random(n) < per_s * np.median(np.diff(log.t)))
    for i in idx[(log.t[idx] > 6) & (idx < n - 2)]:
        u, v = rng.standard_normal(3), rng.standard_normal(3)
        u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
        log.acc[i] += peak_g * 9.81 * u * rng.uniform(0.5, 1)
        log.acc[i + 1] -= 0.5 * peak_g * 9.81 * u * rng.uniform(0, 1)
        log.gyro[i] += peak_dps * v * rng.uniform(0.5, 1)
        log.gyro[i + 1] -= peak_dps * v * rng.uniform(0.3, 1)
    return log


def test_a_shock_is_not_learnt_as_velocity_or_tilt_with_a_tiny_sigma():
    # (BROAD trial 25's taps: without the shock model its NEES was 1.97, the velocity 0.33 m/s
    # against a sigma of 0.008)
    logs = [with_impacts(real_sensor_log("moving", s), s) for s in range(3)]
    k = logs[0].t > 5

    def nees_rmse(**kw):
        ests = [Tilt3D(**kw).run(g.t, g.gyro, g.acc) for g in logs]
        rmse = np.mean([np.sqrt(np.mean(tilt_error_deg(e.up, g.up)[k] ** 2)) for e, g in zip(ests, logs)])
        return np.mean([tilt_nees(e, g) for e, g in zip(ests, logs)]), rmse

    nees_on, rmse_on = nees_rmse()
    nees_off, rmse_off = nees_rmse(shock_mps2=math.inf)
    assert nees_on <= 1.4 < nees_off, (nees_on, nees_off)
    assert rmse_on < 0.7 * rmse_off, (rmse_on, rmse_off)


def test_the_gyro_scale_term_is_honest_for_a_scale_error_of_its_size():
    # fast turns (200 deg/s), each axis' scale off by N(0, gyro_scale_std^2): the term grows with
    # the angle each axis turned (a turn back and forth cancels its own error); the old form,
    # growing with the rate, gave NEES 0.41 here (its sigma 1.6x too large)
    p = Tilt3DParams()
    vals = []
    for seed in range(5):
        rng = np.random.default_rng([seed, 12])
        scale = tuple(float(v) for v in p.gyro_scale_std * rng.standard_normal(3))
        log = simulate_imu(40, 200, ImuMotion(rate_dps=200, sway_mps2=0.5, gyro_scale=scale, **SENSOR), seed=seed)
        log.acc += p.acc_bias_mps2 * rng.choice([-1.0, 1.0], 3)
        vals.append(tilt_nees(Tilt3D(p).run(log.t, log.gyro, log.acc), log))
    assert 0.7 < np.mean(vals) < 1.4, vals
