"""The sensor's latency: a 6-axis IMU's readings lag the motion they measure (its internal
low-pass filter's group delay, a transport delay, or a clock offset against a reference
system), so an estimate made from the readings up to row k is the attitude of time
t_k - latency. :func:`compensate_latency` turns a :class:`~tiltfusion.estimators.tilt3d.TiltEstimates`
into the estimate of the motion at each row's own time:

* online (causal): predicted ahead with the row's own rate, q_k (x) exp((w_k - b_k) latency / 2);
* offline (the smoother's whole trajectory is known): the smoothed attitude at t_k + latency,
  interpolated along each step's own rotation (q_i (x) exp(f log(q_i^-1 q_i+1))), and
  predicted with the last rate past the end of the log.

The latency is not visible in a log alone (the gyro and the accelerometer lag together: the
innovation likelihood is flat in it), so it is a calibration against a reference: a datasheet
group delay, or fitted against motion capture (``tiltfusion.experiments.broad.fit_latency``
does it leave-one-out on BROAD trials). 0 changes nothing.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ParameterError
from ..geometry import quat_exp, quat_mul, quat_up

if TYPE_CHECKING:
    from .tilt3d import TiltEstimates

__all__ = ["compensate_latency", "MAX_LATENCY_S"]

#: the largest latency accepted [s]: a filter's group delay or a clock offset, not a gap
MAX_LATENCY_S = 1.0
_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def _log(q: np.ndarray) -> np.ndarray:
    """Rotation vectors [rad] (n, 3) of unit quaternions (n, 4), the shorter way round."""
    q = np.where(q[:, :1] < 0.0, -q, q)
    sn = np.linalg.norm(q[:, 1:], axis=1)
    ang = 2.0 * np.arctan2(sn, q[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(sn > 1e-15, ang / np.where(sn > 0.0, sn, 1.0), 2.0)
    return q[:, 1:] * g[:, None]


def compensate_latency(est: "TiltEstimates", gyro, latency_s: float, *, offline: bool) -> "TiltEstimates":
    """The estimates of the motion at each row's time for readings that lag it by
    ``latency_s`` [s] (module doc), in place (quat, up; pitch and roll follow). ``gyro``
    [deg/s] (n, 3) is the log's gyro; ``offline``: ``est`` is a smoothed run (interpolated
    along the trajectory), else an online one (predicted with the rate)."""
    latency_s = float(latency_s)
    if not (math.isfinite(latency_s) and abs(latency_s) <= MAX_LATENCY_S):
        raise ParameterError(f"the latency must be finite and within +-{MAX_LATENCY_S:g} s, got {latency_s!r}")
    gyro = np.asarray(gyro, dtype=float)
    n = len(est)
    if gyro.shape != (n, 3):
        raise ParameterError(f"gyro must be ({n}, 3) as the estimates, got {gyro.shape}")
    if latency_s == 0.0 or n == 0:
        return est
    t, q = est.t, est.quat
    ok = np.isfinite(est.up[:, 0])
    rate = np.radians(gyro) - np.radians(est.bias)  # rad/s, the bias-corrected rate of each row
    if not offline:
        new = quat_mul(q, quat_exp(rate * latency_s))
    else:
        tq = t + latency_s
        i = np.searchsorted(t, tq, side="right") - 1
        inside = (i >= 0) & (i < n - 1)
        j = np.clip(i, 0, n - 2) if n > 1 else np.zeros(n, dtype=int)
        new = np.empty_like(q)
        if n > 1:
            a, b = q[j], q[j + 1]
            f = ((tq - t[j]) / (t[j + 1] - t[j]))[:, None]
            step = _log(quat_mul(a * _CONJ, b))
            new[:] = quat_mul(a, quat_exp(f * step))
            inside &= ok[j + 1]  # the next row has no estimate: predict from this one
        # past either end (or before an estimate): predict with the nearest row's rate
        k = np.clip(i, 0, n - 1)
        k = np.where(ok[k], k, np.arange(n))
        out = ~inside
        new[out] = quat_mul(q[k[out]], quat_exp(rate[k[out]] * (tq[out] - t[k[out]])[:, None]))
    new[~ok] = q[~ok]
    est.quat[:] = new / np.linalg.norm(new, axis=1, keepdims=True)
    up = quat_up(est.quat)
    up[~ok] = np.nan
    est.up[:] = up
    est._pitch_roll = None
    return est
