"""Live input: a serial port (or a recorded log) through the streaming filter, in real time.

    source  ->  samples  ->  TiltKalman.update  ->  sinks

A *source* yields batches of checked :class:`Sample` s: :class:`PortSource` reads a serial
port with pyserial, decodes the wire protocol (:mod:`tiltfusion.io.protocol`), checks each
sample the way a log is checked, stamps it, and reconnects when the port vanishes;
:class:`ReplaySource` reads a log with :func:`tiltfusion.io.logs.read_log_chunks` and paces
it. :func:`run_stream` feeds every sample to ``TiltKalman.update`` (bit for bit the
batch filter) and hands sample and estimate to the *sinks*: the recorder and estimate
writer (:class:`LiveCsv`), the live view, the terminal read-out. Ctrl-C, SIGTERM and
SIGHUP end the loop cleanly (:class:`StopSignals`): files are completed and renamed, and a
summary is returned. Decisions:
``docs/stream.md``.
"""

from __future__ import annotations

import errno
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, NamedTuple, Protocol, TextIO

import numpy as np

from tiltfusion.errors import InputError, TiltfusionError, setting
from tiltfusion.estimators import Estimate, TiltKalman
from tiltfusion.io.logs import CsvWriter, LogReport, read_log_chunks, value_limits
from .protocol import IMU_COLUMNS, Frame, ImuFrame, Parser, diagnose, make_parser
from tiltfusion.sensors.models import SensorProfile

__all__ = ["Sample", "StreamStats", "StreamSummary", "PortSource", "ReplaySource", "LiveCsv", "RecordSink",
           "EstimateSink", "Readout", "run_stream", "open_port", "PortError", "ProtocolMismatch",
           "ESTIMATE_COLUMNS", "StopSignals", "Stopped", "ImuMode", "ImuSampler", "ImuReplaySource",
           "Tilt3DEstimateSink", "imu_step"]

#: the columns of ``tiltfusion filter``'s output, which ``stream --out`` writes too
ESTIMATE_COLUMNS = ("t", "angle", "rate", "drift", "angle_std", "drift_std")
RECORD_FORMAT = None  # the shortest text that reads back exactly: a replay sees the same samples
FLUSH_EVERY_S = 0.25  # a crash or kill loses at most this much of a recording
TICK_EVERY_S = 0.05  # how often sinks refresh (the live view polls at 20 Hz)
DRAIN_S = 0.1  # after a stop signal, the bytes already received (and arriving this long) are taken

Notify = Callable[[str], None]


class PortError(TiltfusionError):
    """A serial port that cannot be opened: what was seen and what to try."""


class ProtocolMismatch(TiltfusionError):
    """Bytes arrive but no sample can be decoded from them."""


class Sample(NamedTuple):
    """One checked sample, ready for the filter.

    t:        log time stamp [s], strictly increasing
    gyro:     gyro rate [deg/s]
    incl:     inclinometer angle [deg]; nan = no reading (missing or saturated)
    raw:      (gyro, incl) as received, in the units of ``columns``, for the recording
    columns:  the log column names of ``raw``: ("gyro" or "gyro_v", "incl" or "incl_v")
    imu:      a 6-axis sample's (gx, gy, gz [deg/s], ax, ay, az [m/s^2]), else None; then
              gyro and incl are the rate about the tilt axis and the accelerometer's tilt
              (``ImuMode``), raw the six values and columns ``IMU_COLUMNS``
    """

    t: float
    gyro: float
    incl: float
    raw: tuple[float, ...]
    columns: tuple[str, ...]
    imu: tuple[float, ...] | None = None


@dataclass
class StreamStats:
    """Counts over a stream. ``garbled``, ``comments``, ``dropped`` come from the parser."""

    samples: int = 0
    garbled: int = 0
    comments: int = 0
    dropped: int = 0
    out_of_range: int = 0
    stale: int = 0
    clock_jumps: int = 0
    column_changes: int = 0
    missing_incl: int = 0
    saturated_incl: int = 0
    disconnects: int = 0
    first_t: float = math.nan
    last_t: float = math.nan
    state: str = "starting"  # starting, streaming, reconnecting, ended
    encoding: str = ""

    def line(self) -> str:
        """The counts a user should know of, in one line."""
        parts = [f"{self.samples} samples"]
        for name in ("garbled", "dropped", "out_of_range", "stale", "clock_jumps", "column_changes",
                     "missing_incl", "saturated_incl", "disconnects"):
            v = getattr(self, name)
            if v:
                parts.append(f"{v} {name.replace('_', ' ')}")
        return ", ".join(parts)


