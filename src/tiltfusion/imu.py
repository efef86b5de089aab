"""6-axis IMU logs: columns, units, axis conventions, the accelerometer's tilt, unit checks.

Log (CSV with a header line; extra columns ignored; time stamps may be irregular):

    t            time stamp [s], strictly increasing
    gx, gy, gz   gyro rates about the sensor's x, y, z axes [deg/s] (or rad/s: --gyro-unit)
    ax, ay, az   accelerometer [m/s^2] (or g: --acc-unit)

Axes are the sensor's own, right-handed, as printed on the board; a rate is positive
for a counter-clockwise turn seen from the axis' tip. The accelerometer reads the
specific force: at rest it points UP (+1 g on the axis that points up), the convention
of every MEMS part (MPU-6050, BMI160, LSM6...). The quaternion the 3-D filter reports is
sensor-to-earth with the earth's z axis up and a free heading.

The tilt about one axis (``--axis``): the robot turns about sensor axis ``axis`` and its
tilt is zero when sensor axis ``up`` points up (default z). With e_a, e_c the unit vectors
of those axes and u the measured up, the tilt is

    angle = atan2(-u . (e_a x e_c), u . e_c)

over the full circle (an atan2, not an arcsine, so nothing folds back at +-90 deg), and
successive readings are unwrapped, so a robot that falls over and keeps turning reads
200, 300, ... deg, in step with its integrated gyro. For tilt about y with z up this is
atan2(-ax, az); about x, atan2(ay, az).

Checks (one line naming file, row and column, exit code 2, no output): the usual
number, time stamp and finiteness checks of :mod:`tiltfusion.logio`; an accelerometer
that reads nan, empty or exactly zero (refused, or with ``bad_acc="predict"`` filtered by
the gyro alone and reported); and, on the first chunk, units that look wrong: a
magnitude near 1 where m/s^2 is expected (or near 9.8 where g is), and a gyro that turns
the sensor 57 times less (or more) than the accelerometer's direction shows (rad/s read
as deg/s, or the reverse).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from .errors import InputError, ParameterError
from .logio import ACC_UNITS, GYRO_UNITS, STANDARD_GRAVITY, CsvLog, LogFormat, TimeCheck, first_bad

__all__ = ["STANDARD_GRAVITY", "AXES", "ImuChunk", "ImuReport", "read_imu_chunks", "is_imu_header",
           "accel_tilt_deg", "TiltUnwrapper", "disturbance_var_deg2", "check_units"]

AXES = ("x", "y", "z")
GYRO_COLUMNS = ("gx", "gy", "gz")
ACC_COLUMNS = ("ax", "ay", "az")


def is_imu_header(path: str | os.PathLike, fmt: LogFormat | None = None) -> bool:
    """Whether a log's header (after ``fmt``'s mapping) names the 6-axis columns (a cheap
    look at line 1)."""
    try:
        with CsvLog(path, fmt) as log:
            header = log.header
    except (OSError, InputError):
        return False
    return all(c in header for c in GYRO_COLUMNS + ACC_COLUMNS)


@dataclass
class ImuChunk:
    """Consecutive rows of a 6-axis log: ``first_row`` is the file line of row 0; gyro
    (n, 3) [deg/s], acc (n, 3) [m/s^2], converted from the log's units; rows whose
    accelerometer was refused-but-allowed (``bad_acc="predict"``) hold nan there."""

    first_row: int
    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray


@dataclass
class ImuReport:
    """What reading a 6-axis log found."""

    file: str
    rows: int = 0
    bad_acc_rows: list[int] = field(default_factory=list)
    bad_acc_count: int = 0
    notes: list[str] = field(default_factory=list)

    def warnings(self) -> list[str]:
        if not self.bad_acc_count:
            return list(self.notes)
        first = ", ".join(str(r) for r in self.bad_acc_rows[:5])
        return list(self.notes) + [f"{self.file}: {self.bad_acc_count} row(s) whose accelerometer read nan or zero (lines {first}"
                f"{', ...' if self.bad_acc_count > 5 else ''}) were filtered by the gyro alone"]


def read_imu_chunks(path: str | os.PathLike, chunk_rows: int = 65536, acc_unit: str | None = None,
                    gyro_unit: str | None = None, bad_acc: str = "refuse",
                    report: ImuReport | None = None, check: bool = True,
                    fmt: LogFormat | None = None) -> Iterator[ImuChunk]:
    """Read and check a 6-axis log chunk by chunk (see the module doc); ``fmt`` gives its
    layout and units (``acc_unit``/``gyro_unit``, if given, override the format's);
    ``check`` runs :func:`check_units` on the first chunk."""
    fmt = fmt or LogFormat()
    if acc_unit is not None or gyro_unit is not None:
        fmt = dataclasses.replace(fmt, acc_unit=acc_unit or fmt.acc_unit, gyro_unit=gyro_unit or fmt.gyro_unit)
    if bad_acc not in ("refuse", "predict"):
        raise ParameterError(f"bad_acc must be 'refuse' or 'predict', got {bad_acc!r}")
    file = str(path)
    rep = report if report is not None else ImuReport(file=file)
    if fmt.angle_unit != "deg":
        raise InputError(file, f"an angle unit ({fmt.angle_unit}) does not apply to a 6-axis log (its angles come "
                         f"from the accelerometer)")
    with CsvLog(path, fmt, "t, gx, gy, gz, ax, ay, az") as log:
        header = log.header
        tname = None if fmt.rate_hz is not None else "t"
        names = ((tname,) if tname else ()) + GYRO_COLUMNS + ACC_COLUMNS
        missing = [n for n in names if n not in header]
        if missing:
            raise InputError(file, f"missing column(s) {', '.join(repr(m) for m in missing)}: a 6-axis log needs "
                             f"t [{fmt.time_unit}], gx, gy, gz [{fmt.gyro_unit}] and ax, ay, az [{fmt.acc_unit}]; the "
                             f"header has {', '.join(repr(h) for h in header if h) or 'nothing'}", row=1)
        if fmt.rate_hz is not None and "t" in header:
            rep.notes.append(f"{file}: the time stamps in column 't' are not used: t = k / {fmt.rate_hz:g} Hz")
        g_scale, a_scale = GYRO_UNITS[fmt.gyro_unit], ACC_UNITS[fmt.acc_unit]
        times = TimeCheck(file, fmt, tname, None)
        first_chunk = True
        for raw in log.chunks(list(names), set(names[:4] if tname else names[:3]), chunk_rows):
            n = len(raw)
            if n:
                v = raw.values
                tr = v[tname] if tname else None
                gyro = np.column_stack([v[c] for c in GYRO_COLUMNS])
                acc = np.column_stack([v[c] for c in ACC_COLUMNS])
                check_imu_rows(file, raw.lines, tr, times, gyro, acc, bad_acc, rep)
                t = times.seconds(tr, n)
                times.after(t, raw.lines, float(tr[-1]) if tr is not None else None)
                rep.notes.extend(times.notes)
                times.notes.clear()
                if raw.error is None:
                    chunk = ImuChunk(int(raw.lines[0]), t, gyro * g_scale if g_scale != 1.0 else gyro,
                                     acc * a_scale if a_scale != 1.0 else acc)
                    if first_chunk and check:
                        check_units(chunk, fmt.acc_unit, fmt.gyro_unit, file)
                    first_chunk = False
                    rep.rows += n
                    yield chunk
            if raw.error is not None:
                if raw.error.file is None:
                    raw.error.file = file
                raise raw.error
        if rep.rows == 0:
            raise InputError(file, "no data rows after the header")


def check_imu_rows(file: str, lines: np.ndarray, t_raw: np.ndarray | None, times: TimeCheck, gyro: np.ndarray,
                   acc: np.ndarray, bad_acc: str, rep: ImuReport) -> None:
    """The value checks of a chunk of 6-axis rows, in the log's units (one place for them):
    time stamps that do not increase, and an accelerometer that reads nan or zero
    (refused, or with ``bad_acc="predict"`` set to nan in ``acc`` and counted in ``rep``)."""
    n = len(lines)
    bad_t = times.bad_steps(t_raw) if t_raw is not None else np.zeros(n, bool)
    no_acc = np.isnan(acc).any(axis=1) | np.all(acc == 0.0, axis=1)
    i, which = first_bad(bad_t, no_acc if bad_acc == "refuse" else np.zeros(n, bool))
    if which == 0:
        raise times.error(t_raw, i, int(lines[i]))
    if which == 1:
        what = "reads zero (ax, ay, az all 0)" if np.all(acc[i] == 0.0) else "has no reading (nan or empty)"
        raise InputError(file, f"the accelerometer {what}: no tilt in it; use --bad-acc predict to "
                         f"filter such rows by the gyro alone", row=int(lines[i]))
    if no_acc.any():
        k = np.flatnonzero(no_acc)
        rep.bad_acc_count += len(k)
        rep.bad_acc_rows.extend(int(r) for r in lines[k[: max(0, 5 - len(rep.bad_acc_rows))]])
        acc[k] = np.nan


def check_units(chunk: ImuChunk, acc_unit: str, gyro_unit: str, file: str | None = None) -> None:
    """Refuse units that look wrong, naming the option that fixes them (module doc)."""
    mag = np.linalg.norm(chunk.acc, axis=1)
    mag = mag[np.isfinite(mag)]
    if len(mag) == 0:
        raise InputError(file, "no accelerometer reading in the first rows: no tilt to be had")
    med = float(np.median(mag)) / ACC_UNITS[acc_unit]  # in the log's own unit
    other = "g" if acc_unit == "m/s2" else "m/s2"
    expect = (5.0, 20.0) if acc_unit == "m/s2" else (0.5, 2.0)
    if not expect[0] <= med <= expect[1]:
        if (5.0 if other == "m/s2" else 0.5) <= med <= (20.0 if other == "m/s2" else 2.0):
            raise InputError(file, f"the accelerometer's magnitude is {med:.3g} {acc_unit} (median of the first "
                             f"{len(mag)} rows), where gravity alone is {9.81 if acc_unit == 'm/s2' else 1:g}: "
                             f"the log looks like it is in {other}; use --acc-unit {other}")
        raise InputError(file, f"the accelerometer's magnitude is {med:.3g} {acc_unit} (median of the first "
                         f"{len(mag)} rows): neither m/s^2 nor g (raw counts?); convert it to m/s^2 or g")
    ratio = _gyro_to_acc_turn_ratio(chunk)
    if ratio is not None:
        other = "rad/s" if gyro_unit == "deg/s" else "deg/s"
        if ratio < 1 / 8 and gyro_unit == "deg/s" or ratio > 8 and gyro_unit == "rad/s":
            raise InputError(file, f"the gyro turns the sensor {1 / ratio if ratio < 1 else ratio:.0f} times "
                             f"{'less' if ratio < 1 else 'more'} than the accelerometer's direction shows (first "
                             f"{len(chunk.t)} rows): it looks like {other}; use --gyro-unit {other}")


def _gyro_to_acc_turn_ratio(chunk: ImuChunk, window_s: float = 0.1, min_turn_deg: float = 20.0):
    """How far the gyro turns the up direction over how far the accelerometer's direction
    turns, window by window (windowed means tame noise and the body's accelerations);
    None when the accelerometer's direction turns less than ``min_turn_deg`` in all."""
    t, g, a = chunk.t, chunk.gyro, chunk.acc
    ok = np.all(np.isfinite(a), axis=1)
    if ok.sum() < 10:
        return None
    t, g, a = t[ok], g[ok], a[ok]
    steps = np.diff(t)
    dt = float(np.median(steps)) if len(steps) else 0.0
    if not dt > 0:
        return None
    w = max(1, int(round(window_s / dt)))
    m = len(t) // w
    if m < 3:
        return None
    u = a[: m * w].reshape(m, w, 3).mean(1)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    acc_turn = float(np.degrees(np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=1), -1, 1))).sum())
    if acc_turn < min_turn_deg:
        return None
    # the gyro's turn of the up direction: only the rate across it moves it
    gg = g[: m * w].reshape(m, w, 3)
    uu = np.repeat(u, w, axis=0).reshape(m, w, 3)
    across = gg - np.sum(gg * uu, axis=2, keepdims=True) * uu
    dts = np.diff(t[: m * w], prepend=t[0]).reshape(m, w)
    gyro_turn = float(np.sum(np.linalg.norm(across, axis=2) * dts))
    return gyro_turn / acc_turn


