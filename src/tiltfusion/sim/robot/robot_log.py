"""Robot logs with wheel encoders: model-aided tilt on a recorded log (``filter``, ``tune``).

The log's columns and its reader live in :mod:`tiltfusion.io.robot_logs` (re-exported here).
"""

from __future__ import annotations

import math
from pathlib import Path

from tiltfusion.errors import InputError, ParameterError
from tiltfusion.estimators.model_aided import ModelAidedParams, ModelAidedTilt
from tiltfusion.io.logs import atomic_write
from tiltfusion.io.robot_logs import (ENCODER_COLUMNS, OUT_COLUMNS, RobotLog, encoder_column, is_robot_log_header,
                                      read_robot_log)
from tiltfusion.tuning.geometry_fit import GeometryFit, RobotDynamics, check_gyro_scale_std, identify_geometry

__all__ = ["RobotLog", "is_robot_log_header", "read_robot_log", "filter_robot_log", "tune_robot_log",
           "model_aided_params", "params_for_log", "encoder_column", "load_model_aided", "save_model_aided",
           "ENCODER_COLUMNS", "robot_dynamics", "OUT_COLUMNS"]


def model_aided_params(robot=None, imu_height_m: float | None = None, wheel_radius_m: float | None = None,
                       params_file: str | None = None, encoder: str = "wheel") -> ModelAidedParams:
    """The model-aided filter for a log: from a file written by ``tune`` (``params_file``),
    else for a robot (preset or TOML: its radius, encoder resolution and dynamics) with the
    IMU's height; the radius and height given override."""
    from .imu import get_imu
    from .imu_loop import model_aided_for
    from .model import get_robot

    if params_file is not None:
        p = load_model_aided(params_file)
    else:
        rp = get_robot(robot if robot is not None else "small")
        p = model_aided_for(get_imu("mpu6050"), rp)
    changes = {"encoder": encoder}
    if imu_height_m is not None:
        changes["height_m"] = imu_height_m
    if wheel_radius_m is not None:
        changes["wheel_radius_m"] = wheel_radius_m
    return p.replace(**changes)


def params_for_log(log: str, robot=None, imu_height_m: float | None = None, wheel_radius_m: float | None = None,
                   params_file: str | None = None) -> ModelAidedParams:
    """:func:`model_aided_params` on the encoder column ``log`` has (``wheel``, else ``x``)."""
    return model_aided_params(robot, imu_height_m, wheel_radius_m, params_file, encoder_column(log) or "wheel")


def filter_robot_log(log: str, out: str, params: ModelAidedParams) -> tuple[RobotLog, object]:
    """Model-aided tilt on a robot log, written whole or not at all to ``out``."""
    if Path(out).resolve() == Path(log).resolve():
        raise ParameterError(f"{out}: the output must not be the input log")
    data = read_robot_log(log, params.gravity_mps2)
    p = params.replace(encoder=data.encoder)
    est = ModelAidedTilt(p).run(data.t, data.gyro, data.ax, data.az, data.enc)
    from tiltfusion.io.logs import CsvWriter

    with atomic_write(out) as f:
        CsvWriter(f, OUT_COLUMNS).write({"t": est.t, "angle": est.angle, "rate": est.rate, "drift": est.drift,
                                         "angle_std": est.angle_std, "drift_std": est.drift_std,
                                         "axle_acc": est.axle_acc_mps2, "correction": est.correction_deg})
    return data, est


def robot_dynamics(robot) -> RobotDynamics:
    """The equations of motion :func:`~tiltfusion.tuning.geometry_fit.identify_geometry`
    finds the encoders' scale with, for a robot (preset name, TOML or RobotParams)."""
    from .model import RobotModel, get_robot

    m = RobotModel(get_robot(robot) if isinstance(robot, str) else robot)
    return RobotDynamics(m.m11, m.m22, m.mlr, m.two_nJ, m.mgl, m.r)


def tune_robot_log(log: str, params: ModelAidedParams, robot=None,
                   gyro_scale_std: float | None = None) -> tuple[GeometryFit, ModelAidedParams]:
    """Identify the sensor height and the encoder scale from a robot log
    (:func:`~tiltfusion.tuning.geometry_fit.identify_geometry`), with the robot's equations
    of motion when ``robot`` (preset, TOML or RobotParams) is given, else the filter's;
    ``gyro_scale_std``: how well the gyro's sensitivity is known (a fraction; None: identify_geometry's
    default)."""
    scale = {} if gyro_scale_std is None else {"gyro_scale_std": check_gyro_scale_std(gyro_scale_std)}
    data = read_robot_log(log, params.gravity_mps2)
    p = params.replace(encoder=data.encoder)
    try:
        fit = identify_geometry(data.t, data.gyro, data.ax, data.az, data.enc, p,
                                dynamics=None if robot is None else robot_dynamics(robot),
                                **scale)
    except ParameterError as e:
        raise InputError(log, str(e)) from None
    return fit, p.replace(height_m=fit.height_m, height_std_m=fit.height_std_m, encoder_scale=fit.encoder_scale)


def save_model_aided(p: ModelAidedParams, path: str, fit: GeometryFit | None = None, source: str = "") -> None:
    """Write a ``[model_aided]`` table (and ``[model_aided.kalman]``, ``[geometry_fit]``) as TOML."""
    from tiltfusion.files import write_toml

    data = {"model_aided": p.to_dict()}
    if fit is not None:
        data["geometry_fit"] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                                for k, v in fit.to_dict().items()}
        data["geometry_fit"] = {k: v for k, v in data["geometry_fit"].items() if v is not None}
    text = (f"# tiltfusion model-aided tilt{' tuned on ' + source if source else ''}; units in the names "
            f"(docs/robot.md). Use: tiltfusion filter LOG --model-aided THIS.toml; export-c --filter model-aided.\n")
    write_toml(path, _finite(data), text)


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items() if not (isinstance(v, float) and math.isinf(v))}
    return x


def load_model_aided(path: str) -> ModelAidedParams:
    from tiltfusion.files import read_toml

    data = read_toml(path, "model-aided")
    table = data.get("model_aided")
    if not isinstance(table, dict):
        raise InputError(path, "needs a [model_aided] table (written by tiltfusion tune on a robot log)")
    try:
        return ModelAidedParams.from_dict(table)
    except (TypeError, ParameterError) as e:
        raise InputError(path, f"[model_aided]: {e}") from None