@dataclass
class StreamSummary:
    """What a stream did."""

    stats: StreamStats
    wall_s: float
    interrupted: bool
    files: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    signum: int | None = None  # the signal that ended it (SIGINT for Ctrl-C), if one did

    def line(self) -> str:
        span = self.stats.last_t - self.stats.first_t if self.stats.samples > 1 else 0.0
        rate = f", {(self.stats.samples - 1) / span:.1f} Hz" if span > 0 else ""
        name = "Ctrl-C" if self.signum in (None, signal.SIGINT) else signal.Signals(self.signum).name
        how = f"interrupted ({name})" if self.interrupted else "ended"
        return f"stream {how} after {self.wall_s:.1f} s: {self.stats.line()} over {span:.2f} s of data{rate}"


# ---------------------------------------------------------------------------- stop signals

#: the signals that end a stream as Ctrl-C does (those the platform has)
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


class Stopped(KeyboardInterrupt):
    """Raised by the stream's loop, at a safe point, after the first stop signal."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class StopSignals:
    """SIGINT (Ctrl-C), SIGTERM and SIGHUP end a stream alike.

    While entered, a handler (main thread only) records every stop signal; it never
    raises. The stream's loop polls it (:attr:`requested`) between batches, where nothing
    is half done: a signal can arrive while bytes are being read or a batch is being
    filtered, and an exception raised there would lose them. The loop then stops, the
    source takes what is still in the port's buffer, and the files are completed. Further
    signals, e.g. the rest of a burst of Ctrl-Cs, are only counted: nothing can interrupt
    the completing of the files, nor make the process die of the signal afterwards.
    ``restore=False`` ignores them after exit (a process that is about to end with the
    stream's exit code).
    """

    def __init__(self, restore: bool = True):
        self.restore = restore
        self.signum: int | None = None
        self.count = 0
        self.armed = False
        self._old: dict[int, object] = {}

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        self.armed = False
        for sig, old in self._old.items():
            # not restoring: ignored, as the interpreter resets Python handlers when it ends
            # and a late signal would then kill the process
            signal.signal(sig, old if self.restore else signal.SIG_IGN)
        self._old.clear()

    def arm(self) -> None:
        """The stream's loop starts; a signal that came before stops it now."""
        self.armed = True
        self.check()

    @property
    def requested(self) -> bool:
        """A stop signal came while armed (or before)."""
        return self.armed and self.signum is not None

    def check(self) -> None:
        """Raise :class:`Stopped` at this safe point if a stop was requested."""
        if self.requested:
            self.armed = False
            raise Stopped(self.signum)

    def _handle(self, signum: int, frame) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum


# ---------------------------------------------------------------------------- checking frames

class Clock:
    """Turns device time stamps (or the host's clock) into strictly increasing log time.

    Device time is kept as it is (the recording shows the device's own clock) and
    unwrapped where it wraps (the binary frame's 32-bit microseconds). A stamp that does
    not increase by a little (a repeat, out of order) is *stale*: the sample is skipped.
    A jump backwards by more than ``JUMP_S``, or forwards by more than the host's clock
    moved plus ``JUMP_S`` (a device reset), is bridged: log time continues from the host's
    clock. The first sample after a reconnect re-anchors the same way if its stamp does
    not increase. With host stamps, a sample gets the time its bytes were read.
    """

    JUMP_S = 1.0

    def __init__(self, use_host: bool, stats: StreamStats, notify: Notify):
        self.use_host = use_host
        self.stats = stats
        self.notify = notify
        self.offset_s = 0.0
        self.host0: float | None = None
        self.prev: tuple[float, float, float] | None = None  # device t, log t, host t
        self.reanchor = False

    def stamp(self, t_dev: float | None, wrap_s: float | None, host_s: float) -> float | None:
        if self.use_host:
            if self.host0 is None:
                self.host0 = host_s
            t = host_s - self.host0
            if self.prev is not None and t <= self.prev[1]:
                t = self.prev[1] + 1e-6  # several samples in one read: keep them apart
            self.prev = (t, t, host_s)
            return t
        if t_dev is None:
            raise ProtocolMismatch(f"the device sends no time stamps (no 't' column): use {setting('timestamps', 'host')}")
        if self.prev is None:
            self.prev = (t_dev, t_dev, host_s)
            return t_dev
        dev0, t0, host0 = self.prev
        step = t_dev - dev0
        if wrap_s is not None and step < -wrap_s / 2:
            self.offset_s += wrap_s  # the device counter wrapped
            step += wrap_s
        host_step = host_s - host0
        if 0.0 < step <= host_step + self.JUMP_S:
            t = t_dev + self.offset_s
        elif -self.JUMP_S < step <= 0.0 and not self.reanchor:
            self.stats.stale += 1
            return None
        else:
            t = t0 + max(host_step, 1e-6)
            self.offset_s = t - t_dev
            self.stats.clock_jumps += 1
            self.notify(f"the device clock jumped by {step:+.3f} s (a reset?): log time continues from the "
                        f"host clock at t = {t:.3f} s")
        self.reanchor = False
        self.prev = (t_dev, t, host_s)
        return t


class SampleChecker:
    """Checks a frame as a log row is checked (``io.logs.value_limits``): a value beyond the
    sensor's range is refused (counted, not filtered, not recorded, so that the recording
    stays a valid log), a saturated inclinometer reading becomes "no reading"; volts are
    converted with the profile; the clock stamps it."""

    def __init__(self, profile: SensorProfile, clock: Clock, stats: StreamStats, notify: Notify,
                 imu: "ImuSampler | None" = None):
        self.profile = profile
        self.clock = clock
        self.stats = stats
        self.notify = notify
        self.columns: tuple[str, ...] | None = None
        self.imu = imu

    def _columns_changed(self, f) -> bool:
        st = self.stats
        if f.columns != self.columns:
            if self.columns is not None:
                st.column_changes += 1
                if st.column_changes == 1:
                    self.notify(f"the device changed its columns from {','.join(self.columns)} to "
                                f"{','.join(f.columns)}: those samples are skipped")
                return True
            if isinstance(f, ImuFrame) != (self.imu is not None):
                raise ProtocolMismatch(f"the device sends 6-axis samples (gx, gy, gz, ax, ay, az): give {setting('axis')} "
                                       f"or {setting('tilt3d')}" if self.imu is None else
                                       f"the device sends {','.join(f.columns)}, not a 6-axis IMU's gx, gy, gz, "
                                       f"ax, ay, az: drop {setting('axis')}/{setting('tilt3d')}")
            self.columns = f.columns
        return False

    def _imu_sample(self, f: ImuFrame, host_s: float) -> Sample | None:
        if self._columns_changed(f):
            return None
        g, a = f.gyro, f.acc
        g_max, a_max = _imu_limits()
        if max(abs(v) for v in g) > g_max or any(abs(v) > a_max for v in a if v == v):
            self.stats.out_of_range += 1
            if self.stats.out_of_range == 1:
                self.notify(f"a 6-axis sample beyond any IMU's range (gyro {g!r} deg/s, accelerometer {a!r} m/s^2): "
                            f"skipped; the device must send deg/s and m/s^2")
            return None
        t = self.clock.stamp(f.t_s, f.wrap_s, host_s)
        if t is None:
            return None
        smp = self.imu(t, g, a)
        if smp.incl != smp.incl:
            self.stats.missing_incl += 1
        return smp

    def __call__(self, f: Frame, host_s: float) -> Sample | None:
        if isinstance(f, ImuFrame) or self.imu is not None:
            if not isinstance(f, ImuFrame):
                self._columns_changed(f)  # refuses it (or counts a change of columns)
                return None
            return self._imu_sample(f, host_s)
        st = self.stats
        if f.columns != self.columns:
            if self.columns is not None:
                st.column_changes += 1
                if st.column_changes == 1:
                    self.notify(f"the device changed its columns from {','.join(self.columns)} to "
                                f"{','.join(f.columns)}: those samples are skipped")
                return None
            self.columns = f.columns
            self._limits = value_limits(self.profile, *f.columns)
        lim = self._limits
        g, i = f.gyro, f.incl
        if not (lim.g_lo <= g <= lim.g_hi) or (i == i and not (lim.i_lo <= i <= lim.i_hi)):
            st.out_of_range += 1
            if st.out_of_range == 1:
                self.notify(f"a sample beyond the sensors' range (gyro {g!r} {lim.g_unit}, incl {i!r} {lim.i_unit}; "
                            f"profile '{self.profile.name}'): skipped; wrong unit, or use {setting('sensors')}")
            return None
        t = self.clock.stamp(f.t_s, f.wrap_s, host_s)
        if t is None:
            return None
        gyro = g if f.columns[0] == "gyro" else float(self.profile.gyro.to_units(g))
        incl = i if f.columns[1] == "incl" else float(self.profile.inclinometer.to_units(i))
        if incl != incl:
            st.missing_incl += 1
        elif not (lim.sat_lo_deg < incl < lim.sat_hi_deg):
            st.saturated_incl += 1
            incl = math.nan
        return Sample(t, gyro, incl, (g, i), f.columns)


# ---------------------------------------------------------------------------- 6-axis samples

def _imu_limits() -> tuple[float, float]:
    """A 6-axis sample beyond these is refused: a log's limits (imu.ImuLimits) [deg/s], [m/s^2]."""
    from tiltfusion.io.imu_logs import STANDARD_GRAVITY, ImuLimits

    lim = ImuLimits()
    return lim.gyro_dps, lim.acc_g * STANDARD_GRAVITY


@dataclass(frozen=True)
class ImuMode:
    """How a 6-axis stream is filtered: ``axis`` x|y|z (the single-axis filter on the
    accelerometer's tilt about it, ``up`` the axis up at zero tilt), or ``tilt3d``."""

    axis: str | None = None
    up: str = "z"
    tilt3d: bool = False
    acc_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # calibrated, subtracted [m/s^2]

    def __post_init__(self):
        from tiltfusion.io.imu_logs import accel_tilt_deg

        if (self.axis is None) != self.tilt3d:
            raise TiltfusionError(f"a 6-axis stream: give {setting('axis')} x|y|z for the tilt about one axis, or "
                                  f"{setting('tilt3d')}" if self.axis is None else
                                  f"{setting('axis')} and {setting('tilt3d')} exclude each other")
        if self.axis is not None:
            accel_tilt_deg(np.zeros((0, 3)), self.axis, self.up)  # refuses axis == up


class ImuSampler:
    """(t, gyro, acc) of a 6-axis sample -> :class:`Sample`: with ``--axis`` gyro is the rate
    about the axis and incl the accelerometer's tilt about it, unwrapped as `filter` does;
    with ``--tilt3d`` gyro is gy and incl the accelerometer's pitch (for the read-outs)."""

    def __init__(self, mode: ImuMode):
        from tiltfusion.io.imu_logs import AXES, TiltUnwrapper

        self.mode = mode
        self._offset = np.asarray(mode.acc_offset, dtype=float)
        self._j = AXES.index(mode.axis) if mode.axis else 1
        self._unwrap = TiltUnwrapper()

    def __call__(self, t: float, gyro, acc) -> Sample:
        from tiltfusion.io.imu_logs import accel_tilt_deg

        raw = tuple(float(v) for v in gyro) + tuple(float(v) for v in acc)
        a = np.asarray(acc, dtype=float) - self._offset
        acc = a.tolist()
        if not np.all(np.isfinite(a)) or not any(raw[3:]):  # nan, or a reading of exactly zero
            incl = math.nan
            acc = (math.nan,) * 3
        elif self.mode.tilt3d:
            incl = math.degrees(math.atan2(-a[0], math.hypot(a[1], a[2])))
        else:
            incl = float(self._unwrap(accel_tilt_deg(a[None, :], self.mode.axis, self.mode.up))[0])
        imu = raw[:3] + tuple(float(v) for v in acc)
        return Sample(t, imu[self._j], incl, raw, IMU_COLUMNS, imu)  # the recording keeps the raw reading


def imu_step(mode: ImuMode, filt, fixed_r: bool = False) -> Callable[[Sample, float], object]:
    """The step :func:`run_stream` takes for a 6-axis stream: ``filt.update`` of the
    AdaptiveTiltKalman (``--axis``, with the accelerometer-magnitude variance as `filter`
    adds it, unless ``fixed_r``) or of the Tilt3D (``--tilt3d``)."""
    if mode.tilt3d:
        update3 = filt.update

        def step3(s: Sample, dt: float):
            return update3(*s.imu, dt)

        return step3
    from tiltfusion.io.imu_logs import disturbance_var_deg2

    update = filt.update

    def step(s: Sample, dt: float):
        extra = 0.0 if fixed_r or s.incl != s.incl else float(disturbance_var_deg2(s.imu[3:]))
        return update(s.gyro, s.incl, dt, extra_var=extra)

    return step


# ---------------------------------------------------------------------------- sources

def _ports_found() -> str:
    try:
        from serial.tools.list_ports import comports

        found = sorted(p.device for p in comports())
    except Exception:  # listing is a courtesy; never let it hide the real error
        found = []
    return ", ".join(found) if found else "none"


def open_port(port: str, baud: int, timeout_s: float = TICK_EVERY_S):
    """Open a serial port exclusively, or raise :class:`PortError` saying what to try."""
    import serial

    try:
        return serial.Serial(port, baud, timeout=timeout_s, exclusive=True)
    except serial.SerialException as e:
        code = e.errno
        text = str(e)
        if code == errno.ENOENT or (not os.path.exists(port) and code is None):
            raise PortError(f"{port}: no such serial port (ports found: {_ports_found()}); plug the device in "
                            f"or check the name (Linux /dev/ttyUSB0 or /dev/ttyACM0, macOS /dev/cu.usbserial-*, "
                            f"Windows COM3)") from None
        if code in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EBUSY) or "exclusively lock" in text:
            raise PortError(f"{port}: the port is busy: another program has it open (a serial monitor, "
                            f"another tiltfusion stream, ModemManager); close it and try again") from None
        if code == errno.EACCES:
            raise PortError(f"{port}: permission denied: add your user to the port's group (Linux: "
                            f"sudo usermod -aG dialout $USER, then log in again)") from None
        if "Inappropriate ioctl" in text or code == errno.ENOTTY:
            raise PortError(f"{port}: not a serial port (a plain file?); give the device, e.g. /dev/ttyUSB0, "
                            f"or replay a recorded log with {setting('replay')}") from None
        raise PortError(f"{port}: cannot open: {text}") from None
    except (ValueError, OverflowError) as e:
        raise PortError(f"{port}: cannot open at {baud} baud: {e}") from None


