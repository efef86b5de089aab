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
       lagged(k) = lagged(k-1) + (1 - exp(-dt/lag)) (S(angle(k)) - lagged(k-1))
       noise(k)  = rho noise(k-1) + e,   rho = exp(-dt/tau_c),    var(noise) = sigma_i^2
       incl(k)   = lagged(k) + noise(k) + v,                      var(v) = quantisation

   (S: the inclinometer's sensitivity law, sine or linear, linearised: an extended
   Kalman filter). Parameters in logs; confidence intervals from the observed
   information (the finite-difference Hessian of the log-likelihood).
2. **Choose the filter** [angle, drift] settings that minimise the angle error against
   the identified model's RTS-smoothed angle. For the right model that is the same as
   minimising the error against the true angle: the smoother's error is orthogonal to
   every function of the data, so E|filter - truth|^2 = E|filter - smoothed|^2 +
   E|smoothed - truth|^2, and the second term does not depend on the filter.

With ``truth`` (a logged reference angle, e.g. motion capture) step 2 uses it directly
and step 1 is skipped: minimum RMSE, like MATLAB's ``tune``.

Units: angles deg, rates deg/s, time s; q_angle deg^2/s, q_drift (deg/s)^2/s, r deg^2.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import ParameterError, TiltfusionError
from .estimators.kalman import KalmanParams, TiltKalman

__all__ = ["NoiseModel", "Identified", "Consistency", "TuneResult", "TuningError", "identify", "nis_stats",
           "tune", "tune_to_truth", "naive_innovation_mle", "true_noise_reference", "angle_rmse", "SETTLE_S", "MIN_DURATION_S",
           "MAX_CORRECTION_S"]

#: the filter's lock-on time, left out of every angle-error figure [s]
SETTLE_S = 1.0
#: shortest log the tuner accepts [s]
MIN_DURATION_S = 10.0
MIN_SAMPLES = 200
#: the chi-square(1) 95 % bounds of one normalised innovation y^2/s
CHI2_1_95 = (0.000982069, 5.02389)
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


def _build_model_kernel():
    import numba

    @numba.njit(cache=True)
    def kernel(t, gyro, incl, qa, qd, var, tc, lag, inv_T, target, sine, quant, p0_angle, p0_drift,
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
        for i in range(n):
            for a_ in range(4):
                for b_ in range(4):
                    F[a_, b_] = 0.0
                    Q[a_, b_] = 0.0
            if i > 0:
                dt = t[i] - t[i - 1]
                a = 1.0 / (1.0 + dt * inv_T)
                th = x[0] + dt * (gyro[i] - x[1])
                b = a * (x[1] + dt * inv_T * target)
                al = 1.0 - math.exp(-dt / lag) if lag > 0 else 1.0
                if sine:
                    ind = math.sin(th * d2r) / d2r
                    c = math.cos(th * d2r)
                else:
                    ind = th
                    c = 1.0
                rho = math.exp(-dt / tc) if tc > 0 else 0.0
                F[0, 0] = 1.0
                F[0, 1] = -dt
                F[1, 1] = a
                F[2, 0] = al * c
                F[2, 1] = -al * c * dt
                F[2, 2] = 1.0 - al
                F[3, 3] = rho
                x[2] = (1.0 - al) * x[2] + al * ind
                x[0] = th
                x[1] = b
                x[3] = rho * x[3]
                g = al * c
                Q[0, 0] = qa * dt
                Q[0, 2] = g * qa * dt
                Q[2, 0] = g * qa * dt
                Q[2, 2] = g * g * qa * dt + 1e-9 * dt  # keeps Pp invertible for the smoother at lag 0
                Q[1, 1] = qd * dt
                Q[3, 3] = var * (1.0 - rho * rho)
                for r_ in range(4):  # P <- F P F' + Q, in place (no allocation per step)
                    for c_ in range(4):
                        acc = 0.0
                        for k_ in range(4):
                            acc += F[r_, k_] * P[k_, c_]
                        W[r_, c_] = acc
                for r_ in range(4):
                    for c_ in range(4):
                        acc = Q[r_, c_]
                        for k_ in range(4):
                            acc += W[r_, k_] * F[c_, k_]
                        P[r_, c_] = acc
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

    return kernel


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
                     m.drift_target_dps, m.sine_law, m.quant_var, 100.0, 25.0, _BURN, False,
                     _DUMMY2, _DUMMY3, _DUMMY2, _DUMMY3, _DUMMY3, _DUMMY1, _DUMMY1)


