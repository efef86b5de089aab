"""Held-out logs for the self-tuning: sensor structures written independently of
:mod:`tiltfusion.sensors` (no fine grid, no ADC; the motion and the inclinometer's lag
are analytic), each with the true sensor-error model it was made with.

The gyro sample of a row is the mean true rate over that row's step plus the bias plus
white noise (so its integral is exact, the [angle, drift] filter's structure); the bias
is a Gauss-Markov walk around an offset, optionally plus a thermal ramp; the
inclinometer reads the true angle through an optional first-order lag (exact, from the
sinusoids' frequency response and the start transient) plus white or first-order
correlated noise. Scenarios (``SCENARIOS``): white, correlated, lag, irregular (jittered
steps, 10 % of rows dropped), 500hz, thermal (a bias ramp), clipping (the gyro clips at
its range in fast swings), and the issue's measured case 1 (``case1``).

Units: deg, deg/s, s; densities deg^2/s and (deg/s)^2/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from tiltfusion.registry import Registry
from tiltfusion.estimators.kalman import KalmanParams

__all__ = ["LogSpec", "SimLog", "SCENARIOS", "simulate_log", "exact_model", "exact_params", "Score", "score"]


@dataclass(frozen=True)
class LogSpec:
    """One held-out log.

    duration_s, rate_hz:  length [s] and nominal sample rate [Hz]
    motion:               (amplitude [deg], frequency [Hz]) sinusoids, random phases
    gyro_noise_density:   q_angle of the model [deg^2/s]: per-sample std sqrt(q/dt)
    bias_offset_dps:      the bias's mean [deg/s]; bias_tau_s: its Gauss-Markov time
                          constant [s] (inf: random walk); bias_walk: its density [(deg/s)^2/s]
    bias_ramp_dps_per_s:  a thermal drift of the bias [deg/s per s] (0: none)
    incl_std_deg:         inclinometer noise std [deg]; incl_corr_s: its correlation time [s]
    incl_lag_s:           first-order lag of the inclinometer [s]
    jitter:               relative jitter of the steps (0: regular); drop: fraction of rows dropped
    gyro_range_dps:       the gyro clips at +- this [deg/s] (inf: no clipping)
    """

    duration_s: float = 120.0
    rate_hz: float = 50.0
    motion: tuple[tuple[float, float], ...] = ((10.0, 0.05), (4.0, 0.3), (1.5, 1.1))
    gyro_noise_density: float = 0.0128
    bias_offset_dps: float = 2.0
    bias_tau_s: float = math.inf
    bias_walk: float = 0.0018
    bias_ramp_dps_per_s: float = 0.0
    incl_std_deg: float = 0.33
    incl_corr_s: float = 0.0
    incl_lag_s: float = 0.0
    jitter: float = 0.0
    drop: float = 0.0
    gyro_range_dps: float = math.inf

    @property
    def exact_two_state(self) -> bool:
        """Whether the [angle, drift] filter's structure is exact for this log."""
        return (self.incl_corr_s == 0 and self.incl_lag_s == 0 and self.bias_ramp_dps_per_s == 0
                and math.isinf(self.gyro_range_dps))


SCENARIOS: Registry = Registry("held-out log", {
    "white": LogSpec(),
    "correlated": LogSpec(incl_std_deg=0.25, incl_corr_s=0.08),
    "lag": LogSpec(incl_std_deg=0.2, incl_lag_s=0.1),
    "irregular": LogSpec(jitter=0.3, drop=0.1),
    "500hz": LogSpec(duration_s=40.0, rate_hz=500.0, gyro_noise_density=0.004, incl_std_deg=0.8),
    "thermal": LogSpec(bias_walk=2e-4, bias_ramp_dps_per_s=0.01),
    "clipping": LogSpec(motion=((25.0, 0.9), (5.0, 0.13)), gyro_range_dps=100.0),
    # issue 9, measured case 1: 50 Hz, 180 s, +-30 deg sine, exact 2-state structure
    "case1": LogSpec(duration_s=180.0, motion=((30.0, 0.2),), gyro_noise_density=0.0128, bias_offset_dps=3.6,
                     bias_tau_s=600.0, bias_walk=0.0018, incl_std_deg=math.sqrt(0.109)),
})


@dataclass
class SimLog:
    """A simulated log with its truth: t [s], gyro [deg/s], incl [deg] (nan: no reading),
    true_angle [deg], true_bias [deg/s], and the spec it was made from."""

    t: np.ndarray
    gyro: np.ndarray
    incl: np.ndarray
    true_angle: np.ndarray
    true_bias: np.ndarray
    spec: LogSpec = field(repr=False)


