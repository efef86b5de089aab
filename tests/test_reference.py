"""Every fast single-axis path equals the plain dense-matrix reference (tiltfusion.reference)
per step, on a noisy log where the update acts, the gate fires and readings are missing."""

import math

import numpy as np
import pytest

from tiltfusion import AdaptiveTiltKalman, KalmanParams, TiltKalman
from tiltfusion.reference import ReferenceAdaptiveTiltKalman, ReferenceTiltKalman, noisy_log as _noisy_log, compare

FIELDS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation_var")
CASES = [dict(gyro_timing=timing, drift_T_s=T) for timing in ("current", "previous") for T in (math.inf, 12.0)]


def _params(**kw):
    return KalmanParams(q_angle=0.01, q_drift=0.003, r=0.16, drift_c1_dps=1.0, drift_c2_dps=2.0, **kw)


def _assert_equal(fast, ref, tol=1e-9):
    for name in FIELDS:
        a, b = getattr(fast, name), getattr(ref, name)
        assert np.all(np.isfinite(a)), name
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(1.0, np.max(np.abs(b))), err_msg=name)
    np.testing.assert_array_equal(np.isnan(fast.innovation), np.isnan(ref.innovation))


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c['gyro_timing']}-T{c['drift_T_s']}")
def test_tiltkalman_batch_and_stream_equal_the_reference(case):
    t, gyro, incl, _ = _noisy_log(seed=3)
    kp = _params(**case)
    ref = ReferenceTiltKalman(kp).run(t, gyro, incl)
    _assert_equal(TiltKalman(kp).run(t, gyro, incl), ref)
    kf = TiltKalman(kp)
    steps = [kf.update(g, i, dt) for g, i, dt in zip(gyro, incl, np.diff(t, prepend=t[0]))]
    np.testing.assert_allclose([e.angle for e in steps], ref.angle, rtol=0, atol=1e-9)
    np.testing.assert_allclose([e.drift for e in steps], ref.drift, rtol=0, atol=1e-9)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c['gyro_timing']}-T{c['drift_T_s']}")
def test_adaptive_batch_equals_the_reference_with_the_gate_acting(case):
    t, gyro, incl, extra = _noisy_log(seed=4)
    kp = _params(**case)
    ref = ReferenceAdaptiveTiltKalman(kp).run(t, gyro, incl, extra)
    _assert_equal(AdaptiveTiltKalman(kp).run(t, gyro, incl, extra_var=extra), ref)
    # the case exercises the gate and the extra variance: without them the result differs
    plain = ReferenceTiltKalman(kp).run(t, gyro, incl)
    assert np.max(np.abs(plain.angle - ref.angle)) > 0.05


def test_the_check_is_sensitive():
    """A fast filter that differs from the reference by a 1 % change of one parameter fails
    the 1e-9 comparison by orders of magnitude (so the equalities above can fail)."""
    t, gyro, incl, _ = _noisy_log(seed=3)
    ref = ReferenceTiltKalman(_params()).run(t, gyro, incl)
    off = TiltKalman(_params().replace(q_drift=0.00303)).run(t, gyro, incl)
    assert np.max(np.abs(off.angle - ref.angle)) > 1e-6


def test_compare_reports_every_path_below_1e9():
    diffs = {k: v for k, v in compare(seed=1).items() if not k.startswith("Tilt3D")}  # test_reference_tilt3d
    assert len(diffs) == 12 and max(diffs.values()) < 1e-9
