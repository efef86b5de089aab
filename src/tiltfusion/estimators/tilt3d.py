"""Tilt (pitch and roll) for any 3-D motion from a 3-axis gyro and a 3-axis accelerometer.

A multiplicative (error-state) Kalman filter. The nominal state is the attitude
quaternion ``q`` (sensor to earth, earth z up, heading free: it follows the gyro and
is never corrected), the gyro bias ``b`` [rad/s, sensor frame] and ``v``, the horizontal
velocity in the earth frame high-passed with time constant ``vel_tau_s`` [m/s]. The
error state is 7-D: the tilt error ``dtheta`` (earth x, y: a small rotation taking the
estimate to the truth, q_true = exp(dtheta/2) (x) q), the bias error (3) and the
velocity error (2). The heading error is left out: no measurement sees it and it feeds
back into nothing, so the tilt filter is exact without it.

Per step of length dt (from the time stamps, so irregular sampling is fine):

* predict: q <- q (x) exp((w - b) dt / 2), the exact rotation for a constant rate over
  the step (no small-angle or single-axis assumption); v <- phi (v + dt (R f)_xy),
  phi = exp(-dt / vel_tau_s); P <- F P F' + Q with dtheta' = dtheta - dt R[0:2] db and
  dv' = phi (dv + dt g (dtheta_y, -dtheta_x)).
* the accelerometer's direction: z = the rotation (earth x, y) that takes the measured
  up (R f / |f|) onto the earth's z axis, exactly (atan2), H = [I2 0 0]. Its variance per
  sample is acc_tilt_noise^2 / dt plus ((|f| - g) / g)^2 * acc_mag_weight (a magnitude
  away from g means the body accelerates), and a chi-square gate inflates it further
  when the innovation is implausible (its NIS is scaled down to the gate, so a wrong
  estimate is still pulled back, only more slowly).
* bounded velocity: the pseudo-measurement v = 0 with variance vel_noise^2 / dt. A
  tilt error makes the integrated specific force run away (g * dtheta * t), the body's
  own accelerations integrate to a bounded velocity: this is the accelerometer seen
  through a second-order low-pass, which is what rejects the accelerations of a
  moving body (the single most effective part on the BROAD benchmark, docs/imu.md).
* at rest (optional, a VQF-like detector: gyro and accelerometer within thresholds of
  their low-passed values for ``rest_time_s``) the gyro reading is a measurement of the
  bias, which learns it in seconds, including the axis that points up.
* reset: q <- exp(dtheta/2) (x) q, b += db, v += dv.

One core: the arithmetic of a step is written once (``_STEP``, partly generated from
the matrix structure by :func:`_covariance_code` & co.) and compiled into the numba
batch loop and into the one-sample step of ``update`` (numba too, its state in an array); they
give the same bits. A step that would leave the state non-finite is dropped. The smoother
(offline mode) runs the same loop, recording priors, then a Rauch-Tung-Striebel pass
backwards over the error state.

Units at the interface: gyro [deg/s], accelerometer [m/s^2], time [s], angles [deg].
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import asdict, dataclass, field, replace
from typing import NamedTuple

import numpy as np

from ..errors import ParameterError
from ..geometry import GRAVITY_MPS2

__all__ = ["Tilt3DParams", "Tilt3D", "TiltSample", "TiltEstimates", "N_ERR", "pitch_roll_deg"]

from .tilt3d_state import _PAIRS, N_ERR  # noqa: F401  (N_ERR re-exported)
_NAN = float("nan")
_D2R = math.pi / 180.0
_R2D = 180.0 / math.pi
P0_VEL = 0.01  # initial velocity variance [(m/s)^2]: the body may be moving at the first sample


@dataclass(frozen=True)
class Tilt3DParams:
    """Noise model and options of :class:`Tilt3D`; units are in the names.

    gyro_noise_dps_per_sqrt_hz:   white-noise density of each gyro axis (angle random
                                  walk). 0.01 is a typical MEMS gyro (MPU-6050: 0.005).
    bias_rw_dps_per_sqrt_s:       random walk of the gyro bias: how fast it may change.
    bias0_std_dps:                initial bias uncertainty (before rest or motion teach it).
    tilt0_std_deg:                uncertainty of the first tilt, set from the first accelerometer sample.
    acc_noise_mps2_per_sqrt_hz:   white-noise density of the accelerometer (drives the velocity error).
    acc_tilt_noise_deg_per_sqrt_hz: density of the error of the accelerometer's direction
                                  as a tilt reading, the body's own accelerations included:
                                  per sample its variance is this squared over dt.
    acc_mag_weight:               extra variance [rad^2] per ((|f| - g)/g)^2; 0 turns the
                                  magnitude adaptation off.
    acc_gate:                     chi-square (2 dof) gate on the direction's NIS; 13.8 is the
                                  99.9 % point; inf turns it off.
    vel_noise_mps_per_sqrt_hz:    density of the high-passed horizontal velocity, the
                                  pseudo-measurement v = 0; inf turns the velocity model off
                                  (then the filter is the classic direction-only MEKF).
    vel_tau_s:                    the velocity's high-pass time constant (a robot may drive
                                  at constant speed: only velocity changes over ~this matter).
    vel_gate:                     chi-square (1 dof) gate on each velocity component; inf: off.
    gravity_mps2:                 nominal magnitude of gravity.
    gyro_scale_std:               the gyro's scale-factor (and cross-axis) error, a fraction: a
                                  reported tilt variance that grows by (this x the rate that tilts)^2
                                  x 1 s per s and is corrected as the filter's own error is (not in
                                  the gain: as a noise it made the filter far worse on BROAD).
    acc_bias_mps2:                the accelerometer's residual bias per axis (1 sigma): a tilt
                                  offset no filter can see, added to the reported tilt variance
                                  ((this / g)^2 per axis) but not to the gain.
    rest:                         learn the bias from the gyro when the sensor is at rest.
    rest_gyro_dps, rest_acc_mps2: at rest, the gyro and the accelerometer stay this close to
                                  their low-passed values (time constant rest_tau_s) ...
    rest_rate_dps:                ... the low-passed rate less the bias estimate stays under this
                                  plus 3 bias standard deviations (small rate, not only small
                                  change: a steady turn is not rest) ...
    bias_max_dps:                 ... and never above this, the gyro's plausible bias range: a rest
                                  hypothesis can move the bias by no more ...
    rest_tilt_deg:                ... the low-passed accelerometer turns less than this since the
                                  rest window began (a slow steady turn about a horizontal axis) ...
    rest_time_s:                  ... for this long.
    """

    gyro_noise_dps_per_sqrt_hz: float = 0.01
    bias_rw_dps_per_sqrt_s: float = 0.001
    bias0_std_dps: float = 2.0
    tilt0_std_deg: float = 2.0
    acc_noise_mps2_per_sqrt_hz: float = 0.002
    acc_tilt_noise_deg_per_sqrt_hz: float = 0.5
    acc_mag_weight: float = 1.0
    acc_gate: float = 13.8
    vel_noise_mps_per_sqrt_hz: float = 0.01
    vel_tau_s: float = 10.0
    vel_gate: float = math.inf
    gravity_mps2: float = GRAVITY_MPS2
    gyro_scale_std: float = 0.002
    acc_bias_mps2: float = 0.03
    rest: bool = True
    rest_gyro_dps: float = 2.0
    rest_acc_mps2: float = 0.5
    rest_time_s: float = 1.5
    rest_tau_s: float = 0.5
    rest_rate_dps: float = 0.5
    bias_max_dps: float = 3.0
    rest_tilt_deg: float = 0.5

    def __post_init__(self):
        for f in self.__dataclass_fields__:
            v = getattr(self, f)
            if f == "rest":
                if not isinstance(v, bool):
                    raise ParameterError(f"rest must be True or False, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise ParameterError(f"{f} must be a number, got {v!r}")
        positive = ("gyro_noise_dps_per_sqrt_hz", "bias_rw_dps_per_sqrt_s", "bias0_std_dps", "tilt0_std_deg",
                    "acc_noise_mps2_per_sqrt_hz", "acc_tilt_noise_deg_per_sqrt_hz", "vel_noise_mps_per_sqrt_hz",
                    "vel_tau_s", "gravity_mps2", "acc_gate", "vel_gate", "rest_tau_s")
        for f in positive:
            if not getattr(self, f) > 0:
                raise ParameterError(f"{f} must be > 0, got {getattr(self, f)!r}")
        for f in ("gyro_noise_dps_per_sqrt_hz", "bias_rw_dps_per_sqrt_s", "bias0_std_dps", "tilt0_std_deg",
                  "acc_noise_mps2_per_sqrt_hz", "acc_tilt_noise_deg_per_sqrt_hz", "vel_tau_s", "gravity_mps2",
                  "rest_tau_s"):
            if math.isinf(getattr(self, f)):
                raise ParameterError(f"{f} must be finite")
        for f in ("acc_mag_weight", "rest_gyro_dps", "rest_acc_mps2", "rest_time_s", "rest_rate_dps", "bias_max_dps",
                  "rest_tilt_deg", "gyro_scale_std", "acc_bias_mps2"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{f} must be a finite number >= 0, got {v!r}")

    @classmethod
    def fixed_r(cls, **changes) -> "Tilt3DParams":
        """No adaptation: the accelerometer's variance never changes, no gate."""
        return cls(**{"acc_mag_weight": 0.0, "acc_gate": math.inf, "vel_gate": math.inf, **changes})

    def replace(self, **changes) -> "Tilt3DParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)

    def constants(self) -> tuple:
        """The step's constants in SI units and radians, in the order of ``_CONSTS``."""
        d2 = _D2R * _D2R
        use_vel = math.isfinite(self.vel_noise_mps_per_sqrt_hz)
        return (self.gyro_noise_dps_per_sqrt_hz ** 2 * d2, self.bias_rw_dps_per_sqrt_s ** 2 * d2,
                self.acc_noise_mps2_per_sqrt_hz ** 2, self.acc_tilt_noise_deg_per_sqrt_hz ** 2 * d2,
                float(self.acc_mag_weight), float(self.acc_gate),
                self.vel_noise_mps_per_sqrt_hz ** 2 if use_vel else 0.0, use_vel, 1.0 / self.vel_tau_s,
                float(self.vel_gate), float(self.gravity_mps2), bool(self.rest),
                (self.rest_gyro_dps * _D2R) ** 2, self.rest_acc_mps2 ** 2, float(self.rest_time_s),
                float(self.rest_tau_s), (self.tilt0_std_deg * _D2R) ** 2, (self.bias0_std_dps * _D2R) ** 2,
                self.rest_rate_dps * _D2R, self.bias_max_dps * _D2R,
                (self.gravity_mps2 * 2.0 * math.sin(0.5 * self.rest_tilt_deg * _D2R)) ** 2,
                self.gyro_scale_std ** 2, (self.acc_bias_mps2 / self.gravity_mps2) ** 2)


