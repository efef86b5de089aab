"""Filtering logs: one log (what `tiltfusion filter` does), many at once on local cores
(``--out-dir``, ``--jobs``), or a fleet's logs on a Dask cluster.

Every way runs the same per-file job, :func:`filter_log`, described by one
:class:`FilterJob` (the sensors, the filter options, the log's format, the output
unit). A bad file is reported in its :class:`FileResult` without stopping the others.

On a cluster (``pip install 'tiltfusion[cluster]'``)::

    from tiltfusion.batch import FilterJob, run_dask
    results = run_dask(["logs/a.csv", "logs/b.csv"], "est/", FilterJob(sensors="robot.toml"))

``run_dask`` uses dask.bag, so it runs on whatever scheduler is set up: a
``distributed.Client`` when one exists, else Dask's local processes (``scheduler=``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from tiltfusion.errors import InputError, ParameterError, TiltfusionError
from tiltfusion.io.logs import ESTIMATE_UNITS, LogFormat

__all__ = ["FilterJob", "FileResult", "filter_log", "run_file", "plan_outputs", "run_many", "run_dask",
           "format_summary", "kalman_params", "read_window", "AUTO_TUNE_WINDOW_S"]

#: `filter` tunes itself on at most this much of the start of a log [s]
AUTO_TUNE_WINDOW_S = 300.0

Echo = Callable[[str], None]


@dataclass(frozen=True)
class FilterJob:
    """Everything `tiltfusion filter` needs besides the file names.

    sensors:      preset name or TOML profile (its [filter] table sets the parameters)
    overrides:    KalmanParams fields given explicitly, as (name, value) pairs
    fmt:          the log's layout and units
    axis, up, tilt2d, bad_acc, bad_gyro, gyro_range, fixed_r, rest:  6-axis log options (docs/imu.md)
    smooth:       the offline smoother instead of the filter
    no_tune:      plain defaults instead of tuning on the log when nothing sets the parameters
    chunk_rows:   rows read and filtered at a time
    output_unit:  angles in the estimates in deg or rad (declared in the .json sidecar)
    precision:    significant digits of the numbers written (None: full float64 precision)
    two_state:    always the [angle, drift] filter, never the model-matched one
    latency_s:    6-axis --tilt3d: the sensor's readings lag the motion by this [s] (estimators/latency.py)
    """

    sensors: str = "generic"
    overrides: tuple[tuple[str, Any], ...] = ()
    fmt: LogFormat = field(default_factory=LogFormat)
    axis: str | None = None
    up: str = "z"
    tilt2d: bool = False
    bad_acc: str = "refuse"
    bad_gyro: str = "refuse"
    gyro_range: float | None = None
    fixed_r: bool = False
    rest: bool = True
    smooth: bool = False
    no_tune: bool = False
    chunk_rows: int = 65536
    output_unit: str = "deg"
    precision: int | None = None
    two_state: bool = False
    latency_s: float = 0.0


@dataclass
class FileResult:
    """What filtering one log did: rows, time, the tuning used, warnings, or the error."""

    log: str
    out: str
    rows: int = 0
    seconds: float = 0.0
    tuning: str = ""
    warnings: list[str] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    error: str | None = None


def kalman_params(sensors: str | None, overrides: dict):
    """Filter parameters: defaults, then the profile's [filter] section, then ``overrides``."""
    from tiltfusion.estimators import KalmanParams
    from tiltfusion.io.profile import load_filter_section

    values = {}
    if sensors is not None and Path(sensors).suffix.lower() == ".toml":
        values.update(load_filter_section(sensors))
    values.update({k: v for k, v in overrides.items() if v is not None})
    return KalmanParams(**values)


def read_window(log: str, profile, seconds: float | None, extra: tuple[str, ...] = (),
                fmt: LogFormat | None = None):
    """The first ``seconds`` of a log (all of it for None), read chunk by chunk, so a log
    larger than memory is never held whole; returns the rows, the report and whether it
    was cut."""
    from tiltfusion.io.logs import LogChunk, LogReport, read_log_chunks

    parts, report, cut = [], LogReport(file=log), False
    for chunk in read_log_chunks(log, profile, extra_columns=extra, report=report, fmt=fmt):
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
                    {k: np.concatenate([p.extra[k] for p in parts])[keep] for k in extra})
    return data, report, cut


