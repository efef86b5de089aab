"""Calibration from simulated static logs: values against the simulator's truth."""

import math

import numpy as np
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
