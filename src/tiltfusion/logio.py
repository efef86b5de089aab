"""Reading sensor logs and writing estimates: CSV in, CSV out, whole or not at all.

Input log (CSV with a header line; extra columns are ignored):

    t       time stamp [s], strictly increasing (irregular steps are fine)
    gyro    gyro rate [deg/s]            or  gyro_v  the gyro's output [V]
    incl    inclinometer angle [deg]     or  incl_v  the inclinometer's output [V]

Voltages are converted with the sensor profile's linear scales. Where both a unit and
a voltage column are present the unit column is used.

Repaired, and reported as warnings (exit code stays 0):
  * an empty or ``nan`` inclinometer field: that row is a prediction-only step;
  * an inclinometer reading at the edge of its range (saturated): likewise;
  * a gap in the time stamps longer than ``gap_factor`` times the median step: the filter
    predicts across it (its uncertainty grows) and the next reading corrects it.
Refused, with the file, row and column named (exit code 2): a missing column, text in a
number field, an empty ``t`` or ``gyro`` field, nan in ``t`` or ``gyro``, inf anywhere, an
empty file, a time stamp equal to or before the previous one or beyond +-1e10 s (not
seconds, and the filter's covariance would overflow), a value beyond the sensor's range
(or a voltage beyond the ADC's).

Logs are read in chunks of ``chunk_rows`` rows, so memory stays constant however long
the log is.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from .errors import InputError
from .estimators.base import MAX_TIME_S
from .sensors import SensorProfile

__all__ = ["atomic_write", "remove_stale_temps", "open_csv", "data_rows", "LogChunk", "LogReport", "read_log_chunks", "read_log", "write_csv", "CsvWriter",
           "ValueLimits", "value_limits"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_prefix(path: Path, pid: int | None = None) -> str:
    return f".{path.name}.{os.getpid() if pid is None else pid}."


def remove_stale_temps(path: str | os.PathLike) -> list[str]:
    """Remove the hidden temporary files of ``path`` left by writers that no longer run
    (a ``kill -9``, a power cut): ``.NAME.PID.XXXXXXXX.tmp`` whose PID is gone. A live
    writer's temp file is left alone. Returns the files removed."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    head = f".{path.name}."
    removed = []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for name in names:
        if not (name.startswith(head) and name.endswith(".tmp")):
            continue
        parts = name[len(head):-4].split(".")
        if len(parts) != 2 or not parts[0].isdigit():
            continue  # another file's temp (NAME.x), or not ours
        pid = int(parts[0])
        if pid == os.getpid() or _alive(pid):
            continue
        with contextlib.suppress(OSError):
            os.unlink(directory / name)
            removed.append(str(directory / name))
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True  # someone else's process: leave its file
    return True


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w"):
    """Open a temporary file beside ``path``; on success rename it over ``path``, on any
    error (also SIGTERM, which the command line turns into an exception) remove it, so a
    reader never sees half a file. A symlink is followed: the file it points to is
    replaced, the link stays. The temp file carries the writer's PID, so the next
    write of the same ``path`` removes one a killed writer left. An I/O error (a full
    disk) is raised naming ``path``."""
    shown = str(path)
    path = Path(os.path.realpath(path)) if os.path.islink(path) else Path(path)  # a link: update its file
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise InputError(shown, f"cannot write: directory '{directory}' does not exist")
    remove_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=directory)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a user expects an ordinary file
        try:
            with os.fdopen(fd, mode, **({"newline": ""} if "b" not in mode else {})) as f:
                yield f
            os.replace(tmp, path)
        except OSError as e:
            if e.filename:
                raise
            raise OSError(e.errno, f"cannot write: {e.strerror or e}", shown) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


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

    def warnings(self) -> list[str]:
        out = []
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


def value_limits(profile: SensorProfile, gname: str, iname: str) -> ValueLimits:
    """Limits for the gyro column ``gname`` (gyro, gyro_v) and inclinometer column ``iname``."""
    g, inc, adc = profile.gyro, profile.inclinometer, profile.adc
    if gname == "gyro":
        g_lims = (-g.range_dps, g.range_dps, "deg/s")
    else:
        g_lims = (0.0, adc.vref_v, "V")
    if iname == "incl":
        i_lims = (-inc.range_deg, inc.range_deg, "deg")
    else:
        i_lims = (min(inc.v_min_v, 0.0), max(inc.v_max_v, adc.vref_v), "V")
    # the inclinometer saturates at its range: readings there carry no information
    return ValueLimits(*g_lims, *i_lims, -inc.range_deg + 1e-9, inc.range_deg - 1e-9)


