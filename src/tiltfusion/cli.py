"""The ``tiltfusion`` command: a thin layer over the Python API.

Every user mistake (bad option, bad file, bad value) ends as one line on stderr,
``tiltfusion <command>: error: <what, where>``, and exit code 2; no traceback.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
from pathlib import Path

import click

from . import __version__
from .errors import OptionError, ParameterError, TiltfusionError, as_flags
from .export.firmware import FILTER_CHOICES

EXIT_USAGE = 2

#: the library's settings (tiltfusion.errors.setting) as this command line's flags: the
#: library's messages name `bad_acc='predict'`, the user reads --bad-acc predict
FLAGS = {name: "--" + name.replace("_", "-") for name in (
    "sensors", "q_angle", "q_drift", "r", "no_tune", "two_state", "drift", "axis", "up", "tilt3d",
    "smooth", "bad_acc", "bad_gyro", "gyro_range", "acc_unit", "gyro_unit", "angle_unit", "time_unit",
    "all_samples", "view_port", "no_view", "timestamps", "protocol", "baud", "columns", "speed", "replay",
    "fixed_r", "out", "chunk_rows", "port", "motion", "robot", "model_aided", "imu_height", "wheel_radius",
    "record", "no_header", "delimiter", "filter")} | {
    "rate_hz": "--rate", "drift_T_s": "--drift-T", "drift_c1_dps": "--drift-c1", "drift_c2_dps": "--drift-c2",
    "gyro_timing": "--timing", "rest=False": "--no-rest", "view=False": "--no-view", "gyro_range_dps": "--gyro-range",
    "acc_range_g": "--acc-range", "duration_s": "--duration", "out_dir": "--out-dir", "jobs": "--jobs", "plot": "--plot",
    "latency_ms": "--latency-ms", "imu_height_m": "--imu-height", "wheel_radius_m": "--wheel-radius",
    "gyro_scale_std": "--gyro-scale-std", "tilt2d": "--tilt3d"}


def _flags(msg: str) -> str:
    return as_flags(msg, FLAGS)


def _fail(msg: str) -> None:
    raise click.UsageError(_flags(msg))


def _echo_err(msg: str) -> None:
    click.echo(_flags(msg), err=True)


def _echo(msg: str) -> None:
    click.echo(_flags(msg))


def _check_paths(outputs: list, inputs: dict | None = None) -> None:
    """Refuse, before any work, outputs that would overwrite an input or each other or
    cannot be written (tiltfusion.io.outputs); ``inputs``: {label: path}."""
    from .io.outputs import check_outputs

    check_outputs(outputs, inputs or {})


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="tiltfusion")
def cli():
    """Tilt angle, tilt rate and gyro drift by Kalman fusion of an inclinometer with a rate
    gyro (Gao et al. 2010). Run `tiltfusion COMMAND --help` for each command."""


# ---------------------------------------------------------------------------- reproduce

@cli.command()
@click.option("--out", "out_dir", default="tiltfusion-results", show_default=True,
              type=click.Path(file_okay=False), help="Folder for the figures and results.md/json.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the simulated sensors.")
def reproduce(out_dir, seed):
    """Reproduce the paper's static and dynamic experiments (Figs. 6-8) on simulated
    WQ90 + CRS03 sensors and compare every estimator with the paper's figures."""
    from .io.outputs import OutputFolder
    from .experiments.reproduce import FIGURES, run_reproduce

    _check_paths([OutputFolder(out_dir, "--out", tuple(FIGURES) + ("results.md", "results.json"))])
    res = run_reproduce(out_dir, seed=seed, progress=_echo_err)
    for f in res.get("files", []):
        click.echo(f"wrote {f}")


# ---------------------------------------------------------------------------- simulate

@cli.command()
@click.argument("scenario")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Log file to write (CSV).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--sensors", "--profile", "sensors", default="paper", show_default=True, metavar="PRESET|PROFILE.toml",
              help="Sensor preset or profile; for imu a 6-axis part (mpu6050, the default, or bmi160).")
@click.option("--duration", type=float, default=None, help="Length in s (default: the scenario's).")
@click.option("--motion", type=click.Choice(["free", "axis", "still"]), default=None,
              help="imu: free 3-D turns (default), turns about y only (a balancing robot, z up), or still.")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=1), default=None, help="imu: sample rate [Hz] (100).")
@click.option("--gyro-range", type=click.Choice(["125", "250", "500", "1000", "2000"]), default=None,
              help="imu: gyro full scale [deg/s] (the part's default: 500).")
@click.option("--acc-range", type=click.Choice(["2", "4", "8", "16"]), default=None,
              help="imu: accelerometer full scale [g] (the part's default: 4).")
@click.option("--no-rest", is_flag=True, help="imu: no rest phases (by default still for the first 3 s and "
              "3 s in the middle).")
def simulate(scenario, out, seed, sensors, duration, motion, rate_hz, gyro_range, acc_range, no_rest):
    """Simulate SCENARIO (static, dynamic, balance) and write it as a log, with the
    truth in the extra columns true_angle, true_rate, true_drift; or `imu`: a 6-axis IMU
    (MPU-6050 by default: its noise, bias, ranges, 16-bit quantisation) turning freely with
    sway, bumps and motor vibration at 100 Hz (t, gx, gy, gz, ax, ay, az, with true_pitch,
    true_roll, true_up_*, true_bias_*, true_acc_bias_*), for `filter --tilt3d`, `--axis`
    and `calibrate` (--motion still); or `pendulum` / `drive`: an accelerometer's tilt on a
    swinging body / a driving robot (t, gyro, incl and the truth; docs/tuning.md)."""
    from .io.outputs import Output
    from .sim.logs import ImuOptions, simulate_file

    _check_paths([Output(out, "--out")], {"the profile": sensors})
    imu = ImuOptions(motion=motion, rate_hz=rate_hz, gyro_range_dps=gyro_range and float(gyro_range),
                     acc_range_g=acc_range and float(acc_range), rest=not no_rest)
    _echo_err(simulate_file(scenario, out, seed=seed, sensors=sensors, duration_s=duration, imu=imu))
    _echo(f"wrote {out}")