def tune_summary(res) -> str:
    p = res.params
    drift = "random-walk drift" if math.isinf(p.drift_T_s) else \
        f"drift T={p.drift_T_s:.4g} s, C1={p.drift_c1_dps:.4g}, C2={p.drift_c2_dps:.4g} deg/s"
    expected = "" if res.expected is None else (
        f"expected angle RMSE {math.sqrt(res.expected_mse_deg2):.3g} deg under the identified model "
        f"({res.cost_ratio:.3g}x the model-matched filter's MSE), NEES {res.expected.nees:.3g}; ")
    return (f"q_angle={p.q_angle:.4g} deg^2/s, q_drift={p.q_drift:.4g} (deg/s)^2/s, r={p.r:.4g} deg^2, {drift}; "
            f"{expected}NIS mean {res.filter_consistency.mean:.3g}, {100 * res.filter_consistency.inside_95:.0f} % "
            f"inside the 95 % bounds; {res.seconds:.2f} s")


def ranges_seen(profile, gyro, incl, echo: Echo) -> None:
    """With the generic profile nothing is refused for range: say what the log holds."""
    if profile.name != "generic" or not len(gyro):
        return
    ok = np.isfinite(incl)
    inc = f"{np.min(incl[ok]):.4g} .. {np.max(incl[ok]):.4g} deg" if ok.any() else "no readings"
    echo(f"note: sensors 'generic' (no --sensors): the log's gyro spans {np.min(gyro):.4g} .. "
              f"{np.max(gyro):.4g} deg/s, its inclinometer {inc}; name the sensors for range checks")


def matched_params(sensors: str, options: dict, two_state: bool):
    """The profile's model-matched filter ([matched] table), unless ``two_state`` or a 2-state
    tuning (q_angle, q_drift, r in ``options``) is given."""
    from tiltfusion.estimators.matched import MatchedParams
    from tiltfusion.io.profile import load_matched_section

    if two_state or any(options.get(k) is not None for k in ("q_angle", "q_drift", "r")) \
            or Path(sensors).suffix.lower() != ".toml":
        return None
    table = load_matched_section(sensors)
    if not table:
        return None
    try:
        return MatchedParams(**table)
    except ParameterError as e:
        raise ParameterError(f"{sensors}: [matched]: {e}") from None


def matched_filter(p):
    from tiltfusion.estimators.matched import MatchedFilter

    return MatchedFilter(p)


def matched_summary(p) -> str:
    parts = [f"model-matched filter: q_angle={p.q_angle:.4g}, q_drift={p.q_drift:.4g}, incl_var={p.incl_var:.4g}, "
             f"corr {p.incl_corr_s:.3g} s, lag {p.incl_lag_s:.3g} s"]
    if math.isfinite(p.gyro_range_dps):
        parts.append(f"gyro clips at {p.gyro_range_dps:.4g} deg/s")
    if p.lever_arm_m > 0:
        parts.append(f"lever arm {p.lever_arm_m:.3g} m")
    if math.isfinite(p.robust_k):
        parts.append(f"Huber k={p.robust_k:g}")
    if p.held_readings:
        parts.append("held readings")
    return ", ".join(parts)


def choose_matched(data, res, prof, two_state: bool):
    """After tuning: the model-matched filter where it wins (tiltfusion.tuning.matched_fit.choose),
    with the ratio of expected angle MSEs, the reason and the fit's notes."""
    from tiltfusion.tuning.matched_fit import choose

    fit, ratio, why = choose(res, data.t, data.gyro, data.incl, prof.sensors.gyro.range_dps)
    if fit is None:
        return None, ratio, "", []
    return (fit.params if why and not two_state else None), ratio, why, fit.notes