def simulate_log(spec: LogSpec | str, seed: int = 0, duration_s: float | None = None) -> SimLog:
    """Simulate one held-out log (module doc); ``spec`` a LogSpec or a SCENARIOS name."""
    if isinstance(spec, str):
        spec = SCENARIOS[spec]
    if duration_s is not None:
        spec = replace(spec, duration_s=float(duration_s))
    rng = np.random.default_rng(seed)
    dt0 = 1.0 / spec.rate_hz
    n0 = int(round(spec.duration_s * spec.rate_hz))
    steps = dt0 * (1.0 + spec.jitter * rng.uniform(-1, 1, n0))
    t = np.concatenate([[0.0], np.cumsum(steps[1:])])
    if spec.drop > 0:
        keep = rng.random(n0) >= spec.drop
        keep[0] = True
        t = t[keep]
    n = len(t)
    amps = np.array([a for a, _ in spec.motion])
    om = 2 * np.pi * np.array([f for _, f in spec.motion])
    ph = rng.uniform(0, 2 * np.pi, len(amps))
    angle = (amps * np.sin(np.outer(t, om) + ph)).sum(axis=1)
    dt = np.diff(t)
    # gyro: mean true rate over each step (exact increments of the angle), bias of the
    # step's start, white noise of density q: per-sample variance q/dt
    bias = np.empty(n)
    b = spec.bias_offset_dps
    bias[0] = b
    for i in range(1, n):
        d = dt[i - 1]
        if math.isinf(spec.bias_tau_s):
            b = b + math.sqrt(spec.bias_walk * d) * rng.standard_normal()
        else:
            a = math.exp(-d / spec.bias_tau_s)
            b = spec.bias_offset_dps + a * (b - spec.bias_offset_dps) + \
                math.sqrt(spec.bias_walk * spec.bias_tau_s / 2 * (1 - a * a)) * rng.standard_normal()
        bias[i] = b
    bias = bias + spec.bias_ramp_dps_per_s * t
    gyro = np.empty(n)
    gyro[0] = bias[0] + (amps * om * np.cos(ph)).sum()
    gyro[1:] = np.diff(angle) / dt + bias[:-1] + np.sqrt(spec.gyro_noise_density / dt) * rng.standard_normal(n - 1)
    gyro = np.clip(gyro, -spec.gyro_range_dps, spec.gyro_range_dps)
    # inclinometer: exact first-order lag of the sinusoids, started settled at angle[0]
    if spec.incl_lag_s > 0:
        tau = spec.incl_lag_s
        gain = 1 / np.sqrt(1 + (om * tau) ** 2)
        shift = np.arctan(om * tau)
        steady = (amps * gain * np.sin(np.outer(t, om) + ph - shift)).sum(axis=1)
        steady0 = (amps * gain * np.sin(ph - shift)).sum()
        indicated = steady + (angle[0] - steady0) * np.exp(-t / tau)
    else:
        indicated = angle
    e = rng.standard_normal(n)
    if spec.incl_corr_s > 0:
        noise = np.empty(n)
        noise[0] = e[0]
        rho = np.exp(-dt / spec.incl_corr_s)
        for i in range(1, n):
            noise[i] = rho[i - 1] * noise[i - 1] + math.sqrt(1 - rho[i - 1] ** 2) * e[i]
    else:
        noise = e
    incl = indicated + spec.incl_std_deg * noise
    return SimLog(t, gyro, incl, angle, bias, spec)


def exact_model(spec: LogSpec | str):
    """The true sensor-error model of a spec, as a :class:`~tiltfusion.tuning.selftune.NoiseModel`
    (the bias as a random walk; its Gauss-Markov pull over hundreds of seconds and the
    thermal ramp are beyond the model)."""
    from tiltfusion.tuning.selftune import NoiseModel

    if isinstance(spec, str):
        spec = SCENARIOS[spec]
    return NoiseModel(q_angle=spec.gyro_noise_density, q_drift=spec.bias_walk, incl_var=spec.incl_std_deg ** 2,
                      incl_corr_s=spec.incl_corr_s, incl_lag_s=spec.incl_lag_s, quant_var=1e-12)


def exact_params(log: SimLog) -> KalmanParams:
    """The [angle, drift] filter with the simulation's true values, started from the true
    bias (the exact-model filter where the 2-state structure is exact)."""
    s = log.spec
    return KalmanParams(q_angle=s.gyro_noise_density, q_drift=s.bias_walk, r=s.incl_std_deg ** 2,
                        drift0_dps=float(log.true_bias[0]), p0_drift=max(s.bias_walk * 1.0, 1e-8))


@dataclass(frozen=True)
class Score:
    """The self-tuned filter on one held-out log against its truth (after the lock-on).

    rmse_deg, exact_rmse_deg: angle RMSE of the self-tuned filter and of the exact-model
                  filter (the true model run as the filter, started from the true bias)
    nees:         mean of error^2 / angle_std^2 of the self-tuned filter (1: honest)
    nis:          its mean normalised innovation squared on the log
    identified:   relative errors of the identified q_angle, q_drift, incl_var, lag
    """

    rmse_deg: float
    exact_rmse_deg: float
    nees: float
    nis: float
    identified: dict
    result: object = field(repr=False, default=None)

    @property
    def ratio(self) -> float:
        return self.rmse_deg / self.exact_rmse_deg


def score(log: SimLog, settle_s: float = 1.0, **tune_kw) -> Score:
    """Self-tune on ``log`` with no truth (as `tiltfusion filter` does) and score it."""
    from tiltfusion.estimators.kalman import TiltKalman
    from tiltfusion.tuning.selftune import model_filter, tune

    res = tune(log.t, log.gyro, log.incl, **tune_kw)
    est = TiltKalman(res.params).run(log.t, log.gyro, log.incl)
    keep = log.t >= log.t[0] + settle_s
    err = est.angle[keep] - log.true_angle[keep]
    exact = model_filter(exact_model(log.spec), log.t, log.gyro, log.incl, float(log.true_bias[0]),
                         max(log.spec.bias_walk, 1e-8))
    e_exact = exact.angle[keep] - log.true_angle[keep]
    s, m = log.spec, res.identified.model
    ident = {"q_angle": m.q_angle / s.gyro_noise_density - 1, "q_drift": m.q_drift / s.bias_walk - 1,
             "incl_var": m.incl_var / s.incl_std_deg ** 2 - 1,
             "incl_lag_s": (m.incl_lag_s / s.incl_lag_s - 1) if s.incl_lag_s > 0 else m.incl_lag_s}
    return Score(float(np.sqrt(np.mean(err ** 2))), float(np.sqrt(np.mean(e_exact ** 2))),
                 float(np.mean(err ** 2 / est.angle_std[keep] ** 2)), res.filter_consistency.mean, ident, res)
