"""The true mean-square angle error of an [angle, drift] filter under an identified
sensor-error model, computed (docs/tuning.md, "Choosing the filter by its expected error").

The model (:class:`~tiltfusion.tuning.selftune.NoiseModel`) says how the log's gyro and inclinometer
err; the candidate filter (:class:`~tiltfusion.estimators.KalmanParams`) is a linear
system driven by the same readings. Both integrate the same gyro, so the filter's error
e = [angle_hat - angle, drift_hat - drift] together with the model's own error states,
d = lagged indicated angle - angle and n = the inclinometer's correlated noise, is a linear
system driven only by the model's white noises and a known input (the lag of the motion,
the sine law's deviation): its mean and covariance propagate exactly, step by step over
the log's own time stamps (any steps, dropped readings), with no pseudo-truth:

    predict   e_a <- e_a - dt e_b - w              var(w) = q_angle dt
              e_b <- a e_b - u                     var(u) = q_drift dt
              d   <- al d - cl dth + (1 - cl) sig(k) + (cl - al) sig(k-1) - cl w
              n   <- rho n + e                     var(e) = sigma_i^2 (1 - rho^2)
    update    y = -e_a + d + n + v,  [e_a, e_b] += K y   (K: the filter's own gain)

with dth the angle's increment and sig = S(angle) - angle (sine law) taken from the
model's smoothed angle (the known input), al = exp(-dt/lag), cl = (lag/dt)(1 - al) (the
model's lag, exact for an angle moving linearly over a step), rho = exp(-dt/tau_c).
E[e_a^2] = mean^2 + variance at each step, averaged after the lock-on time, is the
candidate's expected MSE. The optimal causal estimator under the model is the model's own
filter, whose MSE is its posterior angle variance: their ratio is what the 2-state
structure costs. Units: deg, deg/s, s; MSE deg^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ExpectedError", "expected_error", "steady_state_mse", "model_inputs", "step_coefficients"]


def step_coefficients(dt, inv_T, lag, tc):
    """The model's coefficients over a step of ``dt`` [s] (module doc): the drift's
    a = 1/(1 + dt/T) (``inv_T`` = 1/T), the lag's al = exp(-dt/lag) and cl = (lag/dt)(1 - al)
    (both 0 without a lag), the correlated noise's rho = exp(-dt/tau_c) (``tc``; 0: white).
    Plain Python, inlined into the numba kernels here and in selftune (compile_for_numba)."""
    a = 1.0 / (1.0 + dt * inv_T)
    # the lag, exact for an indicated angle that moves linearly over the step:
    # lagged(k) = al lagged(k-1) + (1 - cl) S(angle(k)) + (cl - al) S(angle(k-1))
    if lag > 0:
        al = math.exp(-dt / lag)
        cl = lag / dt * (1.0 - al)
    else:
        al = 0.0
        cl = 0.0
    rho = math.exp(-dt / tc) if tc > 0 else 0.0
    return a, al, cl, rho


def mul4(X, Y, out, y_transposed):
    """out <- X Y (X Y' if ``y_transposed``) for 4 x 4 arrays; returns out (to be inlined: the
    flag a literal, folded away)."""
    for r_ in range(4):
        for c_ in range(4):
            acc = 0.0
            for k_ in range(4):
                acc += X[r_, k_] * (Y[c_, k_] if y_transposed else Y[k_, c_])
            out[r_, c_] = acc
    return out


def congruence4(A, S, W):
    """S <- A S A' for 4 x 4 arrays, in place (``W``: scratch); returns S (to be inlined)."""
    W = mul4(A, S, W, False)
    S = mul4(W, A, S, True)
    return S


_kernel_cache = None