def tune_before_filter(log: str, sensors: str, overrides: dict, fmt: LogFormat | None, echo: Echo,
                       two_state: bool = False):
    """`filter` with nothing to say how to filter: tune on (the start of) the log first;
    returns the 2-state parameters, the model-matched filter's (None: not used) and a word
    on the tuning."""
    from tiltfusion.io.profile import read_profile, tuning_inputs
    from tiltfusion.tuning.selftune import TuningError, tune

    prof = read_profile(sensors)
    data, _, cut = read_window(log, prof.sensors, AUTO_TUNE_WINDOW_S, fmt=fmt)
    span = f"the first {AUTO_TUNE_WINDOW_S:g} s of the log" if cut else "the log"
    try:
        res = tune(data.t, data.gyro, data.incl, **tuning_inputs(prof))
    except TuningError as e:
        echo(f"warning: cannot tune on {span} ({e}); filtered with the defaults (give --q-angle, "
             f"--q-drift, --r or a tuned profile)")
        return kalman_params(None, overrides), None, "defaults (tuning failed)"
    echo(f"no filter tuning given (no [filter] table, --q-angle, --q-drift or --r): tuned on {span}: "
         f"{tune_summary(res)} (--no-tune uses the defaults)")
    fixed = {k: v for k, v in overrides.items() if v is not None and k not in ("q_angle", "q_drift", "r")}
    params = res.params.replace(**fixed)
    matched, ratio, why, notes = (None, math.nan, "", []) if fixed else choose_matched(data, res, prof, two_state)
    for w in res.warnings:  # the 2-state filter's NIS does not matter where it is not used
        if matched is None or not w.startswith("filter NIS mean"):
            echo(f"warning: {w}")
    for n in notes:
        echo(f"note: {n}")
    if matched is not None:
        echo(f"using the model-matched filter: {why} (--two-state forces the 2-state filter)")
    elif why:
        echo(f"note: the model-matched filter would be better: {why} (--two-state given)")
    return params, matched, "tuned on the log" + (", model-matched" if matched is not None else "")


def _describe(p) -> str:
    return f"q_angle={p.q_angle:.4g}, q_drift={p.q_drift:.4g}, r={p.r:.4g}"


