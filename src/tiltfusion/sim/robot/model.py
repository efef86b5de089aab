"""The two-wheeled self-balancing robot: parameters, nonlinear equations, linearisation, RK4.

Coordinates (SI units, radians): ``phi`` the mean rotation of the two wheels (absolute,
so the axle travels ``r * phi`` along its path), ``theta`` the body pitch from the
vertical (positive = top ahead of the axle, the sense the gyro and inclinometer measure),
``psi`` the heading (yaw, positive = turning left). The state is

    s = (phi, theta, psi, dphi, dtheta, dpsi, X, Y)

with (X, Y) the axle midpoint on the floor, integrated for the animation only. The
equations come from Lagrange's equations with multipliers for the rolling constraints
(docs/robot.md derives them); with M the mass matrix:

    M11 phi'' + M12 theta''  = m l r sin(theta) (theta'^2 + psi'^2)                + Q_phi
    M12 phi'' + M22 theta''  = m g l sin(theta) + C sin(theta) cos(theta) psi'^2   + Q_theta
    M33 psi''                = -2 C sin(theta) cos(theta) theta' psi'
                               - m l r sin(theta) phi' psi'                        + Q_psi

    M11 = (m + 2 m_w) r^2 + 2 I_wa + 2 n^2 J_m       M12 = m l r cos(theta) - 2 n^2 J_m
    M22 = I_yy + m l^2 + 2 n^2 J_m                   C   = I_xx + m l^2 - I_zz
    M33 = I_zz + C sin^2(theta) + 2 I_wd + (m_w + (I_wa + n^2 J_m)/r^2) W^2 / 2

Each DC motor (armature inductance neglected: L/R is about a millisecond, far below the
20 ms control period) puts a torque on its wheel, relative to the body,

    tau = eta n k_t (V - n k_e w_rel) / R  -  b_g w_rel,     w_rel = wheel rate - theta'

and the body takes the reaction; ``b_w`` is the rolling resistance against the floor.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tiltfusion.errors import InputError, ParameterError
from tiltfusion.registry import Registry
from tiltfusion.geometry import GRAVITY_MPS2

__all__ = ["RobotParams", "ROBOT_PRESETS", "get_robot", "load_robot", "save_robot", "robot_from_dict", "read_robot_file",
           "RobotModel", "LinearModel", "State", "STATE_NAMES"]

#: names of the state's components, in order
STATE_NAMES = ("phi", "theta", "psi", "dphi", "dtheta", "dpsi", "X", "Y")
State = tuple  # 8 floats, see STATE_NAMES


@dataclass(frozen=True)
class RobotParams:
    """A two-wheeled self-balancing robot. Units are in the names; each wheel has its own
    motor; inertias are principal moments about the part's own centre of mass.

    The defaults (preset ``small``) are a small hobby robot: an 1.2 kg body (chassis, two
    37 mm 12 V 30:1 gearmotors, a 3S LiPo, electronics) shaped like a 0.20 m tall, 0.18 m
    wide, 0.06 m deep box whose centre of mass is 0.08 m above the axle, on 80 mm wheels.
    docs/robot.md gives the source or the reckoning of every value.
    """

    name: str = "small"
    body_mass_kg: float = 1.2
    body_com_height_m: float = 0.08          # centre of mass above the wheel axle
    body_pitch_inertia_kgm2: float = 4.4e-3  # about the pitch (wheel) axis
    body_roll_inertia_kgm2: float = 7.2e-3   # about the forward axis
    body_yaw_inertia_kgm2: float = 3.6e-3    # about the body's long axis
    wheel_mass_kg: float = 0.05              # each, with tyre and hub
    wheel_radius_m: float = 0.04
    wheel_axle_inertia_kgm2: float = 4.0e-5  # each, about the axle (uniform disc m r^2 / 2)
    wheel_diameter_inertia_kgm2: float = 2.0e-5  # each, about a diameter (m r^2 / 4)
    track_width_m: float = 0.18              # between the wheels' contact points
    motor_resistance_ohm: float = 2.2        # armature: 12 V over the 5.5 A stall current
    motor_torque_const_nm_per_a: float = 0.0112   # at the motor shaft
    motor_backemf_const_v_s_per_rad: float = 0.0112  # at the motor shaft (= k_t in SI)
    motor_rotor_inertia_kgm2: float = 1.5e-6
    gear_ratio: float = 30.0                 # motor turns per wheel turn
    gear_efficiency: float = 0.75
    gear_friction_nm_s_per_rad: float = 2.0e-3    # viscous, wheel against body, at the wheel
    rolling_friction_nm_s_per_rad: float = 3.0e-4  # viscous, wheel against floor, each wheel
    battery_voltage_v: float = 12.0          # the motor driver saturates here
    encoder_counts_per_rev: int = 1920       # at the wheel: 64 counts per motor turn x 30
    sensor_height_m: float = 0.10            # the gyro/inclinometer board above the axle
    gravity_mps2: float = GRAVITY_MPS2

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "name":
                if not isinstance(v, str):
                    raise ParameterError(f"robot.name must be a string, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"robot.{f.name} must be a finite number, got {v!r}")
        positive = ("body_mass_kg", "body_com_height_m", "wheel_radius_m", "track_width_m", "motor_resistance_ohm",
                    "motor_torque_const_nm_per_a", "motor_backemf_const_v_s_per_rad", "gear_ratio",
                    "gear_efficiency", "battery_voltage_v", "gravity_mps2")
        for name in positive:
            if not getattr(self, name) > 0:
                why = (" (the centre of mass must be above the axle for a self-balancing robot)"
                       if name == "body_com_height_m" else "")
                raise ParameterError(f"robot.{name} must be > 0, got {getattr(self, name)!r}{why}")
        for name in ("body_pitch_inertia_kgm2", "body_roll_inertia_kgm2", "body_yaw_inertia_kgm2", "wheel_mass_kg",
                     "wheel_axle_inertia_kgm2", "wheel_diameter_inertia_kgm2", "motor_rotor_inertia_kgm2",
                     "gear_friction_nm_s_per_rad", "rolling_friction_nm_s_per_rad", "sensor_height_m"):
            if getattr(self, name) < 0:
                raise ParameterError(f"robot.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.gear_efficiency > 1:
            raise ParameterError(f"robot.gear_efficiency must be in (0, 1], got {self.gear_efficiency!r}")
        if not (isinstance(self.encoder_counts_per_rev, int) and self.encoder_counts_per_rev >= 1):
            raise ParameterError(f"robot.encoder_counts_per_rev must be a whole number >= 1, "
                                 f"got {self.encoder_counts_per_rev!r}")
        # principal moments of one rigid body obey the triangle inequality
        ix, iy, iz = self.body_roll_inertia_kgm2, self.body_pitch_inertia_kgm2, self.body_yaw_inertia_kgm2
        tol = 1e-12
        if ix > iy + iz + tol or iy > ix + iz + tol or iz > ix + iy + tol:
            raise ParameterError(f"robot body inertias (roll {ix:g}, pitch {iy:g}, yaw {iz:g} kg m^2) are impossible: "
                                 f"each principal moment must not exceed the sum of the other two")
        # no wheel of mass m and radius r has more than m r^2 about its axle
        if self.wheel_axle_inertia_kgm2 > self.wheel_mass_kg * self.wheel_radius_m ** 2 * (1 + 1e-9) + tol:
            raise ParameterError(f"robot.wheel_axle_inertia_kgm2 = {self.wheel_axle_inertia_kgm2:g} is impossible for a "
                                 f"{self.wheel_mass_kg:g} kg wheel of radius {self.wheel_radius_m:g} m "
                                 f"(at most m r^2 = {self.wheel_mass_kg * self.wheel_radius_m ** 2:g})")
        if self.wheel_axle_inertia_kgm2 > 2 * self.wheel_diameter_inertia_kgm2 + tol:
            raise ParameterError("robot.wheel_axle_inertia_kgm2 must not exceed twice wheel_diameter_inertia_kgm2 "
                                 "(triangle inequality of a wheel's principal moments)")

    # --- derived motor figures, for the docs and for users sizing a motor

    @property
    def stall_torque_nm(self) -> float:
        """Torque of one motor at the wheel, stalled at battery voltage."""
        return (self.gear_efficiency * self.gear_ratio * self.motor_torque_const_nm_per_a
                * self.battery_voltage_v / self.motor_resistance_ohm)

    @property
    def no_load_speed_rad_s(self) -> float:
        """Wheel speed of a free motor at battery voltage (gear friction neglected)."""
        return self.battery_voltage_v / (self.gear_ratio * self.motor_backemf_const_v_s_per_rad)

    @property
    def top_speed_mps(self) -> float:
        return self.no_load_speed_rad_s * self.wheel_radius_m

    def replace(self, **changes) -> "RobotParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


ROBOT_PRESETS: Registry = Registry("robot preset", {"small": RobotParams()}, label="presets",
                                  hint="; or give a .toml file")


def robot_from_dict(data: dict[str, Any], file: str | None = None) -> RobotParams:
    """A robot from parsed TOML (a ``[robot]`` table); missing keys take the ``small``
    preset's values; unknown keys and wrong types are refused, naming the file and key."""
    table = data.get("robot", None)
    if not isinstance(table, dict):
        raise InputError(file, "needs a [robot] table")
    known = {f.name: f for f in dataclasses.fields(RobotParams)}
    vals: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            raise InputError(file, f"unknown key '{key}' in [robot] (known: {', '.join(known)})")
        default = known[key].default
        if isinstance(default, str):
            ok = isinstance(value, str)
        elif isinstance(default, int) and not isinstance(default, bool):
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not ok:
            raise InputError(file, f"[robot] {key} = {value!r} is not a {type(default).__name__}")
        vals[key] = float(value) if isinstance(default, float) else value
    vals.setdefault("name", Path(file).stem if file else "custom")
    try:
        return RobotParams(**vals)
    except ParameterError as e:
        raise InputError(file, str(e)) from None


