"""The live stream of ``tiltfusion stream``, set up from its options: which filter runs (the
single-axis filter, the profile's model-matched filter, the adaptive filter on one axis of a
6-axis IMU, the 3-D tilt filter, or model-aided tilt on a robot with wheel encoders), the
source (a serial port or a replayed log) and the sinks (read-out, live view, recorder,
estimate writer, the axis premise check).

:func:`open_stream` checks the options (a :class:`~tiltfusion.errors.ParameterError` naming
the settings that clash) and the output paths before any work, then builds the stream;
:meth:`LiveStream.run` runs it (:func:`tiltfusion.io.stream.run_stream`) and returns its
summary. It sits beside :mod:`tiltfusion.batch` (the per-file job of ``tiltfusion filter``)
because it takes the tuning policy (tuning) and the robot's parameters (sim) as well as the
stream itself (io)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from .errors import ParameterError, setting
from .io import stream as st
from .io.log_format import LogFormat

__all__ = ["StreamOptions", "LiveStream", "open_stream"]


@dataclass(frozen=True)
class StreamOptions:
    """What a live stream reads, runs and writes (``tiltfusion stream``'s options).

    port, baud:        the serial port and its baud rate; or replay: a recorded log to feed
    protocol:          "auto", "csv" or "binary"; checksum: "auto" or "required" (CSV lines)
    columns:           the port's CSV columns until the device sends a header (names, comma-separated)
    timestamps:        "auto", "device" or "host"
    record, out:       the raw samples' log (a port only), the estimates (``filter``'s format)
    speed:             replay speed (1 real time, 0 as fast as possible)
    duration_s:        stop after this long [s]; reconnect_timeout_s: give up on a vanished port [s]
    view, view_port:   the live web page on 127.0.0.1 (port 0: any free one); readout: the terminal's
    sensors:           a preset name or a profile (TOML) with its [filter], [matched], [tilt3d] tables
    axis, up, tilt3d:  a 6-axis device or log: one axis with the single-axis filter, or the 3-D filter
    fmt, format_given: the replayed log's layout, and the names of the format settings given
                       (refused where they do not apply: a port, a robot log)
    tuning:            the single-axis filter's settings given (q_angle, q_drift, r, drift_T_s, ...)
    two_state:         never the profile's model-matched filter
    robot, model_aided, imu_height_m, wheel_radius_m: a robot with wheel encoders (model-aided tilt)
    """

    port: str | None = None
    replay: str | None = None
    baud: int = 115200
    protocol: str = "auto"
    columns: str | None = None
    checksum: str = "auto"
    timestamps: str = "auto"
    record: str | None = None
    out: str | None = None
    speed: float = 1.0
    duration_s: float | None = None
    reconnect_timeout_s: float | None = None
    view: bool = True
    view_port: int = 8765
    readout: bool = True
    sensors: str = "paper"
    axis: str | None = None
    up: str = "z"
    tilt3d: bool = False
    fmt: LogFormat = field(default_factory=LogFormat)
    format_given: tuple[str, ...] = ()
    tuning: dict = field(default_factory=dict)
    two_state: bool = False
    robot: str | None = None
    model_aided: str | None = None
    imu_height_m: float | None = None
    wheel_radius_m: float | None = None

    @property
    def is_robot(self) -> bool:
        """A robot with wheel encoders: a robot setting given, an encoder among the port's
        columns, or a replayed robot log."""
        from .io.robot_logs import ENCODER_COLUMNS, is_robot_log_header

        port_cols = tuple(c.strip() for c in self.columns.split(",")) if self.columns and self.port is not None else ()
        return any(v is not None for v in (self.robot, self.model_aided, self.imu_height_m, self.wheel_radius_m)) \
            or any(c in ENCODER_COLUMNS for c in port_cols) \
            or (self.replay is not None and is_robot_log_header(self.replay))


def _check(o: StreamOptions, robot: bool) -> None:
    """Refuse the settings that clash, before any work."""
    if robot and (o.axis is not None or o.tilt3d):
        raise ParameterError(f"a robot's encoder column (wheel or x) gets model-aided tilt: drop "
                             f"{setting('axis')}/{setting('tilt3d')}")
    if o.axis is None and not o.tilt3d and o.replay is not None:
        from .io.imu_logs import is_imu_header

        if is_imu_header(o.replay):
            raise ParameterError(f"{o.replay} is a 6-axis log (gx, gy, gz, ax, ay, az): give {setting('axis')} "
                                 f"x|y|z or {setting('tilt3d')}")
    if (o.port is None) == (o.replay is None):
        raise ParameterError(f"give either {setting('port')} PORT or {setting('replay')} LOG")
    if o.port is not None and o.format_given:
        raise ParameterError(f"{setting(o.format_given[0])} applies to {setting('replay')} LOG only (a port's "
                             f"frames carry their own columns, in deg/s, deg and s)")
    if robot and o.replay is not None and (o.format_given or o.columns):
        raise ParameterError(f"{o.replay}: a robot log is read by its header (t, gyro or gy, ax, az or incl, wheel "
                             f"or x): {setting(o.format_given[0] if o.format_given else 'columns')} does not apply")
    if o.replay is not None and o.record is not None:
        raise ParameterError(f"{setting('record')} records a port; a replayed log is already recorded (use "
                             f"{setting('out')} for its estimates)")


@dataclass
class LiveStream:
    """A stream set up by :func:`open_stream`: run it once with :meth:`run`."""

    options: StreamOptions
    source: st.Source
    kf: object
    sinks: list
    notify: Callable[[str], None]
    signals: st.StopSignals
    step: Callable | None = None
    premise: st.AxisPremiseSink | None = None

    def run(self) -> st.StreamSummary:
        """Filter every sample until the source ends, the duration is up or a stop signal
        comes; the files are complete when it returns. The summary's warnings include the
        axis premise's verdict (a 6-axis device filtered about one axis)."""
        o = self.options
        summary = st.run_stream(self.source, self.kf, self.sinks, notify=self.notify, duration_s=o.duration_s,
                                signals=self.signals, step=self.step)
        if self.premise is not None:
            verdict = self.premise.premise.verdict(o.replay or o.port)
            summary.warnings.extend([verdict] if verdict else [])
        return summary