@dataclass
class ModelRun:
    """The sensor-error model's filter and smoother over a log: smoothed angle [deg] and
    drift [deg/s] and the filter's innovations [deg] with their variances [deg^2]."""

    angle: np.ndarray
    drift: np.ndarray
    innovation: np.ndarray
    innovation_var: np.ndarray


def smooth_model(m: NoiseModel, t, gyro, incl) -> ModelRun:
    """Filter and RTS-smooth a log with the sensor-error model."""
    from .smoothing import rts_backward

    n = len(t)
    xp, xf = np.empty((n, 4)), np.empty((n, 4))
    Pp, Pf, F = np.empty((n, 4, 4)), np.empty((n, 4, 4)), np.empty((n, 4, 4))
    y, s = np.empty(n), np.empty(n)
    inv_T = 0.0 if math.isinf(m.drift_T_s) else 1.0 / m.drift_T_s
    _kernel()(t, gyro, incl, m.q_angle, m.q_drift, m.incl_var, m.incl_corr_s, m.incl_lag_s, inv_T,
              m.drift_target_dps, m.sine_law, m.quant_var, 100.0, 25.0, _BURN, True, xp, Pp, xf, Pf, F, y, s)
    xs, _ = rts_backward(xf, Pf, xp, Pp, F)
    return ModelRun(xs[:, 0], xs[:, 1], y, s)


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


def identify(t, gyro, incl, *, drift: str | tuple[float, float] = "auto", sine_law: bool = True,
             quant_var: float = 1e-6, lag_s: float | None = None, start: dict | None = None) -> Identified:
    """Maximum-likelihood identification of the sensor-error model (module doc, step 1).

    drift:   ``"random-walk"``; ``"fit"`` (T and C1 + C2 by maximum likelihood; refused if
             the log shows no drift transient); ``"auto"`` (fit, kept where the likelihood
             ratio test against the random walk says so at 1 %); or a fixed
             ``(T [s], C1 + C2 [deg/s])`` from a calibration.
    lag_s:   hold the inclinometer lag fixed [s] (default: fitted if the log moves, else
             held at 0, where it does not matter).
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
    base = NoiseModel(q_angle=1.0, q_drift=1.0, incl_var=1.0, incl_corr_s=1.0, incl_lag_s=1.0,
                      sine_law=sine_law, quant_var=quant_var)
    counter = [0]

    def build(names, theta, fix):
        vals = dict(fix)
        for k, v in zip(names, theta):
            vals[k] = v if k == "drift_target_dps" else math.exp(v)
        return replace(base, **vals)

    def fit(names, fix, x0):
        lo = [math.log(_BOUNDS[k][0]) if k in _BOUNDS else -1e3 for k in names]
        hi = [math.log(_BOUNDS[k][1]) if k in _BOUNDS else 1e3 for k in names]

        def f(theta):
            counter[0] += 1
            val, _ = _model_nll(build(names, theta, fix), t, gyro, incl)
            return val if math.isfinite(val) else 1e300

        x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
        res = minimize(f, x0, method="L-BFGS-B", bounds=list(zip(lo, hi)), options=dict(maxiter=500))
        # polish: Nelder-Mead copes with the flat valleys where L-BFGS-B's gradient is noise
        res2 = minimize(f, res.x, method="Nelder-Mead",
                        options=dict(xatol=1e-3, fatol=1e-3, maxiter=200 * len(names)))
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
    theta, nll, lo, hi = fit(free, fixed, x0)
    names = list(free)
    if fit_drift:
        # the drift transient: start at a T a third of the log, target the late gyro mean
        dur = float(t[-1] - t[0])
        names_d = free + ["drift_T_s", "drift_target_dps"]
        fix_d = {k: v for k, v in fixed.items() if k not in ("drift_T_s", "drift_target_dps")}
        starts = [list(theta) + [math.log(dur * f_), float(np.median(gyro[-len(gyro) // 5:]))]
                  for f_ in (0.25,)]
        best_d = min((fit(names_d, fix_d, s) for s in starts), key=lambda r: r[1])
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
    identified:   the sensor-error model with intervals (None with ``truth``)
    filter_consistency: NIS of the tuned filter on the log
    reference_rmse_deg: the tuned filter's angle RMSE against the smoothed model angle
                  (or the truth) after the lock-on time
    seconds:      wall time of the tuning [s]
    """

    params: KalmanParams
    method: str
    identified: Identified | None
    filter_consistency: Consistency
    reference_rmse_deg: float
    seconds: float
    window: tuple[float, float]
    notes: list[str] = field(default_factory=list)