# the constants of a step (see Tilt3DParams.constants): densities in rad, s, m
_CONSTS = ("q_gyro", "q_bias", "q_vel", "r_acc", "k_mag", "gate_acc", "r_vel", "use_vel", "inv_tau_v",
           "gate_vel", "g0", "use_rest", "rest_g2", "rest_a2", "rest_time", "rest_tau", "p0_tilt", "p0_bias",
           "rest_rate", "bias_max", "rest_tilt2", "q_scale", "tilt_floor")
# the state carried from step to step: quaternion, bias, velocity, covariance, rest detector, ready flag
_P = tuple(f"p{i}{j}" for i, j in _PAIRS)
_STATE = ("qw", "qx", "qy", "qz", "bx", "by", "bz", "vx", "vy") + _P + (
    "lgx", "lgy", "lgz", "lax", "lay", "laz", "rax", "ray", "raz", "rest_s", "vs", "ready")
_N_STATE = len(_STATE)
_F_OUT = ("f02", "f03", "f04", "f12", "f13", "f14", "phi", "f51")  # a step's transition, for the smoother


def _p(i: int, j: int) -> str:
    return f"p{min(i, j)}{max(i, j)}"


def _term(f: str, x: str) -> str:
    return x if f == "1" else f"{f} * {x}"


