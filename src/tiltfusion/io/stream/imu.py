"""6-axis samples: how a 6-axis stream is filtered (:class:`ImuMode`), a frame's values as
a :class:`~.samples.Sample` (:class:`ImuSampler`) and the filter step (:func:`imu_step`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tiltfusion.errors import TiltfusionError, setting
from tiltfusion.io.protocol import IMU_COLUMNS
from .samples import Sample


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

    def refused(self, columns) -> str | None:
        """Why a device sending ``columns`` cannot be filtered in this mode, or None."""
        from tiltfusion.io.imu_logs import axis_columns

        need = IMU_COLUMNS if self.mode.tilt3d else axis_columns(self.mode.axis)
        missing = [c for c in need if c not in columns]
        if not missing:
            return None
        return (f"the device sends {','.join(columns)}, without {', '.join(missing)}: "
                + (f"{setting('tilt3d')} needs all of {', '.join(IMU_COLUMNS)}" if self.mode.tilt3d else
                   f"the filter about {self.mode.axis} needs {', '.join(need)}"))

    def __call__(self, t: float, gyro, acc, columns: tuple[str, ...] = IMU_COLUMNS) -> Sample:
        """``columns``: those the device sent (the recording keeps just them)."""
        from tiltfusion.io.imu_logs import accel_tilt_deg

        six = tuple(float(v) for v in gyro) + tuple(float(v) for v in acc)
        raw = six if columns == IMU_COLUMNS else tuple(six[IMU_COLUMNS.index(c)] for c in columns)
        a = np.asarray(acc, dtype=float) - self._offset
        acc = a.tolist()
        if not np.all(np.isfinite(a)) or not any(six[3:]):  # nan, or a reading of exactly zero
            incl = math.nan
            acc = (math.nan,) * 3
        elif self.mode.tilt3d:
            incl = math.degrees(math.atan2(-a[0], math.hypot(a[1], a[2])))
        else:
            incl = float(self._unwrap(accel_tilt_deg(a[None, :], self.mode.axis, self.mode.up))[0])
        imu = six[:3] + tuple(float(v) for v in acc)
        return Sample(t, imu[self._j], incl, raw, tuple(columns), imu)  # the recording keeps the raw reading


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