def accel_tilt_deg(acc: np.ndarray, axis: str = "y", up: str = "z") -> np.ndarray:
    """The tilt [deg] in (-180, 180] about sensor axis ``axis``, zero when sensor axis
    ``up`` points up, from accelerometer rows (n, 3) (module doc); nan where a row is nan."""
    if axis not in AXES or up not in AXES:
        raise ParameterError(f"axis and up must be x, y or z, got {axis!r}, {up!r}")
    if axis == up:
        raise ParameterError(f"the tilt about the axis that points up ({axis}) does not change gravity's "
                             f"direction: choose --up as one of the other axes")
    e_a, e_c = np.eye(3)[AXES.index(axis)], np.eye(3)[AXES.index(up)]
    side = np.cross(e_a, e_c)
    acc = np.asarray(acc, dtype=float)
    return np.degrees(np.arctan2(-(acc @ side), acc @ e_c))


class TiltUnwrapper:
    """Makes successive full-circle tilts continuous (adds whole turns), chunk after chunk."""

    def __init__(self) -> None:
        self.last: float | None = None

    def __call__(self, angle_deg: np.ndarray) -> np.ndarray:
        a = np.asarray(angle_deg, dtype=float).copy()
        ok = np.isfinite(a)
        if not ok.any():
            return a
        vals = a[ok]
        start = vals[0] if self.last is None else self.last
        steps = np.diff(np.concatenate([[start], vals]))
        turns = np.cumsum(np.round(steps / 360.0))
        a[ok] = vals - 360.0 * turns
        self.last = float(a[ok][-1])
        return a


def disturbance_var_deg2(acc: np.ndarray, gravity_mps2: float = 9.81, weight: float = 1.0) -> np.ndarray:
    """Extra variance [deg^2] of an accelerometer's tilt reading from its magnitude: a
    magnitude d m/s^2 away from g means the body accelerates by at least d, which tilts
    the reading by up to about d/g rad; ``weight`` scales it (0: off)."""
    d = (np.linalg.norm(np.asarray(acc, dtype=float), axis=-1) - gravity_mps2) / gravity_mps2
    return weight * np.degrees(d) ** 2