# ---------------------------------------------------------------------------- filter

def _positive(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise click.BadParameter(f"must be a finite number >= 0, got {value}")
    return value


_DELIMITERS = {"comma": ",", ",": ",", "semicolon": ";", ";": ";", "tab": "\t", "whitespace": " ", "space": " "}


def _format_options(columns: bool = True):
    """The options that say how a log is laid out and in which units (tiltfusion.io.logs.LogFormat)."""
    def deco(f):
        opts = ([click.option("--columns", "columns", default=None, metavar="NAME=HEADER,...",
                              help="Map tiltfusion's column names (t, gyro, incl, gyro_v, incl_v, gx..az, truth) to "
                                   "the log's headers; with --no-header, the names of the columns in order.")]
                if columns else []) + [
            click.option("--no-header", is_flag=True, help="The log has no header line: name its columns with --columns."),
            click.option("--delimiter", type=click.Choice(sorted(_DELIMITERS)), default=None,
                         help="Field delimiter (default: detected from line 1)."),
            click.option("--time-unit", type=click.Choice(["s", "ms", "us", "ns"]), default=None,
                         help="Unit of the time stamps [default: s]."),
            click.option("--rate", "rate_hz", type=click.FloatRange(min=0, min_open=True), default=None, metavar="HZ",
                         help="A log without time stamps: sample k is at t = k / HZ."),
            click.option("--gyro-unit", type=click.Choice(["deg/s", "rad/s"]), default=None,
                         help="Unit of gyro (or gx, gy, gz) [default: deg/s]."),
            click.option("--angle-unit", type=click.Choice(["deg", "rad"]), default=None,
                         help="Unit of incl (and a truth column) [default: deg]."),
            click.option("--acc-unit", type=click.Choice(["m/s2", "g"]), default=None,
                         help="6-axis log: unit of ax, ay, az [default: m/s2]."),
        ]
        for o in reversed(opts):
            f = o(f)
        return f
    return deco


def _progress_option(f):
    """--progress: a bar on stderr even when it is not a terminal (tiltfusion.io.progress)."""
    return click.option("--progress", is_flag=True,
                        help="Draw a progress bar on stderr even when it is not a terminal.")(f)


_FORMAT_OPTIONS = ("columns", "no_header", "delimiter", "time_unit", "rate_hz", "gyro_unit", "angle_unit", "acc_unit")


def _log_format(options: dict):
    """Pop the format options out of ``options`` into a LogFormat."""
    from .io.logs import LogFormat

    o = {k: options.pop(k, None) for k in _FORMAT_OPTIONS}
    if o["rate_hz"] is not None and o["time_unit"] is not None:
        _fail("--time-unit and --rate exclude each other (--rate: the log has no time stamps)")
    kw = {k: o[k] for k in ("time_unit", "rate_hz", "gyro_unit", "angle_unit", "acc_unit") if o[k] is not None}
    if o["delimiter"] is not None:
        kw["delimiter"] = _DELIMITERS[o["delimiter"]]
    if o["no_header"] and not o["columns"]:
        _fail("--no-header: name the columns in order with --columns, e.g. --columns t,gx,gy,gz,ax,ay,az")
    try:
        return LogFormat.parse(o["columns"], header=not o["no_header"], **kw)
    except ParameterError as e:
        _fail(f"--columns: {e}")


def _imu_options(f):
    """`filter`'s options for 6-axis logs (t, gx, gy, gz, ax, ay, az): see tiltfusion.filtering."""
    opts = [
        click.option("--axis", type=click.Choice(["x", "y", "z"]), default=None,
                     help="6-axis log: the single-axis filter on the accelerometer's tilt about this sensor axis."),
        click.option("--up", type=click.Choice(["x", "y", "z"]), default=None,
                     help="With --axis: the sensor axis that points up at zero tilt [default: z]."),
        click.option("--tilt3d", "--tilt2d", "tilt2d", is_flag=True, help="6-axis log: pitch and roll for any 3-D "
                     "motion (with --smooth: the offline smoother); the profile's [tilt3d] table, else tuned on "
                     "the log. --tilt2d: the old name."),
        click.option("--bad-acc", type=click.Choice(["refuse", "predict"]), default=None,
                     help="6-axis log: a row whose accelerometer reads nan, zero or beyond 32 g is refused, or "
                          "filtered by the gyro alone [default: refuse]."),
        click.option("--bad-gyro", type=click.Choice(["refuse", "skip"]), default=None,
                     help="6-axis log: a row whose gyro reads beyond --gyro-range is refused, or skipped (the "
                          "filter predicts through it) [default: refuse]."),
        click.option("--gyro-range", type=click.FloatRange(min=1.0, max=1e6), default=None,
                     help="6-axis log: the gyro's full-scale range [deg/s]; beyond it a reading is a fault "
                          "[default: 4000, no MEMS gyro reads more; give your part's, e.g. 2000]."),
        click.option("--fixed-r", is_flag=True, help="6-axis log: no adaptive accelerometer weight (no "
                     "magnitude test, no chi-square gate)."),
        click.option("--no-rest", is_flag=True, help="With --tilt3d: no rest detection."),
        click.option("--latency-ms", type=click.FloatRange(-1000.0, 1000.0), default=None,
                     help="With --tilt3d: the sensor's readings lag the motion by this [ms] (its low-pass "
                          "filter, a clock offset): each row's estimate is of the motion at its own time "
                          "(predicted ahead with the gyro; with --smooth, the smoothed attitude then).")
    ]
    for o in reversed(opts):
        f = o(f)
    return f


_IMU_OPTIONS = ("axis", "up", "tilt2d", "bad_acc", "bad_gyro", "gyro_range", "fixed_r", "no_rest", "latency_ms")


def _robot_log_options(f):
    """Options for robot logs with an encoder column (wheel [rad] or x [m]): model-aided tilt."""
    opts = [
        click.option("--model-aided", "model_aided", type=click.Path(dir_okay=False), default=None,
                     help="Robot log: the model-aided filter's parameters (TOML written by `tune` on a robot log)."),
        click.option("--robot", "robot", default=None, metavar="PRESET|ROBOT.toml",
                     help="Robot log: the robot (wheel radius, encoder, dynamics; default: small)."),
        click.option("--imu-height", "imu_height", type=float, default=None, metavar="M",
                     help="Robot log: the accelerometer's height above the axle [m] (default 0.12)."),
        click.option("--wheel-radius", "wheel_radius", type=float, default=None, metavar="M",
                     help="Robot log: wheel radius [m] (turns the wheel column into travel)."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


_ROBOT_LOG_OPTIONS = ("model_aided", "robot", "imu_height", "wheel_radius")


@cli.command("filter")
@click.argument("logs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--out", "out", default=None, type=click.Path(dir_okay=False),
              help="Estimates to write (CSV: t,angle,rate,drift,angle_std,drift_std; units in OUT.json).")
@click.option("--out-dir", "out_dir", default=None, type=click.Path(file_okay=False),
              help="Many logs: write each one's estimates to OUT_DIR/<log name> and print a summary table.")
@click.option("--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="With --out-dir: filter this many logs at once (threads).")
@click.option("--sensors", "--profile", "sensors", default="generic", show_default=True,
              metavar="PRESET|PROFILE.toml",
              help="Sensor profile: converts gyro_v/incl_v columns, sets the range checks; a TOML "
                   "profile's [filter] table sets the filter parameters (generic: unknown sensors, "
                   "a linear inclinometer, the log decides the rest).")
@click.option("--q-angle", type=float, callback=_positive, help="Angle process noise density [deg^2/s].")
@click.option("--q-drift", type=float, callback=_positive, help="Drift process noise density [(deg/s)^2/s].")
@click.option("--r", "r", type=float, callback=_positive, help="Inclinometer noise variance [deg^2].")
@click.option("--drift-T", "drift_T_s", type=float, help="Time constant T of the eq. (7) drift model [s] "
              "(default: random-walk drift, eq. (5)).")
@click.option("--drift-c1", "drift_c1_dps", type=float, help="C1 of the drift model [deg/s].")
@click.option("--drift-c2", "drift_c2_dps", type=float, help="C2 of the drift model [deg/s].")
@click.option("--timing", "gyro_timing", type=click.Choice(["current", "previous"]), default=None,
              help="Integrate the gyro sample of this row (current, default) or of the previous row "
                   "(the paper's eq. (6) literally).")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None,
              help="Also draw angle (with 2-sigma band), rate and drift to this PNG.")
@click.option("--chunk-rows", type=click.IntRange(min=1), default=131072, show_default=True,
              help="Rows read and filtered at a time (memory stays constant).")
@click.option("--no-tune", is_flag=True, help="Without a profile [filter] table or --q-angle/--q-drift/--r, "
              "use the plain defaults instead of tuning on the log first.")
@click.option("--smooth", is_flag=True, help="Write the Rauch-Tung-Striebel smoothed estimates (offline "
              "post-processing; holds the whole log in memory).")
@click.option("--output-unit", type=click.Choice(["deg", "rad"]), default="deg", show_default=True,
              help="Angles (and rates, per s) in the estimates; OUT.json names every column's unit.")
@click.option("--precision", type=click.IntRange(1, 17), default=None,
              help="Significant digits of the numbers written (default: all, each float64 reads back exactly).")
@click.option("--progress", is_flag=True, help="Draw a progress bar on stderr even when it is not a terminal.")
@click.option("--two-state", is_flag=True, help="Always the paper's [angle, drift] filter, never the "
              "model-matched one (a profile's [matched] table, or the one tuning picks).")
@_format_options()
@_imu_options
@_robot_log_options
def filter_cmd(logs, out, out_dir, jobs, sensors, plot, chunk_rows, no_tune, smooth, output_unit, precision,
               progress, two_state, **options):
    """Run the paper's Kalman filter on LOG (CSV with t [s], gyro [deg/s] or gyro_v [V],
    incl [deg] or incl_v [V]) and write one estimate per row, in input order. A 6-axis
    log (t, gx, gy, gz [deg/s], ax, ay, az [m/s^2]) takes --axis or --tilt3d (docs/imu.md).
    A robot log with an encoder column (wheel [rad] or x [m]) gets model-aided tilt (docs/robot.md).
    Many logs: `tiltfusion filter logs/*.csv --out-dir est/ --jobs 2`."""
    from .batch import FilterRequest, job_from, run_filter
    from .io import progress as bars

    bars.FORCE = progress
    robot = {k: options.pop(k) for k in _ROBOT_LOG_OPTIONS}
    fmt = _log_format(options)
    imu = {k: options.pop(k) for k in _IMU_OPTIONS}
    job = job_from(sensors=sensors, overrides=tuple((k, v) for k, v in options.items() if v is not None), fmt=fmt,
                   axis=imu["axis"], tilt2d=imu["tilt2d"], bad_acc=imu["bad_acc"], bad_gyro=imu["bad_gyro"],
                   gyro_range=imu["gyro_range"], fixed_r=imu["fixed_r"], rest=not imu["no_rest"], smooth=smooth,
                   no_tune=no_tune, chunk_rows=chunk_rows, output_unit=output_unit, precision=precision,
                   two_state=two_state)
    req = FilterRequest(logs=tuple(logs), out=out, out_dir=out_dir, jobs=jobs, plot=plot, job=job, up=imu["up"],
                        latency_ms=imu["latency_ms"], robot=robot["robot"], model_aided=robot["model_aided"],
                        imu_height_m=robot["imu_height"], wheel_radius_m=robot["wheel_radius"])
    try:
        done = run_filter(req, echo=_echo_err, error=lambda e: _echo_err(f"tiltfusion filter: error: {e}"))
    except OptionError as e:
        _fail(str(e))
    for f in done.files:
        click.echo(f"wrote {f}")
    if done.summary is not None:
        click.echo(done.summary)
    for w in done.warnings:
        _echo_err(f"warning: {w}")
    if done.failed:
        raise click.exceptions.Exit(EXIT_USAGE)


# ---------------------------------------------------------------------------- stream, export-c

# `filter`'s own option objects, shared so that the three commands read a tuning alike
_FILTER_OPTION_NAMES = ("sensors", "q_angle", "q_drift", "r", "drift_T_s", "drift_c1_dps", "drift_c2_dps",
                        "gyro_timing", "two_state")


def _with_filter_options(cmd: click.Command) -> click.Command:
    """Give ``cmd`` the --sensors/--profile and filter options of `tiltfusion filter`
    (--sensors defaulting to `paper`, the preset of the firmware and the stream)."""
    import copy

    for p in filter_cmd.params:
        if p.name in _FILTER_OPTION_NAMES:
            if p.name == "sensors":
                p = copy.copy(p)
                p.default = "paper"
            cmd.params.append(p)
    return cmd


@_with_filter_options
@cli.command("stream")
@click.option("--port", metavar="PORT", help="Serial port of the microcontroller (/dev/ttyUSB0, /dev/ttyACM0, COM3).")
@click.option("--replay", type=click.Path(dir_okay=False), help="Feed this recorded log instead of a port.")
@click.option("--baud", type=click.IntRange(min=50), default=115200, show_default=True, help="Serial baud rate.")
@click.option("--protocol", type=click.Choice(["auto", "csv", "binary"]), default="auto", show_default=True,
              help="Wire protocol (docs/stream.md); auto picks the first that decodes.")
@click.option("--columns", default=None,
              help="--port: the CSV columns until the device sends a header line [default: t,gyro,incl]; "
                   "--replay: NAME=HEADER,... as for `filter` (or the names, with --no-header).")
@click.option("--checksum", type=click.Choice(["auto", "required"]), default="auto", show_default=True,
              help="CSV lines' checksum suffix *HH (docs/stream.md): checked when the device sends it, then "
                   "required; or required from the start.")
@click.option("--timestamps", type=click.Choice(["auto", "device", "host"]), default="auto", show_default=True,
              help="Time stamps from the device's frames or the host's clock (auto: the device's if it sends them).")
@click.option("--record", type=click.Path(dir_okay=False), default=None,
              help="Record the raw samples as a log (written to FILE.part, renamed when the stream ends).")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the estimates, in `tiltfusion filter`'s format.")
@click.option("--speed", type=float, default=1.0, show_default=True,
              help="Replay speed: 1 real time, 0 as fast as possible.")
@click.option("--duration", type=click.FloatRange(min=0), default=None, help="Stop after this many seconds.")
@click.option("--reconnect-timeout", type=click.FloatRange(min=0), default=None,
              help="Give up reconnecting a vanished port after this many seconds (default: keep trying).")
@click.option("--view/--no-view", default=True, show_default=True, help="Serve the live view on 127.0.0.1.")
@click.option("--view-port", type=click.IntRange(0, 65535), default=8765, show_default=True,
              help="Port of the live view (0: any free port).")
@click.option("--readout/--no-readout", default=True, show_default=True, help="The terminal read-out.")
@click.option("--axis", type=click.Choice(["x", "y", "z"]), default=None,
              help="6-axis device or log: the single-axis filter on the accelerometer's tilt about this axis.")
@click.option("--up", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
              help="With --axis: the sensor axis that points up at zero tilt.")
@click.option("--tilt3d", "--tilt2d", "tilt3d", is_flag=True, help="6-axis device or log: the 3-D tilt filter "
              "(pitch, roll, gyro bias; the profile's [tilt3d] table).")
@_format_options(columns=False)
@_robot_log_options
def stream_cmd(port, replay, baud, protocol, columns, checksum, timestamps, record, out, speed, duration,
               reconnect_timeout, view, view_port, readout, sensors, axis, up, tilt3d, two_state, **options):
    """Read the sensors live from a serial port (or replay a log), run the filter on each
    sample as it arrives, show it (live web page, terminal read-out), and record the raw
    log. Ctrl-C, SIGTERM or SIGHUP end it cleanly, with the files complete (exit code 0). A
    6-axis IMU (CSV lines with a t,gx,gy,gz,ax,ay,az header, or 6-axis binary frames) takes
    --axis or --tilt3d. A robot with wheel encoders (a header such as t,gy,ax,az,wheel; a replayed
    robot log; --robot or --model-aided) gets model-aided tilt, as `filter` on its recording."""
    from .io import stream as st
    from .live import StreamOptions, open_stream

    robot = {k: options.pop(k) for k in _ROBOT_LOG_OPTIONS}
    given = tuple(k for k in _FORMAT_OPTIONS if options.get(k) not in (None, False))
    fmt = _log_format(dict(options, columns=columns if replay is not None else None))
    opts = StreamOptions(
        port=port, replay=replay, baud=baud, protocol=protocol, columns=columns, checksum=checksum,
        timestamps=timestamps, record=record, out=out, speed=speed, duration_s=duration,
        reconnect_timeout_s=reconnect_timeout, view=view, view_port=view_port, readout=readout, sensors=sensors,
        axis=axis, up=up, tilt3d=tilt3d, fmt=fmt, format_given=given,
        tuning={k: v for k, v in options.items() if k not in _FORMAT_OPTIONS}, two_state=two_state,
        robot=robot["robot"], model_aided=robot["model_aided"], imu_height_m=robot["imu_height"],
        wheel_radius_m=robot["wheel_radius"])
    # SIGTERM and SIGHUP end it as Ctrl-C does, exit code 0, from when the options are checked
    # (one during the set-up stops the stream at its start) until the summary is shown; a burst
    # of them cannot cut the completing of the files short, nor (in a process of its own) kill it
    signals = st.StopSignals(restore=not _PROCESS["entry"])
    click.get_current_context().call_on_close(lambda: signals.__exit__(None, None, None))
    try:
        live = open_stream(opts, echo=lambda msg: _echo_err(f"tiltfusion stream: {msg}"), signals=signals)
    except ParameterError as e:
        _fail(str(e))
    summary = live.run()
    try:  # the files are complete: a terminal gone with SIGHUP must not turn that into an error
        for w in summary.warnings:
            _echo_err(f"warning: {w}")
        _echo_err(summary.line())
        for f in summary.files:
            click.echo(f"wrote {f}")
    except OSError:
        pass


@_with_filter_options
@cli.command("export-c")
@click.option("--out", "out_dir", default="tiltfusion-firmware", show_default=True,
              type=click.Path(file_okay=False), help="Folder for the C files and the Arduino example.")
@click.option("--filter", "which", type=click.Choice(FILTER_CHOICES),
              default="all", show_default=True,
              help="tilt: the single-axis filter (and its MPU-6050 sketch for an Uno); tilt3d: the 3-D tilt "
                   "filter of a 6-axis IMU (the profile's [tilt3d] table, else the Tilt3DParams defaults); "
                   "matched: the profile's model-matched filter ([matched]); model-aided: the balancing robot's "
                   "tilt with encoder input (--model-aided); all: tilt, tilt3d and matched where the profile "
                   "has it.")
@click.option("--model-aided", "model_aided", type=click.Path(dir_okay=False), default=None,
              help="The model-aided filter's parameters (TOML written by `tune` on a robot log; default: the "
                   "small robot with the IMU 0.12 m above the axle).")
@click.option("--axis", type=click.Choice(["x", "y", "z"]), default=None,
              help="The MPU-6050 single-axis sketch: the sensor axis the robot tilts about (default: the "
                   "profile's, from `tune --axis`, else y).")
@click.option("--up", type=click.Choice(["x", "y", "z"]), default=None,
              help="The MPU-6050 single-axis sketch: the sensor axis up at zero tilt (default: the profile's, else z).")
def export_c_cmd(out_dir, sensors, which, axis=None, up=None, model_aided=None, two_state=False, **options):
    """Write the tuned filters as dependency-free C99 (float32, no malloc) with headers,
    a frame encoder for `tiltfusion stream`, host-side log filters and Arduino examples:
    the single-axis filter with the parameters of --profile's [filter] table and the
    options (its sketches: analog sensors, and an MPU-6050 over I2C that fits an Uno), the
    3-D tilt filter (6-axis IMU) with the profile's [tilt3d] table (docs/export-c.md)."""
    from .export.firmware import ExportRequest, export_firmware

    req = ExportRequest(out_dir=out_dir, sensors=sensors, filter=which, tuning=options, two_state=two_state,
                        model_aided=model_aided, axis=axis, up=up)
    try:
        res = export_firmware(req)
    except ParameterError as e:
        _fail(str(e))
    for note in res.notes:
        _echo_err(note)
    for f in res.files:
        click.echo(f"wrote {f}")


# ---------------------------------------------------------------------------- calibrate, tune

@cli.command()
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="Profile to write (TOML): the sensors with the calibrated values and a [calibration] table.")
@click.option("--sensors", "--profile", "sensors", default="generic", show_default=True,
              metavar="PRESET|PROFILE.toml", help="Profile to start from (its scales convert gyro_v/incl_v).")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None,
              help="Also draw the Allan deviations with their fitted slopes and the drift fit to this PNG.")
@click.option("--gravity", "gravity_mps2", type=click.FloatRange(9.7, 9.9), default=None,
              show_default="standard gravity",
              help="6-axis log: local gravity [m/s^2], the radius of the accelerometer's offset fit.")
@_format_options()
def calibrate(log, out, sensors, plot, gravity_mps2, **options):
    """Calibrate the sensors from a static LOG (the robot held still at balance, a minute
    or more): zero offsets, noise levels, the drift model and the Allan deviation. A 6-axis
    log (t, gx, gy, gz, ax, ay, az): gyro bias, noise densities, accelerometer offset (all
    axes from 4+ still poses, else the one along gravity) and the Allan deviation per axis."""
    from .io.outputs import Output
    from .tuning.policy import calibrate_profile

    _check_paths([Output(out, "--out", may_update="the profile"), Output(plot, "--plot")],
                 {"the input log": log, "the profile": sensors})
    res = calibrate_profile(log, out, sensors, fmt=_log_format(options), gravity_mps2=gravity_mps2, echo=_echo_err)
    for w in res.notes:
        _echo_err(f"note: {w}")
    (_print_imu_calibration if res.kind == "imu" else _print_calibration)(res.cal)
    _echo(f"wrote {out}")
    if plot:
        from .plots.tuning import plot_calibration, plot_imu_calibration

        (plot_imu_calibration if res.kind == "imu" else plot_calibration)(plot, res.cal, title=Path(log).name)
        _echo(f"wrote {plot}")


def _print_calibration(cal) -> None:
    d, ag, ai = cal.drift, cal.allan_gyro, cal.allan_incl
    drift = "constant" if d.constant else \
        f"T = {d.T_s.value:.4g} +- {d.T_s.std:.2g} s, C1 = {d.c1_dps.value:.4g} +- {d.c1_dps.std:.2g}, " \
        f"C2 = {d.c2_dps.value:.4g} +- {d.c2_dps.std:.2g} deg/s"
    click.echo(f"still part: {cal.still_from_s:g}-{cal.still_to_s:g} s, {cal.samples} samples at {cal.ts_s:g} s")
    click.echo(f"inclinometer zero: {cal.incl_zero_v.value:.5f} +- {cal.incl_zero_v.std:.2g} V "
               f"(offset {cal.incl_offset_deg.value:.4f} +- {cal.incl_offset_deg.std:.2g} deg)")
    click.echo(f"gyro mean output at rest: {cal.gyro_mean_v.value:.5f} +- {cal.gyro_mean_v.std:.2g} V "
               f"({cal.gyro_offset_dps.value:.4f} deg/s from the datasheet zero)")
    click.echo(f"noise: gyro {cal.gyro_noise_std_dps.value:.4g} deg/s, inclinometer {cal.incl_noise_std_deg.value:.4g}"
               f" deg (correlation {cal.incl_corr_s.value:.3g} s)")
    click.echo(f"drift b(t) = C1 + C2 - C1 exp(-t/T): {drift}; residual {d.rms_residual_dps:.4g} deg/s RMS")
    click.echo(f"Allan, gyro: angle random walk {ag.white_density:.4g} deg/sqrt(s) ({60 * ag.white_density:.3g} "
               f"deg/sqrt(h)), bias instability {ag.bias_instability:.3g} deg/s at {ag.tau_min_s:.3g} s, rate random "
               f"walk {'' if ag.resolved_random_walk else '<= '}{ag.random_walk:.3g} deg/s/sqrt(s)")
    click.echo(f"Allan, inclinometer: white {ai.white_density:.4g} deg sqrt(s), floor {ai.bias_instability:.3g} deg "
               f"at {ai.tau_min_s:.3g} s, random walk {'' if ai.resolved_random_walk else '<= '}"
               f"{ai.random_walk:.3g} deg/sqrt(s)")


def _print_imu_calibration(cal) -> None:
    from .geometry import GRAVITY_MPS2

    def three(ms, fmt=".4g"):
        return ", ".join(f"{a} {m.value:{fmt}} +- {m.std:.2g}" if m.value == m.value else f"{a} not determined"
                         for a, m in zip("xyz", ms))

    click.echo(f"still: {cal.still_s:.4g} s in {len(cal.poses)} pose(s), {cal.samples} samples at {cal.ts_s:g} s")
    click.echo(f"gyro bias [deg/s]: {three(cal.gyro_bias_dps)}")
    click.echo(f"gyro noise [deg/s/sqrt(Hz)]: {three(cal.gyro_noise_dps_per_sqrt_hz)}")
    ug = ", ".join(f"{m.value / (GRAVITY_MPS2 * 1e-6):.0f}" for m in cal.acc_noise_mps2_per_sqrt_hz)
    click.echo(f"accelerometer noise [m/s^2/sqrt(Hz)]: {three(cal.acc_noise_mps2_per_sqrt_hz)} ({ug} ug/sqrt(Hz))")
    click.echo(f"accelerometer offset [m/s^2]: {three(cal.acc_bias_mps2)}; |a| at rest "
               f"{cal.gravity_mps2.value:.5g} m/s^2")
    for name, fits, unit in (("gyro", cal.allan_gyro, "deg/s"), ("accelerometer", cal.allan_acc, "m/s^2")):
        click.echo(f"Allan, {name} [{unit}]: " + "; ".join(
            f"{a}: N {f.white_density:.3g}/sqrt(Hz), B {f.bias_instability:.3g} at {f.tau_min_s:.3g} s, "
            f"K {'' if f.resolved_random_walk else '<= '}{f.random_walk:.3g}/sqrt(s)" for a, f in zip("xyz", fits)
            if f.white_density == f.white_density))


@cli.command()
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="Profile to write (TOML): the sensors, [filter] and a [tuning] table (may be --profile's file).")
@click.option("--sensors", "--profile", "sensors", default="generic", show_default=True,
              metavar="PRESET|PROFILE.toml", help="Profile to start from; a calibrated one gives the drift model "
              "(generic: unknown sensors; the log decides sine law, lag and correlated noise).")
