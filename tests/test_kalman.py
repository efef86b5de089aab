"""TiltKalman against independent implementations, analytic results and its own contract."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_estimates_equal, make_log
from filterpy.kalman import KalmanFilter
from scipy.linalg import solve_discrete_are

import tiltfusion as tf
from tiltfusion import Estimate, Estimates, KalmanParams, ParameterError, TiltKalman
from tiltfusion.estimators.base import time_steps

RANDOM_WALK = KalmanParams(q_angle=0.002, q_drift=0.003, r=0.05, angle0_deg=1.0, drift0_dps=0.5,
                           p0_angle=50.0, p0_drift=9.0)
FIRST_ORDER = KalmanParams(q_angle=1e-3, q_drift=1e-4, r=0.09, drift_T_s=4.0, drift_c1_dps=1.5,
                           drift_c2_dps=2.0, drift0_dps=2.0)
DRIFT_MODELS = {"random_walk": RANDOM_WALK, "first_order": FIRST_ORDER}


# --------------------------------------------------------------------------- references

def filterpy_reference(p: KalmanParams, t, gyro, incl):
    """The filter by filterpy's KalmanFilter, set up from the model in the docs."""
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([[p.angle0_deg], [p.drift0_dps]])
    kf.P = np.diag([p.p0_angle, p.p0_drift])
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[p.r]])
    kf.B = np.eye(2)
    T = p.drift_T_s
    C = p.drift_c1_dps + p.drift_c2_dps
    n = len(t)
    out = {k: np.full(n, np.nan) for k in ("angle", "drift", "p00", "p11", "innovation", "innovation_var")}
    for i in range(n):
        dt = 0.0 if i == 0 else t[i] - t[i - 1]
        a = 1.0 if math.isinf(T) else T / (T + dt)
        if p.gyro_timing == "current":
            g = gyro[i]
        else:
            g = gyro[i - 1] if i > 0 else 0.0  # dt = 0 at the first row: irrelevant
        F = np.array([[1.0, -dt], [0.0, a]])
        u = np.array([[dt * g], [0.0 if math.isinf(T) else a * dt * C / T]])
        Q = np.diag([p.q_angle * dt, p.q_drift * dt])
        kf.predict(u=u, F=F, Q=Q)
        if not np.isnan(incl[i]):
            kf.update(incl[i])
            out["innovation"][i] = kf.y[0, 0]
            out["innovation_var"][i] = kf.S[0, 0]
        out["angle"][i] = kf.x[0, 0]
        out["drift"][i] = kf.x[1, 0]
        out["p00"][i] = kf.P[0, 0]
        out["p11"][i] = kf.P[1, 1]
    return out


def paper_eq7_reference(ts, T, c1, c2, q_inc, q_gyro, r, x0, P0, omega, y):
    """Direct transcription of the paper's eq. (7) at a fixed Ts, with a textbook Kalman
    filter around it: x(k) = A x(k-1) + [Ts w(k-1), Ts (C1+C2)/(T+Ts)]', y(k) = theta_inc(k).
    Q is the spectral density times Ts (tiltfusion's convention)."""
    A = np.array([[1.0, -ts], [0.0, T / (T + ts)]])
    Q = np.array([[q_inc * ts, 0.0], [0.0, q_gyro * ts]])
    H = np.array([[1.0, 0.0]])
    x = np.array(x0, dtype=float)
    P = np.array(P0, dtype=float)
    xs, Ps = [], []
    for k in range(len(y)):
        if k > 0:  # k = 0: the first sample is a measurement update only
            x = A @ x + np.array([ts * omega[k - 1], ts * (c1 + c2) / (T + ts)])
            P = A @ P @ A.T + Q
        S = H @ P @ H.T + r
        K = P @ H.T / S
        x = x + (K * (y[k] - H @ x)).ravel()
        P = (np.eye(2) - K @ H) @ P
        xs.append(x.copy())
        Ps.append(P.copy())
    return np.array(xs), np.array(Ps)


# --------------------------------------------------------------------------- agreement

