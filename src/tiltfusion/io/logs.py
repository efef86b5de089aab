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

Speed with the same guarantees: a log is read in blocks of whole lines; polars parses
each block (the fast path) and numpy checks it. Only a block polars cannot take as it is
(text in a number field, quotes, blank lines, short rows, bad bytes) goes through the
line-by-line reader, which finds the defect's exact line or reads what is fine there
(blank lines, quoted numbers, spaces). Blocks are re-cut into chunks of ``chunk_rows``
rows, so memory stays bounded however long the log is. Estimates are written with
the shortest text that reads back as the same float64 (``precision=None``), or with
a fixed number of significant digits.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from tiltfusion.errors import InputError, setting
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.files import atomic_write, remove_stale_temps  # noqa: F401  (re-exported: the log writers' home)
from tiltfusion.estimators.base import MAX_TIME_S
from tiltfusion.sensors.models import SensorProfile

__all__ = ["atomic_write", "remove_stale_temps", "check_time_stamp", "open_csv", "data_rows", "LogChunk", "LogReport", "read_log_chunks", "read_log", "read_window", "write_csv", "CsvWriter",
           "ValueLimits", "value_limits", "LogFormat", "CsvLog", "RawChunk", "write_units", "read_units",
           "TIME_UNITS", "GYRO_UNITS", "ANGLE_UNITS", "ACC_UNITS", "COLUMN_NAMES"]

STANDARD_GRAVITY = GRAVITY_MPS2  # [m/s^2], for g -> m/s^2
#: each unit a log may be in, and the factor to tiltfusion's unit (s, deg/s, deg, m/s^2)
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
GYRO_UNITS = {"deg/s": 1.0, "rad/s": 180.0 / math.pi}
ANGLE_UNITS = {"deg": 1.0, "rad": 180.0 / math.pi}
ACC_UNITS = {"m/s2": 1.0, "g": STANDARD_GRAVITY}
#: tiltfusion's names for a log's columns (what LogFormat.columns maps to the log's headers)
COLUMN_NAMES = ("t", "gyro", "incl", "gyro_v", "incl_v", "gx", "gy", "gz", "ax", "ay", "az", "truth")
DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab", " ": "whitespace"}
#: a median time step this long [s] is warned about, and this one refused (time stamps in ms read as s)
SLOW_STEP_WARN_S, SLOW_STEP_REFUSE_S = 1.0, 10.0


