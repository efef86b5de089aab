"""The estimators the paper compares its filter with, behind the same interface."""

from __future__ import annotations

import math

from ..errors import ParameterError
from .base import Estimate, Estimator

__all__ = ["InclinometerOnly", "GyroIntegration", "Complementary"]

_NAN = float("nan")
_new = tuple.__new__


class InclinometerOnly(Estimator):
    """The inclinometer as it reads; the rate by differencing successive readings.

    A missing reading holds the last angle (and gives rate 0). ``angle_var`` is the
    given ``r`` [deg^2] when known, else nan.
    """

    name = "inclinometer"

    def __init__(self, r: float = _NAN):
        super().__init__()
        self.r = r
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._angle = _NAN

    def update(self, gyro, incl, dt) -> Estimate:
        prev = self._angle
        if incl is None or incl != incl:
            incl = prev
        rate = (incl - prev) / dt if dt > 0 and prev == prev else 0.0
        self._angle = incl
        return _new(Estimate, (incl, rate, 0.0, self.r, _NAN, _NAN, _NAN))


class GyroIntegration(Estimator):
    """The gyro integrated from ``angle0_deg``, with an assumed fixed drift ``drift_dps``
    [deg/s] subtracted (0: the datasheet zero). It runs away with the real drift, as the
    paper shows (Fig. 6a). ``bias_dps`` is the old name of ``drift_dps``, still accepted."""

    name = "gyro"

    def __init__(self, angle0_deg: float = 0.0, drift_dps: float = 0.0, *, bias_dps: float | None = None):
        super().__init__()
        if bias_dps is not None:
            if drift_dps:
                raise ParameterError("give drift_dps or its old name bias_dps, not both")
            drift_dps = bias_dps
        self.angle0_deg = angle0_deg
        self.drift_dps = drift_dps
        self.reset()

    @property
    def bias_dps(self) -> float:
        """The old name of :attr:`drift_dps`."""
        return self.drift_dps

    def reset(self) -> None:
        super().reset()
        self._angle = self.angle0_deg

    def update(self, gyro, incl, dt) -> Estimate:
        rate = gyro - self.drift_dps
        self._angle += dt * rate
        return _new(Estimate, (self._angle, rate, self.drift_dps, _NAN, _NAN, _NAN, _NAN))


class Complementary(Estimator):
    """First-order complementary filter: the gyro above, the inclinometer below
    ``1 / (2 pi tau_s)`` Hz.

        angle = alpha * (angle + dt * gyro) + (1 - alpha) * incl,   alpha = tau / (tau + dt)

    tau_s: crossover time constant [s]. The default 0.5 s (0.32 Hz) is the usual choice
    for a 50-200 Hz balancing robot: short enough that gyro drift of a few deg/s costs
    only tau * drift in angle, long enough to smooth the inclinometer noise.
    The first reading sets the angle; a missing reading integrates the gyro alone.
    """

    name = "complementary"

    def __init__(self, tau_s: float = 0.5):
        super().__init__()
        if not (tau_s > 0 and math.isfinite(tau_s)):
            raise ParameterError(f"tau_s must be a positive number of seconds, got {tau_s!r}")
        self.tau_s = tau_s
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._angle = _NAN

    def update(self, gyro, incl, dt) -> Estimate:
        angle = self._angle
        if incl is None:
            incl = _NAN
        if angle != angle:
            angle = incl if incl == incl else 0.0
        else:
            angle += dt * gyro
            if incl == incl:
                alpha = self.tau_s / (self.tau_s + dt)
                angle = alpha * angle + (1.0 - alpha) * incl
        self._angle = angle
        return _new(Estimate, (angle, gyro, 0.0, _NAN, _NAN, _NAN, _NAN))
