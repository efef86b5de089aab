"""MatchedFilter's fast paths (numba batch, streaming, exported C) held to its plain dense-matrix
reference (tiltfusion.reference.ReferenceMatchedFilter) per step, on noisy logs where the update,
the clip bound, the Huber weight, held readings and the adaptive variance all act."""

from __future__ import annotations

import inspect
import linecache
import subprocess
import textwrap

import numpy as np
import pytest
from c_double import GCC, build_double, csv_text, read_csv

from helpers import assert_close
from tiltfusion.estimators import matched, matched_step
from tiltfusion.estimators.matched import MatchedFilter, MatchedParams, transition_matrices
from tiltfusion.export.c import export_c
from tiltfusion.estimators.rewrite import inline_body as function_body
from tiltfusion.reference import ReferenceMatchedFilter
from tiltfusion.reference.matched import EVERY_BRANCH, matched_log
from tiltfusion.sensors.models import get_profile
from tiltfusion.estimators.kalman import KalmanParams

TOL = 1e-9
FIELDS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")
CASES = {
    "every branch": (EVERY_BRANCH, False),
    "held readings, linear, no lever arm": (EVERY_BRANCH.replace(held_readings=True, adapt_rate=0.0, sine_law=False,
                                                                 lever_arm_m=0.0, incl_corr_s=0.0), True),
    "white, random-walk drift": (MatchedParams(q_angle=0.01, q_drift=1e-3, incl_var=0.3, robust_k=3.0), False),
}


def _stream(p, t, gyro, incl) -> np.ndarray:
    f = MatchedFilter(p)
    return np.array([tuple(f.update(float(g), float(z), float(d)))
                     for g, z, d in zip(gyro, incl, np.diff(t, prepend=t[0]))])


def _close(a, b, what):
    assert_close(a, b, what, TOL)


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("seed", [3, 11])
def test_batch_and_streaming_equal_the_reference(case, seed):
    p, held = CASES[case]
    t, gyro, incl = matched_log(seed, held=held)
    ref = ReferenceMatchedFilter(p)
    r = ref.run(t, gyro, incl)
    c = ref.counts
    assert c["updates"] > 1000 and c["huber"] > 20, c  # the update and the Huber weight act
    if np.isfinite(p.gyro_range_dps):
        assert c["clipped"] > 100, c
    if held:
        assert c["held"] > 1000, c
    fast = MatchedFilter(p)
    b = fast.run(t, gyro, incl)
    s = _stream(p, t, gyro, incl)
    for k, name in enumerate(FIELDS):
        _close(getattr(b, name), getattr(r, name), f"run {name}")
        _close(s[:, k], getattr(r, name), f"update {name}")
    assert fast.nll == pytest.approx(ref.nll, rel=TOL)


def test_transition_is_the_steps_jacobian():
    """F as the smoother builds it (F_ENTRIES) is d x'/d x of the prediction, and the
    prediction's covariance is the dense F P F' + Q: F's structure is written once."""
    p = EVERY_BRANCH
    consts = p.constants()
    rng = np.random.default_rng(5)
    A = rng.normal(size=(4, 4))
    P = A @ A.T + np.eye(4)
    x = np.array([12.0, 1.5, 11.0, 0.3])
    state = lambda x, P: (*x, 7.0, 0.0, np.nan, 1.0, *P[np.triu_indices(4)])  # noqa: E731
    dt, gyro = 0.013, 14.0
    new, f = matched_step.matched_predict(*state(x, P), gyro, dt, *consts)
    F = transition_matrices(np.array([f[1:]]))[0]
    J = np.empty((4, 4))
    for j in range(4):
        h = 1e-6 * max(1.0, abs(x[j]))
        up, down = x.copy(), x.copy()
        up[j] += h
        down[j] -= h
        J[:, j] = (np.array(matched_step.matched_predict(*state(up, P), gyro, dt, *consts)[0][:4])
                   - np.array(matched_step.matched_predict(*state(down, P), gyro, dt, *consts)[0][:4])) / (2 * h)
    np.testing.assert_allclose(F, J, atol=1e-7)
    # Q from the prediction at P = 0 ...
    Q = np.zeros((4, 4))
    Q[np.triu_indices(4)] = matched_step.matched_predict(*state(x, np.zeros((4, 4))), gyro, dt, *consts)[0][8:]
    Q = Q + np.triu(Q, 1).T
    Pn = np.zeros((4, 4))
    Pn[np.triu_indices(4)] = new[8:]
    np.testing.assert_allclose(Pn + np.triu(Pn, 1).T, F @ P @ F.T + Q, rtol=1e-13, atol=1e-13)