@dataclass(frozen=True)
class LogFormat:
    """How a log is laid out and in which units (the command line's --columns, --no-header,
    --delimiter, --time-unit, --rate, --gyro-unit, --angle-unit, --acc-unit).

    columns:     (tiltfusion name, the log's header) pairs, e.g. (("t", "time_ms"),)
    names:       a headerless file's column names, in order (``header=False``)
    delimiter:   ",", ";", "\t" or " " (any run of spaces and tabs); None: detected from line 1
    time_unit:   unit of the time stamps (s, ms, us, ns)
    rate_hz:     a log without time stamps: sample k is at t = k / rate_hz [Hz]
    gyro_unit:   gyro, gx, gy, gz in deg/s or rad/s
    angle_unit:  incl and a truth column in deg or rad
    acc_unit:    ax, ay, az in m/s2 or g
    """

    columns: tuple[tuple[str, str], ...] = ()
    names: tuple[str, ...] = ()
    header: bool = True
    delimiter: str | None = None
    time_unit: str = "s"
    rate_hz: float | None = None
    gyro_unit: str = "deg/s"
    angle_unit: str = "deg"
    acc_unit: str = "m/s2"

    def __post_init__(self):
        from tiltfusion.errors import ParameterError

        for what, value, units in (("time_unit", self.time_unit, TIME_UNITS), ("gyro_unit", self.gyro_unit, GYRO_UNITS),
                                   ("angle_unit", self.angle_unit, ANGLE_UNITS), ("acc_unit", self.acc_unit, ACC_UNITS)):
            if value not in units:
                raise ParameterError(f"{what} must be one of {', '.join(units)}, got {value!r}")
        if self.delimiter is not None and self.delimiter not in DELIMITERS:
            raise ParameterError(f"delimiter must be one of {', '.join(map(repr, DELIMITERS))}, got {self.delimiter!r}")
        if self.rate_hz is not None and not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz)
                                             and self.rate_hz > 0):
            raise ParameterError(f"rate_hz must be a finite number > 0 [Hz], got {self.rate_hz!r}")
        for name, _ in self.columns:
            if name not in COLUMN_NAMES:
                raise ParameterError(f"unknown column name {name!r} (tiltfusion's names: {', '.join(COLUMN_NAMES)})")
        targets = [n for n, _ in self.columns]
        for seq, what in ((targets, "mapped"), (list(self.names), "named")):
            dup = next((n for i, n in enumerate(seq) if n in seq[:i]), None)
            if dup is not None:
                raise ParameterError(f"column {dup!r} is {what} twice")
        if not self.header and not self.names:
            raise ParameterError("a headerless log needs its column names (names=...)")
        if self.header and self.names:
            raise ParameterError("names are for a headerless log (header=False); with a header, map columns "
                                 "as NAME=HEADER")

    @classmethod
    def parse(cls, columns: str | None, header: bool = True, **kw) -> "LogFormat":
        """From the text ``NAME=HEADER,...`` (a log with a header) or ``NAME,NAME,...`` (the
        columns of a headerless file, in order)."""
        from tiltfusion.errors import ParameterError

        items = [c.strip() for c in (columns or "").split(",") if c.strip()]
        if not header:
            if not items or any("=" in c for c in items):
                raise ParameterError("a headerless log needs its column names in order, e.g. t,gx,gy,gz,ax,ay,az")
            return cls(names=tuple(items), header=False, **kw)
        pairs = []
        for c in items:
            name, eq, hdr = c.partition("=")
            if not eq or not name.strip() or not hdr.strip():
                raise ParameterError(f"columns: {c!r} is not NAME=HEADER (a log with a header maps tiltfusion's "
                                     f"names to its own, e.g. t=time_ms,gyro=gyro_dps)")
            pairs.append((name.strip(), hdr.strip()))
        return cls(columns=tuple(pairs), **kw)

    def describe(self) -> str:
        """A short note of what differs from the plain format (for the summary line)."""
        out = []
        if self.rate_hz is not None:
            out.append(f"t = k / {self.rate_hz:g} Hz")
        elif self.time_unit != "s":
            out.append(f"t in {self.time_unit}")
        for unit, plain in ((self.gyro_unit, "deg/s"), (self.angle_unit, "deg"), (self.acc_unit, "m/s2")):
            if unit != plain:
                out.append(unit)
        return ", ".join(out)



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


def _pick(header: list[str], file: str, names: tuple[str, ...], what: str) -> tuple[str, int]:
    for n in names:
        if n in header:
            return n, header.index(n)
    raise InputError(file, f"missing column: need {' or '.join(repr(n) for n in names)} ({what}); "
                     f"the header has {', '.join(repr(h) for h in header if h) or 'nothing'} "
                     f"(map yours with NAME=HEADER columns)", row=1)


@contextlib.contextmanager
def open_csv(path: str | os.PathLike, expected: str):
    """Open a CSV log and read its header line (stripped names) with Python's csv module;
    ``expected`` names the columns for the message about an empty file. Yields
    ``(reader, header)``. (The line-by-line reader; logs are read by :class:`CsvLog`.)"""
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


@dataclass
class RawChunk:
    """Rows of named float columns as read, before any check of their values: ``lines``
    holds each row's file line; ``error`` is a defect found right after these rows (the
    caller checks the rows' values first, so the first defect of the file is the one told)."""

    lines: np.ndarray
    values: dict[str, np.ndarray]
    error: InputError | None = None

    def __len__(self) -> int:
        return len(self.lines)