@dataclass
class PortTimeouts:
    """How long a port source waits, in seconds; None = forever.

    reconnect_s:  after the port vanished, how long to keep trying to reopen it
    silence_s:    no byte for this long: a warning (once), the stream goes on
    mismatch_s, mismatch_bytes: bytes arriving for this long, or this many, without a
                  single decodable sample: a :class:`ProtocolMismatch`
    """

    reconnect_s: float | None = None
    silence_s: float = 5.0
    mismatch_s: float = 3.0
    mismatch_bytes: int = 2048
    retry_s: float = 0.25


class PortSource:
    """A serial port (pyserial): bytes -> frames -> checked samples; reconnects."""

    def __init__(self, port: str, baud: int, profile: SensorProfile, protocol: str = "auto",
                 columns: tuple[str, ...] = ("t", "gyro", "incl"), timestamps: str = "auto",
                 timeouts: PortTimeouts | None = None, checksum: str = "auto", imu: ImuMode | None = None):
        self.imu = imu
        self.port = port
        self.baud = baud
        self.protocol = protocol
        self.columns = tuple(columns)
        self.parser: Parser = make_parser(protocol, self.columns, checksum)
        self.timestamps = timestamps
        self.profile = profile
        self.timeouts = timeouts or PortTimeouts()
        self.last_read_s = 0.0  # perf_counter() when the last bytes were read (for the latency benchmark)
        self.pending: list[Sample] = []  # samples read after a stop signal, for run_stream to take
        self._ser = open_port(port, baud)

    def describe(self) -> str:
        return f"{self.port} at {self.baud} baud"

    def batches(self, stats: StreamStats, notify: Notify) -> Iterator[list[Sample]]:
        import serial

        to = self.timeouts
        clock = Clock(self.timestamps == "host", stats, notify)
        check = SampleChecker(self.profile, clock, stats, notify, None if self.imu is None else ImuSampler(self.imu))
        parser = self.parser
        ser = self._ser
        stats.state = "streaming"
        last_bytes = time.monotonic()
        first_byte: float | None = None
        warned_silence = False
        auto_ts = self.timestamps == "auto"

        def checked(frames: list[Frame], host: float) -> list[Sample]:
            nonlocal auto_ts
            if not stats.encoding:
                stats.encoding = getattr(parser, "chosen", parser).name
            if auto_ts:  # "auto": the device's stamps when its frames carry them
                clock.use_host = frames[0].t_s is None
                auto_ts = False
            return [smp for f in frames if (smp := check(f, host)) is not None]

        def drain() -> list[Sample]:
            """What the port holds now, and what follows within DRAIN_S, as checked samples."""
            out: list[Sample] = []
            end = time.monotonic() + DRAIN_S
            try:
                while time.monotonic() < end:
                    waiting = ser.in_waiting
                    if not waiting:
                        time.sleep(0.005)  # bytes written just before may still be on their way
                        if not ser.in_waiting:
                            break
                        continue
                    host = time.monotonic()
                    frames = parser.feed(ser.read(waiting))
                    if frames:
                        out += checked(frames, host)
            except (serial.SerialException, OSError, TypeError):
                pass
            ps = parser.stats
            stats.garbled, stats.comments, stats.dropped = ps.garbled, ps.comments, ps.dropped
            return out

        try:
            while True:
                try:
                    data = ser.read(1)
                    if data:
                        data += ser.read(ser.in_waiting)
                except (serial.SerialException, OSError, TypeError) as e:  # TypeError: pyserial on a closed fd
                    stats.disconnects += 1
                    stats.state = "reconnecting"
                    notify(f"{self.port} vanished ({e}); reconnecting"
                           + (f" for up to {to.reconnect_s:g} s" if to.reconnect_s is not None else " (Ctrl-C to stop)"))
                    ser.close()
                    parser.reset()
                    clock.reanchor = True
                    ser = yield from self._reconnect(notify)
                    self._ser = ser
                    if ser is None:
                        return
                    stats.state = "streaming"
                    last_bytes = time.monotonic()
                    warned_silence = False
                    continue
                host = time.monotonic()
                self.last_read_s = time.perf_counter()
                frames = []
                if data:
                    last_bytes = host
                    first_byte = host if first_byte is None else first_byte
                    frames = parser.feed(data)
                elif not warned_silence and host - last_bytes >= to.silence_s:
                    warned_silence = True
                    notify(f"no data from {self.port} for {to.silence_s:g} s: is the firmware running and "
                           f"sending? (the stream goes on)")
                ps = parser.stats
                stats.garbled, stats.comments, stats.dropped = ps.garbled, ps.comments, ps.dropped
                if not frames:
                    if ps.frames == 0 and first_byte is not None and (
                            ps.bytes_in >= to.mismatch_bytes or host - first_byte >= to.mismatch_s):
                        self._mismatch()
                    yield []
                    continue
                yield checked(frames, host)
        except KeyboardInterrupt:  # a stop: the bytes already received hold samples that arrived
            if ser is not None:
                self.pending = drain()
            raise
        finally:
            if ser is not None:
                ser.close()

    def _mismatch(self) -> None:
        ps = self.parser.stats
        raise ProtocolMismatch(f"{self.port}: no sample in {ps.bytes_in} bytes received at {self.baud} baud "
                               f"({setting('protocol', self.protocol)}): {diagnose(ps, self.protocol, self.columns)}")

    def _reconnect(self, notify: Notify):
        """Reopen the port until it works or the time is up; yields empty batches while waiting."""
        to = self.timeouts
        t0 = time.monotonic()
        while to.reconnect_s is None or time.monotonic() - t0 < to.reconnect_s:
            try:
                ser = open_port(self.port, self.baud)
            except PortError:
                yield []
                time.sleep(to.retry_s)
                continue
            notify(f"reconnected to {self.port} after {time.monotonic() - t0:.1f} s")
            return ser
        notify(f"{self.port} did not come back within {to.reconnect_s:g} s: ending the stream")
        return None


