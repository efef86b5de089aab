"""Where a stream's samples and estimates go: the recorder and the estimate files
(:class:`LiveCsv` and its kinds), the 3-D filter's pitch for the live view, the --axis premise
check and the terminal read-out."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np

from tiltfusion.errors import InputError
from tiltfusion.estimators import Estimate
from tiltfusion.io.logs import CsvWriter
from .samples import ESTIMATE_COLUMNS, FLUSH_EVERY_S, RECORD_FORMAT, Sample, StreamStats


class Sink(Protocol):
    def add(self, s: Sample, e: Estimate) -> None: ...

    def tick(self, stats: StreamStats) -> None: ...

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]: ...


class LiveCsv:
    """A CSV file written while a stream runs, through logio's :class:`CsvWriter`.

    Rows go to ``PATH.part``, flushed to disk every ``FLUSH_EVERY_S``; at a clean end
    (the source ended, Ctrl-C, SIGTERM, SIGHUP) it is renamed to ``PATH``. After an error
    or a kill the ``.part`` file stays, holding every row up to its last flush, so nothing
    recorded is thrown away (an empty one is removed, and so is any with
    ``keep_partial=False``: a replay's, which can be made again).
    """

    def __init__(self, path: str | os.PathLike, columns: tuple[str, ...], fmt: str | None = None):
        self.path = Path(path)
        if not (self.path.parent if str(self.path.parent) else Path(".")).is_dir():
            raise InputError(str(path), f"cannot write: directory '{self.path.parent}' does not exist")
        self.part = self.path.with_name(self.path.name + ".part")
        self._f: TextIO = open(self.part, "w", newline="")
        self._writer = CsvWriter(self._f, columns, fmt)
        self.columns = columns
        self.rows: list[tuple[float, ...]] = []
        self.written = 0
        self._next_flush = time.monotonic() + FLUSH_EVERY_S

    def append(self, row: tuple[float, ...]) -> None:
        self.rows.append(row)

    def flush(self) -> None:
        if self.rows:
            cols = np.array(self.rows, dtype=float).T
            data = self._columns(cols)
            for _ in range(100):
                try:
                    text = self._writer.text(data)
                    break
                except KeyboardInterrupt:
                    # polars' engine turns a stop signal that arrives while it formats into
                    # KeyboardInterrupt; StopSignals has recorded it already: format again
                    continue
            self._f.write(text)
            self.written += len(self.rows)
            self.rows.clear()
        self._f.flush()  # to the OS: survives Ctrl-C, a crash or a kill (no fsync: it can stall the loop)

    def _columns(self, cols: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(self.columns, cols))

    def tick(self, stats: StreamStats) -> None:
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + FLUSH_EVERY_S
            self.flush()

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]:
        self.flush()
        self._f.close()
        if complete:
            os.replace(self.part, self.path)
            return [str(self.path)]
        if self.written == 0 or not keep_partial:
            self.part.unlink(missing_ok=True)
            return []
        return [str(self.part)]


class RecordSink:
    """Records the raw samples as a log (t, then the received gyro and incl columns) that
    ``filter``, ``tune`` and ``stream --replay`` read: exactly, so they see the same samples."""

    def __init__(self, path: str | os.PathLike):
        self.path = path
        self.csv: LiveCsv | None = None

    def add(self, s: Sample, e: Estimate) -> None:
        if self.csv is None:  # the columns are known with the first sample
            self.csv = LiveCsv(self.path, ("t",) + s.columns, RECORD_FORMAT)
        self.csv.append((s.t,) + s.raw)

    def tick(self, stats: StreamStats) -> None:
        if self.csv is not None:
            self.csv.tick(stats)

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]:
        return self.csv.close(complete, keep_partial) if self.csv is not None else []


class EstimateSink(LiveCsv):
    """The estimates in ``tiltfusion filter``'s output format (same columns, same number
    format, standard deviations as numpy's sqrt of the variances), so the two compare equal."""

    def __init__(self, path: str | os.PathLike):
        super().__init__(path, ESTIMATE_COLUMNS)

    def add(self, s: Sample, e: Estimate) -> None:
        self.rows.append((s.t, e.angle, e.rate, e.drift, e.angle_var, e.drift_var))

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]:
        files = super().close(complete, keep_partial)
        if complete:  # the units sidecar, as `filter` writes it
            from tiltfusion.io.logs import ESTIMATE_UNITS, write_units

            write_units(self.path, dict(ESTIMATE_UNITS), written_by="tiltfusion stream")
        return files

    def _columns(self, cols: np.ndarray) -> dict[str, np.ndarray]:
        t, angle, rate, drift, angle_var, drift_var = cols
        return {"t": t, "angle": angle, "rate": rate, "drift": drift,
                "angle_std": np.sqrt(angle_var), "drift_std": np.sqrt(drift_var)}


