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

It is the same step as :class:`TiltKalman` (the ``_STEP`` template of ``kalman.py``, with
its ``{gate}`` slot filled), compiled into a numba batch loop and a streaming closure
that agree to the bit.
"""

from __future__ import annotations

import textwrap

import numpy as np

from ..errors import ParameterError
from .base import Estimate, Estimates
from .kalman import _GENERAL, _STEP, _STREAM_FACTORY, TiltKalman, compile_generated, next_dt

__all__ = ["AdaptiveTiltKalman", "CHI2_1DOF_999"]

#: the 99.9 % point of the chi-square distribution with one degree of freedom
CHI2_1DOF_999 = 10.83

_GATE = """\
if incl == incl:
    y = incl - angle
    if y * y > chi2_gate * s:  # implausible: raise r until the NIS is at the gate
        r = y * y / chi2_gate - p00
        s = p00 + r
"""
_BODY = _STEP.format(**dict(_GENERAL, gate=_GATE))

_STEP_FUNCTION = """
def adaptive_step(angle, drift, p00, p01, p11, gyro_prev, gyro, incl, dt,
                  inv_T, drift_target, q_angle, q_drift, r, use_prev, chi2_gate):
{body}
    return angle, drift, p00, p01, p11, y, s
"""


def _compile(src: str, name: str):
    return compile_generated(src, name, __file__, __name__)  # this file's name: numba's cache finds it


adaptive_step = _compile(_STEP_FUNCTION.format(body=textwrap.indent(_BODY, "    ")), "adaptive_step")
_make_update = _compile(_STREAM_FACTORY.format(
    body=textwrap.indent(_BODY, "        "), keep_prev="gyro_prev = gyro", r="r_base", params=", use_prev, chi2_gate",
    args=", extra_var=0.0", r_line="        r = r_base + extra_var\n", arg_types=" or type(extra_var) is not float",
    arg_names=", extra_var", arg_checks=" and 0.0 <= extra_var < _INF"), "make_update")
_batch_kernel = None


def _kernel():
    # the step functions are module globals, not closure cells: a cell enters numba's cache key,
    # and a dispatcher pickles differently in each process (the kernel compiled on every run)
    global _batch_kernel, _ad_step, _ad_step_dt
    if _batch_kernel is None:
        import numba

        _ad_step = numba.njit(cache=True, inline="always")(adaptive_step)
        _ad_step_dt = numba.njit(cache=True, inline="always")(next_dt)

        @numba.njit(cache=True)
        def run_adaptive(t, steps_given, gyro, incl, extra, state, inv_T, drift_target, q_angle, q_drift, r,
                         use_prev, chi2_gate, out_angle, out_rate, out_drift, out_p00, out_p11, out_y, out_s):
            """As kalman's run_kernel, with the extra variance of each reading."""
            angle, drift, p00, p01, p11 = state[0], state[1], state[2], state[3], state[4]
            gyro_prev, t_prev = state[5], state[6]
            for i in range(t.shape[0]):
                dt, t_prev, ok = _ad_step_dt(t[i], t_prev, steps_given)
                if not ok:
                    return i
                g = gyro[i]
                angle, drift, p00, p01, p11, y, s = _ad_step(angle, drift, p00, p01, p11, gyro_prev, g, incl[i], dt,
                                                         inv_T, drift_target, q_angle, q_drift, r + extra[i],
                                                         use_prev, chi2_gate)
                gyro_prev = g
                out_angle[i], out_rate[i], out_drift[i] = angle, g - drift, drift
                out_p00[i], out_p11[i], out_y[i], out_s[i] = p00, p11, y, s
            state[0], state[1], state[2], state[3], state[4] = angle, drift, p00, p01, p11
            state[5], state[6] = gyro_prev, t_prev
            return -1

        _batch_kernel = run_adaptive
    return _batch_kernel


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
        self.chi2_gate = float(chi2_gate)
        super().__init__(params, **kwargs)

    def reset(self) -> None:
        self._t_prev = None
        p = self.params
        self.update, self._get_state, self._set_state = _make_update(
            p.angle0_deg, p.drift0_dps, p.p0_angle, 0.0, p.p0_drift, 0.0,
            self._inv_T, self._target, p.q_angle, p.q_drift, p.r, self._use_prev, self.chi2_gate)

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

    def _batch(self, t, steps_given, gyro, incl, state, out, extra) -> int:
        p = self.params
        return _kernel()(t, steps_given, gyro, incl, extra, state, self._inv_T, self._target, p.q_angle,
                         p.q_drift, p.r, self._use_prev, self.chi2_gate, out.angle, out.rate, out.drift,
                         out.angle_var, out.drift_var, out.innovation, out.innovation_var)
