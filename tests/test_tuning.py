"""Tuning without ground truth on seeded simulations: the accuracy targets of issue 3."""

import math

import numpy as np
import pytest

from tiltfusion import PRESETS, KalmanParams, simulate
from tiltfusion.tuning.selftune import TuningError, angle_rmse, identify, naive_innovation_mle, true_noise_reference, tune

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
    from tiltfusion.tuning.selftune import MAX_CORRECTION_S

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


# ----------------------------------------------------------------------------- issue 9: the expected-error choice

from dataclasses import replace as _replace  # noqa: E402

from tiltfusion import TiltKalman  # noqa: E402
from tiltfusion.tuning.expected_error import expected_error, model_inputs, steady_state_mse  # noqa: E402
from tiltfusion.sim.heldout import SCENARIOS, exact_model, score, simulate_log  # noqa: E402


@pytest.mark.parametrize("name", ["white", "correlated", "lag"])
def test_expected_error_is_the_true_mse(name):
    """The propagated joint covariance gives the filter's true MSE: Monte Carlo over seeds
    of the independent simulator (a filter deliberately not the optimal one)."""
    spec = _replace(SCENARIOS[name], duration_s=20.0)
    m = exact_model(spec)
    p = KalmanParams(q_angle=0.05, q_drift=0.01, r=0.2, drift0_dps=spec.bias_offset_dps, p0_drift=0.01)
    mc, ex = [], []
    for seed in range(40):
        log = simulate_log(spec, 1000 + seed)
        e = TiltKalman(p).run(log.t, log.gyro, log.incl)
        k = log.t >= 1
        mc.append(np.mean((e.angle[k] - log.true_angle[k]) ** 2))
        ex.append(expected_error(m, p, model_inputs(m, log.t, log.incl, log.true_angle), prior=(100.0, 1e-12)).mse_deg2)
    se = np.std(mc) / np.sqrt(len(mc))
    assert abs(np.mean(mc) - np.mean(ex)) < 4 * se + 0.01 * np.mean(ex)


def test_steady_state_lyapunov_agrees_with_log_propagation():
    m = exact_model("correlated")
    p = KalmanParams(q_angle=0.02, q_drift=0.003, r=0.3)
    t = np.arange(0, 120, 0.02)
    inputs = model_inputs(m, t, np.zeros(len(t)), np.zeros(len(t)))
    e = expected_error(m, p, inputs, settle_s=60.0)
    assert e.mse_deg2 == pytest.approx(steady_state_mse(m, p, 0.02), rel=0.01)


def test_issue_case1_exact_two_state_structure():
    """Issue 9, measured case 1 (50 Hz, 180 s, +-30 deg sine, Gauss-Markov bias around
    3.6 deg/s): the linear law is kept, the identified values are used as they are,
    within 2 % of the exact-model filter, and honest."""
    log = simulate_log("case1", seed=3)
    sc = score(log)
    res = sc.result
    assert not res.identified.model.sine_law
    assert res.choice == "identified" and not res.warnings
    assert sc.ratio <= 1.02
    assert 0.7 <= sc.nees <= 1.4 and 0.8 <= sc.nis <= 1.25
    assert res.identified.model.incl_var == pytest.approx(0.109, rel=0.10)
    assert res.cost_ratio == pytest.approx(1.0, abs=0.01)
    assert res.params.q_angle < 0.1 and res.params.r < 1.0  # not the 25x q_angle or the bound of the issue


@pytest.mark.parametrize("name,duration", [("white", 60), ("irregular", 60), ("500hz", 16)])
def test_held_out_exact_structure_targets(name, duration):
    sc = score(simulate_log(name, seed=11, duration_s=duration))
    assert sc.ratio <= 1.02
    assert 0.7 <= sc.nees <= 1.4
    assert 0.8 <= sc.nis <= 1.25
    assert abs(sc.identified["incl_var"]) <= 0.10


@pytest.mark.parametrize("name", ["correlated", "lag"])
def test_held_out_structure_beyond_two_states_is_honest_and_priced(name):
    """With correlated noise or a lag the chosen filter's angle_std is still honest (NEES),
    its expected error is what it gets, and what the 2-state structure costs is priced."""
    log = simulate_log(name, seed=12, duration_s=60)
    sc = score(log)
    res = sc.result
    assert 0.7 <= sc.nees <= 1.4
    assert res.expected.nees == pytest.approx(1.0, rel=1e-6)
    assert math.sqrt(res.expected_mse_deg2) == pytest.approx(sc.rmse_deg, rel=0.25)
    assert res.cost_ratio >= 1.0
    if name == "lag":
        assert res.identified.model.incl_lag_s == pytest.approx(0.1, rel=0.10)
        assert res.cost_ratio > 1.05  # the model-matched filter is worth it here
        assert any("NIS" in w for w in res.warnings)
    else:
        assert res.identified.model.incl_corr_s > 0