def filter_log(log: str, out: str, job: FilterJob, plot: str | None = None, echo: Echo | None = None,
               progress: Callable[[int, int], None] | None = None) -> FileResult:
    """Filter one log into ``out`` (and its ``.json`` units sidecar; ``plot``: a PNG too).
    Messages (warnings, the summary line) go to ``echo``; ``progress(done, total)`` is
    told the bytes read. Raises :class:`TiltfusionError` on bad input, writing nothing."""
    from tiltfusion.io.imu_logs import is_imu_header
    from tiltfusion.io.logs import in_output_unit, precision_format, write_units
    from tiltfusion.io.profile import load_filter_section
    from tiltfusion.sensors.models import get_profile

    t0 = time.perf_counter()
    res = FileResult(log=str(log), out=str(out))
    messages: list[str] = []

    def say(msg: str) -> None:
        messages.append(msg)
        if echo is not None:
            echo(msg)

    overrides = dict(job.overrides)
    kalman_params(job.sensors, overrides)  # bad parameters and profiles before anything else
    get_profile(job.sensors)
    precision_format(job.precision)
    if Path(out).resolve() == Path(log).resolve():
        raise ParameterError("the output must not be the input log")
    if not Path(log).is_file():
        raise InputError(str(log), "no such file" if not Path(log).exists() else "is not a log file")
    six_axis = job.axis is not None or job.tilt2d or is_imu_header(log, job.fmt)
    if six_axis:
        from tiltfusion.tuning.calibrate import imu_acc_offset
        from tiltfusion.io.imu_logs import ImuLimits
        from tiltfusion.filtering import filter_imu_log
        from tiltfusion.tuning.tune3d import filter_params

        limits = ImuLimits() if job.gyro_range is None else ImuLimits(gyro_dps=job.gyro_range)
        read = {"fmt": job.fmt, "bad_acc": job.bad_acc, "bad_gyro": job.bad_gyro, "limits": limits}
        tuned: list[str] = []  # what the 3-D self-tuning found: said once the log is filtered
        res.files = filter_imu_log(log, out, smooth=job.smooth, plot=plot, chunk_rows=job.chunk_rows,
                                   rest=job.rest, kalman_params=lambda: kalman_params(job.sensors, overrides),
                                   tilt3d_params=lambda: filter_params(log, job.sensors, tune=not job.no_tune,
                                                                       read_kwargs=read, echo=tuned.append,
                                                                       rest=job.rest),
                                   acc_offset=imu_acc_offset(job.sensors),
                                   echo=say, axis=job.axis, up=job.up, tilt2d=job.tilt2d, acc_unit=None,
                                   gyro_unit=None, bad_acc=job.bad_acc, bad_gyro=job.bad_gyro,
                                   gyro_range=job.gyro_range, fixed_r=job.fixed_r, fmt=job.fmt,
                                   output_unit=job.output_unit, precision=job.precision,
                                   latency_s=job.latency_s)
        for line in tuned:
            say(line)
        res.tuning = "3-D filter" if job.tilt2d else "accelerometer tilt"
        res.rows = next((int(m.split()[1]) for m in messages if m.startswith("filtered ")), 0)
    else:
        bad = [k for k, v in (("axis", job.axis), ("tilt2d", job.tilt2d), ("bad_acc", job.bad_acc != "refuse"),
                              ("bad_gyro", job.bad_gyro != "refuse"), ("gyro_range", job.gyro_range is not None),
                              ("fixed_r", job.fixed_r), ("rest", not job.rest), ("up", job.up != "z")) if v]
        if bad:
            raise ParameterError(f"{log} is a single-axis log (t, gyro, incl): "
                                 f"{', '.join(b.replace('_', '-') for b in bad)} appl{'ies' if len(bad) == 1 else 'y'} "
                                 f"to 6-axis logs only")
        profile = get_profile(job.sensors)
        params = kalman_params(job.sensors, overrides)
        res.tuning = "profile [filter]" if Path(job.sensors).suffix.lower() == ".toml" and \
            load_filter_section(job.sensors) else "options" if any(
                overrides.get(k) is not None for k in ("q_angle", "q_drift", "r")) else "defaults"
        matched = matched_params(job.sensors, overrides, job.two_state)
        if matched is not None:
            res.tuning = "profile [matched]"
        elif not job.no_tune and res.tuning == "defaults":
            params, matched, res.tuning = tune_before_filter(log, job.sensors, overrides, job.fmt, say, job.two_state)
        res.tuning += f" ({_describe(params)})" if matched is None else ""
        units = dict(ESTIMATE_UNITS)
        if job.smooth:
            _smooth_log(log, out, profile, params, plot, job, say, matched)
            res.rows = next((int(m.split()[1]) for m in messages if m.startswith("smoothed ")), 0)
        else:
            res.rows = _filter_single(log, out, profile, params, plot, job, say, progress, matched)
        write_units(out, in_output_unit({}, units, job.output_unit)[1], written_by="tiltfusion filter", log=str(log))
        res.files = [str(out)] + ([plot] if plot else [])
    res.seconds = time.perf_counter() - t0
    res.messages = messages
    res.warnings = [m[len("warning: "):] for m in messages if m.startswith("warning: ")]
    return res


