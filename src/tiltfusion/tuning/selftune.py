"""Tuning the filter from the data itself: q_angle, q_drift, r (and the drift model) with
no ground truth, or by minimum angle error where a reference angle is logged.

Why not simply maximise the likelihood of the [angle, drift] filter's own innovations?
Because that model is wrong for real inclinometers in a way that misleads it: their
noise is correlated (the WQ90's over about 35 ms) and they lag the tilt (0.15 s), so the
innovation likelihood is highest for a filter that follows the inclinometer closely
(it explains the correlated noise and the lag as angle motion): on the paper's sensors
that gives q_angle ~ 0.3 deg^2/s, a thousand times the gyro's, and an angle error worse
than the Arduino defaults (``benchmarks/bench_tuning.py`` shows it as "naive MLE").

So the tuner works in two steps (docs/tuning.md has the derivation):

1. **Identify** a sensor-error model that is right for these sensors, by maximising the
   exact Gaussian likelihood of its innovations (prediction-error decomposition, any
   time steps): state [angle, drift, lagged indicated angle, inclinometer noise],

       angle(k)  = angle(k-1) + dt (gyro(k) - drift(k-1)) + w,   var(w) = q_angle dt
       drift(k)  = a drift(k-1) + a dt (C1 + C2)/T + u,           var(u) = q_drift dt
       lagged(k) = al lagged(k-1) + (1 - cl) S(angle(k)) + (cl - al) S(angle(k-1)),
                   al = exp(-dt/lag), cl = (lag/dt)(1 - al)  (exact for S moving linearly in a step)
       noise(k)  = rho noise(k-1) + e,   rho = exp(-dt/tau_c),    var(noise) = sigma_i^2
       incl(k)   = lagged(k) + noise(k) + v,                      var(v) = quantisation

   (S: the inclinometer's sensitivity law, sine or linear, linearised: an extended
   Kalman filter). Parameters in logs; confidence intervals from the observed
   information (the finite-difference Hessian of the log-likelihood).
2. **Choose the filter** [angle, drift] settings by their expected error under the
   identified model, computed, not fitted (:mod:`tiltfusion.tuning.expected_error`: the joint
   covariance of the filter's error and the model's error states propagated exactly over
   the log), then fix their common scale so that the filter's own angle variance equals
   that error: ``angle_std`` is honest by construction. Where the identified model is the
   2-state one (no lag, white noise, linear law: nested-model likelihood-ratio tests
   decide) its values are used as they are. The lag, the correlation and, with
   ``sine_law="auto"``, the sensitivity law are decided from the log by likelihood.

With ``truth`` (a logged reference angle, e.g. motion capture) step 2 uses it directly
and step 1 is skipped: minimum RMSE, like MATLAB's ``tune``.

Units: angles deg, rates deg/s, time s; q_angle deg^2/s, q_drift (deg/s)^2/s, r deg^2.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from typing import TYPE_CHECKING

from tiltfusion.errors import ParameterError, TiltfusionError
from tiltfusion.estimators.kalman import KalmanParams, TiltKalman

from .expected_error import step_coefficients

if TYPE_CHECKING:
    from .expected_error import ExpectedError

__all__ = ["NoiseModel", "Identified", "Consistency", "TuneResult", "TuningError", "identify", "nis_stats",
           "tune", "tune_to_truth", "naive_innovation_mle", "true_noise_reference", "angle_rmse", "SETTLE_S", "MIN_DURATION_S",
           "MAX_CORRECTION_S", "choose_filter", "Choice", "model_filter", "ModelFilterRun", "NIS_OK"]

#: the filter's lock-on time, left out of every angle-error figure [s]
SETTLE_S = 1.0
#: shortest log the tuner accepts [s]
MIN_DURATION_S = 10.0
MIN_SAMPLES = 200
#: the chi-square(1) 95 % bounds of one normalised innovation y^2/s
CHI2_1_95 = (0.000982069, 5.02389)
#: chi-square(1) 99 %: the likelihood-ratio threshold of the nested-model tests
CHI2_1_99 = 6.63
_BURN = 3  # first measurements left out of the likelihood: the diffuse initial state


class TuningError(TiltfusionError):
    """The log cannot identify what was asked; the message says what data would."""


@dataclass(frozen=True)
class NoiseModel:
    """The sensor-error model the tuner identifies (see the module doc).

    q_angle:        density of the gyro's white noise integrated into the angle [deg^2/s]
                    (angle random walk squared; sigma_g^2 * Ts for per-sample noise sigma_g)
    q_drift:        random-walk density of the drift [(deg/s)^2/s] (rate random walk squared)
    incl_var:       variance of the inclinometer noise [deg^2]
    incl_corr_s:    correlation time of that noise [s] (first-order Gauss-Markov)
    incl_lag_s:     time constant of the inclinometer's lag [s]
    drift_T_s, drift_target_dps: the drift model (T, C1 + C2); T = inf: random walk only
    sine_law:       the inclinometer indicates degrees(sin(angle))
    quant_var:      white measurement variance from quantisation [deg^2], fixed
    """

    q_angle: float
    q_drift: float
    incl_var: float
    incl_corr_s: float
    incl_lag_s: float
    drift_T_s: float = math.inf
    drift_target_dps: float = 0.0
    sine_law: bool = False
    quant_var: float = 1e-6

    def gyro_noise_std_dps(self, ts_s: float) -> float:
        """The per-sample gyro white noise this density means at sampling period ``ts_s``."""
        return math.sqrt(self.q_angle / ts_s)

    def white_equivalent_r(self, ts_s: float) -> float:
        """Variance of the white noise with the inclinometer noise's low-frequency density
        at sampling period ``ts_s``: sigma^2 (1 + rho)/(1 - rho). A filter much slower than
        the correlation time sees only this part of the noise [deg^2]."""
        rho = math.exp(-ts_s / self.incl_corr_s) if self.incl_corr_s > 0 else 0.0
        return self.incl_var * (1 + rho) / (1 - rho)


# ----------------------------------------------------------------------------- the model's filter

_model_kernel = None


def _model_loop(t, gyro, incl, qa, qd, var, tc, lag, inv_T, target, sine, quant, p0_angle, p0_drift, drift0,
                burn, record, xp_out, Pp_out, xf_out, Pf_out, F_out, y_out, s_out):
    """Extended Kalman filter of the sensor-error model; returns (-log-likelihood, n)."""
    n = t.shape[0]
    x = np.zeros(4)
    P = np.zeros((4, 4))
    P[0, 0] = p0_angle
    P[2, 2] = p0_angle
    P[0, 2] = p0_angle
    P[2, 0] = p0_angle
    P[0, 0] += 1e-6
    P[1, 1] = p0_drift
    P[3, 3] = var
    x[1] = drift0
    F = np.zeros((4, 4))
    Q = np.zeros((4, 4))
    W = np.zeros((4, 4))
    ph = np.zeros(4)
    d2r = math.pi / 180.0
    nll = 0.0
    used = 0
    y = math.nan
    s = math.nan
    seen = 0
    dt_prev = -1.0
    a = al = cl = rho = 0.0
    for i in range(n):
        for a_ in range(4):
            for b_ in range(4):
                F[a_, b_] = 0.0
                Q[a_, b_] = 0.0
        if i > 0:
            dt = t[i] - t[i - 1]
            if dt != dt_prev:  # the step's constants, recomputed only when the step changes
                dt_prev = dt
                a, al, cl, rho = step_coefficients(dt, inv_T, lag, tc)
            th = x[0] + dt * (gyro[i] - x[1])
            b = a * (x[1] + dt * inv_T * target)
            if sine:
                ind = math.sin(th * d2r) / d2r
                c = math.cos(th * d2r)
                ind0 = math.sin(x[0] * d2r) / d2r
                c0 = math.cos(x[0] * d2r)
            else:
                ind = th
                c = 1.0
                ind0 = x[0]
                c0 = 1.0
            F[0, 0] = 1.0
            F[0, 1] = -dt
            F[1, 1] = a
            F[2, 0] = (1.0 - cl) * c + (cl - al) * c0
            F[2, 1] = -(1.0 - cl) * c * dt
            F[2, 2] = al
            F[3, 3] = rho
            x[2] = al * x[2] + (1.0 - cl) * ind + (cl - al) * ind0
            x[0] = th
            x[1] = b
            x[3] = rho * x[3]
            g = (1.0 - cl) * c
            Q[0, 0] = qa * dt
            Q[0, 2] = g * qa * dt
            Q[2, 0] = g * qa * dt
            Q[2, 2] = g * g * qa * dt + 1e-9 * dt  # keeps Pp invertible for the smoother at lag 0
            Q[1, 1] = qd * dt
            Q[3, 3] = var * (1.0 - rho * rho)
            # P <- F P F' + Q, in place, written out for F's seven nonzeros (the hot loop)
            f20, f21, f22 = F[2, 0], F[2, 1], F[2, 2]
            for c_ in range(4):
                W[0, c_] = P[0, c_] - dt * P[1, c_]
                W[1, c_] = a * P[1, c_]
                W[2, c_] = f20 * P[0, c_] + f21 * P[1, c_] + f22 * P[2, c_]
                W[3, c_] = rho * P[3, c_]
            for r_ in range(4):
                P[r_, 0] = W[r_, 0] - dt * W[r_, 1] + Q[r_, 0]
                P[r_, 1] = a * W[r_, 1] + Q[r_, 1]
                P[r_, 2] = f20 * W[r_, 0] + f21 * W[r_, 1] + f22 * W[r_, 2] + Q[r_, 2]
                P[r_, 3] = rho * W[r_, 3] + Q[r_, 3]
        if record:
            xp_out[i] = x
            Pp_out[i] = P
            F_out[i] = F
        z = incl[i]
        if z == z:
            y = z - x[2] - x[3]
            s = P[2, 2] + 2.0 * P[2, 3] + P[3, 3] + quant
            for r_ in range(4):
                ph[r_] = P[r_, 2] + P[r_, 3]
            for r_ in range(4):
                x[r_] += ph[r_] / s * y
            for r_ in range(4):
                for c_ in range(r_ + 1):
                    v_ = P[r_, c_] - ph[r_] * ph[c_] / s
                    P[r_, c_] = v_
                    P[c_, r_] = v_
            seen += 1
            if seen > burn:
                nll += 0.5 * (math.log(2.0 * math.pi * s) + y * y / s)
                used += 1
        else:
            y = math.nan
            s = math.nan
        if record:
            xf_out[i] = x
            Pf_out[i] = P
            y_out[i] = y
            s_out[i] = s
    return nll, used


def _build_model_kernel():
    import numba

    from tiltfusion.estimators.rewrite import compile_for_numba

    # step_coefficients inlined: an edit of it renames the kernel, so numba compiles it afresh
    return numba.njit(cache=True)(compile_for_numba(_model_loop, inline={"step_coefficients": step_coefficients}))


def _kernel():
    global _model_kernel
    if _model_kernel is None:
        _model_kernel = _build_model_kernel()
    return _model_kernel


_DUMMY2 = np.zeros((1, 4))
_DUMMY3 = np.zeros((1, 4, 4))
_DUMMY1 = np.zeros(1)


def _model_nll(m: NoiseModel, t, gyro, incl) -> tuple[float, int]:
    inv_T = 0.0 if math.isinf(m.drift_T_s) else 1.0 / m.drift_T_s
    return _kernel()(t, gyro, incl, m.q_angle, m.q_drift, m.incl_var, m.incl_corr_s, m.incl_lag_s, inv_T,
                     m.drift_target_dps, m.sine_law, m.quant_var, 100.0, 25.0, 0.0, _BURN, False,
                     _DUMMY2, _DUMMY3, _DUMMY2, _DUMMY3, _DUMMY3, _DUMMY1, _DUMMY1)


@dataclass
class ModelRun:
    """The sensor-error model's filter and smoother over a log: smoothed angle [deg] and
    drift [deg/s] and the filter's innovations [deg] with their variances [deg^2]."""

    angle: np.ndarray
    drift: np.ndarray
    innovation: np.ndarray
    innovation_var: np.ndarray
    drift_var0: float = math.nan  # the smoothed drift's variance at the first sample [(deg/s)^2]


