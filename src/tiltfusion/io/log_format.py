"""How a log is laid out and in which units: :class:`LogFormat` (the command line's --columns,
--no-header, --delimiter, --time-unit, --rate, --gyro-unit, --angle-unit, --acc-unit), the
units a log may be in and tiltfusion's names for its columns. Read by :mod:`.csv_fast`."""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltfusion.geometry import GRAVITY_MPS2

__all__ = ["LogFormat", "TIME_UNITS", "GYRO_UNITS", "ANGLE_UNITS", "ACC_UNITS", "COLUMN_NAMES", "DELIMITERS",
           "STANDARD_GRAVITY", "SLOW_STEP_WARN_S", "SLOW_STEP_REFUSE_S"]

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
