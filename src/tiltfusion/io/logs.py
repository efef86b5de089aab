"""Reading sensor logs and writing estimates: CSV in, CSV out, whole or not at all.

Input log (CSV with a header line; extra columns are ignored):

    t       time stamp [s], strictly increasing (irregular steps are fine)
    gyro    gyro rate [deg/s]            or  gyro_v  the gyro's output [V]
    incl    inclinometer angle [deg]     or  incl_v  the inclinometer's output [V]

Voltages are converted with the sensor profile's linear scales. Where both a unit and
a voltage column are present the unit column is used.

Logs as users have them are described by a :class:`LogFormat`: a mapping of
tiltfusion's column names to the log's headers (or the names of a headerless file's
columns), the delimiter (comma, semicolon, tab or whitespace; detected from the first
line unless given), the units of the time stamps, gyro, angle and accelerometer
columns, and a fixed sampling rate for logs without time stamps (t = k / rate).

Repaired, and reported as warnings (exit code stays 0):
  * an empty or ``nan`` inclinometer field: that row is a prediction-only step;
  * an inclinometer reading at the edge of its range (saturated): likewise;
  * a gap in the time stamps longer than ``gap_factor`` times the median step: the filter
    predicts across it (its uncertainty grows) and the next reading corrects it;
  * a median time step of 1 s or more (time stamps in ms read as s?): a warning; of 10 s
    or more an error, as the filter's result would be nonsense.
Refused, with the file, row and column named (exit code 2): a missing column, a column
name that appears twice, text in a number field, an empty ``t`` or ``gyro`` field, nan in
``t`` or ``gyro``, inf anywhere, bytes that are not UTF-8, an empty file, a time stamp
equal to or before the previous one or beyond +-1e10 s (not seconds, and the filter's
covariance would overflow), a value beyond the sensor's range (or a voltage
beyond the ADC's).

The rooms of this module (their names are importable from here too): :mod:`.log_format`
(LogFormat and the units), :mod:`.csv_fast` (the block reader: polars' fast path, the
line-by-line path only to locate a defect), :mod:`.log_checks` (value ranges, time stamps),
:mod:`.log_writers` (estimates out, the units sidecar). This module reads single-axis logs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from tiltfusion.errors import InputError, setting
from tiltfusion.files import atomic_write, remove_stale_temps  # noqa: F401  (re-exported: the log writers' home)
from tiltfusion.io.csv_fast import CsvLog, RawChunk, _number, data_rows, open_csv  # noqa: F401
from tiltfusion.io.log_checks import (TimeCheck, ValueLimits, check_time_stamp, check_time_stamp_error,  # noqa: F401
                                      first_bad, value_limits)
from tiltfusion.io.log_format import (ACC_UNITS, ANGLE_UNITS, COLUMN_NAMES, DELIMITERS, GYRO_UNITS,  # noqa: F401
                                      SLOW_STEP_REFUSE_S, SLOW_STEP_WARN_S, STANDARD_GRAVITY, TIME_UNITS, LogFormat)
from tiltfusion.io.log_writers import (ESTIMATE_UNITS, OUTPUT_UNITS, CsvWriter, in_output_unit,  # noqa: F401
                                       precision_format, read_units, units_path, write_csv, write_units)
from tiltfusion.sensors.models import SensorProfile

__all__ = ["atomic_write", "remove_stale_temps", "check_time_stamp", "open_csv", "data_rows", "LogChunk", "LogReport", "read_log_chunks", "read_log", "read_window", "write_csv", "CsvWriter",
           "ValueLimits", "value_limits", "LogFormat", "CsvLog", "RawChunk", "write_units", "read_units",
           "TIME_UNITS", "GYRO_UNITS", "ANGLE_UNITS", "ACC_UNITS", "COLUMN_NAMES"]


@dataclass
class LogChunk:
    """Consecutive rows of a log. ``first_row`` is the file line number of row 0."""

    first_row: int
    t: np.ndarray
    gyro: np.ndarray
    incl: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class LogReport:
    """What reading a log found and repaired."""

    file: str
    rows: int = 0
    missing_incl: int = 0
    saturated_incl: int = 0
    gaps: list[tuple[int, float]] = field(default_factory=list)
    columns: tuple[str, str, str] = ("t", "gyro", "incl")
    #: where the time stamps came from: "t [s]", "time_ms [ms]", "k / 100 Hz"
    time_source: str = "t [s]"
    notes: list[str] = field(default_factory=list)
    bytes_read: int = 0

    def warnings(self) -> list[str]:
        out = list(self.notes)
        if self.missing_incl:
            out.append(f"{self.file}: {self.missing_incl} row(s) without an inclinometer reading "
                       f"were filtered as prediction-only steps")
        if self.saturated_incl:
            out.append(f"{self.file}: {self.saturated_incl} inclinometer reading(s) at the edge of its range "
                       f"(saturated) were skipped as prediction-only steps")
        for row, gap in self.gaps[:5]:
            out.append(f"{self.file}:{row}: gap of {gap:.3g} s in the time stamps, bridged by prediction")
        if len(self.gaps) > 5:
            out.append(f"{self.file}: {len(self.gaps) - 5} more gap(s)")
        return out


def _pick(header: list[str], file: str, names: tuple[str, ...], what: str) -> tuple[str, int]:
    for n in names:
        if n in header:
            return n, header.index(n)
    raise InputError(file, f"missing column: need {' or '.join(repr(n) for n in names)} ({what}); "
                     f"the header has {', '.join(repr(h) for h in header if h) or 'nothing'} "
                     f"(map yours with NAME=HEADER columns)", row=1)


def read_log_chunks(path: str | os.PathLike, profile: SensorProfile, chunk_rows: int = 65536,
                    extra_columns: tuple[str, ...] = (), report: LogReport | None = None,
                    gap_factor: float = 5.0, fmt: LogFormat | None = None) -> Iterator[LogChunk]:
    """Read and check a single-axis log chunk by chunk (``fmt``: its layout and units); see
    the module doc for what is checked. Values come out in s, deg/s and deg."""
    file = str(path)
    fmt = fmt or LogFormat()
    rep = report if report is not None else LogReport(file=file)
    if fmt.acc_unit != "m/s2":
        raise InputError(file, f"an accelerometer unit ({fmt.acc_unit}) does not apply to a single-axis log "
                         f"(t, gyro, incl)")
    with CsvLog(path, fmt, "t, gyro, incl") as log:
        header = log.header
        if fmt.rate_hz is not None:
            tname = None
            if "t" in header:
                rep.notes.append(f"{file}: the time stamps in column 't' are not used: t = k / {fmt.rate_hz:g} Hz")
            rep.time_source = f"k / {fmt.rate_hz:g} Hz"
        else:
            tname, _ = _pick(header, file, ("t",), f"time stamps in {fmt.time_unit}, or give the rate")
            hdr = dict((n, h) for n, h in fmt.columns).get("t", "t")
            rep.time_source = f"{hdr} [{fmt.time_unit}]"
        gname, _ = _pick(header, file, ("gyro", "gyro_v"), f"gyro rate in {fmt.gyro_unit} or gyro output in V")
        iname, _ = _pick(header, file, ("incl", "incl_v"), f"inclinometer angle in {fmt.angle_unit} or output in V")
        for name in (gname, iname):
            if name.endswith("_v") and profile.name == "generic":  # no scale to convert volts honestly
                raise InputError(file, f"column '{name}' is in volts and the generic profile has no scale "
                                 f"for it: name the sensors' profile (a preset or a .toml file)", row=1, column=name)
        if gname == "gyro_v" and fmt.gyro_unit != "deg/s":
            raise InputError(file, f"the gyro column is 'gyro_v' (volts, converted by the profile): a gyro unit of "
                             f"{fmt.gyro_unit} does not apply", row=1)
        if iname == "incl_v" and fmt.angle_unit != "deg":
            raise InputError(file, f"the inclinometer column is 'incl_v' (volts, converted by the profile): an angle "
                             f"unit of {fmt.angle_unit} does not apply", row=1)
        rep.columns = (tname or "t", gname, iname)
        xnames = []
        for name in extra_columns:
            if name not in header:
                raise InputError(file, f"missing column '{name}'", row=1)
            xnames.append(name)
        g, inc = profile.gyro, profile.inclinometer
        g_lo, g_hi, g_unit, i_lo, i_hi, i_unit, sat_lo, sat_hi = value_limits(profile, gname, iname, fmt)
        g_scale = GYRO_UNITS[fmt.gyro_unit] if gname == "gyro" else 1.0
        i_scale = ANGLE_UNITS[fmt.angle_unit] if iname == "incl" else 1.0
        x_scale = {n: (ANGLE_UNITS[fmt.angle_unit] if n == "truth" else 1.0) for n in xnames}
        wanted = ([tname] if tname else []) + [gname, iname] + [n for n in xnames if n not in (tname, gname, iname)]
        required = {n for n in (tname, gname) if n}
        times = TimeCheck(file, fmt, tname, rep.gaps, gap_factor)
        for raw in log.chunks(wanted, required, chunk_rows):
            n = len(raw)
            v = raw.values
            if n:
                tr = v[tname] if tname else None
                gv, iv = v[gname], v[iname]
                bad_t = times.bad_steps(tr) if tr is not None else np.zeros(n, bool)
                i, which = first_bad(bad_t, ~((gv >= g_lo) & (gv <= g_hi)), (iv == iv) & ~((iv >= i_lo) & (iv <= i_hi)))
                if i >= 0:
                    line = int(raw.lines[i])
                    if which == 0:
                        raise times.error(tr, i, line)
                    if which == 1:
                        raise InputError(file, f"{float(gv[i])!r} {g_unit} is beyond the gyro's range [{g_lo:g}, "
                                         f"{g_hi:g}] {g_unit} of profile '{profile.name}' (wrong unit, or use "
                                         f"{setting('sensors')})", row=line, column=gname)
                    raise InputError(file, f"{float(iv[i])!r} {i_unit} is beyond the inclinometer's range [{i_lo:g}, "
                                     f"{i_hi:g}] {i_unit} of profile '{profile.name}' (wrong unit, or use {setting('sensors')})",
                                     row=line, column=iname)
                t = times.seconds(tr, n)
                times.after(t, raw.lines, float(tr[-1]) if tr is not None else None)
                gy = g.to_units(gv) if gname == "gyro_v" else (gv * g_scale if g_scale != 1.0 else gv)
                ic = inc.to_units(iv) if iname == "incl_v" else (iv * i_scale if i_scale != 1.0 else iv)
                missing = ic != ic
                rep.missing_incl += int(missing.sum())
                sat = ~missing & ((ic <= sat_lo) | (ic >= sat_hi))
                if sat.any():
                    rep.saturated_incl += int(sat.sum())
                    ic = np.where(sat, np.nan, ic)
                first = int(raw.lines[0])
                rep.rows += n
                rep.bytes_read = log.pos
                rep.notes.extend(times.notes)
                times.notes.clear()
                if raw.error is None:
                    yield LogChunk(first, t, gy, ic, {k: v[k] * x_scale[k] if x_scale[k] != 1.0 else v[k]
                                                      for k in xnames})
            if raw.error is not None:
                raise _located(raw.error, file)
        if rep.rows == 0:
            raise InputError(file, "no data rows after the header" if fmt.header else "no data rows")


def _located(e: InputError, file: str) -> InputError:
    if e.file is None:
        e.file = file
    return e


def read_log(path: str | os.PathLike, profile: SensorProfile, extra_columns: tuple[str, ...] = (),
             report: LogReport | None = None, fmt: LogFormat | None = None) -> LogChunk:
    """Read a whole log into memory (see :func:`read_log_chunks`)."""
    return read_window(path, profile, None, extra_columns, fmt=fmt, report=report)[0]


def read_window(path: str | os.PathLike, profile: SensorProfile, seconds: float | None,
                extra_columns: tuple[str, ...] = (), fmt: LogFormat | None = None,
                report: LogReport | None = None) -> tuple[LogChunk, LogReport, bool]:
    """The first ``seconds`` of a log (all of it for None), read chunk by chunk so that no
    more than the window and one chunk is ever held; returns the rows, the report and
    whether the log was cut."""
    report = report if report is not None else LogReport(file=str(path))
    parts, cut = [], False
    for chunk in read_log_chunks(path, profile, extra_columns=extra_columns, report=report, fmt=fmt):
        if seconds is not None and parts and chunk.t[0] >= parts[0].t[0] + seconds:
            cut = True
            break
        parts.append(chunk)
        if seconds is not None and chunk.t[-1] >= parts[0].t[0] + seconds:
            cut = True
            break
    t = np.concatenate([p.t for p in parts])
    keep = slice(None) if seconds is None else t < t[0] + seconds
    cut = cut or (seconds is not None and not np.all(keep))
    data = LogChunk(parts[0].first_row, t[keep], np.concatenate([p.gyro for p in parts])[keep],
                    np.concatenate([p.incl for p in parts])[keep],
                    {k: np.concatenate([p.extra[k] for p in parts])[keep] for k in extra_columns})
    return data, report, cut
