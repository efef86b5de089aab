"""Plain reference of the model-matched filter: :class:`~tiltfusion.estimators.matched.MatchedFilter`
as a textbook extended Kalman filter in dense NumPy matrices."""

from __future__ import annotations

import math

import numpy as np

from ..estimators.base import Estimates, given_params
from ..estimators.matched import G0, MatchedFilter, MatchedParams

__all__ = ["ReferenceMatchedFilter", "compare_matched", "matched_log"]

_D2R = math.pi / 180.0
_R2D = 180.0 / math.pi
#: E|X| of a standard normal X: the mean of a half-normal variable of scale 1
_HALF_NORMAL_MEAN = math.sqrt(2.0 / math.pi)
#: the adaptive scale's bounds (MatchedParams.adapt_rate)
_W_MIN, _W_MAX = 1e-3, 1e3


class ReferenceMatchedFilter:
    """The model-matched filter, written as the equations (docs/tuning.md).

    State x = [angle th, drift b, lagged indicated angle li, correlated noise n]. With
    S the inclinometer's law (S(th) = degrees(sin th) with the sine law, else th), per
    step of length dt > 0 with the gyro reading g (beyond the range: its expected rate)::

        th' = th + dt (g - b)
        b'  = a (b + dt target / T),                          a = 1 / (1 + dt / T)
        li' = al li + (1 - cl) S(th') + (cl - al) S(th),      al = e^(-dt/lag), cl = (1 - al) lag / dt
        n'  = rho n,                                          rho = e^(-dt/corr)
        F   = d x' / d x    (the Jacobian, below)
        Q   = q0 G G' + diag(0, q_drift dt, 1e-9 dt, incl_var (1 - rho^2) w),
              G = [1, 0, (1 - cl) S'(th'), 0]': the gyro's noise enters th' and through it li'
        P   <- F P F' + Q

    The reading z = li + n + e(th) + v, e the lever arm's effect (an accelerometer reads
    atan2(g sin th + L alpha, g cos th + L omega^2)), v ~ N(0, quant_var + motion_var gyro^2)::

        H = [de/dth, 0, 1, 1],  y = z - h(x),  S0 = H P H' + R
        S = S0, or with |y| > k sqrt(S0) the Huber variance S0 |y| / (k sqrt(S0))
        K = P H' / S,  x <- x + K y,  P <- (I - K H) P (I - K H)' + K R K'   (Joseph form)

    A clipped gyro (|gyro| >= range) reads the bound: the true rate is beyond it by a
    half-normal excess of scale clip_std, the same over the episode (its nc-th sample), so
    g = gyro + sign(gyro) clip_std E|X| and q0 = q_angle dt + (dt clip_std)^2 Var|X| (2 nc - 1).
    Held readings: a reading equal to the last one is none. Adaptive variance: after each
    reading w <- w exp(adapt_rate (min(y^2/S0, 25) - 1)) in [1e-3, 1e3], and P <- D P D,
    D = diag(1, 1, 1, sqrt(w / w_before)).
    """

    def __init__(self, params: MatchedParams | None = None, **kwargs):
        params = given_params(MatchedParams, params, kwargs)
        self.params = params
        self.nll = math.nan
        #: how often each branch acted in the last run (the tests check that they all did)
        self.counts: dict[str, int] = {}

    def run(self, t, gyro, incl, burn: int = 3) -> Estimates:
        """Filter a log from the initial state; ``self.nll`` is the innovations' negative
        log-likelihood after ``burn`` readings (Gaussian, or Huber's density beyond k)."""
        p = self.params
        t, gyro, incl = (np.asarray(a, dtype=float) for a in (t, gyro, incl))
        n_samples = len(t)
        inv_T = 0.0 if math.isinf(p.drift_T_s) else 1.0 / p.drift_T_s
        kl = p.lever_arm_m / G0  # the lever arm in units of g: accelerations in rad/s^2 become fractions of g
        x = np.array([p.angle0_deg, p.drift0_dps, p.angle0_deg, 0.0])
        # the lagged reading starts with the angle (fully correlated), the noise stationary
        P = np.array([[p.p0_angle + 1e-6, 0.0, p.p0_angle, 0.0],
                      [0.0, p.p0_drift, 0.0, 0.0],
                      [p.p0_angle, 0.0, p.p0_angle, 0.0],
                      [0.0, 0.0, 0.0, p.incl_var]])
        gyro_prev, clipped, last_reading, w = 0.0, 0, math.nan, 1.0
        out = Estimates.empty(n_samples)
        out.t = t.copy()
        nll, seen = 0.0, 0
        counts = dict.fromkeys(("clipped", "updates", "huber", "held"), 0)
        for k in range(n_samples):
            dt = 0.0 if k == 0 else t[k] - t[k - 1]
            omega = gyro[k]
            alpha = 0.0
            if dt > 0.0:
                alpha = (omega - gyro_prev) / dt
                g, q0 = omega, p.q_angle * dt
                if abs(omega) >= p.gyro_range_dps:
                    clipped += 1
                    counts["clipped"] += 1
                    g = omega + math.copysign(p.clip_rate_std_dps * _HALF_NORMAL_MEAN, omega)
                    q0 += (dt * p.clip_rate_std_dps) ** 2 * (1.0 - _HALF_NORMAL_MEAN ** 2) * (2 * clipped - 1)
                else:
                    clipped = 0
                x, F, G, rho = self._transition(x, g, dt, inv_T)
                Q = q0 * np.outer(G, G) + np.diag([0.0, p.q_drift * dt, 1e-9 * dt, p.incl_var * (1 - rho ** 2) * w])
                P = F @ P @ F.T + Q
            gyro_prev = omega
            z = incl[k]
            if p.held_readings:
                if z == last_reading:
                    z = math.nan
                    counts["held"] += 1
                elif not math.isnan(z):
                    last_reading = z
            y = s = math.nan
            if not math.isnan(z):
                h, de = self._measurement(x, kl, alpha, omega)
                H = np.array([[de, 0.0, 1.0, 1.0]])
                R = p.quant_var + p.motion_var * omega ** 2
                y = z - h
                s0 = (H @ P @ H.T)[0, 0] + R
                s = s0
                counts["updates"] += 1
                if abs(y) > p.robust_k * math.sqrt(s0):
                    counts["huber"] += 1
                    s = s0 * abs(y) / (p.robust_k * math.sqrt(s0))
                K = P @ H.T / s
                x = x + K[:, 0] * y
                IKH = np.eye(4) - K @ H
                P = IKH @ P @ IKH.T + R * (K @ K.T)
                seen += 1
                if seen > burn:
                    u = y * y / s0
                    if u > p.robust_k ** 2:
                        nll += 0.5 * math.log(2 * math.pi * s0) + p.robust_k * math.sqrt(u) - 0.5 * p.robust_k ** 2
                    else:
                        nll += 0.5 * (math.log(2 * math.pi * s0) + u)
                if p.adapt_rate != 0.0:
                    w_before = w
                    w = min(max(w * math.exp(p.adapt_rate * (min(y * y / s0, 25.0) - 1.0)), _W_MIN), _W_MAX)
                    D = np.diag([1.0, 1.0, 1.0, math.sqrt(w / w_before)])
                    P = D @ P @ D
            out.angle[k], out.drift[k] = x[0], x[1]
            out.rate[k] = omega - x[1]
            out.angle_var[k], out.drift_var[k] = P[0, 0], P[1, 1]
            out.innovation[k], out.innovation_var[k] = y, s
        self.nll = nll
        self.counts = counts
        return out

    def _law(self, th: float) -> tuple[float, float]:
        """The inclinometer's law S(th) [deg] and its slope S'(th)."""
        if self.params.sine_law:
            return math.degrees(math.sin(math.radians(th))), math.cos(math.radians(th))
        return th, 1.0

    def _transition(self, x, g, dt, inv_T):
        """The state after the step, its Jacobian F, the gyro noise's input column G and rho."""
        p = self.params
        th, b, li, n = x
        a = 1.0 / (1.0 + dt * inv_T)
        al = math.exp(-dt / p.incl_lag_s) if p.incl_lag_s > 0 else 0.0
        cl = (1.0 - al) * p.incl_lag_s / dt
        rho = math.exp(-dt / p.incl_corr_s) if p.incl_corr_s > 0 else 0.0
        th1 = th + dt * (g - b)
        s1, ds1 = self._law(th1)
        s0, ds0 = self._law(th)
        x1 = np.array([th1, a * (b + dt * inv_T * p.drift_target_dps), al * li + (1 - cl) * s1 + (cl - al) * s0,
                       rho * n])
        F = np.array([[1.0, -dt, 0.0, 0.0],
                      [0.0, a, 0.0, 0.0],
                      [(1 - cl) * ds1 + (cl - al) * ds0, -(1 - cl) * ds1 * dt, al, 0.0],
                      [0.0, 0.0, 0.0, rho]])
        G = np.array([1.0, 0.0, (1 - cl) * ds1, 0.0])
        return x1, F, G, rho

    @staticmethod
    def _measurement(x, kl, alpha, omega):
        """The predicted reading li + n + e(th) [deg] and de/dth, e(th) = atan2(sin th + kl alpha,
        cos th + kl omega^2) - th (alpha, omega in rad/s^2, rad/s)."""
        th = math.radians(x[0])
        ta, rc = kl * math.radians(alpha), kl * math.radians(omega) ** 2
        fa, fb = math.sin(th) + ta, math.cos(th) + rc
        e = math.degrees(math.atan2(fa, fb)) - x[0] if kl != 0.0 else 0.0
        # d atan2(fa, fb) / d th = (fb cos th + fa sin th) / (fa^2 + fb^2)
        de = (fb * math.cos(th) + fa * math.sin(th)) / (fa * fa + fb * fb) - 1.0 if kl != 0.0 else 0.0
        return x[2] + x[3] + e, de


