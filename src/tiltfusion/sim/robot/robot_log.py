"""Robot logs with wheel encoders: model-aided tilt on a recorded log (``filter``, ``tune``).

A robot log is a CSV with a header line (extra columns ignored, any order):

    t            time stamp [s], strictly increasing
    gyro         the pitch rate, about the wheel axis [deg/s]; or gx, gy, gz [deg/s],
                 of which gy is used (the IMU's y axis along the wheel axis, x forward)
    ax, az       the accelerometer along the body's forward axis and along the body (up
                 when upright) [m/s^2]; or incl [deg], a gravity-sensing inclinometer,
                 read as ax = -g sin(incl), az = g cos(incl); empty or nan: no reading
    wheel        the encoders' mean wheel angle, wheel against body [rad] (what the
                 encoders count: (left + right) / 2 * 2 pi / counts per turn); or
    x            the axle's travel over the floor [m]

Firmware prints one such line per control period (``tiltfusion stream`` records only t,
gyro, incl so far). Errors are one line naming file, row and column.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tiltfusion.errors import InputError, ParameterError
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.estimators.model_aided import GeometryFit, ModelAidedParams, ModelAidedTilt, identify_geometry
from tiltfusion.io.logs import _number, atomic_write, data_rows, open_csv

__all__ = ["RobotLog", "is_robot_log_header", "read_robot_log", "filter_robot_log", "tune_robot_log",
           "model_aided_params", "params_for_log", "encoder_column", "load_model_aided", "save_model_aided", "ENCODER_COLUMNS"]

ENCODER_COLUMNS = ("wheel", "x")
OUT_COLUMNS = ("t", "angle", "rate", "drift", "angle_std", "drift_std", "axle_acc", "correction")


def encoder_column(path: str | os.PathLike) -> str | None:
    """The encoder column of a robot log (the first of ENCODER_COLUMNS in its header, beside
    ``t``), or None: not a robot log (or no readable header)."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            header = [h.strip() for h in next(csv.reader(fh), [])]
    except (OSError, UnicodeDecodeError, csv.Error):
        return None
    return next((c for c in ENCODER_COLUMNS if c in header), None) if "t" in header else None


def is_robot_log_header(path: str | os.PathLike) -> bool:
    """Whether a log's header has an encoder column (``wheel`` or ``x``) beside ``t``."""
    return encoder_column(path) is not None


@dataclass
class RobotLog:
    """A robot log's columns, converted (module doc); ``encoder`` names the encoder column."""

    file: str
    t: np.ndarray
    gyro: np.ndarray
    ax: np.ndarray
    az: np.ndarray
    enc: np.ndarray
    encoder: str
    accel_from: str


def read_robot_log(path: str | os.PathLike, gravity_mps2: float = GRAVITY_MPS2) -> RobotLog:
    """Read and check a robot log (module doc)."""
    file = str(path)
    with open_csv(path, "t, gyro (or gx, gy, gz), ax, az (or incl), wheel (or x)") as (reader, header):
        def pick(options, what):
            for names in options:
                if all(n in header for n in names):
                    return names
            raise InputError(file, f"missing column(s) for {what}: needs {' or '.join(', '.join(o) for o in options)}; "
                             f"the header has {', '.join(repr(h) for h in header) or 'nothing'}", row=1)

        pick((("t",),), "the time")
        g = pick((("gyro",), ("gy",)), "the pitch rate [deg/s]")[0]
        acc = pick((("ax", "az"), ("incl",)), "the tilt sensor")
        enc = pick((("wheel",), ("x",)), "the encoders")[0]
        names = ("t", g) + acc + (enc,)
        idx = [header.index(n) for n in names]
        rows = []
        t_prev = None
        for line, row in data_rows(reader, file, len(header)):
            vals = [_number(row[j], file, line, n, allow_missing=n in ("ax", "az", "incl")) for j, n in zip(idx, names)]
            if t_prev is not None and not vals[0] > t_prev:
                what = "repeats the previous time stamp" if vals[0] == t_prev else "goes backwards"
                raise InputError(file, f"time {vals[0]!r} s {what} ({t_prev!r} s)", row=line, column="t")
            t_prev = vals[0]
            rows.append(vals)
    if not rows:
        raise InputError(file, "no data rows after the header")
    a = np.array(rows, dtype=float)
    if acc == ("incl",):
        th = np.radians(a[:, 2])
        ax, az = -gravity_mps2 * np.sin(th), gravity_mps2 * np.cos(th)
        encv = a[:, 3]
    else:
        ax, az, encv = a[:, 2], a[:, 3], a[:, 4]
    return RobotLog(file, a[:, 0], a[:, 1], ax, az, encv, enc, "incl" if acc == ("incl",) else "ax, az")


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


def tune_robot_log(log: str, params: ModelAidedParams) -> tuple[GeometryFit, ModelAidedParams]:
    """Identify the sensor height and the encoder scale from a robot log
    (:func:`~tiltfusion.estimators.model_aided.identify_geometry`)."""
    data = read_robot_log(log, params.gravity_mps2)
    p = params.replace(encoder=data.encoder)
    try:
        fit = identify_geometry(data.t, data.gyro, data.ax, data.az, data.enc, p)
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