def _filter_single(log, out, profile, params, plot, job: FilterJob, say: Echo, progress, matched=None) -> int:
    from tiltfusion.estimators import Estimates, TiltKalman
    from tiltfusion.io.logs import CsvWriter, LogReport, atomic_write, in_output_unit, precision_format, read_log_chunks

    kf = TiltKalman(params) if matched is None else matched_filter(matched)
    seen = [math.inf, -math.inf, math.inf, -math.inf]
    report = LogReport(file=log)
    keep = [] if plot else None
    cols = tuple(ESTIMATE_UNITS)
    total = os.path.getsize(log)
    buf = None
    with atomic_write(out) as f:
        writer = CsvWriter(f, cols, precision_format(job.precision))
        for chunk in read_log_chunks(log, profile, chunk_rows=job.chunk_rows, report=report, fmt=job.fmt):
            n = len(chunk.t)
            if buf is None or len(buf.t) != n:  # one set of buffers for the whole log
                buf = Estimates(*(np.empty(n) for _ in range(8)))
            if matched is None:
                est = kf.run(chunk.t, chunk.gyro, chunk.incl, out=buf if keep is None else None)
            else:
                est = kf.run(chunk.t, chunk.gyro, chunk.incl)
            seen[0], seen[1] = min(seen[0], float(np.min(chunk.gyro))), max(seen[1], float(np.max(chunk.gyro)))
            if np.isfinite(chunk.incl).any():
                seen[2] = min(seen[2], float(np.nanmin(chunk.incl)))
                seen[3] = max(seen[3], float(np.nanmax(chunk.incl)))
            data = {"t": est.t, "angle": est.angle, "rate": est.rate, "drift": est.drift,
                    "angle_std": np.sqrt(est.angle_var), "drift_std": np.sqrt(est.drift_var)}
            writer.write(in_output_unit(data, ESTIMATE_UNITS, job.output_unit)[0])
            if keep is not None:
                keep.append((chunk, est))
            if progress is not None:
                progress(report.bytes_read, total)
    for w in report.warnings():
        say(f"warning: {w}")
    ranges_seen(profile, np.array(seen[:2]), np.array(seen[2:]), say)
    p = params
    model = "random-walk drift" if math.isinf(p.drift_T_s) else f"first-order drift T={p.drift_T_s:g} s"
    what = matched_summary(matched) if matched is not None else \
        f"q_angle={p.q_angle:g}, q_drift={p.q_drift:g}, r={p.r:g}, {model}, {p.gyro_timing} gyro timing"
    fmt_note = job.fmt.describe()
    say(f"filtered {report.rows} rows ({report.columns[1]}, {report.columns[2]}"
        f"{'; ' + fmt_note if fmt_note else ''}; time from {report.time_source}; sensors "
        f"'{profile.name}'; {what}; angles in {job.output_unit})")
    if keep is not None:
        from tiltfusion.plots.figures import plot_estimates

        est = Estimates.concatenate([e for _, e in keep])
        plot_estimates(plot, est.t, np.concatenate([c.gyro for c, _ in keep]),
                       np.concatenate([c.incl for c, _ in keep]), est, title=Path(log).name)
    return report.rows


def _smooth_log(log: str, out: str, profile, params, plot: str | None, job: FilterJob, say: Echo,
                matched=None) -> None:
    """`filter --smooth`: the whole log through the RTS smoother (of the model-matched
    filter's model where it is used)."""
    from tiltfusion.io.logs import in_output_unit, precision_format, write_csv
    from tiltfusion.estimators.rts import smooth

    data, report, _ = read_window(log, profile, None, fmt=job.fmt)
    if matched is not None:
        est = matched_filter(matched).smooth(data.t, data.gyro, data.incl)
    else:
        est = smooth(params, data.t, data.gyro, data.incl)
    cols = {"t": est.t, "angle": est.angle, "rate": est.rate, "drift": est.drift,
            "angle_std": est.angle_std, "drift_std": est.drift_std}
    write_csv(out, in_output_unit(cols, ESTIMATE_UNITS, job.output_unit)[0], tuple(ESTIMATE_UNITS),
              precision_format(job.precision))
    for w in report.warnings():
        say(f"warning: {w}")
    ranges_seen(profile, data.gyro, data.incl, say)
    what = matched_summary(matched) if matched is not None else \
        f"q_angle={params.q_angle:g}, q_drift={params.q_drift:g}, r={params.r:g}"
    say(f"smoothed {report.rows} rows (Rauch-Tung-Striebel; {what})")
    if plot:
        from tiltfusion.plots.figures import plot_estimates

        plot_estimates(plot, est.t, data.gyro, data.incl, est, title=f"{Path(log).name} (smoothed)")


def run_file(log: str, out: str, job: FilterJob) -> FileResult:
    """:func:`filter_log` that reports a bad file in the result instead of raising (the
    per-file job of :func:`run_many` and :func:`run_dask`)."""
    t0 = time.perf_counter()
    try:
        return filter_log(log, out, job)
    except TiltfusionError as e:
        return FileResult(log=str(log), out=str(out), seconds=time.perf_counter() - t0, error=str(e))
    except Exception as e:  # a command-line check (click's UsageError) inside the job
        import click

        if not isinstance(e, click.ClickException):
            raise
        return FileResult(log=str(log), out=str(out), seconds=time.perf_counter() - t0, error=e.format_message())
    except OSError as e:
        name = f"{e.filename}: " if e.filename else ""
        return FileResult(log=str(log), out=str(out), seconds=time.perf_counter() - t0,
                          error=f"{name}{e.strerror or e}")