@click.option("--truth", "truth", default=None, metavar="COLUMN",
              help="Tune for minimum angle RMSE against this column of reference angles [deg] (motion capture).")
@click.option("--drift", "drift", type=click.Choice(["auto", "fit", "random-walk", "profile"]), default=None,
              help="Drift model: fit T, C1, C2 to the log, a random walk, the calibrated profile's, or "
                   "auto (default: the profile's if calibrated, else fitted where the log shows it).")
@click.option("--window", "window_s", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Tune on the first WINDOW seconds only (default: the whole log).")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None,
              help="Also draw the normalised innovations (NIS) over time to this PNG.")
@click.option("--tilt3d", "--tilt2d", "tilt3d", is_flag=True,
              help="6-axis log: tune the 3-D filter ([tilt3d] table; docs/imu.md).")
@click.option("--axis", type=click.Choice(["x", "y", "z"]), default=None,
              help="6-axis log: tune the single-axis filter on the tilt about this axis ([filter] table).")
@click.option("--up", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
              help="With --axis: the sensor axis that points up at zero tilt.")
@click.option("--gyro-scale-std", "gyro_scale_std", type=float, default=None, metavar="FRACTION",
              help="Robot log: how well the gyro's sensitivity is known, a fraction; it widens the σ of h and "
                   "the encoder scale (default 0.005: a calibrated MPU-6050; 0.03: uncalibrated).")
