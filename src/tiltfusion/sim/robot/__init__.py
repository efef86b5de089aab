"""The self-balancing robot in closed loop: where the fused tilt estimate earns its keep.

A two-wheeled inverted pendulum with DC motors (:mod:`.model`), the paper's sensors
sampled as the robot moves (:mod:`.sensing`), any tiltfusion estimator, a balance
controller (:mod:`.control`), scenarios and metrics (:mod:`.closedloop`), figures, a GIF and
the ``tiltfusion balance`` report (:mod:`.figures`, :mod:`.animate`, :mod:`.report`).

>>> from tiltfusion.sim.robot import simulate_balance, RobotParams
>>> run = simulate_balance("push", estimator="kalman", controller="lqr",
...                        robot=RobotParams(body_mass_kg=1.5), seed=1)   # doctest: +SKIP
>>> run.metrics["survived"], run.metrics["rms_tilt_deg"]                  # doctest: +SKIP
"""

from typing import TYPE_CHECKING

from tiltfusion.lazy import lazy_names

# imported on first use (PEP 562): `tiltfusion filter` reads a robot log's header without loading
# the whole simulation
_LAZY = {
    ".closedloop": ("BALANCE_ESTIMATORS", "METRIC_DEFINITIONS", "SCENARIOS", "BalanceRun", "BalanceScenario",
                    "Push", "SimConfig", "SpeedChange", "Turn", "balance_estimator", "get_balance_scenario",
                    "kalman_for_balance", "simulate_balance"),
    ".control": ("CONTROLLERS", "LQR", "CascadedPID", "Controller", "LQRWeights", "Observation", "PIDGains",
                 "Reference", "make_controller", "wheel_feedback"),
    ".model": ("ROBOT_PRESETS", "LinearModel", "RobotModel", "RobotParams", "get_robot", "load_robot", "save_robot"),
    ".report": ("DEFAULT_ESTIMATORS", "format_table", "run_balance"),
    ".imu": ("IMU_PRESETS", "ImuSample", "MemsImuParams", "get_imu", "specific_force"),
    ".imu_loop": ("IMU_ESTIMATORS", "model_aided_for"),
    ".sensing": ("SensorStepper",),
}
__getattr__, __dir__ = lazy_names(__name__, _LAZY)

if TYPE_CHECKING:
    from .closedloop import (BALANCE_ESTIMATORS, METRIC_DEFINITIONS, SCENARIOS, BalanceRun, BalanceScenario, Push,
                             SimConfig, SpeedChange, Turn, balance_estimator, get_balance_scenario, kalman_for_balance,
                             simulate_balance)
    from .control import (CONTROLLERS, LQR, CascadedPID, Controller, LQRWeights, Observation, PIDGains, Reference,
                          make_controller, wheel_feedback)
    from .model import ROBOT_PRESETS, LinearModel, RobotModel, RobotParams, get_robot, load_robot, save_robot
    from .report import DEFAULT_ESTIMATORS, format_table, run_balance
    from .imu import IMU_PRESETS, ImuSample, MemsImuParams, get_imu, specific_force
    from .imu_loop import IMU_ESTIMATORS, model_aided_for
    from .sensing import SensorStepper


__all__ = [
    "RobotParams", "RobotModel", "LinearModel", "ROBOT_PRESETS", "get_robot", "load_robot", "save_robot",
    "Controller", "Observation", "Reference", "LQR", "LQRWeights", "CascadedPID", "PIDGains", "CONTROLLERS",
    "make_controller", "wheel_feedback",
    "BalanceScenario", "Push", "SpeedChange", "Turn", "SCENARIOS", "get_balance_scenario", "SimConfig",
    "BalanceRun", "simulate_balance", "balance_estimator", "BALANCE_ESTIMATORS", "kalman_for_balance",
    "METRIC_DEFINITIONS", "run_balance", "format_table", "DEFAULT_ESTIMATORS", "SensorStepper",
    "MemsImuParams", "IMU_PRESETS", "get_imu", "specific_force", "ImuSample", "IMU_ESTIMATORS", "model_aided_for",
]