#: every extension at once but held readings (their own case): clipping, the lever arm, the
#: sine law, lag, correlated noise, motion variance, Huber, the adaptive variance, a first-order drift
EVERY_BRANCH = MatchedParams(q_angle=0.01, q_drift=4e-4, incl_var=0.5, incl_corr_s=0.05, incl_lag_s=0.03,
                             sine_law=True, quant_var=0.05, gyro_range_dps=25.0, clip_rate_std_dps=30.0,
                             lever_arm_m=0.3, motion_var=1e-4, robust_k=2.0, held_readings=False, adapt_rate=0.1,
                             drift_T_s=30.0, drift_target_dps=1.5)


def matched_log(seed: int = 0, n: int = 3000, gyro_range_dps: float = 25.0, held: bool = False):
    """A noisy log where every branch acts: :func:`~tiltfusion.reference.noisy_log` with the
    gyro clipped at its range and, if ``held``, each reading held over two samples."""
    from .single_axis import noisy_log

    t, gyro, incl, _ = noisy_log(seed, n)
    gyro = np.clip(gyro, -gyro_range_dps, gyro_range_dps)
    if held:
        incl = incl.copy()
        incl[1::2] = incl[0:-1:2]
    return t, gyro, incl


def compare_matched(seed: int = 0) -> dict[str, float]:
    """Largest difference [deg] between MatchedFilter's batch and streaming paths and the reference."""
    out = {}
    for label, params, held in (("every branch", EVERY_BRANCH, False),
                                ("held readings", EVERY_BRANCH.replace(held_readings=True, adapt_rate=0.0), True),
                                ("plain", MatchedParams(q_angle=0.01, q_drift=1e-3, incl_var=0.3), False)):
        t, gyro, incl = matched_log(seed, held=held)
        ref = ReferenceMatchedFilter(params).run(t, gyro, incl)
        fast = MatchedFilter(params).run(t, gyro, incl)
        f = MatchedFilter(params)
        stream = np.array([f.update(float(g), float(z), float(d)).angle
                           for g, z, d in zip(gyro, incl, np.diff(t, prepend=t[0]))])
        out[f"MatchedFilter.run {label}"] = float(np.max(np.abs(fast.angle - ref.angle)))
        out[f"MatchedFilter.update {label}"] = float(np.max(np.abs(stream - ref.angle)))
    return out
