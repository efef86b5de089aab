"""The compiled streaming step (the optional extension ``tiltfusion.estimators._update``): its C is
kalman_step translated (export/update_ext.py, committed as estimators/_update_step.h), and it gives the
bits of the Python closure it replaces and of the batch ``run``, for every variant; without it (or with
TILTFUSION_NO_EXTENSION set) the closure runs. An install with a compiler builds it (setup.py); where
it is not built these tests skip, except under CI (CI=true), where they fail."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

from tiltfusion import AdaptiveTiltKalman, KalmanParams, TiltKalman
from tiltfusion.errors import ParameterError
from tiltfusion.estimators import extension, kalman
from tiltfusion.export.update_ext import HEADER, update_step_c
from tiltfusion.reference import noisy_log

VARIANTS = [(T, timing, adaptive) for T in (float("inf"), 12.0) for timing in ("current", "previous")
            for adaptive in (False, True)]
NO_EXT = extension.NO_EXTENSION_ENV


@pytest.fixture
def ext():
    if extension.ext is None:
        if os.environ.get("CI"):
            pytest.fail("the extension tiltfusion.estimators._update is not built (pip install -e . builds it)")
        pytest.skip("the extension is not built here (pip install -e . builds it)")
    return extension.ext


def _filter(T, timing, adaptive, compiled, monkeypatch):
    monkeypatch.setenv(NO_EXT, "0" if compiled else "1")
    p = KalmanParams(q_angle=0.01, q_drift=0.003, r=0.16, drift_T_s=T, drift_c1_dps=1.0, drift_c2_dps=2.0,
                     gyro_timing=timing)
    f = AdaptiveTiltKalman(p) if adaptive else TiltKalman(p)
    monkeypatch.delenv(NO_EXT)
    return f


def _stream(f, t, gyro, incl, extra, adaptive):
    dts = np.diff(t, prepend=t[0]).tolist()  # the batch's first sample of a fresh filter: dt = 0
    more = [(x,) for x in extra.tolist()] if adaptive else [()] * len(t)
    return np.array([f.update(g, i, d, *x) for g, i, d, x in zip(gyro.tolist(), incl.tolist(), dts, more)])


def test_the_committed_c_is_kalman_step_translated():
    """Regenerating _update_step.h gives the committed text (python -m tiltfusion.export.update_ext)."""
    text = HEADER.read_text(encoding="utf-8")
    assert text == update_step_c()
    # the C computes in double: a float32 literal would round any constant float32 cannot hold
    for lit in re.findall(r"\b(\d+\.\d*(?:e[-+]?\d+)?)f\b", text):
        assert float(np.float32(lit)) == float(lit), lit


def test_the_built_extension_is_the_committed_step(ext):
    digest = re.search(r'TF_UPDATE_STEP_DIGEST "(\w+)"', HEADER.read_text(encoding="utf-8")).group(1)
    assert ext.STEP_DIGEST == digest, "the built extension is stale: pip install -e . (or setup.py build_ext)"


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: "T%s-%s-adaptive%d" % v)
def test_compiled_update_gives_the_bits_of_the_closure_and_the_batch(ext, variant, monkeypatch):
    T, timing, adaptive = variant
    t, gyro, incl, extra = noisy_log(seed=3, n=3000)  # irregular steps, outliers (the gate fires), gaps
    fast, slow, batch = (_filter(*variant, c, monkeypatch) for c in (True, False, False))
    assert type(fast.update).__name__ == "builtin_function_or_method"
    assert type(slow.update).__name__ == "function"
    a = _stream(fast, t, gyro, incl, extra, adaptive)
    b = _stream(slow, t, gyro, incl, extra, adaptive)
    np.testing.assert_array_equal(a, b)  # every field, nan where nan
    assert fast._get_state() == slow._get_state()
    est = batch.run(t, gyro, incl, **({"extra_var": extra} if adaptive else {}))
    cols = np.array([est.angle, est.rate, est.drift, est.angle_var, est.drift_var, est.innovation,
                     est.innovation_var]).T
    np.testing.assert_array_equal(a, cols)
    # None, ints and numpy numbers take the slow path of the check, with the same result
    np.testing.assert_array_equal(fast.update(np.float64(1.5), None, 1), slow.update(np.float64(1.5), None, 1))
    assert fast._get_state() == slow._get_state()


def test_streaming_on_after_a_batch_run_and_the_state_setter(ext):
    t, gyro, incl, _ = noisy_log(seed=5, n=400)
    whole = TiltKalman().run(t, gyro, incl)
    f = TiltKalman()
    f.run(t[:250], gyro[:250], incl[:250])
    tail = [f.update(g, i, d).angle for g, i, d in zip(gyro[250:].tolist(), incl[250:].tolist(),
                                                        np.diff(t)[249:].tolist())]
    assert np.array_equal(tail, whole.angle[250:])
    with pytest.raises(ValueError, match="6 entries"):
        f._set_state((1.0, 2.0))
    assert f.angle == whole.angle[-1]


def test_the_estimate_is_the_named_tuple(ext):
    e = TiltKalman().update(gyro=1.2, incl=0.4, dt=0.02)
    assert type(e) is kalman.Estimate and e.angle_std == np.sqrt(e.angle_var) and e[0] == e.angle
    # the reading less the predicted angle, 0 + 0.02 s * 1 deg/s
    assert AdaptiveTiltKalman().update(1.0, 0.5, dt=0.02, extra_var=0.1).innovation == 0.5 - 0.02


@pytest.mark.parametrize("args", [(1.0, 0.0, -0.01), (float("nan"), 0.0, 0.01), (1.0, float("inf"), 0.01),
                                  (1.0, 0.0, 1e11), ("1", 0.0, 0.01), (1.0, np.zeros(2), 0.01), (True, 0.0, 0.01)])
def test_bad_arguments_are_refused_as_the_closure_refuses_them(ext, args, monkeypatch):
    fast, slow = (_filter(float("inf"), "current", False, c, monkeypatch) for c in (True, False))
    fast.update(1.0, 0.5, 0.01)
    slow.update(1.0, 0.5, 0.01)
    msgs = []
    for f in (fast, slow):
        with pytest.raises(ParameterError) as info:
            f.update(*args)
        msgs.append(str(info.value))
    assert msgs[0] == msgs[1]
    assert fast._get_state() == slow._get_state()  # both left as they were


def test_the_call_signature_is_the_closure_s(ext):
    u = TiltKalman().update
    with pytest.raises(TypeError, match="missing required argument 'dt'"):
        u(1.0, 0.0)
    with pytest.raises(TypeError, match="unexpected keyword argument 'extra_var'"):
        u(1.0, 0.0, 0.01, extra_var=0.0)
    with pytest.raises(TypeError, match="multiple values for argument 'incl'"):
        u(1.0, 0.0, incl=0.0, dt=0.01)
    with pytest.raises(TypeError, match="positional"):
        u(1.0, 0.0, 0.01, 0.0)
    a = AdaptiveTiltKalman().update
    with pytest.raises(ParameterError, match="extra_var"):
        a(1.0, 0.0, 0.01, -1.0)


def test_the_fallback_closure_runs_when_forced_or_not_built(monkeypatch):
    monkeypatch.setenv(NO_EXT, "1")
    assert not extension.enabled()
    forced = TiltKalman()
    assert type(forced.update).__name__ == "function"
    monkeypatch.delenv(NO_EXT)
    monkeypatch.setattr(extension, "ext", None)  # an install without a compiler
    assert not extension.enabled()
    t, gyro, incl, extra = noisy_log(seed=9, n=500)
    for f, adaptive in ((TiltKalman(), False), (AdaptiveTiltKalman(), True)):
        assert type(f.update).__name__ == "function"
        est = (AdaptiveTiltKalman() if adaptive else TiltKalman()).run(
            t, gyro, incl, **({"extra_var": extra} if adaptive else {}))
        np.testing.assert_array_equal(_stream(f, t, gyro, incl, extra, adaptive)[:, 0], est.angle)


def _imu_log():
    from tiltfusion.sim.imu import ImuMotion, simulate_imu

    # moving, bumped, noisy, biased, irregular steps, a still phase: the gate, velocity and rest updates act
    return simulate_imu(15.0, 200, ImuMotion(rate_dps=60, sway_mps2=0.5, bumps_per_s=0.5,
                                             gyro_bias_dps=(0.5, -0.3, 0.2), gyro_noise_dps_per_sqrt_hz=0.01,
                                             acc_noise_mps2_per_sqrt_hz=0.002, jitter=0.2, rest_s=((6.0, 10.0),)),
                        seed=2)


def test_tilt3d_update_from_c_gives_the_bits_of_the_closure_and_the_batch(ext, monkeypatch):
    from tiltfusion.estimators.tilt3d import Tilt3D, TiltSample

    log = _imu_log()
    dt = np.diff(log.t, prepend=log.t[0]).tolist()
    rows = [(*map(float, g), *map(float, a)) for g, a in zip(log.gyro, log.acc)]
    fast = Tilt3D()
    monkeypatch.setenv(NO_EXT, "1")
    slow = Tilt3D()
    monkeypatch.delenv(NO_EXT)
    a = [fast.update(*r, d) for r, d in zip(rows, dt)]
    b = [slow.update(*r, d) for r, d in zip(rows, dt)]
    # bound on the first call (a batch-only Tilt3D loads no step): C's, and the closure where switched off
    assert type(fast.update).__name__ == "builtin_function_or_method"
    assert type(slow.update).__name__ == "function" and slow.update.__name__ == "update"
    assert type(a[0]) is TiltSample and type(a[0].at_rest) is bool
    assert [s.at_rest for s in a] == [s.at_rest for s in b] and any(s.at_rest for s in a)
    np.testing.assert_array_equal(np.array([s[:14] for s in a]), np.array([s[:14] for s in b]))
    assert fast._get_state() == slow._get_state()
    est = Tilt3D().run(log.t, log.gyro, log.acc)
    np.testing.assert_array_equal(np.array([s[5:9] for s in a]), est.quat)
    np.testing.assert_array_equal(np.array([s.nis for s in a]), est.nis)
    # numpy numbers and ints are numbers; keywords as the closure's
    s1 = fast.update(np.float64(1.0), 0, 0, 0.0, 0.0, 9.81, dt=0.005)
    s2 = slow.update(np.float64(1.0), 0, 0, 0.0, 0.0, 9.81, dt=0.005)
    np.testing.assert_array_equal(np.array(s1[:14]), np.array(s2[:14]))


def test_tilt3d_update_from_c_refuses_as_the_closure(ext, monkeypatch):
    from tiltfusion.estimators.tilt3d import Tilt3D

    fast = Tilt3D()
    monkeypatch.setenv(NO_EXT, "1")
    slow = Tilt3D()
    msgs = []
    for f in (fast, slow):
        f.update(0.0, 0.0, 0.0, 0.0, 0.0, 9.81, 0.0)  # the first sample's dt is ignored
        with pytest.raises(ParameterError) as info:
            f.update(0.0, 0.0, 0.0, 0.0, 0.0, 9.81, 0.0)
        msgs.append(str(info.value))
    assert msgs[0] == msgs[1] == "dt must be > 0 after the first sample, got 0.0"
    assert fast._get_state() == slow._get_state()
    with pytest.raises(TypeError):
        fast.update(0.0, 0.0, 0.0, 0.0, 0.0, None, 0.01)
    with pytest.raises(TypeError, match="missing required argument 'dt'"):
        fast.update(0.0, 0.0, 0.0, 0.0, 0.0, 9.81)
