"""Writing estimates: CSV columns chunk by chunk (the shortest text that reads back as the
same float64, or a fixed number of significant digits), whole or not at all, and the units
sidecar (``est.csv.json``) that declares each column's unit."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from tiltfusion.files import atomic_write

__all__ = ["CsvWriter", "WriteBehind", "precision_format", "write_csv", "units_path", "write_units", "read_units",
           "ESTIMATE_UNITS", "OUTPUT_UNITS", "in_output_unit"]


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


class WriteBehind:
    """A :class:`CsvWriter` run in a thread, one chunk in flight: the caller reads and filters
    chunk k while chunk k-1 is written (polars' writer releases the GIL, so the two take two
    cores). :meth:`write` first waits for the write before it and raises that one's error
    (a full disk); the caller may refill the buffers of chunk k-2 once write(k-1) returns. On
    leaving, the last write finishes, also after an error, before the file is closed."""

    def __init__(self, writer: CsvWriter):
        from concurrent.futures import ThreadPoolExecutor

        self.writer = writer
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="tiltfusion-write")
        self._pending = None

    def write(self, data: dict[str, np.ndarray]) -> None:
        self.wait()
        self._pending = self._pool.submit(self.writer.write, data)

    def wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def __enter__(self) -> "WriteBehind":
        return self

    def __exit__(self, kind, *exc) -> None:
        try:
            if kind is None:
                self.wait()
            else:
                with contextlib.suppress(BaseException):  # the error being raised is the one to tell
                    self.wait()
        finally:
            self._pool.shutdown(wait=True)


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