def _covariance_code() -> str:
    """P <- F P F' + Qd for the sparse F of one step (the names of its entries below)."""
    f = {i: {i: "1"} for i in range(N_ERR)}
    for k in (2, 3, 4):
        f[0][k], f[1][k] = f"f0{k}", f"f1{k}"  # dtheta' = dtheta - dt R[0:2] db
    f[5] = {5: "phi", 1: "f51"}               # dv' = phi (dv + dt g (dtheta_y, -dtheta_x))
    f[6] = {6: "phi", 0: "f60"}
    lines = []
    a = {}  # A = F P, only the rows F changes
    for i in range(N_ERR):
        for j in range(N_ERR):
            if f[i] == {i: "1"}:
                a[i, j] = _p(i, j)
            else:
                a[i, j] = f"a{i}{j}"
                lines.append(f"a{i}{j} = " + " + ".join(_term(fk, _p(k, j)) for k, fk in f[i].items()))
    noise = {0: "q_gyro * dt", 1: "q_gyro * dt", 2: "q_bias * dt", 3: "q_bias * dt", 4: "q_bias * dt",
             5: "q_vel * dt", 6: "q_vel * dt"}
    for i, j in _PAIRS:
        terms = [_term(fl, a[i, l]) for l, fl in f[j].items()]
        if i == j:
            terms.append(noise[i])
        lines.append(f"n{i}{j} = " + " + ".join(terms))
    lines += [f"p{i}{j} = n{i}{j}" for i, j in _PAIRS]
    return "\n".join(lines)


def _tilt_update_code() -> str:
    """The accelerometer's direction, H = [I2 0]: gain K = P[:, 0:2] S^-1 with the gated
    S, dx = K z (dx starts at 0), P <- P - K S K' (no old P needed)."""
    lines = []
    for i in range(N_ERR):
        lines.append(f"k{i}0 = {_p(i, 0)} * i00 + {_p(i, 1)} * i01")
        lines.append(f"k{i}1 = {_p(i, 0)} * i01 + {_p(i, 1)} * i11")
    for i in range(N_ERR):
        lines.append(f"d{i} = k{i}0 * z0 + k{i}1 * z1")
    for i in range(N_ERR):
        lines.append(f"m{i}0 = s00 * k{i}0 + s01 * k{i}1")
        lines.append(f"m{i}1 = s01 * k{i}0 + s11 * k{i}1")
    for i, j in _PAIRS:
        lines.append(f"p{i}{j} = p{i}{j} - (k{i}0 * m{j}0 + k{i}1 * m{j}1)")
    return "\n".join(lines)


def _scalar_update_code(j: int, residual: str, r: str, gate: str, loglik: bool = False) -> str:
    """A scalar measurement of error-state component ``j``: the residual (measurement
    less the estimate, dx included) with variance ``r``, gated at ``gate``; ``loglik``
    marks where its log-likelihood term goes (``{ll_scalar}``, filled per kernel)."""
    lines = [f"y = {residual}", f"s = {_p(j, j)} + {r}", f"if y * y > {gate} * s:", f"    s = y * y / {gate}",
             "h = 1.0 / s"] + (["{ll_scalar}"] if loglik else [])
    lines += [f"k{i} = {_p(i, j)} * h" for i in range(N_ERR)]
    lines += [f"d{i} = d{i} + k{i} * y" for i in range(N_ERR)]
    lines += [f"p{a}{b} = p{a}{b} - s * k{a} * k{b}" for a, b in _PAIRS]
    return "\n".join(lines)


def _indent(code: str, n: int) -> str:
    return textwrap.indent(code, " " * (4 * n))


# c = cos(th/2) and s = sin(th/2)/th for a rotation by th (th2 = th^2): the Taylor series
# below (th/2)^2 = 0.01, whose first omitted term is under 3e-17, so exact to rounding and
# cheaper than sin and cos; a turn of up to 0.2 rad per sample takes this branch.
_HALF_ANGLE = """\
u = 0.25 * th2
if u < 0.01:
    c = 1.0 - u * (0.5 - u * (1.0 / 24.0 - u * (1.0 / 720.0 - u / 40320.0)))
    s = 0.5 * (1.0 - u * (1.0 / 6.0 - u * (1.0 / 120.0 - u * (1.0 / 5040.0 - u / 362880.0))))
else:
    th = sqrt(th2)
    c = cos(0.5 * th)
    s = sin(0.5 * th) / th"""