def _model_record(m: NoiseModel, t, gyro, incl, drift0: float = 0.0, p0_drift: float = 25.0):
    n = len(t)
    xp, xf = np.empty((n, 4)), np.empty((n, 4))
    Pp, Pf, F = np.empty((n, 4, 4)), np.empty((n, 4, 4)), np.empty((n, 4, 4))
    y, s = np.empty(n), np.empty(n)
    inv_T = 0.0 if math.isinf(m.drift_T_s) else 1.0 / m.drift_T_s
    _kernel()(np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(gyro, dtype=float),
              np.ascontiguousarray(incl, dtype=float), m.q_angle, m.q_drift, m.incl_var, m.incl_corr_s,
              m.incl_lag_s, inv_T, m.drift_target_dps, m.sine_law, m.quant_var, 100.0, p0_drift, drift0, _BURN, True,
              xp, Pp, xf, Pf, F, y, s)
    return xp, Pp, xf, Pf, F, y, s


def smooth_model(m: NoiseModel, t, gyro, incl) -> ModelRun:
    """Filter and RTS-smooth a log with the sensor-error model."""
    from tiltfusion.estimators.rts import rts_backward

    xp, Pp, xf, Pf, F, y, s = _model_record(m, t, gyro, incl)
    xs, Ps = rts_backward(xf, Pf, xp, Pp, F)
    return ModelRun(xs[:, 0], xs[:, 1], y, s, float(Ps[0, 1, 1]))