def test_sine_law_decided_by_the_log():
    dyn = simulate("dynamic", PAPER, seed=4, duration_s=30)  # WQ90: sine law, tilts to 30 deg
    assert identify(dyn.t, dyn.gyro, dyn.incl, sine_law="auto").model.sine_law
    lin = simulate_log("case1", seed=4, duration_s=40)
    ident = identify(lin.t, lin.gyro, lin.incl, sine_law="auto")
    assert not ident.model.sine_law and ident.model.incl_lag_s == 0 and ident.model.incl_corr_s == 0


def test_degenerate_choice_falls_back_with_a_warning():
    """A filter optimum at a search bound is not returned: the best honest candidate is,
    with a warning saying what data would pin it down."""
    from tiltfusion.tuning.selftune import _FILTER_BOUNDS, NoiseModel, choose_filter

    log = simulate_log("white", seed=5, duration_s=20)
    # a model whose gyro is perfect and whose drift never moves: the best filter ignores the
    # inclinometer, q -> 0 (the bound) when the correction-time limit is off
    m = NoiseModel(q_angle=1e-9, q_drift=1e-12, incl_var=0.1, incl_corr_s=0.05, incl_lag_s=0.0)
    ch = choose_filter(m, KalmanParams(drift0_dps=2.0, p0_drift=1e-6), log.t, log.incl, log.true_angle,
                       max_correction_s=None)
    assert ch.how == "fallback" and "search bound" in ch.warnings[0] and "pins it down" in ch.warnings[0]
    lo = _FILTER_BOUNDS["q_angle"][0]
    assert ch.params.q_angle / ch.scale > 2 * lo  # not the search bound
    assert ch.expected.nees == pytest.approx(1.0, rel=1e-6)


def test_undetermined_gyro_noise_is_not_a_bound():
    log = simulate("static", PAPER, seed=21)
    res = tune(log.t, log.gyro, log.incl, **INPUTS)
    assert any("does not determine the gyro's noise" in w for w in res.warnings)
    assert res.params.q_angle > 1e-8 and "upper bound" in res.warnings[0]


def test_the_kernels_helpers_and_their_plain_python():
    """The step's coefficients and S <- A S A', written once and inlined into both numba kernels
    (expected_error, the model's filter): the helpers against their closed forms, and each
    compiled kernel against its own loop run as plain Python on a log with a gap and a new step."""
    from tiltfusion.tuning import expected_error as ee
    from tiltfusion.tuning import selftune as st

    a, al, cl, rho = ee.step_coefficients(0.01, 1 / 20.0, 0.05, 0.2)
    assert (a, al, rho) == (1 / (1 + 0.01 / 20.0), math.exp(-0.2), math.exp(-0.05))
    assert cl == pytest.approx(5 * (1 - math.exp(-0.2)), rel=1e-15)
    assert ee.step_coefficients(0.01, 0.0, 0.0, 0.0) == (1.0, 0.0, 0.0, 0.0)  # no lag, white noise
    rng = np.random.default_rng(0)
    A, S = rng.normal(size=(4, 4)), rng.normal(size=(4, 4))
    want = A @ S @ A.T
    np.testing.assert_allclose(ee.congruence4(A, S, np.zeros((4, 4))), want, rtol=1e-12)

    log = simulate("dynamic", PRESETS["paper"], seed=2, duration_s=4.0)
    t = log.t.astype(float).copy()
    t[200:] += 0.004  # the step changes once
    z = log.incl.astype(float).copy()
    z[::9] = np.nan
    m = st.NoiseModel(1e-4, 1e-6, 0.05, 0.2, 0.05, drift_T_s=30.0, sine_law=True)
    n = len(t)

    def record():  # xp, Pp, xf, Pf, F, y, s: every step recorded
        return [np.zeros((n, 4)), np.zeros((n, 4, 4)), np.zeros((n, 4)), np.zeros((n, 4, 4)), np.zeros((n, 4, 4)),
                np.zeros(n), np.zeros(n)]

    args = (t, log.gyro.astype(float), z, m.q_angle, m.q_drift, m.incl_var, m.incl_corr_s, m.incl_lag_s, 1 / 30.0,
            0.0, True, m.quant_var, 100.0, 25.0, 0.0, 3, True)
    rec_c, rec_py = record(), record()
    assert st._kernel()(*args, *rec_c) == pytest.approx(st._model_loop(*args, *rec_py), rel=1e-12)
    for c, py in zip(rec_c, rec_py):
        np.testing.assert_allclose(c, py, rtol=1e-12, atol=1e-300)
    inp = model_inputs(m, t, z, log.true_angle)
    p = KalmanParams(q_angle=1e-4, q_drift=1e-6, r=0.05)
    out_c, out_py = np.empty(5), np.empty(5)
    common = (inp.t, inp.has, inp.dth, inp.sig, m.q_angle, m.q_drift, m.incl_var, m.incl_corr_s, m.incl_lag_s, 1 / 30.0,
              m.quant_var, p.q_angle, p.q_drift, p.r, p.p0_angle, p.p0_drift, p.p0_angle, p.p0_drift, 1.0)
    ee._kernel()(*common, out_c)
    ee._error_loop(*common, out_py)
    np.testing.assert_allclose(out_c, out_py, rtol=1e-12)
