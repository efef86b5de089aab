"""Plain references of the single-axis filters: TiltKalman and AdaptiveTiltKalman.

The fast filters' arithmetic is ``estimators/kalman_equations.py``'s ``kalman_step`` (scalar, P as
three numbers, the gain update without the Joseph form); this is the textbook filter it must equal.
"""

from __future__ import annotations

import math

import numpy as np

from ..estimators.adaptive import CHI2_1DOF_999
from ..estimators.base import Estimates, given_params
from ..estimators.kalman import KalmanParams

__all__ = ["ReferenceTiltKalman", "ReferenceAdaptiveTiltKalman", "noisy_log"]


class ReferenceTiltKalman:
    """:class:`~tiltfusion.TiltKalman` as dense matrices (Gao et al. 2010, eq. (5)-(7)).

    State x = [angle, drift]; per step of length dt (0 for the first sample)::

        F = [[1, -dt], [0, a]],  a = T / (T + dt)   (a = 1 for the random-walk drift)
        u = [dt * gyro, a * dt * (C1 + C2) / T]
        x <- F x + u,             P <- F P F' + diag(q_angle, q_drift) * dt
        H = [1, 0],  y = incl - H x,  S = H P H' + r,  K = P H' / S
        x <- x + K y,             P <- (I - K H) P (I - K H)' + K r K'
    """

    def __init__(self, params: KalmanParams | None = None, **kwargs):
        params = given_params(KalmanParams, params, kwargs)
        self.params = params

    def _r(self, y: float, s_prior: float, r: float) -> float:
        """The variance of this reading (the adaptive filter raises it)."""
        return r

    def run(self, t, gyro, incl, extra_var=None) -> Estimates:
        p = self.params
        t, gyro, incl = (np.asarray(a, dtype=float) for a in (t, gyro, incl))
        n = len(t)
        extra = np.zeros(n) if extra_var is None else np.asarray(extra_var, dtype=float)
        inv_T = 0.0 if math.isinf(p.drift_T_s) else 1.0 / p.drift_T_s
        target = p.drift_c1_dps + p.drift_c2_dps
        x = np.array([p.angle0_deg, p.drift0_dps])
        P = np.diag([p.p0_angle, p.p0_drift])
        H = np.array([[1.0, 0.0]])
        out = Estimates.empty(n)
        out.t = t.copy()
        gyro_prev = 0.0
        for k in range(n):
            dt = 0.0 if k == 0 else t[k] - t[k - 1]
            g = gyro_prev if p.gyro_timing == "previous" else gyro[k]
            a = 1.0 / (1.0 + dt * inv_T)
            F = np.array([[1.0, -dt], [0.0, a]])
            u = np.array([dt * g, a * dt * inv_T * target])
            Q = np.diag([p.q_angle * dt, p.q_drift * dt])
            x = F @ x + u
            P = F @ P @ F.T + Q
            y = s = math.nan
            if not math.isnan(incl[k]):
                y = incl[k] - (H @ x)[0]
                r = self._r(y, (H @ P @ H.T)[0, 0] + p.r + extra[k], p.r + extra[k])
                S = (H @ P @ H.T)[0, 0] + r
                K = P @ H.T / S
                x = x + (K * y).ravel()
                IKH = np.eye(2) - K @ H
                P = IKH @ P @ IKH.T + r * (K @ K.T)
                s = S
            else:
                y, s = incl[k], (H @ P @ H.T)[0, 0] + p.r + extra[k]
            gyro_prev = gyro[k]
            out.angle[k], out.drift[k] = x
            out.rate[k] = gyro[k] - x[1]
            out.angle_var[k], out.drift_var[k] = P[0, 0], P[1, 1]
            out.innovation[k], out.innovation_var[k] = y, s
        return out


class ReferenceAdaptiveTiltKalman(ReferenceTiltKalman):
    """:class:`~tiltfusion.AdaptiveTiltKalman` as dense matrices: the reading's variance is
    r + extra_var, raised when the normalised innovation y^2 / S exceeds ``chi2_gate`` so
    that it equals the gate (r = y^2 / gate - H P H')."""

    def __init__(self, params: KalmanParams | None = None, chi2_gate: float = CHI2_1DOF_999, **kwargs):
        super().__init__(params, **kwargs)
        self.chi2_gate = float(chi2_gate)

    def _r(self, y: float, s_prior: float, r: float) -> float:
        if y * y > self.chi2_gate * s_prior:
            return y * y / self.chi2_gate - (s_prior - r)
        return r


def noisy_log(seed: int = 0, n: int = 3000, dt: float = 0.01):
    """A log where every update acts: irregular steps, a moving angle, a drifting gyro,
    white inclinometer noise with outliers (so the adaptive gate fires), missing readings."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5, 1.5, n) * dt)
    angle = 20.0 * np.sin(0.7 * t) + 5.0 * np.sin(3.1 * t)
    rate = np.gradient(angle, t)
    gyro = rate + 2.0 + 0.05 * t + rng.normal(0, 0.3, n)
    incl = angle + rng.normal(0, 0.4, n)
    outlier = rng.random(n) < 0.03
    incl[outlier] += rng.normal(0, 15.0, outlier.sum())
    incl[rng.random(n) < 0.05] = np.nan
    extra = np.abs(rng.normal(0, 0.2, n))
    return t, gyro, incl, extra


def compare_single_axis(seed: int = 0) -> dict[str, float]:
    """Largest difference [deg] between each single-axis fast path and its reference on a noisy log."""
    from ..estimators.adaptive import AdaptiveTiltKalman
    from ..estimators.kalman import TiltKalman

    t, gyro, incl, extra = noisy_log(seed)
    out = {}
    for timing in ("current", "previous"):
        for T in (math.inf, 12.0):
            kp = KalmanParams(q_angle=0.01, q_drift=0.003, r=0.16, drift_T_s=T, drift_c1_dps=1.0,
                              drift_c2_dps=2.0, gyro_timing=timing)
            ref = ReferenceTiltKalman(kp).run(t, gyro, incl)
            fast = TiltKalman(kp).run(t, gyro, incl)
            kf = TiltKalman(kp)
            stream = np.array([kf.update(g, i, dt).angle
                               for g, i, dt in zip(gyro, incl, np.diff(t, prepend=t[0]))])
            aref = ReferenceAdaptiveTiltKalman(kp).run(t, gyro, incl, extra)
            afast = AdaptiveTiltKalman(kp).run(t, gyro, incl, extra_var=extra)
            akf = AdaptiveTiltKalman(kp)
            astream = np.array([akf.update(g, i, dt, x).angle
                                for g, i, dt, x in zip(gyro, incl, np.diff(t, prepend=t[0]), extra)])
            key = f"{timing}/T={T}"
            out[f"TiltKalman.run {key}"] = float(np.max(np.abs(fast.angle - ref.angle)))
            out[f"TiltKalman.update {key}"] = float(np.max(np.abs(stream - ref.angle)))
            out[f"AdaptiveTiltKalman.run {key}"] = float(np.max(np.abs(afast.angle - aref.angle)))
            out[f"AdaptiveTiltKalman.update {key}"] = float(np.max(np.abs(astream - aref.angle)))
    return out
