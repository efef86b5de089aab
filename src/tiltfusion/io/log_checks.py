"""The checks of a log's values, chunk after chunk: the range a column may hold under a
sensor profile (also the live stream's), time stamps that must increase, stay within
+-MAX_TIME_S and not look like milliseconds read as seconds, and the gaps between them."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tiltfusion.errors import InputError, setting
from tiltfusion.estimators.base import MAX_TIME_S
from tiltfusion.io.log_format import ANGLE_UNITS, GYRO_UNITS, SLOW_STEP_REFUSE_S, SLOW_STEP_WARN_S, LogFormat
from tiltfusion.sensors.models import SensorProfile

__all__ = ["ValueLimits", "value_limits", "check_time_stamp", "check_time_stamp_error", "first_bad", "TimeCheck"]


class ValueLimits(NamedTuple):
    """The values a log column may hold under a profile (what ``read_log_chunks`` checks,
    also used by the live stream): the gyro's and the inclinometer's range in the
    column's unit, and the inclinometer readings [deg] at or beyond which it is saturated."""

    g_lo: float
    g_hi: float
    g_unit: str
    i_lo: float
    i_hi: float
    i_unit: str
    sat_lo_deg: float
    sat_hi_deg: float


def value_limits(profile: SensorProfile, gname: str, iname: str, fmt: LogFormat | None = None) -> ValueLimits:
    """Limits for the gyro column ``gname`` (gyro, gyro_v) and inclinometer column ``iname``,
    in the log's units (``fmt``'s gyro and angle units)."""
    fmt = fmt or LogFormat()
    g, inc, adc = profile.gyro, profile.inclinometer, profile.adc
    if gname == "gyro":
        s = GYRO_UNITS[fmt.gyro_unit]
        g_lims = (-g.range_dps / s, g.range_dps / s, fmt.gyro_unit)
    else:
        g_lims = (0.0, adc.vref_v, "V")
    if iname == "incl":
        s = ANGLE_UNITS[fmt.angle_unit]
        i_lims = (-inc.range_deg / s, inc.range_deg / s, fmt.angle_unit)
    else:
        i_lims = (min(inc.v_min_v, 0.0), max(inc.v_max_v, adc.vref_v), "V")
    # the inclinometer saturates at its range: readings there carry no information
    return ValueLimits(*g_lims, *i_lims, -inc.range_deg + 1e-9, inc.range_deg - 1e-9)


def check_time_stamp_error(tv: float, file: str, line: int, column: str = "t") -> InputError:
    return InputError(file, f"time stamp {tv!r} s is beyond +-{MAX_TIME_S:g} s (317 years): time stamps "
                      f"are seconds", row=line, column=column)


def check_time_stamp(tv: float, file: str, line: int, column: str = "t") -> float:
    """``tv`` if it is a time stamp the filters can take (see MAX_TIME_S), else InputError."""
    if not -MAX_TIME_S <= tv <= MAX_TIME_S:
        raise InputError(file, f"time stamp {tv!r} s is beyond +-{MAX_TIME_S:g} s (317 years): time stamps "
                         f"are seconds", row=line, column=column)
    return tv


def first_bad(*checks: np.ndarray) -> tuple[int, int]:
    """(row, which check) of the first row where one of the boolean arrays ``checks`` is
    True (the earlier check wins within a row), or (-1, -1)."""
    best, which = -1, -1
    for k, bad in enumerate(checks):
        if bad.any():
            i = int(np.argmax(bad))
            if best < 0 or i < best:
                best, which = i, k
    return best, which


class TimeCheck:
    """Time stamps over a log, chunk after chunk: from a column (in the format's unit) or
    from a fixed rate; each must come after the one before; the median step is checked
    once (ms read as s) and gaps are found against it."""

    def __init__(self, file: str, fmt: LogFormat, column: str | None, report_gaps: list | None,
                 gap_factor: float = 5.0):
        self.file, self.fmt, self.column = file, fmt, column
        self.per_s = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}[fmt.time_unit]  # divide: 20 ms is 0.02 s exactly
        self.prev: float | None = None
        self.k = 0
        self.sample: list[float] = []
        self.median: float | None = None
        self.gaps = report_gaps
        self.gap_factor = gap_factor
        self.notes: list[str] = []
        self.checked = False
        self._last_s = math.nan

    def seconds(self, raw: np.ndarray | None, n: int) -> np.ndarray:
        """The chunk's time stamps [s] (raw: the column's values, or None with a rate)."""
        if raw is None:
            t = (self.k + np.arange(n)) / self.fmt.rate_hz
        else:
            t = raw / self.per_s if self.per_s != 1.0 else raw
        self.k += n
        return t

    def bad_steps(self, raw: np.ndarray) -> np.ndarray:
        """Rows whose raw time stamp is beyond +-MAX_TIME_S s or does not come after the
        previous one."""
        prev = raw[:-1] if self.prev is None else np.concatenate(([self.prev], raw[:-1]))
        bad = np.zeros(len(raw), bool)
        bad[len(raw) - len(prev):] = ~(raw[len(raw) - len(prev):] > prev)
        return bad | ~(np.abs(raw / self.per_s) <= MAX_TIME_S)

    def error(self, raw: np.ndarray, i: int, line: int) -> InputError:
        if not abs(float(raw[i]) / self.per_s) <= MAX_TIME_S:
            return check_time_stamp_error(float(raw[i]) / self.per_s, self.file, line, self.column or "t")
        before = raw[i - 1] if i else self.prev
        tv, u = float(raw[i]), self.fmt.time_unit
        what = "repeats the previous time stamp" if tv == before else "goes backwards"
        return InputError(self.file, f"time {tv!r} {u} {what} ({float(before)!r} {u})", row=line, column=self.column)

    def after(self, t: np.ndarray, lines: np.ndarray, raw_last: float | None) -> None:
        """Once a chunk's stamps passed: the median-step test (once) and the gaps."""
        if not len(t):
            return
        steps = np.diff(t) if self.prev is None else np.diff(np.concatenate(([self._last_s], t)))
        step_lines = lines[len(lines) - len(steps):]
        if len(self.sample) < 101 and len(steps):
            self.sample.extend(steps[: 101 - len(self.sample)].tolist())
            if len(self.sample) >= 5:
                self.median = float(np.median(self.sample))
                if not self.checked and self.column is not None:
                    self.checked = True
                    self._check_median(self.median, int(step_lines[0]))
        if self.median is not None and self.gaps is not None and len(steps):
            big = steps > self.gap_factor * self.median
            if big.any():
                self.gaps.extend((int(r), float(s)) for r, s in zip(step_lines[big], steps[big]))
        self.prev = raw_last if raw_last is not None else float(t[-1])
        self._last_s = float(t[-1])

    def _check_median(self, med: float, line: int) -> None:
        if med < SLOW_STEP_WARN_S:
            return
        u = self.fmt.time_unit
        hint = (f"time stamps in ms or us read as {u}? Give the log's time unit ({setting('time_unit')} ms|us|ns) "
                f"or its rate ({setting('rate_hz')} HZ)")
        if med >= SLOW_STEP_REFUSE_S:
            raise InputError(self.file, f"the median time step is {med:.4g} s: {hint}", row=line, column=self.column)
        self.notes.append(f"{self.file}: the median time step is {med:.4g} s: {hint}")