@dataclass
class ModelFilterRun:
    """The sensor-error model's own (causal) filter over a log: angle [deg] and its
    variance [deg^2], drift [deg/s], innovations [deg] and their variances [deg^2]."""

    angle: np.ndarray
    angle_var: np.ndarray
    drift: np.ndarray
    innovation: np.ndarray
    innovation_var: np.ndarray


def model_filter(m: NoiseModel, t, gyro, incl, drift0: float = 0.0, p0_drift: float = 25.0) -> ModelFilterRun:
    """Run the sensor-error model as a filter: the optimal causal estimator under ``m``
    (for the simulations' true model: the exact-model filter of the benchmark), started
    at drift ``drift0`` [deg/s] with variance ``p0_drift`` [(deg/s)^2]."""
    _, _, xf, Pf, _, y, s = _model_record(m, t, gyro, incl, drift0, p0_drift)
    return ModelFilterRun(xf[:, 0].copy(), Pf[:, 0, 0].copy(), xf[:, 1].copy(), y, s)


def matched_mse(model, t, gyro, incl, settle_s: float = 1.0, drift0: float = 0.0, p0_drift: float = 25.0) -> float:
    """MSE of the optimal causal estimator under ``model``: the model's own filter (started
    at ``drift0`` with variance ``p0_drift``, as the candidate is), whose posterior angle
    variance is its true error variance under the model [deg^2]."""
    run = model_filter(model, t, gyro, incl, drift0, p0_drift)
    keep = np.asarray(t) >= t[0] + settle_s
    return float(np.mean(run.angle_var[keep]))


# ----------------------------------------------------------------------------- identification

@dataclass(frozen=True)
class Estimate1:
    """One identified parameter: the value, its 95 % confidence interval and its unit.
    ``identified`` is False where the log does not determine it (a flat likelihood, or
    the value held fixed); the interval is then (nan, nan)."""

    value: float
    low: float
    high: float
    unit: str
    identified: bool = True
    fixed: bool = False  # held at a given value (a calibration's, or 0 for a lag a still log cannot show)

    def ci95(self) -> list[float] | str:
        """The interval as a profile stores it: [low, high], else why there is none."""
        if self.identified:
            return [float(self.low), float(self.high)]
        return "held fixed" if self.fixed else "not determined by this log"

    def interval_text(self) -> str:
        """The interval as a summary line says it."""
        ci = self.ci95()
        return f"95 % CI {ci[0]:.4g} .. {ci[1]:.4g}" if isinstance(ci, list) else ci


@dataclass(frozen=True)
class Consistency:
    """Normalised innovation squared (NIS = y^2/s) of a filter over a log.

    mean:          its mean, 1 for a consistent filter
    inside_95:     the fraction of samples inside the chi-square(1) 95 % bounds (0.95 if consistent)
    t_windows, mean_windows, count_windows: the mean NIS in consecutive windows (their
                   centres [s] and sample counts), for a plot over time
    """

    mean: float
    inside_95: float
    t_windows: np.ndarray = field(repr=False)
    mean_windows: np.ndarray = field(repr=False)
    count_windows: np.ndarray = field(repr=False)


def nis_stats(t, innovation, innovation_var, window_s: float = 5.0, skip_s: float = SETTLE_S) -> Consistency:
    """NIS statistics of innovations (nan where there was no reading)."""
    t = np.asarray(t, dtype=float)
    ok = np.isfinite(innovation) & np.isfinite(innovation_var) & (t >= t[0] + skip_s)
    nis = innovation[ok] ** 2 / innovation_var[ok]
    tt = t[ok]
    if not len(nis):
        return Consistency(math.nan, math.nan, np.empty(0), np.empty(0), np.empty(0))
    inside = float(np.mean((nis >= CHI2_1_95[0]) & (nis <= CHI2_1_95[1])))
    edges = np.arange(tt[0], tt[-1] + window_s, window_s)
    idx = np.clip(np.searchsorted(edges, tt, side="right") - 1, 0, max(len(edges) - 1, 0))
    sums = np.bincount(idx, nis, minlength=len(edges))
    counts = np.bincount(idx, minlength=len(edges))
    keep = counts > 0
    return Consistency(float(np.mean(nis)), inside, edges[keep] + window_s / 2, sums[keep] / counts[keep],
                       counts[keep])


@dataclass
class Identified:
    """The sensor-error model found by maximum likelihood, with 95 % intervals.

    estimates: q_angle, q_drift, incl_var, incl_corr_s, incl_lag_s and, where fitted,
               drift_T_s and drift_target_dps, as :class:`Estimate1`
    loglik:    the maximised log-likelihood; n: measurements in it
    consistency: NIS of the model's filter at the optimum (close to 1 when the model fits)
    notes:     what was held fixed and why
    """

    model: NoiseModel
    estimates: dict[str, Estimate1]
    loglik: float
    n: int
    consistency: Consistency
    evaluations: int
    notes: list[str] = field(default_factory=list)


_UNITS = {"q_angle": "deg^2/s", "q_drift": "(deg/s)^2/s", "incl_var": "deg^2", "incl_corr_s": "s",
          "incl_lag_s": "s", "drift_T_s": "s", "drift_target_dps": "deg/s"}
# bounds of the log-parameters: wide, only to keep the optimiser in a sane region
_BOUNDS = {"q_angle": (1e-9, 1e2), "q_drift": (1e-12, 1e2), "incl_var": (1e-8, 1e3),
           "incl_corr_s": (1e-3, 5.0), "incl_lag_s": (1e-3, 5.0), "drift_T_s": (0.5, 1e4)}