_WS_RUN = re.compile(rb"[ \t]+")
_WS_EDGE = re.compile(rb"(?m)^ | (?=\r?$)")
_BOM = b"\xef\xbb\xbf"


def _not_utf8(file: str, e: UnicodeDecodeError, line: int) -> InputError:
    byte = e.object[e.start:e.start + 1].hex() if isinstance(e.object, bytes) else "?"
    return InputError(file, f"byte 0x{byte} is not UTF-8 text (save the log as UTF-8)", row=line)


class CsvLog:
    """An open log file: its header (as tiltfusion names, after the format's mapping), its
    delimiter, and :meth:`chunks` of named float columns (module doc: the fast path and
    the line-by-line path). Use as a context manager."""

    def __init__(self, path: str | os.PathLike, fmt: LogFormat | None = None, expected: str = "t, gyro, incl"):
        self.file = file = str(path)
        self.fmt = fmt = fmt or LogFormat()
        try:
            self._fh = open(path, "rb")
        except FileNotFoundError:
            raise InputError(file, "no such file") from None
        except IsADirectoryError:
            raise InputError(file, "is a directory, not a log file") from None
        try:
            self._read_header(expected)
        except BaseException:
            self._fh.close()
            raise

    def __enter__(self) -> "CsvLog":
        return self

    def __exit__(self, *exc) -> None:
        self._fh.close()

    def _read_header(self, expected: str) -> None:
        file, fmt, fh = self.file, self.fmt, self._fh
        first = fh.readline()
        if first.startswith(_BOM):
            first = first[len(_BOM):]
        while fmt.header and first and not first.strip():  # leading blank lines before the header
            first = fh.readline()
        if not first.strip():
            raise InputError(file, f"empty file: expected a header line with {expected}" if fmt.header
                             else f"empty file: expected rows of {', '.join(fmt.names)}")
        try:
            text = first.decode("utf-8").rstrip("\r\n")
        except UnicodeDecodeError as e:
            raise _not_utf8(file, e, 1) from None
        sep = fmt.delimiter
        if sep is None:  # the more frequent of , and ; on line 1, else tabs alone, else runs of blanks
            counts = {d: text.count(d) for d in (",", ";")}
            best = max(counts, key=counts.get)
            body = text.strip()
            sep = best if counts[best] else "\t" if "\t" in body and " " not in body else \
                " " if (" " in body or "\t" in body) else ","
        self.delimiter = sep
        fields = self._split(text)
        self.ncols = len(fields)
        if fmt.header:
            raw = [h.strip() for h in fields]
            self.first_line = 2
        else:
            if len(fmt.names) > self.ncols:
                raise InputError(file, f"{len(fmt.names)} column names given ({', '.join(fmt.names)}) but line 1 has "
                                 f"{self.ncols} field(s) with delimiter {DELIMITERS[sep]}", row=1)
            raw = list(fmt.names) + [""] * (self.ncols - len(fmt.names))
            self.first_line = 1
            fh.seek(0)
            if fh.read(3) != _BOM:
                fh.seek(0)
        for j, h in enumerate(raw):
            if h and h in raw[:j]:
                raise InputError(file, f"column name '{h}' appears twice (columns {raw.index(h) + 1} and {j + 1}): "
                                 f"rename one, so it is clear which is meant", row=1)
        names = list(raw)
        for name, hdr in fmt.columns:
            if hdr not in raw:
                raise InputError(file, f"missing column '{hdr}' (given for '{name}'); the header has "
                                 f"{', '.join(repr(h) for h in raw if h) or 'nothing'}", row=1)
            for k, n in enumerate(names):  # a column already named like a mapped one steps aside
                if n == name and raw[k] != hdr:
                    names[k] = ""
            names[raw.index(hdr)] = name
        self.header = names
        self.pos = fh.tell()

    def _split(self, text: str) -> list[str]:
        if self.delimiter == " ":
            return text.split()
        return next(csv.reader([text], delimiter=self.delimiter), [])

    def index(self, name: str) -> int:
        return self.header.index(name)

    def chunks(self, wanted: list[str], required: set[str], chunk_rows: int = 65536) -> Iterator[RawChunk]:
        """Chunks of exactly ``chunk_rows`` rows (the last may be shorter) of the columns
        ``wanted`` (names in :attr:`header`) as float64; ``required`` columns may not be
        empty or nan (the others read nan there)."""
        idx = [self.index(n) for n in wanted]
        # blocks of about chunk_rows lines, 4 MB at most: memory stays bounded (peak RSS measured)
        block_bytes = int(min(4 << 20, max(1 << 16, 64 * chunk_rows)))
        pending: list[RawChunk] = []
        count = 0
        line = self.first_line
        fh = self._fh
        while True:
            block = fh.read(block_bytes)
            if block and not block.endswith(b"\n"):
                block += fh.readline()
            if not block:
                break
            raw, nlines = self._parse_block(block, line, wanted, idx, required)
            line += nlines
            self.pos = fh.tell()
            pending.append(raw)
            count += len(raw)
            while count >= chunk_rows or (raw.error is not None and pending):
                out, pending, count = _take(pending, chunk_rows, wanted)
                yield out
                if out.error is not None:
                    return
        while pending:
            out, pending, count = _take(pending, chunk_rows, wanted)
            if len(out) or out.error is not None:
                yield out

    def _parse_block(self, block: bytes, line: int, wanted, idx, required) -> tuple[RawChunk, int]:
        """The rows of a block of whole lines, and its number of lines."""
        vals = self._parse_fast(block, wanted, idx)
        if vals is not None:
            ok = all(not np.isnan(vals[n]).any() for n in wanted if n in required) and \
                all(not np.isinf(v).any() for v in vals.values())
            if ok:  # one row per line (a blank line would be a row of nulls, refused above)
                n = len(vals[wanted[0]])
                return RawChunk(np.arange(line, line + n), vals), n
        return self._parse_slow(block, line, wanted, idx, required), block.count(b"\n")

    def _parse_fast(self, block: bytes, wanted, idx) -> dict[str, np.ndarray] | None:
        import polars as pl

        if not wanted or b'"' in block or b"\r" in block[:4096] and b"\r\n" not in block[:4096]:
            return None
        sep = self.delimiter
        if sep == " ":
            block = _WS_EDGE.sub(b"", _WS_RUN.sub(b" ", block))
        schema = {f"c{j}": (pl.Float64 if j in idx else pl.String) for j in range(self.ncols)}
        try:
            df = pl.read_csv(block, has_header=False, separator=sep, columns=sorted(set(idx)), schema=schema,
                             quote_char=None)
        except Exception:  # anything polars cannot take as it is: the line-by-line path tells what
            return None
        if block.count(sep.encode()) != df.height * (self.ncols - 1):  # a short, long or blank line
            return None
        return {n: df.get_column(f"c{j}").to_numpy().astype(np.float64, copy=False) for n, j in zip(wanted, idx)}

    def _parse_slow(self, block: bytes, line: int, wanted, idx, required) -> RawChunk:
        file = self.file
        error = None
        try:
            text = block.decode("utf-8")
        except UnicodeDecodeError as e:
            good = block[:e.start]
            bad_line = line + good.count(b"\n")
            error = _not_utf8(file, e, bad_line)
            text = good[:good.rfind(b"\n") + 1].decode("utf-8")
        rows: list[list[float]] = []
        lines: list[int] = []
        allow = [n not in required for n in wanted]
        try:
            for k, fields in enumerate(self._rows(text)):
                ln = line + k
                if fields is None:
                    continue
                if len(fields) < self.ncols:
                    raise InputError(file, f"has {len(fields)} field(s), the header has {self.ncols}"
                                     if self.fmt.header else f"has {len(fields)} field(s), line {self.first_line} "
                                     f"has {self.ncols}", row=ln)
                rows.append([_number(fields[j], file, ln, n, a) for n, j, a in zip(wanted, idx, allow)])
                lines.append(ln)
        except InputError as e:
            error = e
        arr = np.array(rows, dtype=float).reshape(len(rows), len(wanted))
        return RawChunk(np.array(lines, dtype=np.int64), {n: arr[:, k].copy() for k, n in enumerate(wanted)}, error)

    def _rows(self, text: str) -> Iterator[list[str] | None]:
        """The fields of each physical line of ``text`` (None for a blank line)."""
        for ln in text.splitlines() if self.delimiter == " " else _csv_lines(text, self.delimiter):
            if isinstance(ln, str):
                ln = ln.split()
            yield ln if ln and not (len(ln) == 1 and not ln[0].strip()) else None


