"""Tune the filters of a 6-axis log from the log alone (no truth).

The 3-D filter (:func:`tune_tilt3d`): the noise model of :class:`Tilt3DParams` by maximum
likelihood of the filter's own innovations. Each sample's accelerometer direction is a
2-D innovation z with covariance S (gated as the filter gates it), and each rest sample
adds the gyro's scalar innovations; log L = sum(-(z' S^-1 z + log det S)/2 - log 2 pi)
(``Tilt3D.run(loglik=True)``). It is maximised over the log-parameters

    gyro_noise_dps_per_sqrt_hz       the gyro's white noise
    bias_rw_dps_per_sqrt_s           the bias random walk
    acc_tilt_noise_deg_per_sqrt_hz   the accelerometer's direction as a tilt reading
    acc_mag_weight                   the disturbance model: variance per ((|f| - g)/g)^2
    vel_noise_mps_per_sqrt_hz        the disturbance model: the bounded velocity

by Nelder-Mead from the defaults, and the 95 % intervals come from the observed
information (the finite-difference Hessian of -log L, tiltfusion.tuning). The innovations
of a moving body are neither white nor Gaussian, so the intervals say how sharply the log
determines a value, not a frequentist guarantee. The rest thresholds are set from the
noise of the log's quietest second (first differences of the gyro and accelerometer),
six standard deviations, within the defaults' limits.

The single-axis filter on a 6-axis log (:func:`tune_axis`): the accelerometer's tilt
about one axis is an inclinometer reading and the gyro of that axis its rate, so the
single-axis tuner (tiltfusion.tuning.selftune.tune) runs on them as it runs on a gyro +
inclinometer log; the result is a [filter] table (KalmanParams) as for any log.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from tiltfusion.errors import ParameterError, setting
from tiltfusion.estimators.tilt3d import Tilt3D, Tilt3DParams, check_inputs
from tiltfusion.tuning.selftune import Estimate1

__all__ = ["TUNED_FIELDS", "Tilt3DTuning", "tune_tilt3d", "tilt3d_loglik", "quiet_noise", "rest_thresholds",
           "tune_axis"]

# the fields maximum likelihood tunes, with their units and search bounds (only to keep
# the optimiser in a sane region)
TUNED_FIELDS = {
    "acc_tilt_noise_deg_per_sqrt_hz": ("deg/sqrt(Hz)", (1e-3, 20.0)),
    "acc_mag_weight": ("rad^2", (1e-4, 1e3)),
    "vel_noise_mps_per_sqrt_hz": ("m/s/sqrt(Hz)", (1e-4, 10.0)),
}
# what tune_tilt3d fits by default: the innovation likelihood of a body that accelerates
# runs acc_tilt_noise down and vel_noise up to their bounds (the disturbances are
# coloured, the one-step likelihood takes them for white noise), and the filter it picks
# is worse on BROAD and in simulation (docs/imu.md): those two keep their defaults
DEFAULT_FIELDS = ("acc_mag_weight",)
MAX_TUNE_S = 180.0  # the longest stretch of log the likelihood runs over [s] (the middle of a longer log)


@dataclass
class Tilt3DTuning:
    """What :func:`tune_tilt3d` found.

    params:      the tuned filter (a profile's [tilt3d] table: tiltfusion.io.robot_profile.tilt3d_table)
    estimates:   the tuned fields (TUNED_FIELDS) and the rest thresholds, each an
                 :class:`~tiltfusion.tuning.selftune.Estimate1` (value, 95 % interval, unit)
    loglik:      the maximised innovation log-likelihood; loglik_defaults the defaults'
    n:           samples in it; window: the stretch of log used [s]
    nis_mean:    mean NIS (per degree of freedom) of the accelerometer's direction, tuned
    evaluations: likelihood evaluations; seconds: wall time [s]
    """

    params: Tilt3DParams
    estimates: dict[str, Estimate1]
    loglik: float
    loglik_defaults: float
    n: int
    window: tuple[float, float]
    nis_mean: float
    evaluations: int
    seconds: float
    notes: list[str] = field(default_factory=list)


def _check(t, gyro, acc):
    t, gyro, acc = check_inputs(t, gyro, acc)
    if len(t) < 200 or not t[-1] - t[0] >= 5.0:
        raise ParameterError(f"tuning the 3-D filter needs at least 5 s and 200 samples of log, got "
                             f"{len(t)} samples over {t[-1] - t[0] if len(t) else 0:.3g} s")
    return t, gyro, acc


def tilt3d_loglik(params: Tilt3DParams, t, gyro, acc) -> float:
    """The innovation log-likelihood of the filter with ``params`` on a log (module doc)."""
    est = Tilt3D(params).run(t, gyro, acc, loglik=True)
    return float(np.sum(est.loglik))


def quiet_noise(t, gyro, acc) -> tuple[float, float, float]:
    """The white-noise densities of the gyro [deg/s/sqrt(Hz)] and the accelerometer
    [m/s^2/sqrt(Hz)] from the log's quietest second, and its start [s]: second differences
    (x[k+1] - 2 x[k] + x[k-1], 6 sigma^2 for white noise, a smooth motion adds little), RMS
    over the three axes; the second with the least of both (each relative to its median)."""
    dt = float(np.median(np.diff(t)))
    w = max(int(round(1.0 / dt)), 10)
    n = (len(t) - 2) // w
    if n < 1:
        raise ParameterError(f"need at least {w + 2} samples to measure the noise, got {len(t)}")
    dg = (gyro[2:] - 2 * gyro[1:-1] + gyro[:-2])[: n * w].reshape(n, w, 3)
    da = (acc[2:] - 2 * acc[1:-1] + acc[:-2])[: n * w].reshape(n, w, 3)
    sg = np.sqrt(np.nanmean(dg ** 2, axis=(1, 2)) / 6)  # per-sample std of one axis, per second
    sa = np.sqrt(np.nanmean(da ** 2, axis=(1, 2)) / 6)
    k = int(np.nanargmin(sg / max(np.nanmedian(sg), 1e-300) + sa / max(np.nanmedian(sa), 1e-300)))
    return float(sg[k] * math.sqrt(dt)), float(sa[k] * math.sqrt(dt)), float(t[1 + k * w])


def rest_thresholds(t, gyro, acc, base: Tilt3DParams | None = None) -> dict[str, float]:
    """rest_gyro_dps and rest_acc_mps2 from the noise of the log's quietest second
    (:func:`quiet_noise`): |x - low-pass|^2 over three axes averages 3 sigma^2 at rest; six
    sigma per axis clears its tail. Kept between a tenth of the defaults and the defaults."""
    base = base or Tilt3DParams()
    dt = float(np.median(np.diff(t)))
    ng, na, _ = quiet_noise(t, gyro, acc)
    k = 6 * math.sqrt(3) / math.sqrt(dt)
    return {"rest_gyro_dps": float(np.clip(k * ng, 0.1 * base.rest_gyro_dps, base.rest_gyro_dps)),
            "rest_acc_mps2": float(np.clip(k * na, 0.1 * base.rest_acc_mps2, base.rest_acc_mps2))}


def _window(t: np.ndarray, max_s: float) -> slice:
    """The middle max_s seconds of the log, counted in samples at the median step (an
    outlying time stamp does not empty it)."""
    m = int(max_s / float(np.median(np.diff(t))))
    if len(t) <= m:
        return slice(0, len(t))
    a = (len(t) - m) // 2
    return slice(a, a + m)


def tune_tilt3d(t, gyro, acc, base: Tilt3DParams | None = None, *, max_s: float = MAX_TUNE_S,
                fields: tuple[str, ...] | None = None) -> Tilt3DTuning:
    """Tune :class:`Tilt3DParams` on a log: time stamps [s], gyro [deg/s] (n, 3),
    accelerometer [m/s^2] (n, 3), no truth (module doc). ``base`` gives the fields that are
    not tuned (and the starting point); ``fields`` the ones maximum likelihood fits (of
    TUNED_FIELDS; default DEFAULT_FIELDS)."""
    from scipy.optimize import minimize

    t0 = time.perf_counter()
    t, gyro, acc = _check(t, gyro, acc)
    base = base or Tilt3DParams()
    names = tuple(fields or DEFAULT_FIELDS)
    for n in names:
        if n not in TUNED_FIELDS:
            raise ParameterError(f"cannot tune {n!r}; tunable: {', '.join(TUNED_FIELDS)}")
    notes = []
    # the sensors' white noise from the quiet second: the innovations of a body that
    # accelerates cannot tell a noisy gyro from a noisy accelerometer (their likelihood
    # runs off to a gyro that explains every acceleration as a turn)
    ng, na, quiet_t = quiet_noise(t, gyro, acc)
    # (a noise-free or coarsely quantised log measures 0: the floors keep the model proper)
    measured = {"gyro_noise_dps_per_sqrt_hz": max(ng, 1e-5), "acc_noise_mps2_per_sqrt_hz": max(na, 1e-6)}
    notes.append(f"gyro and accelerometer white noise from the quietest second of the log ({quiet_t:.1f} s)")
    rest = rest_thresholds(t, gyro, acc, base) if base.rest else {}
    base = base.replace(**rest, **measured)
    sl = _window(t, max_s)
    if sl != slice(0, len(t)):
        notes.append(f"likelihood over {t[sl][0]:.1f}-{t[sl][-1]:.1f} s of the log (the middle {max_s:g} s)")
    tt, gg, aa = t[sl], gyro[sl], acc[sl]
    start = [getattr(base, n) for n in names]
    if not math.isfinite(base.vel_noise_mps_per_sqrt_hz) and "vel_noise_mps_per_sqrt_hz" in names:
        start[names.index("vel_noise_mps_per_sqrt_hz")] = Tilt3DParams().vel_noise_mps_per_sqrt_hz
    lo = [math.log(TUNED_FIELDS[n][1][0]) for n in names]
    hi = [math.log(TUNED_FIELDS[n][1][1]) for n in names]
    theta0 = np.clip(np.log(np.maximum(start, 1e-300)), lo, hi)
    evals = 0
    f = Tilt3D(base)
    from tiltfusion.estimators.tilt3d import TiltEstimates

    out = TiltEstimates.empty(len(tt))

    def params_of(theta) -> Tilt3DParams:
        th = np.clip(theta, lo, hi)
        return base.replace(**{n: float(math.exp(v)) for n, v in zip(names, th)})

    def nll(theta) -> float:
        nonlocal evals
        evals += 1
        p = params_of(theta)
        f.params, f._consts = p, p.constants()
        f.reset()
        f.run(tt, gg, aa, out=out, loglik=True)
        v = -float(np.sum(out.loglik))
        # a quadratic wall outside the bounds keeps Nelder-Mead inside
        over = np.sum(np.maximum(np.asarray(theta) - hi, 0) ** 2 + np.maximum(lo - np.asarray(theta), 0) ** 2)
        return v + 1e3 * over if math.isfinite(v) else 1e300

    ll0 = -nll(theta0)
    res = minimize(nll, theta0, method="Nelder-Mead",
                   options=dict(xatol=1e-3, fatol=1e-3, maxiter=150 * len(names), initial_simplex=None))
    theta = np.clip(res.x, lo, hi)
    ests = _intervals_3d(nll, names, theta, lo, hi)
    params = params_of(theta)
    for k, v in measured.items():
        ests[k] = Estimate1(v, math.nan, math.nan, "deg/s/sqrt(Hz)" if k.startswith("gyro") else "m/s^2/sqrt(Hz)",
                            identified=False)
    for k, v in rest.items():
        ests[k] = Estimate1(v, math.nan, math.nan, "deg/s" if k == "rest_gyro_dps" else "m/s^2",
                            identified=False)
    if rest:
        notes.append("rest thresholds from the noise of the log's quietest second (six sigma)")
    est = Tilt3D(params).run(tt, gg, aa, loglik=True)
    ok = np.isfinite(est.nis)
    nis_mean = float(np.mean(est.nis[ok]) / 2) if ok.any() else math.nan
    return Tilt3DTuning(params, ests, -float(res.fun), ll0, len(tt), (float(tt[0]), float(tt[-1])), nis_mean,
                        evals, time.perf_counter() - t0, notes)


def _intervals_3d(nll, names, theta, lo, hi) -> dict[str, Estimate1]:
    """95 % intervals in the log-parameters from the observed information (tiltfusion.tuning's)."""
    from tiltfusion.tuning.selftune import _intervals

    return _intervals(nll, list(names), list(theta), lo, hi, h=0.05, units={n: TUNED_FIELDS[n][0] for n in names})


def tune_axis(t, gyro, acc, axis: str, up: str = "z", **kwargs):
    """Tune the single-axis filter (``filter --axis``) on a 6-axis log: the tuner of
    tiltfusion.tuning on the gyro of ``axis`` and the accelerometer's tilt about it
    (module doc). Returns its :class:`~tiltfusion.tuning.selftune.TuneResult` (``.params`` is a
    KalmanParams for the profile's [filter] table)."""
    from tiltfusion.io.imu_logs import AXES, TiltUnwrapper, accel_tilt_deg
    from tiltfusion.tuning.selftune import tune

    if axis not in AXES:
        raise ParameterError(f"axis must be x, y or z, got {axis!r}")
    t = np.ascontiguousarray(t, dtype=float)
    incl = TiltUnwrapper()(accel_tilt_deg(np.asarray(acc, dtype=float), axis, up))
    return tune(t, np.ascontiguousarray(np.asarray(gyro, dtype=float)[:, AXES.index(axis)]), incl, **kwargs)


def read_imu_log(log: str, *, acc_unit: str | None = None, gyro_unit: str | None = None, bad_acc: str = "refuse",
                 acc_offset=None, **checks):
    """A whole 6-axis log as (t, gyro [deg/s], acc [m/s^2], ImuReport), checked as `filter`
    checks it (``checks``: read_imu_chunks' bad_gyro, limits, fmt; the units, if given,
    override the format's); ``acc_offset`` (3,) [m/s^2], a calibrated accelerometer offset,
    is subtracted from every reading, as `filter` does."""
    from tiltfusion.io.imu_logs import ImuReport, read_imu_chunks

    report = ImuReport(file=log)
    parts = list(read_imu_chunks(log, acc_unit=acc_unit, gyro_unit=gyro_unit, bad_acc=bad_acc, report=report,
                                 **checks))
    if not parts:
        raise ParameterError(f"{log}: no data rows")
    cat = np.concatenate
    acc = cat([c.acc for c in parts])
    if acc_offset is not None:
        acc = acc - np.asarray(acc_offset, dtype=float)
    return cat([c.t for c in parts]), cat([c.gyro for c in parts]), acc, report


def summary(res: Tilt3DTuning) -> list[str]:
    """Lines saying what :func:`tune_tilt3d` found, for the CLI."""
    p = res.params
    # the direction's variance is a floor for the body's own accelerations, far above the
    # accelerometer's white noise: on a calm log the NIS sits well below 1 (0.002 at rest on a
    # simulated MPU-6050, 0.2-0.4 over a 20-120 s run); that is the floor, not a misfit
    white = math.degrees(p.acc_noise_mps2_per_sqrt_hz / p.gravity_mps2)
    floor = f" (below 1: acc_tilt_noise {p.acc_tilt_noise_deg_per_sqrt_hz:.3g} deg/sqrt(Hz), the floor for " \
        f"the body's accelerations, is {p.acc_tilt_noise_deg_per_sqrt_hz / white:.0f}x the accelerometer's noise)" \
        if res.nis_mean < 0.8 and white > 0 else ""
    lines = [f"3-D filter tuned on {res.window[1] - res.window[0]:.4g} s ({res.n} rows) by the innovation "
             f"likelihood (no truth): log L {res.loglik:.6g} (defaults {res.loglik_defaults:.6g}); "
             f"NIS per dof {res.nis_mean:.3g}{floor}; {res.seconds:.2f} s"]
    for k, e in res.estimates.items():
        how = e.interval_text() if e.identified else (
            "measured on the quietest second" if k in ("gyro_noise_dps_per_sqrt_hz", "acc_noise_mps2_per_sqrt_hz")
            else "set from the measured noise" if k.startswith("rest_") else e.interval_text())
        lines.append(f"  {k} = {e.value:.4g} {e.unit} ({how})")
    return lines


def filter_params(log: str, profile: str | None, *, tune: bool, read_kwargs: dict, echo,
                  **changes) -> Tilt3DParams:
    """The 3-D filter ``filter --tilt3d`` runs: the profile's [tilt3d] table; without one,
    tuned on the log (and said so through ``echo``), or the defaults when ``tune`` is False.
    ``changes`` (e.g. rest=False) apply on top."""
    from tiltfusion.io.robot_profile import tilt3d_params

    from tiltfusion.tuning.calibrate import imu_acc_offset

    p = tilt3d_params(profile)
    if p is not None:
        return p.replace(**changes)
    if not tune:
        return Tilt3DParams(**changes)
    # tuned on the readings the filter will run on: less the calibrated offset
    t, gyro, acc, _ = read_imu_log(log, acc_offset=imu_acc_offset(profile), **read_kwargs)
    try:
        res = tune_tilt3d(t, gyro, acc, Tilt3DParams(**changes))
    except ParameterError as e:
        echo(f"warning: cannot tune the 3-D filter on the log ({e}); filtered with the defaults")
        return Tilt3DParams(**changes)
    echo(f"no [tilt3d] table in the profile: tuned on the log ({setting('no_tune')} uses the defaults; "
         "`tiltfusion tune LOG --tilt3d --out P.toml` keeps a tuning)")
    for line in summary(res):
        echo(line)
    return res.params.replace(**changes)


def tune_imu_profile(log: str, out: str, profile: str, *, axis: str | None = None, up: str = "z",
                     read_kwargs: dict | None = None) -> list[str]:
    """`tune LOG --tilt3d` (``axis`` None) or `tune LOG --axis A`: tune on a 6-axis log and
    write the profile ``out`` (the [tilt3d] and [tilt3d_tuning] tables, or [filter] and
    [tuning]), keeping the tables of ``profile`` that this does not set. The accelerometer
    offset a 6-axis `calibrate` wrote into ``profile`` is subtracted first (the filters
    subtract it too). Returns what to print."""
    from tiltfusion.tuning.calibrate import imu_acc_offset

    from pathlib import Path

    from tiltfusion.io.robot_profile import filter_table, read_profile, tilt3d_table, tilt3d_tuning_table, tuning_table, write_profile

    if Path(out).resolve() == Path(log).resolve():
        raise ParameterError(f"the profile to write ({out}) must not be the log ({log})")
    base = read_profile(profile)
    offset = imu_acc_offset(profile)
    t, gyro, acc, report = read_imu_log(log, acc_offset=offset, **(read_kwargs or {}))
    lines = [f"note: {w}" for w in report.warnings()]
    if offset is not None:
        lines.append(f"note: the calibrated accelerometer offset {np.round(offset, 4).tolist()} m/s^2 is subtracted")
    if axis is None:
        start = Tilt3DParams(**base.tilt3d) if base.tilt3d else None
        res = tune_tilt3d(t, gyro, acc, start)
        base.tilt3d = tilt3d_table(res.params)
        base.tilt3d_tuning = tilt3d_tuning_table(res, log)
        lines += summary(res)
    else:
        res = tune_axis(t, gyro, acc, axis, up)
        base.filter = filter_table(res.params)
        base.tuning = tuning_table(res, log)
        base.tuning["imu_axis"] = axis
        base.tuning["imu_up"] = up
        p = res.params
        lines.append(f"single-axis filter (tilt about {axis}, {up} up) tuned by the innovation likelihood: "
                     f"q_angle={p.q_angle:.4g} deg^2/s, q_drift={p.q_drift:.4g} (deg/s)^2/s, r={p.r:.4g} deg^2")
    write_profile(base, out)
    return lines + [f"wrote {out}"]
