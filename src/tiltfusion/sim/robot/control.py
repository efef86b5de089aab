"""Balance controllers: what turns an estimate into motor voltages.

A controller is any object with ``reset()`` and ``__call__(obs) -> (v_left, v_right)``
(:class:`Controller`); it is called once per control period with an :class:`Observation`:
the estimator's tilt and tilt rate, the wheel encoders and the reference to follow. The
loop clips what it returns to the battery voltage. Two are built in, both acting on the
estimate (never on the truth):

* :class:`LQR`: a linear-quadratic regulator designed on the robot's linear model sampled
  at the control period (Bryson's rule sets the weights from the largest acceptable value
  of each state and of the voltage).
* :class:`CascadedPID`: the structure hobby robots use: an outer PI loop on wheel speed
  sets the target tilt, an inner PD loop on tilt sets the voltage; a PD loop on heading
  sets the voltage difference.

Both add the steady-state feedforward that holds the reference speed against back-EMF and
friction, and both can report the poles of their loop closed around the linear model
(``closed_loop_poles``); gains whose loop is unstable are refused with
:class:`~tiltfusion.errors.ParameterError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from tiltfusion.errors import ParameterError
from tiltfusion.estimators.base import check_fields
from .model import LinearModel, RobotModel, RobotParams

__all__ = ["Reference", "Observation", "Controller", "LQR", "LQRWeights", "CascadedPID", "PIDGains",
           "CONTROLLERS", "TUNINGS", "make_controller", "tunings_from_dict", "wheel_feedback", "check_stable"]

_DEG = math.pi / 180.0


class Reference(NamedTuple):
    """Where the robot should be: travel along its path [m] and speed [m/s], heading [rad]
    and turn rate [rad/s]. Tilt references are always 0."""

    travel_m: float = 0.0
    speed_mps: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0


class Observation(NamedTuple):
    """What a controller sees at one control instant.

    angle_deg, rate_dps:  the estimator's tilt and tilt rate.
    enc_left_rad, enc_right_rad: wheel angles relative to the body, counted by the encoders.
    enc_left_rate_rad_s, enc_right_rate_rad_s: encoder counts over the last period, as a rate.
    ref:                  the reference to follow.
    """

    t_s: float
    dt_s: float
    angle_deg: float
    rate_dps: float
    enc_left_rad: float
    enc_right_rad: float
    enc_left_rate_rad_s: float
    enc_right_rate_rad_s: float
    ref: Reference


@runtime_checkable
class Controller(Protocol):
    name: str

    def reset(self) -> None: ...

    def __call__(self, obs: Observation) -> tuple[float, float]: ...


def wheel_feedback(obs: Observation, robot: RobotParams) -> tuple[float, float, float, float, float, float]:
    """The state (phi, theta, psi, dphi, dtheta, dpsi) a controller can form from an observation.

    The encoders count wheel against body, so the mean wheel angle over the floor is the
    encoder mean plus the estimated tilt; heading comes from the encoder difference."""
    th = obs.angle_deg * _DEG
    dth = obs.rate_dps * _DEG
    k = robot.wheel_radius_m / robot.track_width_m
    phi = 0.5 * (obs.enc_left_rad + obs.enc_right_rad) + th
    dphi = 0.5 * (obs.enc_left_rate_rad_s + obs.enc_right_rate_rad_s) + dth
    psi = k * (obs.enc_right_rad - obs.enc_left_rad)
    dpsi = k * (obs.enc_right_rate_rad_s - obs.enc_left_rate_rad_s)
    return phi, th, psi, dphi, dth, dpsi


def _feedforward(model: RobotModel, ref: Reference) -> tuple[float, float]:
    """Voltages that hold the reference wheel speeds at upright rest against back-EMF and friction."""
    if model.c_v == 0:
        return 0.0, 0.0
    w = ref.speed_mps / model.r
    dw = model.k * ref.yaw_rate_rad_s
    g = (model.c_w + model.b_w) / model.c_v
    return g * (w - dw), g * (w + dw)


def check_stable(poles: np.ndarray, what: str) -> None:
    """Refuse a controller whose loop around the linear model is not stable."""
    rho = float(np.max(np.abs(poles)))
    if not rho < 1.0 - 1e-9:
        raise ParameterError(f"unstable controller gains: {what} closed around the robot's linear model has a pole "
                             f"of magnitude {rho:.3f} (all must be inside the unit circle)")


def _check_all(params, what: str, positive: bool) -> None:
    """Every field of a gains dataclass a finite number (check_fields: not a flag, not nan),
    > 0 if ``positive`` else >= 0; the ParameterError names ``what`` and the field."""
    check_fields(params)
    for f in fields(params):
        v = getattr(params, f.name)
        if not (math.isfinite(v) and (v > 0 if positive else v >= 0)):
            rule = "a positive number" if positive else "a number >= 0"
            raise ParameterError(f"{what} {f.name} must be {rule}, got {v!r}")


# ---------------------------------------------------------------------------------------- LQR

@dataclass(frozen=True)
class LQRWeights:
    """Bryson's rule: the largest acceptable value of each state and of each motor voltage;
    the weight of each is one over its square.

    The tilt rate is held tight on purpose: it keeps the response to a push within the
    CRS03 gyro's 100 deg/s range, beyond which every gyro-based estimate loses track
    (with 60 deg/s the Kalman-fused robot survives pushes of 0.75 N s instead of 1.2).
    """

    travel_m: float = 0.25
    tilt_deg: float = 3.0
    yaw_deg: float = 10.0
    speed_mps: float = 1.0
    tilt_rate_dps: float = 20.0
    yaw_rate_dps: float = 90.0
    voltage_v: float = 4.0

    def __post_init__(self):
        _check_all(self, "LQR weight", positive=True)

    def matrices(self, robot: RobotParams) -> tuple[np.ndarray, np.ndarray]:
        r = robot.wheel_radius_m
        worst = [self.travel_m / r, self.tilt_deg * _DEG, self.yaw_deg * _DEG,
                 self.speed_mps / r, self.tilt_rate_dps * _DEG, self.yaw_rate_dps * _DEG]
        Q = np.diag([1.0 / w ** 2 for w in worst])
        R = np.eye(2) / self.voltage_v ** 2
        return Q, R


class LQR:
    """Discrete LQR on x = (phi, theta, psi, dphi, dtheta, dpsi), u = (V_left, V_right).

    Give ``weights`` (Bryson's rule, :class:`LQRWeights`), or ``Q`` and ``R`` matrices, or
    the gain matrix ``K`` (2 x 6) itself; u = ff - K (x - x_ref). The design model is the
    robot's linearisation sampled every ``ts_s`` with a zero-order hold.
    """

    name = "lqr"

    def __init__(self, robot: RobotParams | None = None, ts_s: float = 0.02, weights: LQRWeights | None = None,
                 Q=None, R=None, K=None):
        from scipy.linalg import solve_discrete_are

        self.robot = robot if robot is not None else RobotParams()
        if not (ts_s > 0 and math.isfinite(ts_s)):
            raise ParameterError(f"control period must be a positive number of seconds, got {ts_s!r}")
        self.model = RobotModel(self.robot)
        self.linear: LinearModel = self.model.linearise(ts_s)
        Ad, Bd = self.linear.Ad, self.linear.Bd
        #: the Bryson weights the gains come from (None when Q, R or K were given)
        self.weights = None if (K is not None or Q is not None or R is not None) else (weights or LQRWeights())
        if K is not None:
            K = np.asarray(K, dtype=float)
            if K.shape != (2, 6) or not np.all(np.isfinite(K)):
                raise ParameterError(f"LQR gain K must be a finite 2 x 6 matrix, got shape {K.shape}")
        else:
            if Q is None and R is None:
                Q, R = self.weights.matrices(self.robot)
            elif Q is None or R is None:
                raise ParameterError("give both Q and R (or neither)")
            Q = np.asarray(Q, dtype=float)
            R = np.asarray(R, dtype=float)
            if Q.shape != (6, 6) or R.shape != (2, 2):
                raise ParameterError(f"LQR needs Q 6 x 6 and R 2 x 2, got {Q.shape} and {R.shape}")
            if not (np.allclose(Q, Q.T) and np.min(np.linalg.eigvalsh(Q)) >= -1e-12):
                raise ParameterError("LQR Q must be symmetric positive semi-definite")
            if not (np.allclose(R, R.T) and np.min(np.linalg.eigvalsh(R)) > 0):
                raise ParameterError("LQR R must be symmetric positive definite")
            try:
                P = solve_discrete_are(Ad, Bd, Q, R)
            except (np.linalg.LinAlgError, ValueError) as e:
                raise ParameterError(f"LQR design failed for these weights: {e}") from None
            K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        self.K = K
        check_stable(self.closed_loop_poles(), "LQR")
        self._rows = tuple(tuple(float(v) for v in row) for row in K)

    def closed_loop_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.linear.Ad - self.linear.Bd @ self.K)

    def reset(self) -> None:
        pass

    def __call__(self, obs: Observation) -> tuple[float, float]:
        x = wheel_feedback(obs, self.robot)
        ref = obs.ref
        r = self.model.r
        xr = (ref.travel_m / r, 0.0, ref.yaw_rad, ref.speed_mps / r, 0.0, ref.yaw_rate_rad_s)
        e = [a - b for a, b in zip(x, xr)]
        ffl, ffr = _feedforward(self.model, ref)
        kl, kr = self._rows
        return (ffl - sum(k * v for k, v in zip(kl, e)), ffr - sum(k * v for k, v in zip(kr, e)))


# ---------------------------------------------------------------------------------------- PID

@dataclass(frozen=True)
class PIDGains:
    """Gains of :class:`CascadedPID`, in the units hobby firmware uses.

    tilt_kp_v_per_deg, tilt_kd_v_per_dps:  inner loop, voltage per degree of tilt error and
        per deg/s of tilt rate.
    speed_kp_deg_per_mps, speed_ki_deg_per_m:  outer loop, target tilt per m/s of speed
        error and per metre of its integral (the travel error).
    yaw_kp_v_per_rad, yaw_kd_v_per_rad_s:  heading loop, voltage difference between the wheels.
    max_target_tilt_deg:  the outer loop's output is clipped here (and its integral held).
    """

    tilt_kp_v_per_deg: float = 1.0
    tilt_kd_v_per_dps: float = 0.08
    speed_kp_deg_per_mps: float = 25.0
    speed_ki_deg_per_m: float = 8.0
    yaw_kp_v_per_rad: float = 4.0
    yaw_kd_v_per_rad_s: float = 0.4
    max_target_tilt_deg: float = 15.0

    def __post_init__(self):
        _check_all(self, "PID gain", positive=False)
        if self.max_target_tilt_deg <= 0:
            raise ParameterError("PID max_target_tilt_deg must be > 0")


class CascadedPID:
    """Outer speed PI -> target tilt -> inner tilt PD -> voltage; heading PD -> voltage difference.

        target = -(kp_v (v - v_ref) + ki_v * integral(v - v_ref))     (clipped)
        V      = kp (angle - target) + kd rate + feedforward
        dV     = kp_y (psi_ref - psi) + kd_y (psi_rate_ref - psi_rate)
        V_left = V - dV,  V_right = V + dV
    """

    name = "pid"

    def __init__(self, robot: RobotParams | None = None, ts_s: float = 0.02, gains: PIDGains | None = None):
        self.robot = robot if robot is not None else RobotParams()
        if not (ts_s > 0 and math.isfinite(ts_s)):
            raise ParameterError(f"control period must be a positive number of seconds, got {ts_s!r}")
        self.gains = gains if gains is not None else PIDGains()
        self.ts_s = float(ts_s)
        self.model = RobotModel(self.robot)
        self.linear = self.model.linearise(ts_s)
        check_stable(self.closed_loop_poles(), "cascaded PID")
        self.reset()

    def reset(self) -> None:
        self._integral_m = 0.0

    def _gain_matrix(self) -> np.ndarray:
        """u = G (x, integral) for the linear analysis; rows V_left, V_right."""
        g = self.gains
        r = self.robot.wheel_radius_m
        kp = g.tilt_kp_v_per_deg / _DEG
        kd = g.tilt_kd_v_per_dps / _DEG
        kv = g.speed_kp_deg_per_mps * _DEG
        ki = g.speed_ki_deg_per_m * _DEG
        common = np.array([0.0, kp, 0.0, kp * kv * r, kd, 0.0, kp * ki])
        diff = np.array([0.0, 0.0, -g.yaw_kp_v_per_rad, 0.0, 0.0, -g.yaw_kd_v_per_rad_s, 0.0])
        return np.vstack([common - diff, common + diff])

    def closed_loop_poles(self) -> np.ndarray:
        """Poles of the loop on (theta, psi, dphi, dtheta, dpsi, integral). The wheel angle
        phi is left out: the PID does not feed it back (its integral of the speed error
        plays that part) and nothing depends on it, so it is a pole at 1 that says nothing."""
        Ad, Bd, ts = self.linear.Ad, self.linear.Bd, self.ts_s
        G = self._gain_matrix()
        A = np.zeros((7, 7))
        A[:6, :6] = Ad + Bd @ G[:, :6]
        A[:6, 6] = Bd @ G[:, 6]
        A[6, 3] = ts * self.robot.wheel_radius_m  # integral_{k+1} = integral_k + ts * speed_k
        A[6, 6] = 1.0
        keep = [1, 2, 3, 4, 5, 6]
        return np.linalg.eigvals(A[np.ix_(keep, keep)])

    def __call__(self, obs: Observation) -> tuple[float, float]:
        g = self.gains
        phi, th, psi, dphi, dth, dpsi = wheel_feedback(obs, self.robot)
        ref = obs.ref
        r = self.robot.wheel_radius_m
        speed_err = r * dphi - ref.speed_mps
        target = -(g.speed_kp_deg_per_mps * speed_err + g.speed_ki_deg_per_m * self._integral_m)
        limit = g.max_target_tilt_deg
        if -limit < target < limit:
            self._integral_m += obs.dt_s * speed_err  # held while the output is clipped (anti-windup)
        target = min(max(target, -limit), limit)
        v = g.tilt_kp_v_per_deg * (obs.angle_deg - target) + g.tilt_kd_v_per_dps * obs.rate_dps
        dv = g.yaw_kp_v_per_rad * (ref.yaw_rad - psi) + g.yaw_kd_v_per_rad_s * (ref.yaw_rate_rad_s - dpsi)
        ffl, ffr = _feedforward(self.model, ref)
        return ffl + v - dv, ffr + v + dv


CONTROLLERS = {"lqr": LQR, "pid": CascadedPID}
#: the settings of each built-in controller, as kept in a robot file's [lqr] and [pid] tables
TUNINGS = {"lqr": LQRWeights, "pid": PIDGains}


def make_controller(name: str, robot: RobotParams, ts_s: float,
                    tuning: LQRWeights | PIDGains | None = None) -> Controller:
    """A built-in controller by name, with its default tuning or the one given."""
    if name not in CONTROLLERS:
        raise ParameterError(f"unknown controller '{name}' (known: {', '.join(CONTROLLERS)})")
    if tuning is not None and not isinstance(tuning, TUNINGS[name]):
        raise ParameterError(f"controller '{name}' takes a {TUNINGS[name].__name__}, got {type(tuning).__name__}")
    if name == "lqr":
        return LQR(robot, ts_s, weights=tuning)
    return CascadedPID(robot, ts_s, gains=tuning)


def tunings_from_dict(data: dict, file: str | None = None) -> dict[str, LQRWeights | PIDGains]:
    """The [lqr] and [pid] tables of a parsed robot file (either may be missing; missing
    keys take the defaults). Unknown keys and non-numbers are refused, naming the file."""
    from tiltfusion.errors import InputError

    out: dict[str, LQRWeights | PIDGains] = {}
    for name, cls in TUNINGS.items():
        table = data.get(name)
        if table is None:
            continue
        if not isinstance(table, dict):
            raise InputError(file, f"[{name}] must be a table")
        known = {f.name for f in fields(cls)}
        for key, value in table.items():
            if key not in known:
                raise InputError(file, f"unknown key '{key}' in [{name}] (known: {', '.join(sorted(known))})")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(file, f"[{name}] {key} = {value!r} is not a number")
        try:
            out[name] = cls(**{k: float(v) for k, v in table.items()})
        except ParameterError as e:
            raise InputError(file, str(e)) from None
    return out
