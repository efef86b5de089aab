"""Seeded synthetic 6-axis IMU logs with exact truth, for tests, tuning and examples.

The body turns with a smooth random angular velocity (a sum of sinusoids per axis, as
fast and as far as asked: full turns, upside down), held constant over each sample
interval, so the true attitude is its exact integral (q_k = q_{k-1} (x) exp(w_k dt_k / 2)).
The gyro reads w_k plus a bias (constant plus random walk) and white noise; the
accelerometer reads the specific force R_k' (g e_z + a_k) plus white noise, where a_k is
the body's own acceleration: the derivative of a bounded horizontal sway, plus "bumps"
(velocity pulses that come and go, as when a robot hits something), plus a vibration
(motors: a sinusoid on the sensor's axes). Rest phases hold the body still (no turn,
sway, bump or vibration; smooth ramps in and out, so velocity stays the integral of
the acceleration). Time stamps may be irregular. Units: deg/s, m/s^2, s.

A real part's errors come from an :class:`ImuSensor` preset (``IMU_PRESETS``, the
MPU-6050 by default; add a part there): white noise per axis at its datasheet densities,
a turn-on bias per axis drawn from its spread, bias instability (a first-order
Gauss-Markov process, the flat part of the Allan curve), a bias random walk, the
accelerometer's zero-g offset, saturation at the selected full-scale range and the
16-bit ADC's quantisation. ``ImuMotion.sensor = None`` keeps an ideal sensor (only the
explicit noise fields of ``ImuMotion``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltfusion.errors import ParameterError
from tiltfusion.sensors.presets import DATASHEETS
from tiltfusion.geometry import GRAVITY_MPS2, quat_exp, quat_matrix, quat_mul, quat_up, tilt_error_deg  # noqa: F401  (re-exported)

__all__ = ["ImuSensor", "IMU_PRESETS", "get_imu_sensor", "ImuMotion", "ImuLog", "simulate_imu", "cli_motion", "quat_mul", "quat_exp", "quat_up", "tilt_error_deg"]


@dataclass(frozen=True)
class ImuSensor:
    """A 6-axis part's errors (per axis, the same on x, y, z); units in the names.

    gyro_noise_dps_per_sqrt_hz:  rate noise spectral density (angle random walk)
    gyro_bias_std_dps:           spread of the turn-on bias (drawn per axis and per seed)
    gyro_bias_instability_dps:   std of the bias' slow wander (Gauss-Markov, time
                                 constant bias_instability_tau_s): the Allan floor
    gyro_bias_rw_dps_per_sqrt_s: rate random walk
    acc_noise_ug_per_sqrt_hz:    accelerometer noise spectral density [micro-g/sqrt(Hz)]
    acc_bias_std_mg:             spread of the zero-g offset per axis [milli-g]
    gyro_range_dps, acc_range_g: the selected full-scale ranges (readings saturate there)
    gyro_ranges_dps, acc_ranges_g: the ranges the part offers
    adc_bits:                    the ADC's resolution over each full scale
    """

    name: str
    gyro_noise_dps_per_sqrt_hz: float
    gyro_bias_std_dps: float
    gyro_bias_instability_dps: float
    bias_instability_tau_s: float
    gyro_bias_rw_dps_per_sqrt_s: float
    acc_noise_ug_per_sqrt_hz: float
    acc_bias_std_mg: float
    gyro_range_dps: float
    acc_range_g: float
    gyro_ranges_dps: tuple[float, ...]
    acc_ranges_g: tuple[float, ...]
    adc_bits: int = 16

    def __post_init__(self):
        if self.gyro_range_dps not in self.gyro_ranges_dps or self.acc_range_g not in self.acc_ranges_g:
            raise ParameterError(f"{self.name}: the gyro range must be one of {list(self.gyro_ranges_dps)} deg/s "
                                 f"and the accelerometer's one of {list(self.acc_ranges_g)} g, got "
                                 f"{self.gyro_range_dps!r} deg/s, {self.acc_range_g!r} g")
        for f in ("gyro_noise_dps_per_sqrt_hz", "gyro_bias_std_dps", "gyro_bias_instability_dps",
                  "gyro_bias_rw_dps_per_sqrt_s", "acc_noise_ug_per_sqrt_hz", "acc_bias_std_mg"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{self.name}: {f} must be a finite number >= 0, got {v!r}")
        if not self.bias_instability_tau_s > 0 or not 2 <= self.adc_bits <= 32:
            raise ParameterError(f"{self.name}: bias_instability_tau_s must be > 0 and adc_bits 2..32")

    @property
    def acc_noise_mps2_per_sqrt_hz(self) -> float:
        return self.acc_noise_ug_per_sqrt_hz * 1e-6 * STANDARD_GRAVITY

    @property
    def gyro_lsb_dps(self) -> float:
        return 2 * self.gyro_range_dps / 2 ** self.adc_bits

    @property
    def acc_lsb_mps2(self) -> float:
        return 2 * self.acc_range_g * STANDARD_GRAVITY / 2 ** self.adc_bits


STANDARD_GRAVITY = GRAVITY_MPS2

#: 6-axis parts by name. Noise densities are the datasheets' (sensors/presets.py, one place); the turn-on
#: spreads are typical units (datasheets bound them far wider: MPU-6050 ZRO +-20 deg/s,
#: zero-g +-50 mg x/y, +-80 mg z); instability and random walk are typical Allan figures.
IMU_PRESETS: dict[str, ImuSensor] = {
    "mpu6050": ImuSensor("mpu6050", gyro_noise_dps_per_sqrt_hz=DATASHEETS["mpu6050"].gyro_noise_dps_rthz,
                         gyro_bias_std_dps=2.0,
                         gyro_bias_instability_dps=0.01, bias_instability_tau_s=100.0,
                         gyro_bias_rw_dps_per_sqrt_s=3e-4,
                         acc_noise_ug_per_sqrt_hz=DATASHEETS["mpu6050"].acc_noise_ug_rthz, acc_bias_std_mg=30.0,
                         gyro_range_dps=500.0, acc_range_g=4.0, gyro_ranges_dps=(250.0, 500.0, 1000.0, 2000.0),
                         acc_ranges_g=(2.0, 4.0, 8.0, 16.0)),
    # Bosch BMI160, for logs from another part
    "bmi160": ImuSensor("bmi160", gyro_noise_dps_per_sqrt_hz=DATASHEETS["bmi160"].gyro_noise_dps_rthz,
                        gyro_bias_std_dps=1.0,
                        gyro_bias_instability_dps=0.005, bias_instability_tau_s=100.0,
                        gyro_bias_rw_dps_per_sqrt_s=2e-4,
                        acc_noise_ug_per_sqrt_hz=DATASHEETS["bmi160"].acc_noise_ug_rthz, acc_bias_std_mg=20.0,
                        gyro_range_dps=500.0, acc_range_g=4.0,
                        gyro_ranges_dps=(125.0, 250.0, 500.0, 1000.0, 2000.0), acc_ranges_g=(2.0, 4.0, 8.0, 16.0)),
}


def get_imu_sensor(name: str, gyro_range_dps: float | None = None, acc_range_g: float | None = None) -> ImuSensor:
    """A preset of :data:`IMU_PRESETS` by name, with other full-scale ranges if given."""
    import dataclasses

    key = name.lower().replace("-", "").replace("_", "")
    if key not in IMU_PRESETS:
        raise ParameterError(f"unknown IMU preset {name!r} (known: {', '.join(IMU_PRESETS)})")
    p = IMU_PRESETS[key]
    return dataclasses.replace(p, gyro_range_dps=p.gyro_range_dps if gyro_range_dps is None else float(gyro_range_dps),
                               acc_range_g=p.acc_range_g if acc_range_g is None else float(acc_range_g))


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
    turn_axes:           the sensor axes the body turns about ("y": a balancing robot's pitch only)
    vibration_mps2, vibration_hz: a motor's vibration on the sensor's axes (amplitude per axis)
    rest_s:              (start, end) intervals [s] in which the body is still
    gyro_scale:          the gyro's scale-factor error per axis (a fraction: reads (1 + s) times the rate)
    latency_s:           the readings lag the motion by this [s] (a low-pass filter's group delay, a
                         clock offset): row k reads the motion of t_k - latency_s (linear interpolation)
    sensor:              a real part's errors (ImuSensor), on top of the fields above; None: ideal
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
    gravity_mps2: float = GRAVITY_MPS2
    turn_axes: str = "xyz"
    vibration_mps2: float = 0.0
    vibration_hz: float = 23.0
    rest_s: tuple[tuple[float, float], ...] = ()
    gyro_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    latency_s: float = 0.0
    sensor: ImuSensor | None = None

    def __post_init__(self):
        if not (len(self.gyro_scale) == 3 and all(math.isfinite(v) and abs(v) < 0.5 for v in self.gyro_scale)):
            raise ParameterError(f"gyro_scale must be 3 fractions within +-0.5, got {self.gyro_scale!r}")
        if not (math.isfinite(self.latency_s) and 0.0 <= self.latency_s <= 1.0):
            raise ParameterError(f"latency_s must be in [0, 1] s, got {self.latency_s!r}")
        if not 0 <= self.jitter < 1:
            raise ParameterError(f"jitter must be in [0, 1), got {self.jitter!r}")
        if not self.turn_axes or any(a not in "xyz" for a in self.turn_axes):
            raise ParameterError(f"turn_axes must be letters of 'xyz', got {self.turn_axes!r}")
        if any(not (len(r) == 2 and r[0] < r[1]) for r in self.rest_s):
            raise ParameterError(f"rest_s must be (start, end) pairs with start < end, got {self.rest_s!r}")


@dataclass
class ImuLog:
    """A simulated log with its truth: t [s], gyro [deg/s] (n, 3), acc [m/s^2] (n, 3),
    quat (n, 4) true attitude, up (n, 3) true up in the sensor frame, bias (n, 3) the gyro
    bias [deg/s], lin_acc (n, 3) the body's own acceleration (earth frame) [m/s^2], acc_bias
    (3,) the accelerometer's offset [m/s^2]."""

    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    quat: np.ndarray
    up: np.ndarray
    bias: np.ndarray
    lin_acc: np.ndarray
    acc_bias: np.ndarray | None = None  # (3,) the accelerometer's zero-g offset [m/s^2]

    def __len__(self) -> int:
        return len(self.t)

    def as_columns(self) -> dict[str, np.ndarray]:
        """The log in the 6-axis input format, with the truth in extra columns: true_pitch,
        true_roll [deg] (the same Euler convention as Tilt3D), true_up_x/y/z, true_bias_x/y/z
        [deg/s], true_acc_bias_x/y/z [m/s^2]."""
        from tiltfusion.estimators.tilt3d import pitch_roll_deg

        pr = pitch_roll_deg(self.up)
        cols = {"t": self.t}
        cols.update({f"g{a}": self.gyro[:, k] for k, a in enumerate("xyz")})
        cols.update({f"a{a}": self.acc[:, k] for k, a in enumerate("xyz")})
        cols.update(true_pitch=pr[:, 0], true_roll=pr[:, 1])
        cols.update({f"true_up_{a}": self.up[:, k] for k, a in enumerate("xyz")})
        cols.update({f"true_bias_{a}": self.bias[:, k] for k, a in enumerate("xyz")})
        ab = np.zeros(3) if self.acc_bias is None else self.acc_bias
        cols.update({f"true_acc_bias_{a}": np.full(len(self.t), ab[k]) for k, a in enumerate("xyz")})
        return cols


