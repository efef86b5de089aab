"""The closed loop: truth -> sensors -> estimator -> controller -> motors -> robot.

Every control period Ts (the sensor profile's ADC period, 0.02 s for the paper's robot):

1. the ADC samples the gyro and the inclinometer (:class:`~.sensing.SensorStepper`) and the
   encoders count the wheels;
2. the estimator's streaming ``update(gyro, incl, dt)`` gives the tilt and tilt rate;
3. the controller turns estimate, encoders and reference into two motor voltages, which
   the driver clips to the battery voltage and holds for the period;
4. the robot's nonlinear equations are integrated over the period with ``substeps`` RK4
   steps, the push (if any) acting on the body, the sensors' analog parts following.

A robot whose tilt reaches ``fall_tilt_deg`` has fallen: the run stops there and the
metrics say so; falling is a result, never an error.

Scenarios (:data:`SCENARIOS`) are data: pushes, speed changes, turns, inclinometer
dropouts, and how long the gyro has been on (its warm-up drift, the paper's eq. (2)).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from tiltfusion.errors import ParameterError
from tiltfusion.registry import Registry
from tiltfusion.estimators import Complementary, Estimator, KalmanParams, TiltKalman, make_estimator
from tiltfusion.sensors.models import SensorProfile, get_profile
from .control import Controller, Observation, Reference, make_controller
from .model import RobotModel, RobotParams, get_robot
from .imu import get_imu, is_imu_name
from .loop_parts import COLUMNS, Encoders, command
from .sensing import SensorStepper

__all__ = ["Push", "SpeedChange", "Turn", "BalanceScenario", "SCENARIOS", "DEFAULT_SCENARIOS", "DEFAULT_IMU_SCENARIOS", "get_balance_scenario", "SimConfig",
           "BalanceRun", "simulate_balance", "measure_run", "describe", "outcome", "DRIFT_LIMIT_M",
           "balance_estimator", "BALANCE_ESTIMATORS", "kalman_for_balance", "METRIC_DEFINITIONS"]

_DEG = math.pi / 180.0
#: a robot that strays further than this from its reference has run off [m]
DRIFT_LIMIT_M = 2.0


def _raised_cosine(t: float, t0: float, d: float) -> tuple[float, float]:
    """Progress 0 -> 1 of a raised-cosine move over [t0, t0 + d], and its time integral."""
    if t <= t0:
        return 0.0, 0.0
    if t >= t0 + d:
        return 1.0, t - t0 - 0.5 * d
    u = (t - t0) / d
    return 0.5 * (1.0 - math.cos(math.pi * u)), 0.5 * (t - t0) - d / (2 * math.pi) * math.sin(math.pi * u)


@dataclass(frozen=True)
class Push:
    """A horizontal push on the body at its centre of mass: ``impulse_ns`` [N s] spread
    evenly over ``duration_s`` from ``t_s``; positive pushes the robot forward."""

    t_s: float
    impulse_ns: float
    duration_s: float = 0.1


@dataclass(frozen=True)
class SpeedChange:
    """The reference speed changes by ``delta_mps`` over ``duration_s`` from ``t_s`` (raised cosine)."""

    t_s: float
    duration_s: float
    delta_mps: float


@dataclass(frozen=True)
class Turn:
    """The reference heading changes by ``delta_deg`` over ``duration_s`` from ``t_s`` (raised cosine)."""

    t_s: float
    duration_s: float
    delta_deg: float


@dataclass(frozen=True)
class BalanceScenario:
    """What happens to the robot in one run.

    gyro_on_s:       how long the gyro has been powered at t = 0 [s]. 600 s: warmed up,
                     its drift settled at C1 + C2; 0: a cold start, the drift still rising
                     from C2 (the paper's eq. (2)).
    incl_dropouts:   (start_s, end_s) intervals in which the inclinometer gives no reading.
    tilt0_deg:       tilt at release, t = 0 (the robot starts at rest).
    slope_deg:       the floor rises by this much ahead (no turns on a slope).
    """

    name: str
    description: str
    duration_s: float
    pushes: tuple[Push, ...] = ()
    speed_changes: tuple[SpeedChange, ...] = ()
    turns: tuple[Turn, ...] = ()
    incl_dropouts: tuple[tuple[float, float], ...] = ()
    gyro_on_s: float = 600.0
    tilt0_deg: float = 0.0
    slope_deg: float = 0.0

    def __post_init__(self):
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ParameterError(f"scenario duration must be a positive number of seconds, got {self.duration_s!r}")
        if not (self.gyro_on_s >= 0):
            raise ParameterError(f"scenario gyro_on_s must be >= 0, got {self.gyro_on_s!r}")
        for p in self.pushes:
            if not (p.duration_s > 0 and math.isfinite(p.impulse_ns)):
                raise ParameterError(f"a push needs a duration > 0 and a finite impulse, got {p}")
        for s in self.speed_changes + self.turns:
            if not s.duration_s > 0:
                raise ParameterError(f"a speed change or turn needs a duration > 0, got {s}")
        if not (math.isfinite(self.slope_deg) and abs(self.slope_deg) < 30.0):
            raise ParameterError(f"scenario slope_deg must be within 30 deg, got {self.slope_deg!r}")
        if self.slope_deg and self.turns:
            raise ParameterError("a scenario on a slope cannot turn (the model's slope lies along the start heading)")

    def reference(self, t: float) -> Reference:
        speed = travel = 0.0
        for c in self.speed_changes:
            u, iu = _raised_cosine(t, c.t_s, c.duration_s)
            speed += c.delta_mps * u
            travel += c.delta_mps * iu
        yaw = yaw_rate = 0.0
        for c in self.turns:
            u, _ = _raised_cosine(t, c.t_s, c.duration_s)
            yaw += c.delta_deg * _DEG * u
            if c.t_s < t < c.t_s + c.duration_s:
                yaw_rate += c.delta_deg * _DEG * 0.5 * math.pi / c.duration_s * math.sin(
                    math.pi * (t - c.t_s) / c.duration_s)
        return Reference(travel, speed, yaw, yaw_rate)

    def push_force(self, t: float) -> float:
        f = 0.0
        for p in self.pushes:
            if p.t_s <= t < p.t_s + p.duration_s:
                f += p.impulse_ns / p.duration_s
        return f

    def incl_available(self, t: float) -> bool:
        return not any(a <= t < b for a, b in self.incl_dropouts)


def _push_series(start_s: float, every_s: float, impulses_ns: tuple[float, ...]) -> tuple[Push, ...]:
    return tuple(Push(start_s + i * every_s, j * (1 if i % 2 == 0 else -1)) for i, j in enumerate(impulses_ns))


#: the built-in scenarios; ``tiltfusion balance`` runs them all by default
SCENARIOS: Registry = Registry("scenario", {s.name: s for s in (
    BalanceScenario("stand", "stand still for 60 s (gyro warmed up)", 60.0),
    BalanceScenario("push", "pushes of growing size, forward and back in turn, every 4 s", 36.0,
                    pushes=_push_series(3.0, 4.0, (0.15, 0.3, 0.45, 0.6, 0.75, 0.9, 1.05, 1.2))),
    BalanceScenario("drive", "drive forward at 0.5 m/s, turn 90 deg on the way, stop", 30.0,
                    speed_changes=(SpeedChange(3.0, 2.0, 0.5), SpeedChange(16.0, 2.0, -0.5)),
                    turns=(Turn(8.0, 3.0, 90.0),)),
    BalanceScenario("stop", "drive to 1 m/s, then a hard stop within 0.6 s", 16.0,
                    speed_changes=(SpeedChange(2.0, 2.5, 1.0), SpeedChange(8.0, 0.6, -1.0))),
    BalanceScenario("slope", "on a 6 deg slope: stand, drive up it at 0.5 m/s, stop, roll back down to the start",
                    24.0, speed_changes=(SpeedChange(3.0, 1.5, 0.5), SpeedChange(8.0, 1.0, -0.5),
                                         SpeedChange(12.0, 1.5, -0.5), SpeedChange(17.0, 1.0, 0.5)),
                    slope_deg=6.0),
    BalanceScenario("dropout", "stand; the inclinometer gives no reading from 14 s to 16 s", 30.0,
                    incl_dropouts=((14.0, 16.0),)),
    BalanceScenario("warmup", "stand from a cold start: the gyro drift rises as it warms up (paper eq. 2)", 60.0,
                    gyro_on_s=0.0),
)})


#: what `tiltfusion balance` runs by default with the paper's sensors (the paper's point)
DEFAULT_SCENARIOS = ("stand", "push", "drive", "dropout", "warmup")
#: ... and with a MEMS IMU: the scenarios that accelerate hard (issue 14)
DEFAULT_IMU_SCENARIOS = ("stand", "push", "drive", "stop", "slope")


def get_balance_scenario(name: str | BalanceScenario) -> BalanceScenario:
    return name if isinstance(name, BalanceScenario) else SCENARIOS[name]


@dataclass(frozen=True)
class SimConfig:
    """How the loop is simulated.

    substeps:       RK4 steps per control period (10: 2 ms steps at Ts = 0.02 s; the
                    fastest mode of the default robot is 26 1/s, so RK4 is far inside
                    its accuracy and stability limits).
    fall_tilt_deg:  a tilt this large counts as fallen (no controller brings the default
                    robot back from there within its motors' torque, and the
                    inclinometer's range ends at 45 deg).
    incl_senses_acceleration: the inclinometer feels the body's acceleration as well as
                    gravity, as a real gravity-sensing inclinometer does (see
                    :mod:`.sensing`); False gives it the pure-angle model of ``measure``.
    """

    substeps: int = 10
    fall_tilt_deg: float = 45.0
    incl_senses_acceleration: bool = True
    # RK4 step bound with a MEMS IMU (its period is the control period): one 5 ms step at
    # 200 Hz (fastest mode 26 1/s; against 0.5 ms steps the push scenario's tilt differs by 0.06 deg at most)
    max_substep_s: float = 0.005

    def __post_init__(self):
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ParameterError(f"substeps must be a whole number >= 1, got {self.substeps!r}")
        if not (0 < self.fall_tilt_deg <= 90):
            raise ParameterError(f"fall_tilt_deg must be in (0, 90], got {self.fall_tilt_deg!r}")
        if not (0 < self.max_substep_s <= 0.02):
            raise ParameterError(f"max_substep_s must be in (0, 0.02] s, got {self.max_substep_s!r}")


# ------------------------------------------------------------------------------ estimators

def kalman_for_balance(profile: SensorProfile) -> KalmanParams:
    """The Kalman tuning the balance runs use: the paper's filter as it is,
    ``KalmanParams.paper(gyro)``: eq. (7) with the gyro's drift model (T, C1, C2) and
    b(0) = C2, Q and R as tuned on the paper's static and dynamic tests. It is not
    told whether the gyro is warm; see docs/robot.md."""
    return KalmanParams.paper(profile.gyro)


#: estimator names for balance runs, and how each is built for a sensor profile
BALANCE_ESTIMATORS: Registry = Registry("estimator", {
    "kalman": lambda prof: TiltKalman(kalman_for_balance(prof)),
    "complementary": lambda prof: Complementary(tau_s=0.5),
    "inclinometer": lambda prof: make_estimator("inclinometer"),
    "gyro": lambda prof: make_estimator("gyro"),
})


def balance_estimator(name: str, profile: SensorProfile) -> Estimator:
    return BALANCE_ESTIMATORS[name](profile)


# ------------------------------------------------------------------------------ the loop

@dataclass
class BalanceRun:
    """One closed-loop run, sampled every control period up to the end or the fall.

    t [s]; tilt_deg, tilt_rate_dps: the truth; est_angle_deg, est_rate_dps: the
    estimator's; gyro_dps, incl_deg: the sensor readings (incl nan when missing);
    v_left, v_right [V] applied; travel_m, travel_ref_m: wheel travel along the path and
    its reference; wheel_rad: mean wheel angle (for drawing); yaw_deg; x_m, y_m: the axle
    on the floor; push_n: the push acting over the next period.
    """

    scenario: BalanceScenario
    estimator: str
    controller: str
    robot: RobotParams
    ts_s: float
    t: np.ndarray
    tilt_deg: np.ndarray
    tilt_rate_dps: np.ndarray
    est_angle_deg: np.ndarray
    est_rate_dps: np.ndarray
    gyro_dps: np.ndarray
    incl_deg: np.ndarray
    v_left: np.ndarray
    v_right: np.ndarray
    travel_m: np.ndarray
    travel_ref_m: np.ndarray
    wheel_rad: np.ndarray
    yaw_deg: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    push_n: np.ndarray
    fell_at_s: float | None
    wall_s: float
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def survived(self) -> bool:
        return self.fell_at_s is None


def _resolve_estimator(estimator, profile: SensorProfile) -> tuple[str, Estimator]:
    if isinstance(estimator, str):
        return estimator, balance_estimator(estimator, profile)
    if isinstance(estimator, Estimator):
        estimator.reset()
        return getattr(estimator, "name", type(estimator).__name__), estimator
    if callable(estimator):
        est = estimator()
        if not hasattr(est, "update"):
            raise ParameterError("an estimator factory must return an object with update(gyro, incl, dt)")
        return getattr(est, "name", type(est).__name__), est
    if hasattr(estimator, "update"):
        if hasattr(estimator, "reset"):
            estimator.reset()
        return getattr(estimator, "name", type(estimator).__name__), estimator
    raise ParameterError(f"estimator must be a name, an Estimator or a factory, got {estimator!r}")


def _resolve_controller(controller, rp: RobotParams, ts: float):
    if isinstance(controller, str):
        ctrl = make_controller(controller, rp, ts)
    elif callable(controller) and hasattr(controller, "reset"):
        ctrl = controller
        ctrl.reset()
    else:
        raise ParameterError(f"controller must be 'lqr', 'pid' or an object with reset() and __call__(obs), "
                             f"got {controller!r}")
    return ctrl, getattr(ctrl, "name", type(ctrl).__name__)


def _simulate_on_imu(sc: BalanceScenario, estimator, controller, rp: RobotParams, imu, seed: int,
                     cfg: SimConfig) -> "BalanceRun":
    """simulate_balance with a MEMS IMU (:mod:`.imu_loop`)."""
    from .imu_loop import imu_estimator, simulate_imu_loop

    est_name, est = imu_estimator(estimator, imu, rp)
    if isinstance(controller, str) and controller not in ("lqr", "pid"):
        raise ParameterError(f"unknown controller '{controller}' (known: lqr, pid)")
    ctrl, ctrl_name = _resolve_controller(controller, rp, imu.ts_s)
    a = simulate_imu_loop(sc, est_name, est, ctrl, ctrl_name, rp, imu, seed, cfg,
                          RobotModel(rp, slope_deg=sc.slope_deg))
    return _measured_run(sc, est_name, ctrl_name, rp, a["ts"], a, a["fell_at"], a["wall"])


def simulate_balance(scenario: str | BalanceScenario = "stand", estimator: str | Estimator | Callable = "kalman",
                     controller: str | Controller = "lqr", robot: str | RobotParams = "small",
                     sensors: str | SensorProfile = "paper", seed: int = 0,
                     config: SimConfig | None = None) -> BalanceRun:
    """Run one scenario in closed loop and measure it (see :data:`METRIC_DEFINITIONS`).

    estimator:   a name (:data:`BALANCE_ESTIMATORS`), an :class:`~tiltfusion.Estimator`
                 (it is reset first) or a function that returns a fresh one.
    controller:  ``"lqr"``, ``"pid"`` or any object with ``reset()`` and
                 ``__call__(Observation) -> (v_left, v_right)``.
    robot, sensors: presets by name, TOML files, or the objects themselves.
    seed:        seeds the sensor noise; each sample draws the same numbers whatever the
                 robot does, so every estimator meets the same noise.
    """
    sc = get_balance_scenario(scenario)
    rp = get_robot(robot)
    cfg = config if config is not None else SimConfig()
    if is_imu_name(sensors):
        return _simulate_on_imu(sc, estimator, controller, rp, get_imu(sensors), seed, cfg)
    prof = sensors if isinstance(sensors, SensorProfile) else get_profile(sensors)
    ts = prof.adc.ts_s
    if isinstance(estimator, str) and estimator == "model-aided":  # the encoders' too (paper_aided)
        from .paper_aided import PaperModelAided, paper_model_aided

        estimator = PaperModelAided(paper_model_aided(prof, rp, kalman_for_balance(prof)))
    est_name, est = _resolve_estimator(estimator, prof)
    ctrl, ctrl_name = _resolve_controller(controller, rp, ts)

    model = RobotModel(rp, slope_deg=sc.slope_deg)
    slope = model.slope
    n_sub = cfg.substeps
    h = ts / n_sub
    rng = np.random.default_rng(seed)
    th0 = sc.tilt0_deg * _DEG
    s = (0.0, th0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    sens = SensorStepper(prof, h, rng, gyro_on_s=sc.gyro_on_s, angle0_deg=sc.tilt0_deg, rate0_dps=0.0,
                         gravity_mps2=rp.gravity_mps2)
    n_steps = int(round(sc.duration_s / ts))
    encoders = Encoders(rp.encoder_counts_per_rev, model.k, ts)
    vmax = rp.battery_voltage_v
    fall = cfg.fall_tilt_deg * _DEG
    r = rp.wheel_radius_m
    hs = rp.sensor_height_m
    accel_on = cfg.incl_senses_acceleration
    update = est.update
    with_encoder = getattr(est, "update_with_encoder", None)  # model-aided: the encoders too
    rk4 = model.rk4_step
    advance = sens.advance
    rad2deg = 180.0 / math.pi

    cols = {k: [] for k in COLUMNS}
    c_t, c_tilt, c_rate, c_est, c_estr = cols["t"], cols["tilt"], cols["rate"], cols["est"], cols["est_rate"]
    c_gyro, c_incl, c_vl, c_vr = cols["gyro"], cols["incl"], cols["vl"], cols["vr"]
    c_trav, c_tref, c_wheel, c_yaw, c_x, c_y, c_push = (cols["travel"], cols["travel_ref"], cols["wheel"],
                                                        cols["yaw"], cols["x"], cols["y"], cols["push"])
    fell_at = None
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        t = k * ts
        phi, th, psi, dphi, dth, dpsi, X, Y = s
        if abs(th) >= fall:
            fell_at = t
        # --- sense
        avail = sc.incl_available(t)
        gyro, incl = sens.sample(avail)
        enc_l, enc_r, rate_l, rate_r = encoders.read(phi, psi, th)
        # --- estimate and control
        if with_encoder is None:
            e = update(gyro, incl, 0.0 if k == 0 else ts)
        else:
            e = with_encoder(gyro, incl, 0.5 * (enc_l + enc_r), 0.0 if k == 0 else ts)
        ref = sc.reference(t)
        vl, vr = command(ctrl, Observation(t, 0.0 if k == 0 else ts, float(e[0]), float(e[1]), enc_l, enc_r,
                                           rate_l, rate_r, ref), ctrl_name, vmax)
        push = sc.push_force(t + 0.5 * h)
        c_t.append(t)
        c_tilt.append(th * rad2deg)
        c_rate.append(dth * rad2deg)
        c_est.append(e[0])
        c_estr.append(e[1])
        c_gyro.append(gyro)
        c_incl.append(math.nan if incl is None else incl)
        c_vl.append(vl)
        c_vr.append(vr)
        c_trav.append(r * phi)
        c_tref.append(ref.travel_m)
        c_wheel.append(phi)
        c_yaw.append(psi * rad2deg)
        c_x.append(X)
        c_y.append(Y)
        c_push.append(push)
        if fell_at is not None or k == n_steps:
            break
        # --- the robot moves for one period
        for j in range(n_sub):
            tj = t + j * h
            if j:
                push = sc.push_force(tj + 0.5 * h)
            s_new = rk4(s, h, vl, vr, push)
            if accel_on:
                # mean accelerations over the sub-step, along the sensor's axis
                acc = (r * (s_new[3] - s[3]) * math.cos(s_new[1] + slope) + hs * (s_new[4] - s[4])) / h
            else:
                acc = 0.0
            s = s_new
            advance(tj + h, s[1] * rad2deg, s[4] * rad2deg, acc)
    wall = time.perf_counter() - wall0

    return _measured_run(sc, est_name, ctrl_name, rp, ts, {k: np.asarray(v, dtype=float) for k, v in cols.items()},
                         fell_at, wall)


def _measured_run(sc: BalanceScenario, est_name: str, ctrl_name: str, rp: RobotParams, ts: float,
                  a: dict[str, np.ndarray], fell_at: float | None, wall: float) -> BalanceRun:
    """The run of either loop from its :data:`~.loop_parts.COLUMNS`, with its metrics."""
    run = BalanceRun(scenario=sc, estimator=est_name, controller=ctrl_name, robot=rp, ts_s=ts, t=a["t"],
                     tilt_deg=a["tilt"], tilt_rate_dps=a["rate"], est_angle_deg=a["est"],
                     est_rate_dps=a["est_rate"], gyro_dps=a["gyro"], incl_deg=a["incl"], v_left=a["vl"],
                     v_right=a["vr"], travel_m=a["travel"], travel_ref_m=a["travel_ref"], wheel_rad=a["wheel"],
                     yaw_deg=a["yaw"], x_m=a["x"], y_m=a["y"], push_n=a["push"], fell_at_s=fell_at, wall_s=wall)
    run.metrics = measure_run(run)
    return run


# ------------------------------------------------------------------------------ metrics

#: what each metric in metrics.json and the table means
METRIC_DEFINITIONS: dict[str, str] = {
    "survived": "the true tilt stayed below the fall threshold (45 deg) for the whole scenario",
    "time_up_s": "time until the fall, or the scenario's length if the robot stayed up [s]",
    "fell_at_s": "time of the fall [s], null if the robot stayed up",
    "rms_tilt_deg": "RMS of the true tilt over the time up [deg] (includes the fall, if any)",
    "max_tilt_deg": "largest |true tilt| over the time up [deg]",
    "rms_tilt_error_deg": "RMS of estimated minus true tilt over the time up [deg]",
    "peak_tilt_error_deg": "largest |estimated minus true tilt| over the time up [deg]",
    "rms_wheel_travel_m": "RMS of the wheel travel from its reference (0 when standing) over the time up [m]",
    "max_wheel_travel_m": "largest |wheel travel - reference| over the time up [m]",
    "drifted_away": f"the robot ran off: its wheel travel strayed over {DRIFT_LIMIT_M:g} m from its reference",
    "peak_voltage_v": "largest |motor voltage| applied, after the driver's clip at the battery voltage [V]",
    "rms_voltage_v": "RMS of the motor voltages [V]",
    "saturated_pct": "share of control periods with a motor at the battery voltage [%]",
    "largest_push_survived_ns": "largest push impulse after which the robot was still up when the next push "
                                "came or the run ended [N s]; null without pushes, 0 if none was survived",
    "pushes_survived": "number of pushes survived in that sense",
    "wall_s": "wall-clock time of the simulation [s]",
    "realtime_factor": "simulated seconds per wall-clock second",
}


def measure_run(run: BalanceRun) -> dict[str, Any]:
    sc = run.scenario
    time_up = run.fell_at_s if run.fell_at_s is not None else sc.duration_s
    v = np.concatenate([run.v_left, run.v_right])
    travel_err = run.travel_m - run.travel_ref_m
    vmax = run.robot.battery_voltage_v
    sat = (np.abs(run.v_left) >= vmax - 1e-9) | (np.abs(run.v_right) >= vmax - 1e-9)
    m: dict[str, Any] = {
        "survived": run.fell_at_s is None,
        "time_up_s": round(float(time_up), 3),
        "fell_at_s": None if run.fell_at_s is None else round(float(run.fell_at_s), 3),
        "rms_tilt_deg": float(np.sqrt(np.mean(run.tilt_deg ** 2))),
        "max_tilt_deg": float(np.max(np.abs(run.tilt_deg))),
        "rms_tilt_error_deg": float(np.sqrt(np.mean((run.est_angle_deg - run.tilt_deg) ** 2))),
        "peak_tilt_error_deg": float(np.max(np.abs(run.est_angle_deg - run.tilt_deg))),
        "rms_wheel_travel_m": float(np.sqrt(np.mean(travel_err ** 2))),
        "max_wheel_travel_m": float(np.max(np.abs(travel_err))),
        "drifted_away": bool(np.max(np.abs(travel_err)) > DRIFT_LIMIT_M),
        "peak_voltage_v": float(np.max(np.abs(v))),
        "rms_voltage_v": float(np.sqrt(np.mean(v ** 2))),
        "saturated_pct": float(100.0 * np.mean(sat)),
        "largest_push_survived_ns": None,
        "pushes_survived": None,
        "wall_s": float(run.wall_s),
        "realtime_factor": float(run.t[-1] / run.wall_s) if run.wall_s > 0 else math.inf,
    }
    if sc.pushes:
        starts = [p.t_s for p in sc.pushes] + [sc.duration_s]
        ok = [p for p, nxt in zip(sc.pushes, starts[1:]) if run.fell_at_s is None or run.fell_at_s > nxt]
        m["largest_push_survived_ns"] = float(max((abs(p.impulse_ns) for p in ok), default=0.0))
        m["pushes_survived"] = len(ok)
    return m


def outcome(m: dict[str, Any]) -> str:
    """'stayed up', 'stayed up, ran off 21.9 m' or 'fell at 0.88 s', from a run's metrics."""
    if not m["survived"]:
        return f"fell at {m['fell_at_s']:.2f} s"
    if m["drifted_away"]:
        return f"stayed up, ran off {m['max_wheel_travel_m']:.1f} m"
    return "stayed up"


def describe(run: BalanceRun) -> str:
    """One line for progress output."""
    m = run.metrics
    up = outcome(m)
    return (f"{run.scenario.name}: {run.estimator} + {run.controller}: {up}, rms tilt {m['rms_tilt_deg']:.2f} deg, "
            f"rms travel {m['rms_wheel_travel_m']:.3f} m ({m['realtime_factor']:.0f}x real time)")