def _filter(o: StreamOptions, robot: bool, imu: st.ImuMode | None):
    """(the filter, its step for a 6-axis or robot sample, the robot's parameters, what to say
    about the filter first)."""
    from .tuning.policy import kalman_params, matched_filter, matched_summary, matched_params, tuning_source

    if robot:  # model-aided tilt, with what `filter` takes for a robot log
        from .sim.robot.robot_log import params_for_log

        params = params_for_log(o.replay or "", o.robot, o.imu_height_m, o.wheel_radius_m, o.model_aided)
        return None, st.RobotStep(params), params, []
    matched = matched_params(o.sensors, o.tuning, o.two_state)
    if imu is not None and imu.tilt3d:
        from .estimators import Tilt3D
        from .io.robot_profile import described_tilt3d_params

        p3, what3 = described_tilt3d_params(o.sensors)
        kf = Tilt3D(p3)  # None: the defaults (a live stream cannot tune on a log it has not seen)
        return kf, st.imu_step(imu, kf), None, [f"3-D tilt filter with {what3}"]
    kp = kalman_params(o.sensors, o.tuning)
    said = [] if matched is None or imu is not None else [f"filter: the profile's {matched_summary(matched)}"]
    if matched is None and tuning_source(o.sensors, o.tuning) == "defaults":
        said.append(f"no filter tuning given: the defaults q_angle={kp.q_angle:g}, q_drift={kp.q_drift:g}, "
                    f"r={kp.r:g} (as {setting('no_tune')} on a log); record a log, `tiltfusion tune` it, and pass "
                    f"its profile as {setting('sensors')}")
    if imu is not None:  # one axis of a 6-axis IMU: the adaptive filter (its accelerometer weight)
        from .estimators.adaptive import AdaptiveTiltKalman

        kf = AdaptiveTiltKalman(kp)
        return kf, st.imu_step(imu, kf), None, said
    from .estimators import TiltKalman

    return (TiltKalman(kp) if matched is None else matched_filter(matched)), None, None, said


