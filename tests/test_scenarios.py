"""Seeded scenarios: reproducibility, exact truth, and raw sensors that behave as the paper reports."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tiltfusion as tf
from tiltfusion import SCENARIOS, GyroIntegration, ParameterError, Scenario, simulate
from tiltfusion.sim.scenarios import get_scenario


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_reproducible_for_a_seed(name):
    a = simulate(name, seed=3, duration_s=5.0)
    b = simulate(name, seed=3, duration_s=5.0)
    c = simulate(name, seed=4, duration_s=5.0)
    for k in a.columns:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert not np.array_equal(a.gyro, c.gyro)
    assert not np.array_equal(a.incl, c.incl)
    # the truth does not depend on the seed
    np.testing.assert_array_equal(a.true_angle, c.true_angle)
    np.testing.assert_array_equal(a.true_rate, c.true_rate)
    assert a.seed == 3 and a.scenario == name


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_truth_rate_is_derivative_of_angle(name):
    sc = SCENARIOS[name]
    dt = 0.02 / 20  # the sensors' fine grid
    t = np.arange(int(round(sc.duration_s / dt))) * dt
    angle, rate = sc.angle(t), sc.rate(t)
    num = np.gradient(angle, t)
    # central differences: O(dt^2) error, O(dt) at the raised cosines' ends where the
    # second derivative jumps (<= dt/4 * |jump|, about 0.04 deg/s here)
    np.testing.assert_allclose(rate[1:-1], num[1:-1], rtol=0, atol=0.05)
    # and integrating the rate gives back the angle (trapezoid, much tighter)
    integral = angle[0] + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)])
    np.testing.assert_allclose(integral, angle, rtol=0, atol=1e-3)
    if name != "static":
        assert np.max(np.abs(rate)) > 5.0  # there is motion to check


def test_dynamic_scenario_shape():
    sc = SCENARIOS["dynamic"]
    t = np.arange(0, 20, 0.001)
    a, r = sc.angle(t), sc.rate(t)
    assert a.max() == pytest.approx(30.0, abs=0.5)
    assert a.min() == pytest.approx(-25.0, abs=0.5)
    assert 40 < np.max(np.abs(r)) < 80
    assert abs(a[-1]) < 1e-9 and np.all(r[t > 15.5] == 0)  # at rest at the end
    np.testing.assert_array_equal(SCENARIOS["static"].angle(t), 0.0)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_lengths(name):
    log = simulate(name, seed=0)
    n = int(round(SCENARIOS[name].duration_s / log.profile.adc.ts_s))
    assert len(log) == n
    for k in log.columns:
        assert getattr(log, k).shape == (n,), k
    np.testing.assert_allclose(np.diff(log.t), 0.02, rtol=1e-9)
    assert log.t[0] == 0.0
    short = simulate(name, seed=0, duration_s=3.0)
    assert len(short) == 150
    # the truth in the log is the scenario's at the sampled instants
    np.testing.assert_allclose(log.true_angle, SCENARIOS[name].angle(log.t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.true_rate, SCENARIOS[name].rate(log.t), rtol=0, atol=1e-12)
    cols = log.as_columns()
    assert list(cols) == list(log.columns)


def test_units_are_the_voltages_converted():
    log = simulate("dynamic", seed=0)
    p = log.profile
    np.testing.assert_allclose(log.gyro, p.gyro.to_units(log.gyro_v), rtol=1e-15)
    np.testing.assert_allclose(log.incl, p.inclinometer.to_units(log.incl_v), rtol=1e-15)
    assert np.all((log.gyro_v >= 0) & (log.gyro_v <= p.adc.vref_v))


def test_custom_adc_rate():
    prof = tf.SensorProfile(adc=tf.ADC(ts_s=0.005))
    log = simulate("static", prof, seed=0, duration_s=2.0)
    assert len(log) == 400
    np.testing.assert_allclose(np.diff(log.t), 0.005, rtol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_preset_raw_sensors(seed):
    log = simulate("static", "paper", seed=seed)
    # inclinometer noise error about 0.5 deg (Fig. 6a)
    incl_err = np.max(np.abs(log.incl - log.true_angle))
    assert 0.35 < incl_err < 0.65
    # differentiated inclinometer: noise about 23 deg/s (Fig. 6b)
    diff_err = np.max(np.abs(np.diff(log.incl) / np.diff(log.t) - log.true_rate[1:]))
    assert 17.0 < diff_err < 29.0
    # gyro zero offset about 5 deg/s (Fig. 6b, Fig. 5)
    offset = np.mean(log.gyro - log.true_rate)
    assert 4.0 < offset < 5.0
    # integrated gyro reaches 57.3 deg near 14 s (Fig. 6a)
    angle = GyroIntegration().run(log.t, log.gyro, log.incl).angle
    t_reach = log.t[np.flatnonzero(np.abs(angle) >= 57.3)[0]]
    assert 13.0 < t_reach < 15.0


def test_ideal_preset_is_exact():
    log = simulate("dynamic", "ideal", seed=0)
    np.testing.assert_allclose(log.incl, log.true_angle, rtol=0, atol=1e-6)
    np.testing.assert_allclose(log.gyro, log.true_rate, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(log.true_drift, 0.0)


def test_unknown_scenario():
    with pytest.raises(ParameterError, match="nope"):
        simulate("nope")
    with pytest.raises(ParameterError):
        get_scenario("Static")


@pytest.mark.parametrize("duration", [0.0, -1.0, math.inf, math.nan])
def test_bad_duration(duration):
    with pytest.raises(ParameterError):
        simulate("static", duration_s=duration)


def test_unknown_profile():
    with pytest.raises(ParameterError):
        simulate("static", "nope")


def test_custom_scenario():
    sc = Scenario("tilt", "one move", 4.0, moves=((1.0, 1.0, 10.0),), angle0_deg=2.0)
    log = simulate(sc, "ideal", seed=0)
    assert log.scenario == "tilt" and len(log) == 200
    assert log.true_angle[0] == 2.0 and log.true_angle[-1] == pytest.approx(12.0)
    assert np.max(log.true_rate) == pytest.approx(10.0 * math.pi / 2, rel=1e-3)