def read_robot_file(path: str | Path) -> dict[str, Any]:
    """The parsed TOML of a robot file, with file errors as :class:`InputError`."""
    from tiltfusion.files import read_toml

    return read_toml(path, "robot")


def load_robot(path: str | Path) -> RobotParams:
    """The ``[robot]`` table of a TOML file (its ``[lqr]`` and ``[pid]`` tables are the
    controllers' tunings: :func:`tiltfusion.sim.robot.control.tunings_from_dict`)."""
    return robot_from_dict(read_robot_file(path), str(path))


def save_robot(params: RobotParams, path: str | Path, tunings: dict[str, Any] | None = None) -> None:
    """Write a robot as TOML, whole or not at all: a ``[robot]`` table, then one table per
    controller tuning given (``{"lqr": LQRWeights(...), "pid": PIDGains(...)}``)."""
    from tiltfusion.files import write_toml

    data: dict[str, Any] = {"robot": params.to_dict()}
    for name, tuning in (tunings or {}).items():
        data[name] = dataclasses.asdict(tuning)
    text = ("# tiltfusion robot; units are in the key names (_kg, _m, _kgm2 kg m^2, _ohm, _nm_per_a N m/A,\n"
            "# _v_s_per_rad V s/rad, _nm_s_per_rad N m s/rad, _v, _mps2, _deg, _dps deg/s); see docs/robot.md.\n"
            "# [lqr]: the LQR's Bryson weights (largest acceptable values); [pid]: the cascaded PID's gains.\n")
    write_toml(path, data, text)


