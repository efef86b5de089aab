"""Model-aided tilt on the paper's sensors in closed loop (``balance --estimator model-aided``
with ``--sensors paper``): the gravity-sensing inclinometer feels the same specific force
as an accelerometer, ``sin(theta) - (a cos(theta) + h theta'')/g`` along its axis, so its
reading stands for ``ax = -g sin(incl)``, ``az = g cos(incl)`` (as ``filter`` reads a robot
log with an ``incl`` column) and :class:`~tiltfusion.estimators.model_aided.ModelAidedTilt`
subtracts what the encoders and the gyro say, with the inclinometer ``sensor_height_m``
above the axle.

What it cannot know: the paper's inclinometer lags the body by ``lag_s`` (0.15 s, a
first-order response), and the filter subtracts the acceleration of *now* from a reading
that feels the acceleration of about ``lag_s`` ago; docs/robot.md gives the figures.
"""

from __future__ import annotations

import math

from tiltfusion.errors import ParameterError
from tiltfusion.estimators import Estimate, KalmanParams
from tiltfusion.estimators.model_aided import ModelAidedParams, ModelAidedTilt
from tiltfusion.io.robot_logs import incl_to_acc
from tiltfusion.sensors.models import SensorProfile
from .imu_loop import robot_dynamics
from .model import RobotParams

__all__ = ["paper_model_aided", "PaperModelAided"]


def paper_model_aided(profile: SensorProfile, robot: RobotParams, kalman: KalmanParams) -> ModelAidedParams:
    """The model-aided filter for a gyro + inclinometer profile on a robot: the inclinometer
    at ``robot.sensor_height_m``, r from its noise, the gyro's noise and resolution, the
    robot's encoders and equations of motion, the [angle, drift] filter's tuning ``kalman``
    (the closed loop's: the paper's)."""
    gain, k = robot_dynamics(robot)
    q = 2 * math.pi / robot.encoder_counts_per_rev * robot.wheel_radius_m
    g, inc = profile.gyro, profile.inclinometer
    return ModelAidedParams(height_m=robot.sensor_height_m, wheel_radius_m=robot.wheel_radius_m,
                            encoder_noise_m=q / math.sqrt(12.0),
                            gyro_noise_dps=max(g.noise_std_dps, g.resolution_dps / math.sqrt(12.0), 1e-3),
                            kalman=kalman.replace(r=max(kalman.r, inc.noise_std_deg ** 2)), gravity_mps2=robot.gravity_mps2, dyn_gain_mps2=gain, dyn_k_m=k)


class PaperModelAided:
    """The closed loop's estimator: ``update_with_encoder(gyro, incl, wheel, dt)`` (incl None
    or nan: no reading), the encoders' mean wheel angle against the body [rad]."""

    name = "model-aided"

    def __init__(self, params: ModelAidedParams):
        self.params = params
        self.filt = ModelAidedTilt(params)

    def reset(self) -> None:
        self.filt.reset()

    def update(self, gyro: float, incl: float, dt: float) -> Estimate:
        raise ParameterError("model-aided tilt needs the encoders: update_with_encoder(gyro, incl, wheel, dt)")

    def update_with_encoder(self, gyro: float, incl: float | None, wheel_rad: float, dt: float) -> Estimate:
        if incl is None or incl != incl:
            ax = az = math.nan
        else:
            ax, az = (float(v) for v in incl_to_acc(incl, self.params.gravity_mps2))
        return self.filt.update(gyro, ax, az, wheel_rad, dt)