_STEP = """\
{guard_save}
{ll_init}
gxr = gx * D2R
gyr = gy * D2R
gzr = gz * D2R
an2 = ax * ax + ay * ay + az * az
acc_ok = an2 > 0.0 and an2 < INF  # false for nan, zero and inf
nis = NAN
rest_now = False
predicted = False
if ready == 0.0:
    if acc_ok:
        # the first tilt: the shortest rotation taking the measured up onto earth z
        an = sqrt(an2)
        ux = ax / an
        uy = ay / an
        uz = az / an
        sn = sqrt(ux * ux + uy * uy)
        if sn > 1e-12:
            h = 0.5 * atan2(sn, uz)
            c = sin(h) / sn
            qw = cos(h)
            qx = uy * c
            qy = -ux * c
            qz = 0.0
        elif uz > 0.0:
            qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
        else:  # exactly upside down: half a turn about x
            qw, qx, qy, qz = 0.0, 1.0, 0.0, 0.0
        vx = 0.0
        vy = 0.0
{init_p}
        p00 = p0_tilt
        p11 = p0_tilt
        p22 = p0_bias
        p33 = p0_bias
        p44 = p0_bias
        p55 = P0_VEL
        p66 = P0_VEL
        lgx, lgy, lgz = gxr, gyr, gzr
        lax, lay, laz = ax, ay, az
        rax, ray, raz = ax, ay, az
        rest_s = 0.0
        ready = 1.0
else:
    predicted = True
    # predict: the exact rotation for a constant rate over the step
    wx = (gxr - bx) * dt
    wy = (gyr - by) * dt
    wz = (gzr - bz) * dt
    th2 = wx * wx + wy * wy + wz * wz
{half_angle}
    ex = s * wx
    ey = s * wy
    ez = s * wz
    nw = qw * c - qx * ex - qy * ey - qz * ez
    nx = qw * ex + qx * c + qy * ez - qz * ey
    ny = qw * ey - qx * ez + qy * c + qz * ex
    nz = qw * ez + qx * ey - qy * ex + qz * c
    # renormalise by one Newton step for 1/sqrt from 1: |q| stays within rounding of 1
    s = 1.5 - 0.5 * (nw * nw + nx * nx + ny * ny + nz * nz)
    qw = nw * s
    qx = nx * s
    qy = ny * s
    qz = nz * s
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    h = dt * inv_tau_v
    if h < 0.01:  # the series, exact to rounding here (and cheaper than exp)
        phi = 1.0 - h * (1.0 - h * (0.5 - h * (1.0 / 6.0 - h * (1.0 / 24.0 - h * (1.0 / 120.0 - h / 720.0)))))
    else:
        phi = exp(-h)
    if acc_ok:
        vx = phi * (vx + dt * (r00 * ax + r01 * ay + r02 * az))
        vy = phi * (vy + dt * (r10 * ax + r11 * ay + r12 * az))
    else:
        vx = phi * vx
        vy = phi * vy
    f02 = -dt * r00
    f03 = -dt * r01
    f04 = -dt * r02
    f12 = -dt * r10
    f13 = -dt * r11
    f14 = -dt * r12
    f51 = phi * dt * g0
    f60 = -f51
    # the scale-factor error's tilt variance (reported, not in the gain): driven by the rate
    # that tilts (earth x, y; correlated over ~1 s), corrected as the filter's own error is
    h = r00 * wx + r01 * wy + r02 * wz
    u = r10 * wx + r11 * wy + r12 * wz
    vs = vs + q_scale * (h * h + u * u) / dt
{predict_p}
    tp = p00 + p11
    {record_prior}
    # the rest detector: small change (gyro and accelerometer close to their low-passed
    # values), small rate (the low-passed rate less the bias within what the bias may be)
    # and no tilt since the window began
    if use_rest:
        al = dt / (rest_tau + dt)
        lgx = lgx + al * (gxr - lgx)
        lgy = lgy + al * (gyr - lgy)
        lgz = lgz + al * (gzr - lgz)
        if acc_ok:
            lax = lax + al * (ax - lax)
            lay = lay + al * (ay - lay)
            laz = laz + al * (az - laz)
            e1 = gxr - lgx
            e2 = gyr - lgy
            e3 = gzr - lgz
            dg2 = e1 * e1 + e2 * e2 + e3 * e3
            e1 = ax - lax
            e2 = ay - lay
            e3 = az - laz
            da2 = e1 * e1 + e2 * e2 + e3 * e3
            e1 = lax - rax
            e2 = lay - ray
            e3 = laz - raz
            dr2 = e1 * e1 + e2 * e2 + e3 * e3
            calm = dg2 < rest_g2 and da2 < rest_a2 and dr2 < rest_tilt2
            if calm:
                h = rest_rate + 3.0 * sqrt(p22)
                if h > bias_max:
                    h = bias_max
                e1 = lgx - bx
                calm = e1 * e1 < h * h
            if calm:
                h = rest_rate + 3.0 * sqrt(p33)
                if h > bias_max:
                    h = bias_max
                e1 = lgy - by
                calm = e1 * e1 < h * h
            if calm:
                h = rest_rate + 3.0 * sqrt(p44)
                if h > bias_max:
                    h = bias_max
                e1 = lgz - bz
                calm = e1 * e1 < h * h
            if calm:
                if rest_s < rest_tau:  # the window's tilt: once the low-pass has settled
                    rax = lax
                    ray = lay
                    raz = laz
                rest_s = rest_s + dt
            else:
                rest_s = 0.0
                rax = lax
                ray = lay
                raz = laz
        else:
            rest_s = 0.0
        rest_now = rest_s >= rest_time
    if acc_ok or rest_now:
        d0 = d1 = d2 = d3 = d4 = d5 = d6 = 0.0
        if acc_ok:
            # the accelerometer's up in the earth frame, and the rotation taking it onto z
            an = sqrt(an2)
            ux = (r00 * ax + r01 * ay + r02 * az) / an
            uy = (r10 * ax + r11 * ay + r12 * az) / an
            uz = (2.0 * (qx * qz - qw * qy) * ax + 2.0 * (qy * qz + qw * qx) * ay
                  + (1.0 - 2.0 * (qx * qx + qy * qy)) * az) / an
            sn2 = ux * ux + uy * uy
            if sn2 < 0.0025 and uz > 0.0:  # angle/sin(angle) by its series: exact to rounding here
                h = 1.0 + sn2 * (1.0 / 6.0 + sn2 * (3.0 / 40.0 + sn2 * (5.0 / 112.0 + sn2 * (
                    35.0 / 1152.0 + sn2 * (63.0 / 2816.0)))))
            else:
                sn = sqrt(sn2)
                h = atan2(sn, uz) / sn if sn > 0.0 else 1.0
            z0 = uy * h
            z1 = -ux * h
            dm = (an - g0) / g0
            r = r_acc / dt + k_mag * dm * dm
            s00 = p00 + r
            s01 = p01
            s11 = p11 + r
            h = 1.0 / (s00 * s11 - s01 * s01)
            i00 = s11 * h
            i01 = -s01 * h
            i11 = s00 * h
            nis = z0 * (i00 * z0 + i01 * z1) + z1 * (i01 * z0 + i11 * z1)
            if nis > gate_acc:  # implausible: inflate S until the NIS is at the gate
                h = gate_acc / nis
                i00 = i00 * h
                i01 = i01 * h
                i11 = i11 * h
                s00 = s00 / h
                s01 = s01 / h
                s11 = s11 / h
            {ll_acc}
{tilt_update}
            if use_vel:
{vel_update}
        if rest_now:
{rest_update}
        # reset: q <- exp(dtheta/2) (x) q (earth frame), b += db, v += dv
        th2 = d0 * d0 + d1 * d1
{half_angle_reset}
        ex = s * d0
        ey = s * d1
        nw = c * qw - ex * qx - ey * qy
        nx = c * qx + ex * qw + ey * qz
        ny = c * qy - ex * qz + ey * qw
        nz = c * qz + ex * qy - ey * qx
        s = 1.5 - 0.5 * (nw * nw + nx * nx + ny * ny + nz * nz)
        qw = nw * s
        qx = nx * s
        qy = ny * s
        qz = nz * s
        bx = bx + d2
        by = by + d3
        bz = bz + d4
        vx = vx + d5
        vy = vy + d6
        if predicted and tp > 0.0:
            vs = vs * (p00 + p11) / tp
{guard_check}
# outputs: up = R' e_z (what an ideal accelerometer at rest reads, normalised)
upx = 2.0 * (qx * qz - qw * qy)
upy = 2.0 * (qy * qz + qw * qx)
upz = 1.0 - 2.0 * (qx * qx + qy * qy)
if ready == 0.0:
    upx = upy = upz = NAN
{guard_out}
""".format(
    init_p=_indent("\n".join(f"{name} = 0.0" for name in _P), 2),
    predict_p=_indent(_covariance_code(), 1),
    half_angle=_indent(_HALF_ANGLE, 1),
    half_angle_reset=_indent(_HALF_ANGLE, 2),
    record_prior="{record_prior}", guard_save="{guard_save}", ll_init="{ll_init}", ll_acc="{ll_acc}",
    guard_check="{guard_check}", guard_out="{guard_out}",
    tilt_update=_indent(_tilt_update_code(), 3),
    vel_update=_indent(_scalar_update_code(5, "-(vx + d5)", "r_vel / dt", "gate_vel") + "\n"
                       + _scalar_update_code(6, "-(vy + d6)", "r_vel / dt", "gate_vel"), 4),
    rest_update=_indent("\n".join(_scalar_update_code(2 + k, f"{g} - (b{a} + d{2 + k})", "q_gyro / dt", "INF", True)
                                  for k, (g, a) in enumerate((("gxr", "x"), ("gyr", "y"), ("gzr", "z")))), 3),
)


