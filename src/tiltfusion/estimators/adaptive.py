"""The paper's filter with an adaptive inclinometer weight: for an accelerometer as the
inclinometer, whose reading is wrong while the body accelerates.

Two things change the weight of each reading, both opt-in (``TiltKalman`` itself is
untouched, to the bit):

* a per-sample extra variance [deg^2] given with the reading; for an accelerometer,
  :func:`tiltfusion.io.imu_logs.disturbance_var_deg2` turns |a| - g into it (a magnitude away
  from g means the body accelerates, so its tilt reading is off);
* a chi-square gate: when the innovation y is implausible, y^2 > gate * s, the variance
  is raised so that y^2 / s equals the gate. The estimate still moves towards the
  reading, by less, so a filter that is wrong recovers, and its variance stays honest.

It is the same step as :class:`TiltKalman`: :func:`~tiltfusion.estimators.kalman_equations.kalman_step`
with its ``gated`` flag on, compiled into the same numba batch kernel (``adaptive=True``) and
inlined into the streaming closure ``make_adaptive_update``; the two agree to the bit.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .base import Estimate, Estimates
from .kalman import TiltKalman, bind_update

__all__ = ["AdaptiveTiltKalman", "CHI2_1DOF_999"]

#: the 99.9 % point of the chi-square distribution with one degree of freedom
CHI2_1DOF_999 = 10.83

class AdaptiveTiltKalman(TiltKalman):
    """:class:`TiltKalman` whose inclinometer weight adapts (see the module doc).

    ``chi2_gate``: the NIS above which a reading's variance is raised (10.83, the 99.9 %
    point of one degree of freedom; inf turns the gate off). Each reading may come with an
    extra variance [deg^2]: ``update(gyro, incl, dt, extra_var)``, ``run(t, gyro, incl,
    extra_var=...)``. With no gate and no extra variance it is ``TiltKalman``, to the bit.
    """

    name = "kalman-adaptive"

    def __init__(self, params=None, chi2_gate: float = CHI2_1DOF_999, **kwargs):
        if not (isinstance(chi2_gate, (int, float)) and chi2_gate > 0):
            raise ParameterError(f"chi2_gate must be > 0 (inf: no gate), got {chi2_gate!r}")
        self.chi2_gate = self._chi2_gate = float(chi2_gate)
        super().__init__(params, **kwargs)

    def _bind(self) -> tuple:
        p = self.params
        return bind_update(self._inv_T != 0.0, self._use_prev, True,
                           (p.angle0_deg, p.drift0_dps, p.p0_angle, 0.0, p.p0_drift, 0.0),
                           (self._inv_T, self._target, p.q_angle, p.q_drift, p.r), self.chi2_gate)

    def update(self, gyro: float, incl: float | None, dt: float, extra_var: float = 0.0) -> Estimate:
        """As :meth:`TiltKalman.update`; ``extra_var`` [deg^2] is added to this reading's variance."""
        raise AssertionError("reset() binds the streaming step")  # pragma: no cover

    def run(self, t, gyro, incl, out: Estimates | None = None, extra_var=None) -> Estimates:
        """As :meth:`TiltKalman.run`; ``extra_var`` (deg^2, one per sample, or None for 0)."""
        return self._run(np.ascontiguousarray(t, dtype=float), False, gyro, incl, out, extra_var)

    def run_record(self, t, gyro, incl):  # pragma: no cover - the RTS record is TiltKalman's
        raise ParameterError("the adaptive filter has no smoother record; smooth with TiltKalman")

    def _run(self, t, steps_given, gyro, incl, out, extra_var=None) -> Estimates:
        n = len(t)
        extra = np.zeros(n) if extra_var is None else np.ascontiguousarray(extra_var, dtype=float)
        if extra.shape != (n,) or not np.all(extra >= 0):
            raise ParameterError(f"extra_var must be {n} numbers >= 0")
        return super()._run(t, steps_given, gyro, incl, out, extra)
