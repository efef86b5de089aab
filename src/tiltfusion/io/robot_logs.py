"""Robot logs with wheel encoders: what model-aided tilt reads (``filter``, ``tune``,
``stream``).

A robot log is a CSV with a header line (extra columns ignored, any order):

    t            time stamp [s], strictly increasing
    gyro         the pitch rate, about the wheel axis [deg/s]; or gx, gy, gz [deg/s],
                 of which gy is used (the IMU's y axis along the wheel axis, x forward);
                 gy alone will do
    ax, az       the accelerometer along the body's forward axis and along the body (up
                 when upright) [m/s^2]; or incl [deg], a gravity-sensing inclinometer,
                 read as ax = -g sin(incl), az = g cos(incl); empty or nan: no reading
    wheel        the encoders' mean wheel angle, wheel against body [rad] (what the
                 encoders count: (left + right) / 2 * 2 pi / counts per turn); or
    x            the axle's travel over the floor [m]

Firmware prints one such line per control period; ``tiltfusion stream --record`` records
one from the port as it arrives (docs/stream.md). Errors are one line naming file, row and
column.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass

import numpy as np

from tiltfusion.errors import InputError
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.io.logs import _number, data_rows, open_csv

__all__ = ["RobotLog", "is_robot_log_header", "encoder_column", "read_robot_log", "incl_to_acc", "encoder_of",
           "ENCODER_COLUMNS",
           "OUT_COLUMNS", "GYRO_COLUMNS"]

ENCODER_COLUMNS = ("wheel", "x")
GYRO_COLUMNS = ("gyro", "gy")  # the pitch rate: the first of these a log has
OUT_COLUMNS = ("t", "angle", "rate", "drift", "angle_std", "drift_std", "axle_acc", "correction")


def encoder_column(path: str | os.PathLike) -> str | None:
    """The encoder column of a robot log (the first of ENCODER_COLUMNS in its header, beside
    ``t``), or None: not a robot log (or no readable header)."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            header = [h.strip() for h in next(csv.reader(fh), [])]
    except (OSError, UnicodeDecodeError, csv.Error):
        return None
    return encoder_of(header) if "t" in header else None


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
        g = pick(tuple((c,) for c in GYRO_COLUMNS), "the pitch rate [deg/s]")[0]
        acc = pick((("ax", "az"), ("incl",)), "the tilt sensor")
        enc = pick(tuple((c,) for c in ENCODER_COLUMNS), "the encoders")[0]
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
        ax, az = incl_to_acc(a[:, 2], gravity_mps2)
        encv = a[:, 3]
    else:
        ax, az, encv = a[:, 2], a[:, 3], a[:, 4]
    return RobotLog(file, a[:, 0], a[:, 1], ax, az, encv, enc, "incl" if acc == ("incl",) else "ax, az")




def incl_to_acc(incl_deg: np.ndarray, gravity_mps2: float = GRAVITY_MPS2) -> tuple[np.ndarray, np.ndarray]:
    """An inclinometer's tilt [deg] as the (ax, az) [m/s^2] an accelerometer at rest reads:
    the one conversion `filter` and `stream` share, so that they agree to the bit."""
    th = np.radians(np.asarray(incl_deg, dtype=float))
    return -gravity_mps2 * np.sin(th), gravity_mps2 * np.cos(th)


def encoder_of(columns) -> str | None:
    """The encoder column among ``columns`` ("wheel" first, then "x"), or None."""
    return next((c for c in ENCODER_COLUMNS if c in columns), None)
