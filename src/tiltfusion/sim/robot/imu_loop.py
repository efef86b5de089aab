"""The closed loop with a MEMS IMU on the robot instead of the paper's gyro + inclinometer.

Every control period (the IMU's output period, 5 ms at 200 Hz) the IMU is sampled
(:class:`~.imu.ImuStepper`: the specific force and body rates of the true motion at that
instant, with the accelerations the voltages and push held over the last period gave),
the encoders count, the estimator turns the sample into tilt and tilt rate, and the
controller acts. The robot is integrated with RK4 steps of at most
``SimConfig.max_substep_s``.

Estimators on the IMU (:data:`IMU_ESTIMATORS`), each given the same samples:

* ``kalman``, ``complementary``, ``inclinometer``, ``gyro``: the paper's comparison, with
  the accelerometer's tilt ``atan2(-ax, az)`` as the inclinometer and gy as the gyro;
* ``adaptive``: :class:`~tiltfusion.estimators.AdaptiveTiltKalman` with the extra
  variance of |f| - g and its chi-square gate;
* ``tilt3d``: :class:`~tiltfusion.estimators.Tilt3D` on all six axes;
* ``model-aided``: :class:`~tiltfusion.estimators.model_aided.ModelAidedTilt` with the
  encoders and the mounting height;
* ``perfect``: the true tilt and rate (what estimation costs is measured against it).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from tiltfusion.errors import ParameterError
from tiltfusion.registry import Registry
from tiltfusion.estimators import AdaptiveTiltKalman, Complementary, KalmanParams, Tilt3D, Tilt3DParams, TiltKalman, make_estimator
from tiltfusion.estimators.model_aided import ModelAidedParams, ModelAidedTilt
from tiltfusion.io.imu_logs import disturbance_var_deg2
from .imu import ImuSample, ImuStepper, MemsImuParams
from .loop_parts import COLUMNS, Encoders, command

__all__ = ["IMU_ESTIMATORS", "imu_estimator", "mems_kalman", "model_aided_for", "simulate_imu_loop"]

_R2D = 180.0 / math.pi


def mems_kalman(imu: MemsImuParams, r: float = 0.5) -> KalmanParams:
    """The [angle, drift] filter for a MEMS gyro: a random-walk drift started at 0 (its
    zero-rate offset is learnt), q_angle from the gyro's noise density, r [deg^2] for the
    accelerometer's tilt with the body's accelerations in it."""
    return KalmanParams(q_angle=max(1e-4, 10 * imu.gyro_noise_dps_per_sqrt_hz ** 2), q_drift=1e-4, r=r,
                        p0_angle=100.0, p0_drift=4.0)


def robot_dynamics(robot) -> tuple[float, float]:
    """(dyn_gain [m/s^2], dyn_k [m]) of :class:`ModelAidedParams` for a robot: the sum of
    its two equations of motion about upright, (M11 + M12) phi'' + (M12 + M22) theta'' =
    m g l sin(theta) + push terms, in which the motor torque cancels, as a = r phi''."""
    from .model import RobotModel

    m = RobotModel(robot)
    m12 = m.mlr - m.two_nJ
    den = m.m11 + m12
    return m.r * m.mgl / den, m.r * (m12 + m.m22) / den


def model_aided_for(imu: MemsImuParams, robot, height_m: float | None = None, dynamics: bool = True,
                    **changes) -> ModelAidedParams:
    """The model-aided filter for this IMU on this robot: its mounting (``height_m``
    overrides the IMU's: a wrong or identified height), the robot's wheel radius, encoder
    resolution and (``dynamics``) its equations of motion, the IMU's noise."""
    gain, k = robot_dynamics(robot) if dynamics else (0.0, 0.0)
    q = 2 * math.pi / robot.encoder_counts_per_rev * robot.wheel_radius_m
    acc_var_deg2 = (imu.acc_noise_mps2 / robot.gravity_mps2 * _R2D) ** 2
    p = ModelAidedParams(height_m=imu.height_m if height_m is None else height_m, offset_m=imu.offset_m,
                         wheel_radius_m=robot.wheel_radius_m, encoder_noise_m=q / math.sqrt(12.0),
                         gyro_noise_dps=max(imu.gyro_noise_dps, imu.gyro_lsb_dps / math.sqrt(12.0)),
                         kalman=mems_kalman(imu, r=acc_var_deg2 + 0.01), gravity_mps2=robot.gravity_mps2,
                         dyn_gain_mps2=gain, dyn_k_m=k)
    return p.replace(**changes) if changes else p


class _OnImu:
    """An estimator fed from IMU samples: ``step(sample, dt, truth) -> (angle, rate)``."""

    name = "estimator"

    def reset(self) -> None:  # pragma: no cover - each subclass has its own
        raise NotImplementedError


class _SingleAxis(_OnImu):
    def __init__(self, name: str, make: Callable, extra: bool = False):
        self.name, self._make, self._extra = name, make, extra
        self.reset()

    def reset(self) -> None:
        self.est = self._make()
        self.update = self.est.update

    def step(self, s: ImuSample, dt: float, truth) -> tuple[float, float]:
        ax, az = s.ax, s.az
        incl = math.atan2(-ax, az) * _R2D if ax == ax else None
        if self._extra and incl is not None:
            e = self.update(s.gy, incl, dt, float(disturbance_var_deg2(np.array([ax, s.ay, az]))))
        else:
            e = self.update(s.gy, incl, dt)
        return e[0], e[1]


class _Tilt3D(_OnImu):
    name = "tilt3d"

    def __init__(self, params: Tilt3DParams):
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.est = Tilt3D(self.params)
        self.update = self.est.update

    def step(self, s: ImuSample, dt: float, truth) -> tuple[float, float]:
        e = self.update(s.gx, s.gy, s.gz, s.ax, s.ay, s.az, dt)
        return e.pitch, s.gy - e.bias_y


class _ModelAided(_OnImu):
    name = "model-aided"

    def __init__(self, params: ModelAidedParams):
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.est = ModelAidedTilt(self.params)
        self.update = self.est.update

    def step(self, s: ImuSample, dt: float, truth) -> tuple[float, float]:
        e = self.update(s.gy, s.ax, s.az, s.wheel_rad, dt)
        return e[0], e[1]


class _Perfect(_OnImu):
    name = "perfect"

    def reset(self) -> None:
        pass

    def step(self, s: ImuSample, dt: float, truth) -> tuple[float, float]:
        return truth


#: estimator names on the IMU, and how each is built for (imu, robot)
IMU_ESTIMATORS: Registry = Registry("estimator", where=" on the IMU", items={
    "kalman": lambda imu, rp: _SingleAxis("kalman", lambda: TiltKalman(mems_kalman(imu))),
    "complementary": lambda imu, rp: _SingleAxis("complementary", lambda: Complementary(tau_s=0.5)),
    "inclinometer": lambda imu, rp: _SingleAxis("inclinometer", lambda: make_estimator("inclinometer")),
    "gyro": lambda imu, rp: _SingleAxis("gyro", lambda: make_estimator("gyro")),
    "adaptive": lambda imu, rp: _SingleAxis("adaptive", lambda: AdaptiveTiltKalman(mems_kalman(imu, r=0.1)),
                                            extra=True),
    "tilt3d": lambda imu, rp: _Tilt3D(Tilt3DParams(gyro_noise_dps_per_sqrt_hz=imu.gyro_noise_dps_per_sqrt_hz * 2,
                                                   gravity_mps2=rp.gravity_mps2)),
    "model-aided": lambda imu, rp: _ModelAided(model_aided_for(imu, rp)),
    "perfect": lambda imu, rp: _Perfect(),
})


def imu_estimator(estimator, imu: MemsImuParams, robot) -> tuple[str, _OnImu]:
    """A name of :data:`IMU_ESTIMATORS`, a :class:`ModelAidedParams`, or an object with
    ``reset()`` and ``step(sample, dt, truth)``."""
    if isinstance(estimator, str):
        return estimator, IMU_ESTIMATORS[estimator](imu, robot)
    if isinstance(estimator, ModelAidedParams):
        return "model-aided", _ModelAided(estimator)
    if callable(estimator) and not hasattr(estimator, "step"):
        estimator = estimator()
    if hasattr(estimator, "step") and hasattr(estimator, "reset"):
        estimator.reset()
        return getattr(estimator, "name", type(estimator).__name__), estimator
    raise ParameterError(f"an estimator on the IMU must be a name ({', '.join(IMU_ESTIMATORS)}), ModelAidedParams "
                         f"or an object with reset() and step(sample, dt, truth), got {estimator!r}")


def simulate_imu_loop(sc, est_name: str, est: _OnImu, ctrl, ctrl_name: str, rp, imu: MemsImuParams, seed: int,
                      cfg, model) -> dict:
    """The loop (module doc); returns the columns of a :class:`~.closedloop.BalanceRun`."""
    from .control import Observation

    ts = imu.ts_s
    n_sub = max(1, int(math.ceil(ts / cfg.max_substep_s - 1e-9)))
    h = ts / n_sub
    rng = np.random.default_rng(seed)
    sens = ImuStepper(imu, rng, gravity_mps2=rp.gravity_mps2, slope_rad=model.slope)
    th0 = sc.tilt0_deg * math.pi / 180.0
    s = (0.0, th0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    n_steps = int(round(sc.duration_s / ts))
    encoders = Encoders(rp.encoder_counts_per_rev, model.k, ts)
    vmax = rp.battery_voltage_v
    fall = cfg.fall_tilt_deg * math.pi / 180.0
    r = rp.wheel_radius_m
    rk4, deriv, sample, step = model.rk4_step, model.derivative, sens.sample, est.step
    rows = []
    keep = rows.append
    fell_at = None
    vl = vr = push = 0.0
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        t = k * ts
        phi, th, psi, dphi, dth, dpsi, X, Y = s
        if abs(th) >= fall:
            fell_at = t
        d = deriv(s, vl, vr, push)
        enc_l, enc_r, rate_l, rate_r = encoders.read(phi, psi, th)
        smp = sample(th, dth, d[4], r * dphi, r * d[3], dpsi, d[5], 0.5 * (enc_l + enc_r), sc.incl_available(t))
        dt = 0.0 if k == 0 else ts
        angle, rate = step(smp, dt, (th * _R2D, dth * _R2D))
        ref = sc.reference(t)
        vl, vr = command(ctrl, Observation(t, dt, float(angle), float(rate), enc_l, enc_r, rate_l, rate_r, ref),
                         ctrl_name, vmax)
        push = sc.push_force(t + 0.5 * h)
        incl = math.atan2(-smp.ax, smp.az) * _R2D if smp.ax == smp.ax else math.nan
        keep((t, th * _R2D, dth * _R2D, angle, rate, smp.gy, incl, vl, vr, r * phi, ref.travel_m, phi, psi * _R2D,
              X, Y, push))
        if fell_at is not None or k == n_steps:
            break
        for j in range(n_sub):
            if j:
                push = sc.push_force(t + j * h + 0.5 * h)
            s = rk4(s, h, vl, vr, push)
    wall = time.perf_counter() - wall0
    table = np.array(rows, dtype=float).reshape(len(rows), len(COLUMNS))
    out = {k: table[:, i].copy() for i, k in enumerate(COLUMNS)}
    out["fell_at"] = fell_at
    out["wall"] = wall
    out["ts"] = ts
    return out