class Tilt3DEstimateSink(LiveCsv):
    """The 3-D filter's estimates in `tiltfusion filter --tilt3d`'s format (its columns,
    number format and arithmetic), so the two compare equal; ``filt`` is the Tilt3D whose
    covariance gives the bias' standard deviations."""

    def __init__(self, path: str | os.PathLike, filt):
        from tiltfusion.filtering import TILT2D_COLUMNS

        super().__init__(path, TILT2D_COLUMNS)
        self.filt = filt

    def add(self, s: Sample, e) -> None:
        P = self.filt.P
        self.rows.append((s.t, e.pitch, e.roll, e.up_x, e.up_y, e.up_z, e.qw, e.qx, e.qy, e.qz, e.bias_x, e.bias_y,
                          e.bias_z, P[0, 0], P[1, 1], P[2, 2], P[3, 3], P[4, 4], float(e.at_rest),
                          self.filt.tilt_extra))

    def _columns(self, cols: np.ndarray) -> dict[str, np.ndarray]:
        from tiltfusion.estimators.tilt3d import TiltEstimates

        n = cols.shape[1]
        est = TiltEstimates(t=cols[0], quat=cols[6:10].T, up=cols[3:6].T, bias=cols[10:13].T,
                            tilt_cov_rad2=np.stack([cols[13], np.zeros(n), cols[14]], 1), bias_var_rad2=cols[15:18].T,
                            nis=np.full(n, np.nan), at_rest=cols[18] > 0.5, tilt_extra_rad2=cols[19])
        return est.columns()


class AxisPremiseSink:
    """`--axis`'s premise check (filtering.AxisPremise) on a stream, a second at a time."""

    def __init__(self, axis: str, block: int = 1000):
        from tiltfusion.filtering import AxisPremise

        self.premise = AxisPremise(axis)
        self.block = block
        self._t: list[float] = []
        self._imu: list[tuple[float, ...]] = []

    def add(self, s: Sample, e) -> None:
        self._t.append(s.t)
        self._imu.append(s.imu)
        if len(self._t) >= self.block:
            self._flush()

    def _flush(self) -> None:
        if self._t:
            v = np.asarray(self._imu, dtype=float)
            self.premise.add(np.asarray(self._t), v[:, :3], v[:, 3:])
            self._t, self._imu = [], []

    def tick(self, stats: StreamStats) -> None:
        pass

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]:
        self._flush()
        return []


class PitchView:
    """Hands a 3-D estimate to a single-axis sink (the live view) as pitch: angle = pitch,
    rate = gy less its bias, drift = the y bias, with the tilt's variance."""

    def __init__(self, sink):
        self.sink = sink

    def add(self, s: Sample, e) -> None:
        self.sink.add(s, Estimate(e.pitch, s.imu[1] - e.bias_y, e.bias_y, e.tilt_var))

    def tick(self, stats: StreamStats) -> None:
        self.sink.tick(stats)

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]:
        return self.sink.close(complete, keep_partial)

    def __getattr__(self, name):
        return getattr(self.sink, name)


class Readout:
    """A compact terminal read-out: one line rewritten in place 5 times a second on a
    terminal, or a line a second otherwise (a log file, a pipe)."""

    def __init__(self, out: TextIO | None = None, interval_s: float | None = None):
        self.out = out if out is not None else sys.stderr
        self.tty = bool(getattr(self.out, "isatty", lambda: False)())
        self.interval_s = interval_s if interval_s is not None else (0.2 if self.tty else 1.0)
        self._last: tuple[Sample, Estimate] | None = None
        self._next = 0.0
        self._shown = False

    def add(self, s: Sample, e: Estimate) -> None:
        self._last = (s, e)

    def text(self, stats: StreamStats) -> str:
        if self._last is None:
            return f"[{stats.state}] waiting for samples"
        s, e = self._last
        incl = "  --  " if s.incl != s.incl else f"{s.incl:+7.2f}"
        if hasattr(e, "pitch"):  # the 3-D filter
            return (f"t {s.t:9.2f} s  pitch {e.pitch:+7.2f} roll {e.roll:+7.2f} ±{math.sqrt(e.tilt_var):.2f}°  "
                    f"bias {e.bias_x:+.2f} {e.bias_y:+.2f} {e.bias_z:+.2f}°/s{'  at rest' if e.at_rest else ''} | "
                    f"{stats.line()}" + ("" if stats.state == "streaming" else f" [{stats.state}]"))
        return (f"t {s.t:9.2f} s  angle {e.angle:+7.2f} ±{e.angle_std:.2f}°  rate {e.rate:+7.1f}°/s  "
                f"drift {e.drift:+6.2f}°/s  | gyro {s.gyro:+7.1f} incl {incl} | {stats.line()}"
                + ("" if stats.state == "streaming" else f" [{stats.state}]"))

    def tick(self, stats: StreamStats) -> None:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.interval_s
            self.show(self.text(stats))

    def show(self, line: str) -> None:
        if self.out is None:
            return
        try:
            if self.tty:
                self.out.write("\r\x1b[K" + line)
                self._shown = True
            else:
                self.out.write(line + "\n")
            self.out.flush()
        except (OSError, ValueError):  # the terminal went away (SIGHUP) or was closed: the stream goes on
            self.out = None

    def clear(self) -> None:
        """Before another message: take the in-place line away."""
        if self._shown and self.out is not None:
            self._shown = False
            try:
                self.out.write("\r\x1b[K")
            except (OSError, ValueError):
                self.out = None

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]:
        self.clear()
        return []


