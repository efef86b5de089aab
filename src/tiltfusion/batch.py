"""Filtering logs: one log (what `tiltfusion filter` does), many at once on local cores
(``--out-dir``, ``--jobs``), or a fleet's logs on a Dask cluster.

Every way runs the same per-file job, :func:`filter_log`, described by one
:class:`FilterJob` (the sensors, the filter options, the log's format, the output
unit). A bad file is reported in its :class:`FileResult` without stopping the others.
The command itself is one call, :func:`run_filter` on a :class:`FilterRequest`: which
settings go together, a robot log's model-aided filter, one log or many.

On a cluster (``pip install 'tiltfusion[cluster]'``)::

    from tiltfusion.batch import FilterJob, run_dask
    results = run_dask(["logs/a.csv", "logs/b.csv"], "est/", FilterJob(sensors="robot.toml"))

``run_dask`` uses dask.bag, so it runs on whatever scheduler is set up: a
``distributed.Client`` when one exists, else Dask's local processes (``scheduler=``).
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from tiltfusion.errors import InputError, OptionError, ParameterError, TiltfusionError, setting
from tiltfusion.io.logs import ESTIMATE_UNITS, LogFormat, read_window
from tiltfusion.tuning.policy import AUTO_TUNE_WINDOW_S, kalman_params, matched_params, tune_before_filter, tuning_source

__all__ = ["FilterRequest", "FilterOutcome", "run_filter", "filter_job",
           "FilterJob", "FileResult", "filter_log", "run_file", "plan_outputs", "run_many", "run_dask",
           "format_summary", "kalman_params", "read_window", "AUTO_TUNE_WINDOW_S"]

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
    latency_s:    6-axis, the 3-D filter: the sensor's readings lag the motion by this [s] (estimators/latency.py)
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
    chunk_rows: int = 131072  # polars pays per write call: 65536 is measurably slower (docs/logs.md)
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


def _describe(p) -> str:
    return f"q_angle={p.q_angle:.4g}, q_drift={p.q_drift:.4g}, r={p.r:.4g}"


def filter_log(log: str, out: str, job: FilterJob, plot: str | None = None, echo: Echo | None = None,
               progress: Callable[[int, int], None] | None = None) -> FileResult:
    """Filter one log into ``out`` (and its ``.json`` units sidecar; ``plot``: a PNG too).
    Messages (warnings, the summary line) go to ``echo``; ``progress(done, total)`` is
    told the bytes read. Raises :class:`TiltfusionError` on bad input, writing nothing."""
    from tiltfusion.io.imu_logs import is_imu_header
    from tiltfusion.io.logs import in_output_unit, precision_format, write_units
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
                                 f"{', '.join(setting(b) for b in bad)} appl{'ies' if len(bad) == 1 else 'y'} "
                                 f"to 6-axis logs only")
        from tiltfusion.filtering import filter_single_log, smooth_single_log

        profile = get_profile(job.sensors)
        params = kalman_params(job.sensors, overrides)
        res.tuning = tuning_source(job.sensors, overrides)
        matched = matched_params(job.sensors, overrides, job.two_state)
        if matched is not None:
            res.tuning = "profile [matched]"
        elif not job.no_tune and res.tuning == "defaults":
            params, matched, res.tuning = tune_before_filter(log, job.sensors, overrides, job.fmt, say, job.two_state)
        res.tuning += f" ({_describe(params)})" if matched is None else ""
        common = dict(matched=matched, fmt=job.fmt, output_unit=job.output_unit, precision=job.precision, plot=plot,
                      echo=say)
        if job.smooth:
            res.rows = smooth_single_log(log, out, profile, params, **common)
        else:
            res.rows = filter_single_log(log, out, profile, params, chunk_rows=job.chunk_rows, progress=progress,
                                         **common)
        write_units(out, in_output_unit({}, ESTIMATE_UNITS, job.output_unit)[1], written_by="tiltfusion filter",
                    log=str(log))
        res.files = [str(out)] + ([plot] if plot else [])
    res.seconds = time.perf_counter() - t0
    res.messages = messages
    res.warnings = [m[len("warning: "):] for m in messages if m.startswith("warning: ")]
    return res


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
    """Filter every (log, out) pair, ``jobs`` at a time; ``done`` is told of each file as it
    finishes. Results come back in the order of ``pairs``.

    The logs run in threads of this process: reading (polars), the filter (compiled, called
    through ctypes) and writing release the GIL, so two threads keep two cores busy with
    nothing to start or import per worker (a process pool paid ~0.4-1.5 s a worker for
    Python and its imports, about the work of a 250k-row log) and no fork (polars' thread
    pool does not survive one)."""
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
        from concurrent.futures import ThreadPoolExecutor, as_completed

        pool = ThreadPoolExecutor(max_workers=min(jobs, len(pairs)), thread_name_prefix="tiltfusion-filter")
        try:
            futures = {pool.submit(run_file, log, out, job): k for k, (log, out) in enumerate(pairs)}
            for fut in as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                if done is not None:
                    done(results[k])
        finally:  # on Ctrl-C or SIGTERM: no new file starts; the running ones finish whole
            pool.shutdown(wait=True, cancel_futures=True)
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


# ---------------------------------------------------------------------------- `filter`, one call


@dataclass(frozen=True)
class FilterRequest:
    """What `tiltfusion filter` was asked: the logs and where their estimates go, the per-file
    :class:`FilterJob`, and the settings whose absence matters (None: not given).

    logs:        the logs to filter; one with ``out``, any number with ``out_dir``
    out, plot:   one log's estimates (CSV) and figure (PNG)
    out_dir:     many logs: each one's estimates to ``out_dir/<log name>``, ``jobs`` at a time
    job:         the filter settings (its ``up`` and ``latency_s`` come from the two below)
    up:          a 6-axis log with ``job.axis``: the sensor axis up at zero tilt [default: z]
    latency_ms:  a 6-axis log with ``job.tilt2d``: the readings lag the motion by this [ms]
    robot, model_aided, imu_height_m [m], wheel_radius_m [m]: a robot log's (docs/robot.md)
    """

    logs: tuple[str, ...]
    out: str | None = None
    out_dir: str | None = None
    jobs: int = 1
    plot: str | None = None
    job: FilterJob = field(default_factory=FilterJob)
    up: str | None = None
    latency_ms: float | None = None
    robot: str | None = None
    model_aided: str | None = None
    imu_height_m: float | None = None
    wheel_radius_m: float | None = None


@dataclass
class FilterOutcome:
    """What :func:`run_filter` did: the files written (one log), or the summary table and
    each file's result (many logs; ``failed``: some log could not be filtered)."""

    files: list[str] = field(default_factory=list)
    results: list[FileResult] = field(default_factory=list)
    summary: str | None = None

    @property
    def failed(self) -> bool:
        return any(r.error is not None for r in self.results)

    @property
    def warnings(self) -> list[str]:
        return [w for r in self.results for w in r.warnings]