def test_smoother_uses_the_same_transition():
    t, gyro, incl = matched_log(2, n=400)
    est, rec, F = MatchedFilter(EVERY_BRANCH).run_record(t, gyro, incl)
    ref = ReferenceMatchedFilter(EVERY_BRANCH).run(t, gyro, incl)
    _close(est.angle, ref.angle, "recorded run")
    np.testing.assert_array_equal(rec.posterior[:, 0], est.angle)
    assert F.shape == (400, 4, 4) and np.all(F[1:, 0, 1] == -np.diff(t))


@pytest.mark.skipif(GCC is None, reason="needs gcc")
@pytest.mark.parametrize("case", ["every branch", "held readings, linear, no lever arm"])
def test_exported_c_equals_the_reference(tmp_path, case):
    """The C export's translated step, built in double, per sample to 1e-9 of the reference."""
    p, held = CASES[case]
    t, gyro, incl = matched_log(4, held=held)
    export_c(tmp_path, KalmanParams(), get_profile("paper"), filters=("matched",), matched_params=p)
    exe = build_double(tmp_path, ["extras/tf_log_matched.c", "tf_matched.c"])
    (tmp_path / "log.csv").write_text(csv_text("t,gyro,incl", t, gyro, incl))
    c = read_csv(subprocess.run([str(exe), str(tmp_path / "log.csv")], check=True, capture_output=True,
                                text=True).stdout)
    r = ReferenceMatchedFilter(p).run(t, gyro, incl)
    _close(c["angle"], r.angle, "C angle")
    _close(c["drift"], r.drift, "C drift")
    _close(c["angle_std"] ** 2, r.angle_var, "C angle_var")


MUTATIONS = [  # (function, the text, its mutation): each a plausible slip in the equations
    ("matched_predict", "(2.0 * nc - 1.0)", "(2.0 * nc)"),                # the clip episode's variance
    ("matched_predict", "f21 = -(gc * dt)", "f21 = -gc * dt * 0.5"),     # one F entry
    ("matched_predict", "p12 = f20 * a10 + f21 * a11 + f22 * a12", "p12 = f20 * a10 + f21 * a11"),
    ("matched_update", "s = s * sqrt(y * y / s) / rk", "s = s * y * y / s / rk"),   # Huber's weight
    ("matched_update", "cj = 2.0 - s0 / s", "cj = 1.0"),                  # the covariance after it
    ("matched_update", "e = atan2(fa, fb) * R2D - th", "e = atan2(fa, fb) * R2D"),  # the lever arm
]


@pytest.mark.parametrize("fn, text, mutant", MUTATIONS)
def test_a_mutated_step_fails_the_comparison(monkeypatch, fn, text, mutant):
    """The comparison can fail: each mutation of the step, run through the streaming path,
    leaves the reference by far more than the tolerance."""
    src = textwrap.dedent(inspect.getsource(getattr(matched_step, fn)))
    assert text in src
    ns = dict(vars(matched_step))
    name, mutated = f"<mutant {fn}>", src.replace(text, mutant)
    linecache.cache[name] = (len(mutated), None, mutated.splitlines(True), name)  # the rewriter reads the source
    exec(compile(mutated, name, "exec"), ns)
    monkeypatch.setattr(matched, fn, ns[fn])
    t, gyro, incl = matched_log(3, n=1500)
    r = ReferenceMatchedFilter(EVERY_BRANCH).run(t, gyro, incl)
    try:
        s = _stream(EVERY_BRANCH, t, gyro, incl)
    except ValueError:  # a negative variance under a square root: caught too
        return
    worst = max(np.nanmax(np.abs(s[:, 0] - r.angle)), np.nanmax(np.abs(s[:, 3] / r.angle_var - 1)))
    assert worst > 1e-4


def test_function_body_is_what_the_c_translates():
    body = function_body(matched_step.matched_update)
    assert body.startswith("y = NAN") and "return" not in body and "'''" not in body and '"""' not in body
