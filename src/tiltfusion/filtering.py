"""The filtering loops of `tiltfusion filter`, one place for every kind of log: a
single-axis log (t, gyro, incl) through the 2-state or the model-matched filter
(:func:`filter_single_log`, or the RTS smoother: :func:`smooth_single_log`); a 6-axis
log (:func:`filter_imu_log`) through the single-axis filter on the accelerometer's tilt
(``axis``), or the 3-D tilt filter (``tilt2d``, ``smooth`` for the offline mode).
Read and filtered chunk by chunk (the smoothers hold the log), written atomically."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from .errors import InputError, ParameterError, setting
from .estimators.adaptive import CHI2_1DOF_999, AdaptiveTiltKalman
from tiltfusion.io.log_writers import WriteBehind
from tiltfusion.io.logs import (ESTIMATE_UNITS, CsvWriter, LogFormat, LogReport, atomic_write, in_output_unit,
                                precision_format, read_log_chunks, read_window, write_csv, write_units)

if TYPE_CHECKING:  # the 3-D filter's module loads with filter_imu_log (a single-axis filter needs none of it)
    from .estimators.tilt3d import TiltEstimates

__all__ = ["filter_single_log", "smooth_single_log", "filter_imu_log", "TILT2D_COLUMNS", "AXIS_COLUMNS",
           "AxisPremise", "axis_premise_warning"]

Echo = Callable[[str], None]


def _estimate_columns(est, output_unit: str) -> dict[str, np.ndarray]:
    """The single-axis estimate columns (ESTIMATE_UNITS) in the output unit."""
    data = {"t": est.t, "angle": est.angle, "rate": est.rate, "drift": est.drift,
            "angle_std": est.angle_std, "drift_std": est.drift_std}
    return in_output_unit(data, ESTIMATE_UNITS, output_unit)[0]


def filter_single_log(log: str, out: str, profile, params, *, matched=None, fmt: LogFormat | None = None,
                      chunk_rows: int = 65536, output_unit: str = "deg", precision: int | None = None,
                      plot: str | None = None, echo: Echo = lambda m: None,
                      progress: Callable[[int, int], None] | None = None) -> int:
    """Filter a single-axis log chunk by chunk into ``out`` (written whole or not at all) with
    the 2-state filter of ``params`` (KalmanParams), or the model-matched filter of ``matched``
    (MatchedParams) when given; ``plot``: a PNG too. Warnings and the summary line go to
    ``echo``, ``progress(bytes read, file size)`` after each chunk. Returns the rows filtered."""
    import os

    from tiltfusion.estimators import Estimates, TiltKalman
    from tiltfusion.tuning.policy import matched_filter, matched_summary, ranges_seen

    fmt = fmt or LogFormat()
    kf = TiltKalman(params) if matched is None else matched_filter(matched)
    seen = [math.inf, -math.inf, math.inf, -math.inf]
    report = LogReport(file=log)
    keep = [] if plot else None
    total = os.path.getsize(log)
    bufs: list = [None, None]  # chunk k is filtered into one set while k-1 is written (WriteBehind)
    writer_of = lambda f: WriteBehind(CsvWriter(f, tuple(ESTIMATE_UNITS), precision_format(precision)))  # noqa: E731
    with atomic_write(out) as f, writer_of(f) as writer:
        for k, chunk in enumerate(read_log_chunks(log, profile, chunk_rows=chunk_rows, report=report, fmt=fmt)):
            n = len(chunk.t)
            if bufs[k % 2] is None or len(bufs[k % 2].t) != n:  # two sets for the whole log
                bufs[k % 2] = Estimates(*(np.empty(n) for _ in range(8)))
            if matched is None:
                est = kf.run(chunk.t, chunk.gyro, chunk.incl, out=bufs[k % 2] if keep is None else None)
            else:
                est = kf.run(chunk.t, chunk.gyro, chunk.incl)
            seen[0], seen[1] = min(seen[0], float(np.min(chunk.gyro))), max(seen[1], float(np.max(chunk.gyro)))
            if np.isfinite(chunk.incl).any():
                seen[2] = min(seen[2], float(np.nanmin(chunk.incl)))
                seen[3] = max(seen[3], float(np.nanmax(chunk.incl)))
            writer.write(_estimate_columns(est, output_unit))
            if keep is not None:
                keep.append((chunk, est))
            if progress is not None:
                progress(report.bytes_read, total)
    for w in report.warnings():
        echo(f"warning: {w}")
    ranges_seen(profile, np.array(seen[:2]), np.array(seen[2:]), echo)
    p = params
    model = "random-walk drift" if math.isinf(p.drift_T_s) else f"first-order drift T={p.drift_T_s:g} s"
    what = matched_summary(matched) if matched is not None else \
        f"q_angle={p.q_angle:g}, q_drift={p.q_drift:g}, r={p.r:g}, {model}, {p.gyro_timing} gyro timing"
    fmt_note = fmt.describe()
    echo(f"filtered {report.rows} rows ({report.columns[1]}, {report.columns[2]}"
         f"{'; ' + fmt_note if fmt_note else ''}; time from {report.time_source}; sensors "
         f"'{profile.name}'; {what}; angles in {output_unit})")
    if keep is not None:
        from tiltfusion.plots.figures import plot_estimates

        est = Estimates.concatenate([e for _, e in keep])
        plot_estimates(plot, est.t, np.concatenate([c.gyro for c, _ in keep]),
                       np.concatenate([c.incl for c, _ in keep]), est, title=Path(log).name)
    return report.rows


def smooth_single_log(log: str, out: str, profile, params, *, matched=None, fmt: LogFormat | None = None,
                      output_unit: str = "deg", precision: int | None = None, plot: str | None = None,
                      echo: Echo = lambda m: None) -> int:
    """:func:`filter_single_log`'s offline twin: the whole log through the Rauch-Tung-Striebel
    smoother (of the model-matched filter's model where ``matched`` is given). Returns the rows."""
    from tiltfusion.estimators.rts import smooth
    from tiltfusion.tuning.policy import matched_filter, matched_summary, ranges_seen

    data, report, _ = read_window(log, profile, None, fmt=fmt)
    if matched is not None:
        est = matched_filter(matched).smooth(data.t, data.gyro, data.incl)
    else:
        est = smooth(params, data.t, data.gyro, data.incl)
    write_csv(out, _estimate_columns(est, output_unit), tuple(ESTIMATE_UNITS), precision_format(precision))
    for w in report.warnings():
        echo(f"warning: {w}")
    ranges_seen(profile, data.gyro, data.incl, echo)
    what = matched_summary(matched) if matched is not None else \
        f"q_angle={params.q_angle:g}, q_drift={params.q_drift:g}, r={params.r:g}"
    echo(f"smoothed {report.rows} rows (Rauch-Tung-Striebel; {what})")
    if plot:
        from tiltfusion.plots.figures import plot_estimates

        plot_estimates(plot, est.t, data.gyro, data.incl, est, title=f"{Path(log).name} (smoothed)")
    return report.rows

AXIS_COLUMNS = ("t", "angle", "rate", "drift", "angle_std", "drift_std")
TILT2D_COLUMNS = ("t", "pitch", "roll", "up_x", "up_y", "up_z", "qw", "qx", "qy", "qz", "bias_x", "bias_y",
                  "bias_z", "tilt_std", "bias_std_x", "bias_std_y", "bias_std_z", "at_rest")
#: the units of the --tilt2d columns (the .json sidecar; --output-unit rad turns deg into rad)
TILT2D_UNITS = {"t": "s", "pitch": "deg", "roll": "deg", "up_x": "1", "up_y": "1", "up_z": "1", "qw": "1", "qx": "1",
                "qy": "1", "qz": "1", "bias_x": "deg/s", "bias_y": "deg/s", "bias_z": "deg/s", "tilt_std": "deg",
                "bias_std_x": "deg/s", "bias_std_y": "deg/s", "bias_std_z": "deg/s", "at_rest": "bool"}
AXIS_UNITS = {"t": "s", "angle": "deg", "rate": "deg/s", "drift": "deg/s", "angle_std": "deg", "drift_std": "deg/s"}


class AxisPremise:
    """Checks the single-axis premise of ``--axis``, chunk after chunk: the sensor turns
    about ``axis`` only (and about the vertical, which leaves the tilt alone).

    In 0.1-s windows the accelerometer's mean direction u stands for up. Only the gyro
    rate along n = u x e_a (across both the axis and up) moves up out of the plane the
    single-axis model turns it in; its RMS is the *off-axis rate*, set beside the rate
    about the axis. The *out-of-plane tilt* asin(u . e_a) says how far the axis itself is
    from horizontal. The premise fails (:meth:`verdict` gives the warning) when the
    off-axis rate exceeds OFF_AXIS_RATIO of the on-axis one (and OFF_AXIS_MIN_DPS), or
    when more than OUT_OF_PLANE_SHARE of the windows tilt the axis beyond OUT_OF_PLANE_DEG.
    """

    WINDOW_S = 0.1
    OFF_AXIS_RATIO = 0.5
    OFF_AXIS_MIN_DPS = 5.0
    OUT_OF_PLANE_DEG = 25.0
    OUT_OF_PLANE_SHARE = 0.05

    def __init__(self, axis: str):
        from tiltfusion.io.imu_logs import AXES

        self.e_a = np.eye(3)[AXES.index(axis)]
        self.axis = axis
        self.off2 = self.on2 = 0.0
        self.n = 0
        self.windows = self.out_of_plane = 0
        self.max_out_deg = 0.0

    def add(self, t: np.ndarray, gyro: np.ndarray, acc: np.ndarray) -> None:
        ok = np.all(np.isfinite(acc), axis=1)
        t, gyro, acc = t[ok], gyro[ok], acc[ok]
        if len(t) < 2:
            return
        w = max(1, int(round(self.WINDOW_S / float(np.median(np.diff(t))))))
        m = len(t) // w
        if m == 0:
            return
        u = acc[: m * w].reshape(m, w, 3).mean(1)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        along = np.abs(u @ self.e_a)
        out_deg = np.degrees(np.arcsin(np.clip(along, 0, 1)))
        self.windows += m
        self.out_of_plane += int(np.sum(out_deg > self.OUT_OF_PLANE_DEG))
        self.max_out_deg = max(self.max_out_deg, float(out_deg.max()))
        nrm = np.cross(u, self.e_a)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
        g = gyro[: m * w].reshape(m, w, 3)
        self.off2 += float(np.sum(np.einsum("mwk,mk->mw", g, nrm) ** 2))
        self.on2 += float(np.sum((g @ self.e_a) ** 2))
        self.n += m * w

    @property
    def off_axis_rms_dps(self) -> float:
        return math.sqrt(self.off2 / self.n) if self.n else 0.0

    @property
    def on_axis_rms_dps(self) -> float:
        return math.sqrt(self.on2 / self.n) if self.n else 0.0

    def verdict(self, file: str) -> str | None:
        """None when the log fits the premise; else the warning, with its figures."""
        off, on = self.off_axis_rms_dps, self.on_axis_rms_dps
        share = self.out_of_plane / self.windows if self.windows else 0.0
        turns = off > max(self.OFF_AXIS_MIN_DPS, self.OFF_AXIS_RATIO * on)
        leans = share > self.OUT_OF_PLANE_SHARE
        if not (turns or leans):
            return None
        return (f"{file}: the sensor does not turn about {self.axis} alone (off-axis gyro rate {off:.3g} deg/s RMS "
                f"against {on:.3g} deg/s about {self.axis}; the {self.axis} axis tilts up to {self.max_out_deg:.0f} "
                f"deg from horizontal, beyond {self.OUT_OF_PLANE_DEG:g} deg in {100 * share:.0f} % of the time): "
                f"the single-axis angle is not a tilt in this motion; use {setting('tilt3d')} for 3-D motion")


def axis_premise_warning(log: str, axis: str, *, acc_unit: str = "m/s2", gyro_unit: str = "deg/s",
                         chunk_rows: int = 65536) -> str | None:
    """:class:`AxisPremise` over a whole 6-axis log: None when it turns about ``axis``
    alone, else the warning (for `tune --axis`, which would fit noise to 3-D motion)."""
    from tiltfusion.io.imu_logs import read_imu_chunks

    premise = AxisPremise(axis)
    for c in read_imu_chunks(log, chunk_rows=chunk_rows, acc_unit=acc_unit, gyro_unit=gyro_unit, bad_acc="predict",
                             axis=axis):
        premise.add(c.t, c.gyro, c.acc)
    return premise.verdict(log)


def filter_imu_log(log: str, out: str, *, axis: str | None, up: str, tilt2d: bool, smooth: bool, acc_unit: str,
                   gyro_unit: str, bad_acc: str, fixed_r: bool, rest: bool, plot: str | None, chunk_rows: int,
                   kalman_params: Callable, echo: Callable[[str], None], fmt: LogFormat | None = None,
                   output_unit: str = "deg", precision: int | None = None,
                   tilt3d_params: Callable | None = None, bad_gyro: str = "refuse",
                   gyro_range: float | None = None, acc_offset: np.ndarray | None = None,
                   latency_s: float = 0.0) -> list[str]:
    """Filter a 6-axis log into ``out`` (and ``plot``); returns the files written.
    ``kalman_params()`` gives the single-axis filter's parameters (options, profile),
    ``tilt3d_params()`` the 3-D filter's (profile or tuned; default: Tilt3DParams());
    ``fmt`` the log's layout and units, ``output_unit`` the estimates' angle unit (the
    ``.json`` sidecar says it), ``precision`` the significant digits (None: all).
    Every estimate written is finite: one that is not (an input the checks let through)
    is an error naming its row, and nothing is written. ``acc_offset`` (3,) [m/s^2], a
    calibrated accelerometer offset, is subtracted from every reading; ``latency_s`` [s], the
    sensor's lag behind the motion, is compensated (estimators/latency.py; the 3-D filter only)."""
    # the 6-axis rooms load here, not with the module: a single-axis filter needs none of them
    from tiltfusion.estimators.latency import compensate_latency
    from tiltfusion.estimators.tilt3d import Tilt3D, Tilt3DParams
    from tiltfusion.io.imu_logs import (AXES, ImuLimits, ImuReport, TiltUnwrapper, accel_tilt_deg, disturbance_var_deg2,
                                        read_imu_chunks)

    if (axis is None) == (not tilt2d):
        raise ParameterError(f"a 6-axis log (gx, gy, gz, ax, ay, az): give {setting('axis')} x|y|z for the tilt "
                             f"about one axis, or {setting('tilt2d')} for pitch and roll in any motion" if axis is None
                             else f"{setting('axis')} and {setting('tilt2d')} exclude each other")
    if Path(out).resolve() == Path(log).resolve():
        raise ParameterError(f"the output {out} must not be the input log")
    report = ImuReport(file=log)
    chunks = read_imu_chunks(log, chunk_rows=chunk_rows, acc_unit=acc_unit, gyro_unit=gyro_unit,
                             bad_acc=bad_acc, bad_gyro=bad_gyro, report=report, fmt=fmt, axis=axis if not tilt2d else None,
                             limits=ImuLimits() if gyro_range is None else ImuLimits(gyro_dps=gyro_range))
    if acc_offset is not None:
        chunks = _less_offset(chunks, np.asarray(acc_offset, dtype=float))
    wfmt = precision_format(precision)
    units = TILT2D_UNITS if tilt2d else AXIS_UNITS
    conv = lambda cols: in_output_unit(cols, units, output_unit)[0]  # noqa: E731
    keep: list | None = [] if plot else None
    if tilt2d:
        params = tilt3d_params() if tilt3d_params is not None else Tilt3DParams(rest=rest)
        if fixed_r:
            params = params.replace(acc_mag_weight=0.0, acc_gate=math.inf, vel_gate=math.inf)
        f = Tilt3D(params)
        # chunk k-1 is written while chunk k is read and filtered (each chunk's estimates are fresh arrays)
        with atomic_write(out) as fh, WriteBehind(CsvWriter(fh, TILT2D_COLUMNS, wfmt)) as writer:
            if smooth:  # the offline mode needs the whole log
                parts = list(chunks)
                t = np.concatenate([c.t for c in parts])
                gyro = np.concatenate([c.gyro for c in parts])
                est = f.smooth(t, gyro, np.concatenate([c.acc for c in parts]))
                if latency_s:
                    compensate_latency(est, gyro, latency_s, offline=True)
                lines = np.concatenate([c.lines for c in parts])
                writer.write(conv(_finite(est.columns(), lines, log)))
                if keep is not None:
                    keep.append(est)
            else:
                for c in chunks:
                    est = f.run(c.t, c.gyro, c.acc)
                    if latency_s:
                        compensate_latency(est, c.gyro, latency_s, offline=False)
                    writer.write(conv(_finite(est.columns(), c.lines, log)))
                    if keep is not None:
                        keep.append(est)
        what = (f"pitch and roll ({'offline smoother' if smooth else 'online filter'}; "
                + (f"latency {1000 * latency_s:g} ms compensated; " if latency_s else "") +
                f"{'fixed' if fixed_r else 'adaptive'} accelerometer weight; rest detection {'on' if rest else 'off'})")
    else:
        if smooth:
            raise ParameterError(f"{setting('smooth')} with {setting('axis')}: the accelerometer's single-axis filter "
                                 f"has no offline mode; use {setting('tilt2d')} {setting('smooth')}")
        if axis not in AXES:
            raise ParameterError(f"{setting('axis')} must be x, y or z, got {axis!r}")
        kp = kalman_params()
        kf = AdaptiveTiltKalman(kp, chi2_gate=math.inf if fixed_r else CHI2_1DOF_999)
        unwrap = TiltUnwrapper()
        j = AXES.index(axis)
        accel_tilt_deg(np.zeros((0, 3)), axis, up)  # refuse axis == up before writing anything
        premise = AxisPremise(axis)
        with atomic_write(out) as fh, WriteBehind(CsvWriter(fh, AXIS_COLUMNS, wfmt)) as writer:
            for c in chunks:
                premise.add(c.t, c.gyro, c.acc)
                incl = unwrap(accel_tilt_deg(c.acc, axis, up))
                extra = np.zeros(len(c.t)) if fixed_r else np.nan_to_num(disturbance_var_deg2(c.acc))
                est = kf.run(c.t, c.gyro[:, j], incl, extra_var=extra)
                writer.write(conv(_finite({"t": est.t, "angle": est.angle, "rate": est.rate, "drift": est.drift,
                                           "angle_std": est.angle_std, "drift_std": est.drift_std}, c.lines, log)))
                if keep is not None:
                    keep.append((c.gyro[:, j], incl, est))
        what = (f"tilt about {axis} ({up} up) from the accelerometer; q_angle={kp.q_angle:g}, "
                f"q_drift={kp.q_drift:g}, r={kp.r:g}, {'fixed' if fixed_r else 'adaptive'} accelerometer weight")
    warnings = report.warnings()
    if not tilt2d:
        verdict = premise.verdict(log)
        warnings += [verdict] if verdict else []
    if acc_offset is not None:
        echo(f"note: the calibrated accelerometer offset {np.round(acc_offset, 4).tolist()} m/s^2 is subtracted")
    for w in warnings:
        echo(f"warning: {w}")
    write_units(out, in_output_unit({}, units, output_unit)[1], written_by="tiltfusion filter", log=str(log))
    note = fmt.describe() if fmt is not None else ""
    echo(f"filtered {report.rows} rows of a 6-axis log ({what}{'; ' + note if note else ''}; angles in {output_unit})")
    files = [out]
    if keep is not None:
        if tilt2d:
            from tiltfusion.plots.figures import plot_tilt

            plot_tilt(plot, _concat(keep), title=Path(log).name)
        else:
            from .estimators import Estimates
            from tiltfusion.plots.figures import plot_estimates

            est = Estimates.concatenate([e for _, _, e in keep])
            plot_estimates(plot, est.t, np.concatenate([g for g, _, _ in keep]),
                           np.concatenate([i for _, i, _ in keep]), est, title=Path(log).name)
        files.append(plot)
    return files


def _less_offset(chunks, offset: np.ndarray):
    for c in chunks:
        c.acc = c.acc - offset
        yield c


def _finite(columns: dict[str, np.ndarray], lines: np.ndarray, file: str) -> dict[str, np.ndarray]:
    """The columns, if every value is finite; else an error naming the first row that is not."""
    bad = np.zeros(len(lines), dtype=bool)
    for v in columns.values():
        v = np.asarray(v)
        if v.dtype.kind == "f":
            bad |= ~np.isfinite(v.reshape(len(lines), -1)).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        name = next(n for n, v in columns.items() if np.asarray(v).dtype.kind == "f" and
                    not np.isfinite(np.asarray(v).reshape(len(lines), -1)[k]).all())
        raise InputError(file, f"the filter's {name} is not finite at this row (t = {float(columns['t'][k])!r} s): an "
                         f"input the checks let through (a time step too large?); nothing written", row=int(lines[k]))
    return columns


def _concat(parts: list[TiltEstimates]) -> TiltEstimates:
    from tiltfusion.estimators.tilt3d import TiltEstimates

    if len(parts) == 1:
        return parts[0]
    return TiltEstimates(*(np.concatenate([getattr(p, f) for p in parts])
                           for f in ("t", "quat", "up", "bias", "tilt_cov_rad2", "bias_var_rad2", "nis", "at_rest")),
                         tilt_extra_rad2=np.concatenate([p.tilt_extra_rad2 for p in parts]))