def _robot_log(req: FilterRequest, echo: Echo) -> FilterOutcome:
    from tiltfusion.sim.robot.robot_log import filter_robot_log, params_for_log

    log = req.logs[0]
    params = params_for_log(log, req.robot, req.imu_height_m, req.wheel_radius_m, req.model_aided)
    data, _ = filter_robot_log(log, req.out, params)
    echo(f"filtered {len(data.t)} rows model-aided ({data.accel_from}, encoder '{data.encoder}'; "
         f"h = {params.height_m:g} m, wheel radius {params.wheel_radius_m:g} m, encoder scale "
         f"{params.encoder_scale:g})")
    return FilterOutcome(files=[str(req.out)])


def filter_job(req: FilterRequest) -> FilterJob:
    """The per-file job of ``req``, refusing (:class:`OptionError`) 6-axis settings given
    without the one they go with."""
    job = req.job
    if req.latency_ms is not None and not job.tilt2d:
        raise OptionError(f"{setting('latency_ms')} applies with {setting('tilt3d')} only")
    if req.up is not None and job.axis is None:
        raise OptionError(f"{setting('up')} applies with {setting('axis')} only")
    if not job.rest and not job.tilt2d:
        raise OptionError(f"{setting('rest', False)} applies with {setting('tilt2d')} only")
    return dataclasses.replace(job, up=req.up or "z", latency_s=(req.latency_ms or 0.0) / 1000.0)