def _error_loop(t, has, dth, sig, qa, qd, var, tc, lag, inv_T, quant, fqa, fqd, fr, p0a, p0d, s0a, s0d, t_from, out):
    # filter's own covariance [[p00, p01], [p01, p11]]
    p00, p01, p11 = p0a, 0.0, p0d
    m = np.zeros(4)
    S = np.zeros((4, 4))
    S[0, 0] = s0a  # the true initial errors' variances (the filter believes p0a, p0d)
    S[1, 1] = s0d
    S[3, 3] = var
    A = np.zeros((4, 4))
    W = np.zeros((4, 4))
    h = np.array([-1.0, 0.0, 1.0, 1.0])
    Sh = np.zeros(4)
    sum_mse = 0.0
    sum_p = 0.0
    sum_nis = 0.0
    sum_bias = 0.0
    sum_y = 0.0
    cnt = 0
    cnt_y = 0
    for i in range(t.shape[0]):
        if i > 0:
            dt = t[i] - t[i - 1]
            a, al, cl, rho = step_coefficients(dt, inv_T, lag, tc)
            # filter prediction, as kalman_step does it
            p01_dt = p01 - dt * p11
            p00 = p00 + dt * (fqa - p01 - p01_dt)
            p01 = a * p01_dt
            p11 = a * a * p11 + fqd * dt
            # joint prediction: s <- A s + c + G w
            for r_ in range(4):
                for c_ in range(4):
                    A[r_, c_] = 0.0
            A[0, 0] = 1.0
            A[0, 1] = -dt
            A[1, 1] = a
            A[2, 2] = al
            A[3, 3] = rho
            m0 = m[0] - dt * m[1]
            m1 = a * m[1]
            m2 = al * m[2] - cl * dth[i] + (1.0 - cl) * sig[i] + (cl - al) * sig[i - 1]
            m3 = rho * m[3]
            m[0], m[1], m[2], m[3] = m0, m1, m2, m3
            S = congruence4(A, S, W)
            qw = qa * dt
            g2 = -cl
            S[0, 0] += qw
            S[0, 2] += -g2 * qw  # the same w enters e_a (as -w) and d (as g2 w)
            S[2, 0] = S[0, 2]
            S[2, 2] += g2 * g2 * qw
            S[1, 1] += qd * dt
            S[3, 3] += var * (1.0 - rho * rho)
        if has[i]:
            s_f = p00 + fr
            k0 = p00 / s_f
            k1 = p01 / s_f
            # expected innovation square, before the update
            hm = 0.0
            for c_ in range(4):
                hm += h[c_] * m[c_]
            hsh = quant
            for r_ in range(4):
                for c_ in range(4):
                    hsh += h[r_] * S[r_, c_] * h[c_]
            ey2 = hm * hm + hsh
            # s <- M s + K v, M = I + K h'
            for r_ in range(4):
                acc = 0.0
                for c_ in range(4):
                    acc += S[r_, c_] * h[c_]
                Sh[r_] = acc
            # M S M' = S + K Sh' + Sh K' + K (h'Sh) K'
            hs = hsh - quant
            S[0, 0] += 2.0 * k0 * Sh[0] + k0 * k0 * hs + k0 * k0 * quant
            S[1, 1] += 2.0 * k1 * Sh[1] + k1 * k1 * hs + k1 * k1 * quant
            v01 = S[0, 1] + k0 * Sh[1] + k1 * Sh[0] + k0 * k1 * (hs + quant)
            S[0, 1] = v01
            S[1, 0] = v01
            for c_ in range(2, 4):
                S[0, c_] += k0 * Sh[c_]
                S[c_, 0] = S[0, c_]
                S[1, c_] += k1 * Sh[c_]
                S[c_, 1] = S[1, c_]
            m[0] += k0 * hm
            m[1] += k1 * hm
            p11 = p11 - k1 * p01
            p00 = k0 * fr
            p01 = k1 * fr
            if t[i] >= t_from:
                sum_nis += ey2 / s_f
                sum_y += ey2
                cnt_y += 1
        if t[i] >= t_from:
            sum_mse += m[0] * m[0] + S[0, 0]
            sum_bias += m[0] * m[0]
            sum_p += p00
            cnt += 1
    out[0] = sum_mse / max(cnt, 1)
    out[1] = sum_p / max(cnt, 1)
    out[2] = sum_nis / max(cnt_y, 1)
    out[3] = sum_bias / max(cnt, 1)
    out[4] = sum_y / max(cnt_y, 1)


def _build():
    import numba

    from tiltfusion.estimators.rewrite import compile_for_numba

    # the helpers inlined: their code is then in the kernel's own name (compile_for_numba), so an
    # edit of either compiles afresh instead of loading numba's cached kernel
    inline = {"step_coefficients": step_coefficients, "congruence4": congruence4, "mul4": mul4}
    return numba.njit(cache=True)(compile_for_numba(_error_loop, inline=inline))


def _kernel():
    global _kernel_cache
    if _kernel_cache is None:
        _kernel_cache = _build()
    return _kernel_cache


