"""Seeded synthetic 6-axis IMU logs with exact truth, for tests, tuning and examples.

The body turns with a smooth random angular velocity (a sum of sinusoids per axis, as
fast and as far as asked: full turns, upside down), held constant over each sample
interval, so the true attitude is its exact integral (q_k = q_{k-1} (x) exp(w_k dt_k / 2)).
The gyro reads w_k plus a bias (constant plus random walk) and white noise; the
accelerometer reads the specific force R_k' (g e_z + a_k) plus white noise, where a_k is
the body's own acceleration: the derivative of a bounded horizontal sway, plus "bumps"
(velocity pulses that come and go, as when a robot hits something). Time stamps may be
irregular. Units: deg/s, m/s^2, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError

__all__ = ["ImuMotion", "ImuLog", "simulate_imu", "quat_mul", "quat_exp", "quat_up", "tilt_error_deg"]


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions w x y z."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation vectors (..., 3) [rad]."""
    r = np.asarray(rotvec, dtype=float)
    th = np.linalg.norm(r, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(th > 1e-12, np.sin(0.5 * th) / np.where(th > 0, th, 1.0), 0.5 - th * th / 48.0)
    return np.concatenate([np.cos(0.5 * th)[..., None], r * s[..., None]], -1)


def quat_up(q: np.ndarray) -> np.ndarray:
    """The earth's up (z) seen in the sensor frame, R' e_z, of sensor-to-earth quaternions."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)


def tilt_error_deg(up_est: np.ndarray, up_true: np.ndarray) -> np.ndarray:
    """Angle between two up vectors [deg]: the inclination error (atan2: exact at small angles)."""
    a, b = np.asarray(up_est, dtype=float), np.asarray(up_true, dtype=float)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


@dataclass(frozen=True)
class ImuMotion:
    """What the body does and what the sensors add; defaults are a lively hand-held IMU.

    rate_dps:            amplitude of each axis' angular velocity (sum of 3 sinusoids, 0.05-1.5 Hz)
    sway_mps2:           amplitude of the horizontal sway's acceleration (0.2-2 Hz, bounded velocity)
    bumps_per_s:         mean rate of bumps (velocity pulses of random direction, 3-D)
    bump_mps:            peak velocity of a bump; bump_width_s its duration scale
    gyro_bias_dps:       the constant gyro bias (x, y, z)
    gyro_bias_rw_dps_per_sqrt_s: random walk of the bias
    gyro_noise_dps_per_sqrt_hz, acc_noise_mps2_per_sqrt_hz: white-noise densities
    jitter:              time steps drawn uniformly in (1 - jitter, 1 + jitter) / rate_hz
    q0:                  initial attitude (w x y z, sensor to earth); None draws one at random
    gravity_mps2:        magnitude of gravity
    """

    rate_dps: float = 90.0
    sway_mps2: float = 0.0
    bumps_per_s: float = 0.0
    bump_mps: float = 0.3
    bump_width_s: float = 0.05
    gyro_bias_dps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias_rw_dps_per_sqrt_s: float = 0.0
    gyro_noise_dps_per_sqrt_hz: float = 0.0
    acc_noise_mps2_per_sqrt_hz: float = 0.0
    jitter: float = 0.0
    q0: tuple[float, float, float, float] | None = None
    gravity_mps2: float = 9.81

    def __post_init__(self):
        if not 0 <= self.jitter < 1:
            raise ParameterError(f"jitter must be in [0, 1), got {self.jitter!r}")


@dataclass
class ImuLog:
    """A simulated log with its truth: t [s], gyro [deg/s] (n, 3), acc [m/s^2] (n, 3),
    quat (n, 4) true attitude, up (n, 3) true up in the sensor frame, bias (n, 3) [deg/s],
    lin_acc (n, 3) the body's own acceleration (earth frame) [m/s^2]."""

    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    quat: np.ndarray
    up: np.ndarray
    bias: np.ndarray
    lin_acc: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def as_columns(self) -> dict[str, np.ndarray]:
        """The log in the 6-axis input format, with the truth in extra columns: true_pitch,
        true_roll [deg] (the same Euler convention as Tilt3D), true_up_x/y/z, true_bias_x/y/z
        [deg/s]."""
        from .estimators.tilt3d import pitch_roll_deg

        pr = pitch_roll_deg(self.up)
        cols = {"t": self.t}
        cols.update({f"g{a}": self.gyro[:, k] for k, a in enumerate("xyz")})
        cols.update({f"a{a}": self.acc[:, k] for k, a in enumerate("xyz")})
        cols.update(true_pitch=pr[:, 0], true_roll=pr[:, 1])
        cols.update({f"true_up_{a}": self.up[:, k] for k, a in enumerate("xyz")})
        cols.update({f"true_bias_{a}": self.bias[:, k] for k, a in enumerate("xyz")})
        return cols


def _sines(rng, t, n_axes, amp, f_lo, f_hi, k=3):
    """Sum of k sinusoids per axis with random frequencies and phases; returns value, derivative."""
    f = rng.uniform(f_lo, f_hi, (k, n_axes))
    ph = rng.uniform(0, 2 * np.pi, (k, n_axes))
    w = 2 * np.pi * f
    arg = t[:, None, None] * w + ph
    return amp / k * np.sin(arg).sum(1), amp / k * (w * np.cos(arg)).sum(1)


def simulate_imu(duration_s: float = 20.0, rate_hz: float = 200.0, motion: ImuMotion | None = None,
                 seed: int = 0) -> ImuLog:
    """A seeded synthetic 6-axis log; see the module doc."""
    m = motion or ImuMotion()
    from .scenarios import check_samples, check_seed

    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ParameterError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
    rng = np.random.default_rng(check_seed(seed))
    n = check_samples(duration_s, 1.0 / rate_hz, "6-axis simulation") + 1
    steps = rng.uniform(1 - m.jitter, 1 + m.jitter, n - 1) / rate_hz if m.jitter else np.full(n - 1, 1 / rate_hz)
    t = np.concatenate([[0.0], np.cumsum(steps)])
    dt = np.diff(t, prepend=t[0])
    # angular velocity held over (t[k-1], t[k]], the true attitude its exact integral
    omega_dps, _ = _sines(rng, t - 0.5 * dt, 3, m.rate_dps, 0.05, 1.5)
    if m.q0 is None:
        q0 = rng.standard_normal(4)
    else:
        q0 = np.asarray(m.q0, dtype=float)
    q = np.empty((n, 4))
    q[0] = q0 / np.linalg.norm(q0)
    steps_q = quat_exp(np.radians(omega_dps) * dt[:, None])
    for k in range(1, n):
        q[k] = quat_mul(q[k - 1], steps_q[k])
        q[k] /= np.linalg.norm(q[k])
    # the body's own acceleration (earth frame): a bounded sway and bumps, both the
    # derivatives of velocities that come and go
    lin = np.zeros((n, 3))
    if m.sway_mps2 > 0:
        _, a = _sines(rng, t, 2, 1.0, 0.2, 2.0)
        lin[:, :2] = a * (m.sway_mps2 / np.max(np.abs(a)))
    if m.bumps_per_s > 0:
        times = np.cumsum(rng.exponential(1 / m.bumps_per_s, int(3 * duration_s * m.bumps_per_s) + 3))
        for t0 in times[times < duration_s]:
            d = rng.standard_normal(3)
            d /= np.linalg.norm(d)
            x = (t - t0) / m.bump_width_s
            near = np.abs(x) < 6
            lin[near] += (m.bump_mps * -2 * x[near] / m.bump_width_s * np.exp(-x[near] ** 2))[:, None] * d
    up = quat_up(q)
    # specific force in the sensor frame: R' (g e_z + a)
    f_earth = lin + np.array([0.0, 0.0, m.gravity_mps2])
    w, x, y, z = q.T
    R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                  np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                  np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)
    acc = np.einsum("nji,nj->ni", R, f_earth)
    bias = np.tile(np.asarray(m.gyro_bias_dps, dtype=float), (n, 1))
    if m.gyro_bias_rw_dps_per_sqrt_s > 0:
        walk = rng.standard_normal((n, 3)) * m.gyro_bias_rw_dps_per_sqrt_s * np.sqrt(dt)[:, None]
        bias += np.cumsum(walk, axis=0)
    per_sample = 1.0 / np.sqrt(np.where(dt > 0, dt, 1 / rate_hz))[:, None]
    gyro = omega_dps + bias + rng.standard_normal((n, 3)) * m.gyro_noise_dps_per_sqrt_hz * per_sample
    acc = acc + rng.standard_normal((n, 3)) * m.acc_noise_mps2_per_sqrt_hz * per_sample
    return ImuLog(t=t, gyro=gyro, acc=acc, quat=q, up=up, bias=bias, lin_acc=lin)