@_format_options()
@_robot_log_options
@_progress_option
def tune(log, out, sensors, truth, drift, window_s, plot, tilt3d, axis, up, gyro_scale_std, progress, **options):
    """Tune the filter on LOG (a normal run): q_angle, q_drift, r and the drift model by the
    likelihood of the innovations, without ground truth (or with --truth). A 6-axis log
    takes --tilt3d (the 3-D filter) or --axis (the single-axis filter). On a robot log
    with an encoder column: the accelerometer's height and the encoders' scale for model-aided tilt."""
    from .io import progress as bars
    from .tune_log import TuneRequest, run_tune

    bars.FORCE = progress
    robot = {k: options.pop(k) for k in _ROBOT_LOG_OPTIONS}
    req = TuneRequest(log=log, out=out, sensors=sensors, truth=truth, drift=drift, window_s=window_s, plot=plot,
                      fmt=_log_format(options), tilt3d=tilt3d, axis=axis, up=up, robot=robot["robot"],
                      model_aided=robot["model_aided"], imu_height_m=robot["imu_height"],
                      wheel_radius_m=robot["wheel_radius"], gyro_scale_std=gyro_scale_std)
    try:
        run_tune(req, say=_echo, echo=_echo_err)
    except OptionError as e:
        _fail(str(e))