def run_filter(req: FilterRequest, echo: Echo, error: Echo | None = None) -> FilterOutcome:
    """`tiltfusion filter`: a robot log model-aided, one log into ``req.out``, or many into
    ``req.out_dir`` (a bar of logs; ``error`` hears each file that fails, as it fails).
    ``echo`` hears the notes and warnings. Settings that do not go together raise
    :class:`OptionError` before any work; a bad file raises (one log) or is reported in its
    :class:`FileResult` (many)."""
    from tiltfusion.io import progress as bars
    from tiltfusion.io.outputs import Output, check_outputs
    from tiltfusion.io.robot_profile import sensors_of
    from tiltfusion.sim.robot.robot_log import is_robot_log_header

    logs, one = req.logs, req.out_dir is None and len(req.logs) == 1
    inputs = {"the profile": req.job.sensors, "the robot file": req.robot, "the model-aided file": req.model_aided}
    if one:
        check_outputs([Output(req.out, setting("out")), Output(req.plot, setting("plot"))],
                      dict(inputs, **{"the input log": logs[0]}))
        if req.out is not None and is_robot_log_header(logs[0]):
            return _robot_log(req, echo)
    robot = ("model_aided", "robot", "imu_height_m", "wheel_radius_m")
    if any(getattr(req, k) is not None for k in robot):
        raise OptionError(f"{logs[0]}: {', '.join(setting(k) for k in robot[:3])} and {setting(robot[3])} need "
                          f"a robot log with an encoder column (wheel [rad] or x [m])")
    sensors_of(req.job.sensors)  # a broken profile is refused on every path, the 6-axis one too
    job = filter_job(req)
    # what this run compiles (filter3d: the 3-D batch loop; its smoother is numba's)
    kernels = ("tilt3d" if job.smooth else "filter3d") if job.tilt2d else "axis" if job.axis else "filter"
    if req.out_dir is None:
        if len(logs) > 1:
            raise OptionError(f"{len(logs)} logs: give {setting('out_dir')} DIR for their estimates "
                              f"({setting('out')} is for one log)")
        if req.out is None:
            raise OptionError(f"give {setting('out')} FILE for the estimates (or {setting('out_dir')} DIR)")
        if req.jobs != 1:
            raise OptionError(f"{setting('jobs')} applies with {setting('out_dir')} only")
        bars.compile_note(echo, kernels)
        size = Path(logs[0]).stat().st_size if Path(logs[0]).is_file() else None
        with bars.bar(size, Path(logs[0]).name, unit="B", scale=True) as show:
            try:
                res = filter_log(logs[0], req.out, job, plot=req.plot, echo=echo,
                                 progress=lambda done, total: show(done))
            except OptionError:
                raise
            except ParameterError as e:  # a setting the log refuses: shown as the options' mistake
                raise OptionError(str(e)) from None
        return FilterOutcome(files=res.files)
    if req.out is not None or req.plot is not None:
        raise OptionError(f"with {setting('out_dir')} each log's estimates go to OUT_DIR/<log name>: drop "
                          f"{setting('out')} and {setting('plot')}")
    try:
        pairs = plan_outputs(logs, req.out_dir)
    except ParameterError as e:
        raise OptionError(str(e)) from None
    bars.compile_note(echo, kernels)
    with bars.bar(len(pairs), "logs", unit="log") as show:
        finished = []

        def done(r):
            finished.append(r)
            show(len(finished))
            if r.error is not None and error is not None:
                error(r.error)

        results = run_many(pairs, job, jobs=req.jobs, done=done)
    return FilterOutcome(results=results, summary=format_summary(results))