@dataclass(frozen=True)
class ExpectedError:
    """What a candidate filter does under the model, averaged after the lock-on time.

    mse_deg2:          E[(angle_hat - angle)^2], the true mean-square angle error [deg^2]
    bias2_deg2:        the part of it from the known input (lag of the motion, sine law) [deg^2]
    filter_var_deg2:   the filter's own mean angle variance (its angle_std^2) [deg^2]
    nees:              mse / filter_var: 1 for an honest angle_std
    nis:               E(y^2) / s, the filter's expected normalised innovation squared
    innovation_var_deg2: E(y^2), the expected innovation square [deg^2]
    """

    mse_deg2: float
    bias2_deg2: float
    filter_var_deg2: float
    nis: float
    innovation_var_deg2: float

    @property
    def nees(self) -> float:
        return self.mse_deg2 / self.filter_var_deg2


@dataclass(frozen=True)
class ModelInputs:
    """The log as the expected-error kernel sees it: time stamps [s], which rows carry a
    reading, and the known input: the angle increment dth [deg] and the sine law's
    deviation sig [deg] per row (from the model's smoothed angle)."""

    t: np.ndarray
    has: np.ndarray
    dth: np.ndarray
    sig: np.ndarray


def model_inputs(model, t, incl, smoothed_angle) -> ModelInputs:
    """Inputs of :func:`expected_error` for ``model`` on a log with the model's smoothed angle."""
    t = np.ascontiguousarray(t, dtype=float)
    th = np.asarray(smoothed_angle, dtype=float)
    dth = np.zeros(len(t))
    dth[1:] = np.diff(th)
    if model.sine_law:
        sig = np.degrees(np.sin(np.radians(th))) - th
    else:
        sig = np.zeros(len(t))
    return ModelInputs(t, np.isfinite(np.asarray(incl, dtype=float)), dth, sig)


def expected_error(model, params, inputs: ModelInputs, settle_s: float = 1.0,
                   prior: tuple[float, float] | None = None) -> ExpectedError:
    """Expected error of the [angle, drift] filter ``params`` under ``model`` over the log
    ``inputs`` (module doc). The filter's drift model must be the model's (same T).
    ``prior``: the true variances of the filter's initial angle and drift errors [deg^2,
    (deg/s)^2] (default: what the filter assumes, p0_angle and p0_drift)."""
    s0a, s0d = (params.p0_angle, params.p0_drift) if prior is None else prior
    inv_T = 0.0 if math.isinf(model.drift_T_s) else 1.0 / model.drift_T_s
    out = np.empty(5)
    _kernel()(inputs.t, inputs.has, inputs.dth, inputs.sig, model.q_angle, model.q_drift, model.incl_var,
              model.incl_corr_s, model.incl_lag_s, inv_T, model.quant_var, params.q_angle, params.q_drift,
              params.r, params.p0_angle, params.p0_drift, s0a, s0d, float(inputs.t[0]) + settle_s, out)
    return ExpectedError(float(out[0]), float(out[3]), float(out[1]), float(out[2]), float(out[4]))


def steady_state_mse(model, params, dt: float) -> float:
    """The steady-state expected MSE [deg^2] of ``params`` under a ``model`` with no lag
    and no sine law, for a regular log of step ``dt`` [s]: the filter's gain from its
    discrete Riccati equation, then the joint covariance of (filter error, inclinometer
    noise) from a discrete Lyapunov equation. The log-propagated :func:`expected_error`
    converges to it (a test checks)."""
    from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

    if model.incl_lag_s > 0 or model.sine_law:
        raise ValueError("steady_state_mse needs a model with no lag and the linear law")
    inv_T = 0.0 if math.isinf(model.drift_T_s) else 1.0 / model.drift_T_s
    a = 1.0 / (1.0 + dt * inv_T)
    F = np.array([[1.0, -dt], [0.0, a]])
    H = np.array([[1.0, 0.0]])
    Qf = np.diag([params.q_angle * dt, params.q_drift * dt])
    Pp = solve_discrete_are(F.T, H.T, Qf + 1e-300 * np.eye(2), np.array([[params.r]]))
    K = Pp @ H.T / (Pp[0, 0] + params.r)
    rho = math.exp(-dt / model.incl_corr_s) if model.incl_corr_s > 0 else 0.0
    # posterior error state s = [e_a, e_b, n]: s_k = M (A s_{k-1} + G w) + K v
    A = np.zeros((3, 3))
    A[:2, :2] = F
    A[2, 2] = rho
    h = np.array([-1.0, 0.0, 1.0])
    Kp = np.array([K[0, 0], K[1, 0], 0.0])
    M = np.eye(3) + np.outer(Kp, h)
    Qw = np.diag([model.q_angle * dt, model.q_drift * dt, model.incl_var * (1 - rho * rho)])
    S = solve_discrete_lyapunov(M @ A, M @ Qw @ M.T + np.outer(Kp, Kp) * model.quant_var)
    return float(S[0, 0])