def _csv_lines(text: str, sep: str) -> Iterator[list[str]]:
    """Python's csv reader over ``text``, one item per physical line (a quoted field that
    spans lines yields None for the lines it swallowed, so line numbers stay right)."""
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=sep)
    seen = 0
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as e:
            raise InputError(None, f"unreadable line ({e})") from None
        for _ in range(reader.line_num - seen - 1):
            yield []
        seen = reader.line_num
        yield row


def _take(pending: list[RawChunk], n: int, wanted) -> tuple[RawChunk, list[RawChunk], int]:
    """The first ``n`` rows of ``pending`` as one chunk (with the error of the part that
    ends it), and the rest."""
    out_lines, out_vals, got, error = [], {k: [] for k in wanted}, 0, None
    rest = list(pending)
    while rest and got < n:
        c = rest[0]
        need = n - got
        if len(c) <= need:
            rest.pop(0)
            out_lines.append(c.lines)
            for k in wanted:
                out_vals[k].append(c.values[k])
            got += len(c)
            if c.error is not None:
                error = c.error
                rest = []
                break
        else:
            out_lines.append(c.lines[:need])
            for k in wanted:
                out_vals[k].append(c.values[k][:need])
            rest[0] = RawChunk(c.lines[need:], {k: c.values[k][need:] for k in wanted}, c.error)
            got = n
    if not out_lines:
        out = RawChunk(np.zeros(0, np.int64), {k: np.zeros(0) for k in wanted}, error)
    elif len(out_lines) == 1:
        out = RawChunk(out_lines[0], {k: v[0] for k, v in out_vals.items()}, error)
    else:
        out = RawChunk(np.concatenate(out_lines), {k: np.concatenate(v) for k, v in out_vals.items()}, error)
    return out, rest, sum(len(c) for c in rest)


