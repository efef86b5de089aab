"""Fitting the model-matched filter to a log, and deciding whether to use it.

:func:`tiltfusion.tuning.identify` finds the sensor-error model (noise densities, lag,
correlated noise, drift). :func:`fit_matched` adds what that model does not cover,
each decided from the log itself (docs/tuning.md, "The model-matched filter"):

* **held readings**: a slower sensor's samples repeated between its updates (most
  readings repeat the one before and the changes come at a regular spacing) are used
  once, at the row where they change;
* **a clipping gyro**: samples at the range (the profile's, or the log's own plateau:
  at least 3 samples at exactly the largest |gyro|) get the excess-rate model, its scale
  ``clip_rate_std_dps`` by maximum likelihood;
* **an accelerometer on a moving body**: the lever arm L of the tangential and
  centripetal terms, kept where the likelihood ratio against L = 0 passes the
  chi-square(1) 99 % level (6.63);
* **heavy tails**: where the normalised innovations' kurtosis exceeds 6 (a Gaussian's is
  3), the Huber update with k = ``ROBUST_K``.

Where any of these is found, the noise parameters are refitted jointly with them by the
matched filter's own likelihood (the same as the identification's where the extensions
are off: the tests check it to rounding).

:func:`compare` estimates the mean-square angle error of a filter without truth: under
the fitted model, E|f - truth|^2 = E|f - smoothed|^2 + E|smoothed - truth|^2 (the
smoother's error is orthogonal to every function of the data), and the second term is
the smoother's own variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .estimators.matched import MatchedFilter, MatchedParams, looks_held
from .tuning import SETTLE_S

__all__ = ["MatchedFit", "AutoFilter", "fit_matched", "clip_range", "compare", "choose", "auto_filter", "ROBUST_K",
           "MATCHED_GAIN", "NIS_BAND"]

#: the Huber threshold of the robust update [innovation sigmas]
ROBUST_K = 2.0
#: the 2-state filter must cost more than this factor in expected MSE for `filter` to
#: use the model-matched one instead
MATCHED_GAIN = 1.05
_LR_99 = 6.63


@dataclass
class MatchedFit:
    """What :func:`fit_matched` found: the filter's parameters, the negative
    log-likelihood, and notes on what was detected."""

    params: MatchedParams
    nll: float
    notes: list[str] = field(default_factory=list)

    @property
    def extended(self) -> bool:
        """Whether anything beyond the identified model was found."""
        p = self.params
        return p.held_readings or math.isfinite(p.gyro_range_dps) or p.lever_arm_m > 0 or math.isfinite(p.robust_k)


def clip_range(gyro, range_dps: float | None = None) -> float:
    """The range at which this log's gyro clips [deg/s], inf if it never does: ``range_dps``
    (the profile's) where at least 3 samples reach it, else the log's own plateau."""
    a = np.abs(np.asarray(gyro, dtype=float))
    a = a[np.isfinite(a)]
    if not len(a):
        return math.inf
    if range_dps is not None and math.isfinite(range_dps) and np.count_nonzero(a >= range_dps * (1 - 1e-9)) >= 3:
        return float(range_dps)
    top = float(a.max())
    if top > 20.0 and np.count_nonzero(a >= top) >= 3:
        return top * (1 - 1e-12)
    return math.inf


def _nll(p: MatchedParams, t, gyro, z) -> float:
    f = MatchedFilter(p)
    f.run(t, gyro, z)
    return f.nll if math.isfinite(f.nll) else 1e300


def _kurtosis(p: MatchedParams, t, gyro, z) -> float:
    e = MatchedFilter(p.replace(robust_k=math.inf)).run(t, gyro, z)
    ok = np.isfinite(e.innovation) & (t >= t[0] + SETTLE_S)
    u = e.innovation[ok] / np.sqrt(e.innovation_var[ok])
    return float(np.mean(u ** 4) / np.mean(u ** 2) ** 2) if len(u) > 10 else 3.0


def fit_matched(t, gyro, incl, model, gyro_range_dps: float | None = None, drift0_dps: float = 0.0) -> MatchedFit:
    """The model-matched filter for a log, from the identified ``model``
    (:class:`~tiltfusion.tuning.NoiseModel`) and the profile's gyro range [deg/s] (module doc)."""
    from scipy.optimize import minimize_scalar

    t = np.ascontiguousarray(t, dtype=float)
    gyro = np.ascontiguousarray(gyro, dtype=float)
    notes: list[str] = []
    z = np.ascontiguousarray(incl, dtype=float)
    held = looks_held(z)
    if held:
        notes.append("the inclinometer readings are held between samples: each is used once")
    p = MatchedParams.from_model(model, drift0_dps=drift0_dps, held_readings=held)
    rng = clip_range(gyro, gyro_range_dps)
    if math.isfinite(rng):
        n_clip = int(np.count_nonzero(np.abs(gyro) >= rng))
        p = p.replace(gyro_range_dps=rng)
        res = minimize_scalar(lambda u: _nll(p.replace(clip_rate_std_dps=math.exp(u)), t, gyro, z),
                              bounds=(math.log(0.1), math.log(10 * rng)), method="bounded",
                              options=dict(xatol=1e-2))
        p = p.replace(clip_rate_std_dps=math.exp(res.x))
        notes.append(f"the gyro clips at {rng:.4g} deg/s ({n_clip} samples): excess-rate scale "
                     f"{p.clip_rate_std_dps:.3g} deg/s")
    kurt = _kurtosis(p, t, gyro, z)
    if kurt > 6.0:
        # fitted under Huber's density from here on, so the outliers do not set the noise levels
        p = p.replace(robust_k=ROBUST_K)
        notes.append(f"heavy-tailed inclinometer errors (innovation kurtosis {kurt:.3g} > 6): Huber update, "
                     f"k = {ROBUST_K:g}")
    # the identification saw repeated readings, a clipped gyro or outliers as Gaussian
    # noise: where there are any, start also from the best of a coarse grid of plain
    # models (no lag, white noise, a vibration variance); the lever arm is tested
    # against the best model without it
    starts = [p]
    grid_l = []
    if held or math.isfinite(rng) or kurt > 6.0:
        grid = [p.replace(incl_lag_s=0.0, incl_corr_s=tc, q_angle=qa, q_drift=1e-4, incl_var=v, motion_var=mv,
                          lever_arm_m=L, quant_var=max(p.quant_var, 1e-2))
                for qa in (1e-4, 1e-2) for v in (0.1, 1.0, 10.0) for mv in (1e-12, 1e-5, 1e-4) for tc in (0.0, 1.0)
                for L in (0.0, 0.05, 0.15, 0.3, 0.6, 1.2)]
        scored = sorted(grid, key=lambda q: _nll(q, t, gyro, z))
        starts.append(next(q for q in scored if q.lever_arm_m == 0))
        grid_l = [next(q for q in scored if q.lever_arm_m > 0)]
        starts = [_refit(q, t, gyro, z) for q in starts]
    p = min(starts, key=lambda q: _nll(q, t, gyro, z))
    nll0 = _nll(p, t, gyro, z)
    with_lever = grid_l or [q.replace(lever_arm_m=L) for q in starts for L in (0.05, 0.15, 0.3, 0.6, 1.2)]
    best = min(with_lever, key=lambda q: _nll(q, t, gyro, z))
    # a plain log: refit only where a lever arm alone already helps (the refit costs seconds)
    if grid_l or 2 * (nll0 - _nll(best, t, gyro, z)) > _LR_99:
        best = _refit(best, t, gyro, z)
    lr = 2 * (nll0 - _nll(best, t, gyro, z))
    if lr > _LR_99:
        p = best
        notes.append(f"the inclinometer reads the motion (an accelerometer at lever arm {p.lever_arm_m:.3g} m; "
                     f"likelihood ratio {lr:.3g} > {_LR_99})")
    return MatchedFit(p, _nll(p, t, gyro, z), notes)


_REFIT = ("q_angle", "q_drift", "incl_var", "incl_corr_s", "incl_lag_s", "clip_rate_std_dps", "lever_arm_m",
          "motion_var", "quant_var")
_FLOOR = {"q_angle": 1e-9, "q_drift": 1e-12, "incl_var": 1e-8, "incl_corr_s": 1e-3, "incl_lag_s": 1e-3,
          "clip_rate_std_dps": 1e-2, "lever_arm_m": 1e-3, "motion_var": 1e-12,
          "quant_var": 1e-8}
_CEIL = {"q_angle": 1e2, "q_drift": 1e2, "incl_var": 1e3, "incl_corr_s": 5.0, "incl_lag_s": 5.0,
         "clip_rate_std_dps": 1e4, "lever_arm_m": 5.0, "motion_var": 1.0, "quant_var": 1e2}


def _refit(p: MatchedParams, t, gyro, z) -> MatchedParams:
    """The noise parameters again, jointly with the extensions found (log-parameters;
    a zero lag or correlation time stays zero): L-BFGS-B, then Nelder-Mead for the flat
    valleys, as the identification does."""
    from scipy.optimize import minimize

    names = [k for k in _REFIT if getattr(p, k) > 0 and not (k == "clip_rate_std_dps" and math.isinf(p.gyro_range_dps))]
    lo = np.log([_FLOOR[k] for k in names])
    hi = np.log([_CEIL[k] for k in names])

    def build(theta):
        return p.replace(**{k: math.exp(v) for k, v in zip(names, np.clip(theta, lo, hi))})

    f = lambda th: _nll(build(th), t, gyro, z)  # noqa: E731
    x0 = np.clip(np.log([max(getattr(p, k), _FLOOR[k]) for k in names]), lo, hi)
    res = minimize(f, x0, method="L-BFGS-B", bounds=list(zip(lo, hi)), options=dict(maxiter=300))
    res2 = minimize(f, res.x, method="Nelder-Mead", options=dict(xatol=1e-3, fatol=1e-3, maxiter=150 * len(names)))
    return build(res2.x if res2.fun <= res.fun else res.x)


def compare(fit: MatchedFit, t, gyro, incl, two_state) -> tuple[float, float]:
    """Expected mean-square angle errors [deg^2] of the model-matched filter and of the
    2-state filter ``two_state`` (:class:`~tiltfusion.estimators.KalmanParams`) under the
    fitted model, after the lock-on time (module doc)."""
    from .estimators import TiltKalman

    t = np.asarray(t, dtype=float)
    z = np.asarray(incl, dtype=float)
    sm = MatchedFilter(fit.params).smooth(t, gyro, z)
    keep = t >= t[0] + SETTLE_S
    floor = float(np.mean(sm.angle_var[keep]))
    m = MatchedFilter(fit.params).run(t, gyro, z).angle
    k = TiltKalman(two_state).run(t, gyro, np.asarray(incl, dtype=float)).angle
    return (float(np.mean((m - sm.angle)[keep] ** 2)) + floor, float(np.mean((k - sm.angle)[keep] ** 2)) + floor)


#: the NIS mean of a consistent filter lies in this band (on a log of a minute or more)
NIS_BAND = (0.8, 1.25)


def choose(res, t, gyro, incl, gyro_range_dps: float | None = None) -> tuple[MatchedFit | None, float, str]:
    """After :func:`tiltfusion.tuning.tune` (``res``): the model-matched filter's fit, the
    ratio of the 2-state filter's expected angle MSE to the matched filter's, and why to
    use the matched one ("" if not). The ratio is the tuner's own (``res.cost_ratio``,
    exact propagation under the identified model) where the fit found nothing beyond
    that model, else :func:`compare`'s. The matched filter is used where the ratio
    exceeds :data:`MATCHED_GAIN`, or where the 2-state filter's NIS mean is outside
    :data:`NIS_BAND` and the matched filter's inside (correlated noise makes the 2-state
    filter's innovations inconsistent however its scale is set)."""
    if res.identified is None:
        return None, math.nan, ""
    fit = fit_matched(t, gyro, incl, res.identified.model, gyro_range_dps, res.params.drift0_dps)
    ratio = getattr(res, "cost_ratio", math.nan)
    if fit.extended or not math.isfinite(ratio):
        m_mse, k_mse = compare(fit, t, gyro, incl, res.params)
        ratio = k_mse / m_mse
    if ratio > MATCHED_GAIN:
        return fit, ratio, f"the 2-state filter's expected angle MSE is {ratio:.3g}x the matched filter's (> {MATCHED_GAIN:g})"
    lo, hi = NIS_BAND
    nis2 = res.filter_consistency.mean
    if not lo <= nis2 <= hi and ratio >= 1.0:
        t = np.asarray(t, dtype=float)
        e = MatchedFilter(fit.params).run(t, gyro, incl)
        ok = np.isfinite(e.innovation) & (t >= t[0] + SETTLE_S)
        nism = float(np.mean(e.innovation[ok] ** 2 / e.innovation_var[ok]))
        if lo <= nism <= hi:
            return fit, ratio, (f"the 2-state filter's NIS mean is {nis2:.3g}, outside [{lo:g}, {hi:g}] (the matched "
                                f"filter's: {nism:.3g}; expected angle MSE {ratio:.3g}x)")
    return fit, ratio, ""


@dataclass
class AutoFilter:
    """What `tiltfusion filter` runs on a log with nothing given: the tuning result, the
    model-matched fit and ratio, and the filter chosen (``matched`` None: the 2-state)."""

    tune: object
    fit: MatchedFit | None
    ratio: float
    matched: MatchedParams | None
    why: str = ""

    def estimator(self):
        from .estimators import TiltKalman

        return TiltKalman(self.tune.params) if self.matched is None else MatchedFilter(self.matched)

    def run(self, t, gyro, incl):
        return self.estimator().run(t, gyro, incl)

    def smooth(self, t, gyro, incl):
        from .smoothing import smooth

        if self.matched is None:
            return smooth(self.tune.params, t, gyro, incl)
        return MatchedFilter(self.matched).smooth(t, gyro, incl)


def auto_filter(t, gyro, incl, gyro_range_dps: float | None = None, two_state: bool = False, **tune_kw) -> AutoFilter:
    """Tune on a log and choose the filter as `tiltfusion filter` does (no profile)."""
    from .tuning import tune

    res = tune(t, gyro, incl, **tune_kw)
    fit, ratio, why = choose(res, t, gyro, incl, gyro_range_dps)
    use = bool(why) and not two_state
    return AutoFilter(res, fit, ratio, fit.params if use else None, why)