class ReplaySource:
    """A recorded log, read and checked as ``tiltfusion filter`` reads it, paced by its
    time stamps: ``speed`` 1 is real time, 2 twice as fast, 0 as fast as possible."""

    def __init__(self, path: str, profile: SensorProfile, speed: float = 1.0, chunk_rows: int = 65536,
                 fmt=None):
        if not (speed >= 0 and math.isfinite(speed)):
            raise TiltfusionError(f"{setting('speed')} must be a finite number >= 0, got {speed!r}")
        self.path = path
        self.profile = profile
        self.speed = speed
        self.chunk_rows = chunk_rows
        self.fmt = fmt  # the log's layout and units (tiltfusion.io.logs.LogFormat)
        self.report = LogReport(file=str(path))
        self.last_read_s = 0.0

    def describe(self) -> str:
        return f"replay of {self.path} at " + ("full speed" if self.speed == 0 else f"{self.speed:g}x")

    def batches(self, stats: StreamStats, notify: Notify) -> Iterator[list[Sample]]:
        stats.state = "streaming"
        stats.encoding = "log"

        def chunks():
            raw_cols = ("gyro", "incl")
            for chunk in read_log_chunks(self.path, self.profile, chunk_rows=self.chunk_rows, report=self.report,
                                         fmt=self.fmt):
                t, g, inc = chunk.t.tolist(), chunk.gyro.tolist(), chunk.incl.tolist()
                yield t, lambda k, j: [Sample(t[m], g[m], inc[m], (g[m], inc[m]), raw_cols) for m in range(k, j)]

        yield from self._paced(chunks())
        stats.missing_incl = self.report.missing_incl
        stats.saturated_incl = self.report.saturated_incl

    def _paced(self, chunks) -> Iterator[list[Sample]]:
        """Batches of the samples due by now: ``chunks`` yields (time stamps, samples(k, j))."""
        wall0 = t_first = None
        for t, samples in chunks:
            n = len(t)
            k = 0
            if wall0 is None:
                wall0, t_first = time.monotonic(), t[0]
            while k < n:
                if self.speed == 0:
                    j = min(n, k + 1024)
                else:
                    due = t_first + (time.monotonic() - wall0) * self.speed
                    j = k
                    while j < n and t[j] <= due:
                        j += 1
                    if j == k:  # nothing due yet: wait for the next sample, in short naps
                        time.sleep(min(TICK_EVERY_S, (t[k] - due) / self.speed))
                        yield []
                        continue
                self.last_read_s = time.perf_counter()
                yield samples(k, j)
                k = j


