"""A robot with wheel encoders on the stream: its frames as samples (:class:`RobotSampler`),
model-aided tilt on each (:class:`RobotStep`), a recorded robot log replayed
(:class:`RobotReplaySource`) and the estimates in ``filter``'s format for robot logs
(:class:`ModelAidedEstimateSink`).

The columns are a robot log's (:mod:`tiltfusion.io.robot_logs`): the pitch rate ``gyro`` or
``gy`` [deg/s], the tilt sensor ``ax, az`` [m/s^2] or ``incl`` [deg] (converted with the
function ``filter`` uses, so live and batch agree), the encoder ``wheel`` [rad] or ``x``
[m]; every other column is carried along into the recording.
"""

from __future__ import annotations

import math
import os
from typing import Iterator

import numpy as np

from tiltfusion.estimators import Estimate
from tiltfusion.estimators.model_aided import ModelAidedParams, ModelAidedTilt
from tiltfusion.io.protocol import RobotFrame
from tiltfusion.io.robot_logs import GYRO_COLUMNS, OUT_COLUMNS, encoder_of, incl_to_acc, read_robot_log
from .samples import Notify, Sample, StreamStats
from .sinks import LiveCsv
from .sources import ReplaySource

__all__ = ["RobotSampler", "RobotStep", "RobotReplaySource", "ModelAidedEstimateSink"]


class RobotSampler:
    """A :class:`RobotFrame` -> the model-aided inputs and a :class:`Sample` (incl: the
    accelerometer's tilt atan2(-ax, az), or the inclinometer's reading, for the read-outs)."""

    def __init__(self, gravity_mps2: float):
        self.gravity_mps2 = gravity_mps2
        self._layout: tuple[tuple[str, ...], tuple[int, ...]] | None = None

    def _indices(self, columns: tuple[str, ...]) -> tuple[int, ...]:
        if self._layout is None or self._layout[0] != columns:
            g = next(c for c in GYRO_COLUMNS if c in columns)
            tilt = ("ax", "az") if "ax" in columns and "az" in columns else ("incl",)
            self._layout = (columns, tuple(columns.index(c) for c in (g, *tilt, encoder_of(columns))))
        return self._layout[1]

    def inputs(self, f: RobotFrame) -> tuple[float, float, float, float]:
        """(gyro [deg/s], ax, az [m/s^2], encoder [rad or m]) of a frame."""
        idx = self._indices(f.columns)
        v = f.values
        if len(idx) == 3:  # an inclinometer: the (ax, az) it stands for, as `filter` converts it
            ax, az = incl_to_acc(np.array([v[idx[1]]]), self.gravity_mps2)
            return v[idx[0]], float(ax[0]), float(az[0]), v[idx[2]]
        return v[idx[0]], v[idx[1]], v[idx[2]], v[idx[3]]

    def __call__(self, t: float, f: RobotFrame, inputs: tuple[float, float, float, float]) -> Sample:
        g, ax, az = inputs[:3]
        incl = math.degrees(math.atan2(-ax, az)) if ax == ax and az == az else math.nan
        return Sample(t, g, incl, f.values, f.columns, None, inputs)


class RobotStep:
    """The step :func:`~.loop.run_stream` takes for a robot: ``ModelAidedTilt.update`` on the
    sample's inputs. The filter is made with the first sample, whose columns say the
    encoder ("wheel" or "x"); ``filt`` is it (None before)."""

    def __init__(self, params: ModelAidedParams):
        self.params = params
        self.filt: ModelAidedTilt | None = None

    def __call__(self, s: Sample, dt: float) -> Estimate:
        if self.filt is None:
            self.filt = ModelAidedTilt(self.params.replace(encoder=encoder_of(s.columns)))
        return self.filt.update(*s.robot, dt)


class RobotReplaySource(ReplaySource):
    """A recorded robot log, read and checked as ``filter`` reads it (``read_robot_log``),
    paced as :class:`ReplaySource`."""

    def __init__(self, path: str | os.PathLike, gravity_mps2: float, speed: float = 1.0):
        super().__init__(str(path), None, speed=speed)
        self.gravity_mps2 = gravity_mps2

    def batches(self, stats: StreamStats, notify: Notify) -> Iterator[list[Sample]]:
        stats.state = "streaming"
        stats.encoding = "log"
        log = read_robot_log(self.path, self.gravity_mps2)
        cols = ("gyro", "ax", "az", log.encoder)
        t, g, ax, az, enc = (a.tolist() for a in (log.t, log.gyro, log.ax, log.az, log.enc))

        def samples(k, j):
            out = []
            for m in range(k, j):
                inputs = (g[m], ax[m], az[m], enc[m])
                incl = math.degrees(math.atan2(-ax[m], az[m])) if ax[m] == ax[m] and az[m] == az[m] else math.nan
                out.append(Sample(t[m], g[m], incl, inputs, cols, None, inputs))
            return out

        yield from self._paced(iter([(t, samples)]))
        stats.missing_incl = int(np.sum(~(np.isfinite(log.ax) & np.isfinite(log.az))))


class ModelAidedEstimateSink(LiveCsv):
    """The model-aided estimates in ``filter``'s format for robot logs (its columns, number
    format and arithmetic: the standard deviations as numpy's sqrt of the variances), so the
    two compare equal; ``step`` is the stream's :class:`RobotStep` (the axle's acceleration
    and the correction come from its filter)."""

    def __init__(self, path: str | os.PathLike, step: RobotStep):
        super().__init__(path, OUT_COLUMNS)
        self.step = step

    def add(self, s: Sample, e: Estimate) -> None:
        acc, corr, _ = self.step.filt.last_correction
        self.rows.append((s.t, e.angle, e.rate, e.drift, e.angle_var, e.drift_var, acc, corr))

    def _columns(self, cols: np.ndarray) -> dict[str, np.ndarray]:
        t, angle, rate, drift, angle_var, drift_var, acc, corr = cols
        return {"t": t, "angle": angle, "rate": rate, "drift": drift, "angle_std": np.sqrt(angle_var),
                "drift_std": np.sqrt(drift_var), "axle_acc": acc, "correction": corr}