def _pick(header: list[str], file: str, names: tuple[str, ...], what: str) -> tuple[str, int]:
    for n in names:
        if n in header:
            return n, header.index(n)
    raise InputError(file, f"missing column: need {' or '.join(repr(n) for n in names)} ({what}); "
                     f"the header has {', '.join(repr(h) for h in header) or 'nothing'}", row=1)


@contextlib.contextmanager
def open_csv(path: str | os.PathLike, expected: str):
    """Open a CSV log and read its header line (stripped names); ``expected`` names the
    columns for the message about an empty file. Yields ``(reader, header)``."""
    file = str(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(file, "no such file") from None
    except IsADirectoryError:
        raise InputError(file, "is a directory, not a log file") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InputError(file, f"empty file: expected a header line with {expected}") from None
        except (csv.Error, UnicodeDecodeError) as e:
            raise InputError(file, f"not a CSV text file ({e})", row=1) from None
        yield reader, header


def data_rows(reader, file: str, ncols: int) -> Iterator[tuple[int, list[str]]]:
    """(file line, fields) of each data row after the header: blank lines are skipped, an
    unreadable line or one with fewer fields than the header is refused."""
    line = reader.line_num
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except (csv.Error, UnicodeDecodeError) as e:
            raise InputError(file, f"unreadable line ({e})", row=line + 1) from None
        line = reader.line_num
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        if len(row) < ncols:
            raise InputError(file, f"has {len(row)} field(s), the header has {ncols}", row=line)
        yield line, row


def read_log_chunks(path: str | os.PathLike, profile: SensorProfile, chunk_rows: int = 65536,
                    extra_columns: tuple[str, ...] = (), report: LogReport | None = None,
                    gap_factor: float = 5.0) -> Iterator[LogChunk]:
    """Read and check a log chunk by chunk; see the module doc for what is checked."""
    file = str(path)
    rep = report if report is not None else LogReport(file=file)
    with open_csv(path, "t, gyro, incl") as (reader, header):
        tname, ti = _pick(header, file, ("t",), "time stamps in s")
        gname, gi = _pick(header, file, ("gyro", "gyro_v"), "gyro rate in deg/s or gyro output in V")
        iname, ii = _pick(header, file, ("incl", "incl_v"), "inclinometer angle in deg or output in V")
        rep.columns = (tname, gname, iname)
        xi = []
        for name in extra_columns:
            if name not in header:
                raise InputError(file, f"missing column '{name}'", row=1)
            xi.append((name, header.index(name)))
        for name in (gname, iname):
            if name.endswith("_v") and profile.name == "generic":  # no scale to convert volts honestly
                raise InputError(file, f"column '{name}' is in volts and the generic profile has no scale "
                                 f"for it: name the sensors' profile (a preset or a .toml file)", row=1, column=name)
        g, inc = profile.gyro, profile.inclinometer
        g_lo, g_hi, g_unit, i_lo, i_hi, i_unit, sat_lo, sat_hi = value_limits(profile, gname, iname)
        ncols = len(header)
        t_prev = None
        steps: list[float] = []  # a running sample of steps for the gap test
        median_dt = None
        line = 1
        rows = data_rows(reader, file, ncols)
        done = False
        while not done:
            n = 0
            t = np.empty(chunk_rows)
            gy = np.empty(chunk_rows)
            ic = np.empty(chunk_rows)
            xs = {name: np.empty(chunk_rows) for name, _ in xi}
            first = line + 1
            while n < chunk_rows:
                try:
                    line, row = next(rows)
                except StopIteration:
                    done = True
                    break
                tv = check_time_stamp(_number(row[ti], file, line, tname, allow_missing=False), file, line, tname)
                gv = _number(row[gi], file, line, gname, allow_missing=False)
                iv = _number(row[ii], file, line, iname, allow_missing=True)
                if t_prev is not None:
                    step = tv - t_prev
                    if step <= 0:
                        what = "repeats the previous time stamp" if step == 0 else "goes backwards"
                        raise InputError(file, f"time {tv!r} s {what} ({t_prev!r} s)", row=line, column=tname)
                    if median_dt is not None and step > gap_factor * median_dt:
                        rep.gaps.append((line, step))
                    elif len(steps) < 101:
                        steps.append(step)
                        if len(steps) >= 5:
                            median_dt = float(np.median(steps))
                t_prev = tv
                if not (g_lo <= gv <= g_hi):
                    raise InputError(file, f"{gv!r} {g_unit} is beyond the gyro's range [{g_lo:g}, {g_hi:g}] "
                                     f"{g_unit} of profile '{profile.name}' (wrong unit, or use --sensors)",
                                     row=line, column=gname)
                if iv == iv and not (i_lo <= iv <= i_hi):
                    raise InputError(file, f"{iv!r} {i_unit} is beyond the inclinometer's range [{i_lo:g}, {i_hi:g}] "
                                     f"{i_unit} of profile '{profile.name}' (wrong unit, or use --sensors)",
                                     row=line, column=iname)
                t[n], gy[n], ic[n] = tv, gv, iv
                for name, j in xi:
                    xs[name][n] = _number(row[j], file, line, name, allow_missing=True)
                n += 1
            if n == 0 and rep.rows == 0 and done:
                raise InputError(file, "no data rows after the header")
            if n == 0:
                break
            t, gy, ic = t[:n], gy[:n], ic[:n]
            if gname == "gyro_v":
                gy = g.to_units(gy)
            if iname == "incl_v":
                ic = inc.to_units(ic)
            missing = ic != ic
            rep.missing_incl += int(missing.sum())
            sat = ~missing & ((ic <= sat_lo) | (ic >= sat_hi))
            if sat.any():
                rep.saturated_incl += int(sat.sum())
                ic = np.where(sat, np.nan, ic)
            rep.rows += n
            yield LogChunk(first, t, gy, ic, {k: v[:n] for k, v in xs.items()})


def check_time_stamp(tv: float, file: str, line: int, column: str = "t") -> float:
    """``tv`` if it is a time stamp the filters can take (see MAX_TIME_S), else InputError."""
    if not -MAX_TIME_S <= tv <= MAX_TIME_S:
        raise InputError(file, f"time stamp {tv!r} s is beyond +-{MAX_TIME_S:g} s (317 years): time stamps "
                         f"are seconds", row=line, column=column)
    return tv


def _number(text: str, file: str, line: int, column: str, allow_missing: bool) -> float:
    s = text.strip()
    if not s:
        if allow_missing:
            return math.nan
        raise InputError(file, "empty field", row=line, column=column)
    try:
        v = float(s)
    except ValueError:
        raise InputError(file, f"'{s}' is not a number", row=line, column=column) from None
    if v != v:
        if allow_missing:
            return math.nan
        raise InputError(file, "nan is not allowed here", row=line, column=column)
    if math.isinf(v):
        raise InputError(file, f"'{s}' is not a finite number", row=line, column=column)
    return v


def read_log(path: str | os.PathLike, profile: SensorProfile, extra_columns: tuple[str, ...] = (),
             report: LogReport | None = None) -> LogChunk:
    """Read a whole log into memory (see :func:`read_log_chunks`)."""
    parts = list(read_log_chunks(path, profile, extra_columns=extra_columns, report=report))
    return LogChunk(parts[0].first_row, np.concatenate([p.t for p in parts]),
                    np.concatenate([p.gyro for p in parts]), np.concatenate([p.incl for p in parts]),
                    {k: np.concatenate([p.extra[k] for p in parts]) for k in extra_columns})


class CsvWriter:
    """Writes named float columns chunk by chunk into an already open text file."""

    def __init__(self, f: io.TextIOBase, columns: tuple[str, ...], fmt: str = "%.10g"):
        self.f = f
        self.columns = columns
        self.fmt = fmt
        f.write(",".join(columns) + "\n")

    def write(self, data: dict[str, np.ndarray]) -> None:
        arr = np.column_stack([np.asarray(data[c], dtype=float) for c in self.columns])
        if len(arr):
            np.savetxt(self.f, arr, fmt=self.fmt, delimiter=",")


def write_csv(path: str | os.PathLike, data: dict[str, np.ndarray], columns: tuple[str, ...] | None = None) -> None:
    """Write columns to a CSV file atomically."""
    cols = tuple(data) if columns is None else columns
    with atomic_write(path) as f:
        CsvWriter(f, cols).write(data)