class ImuReplaySource(ReplaySource):
    """A recorded 6-axis log (t, gx, gy, gz, ax, ay, az), read and checked as `filter` reads
    it, paced as :class:`ReplaySource`."""

    def __init__(self, path: str, mode: ImuMode, speed: float = 1.0, chunk_rows: int = 65536,
                 acc_unit: str = "m/s2", gyro_unit: str = "deg/s", bad_acc: str = "refuse"):
        from tiltfusion.io.imu_logs import ImuReport

        super().__init__(path, None, speed=speed, chunk_rows=chunk_rows)
        self.mode = mode
        self.units = (acc_unit, gyro_unit, bad_acc)
        self.report = ImuReport(file=str(path))

    def batches(self, stats: StreamStats, notify: Notify) -> Iterator[list[Sample]]:
        from tiltfusion.io.imu_logs import read_imu_chunks

        stats.state = "streaming"
        stats.encoding = "log"
        sampler = ImuSampler(self.mode)
        acc_unit, gyro_unit, bad_acc = self.units

        def chunks():
            for c in read_imu_chunks(self.path, chunk_rows=self.chunk_rows, acc_unit=acc_unit, gyro_unit=gyro_unit,
                                     bad_acc=bad_acc, report=self.report):
                t, g, a = c.t.tolist(), c.gyro.tolist(), c.acc.tolist()
                yield t, lambda k, j: [sampler(t[m], g[m], a[m]) for m in range(k, j)]

        yield from self._paced(chunks())
        stats.missing_incl = self.report.bad_acc_count


