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
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.sensors.models import SensorProfile

__all__ = ["Measured", "AllanFit", "DriftFit", "Calibration", "CalibrationError", "calibrate", "ImuCalibration",
           "ImuPose", "calibrate_imu", "imu_acc_offset",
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


# ---------------------------------------------------------------------------- 6-axis IMUs

#: in a still 1-s window each gyro axis varies less than this [deg/s] (a hand-held
#: sensor shakes by several deg/s; an MPU-6050's noise at 100 Hz is 0.05 deg/s) ...
STILL_IMU_GYRO_STD_DPS = 0.5
#: ... the accelerometer less than this [m/s^2] ...
STILL_IMU_ACC_STD_MPS2 = 0.1
#: ... and its direction turns less than this from one window to the next [deg]
STILL_IMU_TURN_DEG = 0.5
#: windows whose direction differs by more than this belong to different poses [deg]
POSE_SEPARATION_DEG = 10.0
#: a pose counts for the accelerometer's offset when it is still this long [s]
MIN_POSE_S = 2.0
#: an offset is "determined" when its 1-sigma is below this [m/s^2] (about 2 mg)
ACC_BIAS_DETERMINED_MPS2 = 0.02
#: local gravity varies over the earth by this (1 sigma) about standard gravity (GRAVITY_MPS2) [m/s^2]
GRAVITY_SPREAD_MPS2 = 0.015


@dataclass(frozen=True)
class ImuPose:
    """One still pose: its time span [s], samples, mean specific force (3,) [m/s^2] and its
    standard error (3,)."""

    from_s: float
    to_s: float
    samples: int
    acc_mean_mps2: tuple[float, float, float]
    acc_mean_std_mps2: tuple[float, float, float]


@dataclass(frozen=True)
class ImuCalibration:
    """What calibrate found in a still 6-axis log; per axis x, y, z (tuples of three).

    gyro_bias_dps:              the gyro's mean output at rest (its zero-rate offset)
    gyro_noise_dps_per_sqrt_hz: white-noise density from first differences (the Allan
                                curve's N agrees; bias wander cancels in the differences)
    acc_noise_mps2_per_sqrt_hz: the same for the accelerometer
    acc_bias_mps2:              the accelerometer's offset: with 4 or more well spread poses
                                all three by a sphere fit (|a - b| = g); with fewer, only
                                along gravity in the one pose (|a| - g along the axis that
                                points up); value nan (and ``determined`` False) where the
                                poses cannot tell it from the tilt
    gravity_mps2:               the magnitude of the mean specific force in the longest pose
    allan_gyro, allan_acc:      the Allan deviation of each axis (the longest pose) and its
                                N, B, K (:class:`AllanFit`; units deg/s and m/s^2)
    poses:                      the still poses found
    absent:                     columns a partial log lacked (``t,gy,ax,az``): not calibrated
    """

    still_s: float
    samples: int
    ts_s: float
    gyro_bias_dps: tuple[Measured, Measured, Measured]
    gyro_noise_dps_per_sqrt_hz: tuple[Measured, Measured, Measured]
    acc_noise_mps2_per_sqrt_hz: tuple[Measured, Measured, Measured]
    acc_bias_mps2: tuple[Measured, Measured, Measured]
    acc_bias_determined: tuple[bool, bool, bool]
    gravity_mps2: Measured
    allan_gyro: tuple[AllanFit, AllanFit, AllanFit]
    allan_acc: tuple[AllanFit, AllanFit, AllanFit]
    poses: tuple[ImuPose, ...]
    notes: list[str] = field(default_factory=list)
    absent: tuple[str, ...] = ()  # the log's missing columns (gx .. az): their values are nan

    @property
    def gyro_bias_rw_dps_per_sqrt_s(self) -> float:
        """The largest resolved rate random walk of the three gyro axes (0 if none resolved)."""
        return max([a.random_walk for a in self.allan_gyro if a.resolved_random_walk], default=0.0)


#: an axis a partial log does not have
_NO_ALLAN = AllanFit(np.zeros(0), np.zeros(0), np.zeros(0), math.nan, math.nan, math.nan, math.nan, False)


def _imu_still_windows(t, gyro, acc):
    """Per 1-s window: still or not, and the window length in samples."""
    ts = float(np.median(np.diff(t)))
    w = max(2, int(round(1.0 / ts)))
    nw = len(t) // w
    g = gyro[: nw * w].reshape(nw, w, 3)
    a = acc[: nw * w].reshape(nw, w, 3)
    u = a.mean(1)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    turn = np.degrees(np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=1), -1, 1)))
    steady = np.ones(nw, bool)
    steady[1:] &= turn < STILL_IMU_TURN_DEG
    steady[:-1] &= turn < STILL_IMU_TURN_DEG
    still = (g.std(1).max(1) < STILL_IMU_GYRO_STD_DPS) & (a.std(1).max(1) < STILL_IMU_ACC_STD_MPS2) & steady
    return still, w, u