def check_time_stamp_error(tv: float, file: str, line: int, column: str = "t") -> InputError:
    return InputError(file, f"time stamp {tv!r} s is beyond +-{MAX_TIME_S:g} s (317 years): time stamps "
                      f"are seconds", row=line, column=column)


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


class CsvWriter:
    """Writes named float columns chunk by chunk into an already open text file.

    ``fmt`` None (default) writes each float64 as the shortest text that reads back as
    the same number (polars' writer); a printf format such as ``"%.10g"`` fixes the
    significant digits instead (``--precision``)."""

    def __init__(self, f: io.TextIOBase, columns: tuple[str, ...], fmt: str | None = None):
        self.f = f
        self.columns = columns
        self.fmt = fmt
        f.write(",".join(columns) + "\n")

    def write(self, data: dict[str, np.ndarray]) -> None:
        if self.fmt is not None:
            arr = np.column_stack([np.asarray(data[c], dtype=float) for c in self.columns])
            if len(arr):
                np.savetxt(self.f, arr, fmt=self.fmt, delimiter=",")
            return
        import polars as pl

        df = pl.DataFrame({c: np.asarray(data[c], dtype=np.float64) for c in self.columns})
        if not df.height:
            return
        # nan as "nan", as Python and numpy write it (polars would write NaN)
        gaps = [c for c in self.columns if np.isnan(df.get_column(c).to_numpy()).any()]
        if gaps:
            df = df.with_columns(pl.col(c).fill_nan(None) for c in gaps)
        raw = getattr(self.f, "buffer", None)
        if raw is not None and getattr(self.f, "encoding", "").lower().replace("-", "") in ("utf8", "ascii"):
            self.f.flush()  # straight to the bytes underneath: no str to build and encode
            df.write_csv(raw, include_header=False, null_value="nan")
        else:
            self.f.write(df.write_csv(include_header=False, null_value="nan"))

    def text(self, data: dict[str, np.ndarray]) -> str:
        """The rows :meth:`write` would write, as text (for a caller that writes it itself)."""
        buf = io.StringIO()
        CsvWriter.write(_Into(buf, self.columns, self.fmt), data)
        return buf.getvalue()