def _check_log(t, gyro, incl, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.ascontiguousarray(t, dtype=float)
    gyro = np.ascontiguousarray(gyro, dtype=float)
    incl = np.ascontiguousarray(incl, dtype=float)
    if not (t.shape == gyro.shape == incl.shape and t.ndim == 1):
        raise ParameterError("t, gyro and incl must be 1-D arrays of one length")
    readings = int(np.isfinite(incl).sum())
    duration = float(t[-1] - t[0]) if len(t) else 0.0
    if duration < MIN_DURATION_S or readings < MIN_SAMPLES:
        raise TuningError(f"too short to {what}: {duration:.3g} s with {readings} inclinometer readings; "
                          f"need at least {MIN_DURATION_S:g} s and {MIN_SAMPLES} readings (a minute or more "
                          f"of normal motion is best)")
    if np.any(np.diff(t) <= 0):
        raise ParameterError("time stamps must increase")
    return t, gyro, incl


def has_motion(t, gyro, incl, noise_std_deg: float) -> bool:
    """Whether the log moves enough to identify the inclinometer's lag: the 1-s means
    of the inclinometer spread over more than 5 times its noise (or 1 deg)."""
    w = max(1, int(round(1.0 / np.median(np.diff(t)))))
    good = incl[np.isfinite(incl)]
    m = good[: len(good) // w * w].reshape(-1, w).mean(axis=1)
    return len(m) > 2 and float(np.std(m)) > max(5 * noise_std_deg / math.sqrt(w) * 3, 1.0)


def _initial_guess(t, gyro, incl, ts: float) -> dict[str, float]:
    """Rough moments to start the optimiser from: noise levels from differences."""
    good = np.isfinite(incl)
    di = np.diff(incl[good])
    dg = np.diff(gyro)
    s_i = 1.4826 * np.median(np.abs(di - np.median(di))) / math.sqrt(2)
    s_g = 1.4826 * np.median(np.abs(dg - np.median(dg))) / math.sqrt(2)
    return {"q_angle": max(s_g, 1e-3) ** 2 * ts, "q_drift": 1e-4, "incl_var": max(s_i, 1e-3) ** 2 * 2,
            "incl_corr_s": 0.05, "incl_lag_s": 0.05}


def identify(t, gyro, incl, *, drift: str | tuple[float, float] = "auto", sine_law: bool | str = "auto",
             quant_var: float = 1e-6, lag_s: float | None = None, start: dict | None = None,
             structure_tests: bool = True) -> Identified:
    """Maximum-likelihood identification of the sensor-error model (module doc, step 1).

    drift:   ``"random-walk"``; ``"fit"`` (T and C1 + C2 by maximum likelihood; refused if
             the log shows no drift transient); ``"auto"`` (fit, kept where the likelihood
             ratio test against the random walk says so at 1 %); or a fixed
             ``(T [s], C1 + C2 [deg/s])`` from a calibration.
    lag_s:   hold the inclinometer lag fixed [s] (default: fitted if the log moves, else
             held at 0, where it does not matter).
    sine_law: True/False (the profile says), or ``"auto"``: the log decides by likelihood.
    structure_tests: decide the lag and the noise correlation from the log by nested-model
             likelihood-ratio tests (each kept only if chi-square(1) > 6.63, 1 %; else 0).
    """
    from scipy.optimize import minimize

    t, gyro, incl = _check_log(t, gyro, incl, "tune the filter")
    ts = float(np.median(np.diff(t)))
    guess = dict(_initial_guess(t, gyro, incl, ts), **(start or {}))
    notes = []
    if lag_s is None and not has_motion(t, gyro, incl, math.sqrt(guess["incl_var"])):
        lag_s = 0.0
        notes.append("inclinometer lag held at 0: the log does not move enough to show it")
    free = ["q_angle", "q_drift", "incl_var", "incl_corr_s"] + (["incl_lag_s"] if lag_s is None else [])
    fixed = {"incl_lag_s": lag_s} if lag_s is not None else {}
    fit_drift = drift in ("fit", "auto")
    if drift == "random-walk" or fit_drift:
        fixed.update(drift_T_s=math.inf, drift_target_dps=0.0)
    elif isinstance(drift, tuple) and len(drift) == 2:
        fixed.update(drift_T_s=float(drift[0]), drift_target_dps=float(drift[1]))
        notes.append(f"drift model held at the calibration's T = {drift[0]:.4g} s, C1 + C2 = {drift[1]:.4g} deg/s")
    else:
        raise ParameterError(f"drift must be 'auto', 'fit', 'random-walk' or (T, C1 + C2), got {drift!r}")
    if sine_law not in (True, False, "auto"):
        raise ParameterError(f"sine_law must be True, False or 'auto', got {sine_law!r}")
    base = NoiseModel(q_angle=1.0, q_drift=1.0, incl_var=1.0, incl_corr_s=1.0, incl_lag_s=1.0,
                      sine_law=sine_law is True, quant_var=quant_var)
    counter = [0]

    def build(names, theta, fix):
        vals = dict(fix)
        for k, v in zip(names, theta):
            vals[k] = v if k == "drift_target_dps" else math.exp(v)
        return replace(base, **vals)

    def fit(names, fix, x0, polish=True, maxiter=500):
        lo = [math.log(_BOUNDS[k][0]) if k in _BOUNDS else -1e3 for k in names]
        hi = [math.log(_BOUNDS[k][1]) if k in _BOUNDS else 1e3 for k in names]

        def f(theta):
            counter[0] += 1
            val, _ = _model_nll(build(names, theta, fix), t, gyro, incl)
            return val if math.isfinite(val) else 1e300

        x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
        res = minimize(f, x0, method="L-BFGS-B", bounds=list(zip(lo, hi)), options=dict(maxiter=maxiter, ftol=1e-8))
        best = res
        if polish:  # Nelder-Mead copes with the flat valleys where L-BFGS-B's gradient is noise
            res2 = minimize(f, res.x, method="Nelder-Mead",
                            options=dict(xatol=1e-3, fatol=1e-3, maxiter=60 * len(names)))
            best = res2 if res2.fun <= res.fun else res
        return np.clip(best.x, lo, hi), best.fun, lo, hi

    # a coarse grid first: from a poor start the optimiser can settle in a far, wrong
    # valley (the lag and the correlation time trading places with the angle noise)
    import itertools

    axes = {"q_angle": (1e-5, 1e-3), "q_drift": (1e-6, 1e-3), "incl_var": (0.3 * guess["incl_var"], 3e-3, 3e-2, 0.3),
            "incl_corr_s": (0.02, 0.1), "incl_lag_s": (0.02, 0.2)}
    grid = [[math.log(guess[k]) for k in free]] + \
        [[math.log(v) for v in combo] for combo in itertools.product(*(axes[k] for k in free))]
    x0 = min(grid, key=lambda th: _model_nll(build(free, th, fixed), t, gyro, incl)[0])
    counter[0] += len(grid)
    theta, nll, lo, hi = fit(free, fixed, x0, polish=False)
    names = list(free)
    if fit_drift:
        # the drift transient: start at a T a third of the log, target the late gyro mean
        dur = float(t[-1] - t[0])
        names_d = free + ["drift_T_s", "drift_target_dps"]
        fix_d = {k: v for k, v in fixed.items() if k not in ("drift_T_s", "drift_target_dps")}
        starts = [list(theta) + [math.log(dur * f_), float(np.median(gyro[-len(gyro) // 5:]))]
                  for f_ in (0.25,)]
        best_d = min((fit(names_d, fix_d, s, polish=False) for s in starts), key=lambda r: r[1])
        lr = 2 * (nll - best_d[1])
        T_hat = math.exp(best_d[0][names_d.index("drift_T_s")])
        # chi-square(2) 99 %; a T beyond the log is a ramp, one at the search's lower bound a
        # constant drift (a step at power-on), neither the paper's transient
        visible = lr > 9.21 and 2 * _BOUNDS["drift_T_s"][0] < T_hat < 3 * dur
        if visible:
            theta, nll, lo, hi = best_d
            names, fixed = names_d, fix_d
        elif drift == "fit":
            raise TuningError(f"the log shows no drift transient to fit (likelihood ratio {lr:.3g}, needs > 9.2; "
                              f"T = {T_hat:.3g} s against a {dur:.3g} s log): record from power-on for at least "
                              f"three drift time constants, or use the random-walk drift")
        else:
            notes.append(f"drift model: random walk (no drift transient visible: likelihood ratio {lr:.3g} <= 9.2)")
    if structure_tests:
        # nested models: the lag and the correlated noise stay only where the log shows them
        for name, what in (("incl_lag_s", "inclinometer lag"), ("incl_corr_s", "correlated inclinometer noise")):
            if name not in names:
                continue
            names_r = [k for k in names if k != name]
            fix_r = dict(fixed, **{name: 0.0})
            # a few iterations do: a restricted fit stopped early only overstates the ratio
            # where the structure is plain (it is then kept); near the threshold it has converged
            th_r, nll_r, lo_r, hi_r = fit(names_r, fix_r, [theta[names.index(k)] for k in names_r], polish=False,
                                          maxiter=25)
            lr = 2 * (nll_r - nll)
            if lr < CHI2_1_99:
                theta, nll, lo, hi, names, fixed = th_r, min(nll_r, nll), lo_r, hi_r, names_r, fix_r
                notes.append(f"no {what} (likelihood ratio {lr:.3g} <= {CHI2_1_99}): held at 0")
    if sine_law == "auto":
        # the sine law and the linear one have the same parameters: the likelihood picks,
        # the sine law only on a clear margin (the linear law is the generic sensor's)
        lin_nll = nll
        base = replace(base, sine_law=True)
        th_s, nll_s, lo_s, hi_s = fit(names, fixed, theta, polish=False)
        lr = 2 * (lin_nll - nll_s)
        if lr > CHI2_1_99:
            theta, nll, lo, hi = th_s, nll_s, lo_s, hi_s
            notes.append(f"inclinometer sensitivity: sine law (likelihood ratio {lr:.3g} > {CHI2_1_99} over linear)")
        else:
            base = replace(base, sine_law=False)
    # one Nelder-Mead polish of the model kept (copes with the flat valleys where the
    # L-BFGS-B gradient is noise)
    th_p, nll_p, lo, hi = fit(names, fixed, theta, polish=True)
    if nll_p <= nll:
        theta, nll = th_p, nll_p
    model = build(names, theta, fixed)
    estimates = _intervals(lambda th: _model_nll(build(names, th, fixed), t, gyro, incl)[0], names, theta, lo, hi)
    for k in ("q_angle", "q_drift", "incl_var", "incl_corr_s", "incl_lag_s", "drift_T_s", "drift_target_dps"):
        if k not in estimates:
            estimates[k] = Estimate1(getattr(model, k), math.nan, math.nan, _UNITS[k], identified=False, fixed=True)
    if not estimates["incl_var"].identified:
        raise TuningError("the inclinometer noise did not converge to a determined value (the likelihood "
                          "is flat in it): the log needs more inclinometer readings, with gyro and "
                          "inclinometer that agree on the motion")
    for k, e in estimates.items():
        if not e.identified and k in names:
            notes.append(f"{k} is not determined by this log (at a bound of the search or a flat likelihood): "
                         f"{e.value:.3g} {e.unit}")
    run = smooth_model(model, t, gyro, incl)
    _, n_used = _model_nll(model, t, gyro, incl)
    return Identified(model, estimates, -nll, n_used, nis_stats(t, run.innovation, run.innovation_var),
                      counter[0], notes)


def _intervals(nll, names, theta, lo, hi, h: float = 1e-2, units: dict | None = None) -> dict[str, Estimate1]:
    """95 % intervals from the observed information: the inverse of the finite-difference
    Hessian of -log L in the log-parameters (linear for C1 + C2), mapped back. A parameter
    at a bound, or in a direction where the likelihood is flat, is marked not identified."""
    k = len(theta)
    inside = [not (theta[i] - lo[i] < 2 * h or hi[i] - theta[i] < 2 * h) for i in range(k)]
    idx = [i for i in range(k) if inside[i]]
    H = np.zeros((len(idx), len(idx)))
    f0 = nll(theta)
    steps = [h * (1.0 if names[i] != "drift_target_dps" else max(abs(theta[i]), 0.1)) for i in idx]

    def at(d):
        th = np.array(theta, dtype=float)
        for (i, step), di in zip(zip(idx, steps), d):
            th[i] += di * step
        return nll(th)

    for a in range(len(idx)):
        e = np.zeros(len(idx))
        e[a] = 1
        H[a, a] = (at(e) - 2 * f0 + at(-e)) / steps[a] ** 2
        for b in range(a):
            e2 = np.zeros(len(idx))
            e2[a] = e2[b] = 1
            e3 = np.zeros(len(idx))
            e3[a], e3[b] = 1, -1
            H[a, b] = H[b, a] = (at(e2) - at(e3) - at(-e3) + at(-e2)) / (4 * steps[a] * steps[b])
    var = np.full(len(idx), math.inf)
    if len(idx):
        w, V = np.linalg.eigh(H)
        good = w > 1e-8 * max(w.max(), 1e-300)
        cov = (V[:, good] / w[good]) @ V[:, good].T
        flat = V[:, ~good]
        var = np.where(np.any(np.abs(flat) > 0.1, axis=1) if flat.size else False, math.inf, np.diag(cov))
    out = {}
    for j, i in enumerate(range(k)):
        name, v = names[i], theta[i]
        unit = (units or _UNITS)[name]
        lin = name == "drift_target_dps"
        value = v if lin else math.exp(v)
        if i not in idx or not (var[idx.index(i)] < 4.0):  # a standard error over a factor e: not determined
            out[name] = Estimate1(value, math.nan, math.nan, unit, identified=False)
            continue
        sd = math.sqrt(max(var[idx.index(i)], 0.0))
        lo_, hi_ = (v - 1.96 * sd, v + 1.96 * sd)
        out[name] = Estimate1(value, lo_ if lin else math.exp(lo_), hi_ if lin else math.exp(hi_), unit)
    return out


# ----------------------------------------------------------------------------- choosing the filter

def _rmse(params: KalmanParams, t, gyro, incl, target, keep) -> float:
    e = TiltKalman(params).run(t, gyro, incl)
    d = e.angle[keep] - target[keep]
    return math.sqrt(float(np.mean(d * d)))


_FILTER_BOUNDS = {"q_angle": (1e-10, 1e2), "q_drift": (1e-12, 1e2), "r": (1e-6, 1e6)}

#: the slowest the tuned filter may correct its angle and its drift from the inclinometer
#: [s] when tuned without ground truth. On a log whose drift the identified model explains
#: exactly (a simulation, say) the best filter nearly ignores the inclinometer; tuned on the
#: first minutes and applied to hours, it would then never correct a drift that departs
#: from the model. For the [angle, drift] filter the angle loop's time constant is
#: sqrt(r*dt/q_angle) and the drift loop's (r*dt/q_drift)**(1/4) (r*dt: the inclinometer
#: noise density), so the bound is q_angle >= r*dt/tau^2 and q_drift >= r*dt/tau^4.
MAX_CORRECTION_S = 10.0


def _bounded(q_angle: float, q_drift: float, r: float, dt: float, tau_s: float | None) -> tuple[float, float, float]:
    if tau_s is None:
        return q_angle, q_drift, r
    density = r * dt
    return max(q_angle, density / tau_s ** 2), max(q_drift, density / tau_s ** 4), r


def tune_to_truth(t, gyro, incl, truth, base: KalmanParams = KalmanParams(),
                  start: dict | None = None, max_correction_s: float | None = None
                  ) -> tuple[KalmanParams, float, int]:
    """The q_angle, q_drift, r (drift model and initial state as in ``base``) that minimise
    the angle RMSE against ``truth`` [deg] after the lock-on time, with the filter's
    correction time constants at most ``max_correction_s`` [s] if given; returns the
    parameters, that RMSE [deg] and the number of filter runs."""
    from scipy.optimize import minimize

    t = np.ascontiguousarray(t, dtype=float)
    truth = np.asarray(truth, dtype=float)
    keep = (t >= t[0] + SETTLE_S) & np.isfinite(truth)
    if keep.sum() < MIN_SAMPLES:
        raise TuningError(f"too few reference angles to tune on: {int(keep.sum())} after the first "
                          f"{SETTLE_S:g} s; need at least {MIN_SAMPLES}")
    if float(np.ptp(truth[keep])) == 0.0 and float(np.ptp(gyro)) == 0.0:
        raise TuningError("neither the reference angle nor the gyro moves: nothing to tune on")
    names = ("q_angle", "q_drift", "r")
    lo = np.log([_FILTER_BOUNDS[k][0] for k in names])
    hi = np.log([_FILTER_BOUNDS[k][1] for k in names])
    runs = [0]
    dt = float(np.median(np.diff(t)))

    def params_of(theta) -> KalmanParams:
        q = _bounded(*np.exp(np.clip(theta, lo, hi)), dt, max_correction_s)
        return base.replace(**dict(zip(names, q)))

    def f(theta):
        runs[0] += 1
        return _rmse(params_of(theta), t, gyro, incl, truth, keep)

    grid = [np.log([qa, qd, r]) for qa in (1e-6, 1e-4, 1e-2) for qd in (1e-8, 1e-5, 1e-2) for r in (1e-2, 1.0, 1e2)]
    if start:
        grid.append(np.log([start[k] for k in names]))
    ranked = sorted(grid, key=f)[:2]
    best = None
    for x0 in ranked:
        res = minimize(f, x0, method="Nelder-Mead", options=dict(xatol=1e-3, fatol=1e-7, maxiter=600))
        if best is None or res.fun < best.fun:
            best = res
    return params_of(best.x), float(best.fun), runs[0]


@dataclass
class TuneResult:
    """What :func:`tune` found.

    params:       the tuned filter (put it in a profile's [filter] table)
    method:       "likelihood" (no ground truth) or "truth"
    identified:   the sensor-error model with intervals
    filter_consistency: NIS of the tuned filter on the log
    reference_rmse_deg: the tuned filter's angle RMSE: expected under the identified model
                  (likelihood), or against the truth, after the lock-on time
    seconds:      wall time of the tuning [s]
    expected:     the chosen filter's expected error under the identified model
                  (:class:`~tiltfusion.tuning.expected_error.ExpectedError`: MSE, NEES, NIS)
    expected_mse_deg2: E(angle error^2) of the chosen [angle, drift] filter under the model [deg^2]
    matched_mse_deg2:  the same for the optimal (model-matched) filter [deg^2]
    cost_ratio:   expected_mse_deg2 / matched_mse_deg2: what the 2-state structure costs
                  (1 where the model is the 2-state one; `filter` may use the model-matched
                  filter where it exceeds 1.05)
    scale:        the common factor applied to (q_angle, q_drift, r) so that the filter's own
                  angle variance equals its expected error variance
    choice:       "identified" (the model is the 2-state one: its values as they are),
                  "expected-error" (minimised), "fallback" (see warnings) or "truth"
    warnings:     one line each: a degenerate tuning and what data would pin it down
    """

    params: KalmanParams
    method: str
    identified: Identified | None
    filter_consistency: Consistency
    reference_rmse_deg: float
    seconds: float
    window: tuple[float, float]
    notes: list[str] = field(default_factory=list)
    expected: "ExpectedError | None" = None
    expected_mse_deg2: float = math.nan
    matched_mse_deg2: float = math.nan
    cost_ratio: float = math.nan
    scale: float = 1.0
    choice: str = ""
    warnings: list[str] = field(default_factory=list)


#: the filter NIS mean outside this range is reported as an inconsistent tuning
NIS_OK = (0.5, 2.0)


@dataclass(frozen=True)
class Choice:
    """The [angle, drift] filter chosen under a model, with its expected error."""

    params: KalmanParams
    expected: "ExpectedError"
    scale: float
    how: str
    warnings: list[str]


def _scaled(p: KalmanParams, c: float) -> KalmanParams:
    """All of the filter's variances times ``c``: its covariance is then ``c`` times as
    large at every step and its gains, so its estimates, are unchanged."""
    return p.replace(q_angle=p.q_angle * c, q_drift=p.q_drift * c, r=p.r * c, p0_angle=p.p0_angle * c,
                     p0_drift=p.p0_drift * c)


def choose_filter(m: NoiseModel, base: KalmanParams, t, incl, smoothed_angle,
                  max_correction_s: float | None = MAX_CORRECTION_S, drift_var0: float | None = None) -> Choice:
    """The [angle, drift] filter (drift model and initial state of ``base``) with the least
    expected angle error under ``m`` (:mod:`tiltfusion.tuning.expected_error`), its common scale
    then fixed so that its angle variance equals that error: honest by construction.
    Where ``m`` is the 2-state model itself (no lag, white noise, linear law) the
    identified values are used as they are. Degenerate outcomes (a search bound, worse
    than the plain defaults' ratios) fall back to the best honest candidate, with a warning."""
    from scipy.optimize import minimize

    from .expected_error import expected_error, model_inputs

    t = np.ascontiguousarray(t, dtype=float)
    inputs = model_inputs(m, t, incl, smoothed_angle)
    dt = float(np.median(np.diff(t)))
    if drift_var0 is not None:  # the filter starts from the smoothed drift: this is how well it is known
        base = base.replace(p0_drift=max(drift_var0, 1e-8))
    prior = (base.p0_angle, base.p0_drift)
    r_w = m.white_equivalent_r(dt) + m.quant_var
    names = ("q_angle", "q_drift")
    lo = np.log([_FILTER_BOUNDS[k][0] for k in names])
    hi = np.log([_FILTER_BOUNDS[k][1] for k in names])

    def params_of(qa, qd, r):
        qa, qd, r = _bounded(qa, qd, r, dt, max_correction_s)
        return base.replace(q_angle=float(qa), q_drift=float(qd), r=float(r))

    def ee(p):
        return expected_error(m, p, inputs, prior=prior)

    def honest(p: KalmanParams):
        e = ee(p)
        c = e.mse_deg2 / e.filter_var_deg2
        p2 = _scaled(p, c)
        return p2, ee(p2), c

    warnings: list[str] = []
    ident = params_of(m.q_angle, max(m.q_drift, 1e-12), r_w)
    exact = m.incl_lag_s == 0 and m.incl_corr_s == 0 and not m.sine_law
    if exact:
        p, e, c = honest(ident)
        return Choice(p, e, c, "identified", warnings)

    def f(theta):
        th = np.clip(theta, lo, hi)
        return ee(params_of(*np.exp(th), r_w)).mse_deg2

    starts = [np.log([max(m.q_angle, 1e-10), max(m.q_drift, 1e-12)])] + \
        [np.log([qa, qd]) for qa in (1e-5, 1e-3, 1e-1) for qd in (1e-8, 1e-5, 1e-2)]
    x0 = min(starts, key=f)
    res = minimize(f, x0, method="Nelder-Mead", options=dict(xatol=1e-3, fatol=1e-9, maxiter=400))
    th = np.clip(res.x, lo, hi)
    best = params_of(*np.exp(th), r_w)
    raw = np.exp(th)
    # a value lifted by the correction-time limit is held there on purpose, not by the search
    at_bound = [k for k, v, a, b, x in zip(names, th, lo, hi, raw)
                if (v - a < 1e-2 or b - v < 1e-2) and getattr(best, k) <= x * (1 + 1e-9)]
    defaults = params_of(KalmanParams().q_angle, KalmanParams().q_drift, KalmanParams().r)
    mse_best = ee(best).mse_deg2
    mse_def = ee(defaults).mse_deg2
    how = "expected-error"
    if at_bound or mse_best > mse_def:
        why = (f"{', '.join(at_bound)} at a search bound" if at_bound else
               f"the minimum ({math.sqrt(mse_best):.3g} deg RMS) is worse than the plain defaults' "
               f"({math.sqrt(mse_def):.3g} deg)")
        cands = [ident, defaults] + ([] if at_bound else [best])
        best = min(cands, key=lambda p: ee(p).mse_deg2)
        how = "fallback"
        warnings.append(f"degenerate tuning: {why}; using the "
                        f"{'identified values' if best is ident else 'defaults' if best is defaults else 'minimum'}"
                        f" made honest instead (a longer log with more motion, or a calibration, pins it down)")
    p, e, c = honest(best)
    return Choice(p, e, c, how, warnings)


def _upper_bound_q_angle(m: NoiseModel, t, gyro, incl) -> float:
    """The largest q_angle [deg^2/s] whose log-likelihood (the other parameters held) is
    within 1.92 (chi-square(1) 95 %/2) of the model's: steps of a factor 2 from the floor."""
    base, _ = _model_nll(m, t, gyro, incl)
    q = m.q_angle
    while q < _BOUNDS["q_angle"][1]:
        nxt = q * 2.0
        if _model_nll(replace(m, q_angle=nxt), t, gyro, incl)[0] - base > 1.92:
            return q
        q = nxt
    return q


def tune(t, gyro, incl, *, truth=None, drift: str | tuple[float, float] = "auto", sine_law: bool | str = "auto",
         quant_var: float = 1e-6, base: KalmanParams | None = None) -> TuneResult:
    """Tune the filter on a log (module doc): without ``truth`` by the identified model's
    likelihood and the expected error under it, with ``truth`` [deg] by minimum angle RMSE.

    ``drift`` as for :func:`identify` (with ``truth`` it picks the filter's drift model
    the same way, from the likelihood); ``sine_law`` True/False or "auto" (decided by
    likelihood). The result's filter uses the identified drift model (T, C1, C2 with
    b(0) = C2 from the smoothed drift at the first sample)."""
    from tiltfusion.tuning.expected_error import expected_error, model_inputs

    t0 = time.perf_counter()
    t, gyro, incl = _check_log(t, gyro, incl, "tune the filter")
    base = base or KalmanParams()
    ident = identify(t, gyro, incl, drift=drift, sine_law=sine_law, quant_var=quant_var)
    m = ident.model
    warnings: list[str] = []
    if m.q_angle <= _BOUNDS["q_angle"][0] * 1.01:
        # a gyro "without noise" is the search's floor, not a finding: take the largest gyro
        # noise the log allows instead, the 95 % upper bound (log-likelihood 1.92 below the best)
        q_up = _upper_bound_q_angle(m, t, gyro, incl)
        warnings.append(f"the log does not determine the gyro's noise (q_angle at the search floor "
                        f"{m.q_angle:.3g} deg^2/s): using its 95 % upper bound {q_up:.3g} deg^2/s; a longer log "
                        f"with motion, or a calibration, pins it down")
        m = replace(m, q_angle=q_up)
    run = smooth_model(m, t, gyro, incl)
    b0 = float(run.drift[0])
    if math.isinf(m.drift_T_s):
        base = base.replace(drift_T_s=math.inf, drift_c1_dps=0.0, drift_c2_dps=0.0, drift0_dps=b0)
    else:
        base = base.replace(drift_T_s=m.drift_T_s, drift_c1_dps=m.drift_target_dps - b0, drift_c2_dps=b0,
                            drift0_dps=b0)
    notes = list(ident.notes)
    ch = choose_filter(m, base, t, incl, run.angle, drift_var0=run.drift_var0)
    if truth is None:
        params, expected, scale, how = ch.params, ch.expected, ch.scale, ch.how
        warnings += ch.warnings
        err = math.sqrt(expected.mse_deg2)
        method = "likelihood"
    else:
        # minimum RMSE on the truth, from the expected-error choice (its start, and its prior)
        start = {"q_angle": ch.params.q_angle, "q_drift": ch.params.q_drift, "r": ch.params.r}
        params, err, _ = tune_to_truth(t, gyro, incl, truth, ch.params, start)
        expected = expected_error(m, params, model_inputs(m, t, incl, run.angle),
                                  prior=(ch.params.p0_angle / ch.scale, ch.params.p0_drift / ch.scale))
        scale, how, method = ch.scale, "truth", "truth"
    matched = matched_mse(m, t, gyro, incl, SETTLE_S, drift0=b0, p0_drift=params.p0_drift / scale)
    est = TiltKalman(params).run(t, gyro, incl)
    cons = nis_stats(t, est.innovation, est.innovation_var)
    if truth is None and not (NIS_OK[0] <= cons.mean <= NIS_OK[1]):
        cause = (f"the identified lag ({m.incl_lag_s:.3g} s) and noise correlation ({m.incl_corr_s:.3g} s) "
                 f"are beyond the [angle, drift] filter, whose angle_std is kept honest instead; the "
                 f"model-matched filter is consistent in both"
                 if (m.incl_lag_s > 0 or m.incl_corr_s > 0) else
                 "the log departs from the identified model (a longer log, or a calibration, pins it down)")
        warnings.append(f"filter NIS mean {cons.mean:.3g} is outside [{NIS_OK[0]:g}, {NIS_OK[1]:g}]: {cause}")
    return TuneResult(params, method, ident, cons, err, time.perf_counter() - t0, (float(t[0]), float(t[-1])),
                      notes, expected, expected.mse_deg2, matched, expected.mse_deg2 / matched, scale, how,
                      warnings)


def true_noise_reference(profile) -> KalmanParams:
    """The filter that uses the simulator's true noise levels (docs/tuning.md): r the
    inclinometer's noise variance, q_angle = sigma_g^2 * Ts from the gyro's per-sample
    white noise, q_drift the drift's random-walk density, and the true drift model
    (T, C1, C2, started at b(0) = C2), for a :class:`~tiltfusion.sensors.models.SensorProfile`."""
    g, inc = profile.gyro, profile.inclinometer
    return KalmanParams(q_angle=g.noise_std_dps ** 2 * profile.adc.ts_s, q_drift=g.drift_rw_dps_per_sqrt_s ** 2,
                        r=inc.noise_std_deg ** 2, drift_T_s=g.drift_T_s, drift_c1_dps=g.drift_c1_dps,
                        drift_c2_dps=g.drift_c2_dps, drift0_dps=g.drift_c2_dps)


def angle_rmse(params: KalmanParams, t, gyro, incl, truth) -> float:
    """Angle RMSE [deg] of the filter against ``truth`` after the lock-on time."""
    t = np.asarray(t, dtype=float)
    return _rmse(params, t, gyro, incl, np.asarray(truth, dtype=float), t >= t[0] + SETTLE_S)


def naive_innovation_mle(t, gyro, incl, base: KalmanParams = KalmanParams()) -> KalmanParams:
    """For comparison only: q_angle, q_drift, r maximising the likelihood of the [angle,
    drift] filter's own innovations, as if its white-noise model were right (module doc)."""
    from scipy.optimize import minimize

    t, gyro, incl = _check_log(t, gyro, incl, "tune the filter")
    names = ("q_angle", "q_drift", "r")

    def f(theta):
        e = TiltKalman(base.replace(**dict(zip(names, np.exp(np.clip(theta, -30, 10)))))).run(t, gyro, incl)
        ok = np.isfinite(e.innovation)
        ok[np.flatnonzero(ok)[:_BURN]] = False
        y, s = e.innovation[ok], e.innovation_var[ok]
        return 0.5 * float(np.sum(np.log(2 * math.pi * s) + y * y / s))

    res = minimize(f, np.log([1e-3, 1e-3, 0.03]), method="Nelder-Mead", options=dict(maxiter=1500))
    return base.replace(**dict(zip(names, np.exp(np.clip(res.x, -30, 10)))))
