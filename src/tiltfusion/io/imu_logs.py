"""6-axis IMU logs: columns, units, axis conventions, the accelerometer's tilt, unit checks.

Log (CSV with a header line; extra columns ignored; time stamps may be irregular):

    t            time stamp [s], strictly increasing
    gx, gy, gz   gyro rates about the sensor's x, y, z axes [deg/s] (or rad/s: --gyro-unit)
    ax, ay, az   accelerometer [m/s^2] (or g: --acc-unit)

With ``--axis`` the log may hold only the columns that filter reads: the gyro about the
axis and the two accelerometer axes across it (``t,gy,ax,az`` for ``--axis y``); the
others read as 0 (a note says so: the single-axis premise then goes unchecked).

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
number, time stamp and finiteness checks of :mod:`tiltfusion.io.logs` (inf or nan in any
axis, nan in the gyro); values no MEMS IMU reads (:class:`ImuLimits`: a gyro beyond
+-4000 deg/s, an accelerometer beyond 32 g), refused, or repaired: with
``bad_gyro="skip"`` the row is dropped and the next step spans it (the filter predicts
through it), with ``bad_acc="predict"`` the row is filtered by the gyro alone; an
accelerometer that reads nan, empty or exactly zero (refused, or with
``bad_acc="predict"`` filtered by the gyro alone); every repair is counted in one warning
line. And, on the first chunk, units that look wrong: a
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

from tiltfusion.errors import InputError, ParameterError, setting
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.io.robot_logs import ENCODER_COLUMNS
from tiltfusion.io.logs import ACC_UNITS, GYRO_UNITS, STANDARD_GRAVITY, CsvLog, LogFormat, TimeCheck, first_bad

__all__ = ["STANDARD_GRAVITY", "AXES", "axis_columns", "subset_axis", "ImuChunk", "ImuLimits", "ImuReport",
           "read_imu_chunks", "is_imu_header",
           "accel_tilt_deg", "TiltUnwrapper", "disturbance_var_deg2", "check_units"]

AXES = ("x", "y", "z")
GYRO_COLUMNS = ("gx", "gy", "gz")
ACC_COLUMNS = ("ax", "ay", "az")


def axis_columns(axis: str) -> tuple[str, str, str]:
    """The columns the single-axis filter about ``axis`` reads: the gyro about it and the
    two accelerometer axes across it (the plane the tilt turns gravity in)."""
    if axis not in AXES:
        raise ParameterError(f"axis must be x, y or z, got {axis!r}")
    return (f"g{axis}",) + tuple(f"a{c}" for c in AXES if c != axis)


def is_imu_columns(columns) -> bool:
    """Whether columns are a 6-axis IMU's: all six, or (no single-axis ``gyro``/``incl``, no
    robot's encoder) a gyro axis and two accelerometer axes, what one axis filter reads
    (:func:`axis_columns`)."""
    if all(c in columns for c in GYRO_COLUMNS + ACC_COLUMNS):
        return True
    return not {"gyro", "gyro_v", "incl", "incl_v", *ENCODER_COLUMNS} & set(columns) and \
        any(all(c in columns for c in axis_columns(a)) for a in AXES)


def subset_axis(columns) -> str | None:
    """The axis whose filter's columns (:func:`axis_columns`) a 6-axis log without all six
    holds (the first of x, y, z); None when all six are there or no axis' are."""
    if all(c in columns for c in GYRO_COLUMNS + ACC_COLUMNS):
        return None
    return next((a for a in AXES if all(c in columns for c in axis_columns(a))), None)


def is_imu_header(path: str | os.PathLike, fmt: LogFormat | None = None) -> bool:
    """Whether a log's header (after ``fmt``'s mapping) names 6-axis columns (all six, or
    one axis filter's subset; a cheap look at line 1)."""
    try:
        with CsvLog(path, fmt) as log:
            header = log.header
    except (OSError, InputError):
        return False
    return is_imu_columns(header)


@dataclass(frozen=True)
class ImuLimits:
    """The readings a MEMS IMU can give; beyond them a value is a fault (a bit error, a
    bad conversion), not a motion.

    gyro_dps:  largest plausible rate [deg/s] on any axis: the widest full-scale range
               of MEMS gyros is +-4000 deg/s (most parts end at +-2000 deg/s)
    acc_g:     largest plausible accelerometer reading [g] on any axis: the widest range
               of 6-axis MEMS IMUs is +-32 g (most end at +-16 g)
    """

    gyro_dps: float = 4000.0
    acc_g: float = 32.0