def plan_outputs(logs: Iterable[str], out_dir: str) -> list[tuple[str, str]]:
    """(log, estimate file) pairs: ``out_dir/<log's name>``; refuses two logs of one name
    and an output that is one of the logs, before any work."""
    logs = [str(p) for p in logs]
    d = Path(out_dir)
    if d.exists() and not d.is_dir():
        raise ParameterError(f"output folder '{out_dir}' is a file")
    pairs, seen = [], {}
    inputs = {Path(p).resolve() for p in logs}
    for log in logs:
        out = d / Path(log).name
        if out.name in seen:
            raise ParameterError(f"two logs are named '{out.name}' ({seen[out.name]} and {log}): their estimates "
                                 f"would overwrite each other in '{out_dir}'")
        seen[out.name] = log
        if out.resolve() in inputs:
            raise ParameterError(f"the estimates of {log} would overwrite the input log {out}: choose another "
                                 f"output folder")
        pairs.append((log, str(out)))
    return pairs


def run_many(pairs: list[tuple[str, str]], job: FilterJob, jobs: int = 1,
             done: Callable[[FileResult], None] | None = None) -> list[FileResult]:
    """Filter every (log, out) pair, ``jobs`` processes at a time; ``done`` is told of each
    file as it finishes. Results come back in the order of ``pairs``."""
    if not pairs:
        return []
    Path(pairs[0][1]).parent.mkdir(parents=True, exist_ok=True)
    results: dict[int, FileResult] = {}
    if jobs <= 1 or len(pairs) == 1:
        for k, (log, out) in enumerate(pairs):
            results[k] = run_file(log, out, job)
            if done is not None:
                done(results[k])
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("forkserver" if os.name == "posix" else "spawn")
        with ProcessPoolExecutor(max_workers=min(jobs, len(pairs)), mp_context=ctx) as pool:
            futures = {pool.submit(run_file, log, out, job): k for k, (log, out) in enumerate(pairs)}
            for fut in as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                if done is not None:
                    done(results[k])
    return [results[k] for k in range(len(pairs))]


def run_dask(logs: Iterable[str], out_dir: str, job: FilterJob | None = None,
             scheduler: str | None = "processes") -> list[FileResult]:
    """:func:`run_file` on every log with dask.bag (module doc). ``scheduler`` is Dask's
    ("processes", "threads", "sync"), or None for the active ``distributed.Client``."""
    try:
        import dask.bag as db
    except ImportError:  # pragma: no cover - the optional extra
        raise ParameterError("tiltfusion.batch.run_dask needs Dask: pip install 'tiltfusion[cluster]'") from None
    job = job or FilterJob()
    pairs = plan_outputs(logs, out_dir)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    bag = db.from_sequence(pairs, npartitions=max(1, len(pairs))).map(lambda p: run_file(p[0], p[1], job))
    return list(bag.compute(scheduler=scheduler) if scheduler else bag.compute())


def format_summary(results: list[FileResult]) -> str:
    """The table `filter --out-dir` prints: one row per log."""
    rows = [("log", "rows", "time [s]", "tuning", "warnings", "status")]
    for r in results:
        rows.append((Path(r.log).name, str(r.rows), f"{r.seconds:.2f}", r.tuning or "-", str(len(r.warnings)),
                     "ok" if r.error is None else "FAILED"))
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if k in (0, 3, 5) else c.rjust(w) for k, (c, w) in enumerate(zip(row, widths)))
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    failed = sum(r.error is not None for r in results)
    lines.append(f"{len(results) - failed} of {len(results)} log(s) filtered, {sum(r.rows for r in results)} rows"
                 + (f"; {failed} failed" if failed else ""))
    return "\n".join(lines)


def job_from(**kw) -> FilterJob:
    """A :class:`FilterJob` from keyword arguments, ignoring None (the command line's unset options)."""
    names = {f.name for f in dataclasses.fields(FilterJob)}
    return FilterJob(**{k: v for k, v in kw.items() if k in names and v is not None})