def get_robot(name_or_path: str | Path | RobotParams) -> RobotParams:
    """A robot preset by name, a TOML file, or a :class:`RobotParams` as it is."""
    if isinstance(name_or_path, RobotParams):
        return name_or_path
    return ROBOT_PRESETS.named_or_file(name_or_path, load_robot)


class LinearModel(NamedTuple):
    """x' = A x + B u about the upright equilibrium, x = (phi, theta, psi, dphi, dtheta, dpsi),
    u = (V_left, V_right); ``Ad``, ``Bd`` the same sampled with a zero-order hold every ``ts_s``."""

    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    ts_s: float


class RobotModel:
    """The equations of motion of one robot, on plain floats for speed.

    ``motors=False`` takes the motors out (no torque, no back-EMF, no gear friction) and
    ``friction=False`` the gear and rolling friction: with both off the robot is a
    conservative system, which the tests use.
    """

    def __init__(self, params: RobotParams | None = None, motors: bool = True, friction: bool = True,
                 slope_deg: float = 0.0):
        p = params if params is not None else RobotParams()
        self.params = p
        self.motors = motors
        self.friction = friction
        if not (math.isfinite(slope_deg) and abs(slope_deg) < 45.0):
            raise ParameterError(f"slope_deg must be within 45 deg, got {slope_deg!r}")
        # a floor rising by slope_deg ahead (along the heading at psi = 0; no turns on it):
        # the axle moves along it, so the body's coupling to the wheels sees theta + slope
        # and gravity pulls the robot back down it (docs/robot.md)
        self.slope = math.radians(slope_deg)
        self.cos_slope = math.cos(self.slope)
        self.grade = (p.body_mass_kg + 2 * p.wheel_mass_kg) * p.gravity_mps2 * p.wheel_radius_m * math.sin(self.slope)
        m, l, r, W = p.body_mass_kg, p.body_com_height_m, p.wheel_radius_m, p.track_width_m
        nJ = p.gear_ratio ** 2 * p.motor_rotor_inertia_kgm2
        self.m11 = (m + 2 * p.wheel_mass_kg) * r * r + 2 * p.wheel_axle_inertia_kgm2 + 2 * nJ
        self.mlr = m * l * r
        self.two_nJ = 2 * nJ
        self.m22 = p.body_pitch_inertia_kgm2 + m * l * l + 2 * nJ
        self.cyaw = p.body_roll_inertia_kgm2 + m * l * l - p.body_yaw_inertia_kgm2
        self.m33_0 = (p.body_yaw_inertia_kgm2 + 2 * p.wheel_diameter_inertia_kgm2
                      + (p.wheel_mass_kg + (p.wheel_axle_inertia_kgm2 + nJ) / (r * r)) * W * W / 2)
        self.mgl = m * p.gravity_mps2 * l
        self.ml = m * l
        self.l = l
        self.r = r
        self.k = W / (2 * r)  # wheel-rate difference per unit yaw rate
        k_emf = p.gear_efficiency * p.gear_ratio * p.motor_torque_const_nm_per_a / p.motor_resistance_ohm
        # wheel torque = c_v * V - c_w * w_rel
        self.c_v = k_emf if motors else 0.0
        self.c_w = ((k_emf * p.gear_ratio * p.motor_backemf_const_v_s_per_rad if motors else 0.0)
                    + (p.gear_friction_nm_s_per_rad if (motors and friction) else 0.0))
        self.b_w = p.rolling_friction_nm_s_per_rad if friction else 0.0

    # ------------------------------------------------------------------ equations

    def wheel_torques(self, s: State, v_left: float, v_right: float) -> tuple[float, float]:
        """Torque of each motor on its wheel, relative to the body [N m]."""
        dphi, dth, dpsi = s[3], s[4], s[5]
        kd = self.k * dpsi
        return (self.c_v * v_left - self.c_w * (dphi - kd - dth),
                self.c_v * v_right - self.c_w * (dphi + kd - dth))

    def derivative(self, s: State, v_left: float, v_right: float, push_n: float = 0.0) -> State:
        """ds/dt for motor voltages [V] and a horizontal push [N] at the body's centre of mass."""
        _, th, psi, dphi, dth, dpsi, _, _ = s
        sth = math.sin(th)
        cth = math.cos(th)
        kd = self.k * dpsi
        cw = self.c_w
        tau_l = self.c_v * v_left - cw * (dphi - kd - dth)
        tau_r = self.c_v * v_right - cw * (dphi + kd - dth)
        q_l = tau_l - self.b_w * (dphi - kd)
        q_r = tau_r - self.b_w * (dphi + kd)
        q_psi = self.k * (q_r - q_l)
        if self.slope:
            sb, cb = math.sin(th + self.slope), math.cos(th + self.slope)
            q_phi = q_l + q_r + push_n * self.r * self.cos_slope - self.grade
        else:
            sb, cb = sth, cth
            q_phi = q_l + q_r + push_n * self.r
        q_th = -(tau_l + tau_r) + push_n * self.l * cth
        m12 = self.mlr * cb - self.two_nJ
        m11 = self.m11
        m22 = self.m22
        b1 = self.mlr * sb * (dth * dth + dpsi * dpsi) + q_phi
        b2 = self.mgl * sth + self.cyaw * sth * cth * dpsi * dpsi + q_th
        det = m11 * m22 - m12 * m12
        ddphi = (m22 * b1 - m12 * b2) / det
        ddth = (m11 * b2 - m12 * b1) / det
        ddpsi = ((q_psi - (2 * self.cyaw * cth * dth + self.mlr * dphi) * sth * dpsi)
                 / (self.m33_0 + self.cyaw * sth * sth))
        u = self.r * dphi
        return (dphi, dth, dpsi, ddphi, ddth, ddpsi, u * math.cos(psi), u * math.sin(psi))

    def energy(self, s: State) -> float:
        """Kinetic plus potential energy [J] (zero potential at the axle height at phi = 0)."""
        phi, th, _, dphi, dth, dpsi, _, _ = s
        sth, cth = math.sin(th), math.cos(th)
        m12 = self.mlr * math.cos(th + self.slope) - self.two_nJ
        kinetic = 0.5 * (self.m11 * dphi * dphi + 2 * m12 * dphi * dth + self.m22 * dth * dth
                         + (self.m33_0 + self.cyaw * sth * sth) * dpsi * dpsi)
        return kinetic + self.mgl * cth + self.grade * phi

    def power_in(self, s: State, v_left: float, v_right: float, push_n: float = 0.0) -> float:
        """Power the non-conservative forces put into the robot [W]: d(energy)/dt."""
        _, th, _, dphi, dth, dpsi, _, _ = s
        kd = self.k * dpsi
        tau_l, tau_r = self.wheel_torques(s, v_left, v_right)
        wl, wr = dphi - kd, dphi + kd
        return (tau_l * (wl - dth) + tau_r * (wr - dth) - self.b_w * (wl * wl + wr * wr)
                + push_n * (self.r * self.cos_slope * dphi + self.l * math.cos(th) * dth))

    def rk4_step(self, s: State, h: float, v_left: float, v_right: float, push_n: float = 0.0) -> State:
        """One classical Runge-Kutta step of ``h`` seconds with the inputs held."""
        f = self.derivative
        k1 = f(s, v_left, v_right, push_n)
        h2 = 0.5 * h
        k2 = f(tuple(a + h2 * b for a, b in zip(s, k1)), v_left, v_right, push_n)
        k3 = f(tuple(a + h2 * b for a, b in zip(s, k2)), v_left, v_right, push_n)
        k4 = f(tuple(a + h * b for a, b in zip(s, k3)), v_left, v_right, push_n)
        h6 = h / 6.0
        return tuple(a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))

    # ------------------------------------------------------------------ linearisation

    def linearise(self, ts_s: float = 0.02) -> LinearModel:
        """The equations linearised about upright rest, and their zero-order-hold sampling."""
        from scipy.linalg import expm

        m11, m22, m12 = self.m11, self.m22, self.mlr - self.two_nJ
        det = m11 * m22 - m12 * m12
        inv = np.array([[m22, -m12], [-m12, m11]]) / det
        cv, cw, bw, k = self.c_v, self.c_w, self.b_w, self.k
        # generalised forces (Q_phi, Q_theta) as rows over x = (phi, theta, psi, dphi, dtheta, dpsi), u = (VL, VR)
        Qx = np.array([[0.0, 0.0, 0.0, -2 * cw - 2 * bw, 2 * cw, 0.0],
                       [0.0, self.mgl, 0.0, 2 * cw, -2 * cw, 0.0]])
        Qu = np.array([[cv, cv], [-cv, -cv]])
        A = np.zeros((6, 6))
        B = np.zeros((6, 2))
        A[0:3, 3:6] = np.eye(3)
        A[[3, 4], :] = inv @ Qx
        B[[3, 4], :] = inv @ Qu
        A[5, 5] = -2 * k * k * (cw + bw) / self.m33_0
        B[5, :] = np.array([-k * cv, k * cv]) / self.m33_0
        # exact zero-order hold: expm of the block matrix [[A, B], [0, 0]]
        blk = np.zeros((8, 8))
        blk[:6, :6] = A * ts_s
        blk[:6, 6:] = B * ts_s
        e = expm(blk)
        return LinearModel(A, B, e[:6, :6], e[:6, 6:], float(ts_s))

    def fall_rate_free(self) -> float:
        """Growth rate lambda [1/s] of a small lean with the wheels free (no motor torque,
        no friction): theta'' = lambda^2 theta, lambda^2 = m g l / (M22 - M12^2 / M11)."""
        m12 = self.mlr - self.two_nJ
        return math.sqrt(self.mgl / (self.m22 - m12 * m12 / self.m11))
