"""A MEMS 6-axis IMU on the simulated robot: what its gyro and accelerometer really read.

The IMU board sits ``height_m`` = h above the axle along the body's axis and
``offset_m`` = d ahead of it (along the body's forward axis). Its axes are the body's:
x forward, y to the left (the wheel axis), z along the body, up when upright; pitch
theta is a rotation about +y (top ahead of the axle), so ``gy`` = theta' and the
accelerometer's tilt is ``atan2(-ax, az)`` (:func:`tiltfusion.io.imu_logs.accel_tilt_deg`).

The accelerometer reads the specific force f = a - g_vec of the point where it sits. In
the heading frame (forward, left, up: it turns with psi), the point is rho = h sin theta
+ d cos theta ahead of the axle and z = h cos theta - d sin theta above it; the axle
moves forward at v = r phi' (no slip, no side slip), so

    a_fwd  = v' + rho'' - rho psi'^2                  (the turn's centripetal part on the offset)
    a_left = v psi' + 2 rho' psi' + rho psi''         (the turn's centripetal and Coriolis parts)
    a_up   = z''

and in body axes, with gravity g up,

    fx = cos(theta) a_fwd - sin(theta) (a_up + g)  = a cos(theta) + h theta'' - d theta'^2 - g sin(theta) + turn terms
    fy = a_left
    fz = sin(theta) a_fwd + cos(theta) (a_up + g)  = a sin(theta) - h theta'^2 - d theta'' + g cos(theta) + turn terms

The body's angular velocity in body axes is (-psi' sin theta, theta', psi' cos theta).
:func:`specific_force` computes both; ``tests/test_robot_imu.py`` checks them against a
sympy differentiation of the point's position.

Errors (:class:`MemsImuParams`, preset ``mpu6050``): white noise from the datasheet's
noise density over the digital low-pass filter's bandwidth (half the output rate), a
fixed zero-rate offset per axis (what is left after a power-up calibration), a random
walk of the gyro bias (bias instability), a gyro sensitivity error (``gyro_scale_error``,
default 0), 16-bit resolution and the full-scale range.
Each sample draws nine normals (six without a bias random walk), whatever the robot does.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tiltfusion.errors import ParameterError
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.sensors.presets import DATASHEETS

__all__ = ["MemsImuParams", "IMU_PRESETS", "get_imu", "is_imu_name", "specific_force", "body_rates",
           "ImuSample", "ImuStepper"]

_G0 = GRAVITY_MPS2
_R2D = 180.0 / math.pi
_MPU6050 = DATASHEETS["mpu6050"]  # the datasheet figures live in one place: sensors/presets.py


@dataclass(frozen=True)
class MemsImuParams:
    """A 6-axis MEMS IMU and where it is mounted; units are in the names.

    The defaults are the InvenSense MPU-6050's datasheet figures (``sensors.presets.DATASHEETS``:
    gyro noise 0.005 deg/s/sqrt(Hz), accelerometer 400 ug/sqrt(Hz), 200 Hz) at FS_SEL = 0
    (+-250 deg/s, 131 LSB/(deg/s)) and AFS_SEL = 0 (+-2 g, 16384 LSB/g). The offsets are what
    calibration leaves (the datasheet's +-20 deg/s and +-50 mg are before it): the gyro's
    zero rate is learnt by every filter here; the accelerometer's zero-g offset after a
    level calibration drifts with temperature by +-0.35 mg/degC, 1.7 mg (0.017 m/s^2,
    0.1 deg of tilt, which no accelerometer-based filter can see) over 5 degC.
    """

    name: str = "mpu6050"
    rate_hz: float = _MPU6050.rate_hz               # output data rate = the control rate
    gyro_noise_dps_per_sqrt_hz: float = _MPU6050.gyro_noise_dps_rthz
    gyro_bias_dps: tuple[float, float, float] = (0.4, -0.8, 0.3)
    gyro_bias_rw_dps_per_sqrt_s: float = 0.002      # bias instability as a random walk
    gyro_range_dps: float = 250.0
    gyro_lsb_dps: float = 1.0 / 131.0
    # sensitivity error as a fraction (0.005: reads 0.5 % high); the datasheet's +-3 %
    # tolerance is before calibration, ~0.2-0.5 % after; 0 keeps the seeded logs as they were
    gyro_scale_error: float = 0.0
    acc_noise_mps2_per_sqrt_hz: float = _MPU6050.acc_noise_ug_rthz / 1e6 * _G0
    acc_bias_mps2: tuple[float, float, float] = (0.017, -0.017, 0.03)
    acc_range_mps2: float = 2.0 * _G0
    acc_lsb_mps2: float = _G0 / 16384.0
    height_m: float = 0.12                          # above the axle, along the body
    offset_m: float = 0.0                           # ahead of the body's axis

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise ParameterError(f"imu.name must be a string, got {self.name!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "name":
                continue
            vals = v if isinstance(v, tuple) else (v,)
            if f.name.endswith("bias_dps") or f.name.endswith("bias_mps2"):
                if not (isinstance(v, tuple) and len(v) == 3):
                    raise ParameterError(f"imu.{f.name} must be three numbers (x, y, z), got {v!r}")
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise ParameterError(f"imu.{f.name} must be finite numbers, got {v!r}")
        if not 1.0 <= self.rate_hz <= 8000.0:
            raise ParameterError(f"imu.rate_hz must be in [1, 8000] Hz, got {self.rate_hz!r}")
        for n in ("gyro_range_dps", "acc_range_mps2"):
            if not getattr(self, n) > 0:
                raise ParameterError(f"imu.{n} must be > 0, got {getattr(self, n)!r}")
        for n in ("gyro_noise_dps_per_sqrt_hz", "gyro_bias_rw_dps_per_sqrt_s", "gyro_lsb_dps",
                  "acc_noise_mps2_per_sqrt_hz", "acc_lsb_mps2"):
            if getattr(self, n) < 0:
                raise ParameterError(f"imu.{n} must be >= 0, got {getattr(self, n)!r}")
        if not abs(self.gyro_scale_error) < 0.5:
            raise ParameterError(f"imu.gyro_scale_error must be a fraction within 0.5, got {self.gyro_scale_error!r}")
        if not 0.0 <= self.height_m <= 2.0:
            raise ParameterError(f"imu.height_m must be in [0, 2] m above the axle, got {self.height_m!r}")
        if abs(self.offset_m) > 1.0:
            raise ParameterError(f"imu.offset_m must be within 1 m of the body's axis, got {self.offset_m!r}")

    @property
    def ts_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def gyro_noise_dps(self) -> float:
        """White-noise std of one gyro sample: the density over the low-pass at half the rate."""
        return self.gyro_noise_dps_per_sqrt_hz * math.sqrt(0.5 * self.rate_hz)

    @property
    def acc_noise_mps2(self) -> float:
        return self.acc_noise_mps2_per_sqrt_hz * math.sqrt(0.5 * self.rate_hz)

    def replace(self, **changes) -> "MemsImuParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


IMU_PRESETS: dict[str, MemsImuParams] = {"mpu6050": MemsImuParams()}


def is_imu_name(name) -> bool:
    return isinstance(name, MemsImuParams) or (isinstance(name, str) and name in IMU_PRESETS)


def get_imu(name: str | MemsImuParams, **changes) -> MemsImuParams:
    """An IMU preset by name (or the object itself), with fields replaced."""
    if isinstance(name, MemsImuParams):
        imu = name
    else:
        try:
            imu = IMU_PRESETS[name]
        except KeyError:
            raise ParameterError(f"unknown IMU preset '{name}' (presets: {', '.join(IMU_PRESETS)})") from None
    changes = {k: v for k, v in changes.items() if v is not None}
    return imu.replace(**changes) if changes else imu


def specific_force(theta: float, dtheta: float, ddtheta: float, v: float, dv: float, dpsi: float, ddpsi: float,
                   height_m: float, offset_m: float = 0.0, gravity_mps2: float = GRAVITY_MPS2,
                   slope_rad: float = 0.0) -> tuple[float, float, float]:
    """What an accelerometer at (height_m, offset_m) on the body reads [m/s^2], body axes
    (module doc). theta [rad] and its derivatives; v, dv the axle's speed [m/s] and
    acceleration [m/s^2] along the floor, which rises by slope_rad ahead; dpsi, ddpsi the
    turn rate [rad/s] and its derivative (turns on a flat floor)."""
    s, c = math.sin(theta), math.cos(theta)
    h, d = height_m, offset_m
    rho = h * s + d * c
    zz = h * c - d * s                       # d rho / d theta
    drho = zz * dtheta
    ddrho = zz * ddtheta - rho * dtheta * dtheta
    ddz = -rho * ddtheta - zz * dtheta * dtheta
    if slope_rad:
        a_fwd = dv * math.cos(slope_rad) + ddrho - rho * dpsi * dpsi
        a_up = dv * math.sin(slope_rad) + ddz + gravity_mps2
    else:
        a_fwd = dv + ddrho - rho * dpsi * dpsi
        a_up = ddz + gravity_mps2
    a_left = v * dpsi + 2.0 * drho * dpsi + rho * ddpsi
    return c * a_fwd - s * a_up, a_left, s * a_fwd + c * a_up


def body_rates(theta: float, dtheta: float, dpsi: float) -> tuple[float, float, float]:
    """The body's angular velocity in body axes [rad/s] (module doc)."""
    return -dpsi * math.sin(theta), dtheta, dpsi * math.cos(theta)


class ImuSample(NamedTuple):
    """One IMU sample as firmware sees it: gyro [deg/s], accelerometer [m/s^2] (nan when
    it gives no reading), the mean encoder angle of the wheels against the body [rad]."""

    gx: float
    gy: float
    gz: float
    ax: float
    ay: float
    az: float
    wheel_rad: float


class ImuStepper:
    """Samples a :class:`MemsImuParams` on the simulated robot, one sample per call.

    rng: noise source; each :meth:`sample` draws six normals (gyro x, y, z, accelerometer
    x, y, z), nine when the gyro bias walks; whatever the robot does.
    """

    def __init__(self, imu: MemsImuParams, rng: np.random.Generator, gravity_mps2: float = GRAVITY_MPS2,
                 slope_rad: float = 0.0):
        self.imu = imu
        self._slope = slope_rad
        self.rng = rng
        self._g = gravity_mps2
        self._gn = imu.gyro_noise_dps
        self._an = imu.acc_noise_mps2
        self._rw = imu.gyro_bias_rw_dps_per_sqrt_s * math.sqrt(imu.ts_s)
        self._bias = list(imu.gyro_bias_dps)
        self._ab = imu.acc_bias_mps2
        self._lsb = (imu.gyro_lsb_dps, imu.acc_lsb_mps2)
        self._range = (imu.gyro_range_dps, imu.acc_range_mps2)
        self._normals = rng.standard_normal

    def sample(self, theta: float, dtheta: float, ddtheta: float, v: float, dv: float, dpsi: float, ddpsi: float,
               wheel_rad: float, acc_available: bool = True) -> ImuSample:
        """The IMU's reading of the true motion now (:func:`specific_force`, :func:`body_rates`)."""
        imu = self.imu
        n = self._normals(9 if self._rw > 0 else 6).tolist()
        b = self._bias
        if self._rw > 0:
            b[0] += self._rw * n[6]
            b[1] += self._rw * n[7]
            b[2] += self._rw * n[8]
        fx, fy, fz = specific_force(theta, dtheta, ddtheta, v, dv, dpsi, ddpsi, imu.height_m, imu.offset_m, self._g,
                                    self._slope)
        wx, wy, wz = body_rates(theta, dtheta, dpsi)
        gn, an, ab = self._gn, self._an, self._ab
        gq, aq = self._lsb
        gr, ar = self._range
        # noise, then the converter's resolution and its full-scale clip
        k = _R2D * (1.0 + imu.gyro_scale_error)
        g = [wx * k + b[0] + gn * n[0], wy * k + b[1] + gn * n[1], wz * k + b[2] + gn * n[2]]
        if gq > 0:
            g = [round(x / gq) * gq for x in g]
        g = [gr if x > gr else (-gr if x < -gr else x) for x in g]
        if not acc_available:
            return ImuSample(g[0], g[1], g[2], math.nan, math.nan, math.nan, wheel_rad)
        a = [fx + ab[0] + an * n[3], fy + ab[1] + an * n[4], fz + ab[2] + an * n[5]]
        if aq > 0:
            a = [round(x / aq) * aq for x in a]
        a = [ar if x > ar else (-ar if x < -ar else x) for x in a]
        return ImuSample(g[0], g[1], g[2], a[0], a[1], a[2], wheel_rad)