def tune(t, gyro, incl, *, truth=None, drift: str | tuple[float, float] = "auto", sine_law: bool = True,
         quant_var: float = 1e-6, base: KalmanParams | None = None) -> TuneResult:
    """Tune the filter on a log (module doc): without ``truth`` by the identified model's
    likelihood and its smoothed angle, with ``truth`` [deg] by minimum angle RMSE.

    ``drift`` as for :func:`identify` (with ``truth`` it picks the filter's drift model
    the same way, from the likelihood). The result's filter uses the identified drift
    model (T, C1, C2 with b(0) = C2 from the smoothed drift at the first sample)."""
    t0 = time.perf_counter()
    t, gyro, incl = _check_log(t, gyro, incl, "tune the filter")
    base = base or KalmanParams()
    ident = identify(t, gyro, incl, drift=drift, sine_law=sine_law, quant_var=quant_var)
    m = ident.model
    run = smooth_model(m, t, gyro, incl)
    b0 = float(run.drift[0])
    if math.isinf(m.drift_T_s):
        base = base.replace(drift_T_s=math.inf, drift_c1_dps=0.0, drift_c2_dps=0.0, drift0_dps=b0)
    else:
        base = base.replace(drift_T_s=m.drift_T_s, drift_c1_dps=m.drift_target_dps - b0, drift_c2_dps=b0,
                            drift0_dps=b0)
    start = {"q_angle": m.q_angle, "q_drift": max(m.q_drift, 1e-12), "r": m.white_equivalent_r(float(np.median(np.diff(t))))}
    if truth is None:
        params, err, _ = tune_to_truth(t, gyro, incl, run.angle, base, start, MAX_CORRECTION_S)
        method, ident_out = "likelihood", ident
    else:
        params, err, _ = tune_to_truth(t, gyro, incl, truth, base, start)
        method, ident_out = "truth", ident
    est = TiltKalman(params).run(t, gyro, incl)
    return TuneResult(params, method, ident_out, nis_stats(t, est.innovation, est.innovation_var), err,
                      time.perf_counter() - t0, (float(t[0]), float(t[-1])), list(ident.notes))


def true_noise_reference(profile) -> KalmanParams:
    """The filter that uses the simulator's true noise levels (docs/tuning.md): r the
    inclinometer's noise variance, q_angle = sigma_g^2 * Ts from the gyro's per-sample
    white noise, q_drift the drift's random-walk density, and the true drift model
    (T, C1, C2, started at b(0) = C2), for a :class:`~tiltfusion.sensors.SensorProfile`."""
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
