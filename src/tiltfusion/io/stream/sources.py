"""Where a stream's samples come from: a serial port (:class:`PortSource`, reconnecting)
or a recorded log paced by its time stamps (:class:`ReplaySource`, :class:`ImuReplaySource`)."""

from __future__ import annotations

import errno
import math
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator, Protocol

from tiltfusion.errors import TiltfusionError, setting
from tiltfusion.io.logs import LogReport, read_log_chunks
from tiltfusion.io.protocol import Frame, Parser, diagnose, make_parser
from tiltfusion.sensors.models import SensorProfile
from .imu import ImuMode, ImuSampler
from .samples import (DRAIN_S, TICK_EVERY_S, Clock, Notify, PortError, ProtocolMismatch, Sample, SampleChecker,
                      StreamStats)

if TYPE_CHECKING:
    from .robot import RobotSampler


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
                 timeouts: PortTimeouts | None = None, checksum: str = "auto", imu: ImuMode | None = None,
                 robot: "RobotSampler | None" = None):
        self.imu = imu
        self.robot = robot  # a robot with wheel encoders (robot.RobotSampler)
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
        check = SampleChecker(self.profile, clock, stats, notify, None if self.imu is None else ImuSampler(self.imu),
                              self.robot)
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
                                     bad_acc=bad_acc, report=self.report, axis=self.mode.axis):
                t, g, a = c.t.tolist(), c.gyro.tolist(), c.acc.tolist()
                yield t, lambda k, j: [sampler(t[m], g[m], a[m]) for m in range(k, j)]

        yield from self._paced(chunks())
        stats.missing_incl = self.report.bad_acc_count


class Source(Protocol):
    last_read_s: float

    def describe(self) -> str: ...

    def batches(self, stats: StreamStats, notify: Notify) -> Iterator[list[Sample]]: ...