def _sphere_bias(poses: list[ImuPose], g0: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The offset b with |m_i - b| = radius for the pose means m_i, by weighted Gauss-Newton;
    with 5 or more poses the radius is fitted too (then neither the local gravity nor a
    common scale error biases b), with 4 it is ``g0``. Returns b, its covariance (the
    means' errors, scaled up by the fit's chi-square per degree of freedom where the
    poses disagree more than their noise: scale errors, misalignment) and the radius."""
    m = np.array([p.acc_mean_mps2 for p in poses])
    s = np.array([p.acc_mean_std_mps2 for p in poses])
    free = len(poses) >= 5
    x = np.append(np.zeros(3), g0)

    def jac(x):
        d = m - x[:3]
        r = np.linalg.norm(d, axis=1)
        J = np.hstack([-d / r[:, None], -np.ones((len(m), 1))])
        return r - x[3], (J if free else J[:, :3]), d / r[:, None]

    for _ in range(50):
        res, J, u = jac(x)
        w = 1.0 / np.sqrt(np.sum(u ** 2 * s ** 2, axis=1))  # each residual's sigma: its mean's error along u
        step = np.linalg.lstsq(J * w[:, None], -res * w, rcond=None)[0]
        x[: len(step)] += step
        if np.linalg.norm(step) < 1e-12:
            break
    res, J, u = jac(x)
    w = 1.0 / np.sqrt(np.sum(u ** 2 * s ** 2, axis=1))
    Jw = J * w[:, None]
    dof = len(m) - J.shape[1]
    birge = max(1.0, float(np.sum((res * w) ** 2)) / dof) if dof > 0 else 1.0
    try:
        cov = np.linalg.inv(Jw.T @ Jw)[:3, :3] * birge
    except np.linalg.LinAlgError:
        return x[:3], np.full((3, 3), np.inf), float(x[3])
    if not free:  # b moves with the assumed gravity
        G = np.linalg.lstsq(J, np.ones(len(m)), rcond=None)[0]
        cov = cov + np.outer(G, G) * GRAVITY_SPREAD_MPS2 ** 2
    return x[:3], cov, float(x[3])


def calibrate_imu(t, gyro, acc, gravity_mps2: float = GRAVITY_MPS2, absent: tuple[str, ...] = ()) -> ImuCalibration:
    """Calibrate a 6-axis IMU from a still log: ``t`` [s], ``gyro`` (n, 3) [deg/s], ``acc``
    (n, 3) [m/s^2] (nan rows are dropped). The sensor is still in one or more poses (the
    classic calibration turns it onto each of its six faces); the moving parts between
    are skipped. ``gravity_mps2``: the local gravity (the sphere fit's radius).
    ``absent``: the columns (gx .. az) a partial log lacks, read as 0: what needs them is
    not determined (nan), the sphere fit is not tried, and a note says what was skipped."""
    t = np.asarray(t, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    acc = np.asarray(acc, dtype=float)
    ok = np.all(np.isfinite(acc), axis=1)
    t, gyro, acc = t[ok], gyro[ok], acc[ok]
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if duration < MIN_STILL_S or len(t) < 200:
        raise CalibrationError(f"too short to calibrate: {duration:.3g} s with {len(t)} rows; record at least "
                               f"{MIN_STILL_S:g} s (200 rows; a minute or more is better) with the IMU still")
    ts = float(np.median(np.diff(t)))
    still, w, u = _imu_still_windows(t, gyro, acc)
    # poses: runs of still windows whose direction stays within POSE_SEPARATION_DEG
    runs: list[tuple[int, int]] = []
    start = None
    for j, s in enumerate(np.append(still, False)):
        if s and start is not None and np.degrees(np.arccos(np.clip(u[j] @ u[start], -1, 1))) > POSE_SEPARATION_DEG:
            runs.append((start, j))
            start = j
        elif s and start is None:
            start = j
        elif not s and start is not None:
            runs.append((start, j))
            start = None
    still_s = sum(b - a for a, b in runs) * w * ts
    if still_s < MIN_STILL_S:
        raise CalibrationError(
            f"the log is not still: {still_s:.3g} s of it is (1-s windows with each gyro axis within "
            f"{STILL_IMU_GYRO_STD_DPS:g} deg/s and the accelerometer within {STILL_IMU_ACC_STD_MPS2:g} m/s^2); "
            f"record at least {MIN_STILL_S:g} s (a minute or more is better) with the IMU lying still")
    notes = []
    moving_s = duration - still_s
    if moving_s > 2 * w * ts:
        notes.append(f"the IMU moved for {moving_s:.3g} s of the log: used its {len(runs)} still part(s), "
                     f"{still_s:.3g} s")
    idx = [np.arange(a * w, b * w) for a, b in runs]
    allidx = np.concatenate(idx)
    poses = []
    for ii in idx:
        if len(ii) * ts < MIN_POSE_S:
            continue
        err = [_mean_with_error(acc[ii, k], "m/s^2").std for k in range(3)]
        poses.append(ImuPose(float(t[ii[0]]), float(t[ii[-1]]), len(ii), tuple(acc[ii].mean(0)), tuple(err)))
    longest = max(idx, key=len)

    def density(x: np.ndarray, unit: str) -> Measured:
        # first differences within each still part: the slow wander cancels
        d = np.concatenate([np.diff(x[ii]) for ii in idx])
        v = float(np.std(d) / math.sqrt(2) * math.sqrt(ts))
        return Measured(v, v / math.sqrt(2 * max(1, len(d) - 1)), unit)

    has = [[f"{s}{a}" not in absent for a in "xyz"] for s in "ga"]

    def per_axis(f, sensor: int, unit: str):
        return tuple(f(k) if has[sensor][k] else Measured(math.nan, math.nan, unit) for k in range(3))

    def allan_axes(x: np.ndarray, sensor: int):
        return tuple(allan_fit(x[longest, k], ts) if has[sensor][k] else _NO_ALLAN for k in range(3))

    gyro_bias = per_axis(lambda k: _mean_with_error(gyro[allidx, k], "deg/s"), 0, "deg/s")
    gyro_noise = per_axis(lambda k: density(gyro[:, k], "deg/s/sqrt(Hz)"), 0, "deg/s/sqrt(Hz)")
    acc_noise = per_axis(lambda k: density(acc[:, k], "m/s^2/sqrt(Hz)"), 1, "m/s^2/sqrt(Hz)")
    allan_g, allan_a = allan_axes(gyro, 0), allan_axes(acc, 1)
    mean_l = acc[longest].mean(0)
    mag = float(np.linalg.norm(mean_l))
    gravity = Measured(mag, float(np.linalg.norm(mean_l / mag * np.array(
        [_mean_with_error(acc[longest, k], "").std for k in range(3)]))), "m/s^2")
    bias = [Measured(math.nan, math.nan, "m/s^2")] * 3
    determined = [False] * 3
    spread = all(has[1]) and len(poses) >= 4 and np.linalg.svd(np.array([p.acc_mean_mps2 for p in poses]) / gravity_mps2,
                                               compute_uv=False)[-1] > 0.5
    if spread:
        b, cov, radius = _sphere_bias(poses, gravity_mps2)
        sd = np.sqrt(np.maximum(np.diag(cov), 0))
        for k in range(3):
            bias[k] = Measured(float(b[k]), float(sd[k]), "m/s^2")
            determined[k] = bool(sd[k] < ACC_BIAS_DETERMINED_MPS2)
        notes.append(f"accelerometer offset from {len(poses)} still poses (sphere fit, radius "
                     f"{'fitted: ' if len(poses) >= 5 else 'the gravity given: '}{radius:.5g} m/s^2)")
    else:
        # one pose: only the axis that points up tells its offset, as |a| - g (the others
        # are indistinguishable from a tilt)
        k = int(np.argmax(np.abs(mean_l)))
        if has[1][k] and abs(mean_l[k]) / mag > math.cos(math.radians(10)):
            sd = math.hypot(gravity.std, GRAVITY_SPREAD_MPS2)
            bias[k] = Measured((mag - gravity_mps2) * math.copysign(1.0, mean_l[k]), sd, "m/s^2")
            determined[k] = bool(sd < ACC_BIAS_DETERMINED_MPS2)
        notes.append(f"accelerometer offset: {len(poses)} still pose(s) tell only the axis along gravity "
                     f"({'xyz'[k]}); lay the IMU on each of its six faces for all three")
    if absent:
        kept = [c for c in ("gx", "gy", "gz", "ax", "ay", "az") if c not in absent]
        notes.append(f"calibrated {', '.join(kept)} only: the log has no {', '.join(absent)}, so their offset, "
                     f"noise and Allan deviation are not determined (|a| is taken as if "
                     f"{', '.join(c for c in absent if c[0] == 'a') or 'nothing'} read 0)")
    for k in range(3):
        if has[0][k] and not allan_g[k].resolved_random_walk:
            notes.append(f"the gyro's rate random walk ({'xyz'[k]}) is not resolved by {len(longest) * ts:.3g} s "
                         f"still (K <= {allan_g[k].random_walk:.3g} deg/s/sqrt(s))")
            break
    return ImuCalibration(still_s=still_s, samples=len(allidx), ts_s=ts, gyro_bias_dps=gyro_bias,
                          gyro_noise_dps_per_sqrt_hz=gyro_noise, acc_noise_mps2_per_sqrt_hz=acc_noise,
                          acc_bias_mps2=tuple(bias), acc_bias_determined=tuple(determined), gravity_mps2=gravity,
                          allan_gyro=allan_g, allan_acc=allan_a, poses=tuple(poses), notes=notes,
                          absent=tuple(absent))


def imu_acc_offset(profile: str | None) -> np.ndarray | None:
    """The accelerometer offset [m/s^2] (3,) a 6-axis `calibrate` wrote into a profile's
    [calibration] (``kind = "imu"``), the axes it could not determine 0; None for a preset,
    no profile, or a profile without a 6-axis calibration. The filters subtract it from
    every accelerometer reading."""
    from tiltfusion.io.robot_profile import read_profile
    from tiltfusion.sensors.models import PRESETS

    if profile is None or str(profile) in PRESETS:
        return None
    cal = read_profile(profile).calibration
    if cal.get("kind") != "imu":
        return None
    table = cal.get("acc_bias_mps2", {})
    b = np.array([float(table.get(a, 0.0)) for a in "xyz"])
    if not np.all(np.isfinite(b)) or np.any(np.abs(b) > 5.0):
        from tiltfusion.errors import InputError

        raise InputError(str(profile), f"[calibration.acc_bias_mps2] {b.tolist()} m/s^2 is not an accelerometer "
                                       f"offset (finite, within 5 m/s^2)")
    return b if b.any() else None