def _sines(rng, t, n_axes, amp, f_lo, f_hi, k=3):
    """Sum of k sinusoids per axis with random frequencies and phases; returns value, derivative."""
    f = rng.uniform(f_lo, f_hi, (k, n_axes))
    ph = rng.uniform(0, 2 * np.pi, (k, n_axes))
    w = 2 * np.pi * f
    arg = t[:, None, None] * w + ph
    return amp / k * np.sin(arg).sum(1), amp / k * (w * np.cos(arg)).sum(1)


def _moving(t: np.ndarray, rest_s, ramp_s: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """1 while moving, 0 at rest, with raised-cosine ramps of ``ramp_s`` into and out of
    each rest phase; and its time derivative [1/s]."""
    w, dw = np.ones_like(t), np.zeros_like(t)
    for a, b in rest_s:
        x = np.where(t < a, np.clip((a - t) / ramp_s, 0, 1), np.clip((t - b) / ramp_s, 0, 1))
        x = np.where((t >= a) & (t <= b), 0.0, x)
        r = 0.5 - 0.5 * np.cos(np.pi * x)
        ramping = (x > 0) & (x < 1)
        dr = np.where(ramping, 0.5 * np.pi * np.sin(np.pi * x) / ramp_s * np.where(t < a, -1.0, 1.0), 0.0)
        dw, w = dw * r + w * dr, w * r
    return w, dw


def _sensor_errors(s: ImuSensor, rng, t, dt, rate_hz):
    """Gyro bias (n, 3) [deg/s] of a real part: turn-on bias, instability, random walk;
    and the accelerometer's zero-g offset (3,) [m/s^2]."""
    n = len(t)
    # the part's constants first: a seed is one part, whatever the log's length
    bias = np.tile(rng.standard_normal(3) * s.gyro_bias_std_dps, (n, 1))
    acc_bias = rng.standard_normal(3) * s.acc_bias_std_mg * 1e-3 * STANDARD_GRAVITY
    if s.gyro_bias_instability_dps > 0:  # Gauss-Markov: exact over each (irregular) step
        a = np.exp(-dt / s.bias_instability_tau_s)
        e = rng.standard_normal((n, 3)) * s.gyro_bias_instability_dps * np.sqrt(1 - a * a)[:, None]
        e[0] = rng.standard_normal(3) * s.gyro_bias_instability_dps
        # x_k = a_k x_{k-1} + e_k as cumulative products (a_k > 0): x_k = P_k sum_j<=k e_j / P_j,
        # in blocks so that P never underflows
        gm = np.empty_like(e)
        prev = np.zeros(3)
        block = max(1, int(20 * s.bias_instability_tau_s * rate_hz))
        for i in range(0, n, block):
            P = np.cumprod(a[i:i + block])
            gm[i:i + block] = P[:, None] * (prev + np.cumsum(e[i:i + block] / P[:, None], axis=0))
            prev = gm[min(i + block, n) - 1]
        bias += gm
    if s.gyro_bias_rw_dps_per_sqrt_s > 0:
        bias += np.cumsum(rng.standard_normal((n, 3)) * s.gyro_bias_rw_dps_per_sqrt_s * np.sqrt(dt)[:, None], axis=0)
    return bias, acc_bias


def _adc(x: np.ndarray, full_scale: float, lsb: float) -> np.ndarray:
    """What a two's-complement ADC over +-full_scale reads: rounded to its step, saturated."""
    return np.clip(np.round(x / lsb), -full_scale / lsb, full_scale / lsb - 1) * lsb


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
    if m.turn_axes != "xyz":
        omega_dps[:, [k for k, a in enumerate("xyz") if a not in m.turn_axes]] = 0.0
    moving, dmoving = _moving(t, m.rest_s) if m.rest_s else (None, None)
    if moving is not None:
        omega_dps *= _moving(t - 0.5 * dt, m.rest_s)[0][:, None]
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
        v, a = _sines(rng, t, 2, 1.0, 0.2, 2.0)
        scale = m.sway_mps2 / np.max(np.abs(a))
        if moving is not None:  # d/dt (moving * v): the velocity fades out and back in
            a = a * moving[:, None] + v * dmoving[:, None]
        lin[:, :2] = a * scale
    if m.bumps_per_s > 0:
        times = np.cumsum(rng.exponential(1 / m.bumps_per_s, int(3 * duration_s * m.bumps_per_s) + 3))
        for t0 in times[times < duration_s]:
            d = rng.standard_normal(3)
            d /= np.linalg.norm(d)
            if any(a - 6 * m.bump_width_s - 0.25 < t0 < b + 6 * m.bump_width_s + 0.25 for a, b in m.rest_s):
                continue  # no bump at rest (its direction is still drawn: the others stay put)
            x = (t - t0) / m.bump_width_s
            near = np.abs(x) < 6
            lin[near] += (m.bump_mps * -2 * x[near] / m.bump_width_s * np.exp(-x[near] ** 2))[:, None] * d
    up = quat_up(q)
    # specific force in the sensor frame: R' (g e_z + a)
    f_earth = lin + np.array([0.0, 0.0, m.gravity_mps2])
    acc = np.einsum("nji,nj->ni", quat_matrix(q), f_earth)
    rate = omega_dps * (1.0 + np.asarray(m.gyro_scale, dtype=float))
    if m.latency_s > 0:  # what the sensor reads at t_k is the motion of t_k - latency
        rate, acc = (np.stack([np.interp(t - m.latency_s, t, x[:, k]) for k in range(3)], -1) for x in (rate, acc))
    bias = np.tile(np.asarray(m.gyro_bias_dps, dtype=float), (n, 1))
    if m.gyro_bias_rw_dps_per_sqrt_s > 0:
        walk = rng.standard_normal((n, 3)) * m.gyro_bias_rw_dps_per_sqrt_s * np.sqrt(dt)[:, None]
        bias += np.cumsum(walk, axis=0)
    per_sample = 1.0 / np.sqrt(np.where(dt > 0, dt, 1 / rate_hz))[:, None]
    gyro = rate + bias + rng.standard_normal((n, 3)) * m.gyro_noise_dps_per_sqrt_hz * per_sample
    acc = acc + rng.standard_normal((n, 3)) * m.acc_noise_mps2_per_sqrt_hz * per_sample
    # what is new draws from its own streams, so the logs above stay those of earlier versions
    if m.vibration_mps2 > 0:
        vr = np.random.default_rng([seed, 2])
        ph = vr.uniform(0, 2 * np.pi, 3)
        f = m.vibration_hz * vr.uniform(0.9, 1.1, 3)
        vib = m.vibration_mps2 * np.sin(2 * np.pi * f * t[:, None] + ph)
        acc = acc + (vib if moving is None else vib * moving[:, None])  # motors off at rest
    acc_bias = np.zeros(3)
    s = m.sensor
    if s is not None:
        sr = np.random.default_rng([seed, 1])
        sbias, acc_bias = _sensor_errors(s, sr, t, dt, rate_hz)
        bias = bias + sbias
        gyro = gyro + sbias + sr.standard_normal((n, 3)) * s.gyro_noise_dps_per_sqrt_hz * per_sample
        acc = acc + acc_bias + sr.standard_normal((n, 3)) * s.acc_noise_mps2_per_sqrt_hz * per_sample
        gyro = _adc(gyro, s.gyro_range_dps, s.gyro_lsb_dps)
        acc = _adc(acc, s.acc_range_g * STANDARD_GRAVITY, s.acc_lsb_mps2)
    return ImuLog(t=t, gyro=gyro, acc=acc, quat=q, up=up, bias=bias, lin_acc=lin, acc_bias=acc_bias)


def cli_motion(kind: str, duration_s: float, sensor: str = "mpu6050", gyro_range_dps: float | None = None,
               acc_range_g: float | None = None, rest: bool = True) -> ImuMotion:
    """The motions of ``tiltfusion simulate imu``: ``free`` (3-D turns, sway, bumps, motor
    vibration), ``axis`` (turns about y only, z up at zero tilt: a balancing robot) or
    ``still``; rest phases in the first 3 s and 3 s in the middle (``rest``); ``sensor`` a
    name of :data:`IMU_PRESETS`."""
    part = get_imu_sensor(sensor, gyro_range_dps, acc_range_g)
    if kind == "still":
        return ImuMotion(rate_dps=0.0, q0=(1.0, 0.0, 0.0, 0.0), sensor=part)
    phases = ((0.0, min(3.0, duration_s / 4)),) if rest else ()
    if rest and duration_s >= 12:
        phases += ((duration_s / 2, duration_s / 2 + 3.0),)
    if kind == "axis":
        return ImuMotion(rate_dps=40.0, turn_axes="y", q0=(1.0, 0.0, 0.0, 0.0), sway_mps2=0.5, bumps_per_s=0.2,
                         vibration_mps2=0.3, rest_s=phases, sensor=part)
    if kind == "free":
        return ImuMotion(rate_dps=60.0, sway_mps2=0.5, bumps_per_s=0.2, vibration_mps2=0.3, rest_s=phases,
                         sensor=part)
    raise ParameterError(f"unknown motion {kind!r} (known: free, axis, still)")