def _source(o: StreamOptions, profile, imu: st.ImuMode | None, robot_params) -> st.Source:
    if o.replay is not None and robot_params is not None:
        return st.RobotReplaySource(o.replay, robot_params.gravity_mps2, speed=o.speed)
    if o.replay is not None:
        return st.ReplaySource(o.replay, profile, speed=o.speed, fmt=o.fmt) if imu is None else \
            st.ImuReplaySource(o.replay, imu, speed=o.speed, acc_unit=o.fmt.acc_unit, gyro_unit=o.fmt.gyro_unit)
    cols = tuple(c.strip() for c in (o.columns or "t,gyro,incl").split(","))
    if imu is not None and o.columns is None:
        cols = ("t",) + st.IMU_COLUMNS  # a 6-axis device without a header line
    if robot_params is not None and o.columns is None:
        cols = ("t", "gyro", "ax", "az", "wheel")  # a robot without a header line: the binary frame's order
    return st.PortSource(o.port, o.baud, profile, protocol=o.protocol, columns=cols, timestamps=o.timestamps,
                         timeouts=st.PortTimeouts(reconnect_s=o.reconnect_timeout_s), checksum=o.checksum, imu=imu,
                         robot=st.RobotSampler(robot_params.gravity_mps2) if robot_params is not None else None)


def open_stream(o: StreamOptions, echo: Callable[[str], None], signals: st.StopSignals) -> LiveStream:
    """Check ``o`` and the output paths (nothing is touched if they fail), enter ``signals``
    (a stop signal from here on ends the stream at its start; the caller exits them, after
    it has shown the summary), then build the filter, source and sinks. ``echo`` shows a
    message (the read-out is cleared first)."""
    from .io.outputs import Output, check_outputs
    from .io.robot_profile import sensors_of

    robot = o.is_robot
    _check(o, robot)
    imu = None
    if o.axis is not None or o.tilt3d:
        from .tuning.calibrate import imu_acc_offset

        offset = imu_acc_offset(o.sensors)
        imu = st.ImuMode(axis=o.axis, up=o.up, tilt3d=o.tilt3d,
                         acc_offset=(0.0, 0.0, 0.0) if offset is None else tuple(offset.tolist()))
    record, out = setting("record"), setting("out")
    check_outputs([Output(o.record, record), Output(o.record and f"{o.record}.part", f"{record}'s .part file"),
                   Output(o.out, out), Output(o.out and f"{o.out}.part", f"{out}'s .part file")],
                  {"the replayed log": o.replay, "the profile": o.sensors, "the robot file": o.robot,
                   "the model-aided file": o.model_aided})
    signals.__enter__()
    profile = sensors_of(o.sensors)
    kf, step, robot_params, said = _filter(o, robot, imu)
    source = _source(o, profile, imu, robot_params)
    shown = st.Readout() if o.readout else None
    sinks = [] if shown is None else [shown]

    def notify(msg: str) -> None:
        if shown is not None:
            shown.clear()
        echo(msg)

    pitch = imu is not None and imu.tilt3d
    if o.view:
        from .io.liveview import LiveView

        view_sink = LiveView(o.view_port, source=source.describe())
        sinks.append(st.PitchView(view_sink) if pitch else view_sink)
        notify(f"live view on {view_sink.url}" + (" (pitch)" if pitch else ""))
    if o.record is not None:
        sinks.append(st.RecordSink(o.record))
    if o.out is not None and robot:
        sinks.append(st.ModelAidedEstimateSink(o.out, step))
    elif o.out is not None:
        sinks.append(st.Tilt3DEstimateSink(o.out, kf) if pitch else st.EstimateSink(o.out))
    if robot_params is not None:
        p = robot_params
        notify(f"model-aided tilt: h = {p.height_m:g} m, wheel radius {p.wheel_radius_m:g} m, encoder "
               f"scale {p.encoder_scale:g}")
    premise = None
    if imu is not None and not imu.tilt3d:
        premise = st.AxisPremiseSink(imu.axis)
        sinks.append(premise)
    for msg in said:
        notify(msg)
    notify(f"reading {source.describe()} (Ctrl-C to stop)")
    return LiveStream(o, source, kf, sinks, notify, signals, step=step, premise=premise)
