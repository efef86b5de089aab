"""The stream's samples, counts and summary, and the checking of a decoded frame: the
device's clock made into log time (:class:`Clock`) and the value limits of a log
(:class:`SampleChecker`)."""

from __future__ import annotations

import math
import signal
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, NamedTuple

from tiltfusion.errors import TiltfusionError, setting
from tiltfusion.io.logs import value_limits
from tiltfusion.io.protocol import Frame, ImuFrame, RobotFrame
from tiltfusion.sensors.models import SensorProfile

if TYPE_CHECKING:
    from .imu import ImuSampler
    from .robot import RobotSampler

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
    robot:    a robot sample's model-aided inputs (gyro [deg/s], ax, az [m/s^2], encoder
              [rad or m]), else None; then incl is the accelerometer's tilt, raw and columns
              every column received (``robot.RobotSampler``)

    raw and columns end with the columns no filter uses, as received (the recording keeps them).
    """

    t: float
    gyro: float
    incl: float
    raw: tuple[float, ...]
    columns: tuple[str, ...]
    imu: tuple[float, ...] | None = None
    robot: tuple[float, float, float, float] | None = None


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
    converted with the profile; the clock stamps it. ``imu`` (a 6-axis stream) or ``robot``
    (a robot with wheel encoders) turn those frames into samples; a frame of another kind
    than the stream's is refused, saying what to give."""

    def __init__(self, profile: SensorProfile, clock: Clock, stats: StreamStats, notify: Notify,
                 imu: "ImuSampler | None" = None, robot: "RobotSampler | None" = None):
        self.profile = profile
        self.clock = clock
        self.stats = stats
        self.notify = notify
        self.columns: tuple[str, ...] | None = None
        self.imu = imu
        self.robot = robot

    def _kind_refused(self, f) -> str | None:
        want = ImuFrame if self.imu is not None else RobotFrame if self.robot is not None else Frame
        if isinstance(f, want):
            return self.imu.refused(f.columns) if isinstance(f, ImuFrame) else None
        if isinstance(f, ImuFrame):
            return (f"the device sends 6-axis samples (gx, gy, gz, ax, ay, az): give {setting('axis')} or "
                    f"{setting('tilt3d')}")
        if isinstance(f, RobotFrame):
            return (f"the device sends a robot's samples with an encoder column ({','.join(f.columns)}): give "
                    f"{setting('robot')} PRESET|ROBOT.toml or {setting('model_aided')} PARAMS.toml (model-aided tilt)")
        what = f"a 6-axis IMU's gx, gy, gz, ax, ay, az: drop {setting('axis')}/{setting('tilt3d')}" \
            if self.imu is not None else (f"an encoder column (wheel or x): drop {setting('robot')}/"
                                          f"{setting('model_aided')}/{setting('imu_height')}/{setting('wheel_radius')}")
        return f"the device sends {','.join(_names(f))}, not {what}"

    def _columns_changed(self, f) -> bool:
        st = self.stats
        names = _names(f)
        if names != self.columns:
            if self.columns is not None:
                st.column_changes += 1
                if st.column_changes == 1:
                    self.notify(f"the device changed its columns from {','.join(self.columns)} to "
                                f"{','.join(names)}: those samples are skipped")
                return True
            refused = self._kind_refused(f)
            if refused:
                raise ProtocolMismatch(refused)
            self.columns = names
            if isinstance(f, Frame):
                self._limits = value_limits(self.profile, *f.columns)
        return False

    def _out_of_range(self, what: str) -> None:
        self.stats.out_of_range += 1
        if self.stats.out_of_range == 1:
            self.notify(what)

    def _imu_sample(self, f: ImuFrame, host_s: float) -> Sample | None:
        g, a = f.gyro, f.acc
        smp = self._stamped(f, host_s, g, a, lambda t: self.imu(t, g, a, f.columns),
                            lambda: f"a 6-axis sample beyond any IMU's range (gyro {g!r} deg/s, accelerometer {a!r} m/s^2): "
                            f"skipped; the device must send deg/s and m/s^2")
        if smp is not None and f.extra_columns:
            return smp._replace(raw=smp.raw + f.extra, columns=smp.columns + f.extra_columns)
        return smp

    def _robot_sample(self, f: RobotFrame, host_s: float) -> Sample | None:
        values = self.robot.inputs(f)
        return self._stamped(f, host_s, values[:1], values[1:3], lambda t: self.robot(t, f, values),
                             lambda: f"a sample beyond any IMU's range (gyro {values[0]!r} deg/s, accelerometer "
                             f"{values[1:3]!r} m/s^2): skipped; the device must send deg/s and m/s^2 (or deg)")

    def _stamped(self, f, host_s: float, gyro, acc, make: Callable[[float], Sample],
                 beyond: Callable[[], str]) -> Sample | None:
        """What a MEMS sample goes through: refused (``beyond()`` said once) where ``gyro``
        [deg/s] or ``acc`` [m/s^2] exceed any IMU's range, stamped by the clock, ``make``'s
        sample counted where it has no tilt reading."""
        g_max, a_max = _imu_limits()
        if any(abs(v) > g_max for v in gyro) or any(abs(v) > a_max for v in acc if v == v):
            self._out_of_range(beyond())
            return None
        t = self.clock.stamp(f.t_s, f.wrap_s, host_s)
        if t is None:
            return None
        smp = make(t)
        if smp.incl != smp.incl:
            self.stats.missing_incl += 1
        return smp

    def __call__(self, f: Frame, host_s: float) -> Sample | None:
        if self._columns_changed(f):
            return None
        if isinstance(f, ImuFrame):
            return self._imu_sample(f, host_s)
        if isinstance(f, RobotFrame):
            return self._robot_sample(f, host_s)
        st = self.stats
        lim = self._limits
        g, i = f.gyro, f.incl
        if not (lim.g_lo <= g <= lim.g_hi) or (i == i and not (lim.i_lo <= i <= lim.i_hi)):
            self._out_of_range(f"a sample beyond the sensors' range (gyro {g!r} {lim.g_unit}, incl {i!r} "
                               f"{lim.i_unit}; profile '{self.profile.name}'): skipped; wrong unit, or use "
                               f"{setting('sensors')}")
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
        return Sample(t, gyro, incl, (g, i) + f.extra, f.columns + f.extra_columns)


def _names(f) -> tuple[str, ...]:
    """Every column a frame carries but t (what a recording writes after t)."""
    return tuple(f.columns) + tuple(getattr(f, "extra_columns", ()))


def _imu_limits() -> tuple[float, float]:
    """A 6-axis sample beyond these is refused: a log's limits (imu.ImuLimits) [deg/s], [m/s^2]."""
    from tiltfusion.io.imu_logs import STANDARD_GRAVITY, ImuLimits

    lim = ImuLimits()
    return lim.gyro_dps, lim.acc_g * STANDARD_GRAVITY