@dataclass
class ImuChunk:
    """Consecutive rows of a 6-axis log: ``first_row`` is the file line of row 0; gyro
    (n, 3) [deg/s], acc (n, 3) [m/s^2], converted from the log's units; rows whose
    accelerometer was refused-but-allowed (``bad_acc="predict"``) hold nan there;
    ``lines`` holds each row's file line (rows dropped by ``bad_gyro="skip"`` leave gaps)."""

    first_row: int
    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    lines: np.ndarray | None = None

    def line(self, k: int) -> int:
        """The file line of row ``k``."""
        return int(self.lines[k]) if self.lines is not None else self.first_row + k


@dataclass
class ImuReport:
    """What reading a 6-axis log found."""

    file: str
    rows: int = 0
    bad_acc_rows: list[int] = field(default_factory=list)
    bad_acc_count: int = 0
    bad_gyro_rows: list[int] = field(default_factory=list)
    bad_gyro_count: int = 0
    limits: ImuLimits = field(default_factory=ImuLimits)
    notes: list[str] = field(default_factory=list)

    def warnings(self) -> list[str]:
        out = list(self.notes)
        if self.bad_acc_count:
            first = ", ".join(str(r) for r in self.bad_acc_rows[:5])
            out.append(f"{self.file}: {self.bad_acc_count} row(s) whose accelerometer read nan, zero or beyond "
                       f"+-{self.limits.acc_g:g} g (lines {first}{', ...' if self.bad_acc_count > 5 else ''}) were "
                       f"filtered by the gyro alone")
        if self.bad_gyro_count:
            first = ", ".join(str(r) for r in self.bad_gyro_rows[:5])
            out.append(f"{self.file}: {self.bad_gyro_count} row(s) whose gyro read beyond +-{self.limits.gyro_dps:g} "
                       f"deg/s (lines {first}{', ...' if self.bad_gyro_count > 5 else ''}) were skipped; the filter "
                       f"predicted through them")
        return out

    def _note(self, rows: list[int], lines) -> None:
        rows.extend(int(r) for r in list(lines)[: max(0, 5 - len(rows))])


