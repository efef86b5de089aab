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

One module an idea: :mod:`.samples` (the sample, the counts, the clock and the checker),
:mod:`.signals` (stop signals), :mod:`.imu` (6-axis samples), :mod:`.robot` (a robot with wheel
encoders: model-aided tilt), :mod:`.sources` (port, replay),
:mod:`.sinks` (files, read-out), :mod:`.loop` (:func:`run_stream`). Every name is importable from
here. The set-up from ``tiltfusion stream``'s options (which filter, source and sinks) is
:func:`tiltfusion.live.open_stream`: it takes the tuning policy and the robot's parameters,
which sit above this layer.
"""

from .imu import ImuMode, ImuSampler, imu_step
from .loop import run_stream
from .robot import ModelAidedEstimateSink, RobotReplaySource, RobotSampler, RobotStep
from .samples import (DRAIN_S, ESTIMATE_COLUMNS, FLUSH_EVERY_S, RECORD_FORMAT, TICK_EVERY_S, Clock, Notify,
                      PortError, ProtocolMismatch, Sample, SampleChecker, StreamStats, StreamSummary)
from .signals import STOP_SIGNALS, StopSignals, Stopped
from .sinks import (AxisPremiseSink, EstimateSink, LiveCsv, PitchView, Readout, RecordSink, Sink,
                    Tilt3DEstimateSink)
from .sources import ImuReplaySource, PortSource, PortTimeouts, ReplaySource, Source, open_port
from tiltfusion.errors import InputError, TiltfusionError  # noqa: F401 (the module's names before the split)
from tiltfusion.io.protocol import IMU_COLUMNS

__all__ = ["Sample", "StreamStats", "StreamSummary", "PortSource", "ReplaySource", "LiveCsv", "RecordSink",
           "EstimateSink", "Readout", "run_stream", "open_port", "PortError", "ProtocolMismatch",
           "ESTIMATE_COLUMNS", "StopSignals", "Stopped", "ImuMode", "ImuSampler", "ImuReplaySource",
           "Tilt3DEstimateSink", "imu_step", "RobotSampler", "RobotStep", "RobotReplaySource",
           "ModelAidedEstimateSink"]
