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


def test_tuned_filter_still_corrects_a_drift_the_model_did_not_see():
    """Tuned without truth on a log its drift model explains exactly, the filter must keep
    listening to the inclinometer (MAX_CORRECTION_S): a bias step after the tuning window is
    corrected instead of integrated for ever."""
    from tiltfusion import TiltKalman
    from tiltfusion.tuning import MAX_CORRECTION_S

    log = simulate("balance", PAPER, seed=5, duration_s=60)
    tuning_window = log.t < 30
    res = tune(log.t[tuning_window], log.gyro[tuning_window], log.incl[tuning_window], **INPUTS)
    p = res.params
    dt = 0.02
    assert math.sqrt(p.r * dt / p.q_angle) <= MAX_CORRECTION_S * 1.0001
    assert (p.r * dt / p.q_drift) ** 0.25 <= MAX_CORRECTION_S * 1.0001
    gyro = log.gyro + np.where(log.t >= 30, 0.5, 0.0)  # the gyro's zero moves by 0.5 deg/s
    est = TiltKalman(p).run(log.t, gyro, log.incl)
    late = log.t >= 55
    # integrated for the 25-30 s after the step the error would reach 12.5-15 deg, and the
    # filter tuned without the bound leaves 8.7 deg (its eq. (7) model pulls the drift back
    # to the fitted C1 + C2); with the 10-s bound 3.3 deg
    assert np.max(np.abs(est.angle[late] - log.true_angle[late])) < 5.0