_GUARD_SAVE = "\n".join([f"sv_{n} = {n}" for n in _STATE] + ["dropped = False"])
# a step that would leave the state non-finite (a nan or overflowing gyro reading, a time
# gap so long that the covariance overflows) is dropped: the state stays as it was
_GUARD_CHECK = "h = " + " + ".join(_STATE) + "\nif not h - h == 0.0:\n" + _indent(
    "\n".join([f"{n} = sv_{n}" for n in _STATE] + ["nis = NAN", "rest_now = False", "ll = 0.0", "dropped = True"]), 1)
# ... and its row has no estimate (nan up, pitch and roll), though the state is kept
_GUARD_OUT = "if dropped:\n    upx = upy = upz = NAN"
_LL_ACC = ("ll = ll - 0.5 * ((nis if nis < gate_acc else gate_acc) + log(s00 * s11 - s01 * s01)) - LOG_2PI")
_LL_SCALAR = "ll = ll - 0.5 * (y * y * h + log(s)) - 0.5 * LOG_2PI"


def step_source(record: bool = False, loglik: bool = False, guard: bool = True) -> str:
    """The source of one step: with the recording of the smoother's priors, with the
    innovations' log-likelihood ``ll`` (the accelerometer's direction and the rest
    measurements, for tuning), with the finite-state guard (not in the C export, whose
    caller checks its inputs)."""
    parts = {"record_prior": _RECORD_PRIOR if record else "", "guard_save": _GUARD_SAVE if guard else "",
             "guard_check": _GUARD_CHECK if guard else "", "guard_out": _GUARD_OUT if guard else "",
             "ll_init": "ll = 0.0" if loglik else "",
             "ll_acc": _LL_ACC if loglik else "", "ll_scalar": _LL_SCALAR if loglik else ""}
    lines = []
    for line in _STEP.splitlines():
        key = line.strip()
        if key.startswith("{") and key.endswith("}") and key[1:-1] in parts:
            pad = line[:len(line) - len(line.lstrip())]
            lines += [pad + x for x in parts[key[1:-1]].splitlines()]
        else:
            lines.append(line)
    return "\n".join(lines) + "\n"


# pitch and roll [deg] (ZYX Euler angles) of the up vector: in the streaming step, and in
# a batch loop of its own that TiltEstimates runs when they are asked for
_EULER = """\
pitch = atan2(-upx, sqrt(upy * upy + upz * upz)) * R2D
roll = atan2(upy, upz) * R2D
"""

class TiltSample(NamedTuple):
    """One sample's tilt estimate (what :meth:`Tilt3D.update` returns).

    pitch, roll:        [deg], ZYX Euler angles of the sensor (pitch in [-90, 90], roll the full circle)
    up_x, up_y, up_z:   the unit vector pointing up, in the sensor frame
    qw, qx, qy, qz:     attitude quaternion, sensor to earth (earth z up, heading free)
    bias_x, bias_y, bias_z: gyro bias [deg/s]
    tilt_var:           expected squared inclination error [deg^2] (trace of the tilt covariance)
    nis:                normalised innovation squared of the accelerometer's direction (nan if none)
    at_rest:            the rest detector's verdict
    """

    pitch: float
    roll: float
    up_x: float
    up_y: float
    up_z: float
    qw: float
    qx: float
    qy: float
    qz: float
    bias_x: float
    bias_y: float
    bias_z: float
    tilt_var: float
    nis: float
    at_rest: bool


# The batch loop: the state lives in locals, loaded from and stored back to an array.
_KERNEL = """
def {name}(t, gyro, acc, state, {consts}, out_q, out_up, out_b, out_tc, out_tx, out_bv, out_nis, out_rest, out_ll,
           {rec_args}):
    {state_tuple} = {state_load}
    t_prev = state[{n_state}]
    for i in range(t.shape[0]):
        if t_prev == t_prev:
            dt = t[i] - t_prev
            if not dt > 0.0:
                return i
        elif t[i] == t[i]:
            dt = 0.0
        else:
            return i
        t_prev = t[i]
        gx = gyro[i, 0]
        gy = gyro[i, 1]
        gz = gyro[i, 2]
        ax = acc[i, 0]
        ay = acc[i, 1]
        az = acc[i, 2]
{body}
        out_q[i, 0] = qw
        out_q[i, 1] = qx
        out_q[i, 2] = qy
        out_q[i, 3] = qz
        out_up[i, 0] = upx
        out_up[i, 1] = upy
        out_up[i, 2] = upz
        out_b[i, 0] = bx * R2D
        out_b[i, 1] = by * R2D
        out_b[i, 2] = bz * R2D
{store_p}
        out_nis[i] = nis
        out_rest[i] = rest_now
{store_ll}
{record_post}
    {state_store} = {state_tuple}
    state[{n_state}] = t_prev
    return -1
"""

