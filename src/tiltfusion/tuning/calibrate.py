"""Calibrating the sensors from a static log: zero offsets, noise levels, the drift curve
and the Allan deviation, as the paper does before tuning its filter.

A static log is taken with the robot held still at balance (the paper's Fig. 4). From
it (docs/tuning.md has the details and the reasons):

* zero offsets, the paper's method: the mean output at balance, with its standard error
  (for correlated noise, sigma * sqrt((1 + rho)/((1 - rho) N)));
* white-noise levels: the gyro's from its first differences (sqrt(var(diff)/2): the slow
  drift cancels), the inclinometer's as the standard deviation about a linear trend,
  with its correlation time from the lag-1 autocorrelation;
* the drift curve (1-s means of the gyro) and a nonlinear least-squares fit of the
  paper's eq. (2), b(t) = C1 + C2 - C1 exp(-t/T), with t the log's time stamps (taken as
  time since power-on), the fit's residual and standard errors;
* the overlapping Allan deviation (allantools) of the gyro (less the fitted drift curve,
  so the transient is not read as rate random walk) and of the inclinometer, with the
  white-noise density N (slope -1/2, read at tau = 1 s), the bias instability B (the
  floor / 0.664) and the random walk K (slope +1/2, read at tau = 3 s).

A log that moves is not static: the still part is used where it is long enough (and
reported), otherwise it is refused with what is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from tiltfusion.errors import TiltfusionError
from tiltfusion.sensors.models import SensorProfile

__all__ = ["Measured", "AllanFit", "DriftFit", "Calibration", "CalibrationError", "calibrate",
           "apply_calibration", "allan_fit", "MIN_STILL_S"]

#: shortest still stretch calibrate accepts [s]
MIN_STILL_S = 10.0
#: a robot held still keeps its 1-s mean tilt within this of its median [deg]
STILL_INCL_DEG = 0.5
#: ... and its 1-s mean gyro within this of the running median of those means [deg/s]
STILL_GYRO_DPS = 1.0


class CalibrationError(TiltfusionError):
    """The log cannot calibrate the sensors; the message says what log would."""


@dataclass(frozen=True)
class Measured:
    """A calibrated value with its standard uncertainty (1 sigma) and unit."""

    value: float
    std: float
    unit: str


@dataclass(frozen=True)
class AllanFit:
    """Overlapping Allan deviation of one sensor and the noise terms read off it.

    tau_s, adev, adev_err: the curve (octave-spaced cluster times [s], deviation and its
    1-sigma error, in the sensor's unit). white_density: N, the -1/2 slope's value at
    tau = 1 s [unit*sqrt(s)]: angle random walk for the gyro (deg/sqrt(s); x60 for
    deg/sqrt(h)). bias_instability: B, the floor / 0.664 [unit], at tau_min_s.
    random_walk: K, the +1/2 slope's value at tau = 3 s [unit/sqrt(s)]: rate random walk
    for the gyro. ``resolved_random_walk`` is False where the curve never turns up (the
    log is too short to show K; K is then an upper bound).
    """

    tau_s: np.ndarray = field(repr=False)
    adev: np.ndarray = field(repr=False)
    adev_err: np.ndarray = field(repr=False)
    white_density: float
    bias_instability: float
    tau_min_s: float
    random_walk: float
    resolved_random_walk: bool


@dataclass(frozen=True)
class DriftFit:
    """The paper's drift model fitted to the gyro at rest: b(t) = C1 + C2 - C1 exp(-t/T).

    T_s, c1_dps, c2_dps: the fit, with standard errors; constant: True where no
    transient is visible and the model is a constant C2 (T = inf, C1 = 0).
    rms_residual_dps: RMS of the gyro less the fitted curve; the white noise alone gives
    about gyro_noise_std. t_s, drift_dps: the drift curve (1-s means) for a plot.
    """

    T_s: Measured
    c1_dps: Measured
    c2_dps: Measured
    rms_residual_dps: float
    constant: bool
    t_s: np.ndarray = field(repr=False)
    drift_dps: np.ndarray = field(repr=False)

    def __call__(self, t_s) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        if self.constant:
            return np.full_like(t, self.c2_dps.value)
        c1, c2, T = self.c1_dps.value, self.c2_dps.value, self.T_s.value
        return c1 + c2 - c1 * np.exp(-t / T)


@dataclass(frozen=True)
class Calibration:
    """Everything calibrate found; units in the field names and in each :class:`Measured`."""

    still_from_s: float
    still_to_s: float
    samples: int
    ts_s: float
    incl_zero_v: Measured
    incl_offset_deg: Measured
    gyro_mean_v: Measured
    gyro_offset_dps: Measured
    gyro_noise_std_dps: Measured
    incl_noise_std_deg: Measured
    incl_corr_s: Measured
    drift: DriftFit
    allan_gyro: AllanFit
    allan_incl: AllanFit
    notes: list[str] = field(default_factory=list)


def _still_part(t: np.ndarray, gyro: np.ndarray, incl: np.ndarray) -> tuple[slice, list[str]]:
    """The longest stretch of 1-s windows in which the robot is still; refuses a log
    with less than MIN_STILL_S of it."""
    from scipy.ndimage import median_filter

    ts = float(np.median(np.diff(t)))
    w = max(1, int(round(1.0 / ts)))
    nw = len(t) // w
    if nw < 2:
        return slice(0, len(t)), []
    inc = incl[: nw * w].reshape(nw, w)
    mi = np.nanmean(inc, axis=1) if np.isfinite(inc).any() else np.zeros(nw)
    mg = gyro[: nw * w].reshape(nw, w).mean(axis=1)
    still = (np.abs(mi - np.nanmedian(mi)) <= STILL_INCL_DEG) & \
            (np.abs(mg - median_filter(mg, size=11, mode="nearest")) <= STILL_GYRO_DPS)
    if still.all():
        return slice(0, len(t)), []
    # the longest run of still windows
    best, start = (0, 0), None
    for j, s in enumerate(np.append(still, False)):
        if s and start is None:
            start = j
        elif not s and start is not None:
            if j - start > best[1] - best[0]:
                best = (start, j)
            start = None
    first_motion = float(t[int(np.argmin(still)) * w])
    a, b = best[0] * w, min(best[1] * w, len(t))
    length = float(t[b - 1] - t[a]) if b > a else 0.0
    if length < MIN_STILL_S:
        raise CalibrationError(
            f"the log is not static: motion detected from t = {first_motion:.3g} s (a 1-s mean tilt more than "
            f"{STILL_INCL_DEG:g} deg off, or a gyro step over {STILL_GYRO_DPS:g} deg/s), and its longest still "
            f"part is {length:.3g} s; record at least {MIN_STILL_S:g} s (a minute is better) with the robot "
            f"held still at balance")
    return slice(a, b), [f"motion detected (from t = {first_motion:.3g} s): used the still part "
                         f"{t[a]:.3g}-{t[b - 1]:.3g} s ({length:.3g} s)"]


def _lag1(x: np.ndarray) -> float:
    x = x - x.mean()
    return float(np.dot(x[1:], x[:-1]) / np.dot(x, x)) if np.dot(x, x) > 0 else 0.0


def _mean_with_error(x: np.ndarray, unit: str) -> Measured:
    """Mean and its standard error, widened for first-order correlated samples."""
    rho = min(max(_lag1(x), 0.0), 0.99)
    return Measured(float(x.mean()), float(x.std(ddof=1) * math.sqrt((1 + rho) / ((1 - rho) * len(x)))), unit)


def allan_fit(x: np.ndarray, ts_s: float) -> AllanFit:
    """Allan deviation of ``x`` (a rate or an angle sampled every ``ts_s``) and its noise terms."""
    import allantools

    taus, adev, err, _ = allantools.oadev(np.asarray(x, dtype=float), rate=1.0 / ts_s, data_type="freq",
                                          taus="octave")
    ok = np.isfinite(adev) & (adev > 0)
    taus, adev, err = taus[ok], adev[ok], err[ok]
    # read the slopes as the textbook does (IEEE Std 952): N on the part of the curve with
    # a local slope near -1/2 (at tau = 1 s), K on the part with a slope near +1/2 after
    # the floor (at tau = 3 s), B from the floor / 0.664
    slope = np.gradient(np.log(adev), np.log(taus)) if len(taus) > 1 else np.zeros(1)
    k_min = int(np.argmin(adev))
    B = float(adev[k_min] / 0.664)
    down = (np.arange(len(taus)) <= k_min) & (slope < -0.35) & (slope > -0.65)
    N = float(np.median(adev[down] * np.sqrt(taus[down]))) if down.any() else float(adev[0] * math.sqrt(taus[0]))
    up = (np.arange(len(taus)) > k_min) & (slope > 0.35) & (slope < 0.65)
    resolved = bool(up.any())
    if resolved:
        K = float(np.median(adev[up] / np.sqrt(taus[up] / 3)))
    else:
        K = float(adev[-1] / math.sqrt(taus[-1] / 3))  # the last point bounds it
    return AllanFit(taus, adev, err, N, B, float(taus[k_min]), K, bool(resolved))


def _fit_drift(t: np.ndarray, gyro: np.ndarray, noise: float) -> DriftFit:
    from scipy.optimize import least_squares

    ts = float(np.median(np.diff(t)))
    w = max(1, int(round(1.0 / ts)))
    nw = len(t) // w
    tb = t[: nw * w].reshape(nw, w).mean(axis=1)
    gb = gyro[: nw * w].reshape(nw, w).mean(axis=1)
    dur = float(t[-1] - t[0])
    mean = float(gyro.mean())
    const_rms = float(np.sqrt(np.mean((gyro - mean) ** 2)))

    def resid(p):
        c1, c2, logT = p
        return c1 + c2 - c1 * np.exp(-t / math.exp(logT)) - gyro

    head, tail = float(gb[: max(1, nw // 10)].mean()), float(gb[-max(1, nw // 10):].mean())
    best = None
    for f in (0.1, 0.3, 1.0):
        T0 = dur * f
        c1 = (tail - head) / max(1e-9, math.exp(-t[0] / T0) - math.exp(-t[-1] / T0))
        res = least_squares(resid, [c1, tail - c1, math.log(T0)],
                            bounds=([-np.inf, -np.inf, math.log(ts)], [np.inf, np.inf, math.log(1e3 * dur)]))
        if best is None or res.cost < best.cost:
            best = res
    c1, c2, logT = best.x
    J = best.jac
    s2 = 2 * best.cost / max(1, len(t) - 3)
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        sd = np.sqrt(np.maximum(np.diag(cov), 0))
    except np.linalg.LinAlgError:
        sd = np.full(3, np.inf)
    T = math.exp(logT)
    rms = math.sqrt(2 * best.cost / len(t))
    # a transient is there if it explains more than the noise would by chance, has a T
    # inside three log lengths and a determined T (relative error < 50 %)
    visible = (const_rms ** 2 - rms ** 2) * len(t) > 25 * noise ** 2 and T < 3 * dur and sd[2] < 0.5 \
        and abs(c1) > 5 * sd[0]
    if not visible:
        return DriftFit(Measured(math.inf, math.nan, "s"), Measured(0.0, 0.0, "deg/s"),
                        Measured(mean, noise / math.sqrt(len(t)), "deg/s"), const_rms, True, tb, gb)
    return DriftFit(Measured(T, T * sd[2], "s"), Measured(float(c1), float(sd[0]), "deg/s"),
                    Measured(float(c2), float(sd[1]), "deg/s"), rms, False, tb, gb)


def calibrate(t, gyro, incl, profile: SensorProfile) -> Calibration:
    """Calibrate from a static log: ``t`` [s], ``gyro`` [deg/s], ``incl`` [deg] (nan where
    missing), converted from volts with ``profile`` where the log was in volts."""
    t = np.asarray(t, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    incl = np.asarray(incl, dtype=float)
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    readings = int(np.isfinite(incl).sum())
    if duration < MIN_STILL_S or readings < 200:
        raise CalibrationError(f"too short to calibrate: {duration:.3g} s with {readings} inclinometer readings; "
                               f"record at least {MIN_STILL_S:g} s (200 readings; a minute is better) with the "
                               f"robot held still at balance")
    part, notes = _still_part(t, gyro, incl)
    t, gyro, incl = t[part], gyro[part], incl[part]
    good = np.isfinite(incl)
    ts = float(np.median(np.diff(t)))
    inc = incl[good]

    gyro_noise = float(np.std(np.diff(gyro)) / math.sqrt(2))
    if gyro_noise == 0 or np.ptp(inc) == 0:
        raise CalibrationError("a sensor's output does not change at all: no noise to measure (is it connected, "
                               "and is the log the raw sensor output?)")
    trend = np.polyval(np.polyfit(t[good], inc, 1), t[good])
    res_i = inc - trend
    rho = _lag1(res_i)
    incl_std = float(res_i.std(ddof=2))
    n_eff = len(res_i) * (1 - max(rho, 0)) / (1 + max(rho, 0))
    corr = -ts / math.log(rho) if rho > 0.05 else 0.0
    # the standard error of a lag-1 autocorrelation is about sqrt((1 - rho^2)/N)
    corr_sd = ts * math.sqrt((1 - rho ** 2) / len(res_i)) / (rho * math.log(rho) ** 2) if rho > 0.05 else math.nan

    inc_model, gyro_model = profile.inclinometer, profile.gyro
    off = _mean_with_error(inc, "deg")
    zero = Measured(inc_model.zero_v + off.value * inc_model.sensitivity_v_per_deg,
                    off.std * inc_model.sensitivity_v_per_deg, "V")
    goff = Measured(float(gyro.mean()), gyro_noise / math.sqrt(len(gyro)), "deg/s")
    gmean = Measured(gyro_model.zero_v + goff.value * gyro_model.sensitivity_v_per_dps,
                     goff.std * gyro_model.sensitivity_v_per_dps, "V")

    drift = _fit_drift(t, gyro, gyro_noise)
    if drift.constant:
        notes.append(f"no drift transient visible: the drift is taken as constant, {drift.c2_dps.value:.4g} deg/s")
    allan_g = allan_fit(gyro - drift(t), ts)
    allan_i = allan_fit(inc - trend, ts)
    if not allan_g.resolved_random_walk:
        notes.append(f"the gyro's rate random walk is not resolved by a {float(t[-1] - t[0]):.3g} s log "
                     f"(K <= {allan_g.random_walk:.3g} deg/s/sqrt(s)); taken as 0")
    return Calibration(
        still_from_s=float(t[0]), still_to_s=float(t[-1]), samples=len(t), ts_s=ts,
        incl_zero_v=zero, incl_offset_deg=off, gyro_mean_v=gmean, gyro_offset_dps=goff,
        gyro_noise_std_dps=Measured(gyro_noise, gyro_noise / math.sqrt(2 * (len(gyro) - 1)), "deg/s"),
        incl_noise_std_deg=Measured(incl_std, incl_std / math.sqrt(2 * n_eff), "deg"),
        incl_corr_s=Measured(corr, corr_sd, "s"), drift=drift, allan_gyro=allan_g, allan_incl=allan_i,
        notes=notes)


def apply_calibration(profile: SensorProfile, cal: Calibration, created: str = "") -> SensorProfile:
    """The profile with the calibrated values in place: the inclinometer's zero voltage,
    both noise levels, the inclinometer's noise correlation time, the drift model, the
    rate random walk (where resolved) and the sampling period. The gyro's zero voltage
    stays the datasheet's: the drift model, relative to it, carries the measured offset."""
    d = cal.drift
    gyro = replace(profile.gyro, noise_std_dps=cal.gyro_noise_std_dps.value,
                   drift_T_s=d.T_s.value, drift_c1_dps=d.c1_dps.value, drift_c2_dps=d.c2_dps.value,
                   drift_rw_dps_per_sqrt_s=cal.allan_gyro.random_walk if cal.allan_gyro.resolved_random_walk else 0.0)
    inc = replace(profile.inclinometer, zero_v=cal.incl_zero_v.value, noise_std_deg=cal.incl_noise_std_deg.value,
                  noise_corr_s=cal.incl_corr_s.value)
    adc = replace(profile.adc, ts_s=cal.ts_s)
    return replace(profile, gyro=gyro, inclinometer=inc, adc=adc, source="calibrated", created=created)
