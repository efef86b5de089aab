"""The paper's baselines (inclinometer alone, gyro alone), a complementary filter, and the
interface every estimator shares."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_estimates_equal, make_log

import tiltfusion as tf
from tiltfusion import (ESTIMATORS, Complementary, Estimate, Estimates, GyroIntegration, InclinometerOnly,
                        KalmanParams, ParameterError, TiltKalman, make_estimator)
from tiltfusion.estimators.base import time_steps


@pytest.fixture(scope="module")
def static():
    return tf.simulate("static", seed=0)


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


# --------------------------------------------------------------------------- the paper's figures

def test_gyro_integration_runs_away(static):
    est = GyroIntegration().run(static.t, static.gyro, static.incl)
    reached = np.flatnonzero(np.abs(est.angle) >= 57.3)
    assert reached.size, "gyro integration never reached 57.3 deg"
    t_reach = static.t[reached[0]]
    assert 12.0 < t_reach < 16.0
    assert np.all(np.diff(est.angle[50:]) > 0)  # drift is positive: it only climbs
    np.testing.assert_allclose(est.rate, static.gyro)  # no bias assumed: the rate is the gyro


def test_gyro_integration_with_known_bias():
    t = np.arange(100) * 0.02
    gyro = np.full(100, 3.0)
    est = GyroIntegration(angle0_deg=1.0, drift_dps=3.0).run(t, gyro, np.full(100, np.nan))
    np.testing.assert_allclose(est.angle, 1.0, atol=1e-12)
    np.testing.assert_allclose(est.drift, 3.0)
    est = GyroIntegration(angle0_deg=1.0).run(t, gyro, np.zeros(100))
    np.testing.assert_allclose(est.angle, 1.0 + 3.0 * t, atol=1e-12)  # the inclinometer is ignored


def test_inclinometer_only(static):
    est = InclinometerOnly().run(static.t, static.gyro, static.incl)
    angle_err = np.abs(est.angle - static.true_angle)
    rate_err = np.abs(est.rate - static.true_rate)
    assert angle_err.max() < 1.0
    assert rate_err.max() > 15.0
    np.testing.assert_array_equal(est.angle, static.incl)
    np.testing.assert_allclose(est.rate[1:], np.diff(static.incl) / np.diff(static.t), rtol=1e-9)
    assert est.rate[0] == 0.0


def test_inclinometer_only_missing_and_variance():
    est = InclinometerOnly(r=0.04).run([0.0, 0.1, 0.2, 0.3], [0.0] * 4, [1.0, np.nan, 2.0, np.nan])
    np.testing.assert_array_equal(est.angle, [1.0, 1.0, 2.0, 2.0])  # a gap holds the last reading
    np.testing.assert_allclose(est.rate, [0.0, 0.0, 10.0, 0.0])
    np.testing.assert_allclose(est.angle_std, 0.2)
    assert np.all(np.isnan(InclinometerOnly().run([0.0], [0.0], [1.0]).angle_var))


def test_complementary_bounded(static):
    tau = 0.5
    est = Complementary(tau_s=tau).run(static.t, static.gyro, static.incl)
    err = np.abs(est.angle - static.true_angle)
    bound = tau * np.max(np.abs(static.true_drift)) + 0.5
    assert err.max() < bound
    assert err.max() > 1.0  # it does carry the tau*drift offset: the bound is not vacuous
    # a shorter tau trades drift error for noise: smaller offset
    short = Complementary(tau_s=0.1).run(static.t, static.gyro, static.incl)
    assert np.abs(short.angle - static.true_angle)[-100:].mean() < err[-100:].mean()


def test_complementary_follows_a_ramp():
    n, dt, tau = 1500, 0.02, 0.5
    t = np.arange(n) * dt
    truth = 10.0 * t  # 10 deg/s ramp
    exact = Complementary(tau_s=tau).run(t, np.full(n, 10.0), truth)
    np.testing.assert_allclose(exact.angle, truth, rtol=0, atol=1e-9)
    # with a gyro bias b the lag settles to alpha*dt*b/(1-alpha) = tau*b
    b = 2.0
    biased = Complementary(tau_s=tau).run(t, np.full(n, 10.0 + b), truth)
    np.testing.assert_allclose(biased.angle[-100:] - truth[-100:], tau * b, rtol=1e-6)
    # on the simulated hand-tilt it follows the true angle closely
    dyn = tf.simulate("dynamic", seed=1)
    e = Complementary(tau_s=tau).run(dyn.t, dyn.gyro, dyn.incl)
    g = GyroIntegration().run(dyn.t, dyn.gyro, dyn.incl)
    assert rms(e.angle - dyn.true_angle) < tau * np.max(dyn.true_drift) + 1.0 < rms(g.angle - dyn.true_angle)


def test_complementary_first_reading_and_gaps():
    c = Complementary(tau_s=0.5)
    assert c.update(5.0, None, 0.0).angle == 0.0  # no reading yet: start at 0
    c = Complementary(tau_s=0.5)
    assert c.update(5.0, 3.0, 0.0).angle == 3.0
    assert c.update(5.0, None, 0.1).angle == pytest.approx(3.5)


@pytest.mark.parametrize("tau", [0.0, -1.0, math.inf, math.nan])
def test_complementary_rejects_bad_tau(tau):
    with pytest.raises(ParameterError):
        Complementary(tau_s=tau)


def test_kalman_beats_baselines_on_static(static):
    truth_a, truth_r = static.true_angle, static.true_rate
    kal = TiltKalman(KalmanParams.paper()).run(static.t, static.gyro, static.incl)
    k_angle = rms(kal.angle - truth_a)
    for est in (InclinometerOnly(), GyroIntegration(), Complementary()):
        e = est.run(static.t, static.gyro, static.incl)
        assert k_angle < rms(e.angle - truth_a), est.name
    inc = InclinometerOnly().run(static.t, static.gyro, static.incl)
    assert rms(kal.rate - truth_r) < rms(inc.rate - truth_r)
    # the paper's claims for the fused estimate (Fig. 6): after the lock-on second,
    # angle error within 0.1 deg (rms) and rate error within 3 deg/s
    settled = static.t > 1.0
    assert rms(kal.angle[settled] - truth_a[settled]) < 0.1
    assert np.max(np.abs(kal.rate[settled] - truth_r[settled])) < 3.0


# --------------------------------------------------------------------------- the shared interface

def _make(name):
    return make_estimator(name, params=KalmanParams.paper()) if name == "kalman" else make_estimator(name)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_update_returns_estimate(name):
    est = _make(name)
    e = est.update(1.0, 0.5, 0.0)
    e = est.update(1.0, 0.6, 0.02)
    assert isinstance(e, Estimate)
    for attr in ("angle", "rate", "drift", "angle_std", "angle_var", "innovation"):
        assert isinstance(getattr(e, attr), float), attr
    assert math.isfinite(e.angle) and math.isfinite(e.rate) and math.isfinite(e.drift)
    assert e.angle_std == e.angle_std or math.isnan(e.angle_var)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_run_returns_estimates_of_input_length(name):
    t, gyro, incl, _, _ = make_log(n=137, seed=1, missing=0.1)
    out = _make(name).run(t, gyro, incl)
    assert isinstance(out, Estimates)
    assert len(out) == 137
    for k in ("t", "angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var"):
        assert getattr(out, k).shape == (137,), k
    assert out.angle_std.shape == (137,)
    np.testing.assert_array_equal(out.t, t)
    assert np.all(np.isfinite(out.angle)) and np.all(np.isfinite(out.rate))
    empty = _make(name).run([], [], [])
    assert len(empty) == 0


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_run_equals_loop_of_update(name):
    t, gyro, incl, _, _ = make_log(n=300, seed=4, dt=None, missing=0.2)
    batch = _make(name).run(t, gyro, incl)
    est = _make(name)
    rows = [est.update(float(g), None if np.isnan(z) else float(z), float(d))
            for g, z, d in zip(gyro, incl, time_steps(t, None))]
    stream = Estimates(t, *(np.array(c) for c in zip(*rows)))
    assert_estimates_equal(batch, stream, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_chunked_run_equals_single_run(name):
    t, gyro, incl, _, _ = make_log(n=300, seed=5, dt=None, missing=0.2)
    whole = _make(name).run(t, gyro, incl)
    est = _make(name)
    cuts = [0, 1, 40, 41, 200, 300]
    parts = [est.run(t[a:b], gyro[a:b], incl[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    assert_estimates_equal(whole, Estimates.concatenate(parts), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_reset_then_rerun(name):
    t, gyro, incl, _, _ = make_log(n=100, seed=6)
    est = _make(name)
    first = est.run(t, gyro, incl)
    est.reset()
    assert_estimates_equal(first, est.run(t, gyro, incl), rtol=0, atol=0)


def test_estimators_differ():
    """The shared-interface tests compare each estimator with itself; make sure they are
    not all the same thing."""
    t, gyro, incl, _, _ = make_log(n=200, seed=7)
    angles = [_make(n).run(t, gyro, incl).angle for n in ESTIMATORS]
    for i in range(len(angles)):
        for j in range(i + 1, len(angles)):
            assert np.max(np.abs(angles[i] - angles[j])) > 1e-3


def test_make_estimator():
    assert isinstance(make_estimator("kalman"), TiltKalman)
    assert make_estimator("complementary", tau_s=0.2).tau_s == 0.2
    assert make_estimator("kalman", r=0.2).params.r == 0.2
    assert {cls.name for cls in ESTIMATORS.values()} == set(ESTIMATORS)
    with pytest.raises(ParameterError, match="nope"):
        make_estimator("nope")


def test_gyro_integration_old_bias_name_is_an_alias():
    from tiltfusion.errors import ParameterError

    g = GyroIntegration(bias_dps=2.0)
    assert g.drift_dps == 2.0 and g.bias_dps == 2.0
    with pytest.raises(ParameterError):
        GyroIntegration(drift_dps=1.0, bias_dps=2.0)