_RECORD_PRIOR = "\n".join(
    ["rec_qp[i, 0] = qw", "rec_qp[i, 1] = qx", "rec_qp[i, 2] = qy", "rec_qp[i, 3] = qz",
     "rec_vp[i, 0] = vx", "rec_vp[i, 1] = vy"]
    + [f"rec_pp[i, {k}] = {name}" for k, name in enumerate(_P)]
    + [f"rec_f[i, {k}] = {name}" for k, name in enumerate(_F_OUT)])
# a step that did not predict (before and at the first tilt) is marked by a nan transition
_RECORD_POST = "\n".join(["rec_v[i, 0] = vx", "rec_v[i, 1] = vy"]
                         + [f"rec_po[i, {k}] = {name}" for k, name in enumerate(_P)]
                         + ["if not predicted:"] + [f"    rec_f[i, {k}] = NAN" for k in range(len(_F_OUT))])
# what every run keeps of the covariance: the tilt block and the bias variances
_STORE_COV = "\n".join(f"out_tc[i, {k}] = {name}" for k, name in enumerate(("p00", "p01", "p11"))) + \
    "\nout_tx[i] = vs + 2.0 * tilt_floor\n" + \
    "\n".join(f"out_bv[i, {k}] = {name}" for k, name in enumerate(("p22", "p33", "p44")))


def _namespace() -> dict:
    return {"sqrt": math.sqrt, "sin": math.sin, "cos": math.cos, "atan2": math.atan2, "exp": math.exp,
            "NAN": _NAN, "INF": math.inf, "log": math.log, "LOG_2PI": math.log(2.0 * math.pi), "D2R": _D2R,
            "R2D": _R2D,
            "new_sample": tuple.__new__, "ParameterError": ParameterError, "P0_VEL": P0_VEL}


def _compile(src: str, name: str):
    ns = _namespace()
    # compiled under this file's name so that numba's on-disk cache can locate it
    try:
        code = compile(src, __file__, "exec")
    except SyntaxError as e:  # pragma: no cover - a bug in the generator: show the generated line
        raise SyntaxError(f"generated {name}, line {e.lineno}: {src.splitlines()[e.lineno - 1]!r}") from None
    exec(code, ns)
    fn = ns[name]
    fn.__module__ = __name__
    fn.source = src  # the code that runs
    return fn


def _kernel_source(record: bool, loglik: bool = False) -> tuple[str, str]:
    name = "tilt3d_record_kernel" if record else ("tilt3d_loglik_kernel" if loglik else "tilt3d_kernel")
    body = step_source(record=record, loglik=loglik)
    state_tuple = ", ".join(_STATE)
    src = _KERNEL.format(
        name=name, consts=", ".join(_CONSTS),
        rec_args="rec_qp, rec_vp, rec_pp, rec_f, rec_v, rec_po" if record else "unused",
        state_tuple=state_tuple, state_load=", ".join(f"state[{k}]" for k in range(_N_STATE)),
        state_store=", ".join(f"state[{k}]" for k in range(_N_STATE)), n_state=_N_STATE,
        body=_indent(body, 2),
        store_p=_indent(_STORE_COV, 2), store_ll=_indent("out_ll[i] = ll" if loglik else "", 2),
        record_post=_indent(_RECORD_POST, 2) if record else "")
    return src, name


# One sample for Python control loops: the same step compiled by numba, with one array
# (one argument is the cheapest call) holding the state (the batch kernel's layout: both
# paths give the same bits), then the constants, then the outputs (TiltSample's fields).
_STEP_OUT = _N_STATE + len(_CONSTS)
_STEP_KERNEL = """
def tilt3d_step(buf, gx, gy, gz, ax, ay, az, dt):
    {state_tuple} = {state_load}
    {consts} = {consts_load}
{body}
{euler}
    {state_store} = {state_tuple}
    {out_store} = (pitch, roll, upx, upy, upz, qw, qx, qy, qz, bx * R2D, by * R2D, bz * R2D,
                   (p00 + p11 + (vs + 2.0 * tilt_floor)) * R2D * R2D, nis, 1.0 if rest_now else 0.0)
"""
_READY = _STATE.index("ready")
_step_fn = None


def _step_kernel():
    global _step_fn
    if _step_fn is None:
        import numba

        src = _STEP_KERNEL.format(
            state_tuple=", ".join(_STATE), state_load=", ".join(f"buf[{i}]" for i in range(_N_STATE)),
            consts=", ".join(_CONSTS), consts_load=", ".join(f"buf[{_N_STATE + i}]" for i in range(len(_CONSTS))),
            body=_indent(step_source(), 1), euler=_indent(_EULER, 1),
            state_store=", ".join(f"buf[{i}]" for i in range(_N_STATE)),
            out_store=", ".join(f"buf[{_STEP_OUT + i}]" for i in range(15)))
        _step_fn = numba.njit(cache=True, error_model="numpy")(_compile(src, "tilt3d_step"))
        _step_fn.source = src
    return _step_fn
_KERNELS: dict[tuple[bool, bool], object] = {}


def _kernel(record: bool = False, loglik: bool = False):
    """The numba batch loop (compiled on first use, cached on disk)."""
    key = (record, loglik)
    if key not in _KERNELS:
        import numba

        src, name = _kernel_source(record, loglik)
        fn = _compile(src, name)
        # IEEE division semantics: no zero-division checks in the loop (no step divides by zero)
        _KERNELS[key] = numba.njit(cache=True, error_model="numpy")(fn)
        _KERNELS[key].source = src
    return _KERNELS[key]


