"""Tuning without ground truth on seeded simulations: the accuracy targets of issue 3."""

import math

import numpy as np
import pytest

from tiltfusion import PRESETS, KalmanParams, simulate
from tiltfusion.tuning import (TuningError, angle_rmse, identify, naive_innovation_mle, true_noise_reference,
                               tune)

PAPER = PRESETS["paper"]
INPUTS = dict(sine_law=True, quant_var=(0.01 ** 2 + (5 / 4095 / (5 / 90)) ** 2) / 12)


@pytest.fixture(scope="module", params=["static", "dynamic", "balance"])
def tuned(request):
    log = simulate(request.param, PAPER, seed=21)
    return log, tune(log.t, log.gyro, log.incl, **INPUTS)


def test_within_5_percent_of_true_noise_reference_and_better_than_hand_values(tuned):
    log, res = tuned
    err = lambda p: angle_rmse(p, log.t, log.gyro, log.incl, log.true_angle)
    auto, ref = err(res.params), err(true_noise_reference(PAPER))
    assert auto <= 1.05 * ref
    assert auto <= 0.9 * err(KalmanParams.paper())
    assert auto <= 0.6 * err(KalmanParams.arduino())


def test_identified_noise_levels(tuned):
    """The inclinometer's noise std and correlation time within 10 % (15 %) of the truth,
    and the model's innovations consistent."""
    log, res = tuned
    est = res.identified.estimates
    assert math.sqrt(est["incl_var"].value) == pytest.approx(PAPER.inclinometer.noise_std_deg, rel=0.10)
    assert est["incl_corr_s"].value == pytest.approx(PAPER.inclinometer.noise_corr_s, rel=0.15)
    lo, hi = est["incl_var"].low, est["incl_var"].high
    assert lo < est["incl_var"].value < hi
    c = res.identified.consistency
    assert 0.9 < c.mean < 1.1 and 0.93 < c.inside_95 < 0.97
    if log.scenario != "static":
        assert est["incl_lag_s"].value == pytest.approx(PAPER.inclinometer.lag_s, rel=0.10)
        assert est["drift_T_s"].value == pytest.approx(PAPER.gyro.drift_T_s, rel=0.10)


@pytest.mark.parametrize("tuned", ["balance"], indirect=True)  # one scenario is enough
def test_truth_tuning_is_no_worse(tuned):
    log, res = tuned
    tr = tune(log.t, log.gyro, log.incl, truth=log.true_angle, **INPUTS)
    err = lambda p: angle_rmse(p, log.t, log.gyro, log.incl, log.true_angle)
    assert tr.method == "truth"
    assert err(tr.params) <= err(res.params) * 1.001


def test_naive_innovation_mle_is_misled():
    """Why the tuner identifies a sensor-error model first (tuning.py's module doc)."""
    log = simulate("static", PAPER, seed=3)
    naive = naive_innovation_mle(log.t, log.gyro, log.incl)
    assert naive.q_angle > 100 * PAPER.gyro.noise_std_dps ** 2 * 0.02


def test_irregular_time_steps():
    log = simulate("balance", PAPER, seed=8, duration_s=40)
    keep = np.random.default_rng(0).random(len(log)) > 0.1  # drop 10 % of the rows: steps of 20, 40, 60 ms
    keep[0] = True
    t, g, z = log.t[keep], log.gyro[keep], log.incl[keep]
    ident = identify(t, g, z, **INPUTS)
    assert math.sqrt(ident.model.incl_var) == pytest.approx(PAPER.inclinometer.noise_std_deg, rel=0.10)
    assert ident.model.incl_lag_s == pytest.approx(PAPER.inclinometer.lag_s, rel=0.10)
    assert 0.9 < ident.consistency.mean < 1.1


def test_too_short():
    log = simulate("balance", PAPER, seed=1, duration_s=5)
    with pytest.raises(TuningError, match="too short.*need at least 10 s"):
        tune(log.t, log.gyro, log.incl)


def test_drift_fit_without_transient_refused():
    log = simulate("balance", PAPER, seed=1, duration_s=20)
    gyro = log.gyro - log.true_drift + 2.0  # a constant drift: nothing to fit T to
    with pytest.raises(TuningError, match="no drift transient.*power-on"):
        identify(log.t, gyro, log.incl, drift="fit", **INPUTS)


def test_flat_inclinometer_does_not_converge():
    log = simulate("balance", PAPER, seed=1, duration_s=20)
    with pytest.raises(TuningError, match="did not converge"):
        identify(log.t, log.gyro, np.zeros(len(log)), **INPUTS)
