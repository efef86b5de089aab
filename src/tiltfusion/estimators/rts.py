"""Offline smoothing: the Rauch-Tung-Striebel (RTS) smoother for post-processing a log.

A causal filter estimates each sample from the samples up to it; a smoother uses the
whole log, so each estimate also benefits from what came after (the inclinometer's lag
and noise average out from both sides). The RTS smoother is the filter's forward pass
followed by one backward pass (Rauch, Tung & Striebel 1965):

    C(k)    = Pf(k) F(k+1)' Pp(k+1)^-1
    xs(k)   = xf(k) + C(k) (xs(k+1) - xp(k+1))
    Ps(k)   = Pf(k) + C(k) (Ps(k+1) - Pp(k+1)) C(k)'

with xf, Pf the filtered (posterior) and xp, Pp the predicted (prior) state and
covariance, and F(k+1) the transition from sample k to k+1. At the last sample the
smoothed and the filtered estimates are equal; elsewhere Ps <= Pf.

:func:`rts_backward` is the backward pass for any small linear(ised) model; it serves
:func:`smooth` (the paper's [angle, drift] filter) and the sensor-error model of
:mod:`tiltfusion.tuning`.
"""

from __future__ import annotations

import numpy as np

from tiltfusion.estimators.base import Estimates, _check_lengths
from tiltfusion.estimators.kalman import KalmanParams, TiltKalman

__all__ = ["rts_backward", "smooth"]

_backward = None


def _build_backward():
    import numba

    @numba.njit(cache=True)
    def backward(xf, Pf, xp, Pp, F, xs, Ps):
        n = xf.shape[0]
        xs[n - 1] = xf[n - 1]
        Ps[n - 1] = Pf[n - 1]
        for k in range(n - 2, -1, -1):
            C = Pf[k] @ F[k + 1].T @ np.linalg.inv(Pp[k + 1])
            xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])
            Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.T

    return backward


def rts_backward(xf: np.ndarray, Pf: np.ndarray, xp: np.ndarray, Pp: np.ndarray,
                 F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states (n, m) and covariances (n, m, m) from a filter's posteriors ``xf``,
    ``Pf``, priors ``xp``, ``Pp`` and transitions ``F`` (n, m, m; F[k] takes sample k-1
    to k, F[0] is unused)."""
    global _backward
    if _backward is None:
        _backward = _build_backward()
    xs, Ps = np.empty_like(xf), np.empty_like(Pf)
    if len(xf):
        _backward(np.ascontiguousarray(xf), np.ascontiguousarray(Pf), np.ascontiguousarray(xp),
                  np.ascontiguousarray(Pp), np.ascontiguousarray(F), xs, Ps)
    return xs, Ps


def _cov(cols: np.ndarray) -> np.ndarray:
    """(n, 3) columns P00, P01, P11 -> (n, 2, 2) covariances."""
    P = np.empty((len(cols), 2, 2))
    P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1] = cols[:, 0], cols[:, 1], cols[:, 1], cols[:, 2]
    return P


def smooth(params: KalmanParams, t, gyro, incl) -> Estimates:
    """RTS-smoothed estimates of a whole log with the filter ``params``: the filter's
    forward pass (:meth:`TiltKalman.run_record`, the same arithmetic as ``run``) and the
    backward pass. ``innovation`` and ``innovation_var`` are the forward filter's."""
    t = np.ascontiguousarray(t, dtype=float)
    gyro = np.ascontiguousarray(gyro, dtype=float)
    incl = np.ascontiguousarray(incl, dtype=float)
    _check_lengths(t, gyro, incl)
    kf = TiltKalman(params)
    rec = kf.run_record(t, gyro, incl)
    n = len(t)
    F = np.zeros((n, 2, 2))
    F[:, 0, 0] = 1.0
    F[:, 0, 1] = -rec.dt
    F[:, 1, 1] = 1.0 / (1.0 + rec.dt * kf._inv_T)
    xs, Ps = rts_backward(rec.posterior[:, :2], _cov(rec.posterior[:, 2:5]), rec.prior[:, :2],
                          _cov(rec.prior[:, 2:5]), F)
    return Estimates(t, xs[:, 0].copy(), gyro - xs[:, 1], xs[:, 1].copy(), Ps[:, 0, 0].copy(),
                     Ps[:, 1, 1].copy(), rec.posterior[:, 5].copy(), rec.posterior[:, 6].copy())