_EULER_LOOP = """
def euler_kernel(up, out):
    for i in range(up.shape[0]):
        upx = up[i, 0]
        upy = up[i, 1]
        upz = up[i, 2]
{euler}
        out[i, 0] = pitch
        out[i, 1] = roll
"""


def pitch_roll_deg(up: np.ndarray) -> np.ndarray:
    """(n, 2) pitch and roll [deg] (ZYX Euler angles) of (n, 3) up vectors in the sensor
    frame: pitch = atan2(-up_x, hypot(up_y, up_z)) in [-90, 90], roll = atan2(up_y, up_z)."""
    global _euler_kernel
    if _euler_kernel is None:
        import numba

        _euler_kernel = numba.njit(cache=True)(_compile(_EULER_LOOP.format(euler=_indent(_EULER, 2)),
                                                        "euler_kernel"))
    up = np.ascontiguousarray(up, dtype=float).reshape(-1, 3)
    out = np.empty((len(up), 2))
    _euler_kernel(up, out)
    return out


_euler_kernel = None


@dataclass
class TiltEstimates:
    """A run's estimates, one row per input sample (nan before the first valid
    accelerometer sample).

    t [s]; quat (n, 4): w x y z, sensor to earth (earth z up, heading free); up (n, 3):
    the unit vector pointing up in the sensor frame; pitch_roll (n, 2) [deg]; bias (n, 3)
    [deg/s]; tilt_cov (n, 3): the tilt error's covariance xx, xy, yy (earth frame)
    [rad^2]; bias_var (n, 3) [(rad/s)^2]; nis: of the accelerometer's direction; at_rest;
    cov_full: (n, 28) the upper triangle, row by row, of the 7x7 error covariance (rad,
    rad/s, m/s), from ``run(full_cov=True)`` and ``smooth``, else None (see :attr:`P`);
    tilt_extra: (n,) the tilt variance [rad^2] beyond the filter's covariance, from the
    errors it does not estimate (gyro_scale_std, acc_bias_mps2; in tilt_std);
    loglik: (n,) each sample's innovation log-likelihood (the accelerometer's direction,
    gated, and the rest measurements; 0 where none), from ``run(loglik=True)``, else None.
    """

    t: np.ndarray
    quat: np.ndarray
    up: np.ndarray
    bias: np.ndarray
    tilt_cov: np.ndarray
    bias_var: np.ndarray
    nis: np.ndarray
    at_rest: np.ndarray
    cov_full: np.ndarray | None = None
    loglik: np.ndarray | None = None
    tilt_extra: np.ndarray | None = None
    _pitch_roll: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def empty(cls, n: int) -> "TiltEstimates":
        return cls(np.empty(n), np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3)),
                   np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty(n, dtype=bool), tilt_extra=np.empty(n))

    def __len__(self) -> int:
        return len(self.t)

    @property
    def pitch_roll(self) -> np.ndarray:
        """(n, 2) pitch and roll [deg] from ``up`` (computed when first asked for)."""
        if self._pitch_roll is None or len(self._pitch_roll) != len(self):
            self._pitch_roll = pitch_roll_deg(self.up)
        return self._pitch_roll

    @property
    def pitch(self) -> np.ndarray:
        """[deg], in [-90, 90]"""
        return self.pitch_roll[:, 0]

    @property
    def roll(self) -> np.ndarray:
        """[deg], the full circle"""
        return self.pitch_roll[:, 1]

    @property
    def tilt_std(self) -> np.ndarray:
        """Expected RMS inclination error [deg]: the square root of the expected squared
        tilt-error angle, the tilt covariance's trace plus ``tilt_extra`` (the errors the
        filter does not estimate); NEES = error^2 / tilt_std^2 averages 1 when it is honest."""
        v = self.tilt_cov[:, 0] + self.tilt_cov[:, 2]
        if self.tilt_extra is not None:
            v = v + self.tilt_extra
        return np.sqrt(v) * _R2D

    @property
    def bias_std(self) -> np.ndarray:
        """(n, 3) standard deviation of the bias [deg/s]."""
        return np.sqrt(self.bias_var) * _R2D

    @property
    def P(self) -> np.ndarray:
        """The full (n, 7, 7) error covariance (needs ``cov_full``)."""
        if self.cov_full is None:
            raise ParameterError("no full covariance kept: use run(..., full_cov=True) or smooth()")
        out = np.empty((len(self), N_ERR, N_ERR))
        for k, (i, j) in enumerate(_PAIRS):
            out[:, i, j] = out[:, j, i] = self.cov_full[:, k]
        return out

    def columns(self) -> dict[str, np.ndarray]:
        """The estimates as named columns in the units of `tiltfusion filter --tilt2d`."""
        cols = {"t": self.t, "pitch": self.pitch, "roll": self.roll, "up_x": self.up[:, 0],
                "up_y": self.up[:, 1], "up_z": self.up[:, 2], "qw": self.quat[:, 0], "qx": self.quat[:, 1],
                "qy": self.quat[:, 2], "qz": self.quat[:, 3], "bias_x": self.bias[:, 0],
                "bias_y": self.bias[:, 1], "bias_z": self.bias[:, 2], "tilt_std": self.tilt_std}
        bs = self.bias_std
        cols.update({"bias_std_x": bs[:, 0], "bias_std_y": bs[:, 1], "bias_std_z": bs[:, 2],
                     "at_rest": self.at_rest.astype(float)})
        return cols


def _check_inputs(t, gyro, acc):
    t = np.ascontiguousarray(t, dtype=float)
    gyro = np.ascontiguousarray(gyro, dtype=float)
    acc = np.ascontiguousarray(acc, dtype=float)
    if not (t.ndim == 1 and gyro.shape == (len(t), 3) and acc.shape == (len(t), 3)):
        raise ParameterError(f"t must be (n,), gyro and acc (n, 3); got {t.shape}, {gyro.shape}, {acc.shape}")
    return t, gyro, acc