# ---------------------------------------------------------------------------- bench

@cli.group()
def bench():
    """Benchmarks on public data, tiltfusion beside its peers in the same run."""


@bench.command("broad")
@click.argument("paths", nargs=-1, required=True, type=click.Path())
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None, help="Also write the results as JSON.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None, help="Also draw a bar chart (PNG).")
@click.option("--estimators", default=None, metavar="A,B,...",
              help="Only these (tiltfusion, tiltfusion-tuned, tiltfusion-offline, tiltfusion+latency, "
                   "tiltfusion-offline+latency, vqf, offlineVQF, imufusion, madgwick).")
@click.option("--all-samples", is_flag=True, help="Score files without a movement mask over every sample.")
@click.option("--no-timing", is_flag=True, help="Skip the batch-cost comparison with vqf's updateBatch.")
@_progress_option
def bench_broad(paths, json_out, plot, estimators, all_samples, no_timing, progress):
    """Inclination RMSE on BROAD trials (HDF5 files, or folders of them) for tiltfusion's
    online filter and smoother and, where installed (pip install 'tiltfusion[peers]'),
    vqf, offlineVQF, imufusion and ahrs' Madgwick; with the batch cost beside vqf's."""
    from .experiments.broad import find_trials, format_table, plot_bars, run_benchmark, write_json
    from .io.outputs import Output

    try:
        trials = {f"the trial file {p}": p for p in find_trials(paths)}
    except TiltfusionError:
        trials = {}  # run_benchmark says what is wrong with the paths
    _check_paths([Output(json_out, "--json"), Output(plot, "--plot")], trials)
    from .io import progress as bars

    bars.FORCE = progress
    names = None if estimators is None else [e.strip() for e in estimators.split(",") if e.strip()]
    bars.compile_note(_echo_err, "tilt3d")
    with bars.bar(None, "bench broad", unit="run", echo=_echo_err) as show:
        res = run_benchmark(paths, names, all_samples=all_samples, timing=not no_timing,
                            progress=lambda m: show.write(f"tiltfusion bench broad: {m}"),
                            step=lambda done, total: _total(show, total)(done))
    click.echo(format_table(res))
    if json_out:
        write_json(res, json_out)
        click.echo(f"wrote {json_out}")
    if plot:
        plot_bars(res, plot)
        click.echo(f"wrote {plot}")