def read_imu_chunks(path: str | os.PathLike, chunk_rows: int = 65536, acc_unit: str | None = None,
                    gyro_unit: str | None = None, bad_acc: str = "refuse",
                    report: ImuReport | None = None, check: bool = True, bad_gyro: str = "refuse",
                    limits: ImuLimits | None = None, fmt: LogFormat | None = None,
                    axis: str | None = None) -> Iterator[ImuChunk]:
    """Read and check a 6-axis log chunk by chunk (see the module doc); ``axis``: only the
    columns the filter about it reads are needed (the others read 0); ``fmt`` gives its
    layout and units (``acc_unit``/``gyro_unit``, if given, override the format's);
    ``check`` runs :func:`check_units` on the first chunk. ``bad_gyro``: ``refuse`` or
    ``skip`` a row whose gyro is beyond ``limits``; ``bad_acc``: ``refuse`` or ``predict``
    (gyro only) through a row whose accelerometer is nan, zero or beyond ``limits``."""
    fmt = fmt or LogFormat()
    if acc_unit is not None or gyro_unit is not None:
        fmt = dataclasses.replace(fmt, acc_unit=acc_unit or fmt.acc_unit, gyro_unit=gyro_unit or fmt.gyro_unit)
    if bad_acc not in ("refuse", "predict") or bad_gyro not in ("refuse", "skip"):
        raise ParameterError(f"bad_acc must be 'refuse' or 'predict', bad_gyro 'refuse' or 'skip'; got {bad_acc!r}, "
                             f"{bad_gyro!r}")
    file = str(path)
    lim = limits or ImuLimits()
    rep = report if report is not None else ImuReport(file=file)
    rep.limits = lim
    if fmt.angle_unit != "deg":
        raise InputError(file, f"an angle unit ({fmt.angle_unit}) does not apply to a 6-axis log (its angles come "
                         f"from the accelerometer)")
    with CsvLog(path, fmt, "t, gx, gy, gz, ax, ay, az") as log:
        header = log.header
        tname = None if fmt.rate_hz is not None else "t"
        need = ((tname,) if tname else ()) + (GYRO_COLUMNS + ACC_COLUMNS if axis is None else axis_columns(axis))
        missing = [n for n in need if n not in header]
        if missing:
            what = (f"a 6-axis log needs t [{fmt.time_unit}], gx, gy, gz [{fmt.gyro_unit}] and ax, ay, az "
                    f"[{fmt.acc_unit}]" if axis is None else f"the filter about {axis} needs "
                    f"{', '.join(need)} (t [{fmt.time_unit}], {fmt.gyro_unit}, {fmt.acc_unit})")
            raise InputError(file, f"missing column(s) {', '.join(repr(m) for m in missing)}: {what}; the header has "
                             f"{', '.join(repr(h) for h in header if h) or 'nothing'}", row=1)
        absent = [c for c in GYRO_COLUMNS + ACC_COLUMNS if c not in header]
        if absent:
            rep.notes.append(f"{file}: no column(s) {', '.join(absent)}: read as 0 (the filter about {axis} does not "
                             f"use them; the single-axis premise goes unchecked)")
        names = ((tname,) if tname else ()) + tuple(c for c in GYRO_COLUMNS + ACC_COLUMNS if c in header)
        required = {n for n in names if n == tname or n in GYRO_COLUMNS}
        if fmt.rate_hz is not None and "t" in header:
            rep.notes.append(f"{file}: the time stamps in column 't' are not used: t = k / {fmt.rate_hz:g} Hz")
        g_scale, a_scale = GYRO_UNITS[fmt.gyro_unit], ACC_UNITS[fmt.acc_unit]
        checks = ImuChecks(file, fmt, lim, bad_acc, bad_gyro, rep)
        times = TimeCheck(file, fmt, tname, None)
        first_chunk = True
        for raw in log.chunks(list(names), required, chunk_rows):
            n = len(raw)
            if n:
                v = raw.values
                tr = v[tname] if tname else None
                zero = np.zeros(n)
                gyro = np.column_stack([v.get(c, zero) for c in GYRO_COLUMNS])
                acc = np.column_stack([v.get(c, zero) for c in ACC_COLUMNS])
                keep = check_imu_rows(file, raw.lines, tr, times, gyro, acc, checks)
                t, lines = times.seconds(tr, n), raw.lines  # skipped rows keep their slot of k / rate
                if keep is not None:  # rows skipped: the next step spans them
                    t, lines, gyro, acc = t[keep], lines[keep], gyro[keep], acc[keep]
                times.after(t, lines, float(tr[-1]) if tr is not None else None)
                rep.notes.extend(times.notes)
                times.notes.clear()
                if raw.error is None and len(lines):
                    chunk = ImuChunk(int(lines[0]), t, gyro * g_scale if g_scale != 1.0 else gyro,
                                     acc * a_scale if a_scale != 1.0 else acc, lines.copy())
                    if first_chunk and check:
                        check_units(chunk, fmt.acc_unit, fmt.gyro_unit, file)
                    first_chunk = False
                    rep.rows += len(lines)
                    yield chunk
            if raw.error is not None:
                if raw.error.file is None:
                    raw.error.file = file
                raise raw.error
        if rep.rows == 0:
            raise InputError(file, "no data rows after the header")


@dataclass(frozen=True)
class ImuChecks:
    """What :func:`check_imu_rows` checks a 6-axis log's rows against."""

    file: str
    fmt: LogFormat
    limits: ImuLimits
    bad_acc: str
    bad_gyro: str
    report: ImuReport