class Tilt3D:
    """Pitch, roll, the up vector and the gyro bias for any 3-D motion (module doc).

    >>> f = Tilt3D()
    >>> s = f.update(gx, gy, gz, ax, ay, az, dt)     # streaming: deg/s, m/s^2, s  # doctest: +SKIP
    >>> est = Tilt3D().run(t, gyro, acc)             # batch: (n,), (n, 3), (n, 3)  # doctest: +SKIP
    >>> est = Tilt3D().smooth(t, gyro, acc)          # offline: forward + RTS       # doctest: +SKIP

    The first sample with a valid accelerometer reading (finite, not zero) sets the tilt;
    rows with an invalid one are gyro-only predictions. ``update``'s ``dt`` of the first
    sample is ignored.
    """

    name = "tilt3d"

    def __init__(self, params: Tilt3DParams | None = None, **kwargs):
        if params is None:
            params = Tilt3DParams(**kwargs)
        elif kwargs:
            params = params.replace(**kwargs)
        self.params = params
        self._consts = params.constants()
        self.reset()

    def reset(self) -> None:
        """Back to the uninitialised state: the next valid accelerometer sample sets the tilt."""
        self._t_prev: float | None = None
        self._buf = buf = np.zeros(_STEP_OUT + 15)
        buf[0] = 1.0
        buf[_N_STATE:_STEP_OUT] = self._consts
        self._state = buf[:_N_STATE]
        outv = buf[_STEP_OUT:]
        step = _step_kernel()
        new = tuple.__new__

        # a closure over locals: the cheapest Python call around the compiled step
        def update(gx: float, gy: float, gz: float, ax: float, ay: float, az: float, dt: float) -> TiltSample:
            if not dt > 0.0 and buf[_READY] != 0.0:
                raise ParameterError(f"dt must be > 0 after the first sample, got {dt!r}")
            step(buf, gx, gy, gz, ax, ay, az, dt)
            o = outv.tolist()
            o[14] = o[14] != 0.0
            return new(TiltSample, o)

        update.__doc__ = Tilt3D.update.__doc__
        self.update = update

    def update(self, gx: float, gy: float, gz: float, ax: float, ay: float, az: float,
               dt: float) -> TiltSample:  # replaced in reset()
        """One sample: gyro [deg/s], accelerometer [m/s^2] (nan: none), step [s] (compiled:
        about two microseconds; the same bits as :meth:`run`)."""
        raise AssertionError("reset() binds the compiled step")  # pragma: no cover

    def _get_state(self) -> tuple:
        return tuple(self._state.tolist())

    def _set_state(self, st) -> None:
        self._state[:] = st

    @property
    def tilt_extra(self) -> float:
        """Current tilt variance beyond the covariance [rad^2] (TiltEstimates.tilt_extra)."""
        return float(self._state[_STATE.index("vs")]) + 2.0 * self._consts[_CONSTS.index("tilt_floor")]

    @property
    def P(self) -> np.ndarray:
        """Current 7x7 error covariance (rad, rad/s, m/s)."""
        st = self._get_state()
        out = np.empty((N_ERR, N_ERR))
        for k, (i, j) in enumerate(_PAIRS):
            out[i, j] = out[j, i] = st[9 + k]
        return out

    def run(self, t, gyro, acc, out: TiltEstimates | None = None, full_cov: bool = False,
            loglik: bool = False) -> TiltEstimates:
        """Filter a log: time stamps [s] (n,), gyro [deg/s] (n, 3), accelerometer [m/s^2]
        (n, 3). Continues from the current state (chunk after chunk gives the same as one
        call). ``out`` reuses the buffers of an earlier result of the same length;
        ``full_cov`` also keeps the whole 7x7 covariance (``cov_full``), ``loglik`` each
        sample's innovation log-likelihood (for tuning, tiltfusion.tuning.tune3d)."""
        t, gyro, acc = _check_inputs(t, gyro, acc)
        n = len(t)
        if out is None:
            out = TiltEstimates.empty(n)
        elif len(out) != n:
            raise ParameterError(f"out has {len(out)} rows, the input {n}")
        out.t = t
        if full_cov:
            rec = _records(n)
            self._run(t, gyro, acc, out, rec)
            out.cov_full = rec[-1]
        else:
            if loglik and (out.loglik is None or len(out.loglik) != n):
                out.loglik = np.empty(n)
            self._run(t, gyro, acc, out, None, loglik)
        return out

    def _run(self, t, gyro, acc, out, record, loglik=False):
        state = np.array(self._get_state() + (_NAN if self._t_prev is None else self._t_prev,), dtype=float)
        out._pitch_roll = None
        if out.tilt_extra is None or len(out.tilt_extra) != len(t):
            out.tilt_extra = np.empty(len(t))
        args = (t, gyro, acc, state, *self._consts, out.quat, out.up, out.bias, out.tilt_cov, out.tilt_extra,
                out.bias_var, out.nis, out.at_rest, out.loglik if loglik else out.nis)
        bad = _kernel(record is not None, loglik)(*args, *(record if record is not None else (0,)))
        if bad >= 0:
            before = t[bad - 1] if bad else self._t_prev
            raise ParameterError(f"time stamps must increase: t[{bad}] = {t[bad]!r} after {before!r}")
        self._set_state(tuple(float(v) for v in state[:_N_STATE]))
        if len(t):
            self._t_prev = float(t[-1])

    def smooth(self, t, gyro, acc) -> TiltEstimates:
        """Offline mode: the filter forwards from a fresh state, then a Rauch-Tung-Striebel
        pass backwards over the error state, so every estimate uses the whole log. Holds
        about 0.7 kB per sample."""
        t, gyro, acc = _check_inputs(t, gyro, acc)
        n = len(t)
        self.reset()
        out = TiltEstimates.empty(n)
        out.t = t
        rec = _records(n)
        self._run(t, gyro, acc, out, rec)
        out.cov_full = rec[-1]
        from .tilt3d_smoother import tilt3d_rts_backward

        tilt3d_rts_backward(out, *rec)
        return out


def _records(n: int) -> tuple[np.ndarray, ...]:
    """Buffers of the recording kernel: prior q, prior v, prior P, transition, posterior v, posterior P."""
    return (np.empty((n, 4)), np.empty((n, 2)), np.empty((n, len(_PAIRS))), np.empty((n, len(_F_OUT))),
            np.empty((n, 2)), np.empty((n, len(_PAIRS))))