# ---------------------------------------------------------------------------- sensors

@cli.command()
@click.argument("preset", default="paper")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the profile to this TOML file (default: print it).")
@click.option("--list", "list_", is_flag=True, help="List the presets with their datasheet figures.")
def sensors(preset, out, list_):
    """Show a sensor preset (or profile) as TOML, or save it to edit: `tiltfusion sensors
    paper --out robot.toml`; `tiltfusion sensors --list` lists the presets."""
    from .files import toml_text
    from .io.outputs import Output
    from .io.robot_profile import sensors_of
    from .sensors.models import PRESETS, save_profile

    if list_:
        from .sensors.presets import DATASHEETS

        rows = [("preset", "gyro range", "gyro noise", "zero-rate offset", "tilt noise", "rate", "source")]
        for name, p in PRESETS.items():
            ds = DATASHEETS.get(name)
            rows.append((name, f"+-{p.gyro.range_dps:g} deg/s",
                         f"{ds.gyro_noise_dps_rthz:g} deg/s/rtHz" if ds else f"{p.gyro.noise_std_dps:g} deg/s rms",
                         f"+-{ds.gyro_zro_dps:g} deg/s" if ds else
                         f"{p.gyro.drift_c1_dps + p.gyro.drift_c2_dps:g} deg/s (model)",
                         f"{p.inclinometer.noise_std_deg:.3g} deg rms", f"{1 / p.adc.ts_s:g} Hz",
                         ds.source if ds else ("paper (Gao et al. 2010), WQ90 + CRS03" if name == "paper"
                                               else p.source)))
        widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
        for r in rows:
            click.echo("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
        return
    _check_paths([Output(out, "--out")], {"the profile": preset})
    profile = sensors_of(preset)
    if out:
        if preset in PRESETS:  # the copy goes by its own name, and says where it began
            profile = dataclasses.replace(profile, name=Path(out).stem, source=f"preset '{preset}'")
        save_profile(profile, out)
        click.echo(f"wrote {out}")
    else:
        click.echo(toml_text(profile.to_dict()), nl=False)


# ---------------------------------------------------------------------------- cache

@cli.command("cache")
@click.option("--clean", is_flag=True, help="Delete them all (each command compiles what it uses again, once).")
def cache_cmd(clean):
    """List the compiled-kernel files (.native, .so, .flat, numba's .nbi/.nbc): each folder,
    how many, how many MB; old ones pile up as the package changes. --clean deletes them."""
    from .kernel_cache import clean as clean_all
    from .kernel_cache import kernel_cache

    folders = kernel_cache()
    for f in folders:
        kinds = ", ".join(f"{n} {s}" for s, n in f.counts().items())
        click.echo(f"{f.folder}: {len(f.files)} files, {f.size_bytes / 1e6:.1f} MB ({kinds})")
    click.echo(f"{sum(len(f.files) for f in folders)} kernel files, "
               f"{sum(f.size_bytes for f in folders) / 1e6:.1f} MB")
    if clean:
        n, size = clean_all()
        click.echo(f"deleted {n} files, {size / 1e6:.1f} MB")


# ---------------------------------------------------------------------------- balance

def _total(show, total: int):
    """The bar ``show`` with its total set (known only once the library has checked the names)."""
    show.total(total)
    return show


def _names(values: tuple[str, ...]) -> list[str]:
    """Repeated options and comma-separated lists alike: --estimator kalman,gyro --estimator pid."""
    return [n.strip() for v in values for n in v.split(",") if n.strip()]


@cli.command()
@click.option("--scenario", "scenarios", multiple=True, metavar="NAME",
              help="stand, push, drive, stop, slope, dropout, warmup; repeat or separate by commas (default: "
                   "stand, push, drive, dropout, warmup; with --sensors mpu6050 stand, push, drive, stop, slope).")
@click.option("--estimator", "estimators", multiple=True, metavar="NAME",
              help="kalman, complementary, inclinometer, gyro, model-aided (the encoders too); with --sensors "
                   "mpu6050 also adaptive, tilt3d, perfect (the true state); repeat or separate by commas "
                   "(default: all but model-aided on the paper's sensors).")
@click.option("--controller", default="lqr", show_default=True, metavar="lqr|pid",
              help="Balance controller: LQR on the sampled linear model, or the hobby cascaded PID.")
@click.option("--out", "out_dir", default="tiltfusion-balance", show_default=True,
              type=click.Path(file_okay=False), help="Folder for metrics.json, table.md, plots and the GIF.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the sensor noise.")
@click.option("--robot", default="small", show_default=True, metavar="PRESET|ROBOT.toml",
              help="Robot parameters (the folder gets the robot.toml used, to edit and pass back).")
@click.option("--sensors", default="paper", show_default=True, metavar="PRESET|PROFILE.toml",
              help="Sensor profile (gyro, inclinometer, ADC; its ADC period is the control period), or "
                   "mpu6050: a 6-axis MEMS IMU on the robot (its rate is the control rate).")
@click.option("--imu-height", type=float, default=None, metavar="M",
              help="With --sensors mpu6050: the IMU's height above the axle [m] (default 0.12).")
@click.option("--imu-rate", type=float, default=None, metavar="HZ",
              help="With --sensors mpu6050: the IMU's output rate [Hz] (default 200).")
@click.option("--animate", default="auto", show_default=True, metavar="auto|none|SCENARIO",
              help="Scenario to animate as a GIF (auto: push if run, else the first).")
@_progress_option
def balance(scenarios, estimators, controller, out_dir, seed, robot, sensors, imu_height, imu_rate, animate,
            progress):
    """Balance the simulated two-wheeled robot with each estimator in turn and show which
    keep it up: writes metrics.json, table.md, a plot per scenario and a GIF."""
    from .io.outputs import OutputFolder
    from .sim.robot.report import planned_files, run_balance

    anim = {"auto": True, "none": False}.get(animate, animate)
    _check_paths([OutputFolder(out_dir, "--out", planned_files(_names(scenarios), anim, sensors))],
                 {"the robot file": robot, "the profile": sensors})
    from .io import progress as bars

    bars.FORCE = progress
    with bars.bar(None, "balance", unit="run", echo=_echo_err) as show:
        res = run_balance(out_dir, scenarios=_names(scenarios), estimators=_names(estimators),
                          controller=controller, robot=robot, sensors=sensors, seed=seed, animate=anim,
                          progress=lambda m: show.write(_flags(m)), imu_height_m=imu_height, imu_rate_hz=imu_rate,
                          step=lambda done, total: _total(show, total)(done))
    click.echo(res["table"], nl=False)
    for f in res["files"]:
        click.echo(f"wrote {f}")


# ---------------------------------------------------------------------------- entry point

_PROCESS = {"entry": False}  # main() runs as the process's own command (argv from sys.argv)


class Terminated(BaseException):
    """SIGTERM/SIGHUP as an exception, so that the files being written are removed before
    the command ends with 128 + the signal number (`stream` has its own: it completes its
    files and exits 0)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _terminate(signum, frame):
    import signal

    for sig in (signal.SIGTERM, signal.SIGHUP):  # a second signal must not cut the clean-up short
        signal.signal(sig, signal.SIG_IGN)
    raise Terminated(signum)


@contextlib.contextmanager
def _signals_and_warnings(cmd: str):
    """SIGTERM and SIGHUP raise :class:`Terminated`; tiltfusion's warnings print as one
    line, ``tiltfusion CMD: warning: ...``. Both are restored afterwards (main() also
    runs inside tests)."""
    import signal
    import threading
    import warnings

    from .errors import TiltfusionWarning

    saved = {}
    if threading.current_thread() is threading.main_thread():
        for name in ("SIGTERM", "SIGHUP"):
            sig = getattr(signal, name, None)
            if sig is not None:
                saved[sig] = signal.signal(sig, _terminate)
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, TiltfusionWarning):
            _echo_err(f"{cmd}: warning: {message}")
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = shown
        if not _PROCESS["entry"]:  # as its own process, a late signal must not kill it (stream's rule)
            for sig, handler in saved.items():
                signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code instead of raising."""
    _PROCESS["entry"] = argv is None
    if argv is None:
        # this process's linear algebra is on small or tall-thin matrices (a few columns), where
        # OpenBLAS's thread pool does not pay, and starting it is a measurable part of every
        # command's start (benchmarks/bench_io.py). A user who wants it sets the variable.
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args = sys.argv[1:] if argv is None else list(argv)
    prog = "tiltfusion"
    cmd = f"{prog} {args[0]}" if args and args[0] in cli.commands else prog
    try:
        with _signals_and_warnings(cmd):
            rc = cli.main(args=args, prog_name=prog, standalone_mode=False)
        if isinstance(rc, int) and not isinstance(rc, bool):  # click hands back a command's Exit code
            return rc
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.UsageError as e:
        where = e.ctx.command_path if e.ctx is not None else prog
        hint = f" (see '{where} --help')" if e.ctx is not None else ""
        _echo_err(f"{where}: error: {e.format_message()}{hint}")
        return EXIT_USAGE
    except click.ClickException as e:
        _echo_err(f"{cmd}: error: {e.format_message()}")
        return EXIT_USAGE
    except click.Abort:
        _echo_err(f"{prog}: interrupted")
        return 130
    except TiltfusionError as e:
        _echo_err(f"{cmd}: error: {e}")  # the library's settings as flags (FLAGS)
        return EXIT_USAGE
    except OSError as e:
        name = f"{e.filename}: " if e.filename else ""
        _echo_err(f"{cmd}: error: {name}{e.strerror or e}")
        return EXIT_USAGE
    except MemoryError:
        _echo_err(f"{cmd}: error: out of memory (a smaller input, or --chunk-rows)")
        return EXIT_USAGE
    except KeyboardInterrupt:
        _echo_err(f"{prog}: interrupted")
        return 130
    except Terminated as e:
        _echo_err(f"{prog}: terminated by signal {e.signum}")
        return 128 + e.signum
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