def check_imu_rows(file: str, lines: np.ndarray, t_raw: np.ndarray | None, times: TimeCheck, gyro: np.ndarray,
                   acc: np.ndarray, checks: ImuChecks) -> np.ndarray | None:
    """The value checks of a chunk of 6-axis rows, in the log's units (one place for them):
    time stamps that do not increase; a gyro beyond what a MEMS gyro reads (refused, or
    with ``bad_gyro="skip"`` the row is dropped); an accelerometer that reads nan, zero or
    beyond its limit (refused, or with ``bad_acc="predict"`` set to nan in ``acc``).
    Counts the repairs in the report; returns the rows to keep (None: all)."""
    n = len(lines)
    rep, lim, u = checks.report, checks.limits, checks.fmt
    g_max = lim.gyro_dps / GYRO_UNITS[u.gyro_unit]  # the limits in the log's own units
    a_max = lim.acc_g * STANDARD_GRAVITY / ACC_UNITS[u.acc_unit]
    wild_g = ~(np.abs(gyro) <= g_max).all(axis=1)
    wild_a = (np.abs(acc) > a_max).any(axis=1)
    no_acc = np.isnan(acc).any(axis=1) | np.all(acc == 0.0, axis=1) | wild_a
    bad_t = times.bad_steps(t_raw) if t_raw is not None else np.zeros(n, bool)
    never = np.zeros(n, bool)
    i, which = first_bad(bad_t, wild_g if checks.bad_gyro == "refuse" else never,
                         no_acc & ~wild_g if checks.bad_acc == "refuse" else never)
    if which == 0:
        raise times.error(t_raw, i, int(lines[i]))
    if which == 1:
        k = int(np.argmax(~(np.abs(gyro[i]) <= g_max)))
        raise InputError(file, f"{float(gyro[i, k])!r} {u.gyro_unit} is beyond what a MEMS gyro reads "
                         f"(+-{lim.gyro_dps:g} deg/s): a fault, not a motion; use {setting('bad_gyro', 'skip')} "
                         f"to skip such rows (or give the part's {setting('gyro_range')})", row=int(lines[i]),
                         column=GYRO_COLUMNS[k])
    if which == 2:
        if wild_a[i]:
            k = int(np.argmax(np.abs(acc[i]) > a_max))
            raise InputError(file, f"{float(acc[i, k])!r} {u.acc_unit} is beyond what a MEMS "
                             f"accelerometer reads (+-{lim.acc_g:g} g): raw counts (convert them to "
                             f"m/s^2 or g), or a fault (use {setting('bad_acc', 'predict')} to filter such rows "
                             f"by the gyro alone)", row=int(lines[i]), column=ACC_COLUMNS[k])
        what = "reads zero (ax, ay, az all 0)" if np.all(acc[i] == 0.0) else "has no reading (nan or empty)"
        empty = np.flatnonzero(np.isnan(acc[i]))
        raise InputError(file, f"the accelerometer {what}: no tilt in it; use {setting('bad_acc', 'predict')} to "
                         f"filter such rows by the gyro alone", row=int(lines[i]),
                         column=ACC_COLUMNS[empty[0]] if len(empty) else None)
    keep = None
    if wild_g.any():  # bad_gyro == "skip"
        rep.bad_gyro_count += int(wild_g.sum())
        rep._note(rep.bad_gyro_rows, lines[wild_g])
        keep = ~wild_g
    acc_rep = no_acc & ~wild_g
    if acc_rep.any():  # bad_acc == "predict"
        k = np.flatnonzero(acc_rep)
        rep.bad_acc_count += len(k)
        rep._note(rep.bad_acc_rows, lines[k])
        acc[k] = np.nan
    return keep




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
                             f"{len(mag)} rows), where gravity alone is {GRAVITY_MPS2 if acc_unit == 'm/s2' else 1:g}: "
                             f"the log looks like it is in {other}; use {setting('acc_unit', other)}")
        raise InputError(file, f"the accelerometer's magnitude is {med:.3g} {acc_unit} (median of the first "
                         f"{len(mag)} rows): neither m/s^2 nor g (raw counts?); convert it to m/s^2 or g")
    ratio = _gyro_to_acc_turn_ratio(chunk)
    if ratio is not None:
        other = "rad/s" if gyro_unit == "deg/s" else "deg/s"
        if ratio < 1 / 8 and gyro_unit == "deg/s" or ratio > 8 and gyro_unit == "rad/s":
            raise InputError(file, f"the gyro turns the sensor {1 / ratio if ratio < 1 else ratio:.0f} times "
                             f"{'less' if ratio < 1 else 'more'} than the accelerometer's direction shows (first "
                             f"{len(chunk.t)} rows): it looks like {other}; use {setting('gyro_unit', other)}")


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
                             f"direction: choose {setting('up')} as one of the other axes")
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


def disturbance_var_deg2(acc: np.ndarray, gravity_mps2: float = GRAVITY_MPS2, weight: float = 1.0) -> np.ndarray:
    """Extra variance [deg^2] of an accelerometer's tilt reading from its magnitude: a
    magnitude d m/s^2 away from g means the body accelerates by at least d, which tilts
    the reading by up to about d/g rad; ``weight`` scales it (0: off)."""
    a = np.asarray(acc, dtype=float)
    # the norm written out, not np.linalg.norm: one row (a stream) and many (a log) then
    # round alike, so `stream` and `filter` give the same bits
    mag = np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1] + a[..., 2] * a[..., 2])
    d = np.degrees((mag - gravity_mps2) / gravity_mps2)
    return weight * (d * d)
