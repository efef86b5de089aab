"""Fuzzing the filters' Python APIs with any floats: nan, inf, huge, tiny, any time steps.

Properties: ``update`` either refuses an argument (ValueError, the state unchanged) or
returns a finite estimate; the state stays finite and its covariance symmetric positive
definite (semi-definite where q = 0 lets it collapse); ``run`` either refuses the log
(ParameterError, the state unchanged) or returns finite estimates with positive
variances."""

from __future__ import annotations

import math
import warnings

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from tiltfusion.errors import ParameterError
from tiltfusion.estimators import AdaptiveTiltKalman, KalmanParams, TiltKalman

# any float, with the troublesome ones often
wild = st.one_of(st.floats(), st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e300, -1e300, 1e154, 1e10,
                                               math.nan, math.inf, -math.inf]))
plain = st.floats(-1e3, 1e3)
step = st.one_of(st.floats(0.0, 10.0), wild)
params = st.builds(
    KalmanParams,
    q_angle=st.one_of(st.just(0.0), st.floats(1e-12, 1e3)), q_drift=st.one_of(st.just(0.0), st.floats(1e-12, 1e3)),
    r=st.floats(1e-9, 1e5), drift_T_s=st.one_of(st.just(math.inf), st.floats(1e-3, 1e6)),
    gyro_timing=st.sampled_from(["current", "previous"]), p0_angle=st.floats(1e-9, 1e4),
    p0_drift=st.floats(1e-9, 1e4))
filters = st.sampled_from([TiltKalman, AdaptiveTiltKalman])


def make(cls, p):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # q = 0 and the like warn; that is tested elsewhere
        return cls(p)


def check_state(kf, strict: bool) -> None:
    angle, drift, p00, p01, p11, _ = kf._get_state()
    assert all(math.isfinite(v) for v in (angle, drift, p00, p01, p11)), kf._get_state()
    P = kf.P
    assert P[0, 1] == P[1, 0]
    eig = np.linalg.eigvalsh(P)
    scale = max(abs(p00), abs(p11), 1e-300)
    if strict:
        assert p00 > 0 and p11 > 0 and eig.min() >= -1e-9 * scale, P
    else:
        assert eig.min() >= -1e-6 * scale, P


@given(filters, params, st.lists(st.tuples(st.one_of(plain, wild), st.one_of(plain, wild, st.none()), step,
                                           st.one_of(st.just(0.0), wild)), max_size=40))
def test_update_refuses_or_stays_finite_and_positive_definite(cls, p, calls):
    kf = make(cls, p)
    strict = p.q_angle > 0 and p.q_drift > 0
    for g, i, dt, extra in calls:
        before = kf._get_state()
        args = (g, i, dt) + ((extra,) if cls is AdaptiveTiltKalman else ())
        try:
            e = kf.update(*args)
        except ValueError:
            assert kf._get_state() == before or all(
                a == b or (a != a and b != b) for a, b in zip(kf._get_state(), before))
            continue
        assert math.isfinite(e.angle) and math.isfinite(e.drift) and e.angle_var > 0 or not strict, e
        check_state(kf, strict)


@given(filters, params, st.integers(1, 60), st.data())
def test_run_refuses_or_gives_finite_estimates(cls, p, n, data):
    with np.errstate(all="ignore"):
        t = np.cumsum(data.draw(st.lists(st.one_of(st.floats(1e-6, 1.0), wild), min_size=n, max_size=n)))
    gyro = np.array(data.draw(st.lists(st.one_of(plain, st.floats(-1e6, 1e6), wild), min_size=n, max_size=n)))
    incl = np.array(data.draw(st.lists(st.one_of(plain, st.just(math.nan), wild), min_size=n, max_size=n)))
    kf = make(cls, p)
    good = (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0) and np.all(np.abs(t) <= 1e10)
            and np.all(np.abs(gyro) <= 1e6) and np.all(np.isnan(incl) | (np.abs(incl) <= 1e3)))
    before = kf._get_state()
    try:
        est = kf.run(t, gyro, incl)
    except ParameterError:
        assert not good, "a good log was refused"
        assert kf._get_state() == before
        return
    for name in ("angle", "rate", "drift", "angle_var", "drift_var"):
        assert np.all(np.isfinite(getattr(est, name))), name
    assert np.all(est.angle_var > 0) or not (p.q_angle > 0 and p.q_drift > 0)
    check_state(kf, p.q_angle > 0 and p.q_drift > 0)


@given(filters, params, st.lists(st.tuples(plain, st.one_of(plain, st.just(math.nan)), st.floats(0.0, 1.0)),
                                 min_size=1, max_size=30))
def test_run_and_update_agree(cls, p, rows):
    g, i, dt = (np.array(c) for c in zip(*rows))
    a, b = make(cls, p), make(cls, p)
    est = a.run_dt(dt, g, i)
    ups = [b.update(float(x), float(y), float(d)) for x, y, d in rows]
    np.testing.assert_array_equal(est.angle, [u.angle for u in ups])
    np.testing.assert_array_equal(est.angle_var, [u.angle_var for u in ups])