class _Into(CsvWriter):
    """A CsvWriter onto a text buffer without writing a header (for :meth:`CsvWriter.text`)."""

    def __init__(self, f: io.TextIOBase, columns: tuple[str, ...], fmt: str | None):
        self.f, self.columns, self.fmt = f, columns, fmt


def precision_format(digits: int | None) -> str | None:
    """CsvWriter's ``fmt`` for ``digits`` significant digits (None: full float64 precision)."""
    if digits is None:
        return None
    if not (isinstance(digits, int) and 1 <= digits <= 17):
        from tiltfusion.errors import ParameterError

        raise ParameterError(f"precision must be 1..17 significant digits, got {digits!r}")
    return f"%.{digits}g"


def write_csv(path: str | os.PathLike, data: dict[str, np.ndarray], columns: tuple[str, ...] | None = None,
              fmt: str | None = None) -> None:
    """Write columns to a CSV file atomically."""
    cols = tuple(data) if columns is None else columns
    with atomic_write(path) as f:
        CsvWriter(f, cols, fmt).write(data)


def units_path(path: str | os.PathLike) -> Path:
    """The units sidecar of an estimate file: ``est.csv`` -> ``est.csv.json``."""
    p = Path(path)
    return p.with_name(p.name + ".json")


def write_units(path: str | os.PathLike, units: dict[str, str], **about) -> Path:
    """Write the units of an estimate file's columns beside it (``est.csv.json``), the one
    place tiltfusion declares an output's units: ``{"columns": {"t": "s", "angle": "deg",
    ...}, ...about}``."""
    side = units_path(path)
    with atomic_write(side) as f:
        json.dump({"file": Path(path).name, "columns": units, **about}, f, indent=1)
        f.write("\n")
    return side


def read_units(path: str | os.PathLike) -> dict[str, str]:
    """The column units of an estimate file from its sidecar (empty if it has none)."""
    try:
        with open(units_path(path)) as f:
            return dict(json.load(f).get("columns", {}))
    except FileNotFoundError:
        return {}


#: the units of `tiltfusion filter`'s estimate columns (what the ``.json`` sidecar says)
ESTIMATE_UNITS = {"t": "s", "angle": "deg", "rate": "deg/s", "drift": "deg/s", "angle_std": "deg", "drift_std": "deg/s"}
OUTPUT_UNITS = ("deg", "rad")


def in_output_unit(data: dict[str, np.ndarray], units: dict[str, str], output_unit: str = "deg"
                   ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Columns in degrees (deg, deg/s) converted to ``output_unit`` (deg or rad), with
    their new units."""
    if output_unit not in OUTPUT_UNITS:
        from tiltfusion.errors import ParameterError

        raise ParameterError(f"output_unit must be 'deg' or 'rad', got {output_unit!r}")
    new = {c: (u.replace("deg", "rad") if output_unit == "rad" and u in ("deg", "deg/s") else u)
           for c, u in units.items()}
    if output_unit == "deg":
        return data, new
    k = math.pi / 180.0
    return {c: (np.asarray(v, dtype=float) * k if new.get(c) != units.get(c) else v) for c, v in data.items()}, new
