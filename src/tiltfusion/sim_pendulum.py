"""Accelerometer tilt on a moving body: a swinging pendulum and a driving robot.

An accelerometer used as an inclinometer measures the specific force f = a - g, and its
tilt atan2(f_x, f_z) is the angle only at rest. Two seeded scenarios, each a log like a
user's (t, gyro [deg/s], incl [deg]) with the truth beside it:

``pendulum``  an IMU at a lever arm L below a pivot, swung by hand in bursts (peaks of
              60-340 deg/s) with rests between. In the body frame (x tangential,
              z towards the pivot) f_x = g sin(th) + L alpha, f_z = g cos(th) + L omega^2,
              so the tilt read is atan2(g sin th + L alpha, g cos th + L omega^2):
              tangential and centripetal errors that move with the swing. The
              accelerometer is sampled at 25 Hz and held between samples in the 100-Hz log,
              with heavy-tailed (Student-t) vibration while moving; the gyro is a MEMS one:
              +-500 deg/s, the mean rate over each step (its digital low-pass), a bias
              with a random walk, white noise, quantised.
``drive``     a robot driving in bursts: forward accelerations of up to +-3 m/s^2 (the
              tilt read is off by atan(a/g), for seconds at a time), bumps (heavy-tailed)
              while driving, a small pitch sway of the body, stops between runs.

Both run on a 1-kHz grid; the sensors sample it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .scenarios import check_seed

__all__ = ["BodyLog", "MotionSensors", "simulate_pendulum", "simulate_drive", "BODY_SCENARIOS"]

_FINE_HZ = 1000.0
_G = 9.80665


@dataclass(frozen=True)
class MotionSensors:
    """The IMU of the moving-body scenarios.

    rate_hz:            rows per second of the log (the gyro's rate) [Hz]
    acc_rate_hz:        the accelerometer's rate; held between its samples [Hz]
    gyro_range_dps:     the gyro clips at +-range [deg/s]
    gyro_noise_dps:     white noise of a gyro sample [deg/s]
    gyro_bias_dps:      bias at power-on [deg/s]
    gyro_bias_rw_dps_per_sqrt_s: random walk of the bias [deg/s/sqrt(s)]
    gyro_lsb_dps:       quantisation step [deg/s]
    acc_noise_g:        white noise of each accelerometer axis [g]
    acc_vib_g:          scale of the heavy-tailed vibration while moving [g] (Student-t, 3 dof), at
                        100 deg/s (the pendulum: in proportion to the rate) or 1 m/s^2 (the robot)
    """

    rate_hz: float = 100.0
    acc_rate_hz: float = 25.0
    gyro_range_dps: float = 500.0
    gyro_noise_dps: float = 0.15
    gyro_bias_dps: float = 1.2
    gyro_bias_rw_dps_per_sqrt_s: float = 0.02
    gyro_lsb_dps: float = 0.061
    acc_noise_g: float = 0.004
    acc_vib_g: float = 0.01


@dataclass
class BodyLog:
    """A simulated log: t [s], gyro [deg/s], incl [deg] (the accelerometer's tilt, held),
    true_angle [deg], true_rate [deg/s], true_drift (the gyro bias) [deg/s]."""

    scenario: str
    seed: int
    t: np.ndarray
    gyro: np.ndarray
    incl: np.ndarray
    true_angle: np.ndarray
    true_rate: np.ndarray
    true_drift: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def as_columns(self) -> dict[str, np.ndarray]:
        return {c: getattr(self, c) for c in ("t", "gyro", "incl", "true_angle", "true_rate", "true_drift")}


def _bursts(t: np.ndarray, rng, duration_s: float, amp: tuple[float, float], freq: tuple[float, float],
            length: tuple[float, float], rest: tuple[float, float]) -> np.ndarray:
    """Bursts of a sinusoid under a raised-cosine envelope, rests between (smooth, so the
    rate and acceleration are those of a body, with no steps)."""
    x = np.zeros_like(t)
    t0 = rng.uniform(*rest)
    while t0 < duration_s - 2.0:
        d = rng.uniform(*length)
        a, f, ph = rng.uniform(*amp) * rng.choice((-1, 1)), rng.uniform(*freq), rng.uniform(0, 2 * math.pi)
        u = (t - t0) / d
        inside = (u > 0) & (u < 1)
        env = 0.5 * (1 - np.cos(2 * math.pi * u[inside]))
        x[inside] += a * env * np.sin(2 * math.pi * f * (t[inside] - t0) + ph)
        t0 += d + rng.uniform(*rest)
    return x


def _derivative(x: np.ndarray, dt: float) -> np.ndarray:
    return np.gradient(x, dt, edge_order=2)


def _sensors(name: str, seed: int, t: np.ndarray, angle: np.ndarray, fx: np.ndarray, fz: np.ndarray,
             moving: np.ndarray, s: MotionSensors, rng) -> BodyLog:
    dt = t[1] - t[0]
    rate = _derivative(angle, dt)
    every = int(round(_FINE_HZ / s.rate_hz))
    acc_every = int(round(_FINE_HZ / s.acc_rate_hz))
    bias = s.gyro_bias_dps + np.cumsum(rng.standard_normal(len(t))) * s.gyro_bias_rw_dps_per_sqrt_s * math.sqrt(dt)
    idx = np.arange(0, len(t), every)
    # a MEMS gyro's digital low-pass: each sample is the mean rate over the step before it
    mean_rate = np.diff(angle[idx], prepend=angle[0]) / (every * dt)
    gyro = mean_rate + bias[idx] + rng.standard_normal(len(idx)) * s.gyro_noise_dps
    gyro = np.clip(np.rint(gyro / s.gyro_lsb_dps) * s.gyro_lsb_dps, -s.gyro_range_dps, s.gyro_range_dps)
    aidx = np.arange(0, len(t), acc_every)
    na = len(aidx)
    vib = s.acc_vib_g * _G * moving[aidx] * rng.standard_t(3, size=(2, na))
    ax = fx[aidx] + rng.standard_normal(na) * s.acc_noise_g * _G + vib[0]
    az = fz[aidx] + rng.standard_normal(na) * s.acc_noise_g * _G + vib[1]
    tilt = np.degrees(np.arctan2(ax, az))
    # held: each log row carries the latest accelerometer sample
    held = tilt[np.searchsorted(aidx, idx, side="right") - 1]
    return BodyLog(name, seed, t[idx].copy(), gyro, held, angle[idx].copy(), rate[idx].copy(), bias[idx].copy())


def simulate_pendulum(duration_s: float = 60.0, seed: int = 0, lever_arm_m: float = 0.3,
                      sensors: MotionSensors = MotionSensors(), length_m: float = 0.4) -> BodyLog:
    """The pendulum scenario (module doc): an IMU ``lever_arm_m`` [m] below the pivot of a
    body that swings near the frequency of a ``length_m`` [m] pendulum."""
    _check(duration_s, lever_arm_m)
    if not (math.isfinite(length_m) and 0.05 <= length_m <= 10.0):
        raise ParameterError(f"length_m must be 0.05..10 m, got {length_m!r}")
    rng = np.random.default_rng(check_seed(seed))
    t = np.arange(int(round(duration_s * _FINE_HZ))) / _FINE_HZ
    freq = math.sqrt(_G / length_m) / (2 * math.pi)  # the swing's frequency
    angle = _bursts(t, rng, duration_s, (15.0, 60.0), (0.8 * freq, 1.2 * freq), (4.0, 9.0), (2.0, 5.0))
    angle += 3.0 * np.sin(2 * math.pi * 0.03 * t + rng.uniform(0, 6.3))  # where it hangs drifts a little
    dtf = 1.0 / _FINE_HZ
    om = np.radians(_derivative(angle, dtf))
    al = _derivative(om, dtf)
    th = np.radians(angle)
    fx = _G * np.sin(th) + lever_arm_m * al
    fz = _G * np.cos(th) + lever_arm_m * om * om
    moving = np.abs(np.degrees(om)) / 100.0
    return _sensors("pendulum", seed, t, angle, fx, fz, moving, sensors, rng)


def simulate_drive(duration_s: float = 60.0, seed: int = 0, sensors: MotionSensors = MotionSensors()) -> BodyLog:
    """The driving-robot scenario (module doc)."""
    _check(duration_s, 0.0)
    rng = np.random.default_rng(check_seed(seed))
    t = np.arange(int(round(duration_s * _FINE_HZ))) / _FINE_HZ
    # forward acceleration: bursts of speed-ups and brakings; the body pitches with them
    acc = _bursts(t, rng, duration_s, (0.8, 3.0), (0.1, 0.4), (3.0, 8.0), (1.0, 4.0))
    angle = 0.8 * acc + _bursts(t, rng, duration_s, (1.0, 4.0), (0.5, 1.5), (2.0, 5.0), (1.0, 3.0))
    angle += 2.0 * np.sin(2 * math.pi * 0.02 * t + rng.uniform(0, 6.3))  # the ground's slope
    th = np.radians(angle)
    fx = acc * np.cos(th) + _G * np.sin(th)
    fz = -acc * np.sin(th) + _G * np.cos(th)
    moving = np.abs(acc)
    return _sensors("drive", seed, t, angle, fx, fz, moving, sensors, rng)


def _check(duration_s: float, lever_arm_m: float) -> None:
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and 10.0 <= duration_s <= 3600.0):
        raise ParameterError(f"duration must be 10..3600 s for a moving-body scenario, got {duration_s!r}")
    if not (math.isfinite(lever_arm_m) and 0.0 <= lever_arm_m <= 5.0):
        raise ParameterError(f"lever_arm_m must be 0..5 m, got {lever_arm_m!r}")


#: the moving-body scenarios of `tiltfusion simulate`, by name
BODY_SCENARIOS = {"pendulum": simulate_pendulum, "drive": simulate_drive}