class Source(Protocol):
    last_read_s: float

    def describe(self) -> str: ...

    def batches(self, stats: StreamStats, notify: Notify) -> Iterator[list[Sample]]: ...


# ---------------------------------------------------------------------------- sinks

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
                            tilt_cov=np.stack([cols[13], np.zeros(n), cols[14]], 1), bias_var=cols[15:18].T,
                            nis=np.full(n, np.nan), at_rest=cols[18] > 0.5, tilt_extra=cols[19])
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


# ---------------------------------------------------------------------------- the loop

def run_stream(source: Source, kf: TiltKalman, sinks: list[Sink], notify: Notify | None = None,
               duration_s: float | None = None, on_estimate: Callable[[Sample, Estimate], None] | None = None,
               stats: StreamStats | None = None, stop: threading.Event | None = None,
               signals: StopSignals | None = None,
               step: Callable[[Sample, float], object] | None = None) -> StreamSummary:
    """Filter every sample the source yields with ``kf.update`` and hand it to the sinks,
    until the source ends, ``duration_s`` of wall time passed, ``stop`` is set (checked
    every ``TICK_EVERY_S``), or Ctrl-C, SIGTERM or SIGHUP (``signals``, entered by the
    caller, or one of its own in the main thread).

    The first sample of a fresh filter is an update only (dt = 0) and each later one a
    step of its time stamp less the previous, as in the batch ``run``, so the estimates
    equal the batch filter's on the same samples to the bit. ``on_estimate`` is called
    right after each estimate (for measuring latency). ``step(sample, dt)`` replaces
    ``kf.update`` (a 6-axis stream: :func:`imu_step`).

    The files are completed (renamed from ``.part``) after every end but an error. After
    an error a port's partial files stay as ``.part`` (live data cannot be had again); a
    replay's are removed (whole or nothing: the log can be replayed once fixed).
    """
    if signals is None:
        with StopSignals() as own:
            return run_stream(source, kf, sinks, notify, duration_s, on_estimate, stats, stop, own, step)
    notify = notify or (lambda msg: None)
    stats = stats if stats is not None else StreamStats()
    if step is None:
        update = kf.update

        def step(s: Sample, dt: float):
            return update(s.gyro, s.incl, dt)
    adds = [s.add for s in sinks]
    wall0 = time.monotonic()
    next_tick = 0.0
    t_prev: float | None = None
    interrupted = complete = False

    def take(batch: list[Sample]) -> None:
        nonlocal t_prev
        for s in batch:
            e = step(s, 0.0 if t_prev is None else s.t - t_prev)
            t_prev = s.t
            if on_estimate is not None:
                on_estimate(s, e)
            for add in adds:
                add(s, e)
        if batch:
            if stats.samples == 0:
                stats.first_t = batch[0].t
            stats.samples += len(batch)
            stats.last_t = t_prev

    batches = source.batches(stats, notify)
    try:
        try:
            signals.arm()
            for batch in batches:
                take(batch)
                signals.check()  # between batches: every byte read so far is a taken sample
                now = time.monotonic()
                if now >= next_tick:
                    next_tick = now + TICK_EVERY_S
                    for sink in sinks:
                        sink.tick(stats)
                    if (duration_s is not None and now - wall0 >= duration_s) or (stop is not None and stop.is_set()):
                        break
        except KeyboardInterrupt:
            interrupted = True
            signals.armed = False
            try:  # stopped outside the source: let it take what it holds too (a no-op if it ended)
                batches.throw(KeyboardInterrupt())
            except (KeyboardInterrupt, StopIteration):
                pass
            take(getattr(source, "pending", []))  # what had arrived when the signal came
        finally:
            signals.armed = False  # nothing may interrupt completing the files
        complete = True
    except KeyboardInterrupt:  # a signal between the loop's end and the line above
        interrupted = complete = True
    finally:
        signals.armed = False
        stats.state = "ended"
        try:
            batches.close()  # the port is closed before the files are completed
        except Exception:  # a port that fails to close must not cost the files
            pass
        files = _close_sinks(sinks, complete, keep_partial=not isinstance(source, ReplaySource))
    warnings = source.report.warnings() if isinstance(source, ReplaySource) else []
    return StreamSummary(stats, time.monotonic() - wall0, interrupted, files, warnings,
                         signals.signum if interrupted else None)


def _close_sinks(sinks: list[Sink], complete: bool, keep_partial: bool) -> list[str]:
    """Close every sink, even when one fails (its error is raised after the others closed)."""
    files: list[str] = []
    error: BaseException | None = None
    for sink in sinks:
        try:
            files += sink.close(complete, keep_partial=keep_partial)
        except Exception as e:  # one sink failing to close must not lose the others' files
            error = error or e
    if error is not None and complete:
        raise error
    return files