@pytest.mark.parametrize("missing", [0.0, 0.3], ids=["all_incl", "missing_incl"])
@pytest.mark.parametrize("timing", ["current", "previous"])
@pytest.mark.parametrize("dt", [0.02, None], ids=["fixed_dt", "irregular_dt"])
@pytest.mark.parametrize("model", list(DRIFT_MODELS))
def test_agrees_with_filterpy(model, dt, timing, missing):
    p = DRIFT_MODELS[model].replace(gyro_timing=timing)
    t, gyro, incl, _, _ = make_log(n=500, seed=11, dt=dt, missing=missing)
    ref = filterpy_reference(p, t, gyro, incl)
    est = TiltKalman(p).run(t, gyro, incl)
    np.testing.assert_allclose(est.angle, ref["angle"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.drift, ref["drift"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.angle_var, ref["p00"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.drift_var, ref["p11"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.innovation, ref["innovation"], rtol=0, atol=1e-9, equal_nan=True)
    seen = ~np.isnan(incl)
    np.testing.assert_allclose(est.innovation_var[seen], ref["innovation_var"][seen], rtol=1e-9)
    np.testing.assert_allclose(est.rate, gyro - ref["drift"], rtol=0, atol=1e-9)
    # the streaming path agrees with the reference too
    kf = TiltKalman(p)
    dts = time_steps(t, None)
    stream = np.array([kf.update(g, None if np.isnan(z) else z, d)[:3] for g, z, d in zip(gyro, incl, dts)])
    np.testing.assert_allclose(stream[:, 0], ref["angle"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(stream[:, 2], ref["drift"], rtol=0, atol=1e-9)


def test_timings_really_differ():
    """The two gyro timings are different filters (so the reference check above means something)."""
    t, gyro, incl, _, _ = make_log(n=200, seed=3)
    a = TiltKalman(RANDOM_WALK).run(t, gyro, incl).angle
    b = TiltKalman(RANDOM_WALK.replace(gyro_timing="previous")).run(t, gyro, incl).angle
    assert np.max(np.abs(a - b)) > 1e-3


def test_agrees_with_paper_eq7_transcription():
    ts, n = 0.02, 800
    rng = np.random.default_rng(7)
    t = np.arange(n) * ts
    truth = 10.0 * np.sin(2 * np.pi * 0.5 * t)
    drift = 1.5 + 2.0 - 1.5 * np.exp(-t / 6.0)
    omega = 10.0 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t) + drift + 0.2 * rng.standard_normal(n)
    y = truth + 0.3 * rng.standard_normal(n)
    p = KalmanParams(q_angle=2e-3, q_drift=1e-4, r=0.09, drift_T_s=6.0, drift_c1_dps=1.5, drift_c2_dps=2.0,
                     gyro_timing="previous", angle0_deg=0.5, drift0_dps=2.0, p0_angle=4.0, p0_drift=1.0)
    xs, Ps = paper_eq7_reference(ts, 6.0, 1.5, 2.0, 2e-3, 1e-4, 0.09, [0.5, 2.0], np.diag([4.0, 1.0]), omega, y)
    kf = TiltKalman(p)
    est = kf.run(t, omega, y)
    np.testing.assert_allclose(est.angle, xs[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.drift, xs[:, 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.angle_var, Ps[:, 0, 0], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(est.drift_var, Ps[:, 1, 1], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(kf.P, Ps[-1], rtol=1e-9, atol=1e-13)
    # and it tracks: the filter is not merely equal to the reference, it works
    assert np.sqrt(np.mean((est.angle[100:] - truth[100:]) ** 2)) < 0.3


# --------------------------------------------------------------------------- batch == streaming

@pytest.mark.parametrize("timing", ["current", "previous"])
@pytest.mark.parametrize("model", list(DRIFT_MODELS))
def test_run_equals_streaming_update(model, timing):
    p = DRIFT_MODELS[model].replace(gyro_timing=timing)
    t, gyro, incl, _, _ = make_log(n=400, seed=5, dt=None, missing=0.25)
    batch = TiltKalman(p).run(t, gyro, incl)
    kf = TiltKalman(p)
    dts = time_steps(t, None)
    rows = [kf.update(float(g), None if np.isnan(z) else float(z), float(d)) for g, z, d in zip(gyro, incl, dts)]
    assert all(isinstance(e, Estimate) for e in rows)
    stream = Estimates(np.asarray(t), *(np.array(c) for c in zip(*rows)))
    assert_estimates_equal(batch, stream, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("timing", ["current", "previous"])
def test_chunked_run_equals_one_run(timing):
    p = FIRST_ORDER.replace(gyro_timing=timing)
    t, gyro, incl, _, _ = make_log(n=500, seed=9, dt=None, missing=0.2)
    whole = TiltKalman(p).run(t, gyro, incl)
    kf = TiltKalman(p)
    cuts = [0, 1, 2, 77, 78, 250, 499, 500]
    parts = [kf.run(t[a:b], gyro[a:b], incl[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    assert_estimates_equal(whole, Estimates.concatenate(parts), rtol=1e-12, atol=1e-12)
    # streaming after a batch chunk continues the same state too
    kf = TiltKalman(p)
    kf.run(t[:300], gyro[:300], incl[:300])
    dts = np.diff(t)
    last = [kf.update(gyro[i], incl[i], dts[i - 1]) for i in range(300, 500)]
    np.testing.assert_allclose([e.angle for e in last], whole.angle[300:], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- steady state

@pytest.mark.parametrize("params", [KalmanParams(), FIRST_ORDER, KalmanParams.paper()],
                         ids=["arduino", "first_order", "paper"])
def test_steady_state_gain_matches_dare(params):
    dt = 0.01
    kf = TiltKalman(params)
    n = 40000
    rng = np.random.default_rng(0)
    kf.run(np.arange(n) * dt, rng.standard_normal(n), rng.standard_normal(n))
    k_filter = kf.P[:, 0] / params.r  # P_post = (I - K H) P_prior  =>  P_post[:, 0] = r K

    T = params.drift_T_s
    a = 1.0 if math.isinf(T) else T / (T + dt)
    F = np.array([[1.0, -dt], [0.0, a]])
    Qd = np.diag([params.q_angle * dt, params.q_drift * dt])
    H = np.array([[1.0, 0.0]])
    R = np.array([[params.r]])
    P = solve_discrete_are(F.T, H.T, Qd, R)  # the prior covariance
    # P solves the filter's Riccati recursion
    np.testing.assert_allclose(F @ (P - P @ H.T @ H @ P / (P[0, 0] + params.r)) @ F.T + Qd, P, rtol=1e-9, atol=1e-14)
    k_dare = (P @ H.T).ravel() / (P[0, 0] + params.r)

    np.testing.assert_allclose(k_filter, k_dare, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(kf.steady_state_gain(dt), k_dare, rtol=1e-8, atol=1e-10)
    F2, Q2 = kf.transition(dt)
    np.testing.assert_allclose(F2, F, rtol=1e-15)
    np.testing.assert_allclose(Q2, Qd, rtol=1e-15)
    assert 0 < k_dare[0] < 1 and k_dare[1] < 0  # the drift gain: angle above prediction => less drift


def test_steady_state_gain_depends_on_dt():
    kf = TiltKalman()
    assert not np.allclose(kf.steady_state_gain(0.01), kf.steady_state_gain(0.05))


# --------------------------------------------------------------------------- analytic results

@pytest.mark.parametrize("timing", ["current", "previous"])
def test_constant_drift_is_learned(timing):
    """q_drift = 0, random walk, exact gyro with a constant offset: the drift estimate converges."""
    b = 1.7
    n, dt = 6000, 0.02
    rng = np.random.default_rng(2)
    t = np.arange(n) * dt
    truth = np.full(n, 2.0)
    gyro = np.full(n, b)
    incl = truth + 0.2 * rng.standard_normal(n)
    p = KalmanParams(q_angle=1e-4, q_drift=0.0, r=0.04, gyro_timing=timing)
    est = TiltKalman(p).run(t, gyro, incl)
    err = np.abs(est.drift - b)
    assert err[0] > 1.0  # starts at 0, far away
    assert err[-1] < 0.02
    assert err[-1] < 4 * est.drift_std[-1]
    assert np.all(np.diff(est.drift_var[1:]) <= 1e-15)  # nothing feeds the drift variance
    assert np.max(np.abs(est.rate[-500:])) < 0.05
    assert np.sqrt(np.mean((est.angle[-1000:] - truth[-1000:]) ** 2)) < 0.1


@pytest.mark.parametrize("timing", ["current", "previous"])
def test_zero_noise_sensor_gives_exact_angle(timing):
    """Piecewise-constant rate, gyro read without error, inclinometer exact: prediction and
    measurement agree, so the angle is exact and the innovation zero at every step."""
    rng = np.random.default_rng(4)
    n = 400
    dts = np.concatenate([[0.0], rng.uniform(0.005, 0.05, n - 1)])
    t = 3.0 + np.cumsum(dts)
    rate = np.repeat(rng.uniform(-40, 40, n // 20), 20)
    angle = 5.0 + np.cumsum(dts * rate)  # rate[k] acts over (t[k-1], t[k]]
    gyro = rate if timing == "current" else np.append(rate[1:], 0.0)
    p = KalmanParams(gyro_timing=timing, angle0_deg=5.0)
    est = TiltKalman(p).run(t, gyro, angle)
    np.testing.assert_allclose(est.angle, angle, rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.innovation, 0.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.drift, 0.0, rtol=0, atol=1e-9)
    # with the wrong timing the same data are not tracked exactly
    other = "previous" if timing == "current" else "current"
    est2 = TiltKalman(p.replace(gyro_timing=other)).run(t, gyro, angle)
    assert np.max(np.abs(est2.angle - angle)) > 1e-3


def test_angle_std_is_sqrt_p00():
    t, gyro, incl, _, _ = make_log(n=50, seed=1)
    kf = TiltKalman()
    est = kf.run(t, gyro, incl)
    np.testing.assert_allclose(est.angle_std, np.sqrt(est.angle_var), rtol=1e-15)
    np.testing.assert_allclose(est.drift_std, np.sqrt(est.drift_var), rtol=1e-15)
    assert est.angle_var[-1] == kf.P[0, 0] and est.drift_var[-1] == kf.P[1, 1]
    e = kf.update(0.1, 0.2, 0.02)
    assert e.angle_std == pytest.approx(math.sqrt(kf.P[0, 0]), rel=1e-15)
    assert e.angle_std < 1.0  # the filter has learnt something: prior std is 10 deg


def test_prediction_only_grows_p00_linearly():
    p = KalmanParams(q_angle=0.004, q_drift=0.0, p0_angle=0.3, p0_drift=0.0)
    n, dt = 100, 0.02
    est = TiltKalman(p).run(np.arange(n) * dt, np.full(n, 2.0), np.full(n, np.nan))
    k = np.arange(n)
    np.testing.assert_allclose(est.angle_var, 0.3 + 0.004 * dt * k, rtol=1e-12)
    np.testing.assert_allclose(est.drift_var, 0.0, atol=0)
    assert np.all(np.isnan(est.innovation))
    np.testing.assert_allclose(est.angle, 2.0 * dt * k, rtol=1e-12)  # pure gyro integration
    # and with a drift variance the angle variance grows faster (the dt^2 P11 term)
    est2 = TiltKalman(p.replace(p0_drift=1.0)).run(np.arange(n) * dt, np.full(n, 2.0), np.full(n, np.nan))
    assert est2.angle_var[-1] > est.angle_var[-1] + 1.0


# --------------------------------------------------------------------------- parameters, state

@pytest.mark.parametrize("kwargs", [
    {"q_angle": -1e-3}, {"q_drift": -1e-9}, {"q_angle": math.nan}, {"q_drift": math.inf},
    {"r": 0.0}, {"r": -0.1}, {"r": math.nan}, {"r": math.inf},
    {"gyro_timing": "later"}, {"gyro_timing": "Current"},
    {"drift_T_s": 0.0}, {"drift_T_s": -5.0}, {"drift_T_s": math.nan},
    {"p0_angle": -1.0}, {"p0_drift": math.nan}, {"drift_c1_dps": math.inf}, {"angle0_deg": math.nan},
])
def test_params_validation(kwargs):
    with pytest.raises(ParameterError):
        KalmanParams(**kwargs)
    with pytest.raises(ParameterError):
        TiltKalman(**kwargs)
    with pytest.raises(ParameterError):
        KalmanParams().replace(**kwargs)


def test_parameter_error_is_a_value_error_and_tiltfusion_error():
    with pytest.raises(ValueError):
        KalmanParams(r=-1)
    with pytest.raises(tf.TiltfusionError):
        KalmanParams(r=-1)


def test_valid_params_accepted():
    KalmanParams(q_angle=0, q_drift=0, drift_T_s=math.inf)
    KalmanParams(drift_T_s=1e-3, gyro_timing="previous")
    p = KalmanParams.paper()
    g = tf.GyroModel()
    assert p.drift_T_s == g.drift_T_s and p.drift0_dps == g.drift_c2_dps
    assert p.to_dict()["r"] == p.r


def test_keyword_construction():
    kf = TiltKalman(r=0.05)
    assert kf.params.r == 0.05 and kf.params.q_angle == KalmanParams().q_angle
    kf2 = TiltKalman(KalmanParams(q_angle=0.01), r=0.05)
    assert kf2.params == KalmanParams(q_angle=0.01, r=0.05)
    t, gyro, incl, _, _ = make_log(n=100, seed=2)
    a = TiltKalman(r=0.05).run(t, gyro, incl).angle
    b = TiltKalman(KalmanParams(r=0.05)).run(t, gyro, incl).angle
    c = TiltKalman().run(t, gyro, incl).angle
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-6


def test_update_without_inclinometer_predicts_only():
    p = KalmanParams(angle0_deg=1.0, drift0_dps=0.5)
    kf = TiltKalman(p)
    kf.update(3.0, 1.1, 0.0)
    P = kf.P.copy()
    angle, drift = kf.angle, kf.drift
    e = kf.update(3.0, None, 0.02)
    assert e.angle == pytest.approx(angle + 0.02 * (3.0 - drift), rel=1e-14)
    assert e.drift == drift
    assert e.rate == pytest.approx(3.0 - drift)
    assert math.isnan(e.innovation)
    F = np.array([[1.0, -0.02], [0.0, 1.0]])
    np.testing.assert_allclose(kf.P, F @ P @ F.T + np.diag([p.q_angle, p.q_drift]) * 0.02, rtol=1e-12)
    kf2 = TiltKalman(p)
    kf2.update(3.0, 1.1, 0.0)
    e2 = kf2.update(3.0, math.nan, 0.02)  # nan is the same as None
    assert e2[:5] == e[:5] and math.isnan(e2.innovation)
    # with a reading the estimate moves towards it
    kf3 = TiltKalman(p)
    kf3.update(3.0, 1.1, 0.0)
    e3 = kf3.update(3.0, 5.0, 0.02)
    assert e3.angle > e.angle and e3.innovation == pytest.approx(5.0 - e.angle)


def test_reset_restores_initial_state():
    p = KalmanParams(angle0_deg=2.0, drift0_dps=-1.0, p0_angle=3.0, p0_drift=4.0, gyro_timing="previous")
    kf = TiltKalman(p)
    t, gyro, incl, _, _ = make_log(n=200, seed=6)
    first = kf.run(t, gyro, incl)
    assert kf.angle != 2.0
    kf.reset()
    assert kf.angle == 2.0 and kf.drift == -1.0
    np.testing.assert_array_equal(kf.P, np.diag([3.0, 4.0]))
    again = kf.run(t, gyro, incl)  # the same times are accepted again: the time origin is reset too
    assert_estimates_equal(first, again, rtol=0, atol=0)


def test_state_properties():
    kf = TiltKalman()
    e = kf.update(1.0, 2.0, 0.0)
    assert kf.angle == e.angle and kf.drift == e.drift
    assert kf.P.shape == (2, 2) and kf.P[0, 1] == kf.P[1, 0]


def test_run_dt_equals_run():
    t, gyro, incl, _, _ = make_log(n=300, seed=8, dt=None, missing=0.1)
    a = TiltKalman(FIRST_ORDER).run(t, gyro, incl)
    b = TiltKalman(FIRST_ORDER).run_dt(time_steps(t, None), gyro, incl)
    assert_estimates_equal(a, b, fields=("angle", "rate", "drift", "angle_var", "drift_var", "innovation"))
    with pytest.raises(ParameterError):
        TiltKalman().run_dt([0.0, -0.01], [0.0, 0.0], [0.0, 0.0])


# --------------------------------------------------------------------------- time stamps

@pytest.mark.parametrize("t", [[0.0, 0.02, 0.01], [0.0, 0.02, 0.02, 0.04], [1.0, 0.0], [0.0, math.nan, 0.04]],
                         ids=["decreasing", "repeated", "backwards", "nan"])
def test_non_increasing_time_raises(t):
    with pytest.raises(ParameterError, match="increase"):
        time_steps(np.array(t), None)
    n = len(t)
    with pytest.raises(ParameterError):
        TiltKalman().run(t, np.zeros(n), np.zeros(n))
    with pytest.raises(ParameterError):
        tf.Complementary().run(t, np.zeros(n), np.zeros(n))


def test_time_must_increase_across_chunks():
    kf = TiltKalman()
    kf.run([0.0, 0.02, 0.04], [0.0] * 3, [0.0] * 3)
    for t0 in (0.04, 0.03):
        with pytest.raises(ParameterError):
            kf.run([t0, 0.1], [0.0] * 2, [0.0] * 2)
    kf.run([0.06, 0.08], [0.0] * 2, [0.0] * 2)  # fine


def test_time_steps_values():
    np.testing.assert_allclose(time_steps(np.array([1.0, 1.5, 1.75]), None), [0.0, 0.5, 0.25])
    np.testing.assert_allclose(time_steps(np.array([1.0, 1.5]), 0.9), [0.1, 0.5])
    assert len(time_steps(np.array([]), None)) == 0


def test_mismatched_lengths_raise():
    with pytest.raises(ParameterError):
        TiltKalman().run([0.0, 0.02], [0.0], [0.0, 0.0])
