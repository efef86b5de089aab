"""The streaming sensors of the closed loop against the foundation's ``measure``."""

import dataclasses
import math

import numpy as np
import pytest

from tiltfusion.sim.robot import SensorStepper
from tiltfusion.sim.scenarios import SCENARIOS
from tiltfusion.sensors.models import PRESETS, measure


def quiet(profile, **gyro):
    """The profile with its noise off (noise is drawn in a different order, so only the
    deterministic parts can agree sample for sample)."""
    return dataclasses.replace(profile, gyro=dataclasses.replace(profile.gyro, noise_std_dps=0.0, **gyro),
                               inclinometer=dataclasses.replace(profile.inclinometer, noise_std_deg=0.0))


def stream(profile, t, angle, rate, every, **kw):
    st = SensorStepper(profile, t[1] - t[0], np.random.default_rng(0), angle0_deg=angle[0], rate0_dps=rate[0], **kw)
    gyro, incl = [], []
    for j in range(len(t)):
        if j:
            st.advance(t[j], angle[j], rate[j])
        if j % every == 0:
            g, i = st.sample()
            gyro.append(g)
            incl.append(i)
    return np.array(gyro), np.array(incl)


@pytest.mark.parametrize("scenario", ["dynamic", "balance"])
def test_stepper_gives_measures_numbers_with_the_noise_off(scenario):
    """Bandwidth, drift, lag, sine law, resolution, clipping and the ADC: the same to the bit."""
    prof = quiet(PRESETS["paper"])
    sc = SCENARIOS[scenario]
    every = 10
    t = np.arange(600 * every) * (prof.adc.ts_s / every)
    angle, rate = sc.angle(t), sc.rate(t)
    m = measure(prof, t, angle, rate, every, np.random.default_rng(0))
    gyro, incl = stream(prof, t, angle, rate, every)
    np.testing.assert_array_equal(gyro, prof.gyro.to_units(m["gyro_v"]))
    np.testing.assert_array_equal(incl, prof.inclinometer.to_units(m["incl_v"]))


def test_noise_has_measures_statistics():
    prof = PRESETS["paper"]
    n, every = 40000, 2
    t = np.arange(n * every) * (prof.adc.ts_s / every)
    zero = np.zeros_like(t)
    gyro, incl = stream(prof, t, zero, zero, every, gyro_on_s=1e4)
    m = measure(prof, t, zero, zero, every, np.random.default_rng(1))
    ref_g = prof.gyro.to_units(m["gyro_v"])[1000:]
    ref_i = prof.inclinometer.to_units(m["incl_v"])[1000:]
    gyro, incl = gyro[1000:], incl[1000:]
    assert np.std(gyro) == pytest.approx(np.std(ref_g), rel=0.05)
    assert np.std(incl) == pytest.approx(np.std(ref_i), rel=0.05)
    lag1 = lambda x: np.corrcoef(x[:-1], x[1:])[0, 1]  # noqa: E731
    assert lag1(incl) == pytest.approx(lag1(ref_i), abs=0.03)  # the correlated inclinometer noise


def test_drift_follows_the_gyros_power_on_time():
    prof = PRESETS["paper"]
    g = prof.gyro
    cold = SensorStepper(prof, 0.002, np.random.default_rng(0), gyro_on_s=0.0)
    warm = SensorStepper(prof, 0.002, np.random.default_rng(0), gyro_on_s=600.0)
    assert cold.drift_dps == pytest.approx(g.drift_c2_dps)
    assert warm.drift_dps == pytest.approx(g.drift_c1_dps + g.drift_c2_dps, abs=1e-9)
    for st in (cold, warm):
        st.advance(g.drift_T_s, 0.0, 0.0)
    # eq. (2) solved, written out: at t = T one e-fold of C1 is gone
    assert cold.drift_dps == pytest.approx(g.drift_c1_dps + g.drift_c2_dps - g.drift_c1_dps / math.e)


def test_random_walk_drift_grows_like_sqrt_t():
    """The stepper's walk has measure's law: std rw sqrt(t) about the deterministic drift."""
    rw, h = 0.5, 0.01
    prof = dataclasses.replace(PRESETS["paper"], gyro=dataclasses.replace(PRESETS["paper"].gyro,
                                                                          drift_rw_dps_per_sqrt_s=rw))
    at = {100: 1.0, 400: 4.0}  # step -> t [s]
    dev = {k: [] for k in at}
    for seed in range(200):
        st = SensorStepper(prof, h, np.random.default_rng(seed))
        for j in range(1, 401):
            st.advance(j * h, 0.0, 0.0)
            if j in at:
                dev[j].append(st.drift_dps - prof.gyro.drift(at[j]))
    for j, t in at.items():
        assert np.std(dev[j]) == pytest.approx(rw * math.sqrt(t), rel=0.2)


def test_inclinometer_feels_acceleration_as_a_lean():
    """Accelerating forward at a = 1 m/s^2 reads as leaning back by about a/g rad."""
    paper = PRESETS["paper"]
    prof = quiet(dataclasses.replace(paper, inclinometer=dataclasses.replace(paper.inclinometer, lag_s=0.0)))
    st = SensorStepper(prof, 0.002, np.random.default_rng(0), gravity_mps2=9.81)
    st.advance(0.002, 0.0, 0.0, accel_mps2=1.0)
    _, incl = st.sample()
    assert incl == pytest.approx(-math.degrees(1.0 / 9.81), abs=0.03)


def test_missing_inclinometer_reading_still_draws_the_noise():
    prof = PRESETS["paper"]
    a = SensorStepper(prof, 0.002, np.random.default_rng(5))
    b = SensorStepper(prof, 0.002, np.random.default_rng(5))
    assert a.sample(False)[1] is None
    b.sample(True)
    assert a.sample() == b.sample()  # same noise afterwards: the draws stay aligned
