"""The RTS smoother against filterpy's rts_smoother and against analytic facts."""

import numpy as np
import pytest

from tiltfusion import KalmanParams, TiltKalman, simulate
from tiltfusion.smoothing import smooth


@pytest.fixture(scope="module")
def log():
    return simulate("dynamic", seed=3)


@pytest.mark.parametrize("params", [KalmanParams(q_angle=1e-3, q_drift=1e-3, r=0.05), KalmanParams.paper()])
def test_against_filterpy(log, params):
    """filterpy's rts_smoother has no input term, so it runs on the deviation from the
    deterministic (input-driven) response x_det, an exact equivalent of our model."""
    from filterpy.kalman import KalmanFilter, rts_smoother

    t, g, z = log.t, log.gyro, log.incl.copy()
    z[::17] = np.nan  # some missing readings
    n, dt = len(t), 0.02
    inv_T = 0.0 if np.isinf(params.drift_T_s) else 1.0 / params.drift_T_s
    target = params.drift_c1_dps + params.drift_c2_dps
    a = 1.0 / (1.0 + dt * inv_T)
    F = np.array([[1.0, -dt], [0.0, a]])
    Q = np.diag([params.q_angle * dt, params.q_drift * dt])
    x_det = np.zeros((n, 2))
    x_det[0] = [params.angle0_deg, params.drift0_dps]
    for k in range(1, n):
        x_det[k] = F @ x_det[k - 1] + np.array([dt * g[k], a * dt * inv_T * target])
    f = KalmanFilter(dim_x=2, dim_z=1)
    f.x = np.zeros((2, 1))
    f.P = np.diag([params.p0_angle, params.p0_drift])
    f.H = np.array([[1.0, 0.0]])
    f.R = np.array([[params.r]])
    xs, Ps, Fs, Qs = [], [], [], []
    for k in range(n):
        if k:
            f.predict(F=F, Q=Q)
        if np.isfinite(z[k]):
            f.update(np.array([[z[k] - x_det[k, 0]]]))
        xs.append(f.x.copy())
        Ps.append(f.P.copy())
        Fs.append(F)
        Qs.append(Q)
    Fs = Fs[1:] + [F]  # filterpy's Fs[k] takes k to k+1
    Qs = Qs[1:] + [Q]
    xsm, Psm, _, _ = rts_smoother(np.array(xs), np.array(Ps), np.array(Fs), np.array(Qs))
    ours = smooth(params, t, g, z)
    np.testing.assert_allclose(ours.angle, xsm[:, 0, 0] + x_det[:, 0], atol=1e-9)
    np.testing.assert_allclose(ours.drift, xsm[:, 1, 0] + x_det[:, 1], atol=1e-9)
    np.testing.assert_allclose(ours.angle_var, Psm[:, 0, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.drift_var, Psm[:, 1, 1], rtol=1e-9, atol=1e-12)


def test_analytic_facts_and_gain(log):
    p = KalmanParams.paper()
    filt = TiltKalman(p).run(log.t, log.gyro, log.incl)
    sm = smooth(p, log.t, log.gyro, log.incl)
    assert np.all(sm.angle_var <= filt.angle_var * (1 + 1e-12))
    assert np.all(sm.drift_var <= filt.drift_var * (1 + 1e-12))
    assert sm.angle[-1] == filt.angle[-1] and sm.angle_var[-1] == filt.angle_var[-1]
    err = lambda a: np.sqrt(np.mean((a[50:] - log.true_angle[50:]) ** 2))
    assert err(sm.angle) < 0.5 * err(filt.angle)


def test_record_matches_run_bit_for_bit(log):
    for p in (KalmanParams(), KalmanParams.paper(), KalmanParams(gyro_timing="previous")):
        rec = TiltKalman(p).run_record(log.t, log.gyro, log.incl)
        est = TiltKalman(p).run(log.t, log.gyro, log.incl)
        assert np.array_equal(rec.posterior[:, 0], est.angle)
        assert np.array_equal(rec.posterior[:, 2], est.angle_var)
        assert np.array_equal(rec.posterior[:, 5], est.innovation, equal_nan=True)
