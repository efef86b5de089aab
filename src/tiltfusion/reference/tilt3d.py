"""Plain reference of the 3-D tilt filter: :class:`~tiltfusion.Tilt3D` as the textbook
error-state (multiplicative) Kalman filter in dense NumPy matrices.

Nominal state: the attitude quaternion q (sensor to earth), the gyro bias b [rad/s], the
high-passed horizontal velocity v [m/s]. Error state (7): the tilt error dtheta (earth x,
y), the bias error (3), the velocity error (2); covariance P (7 x 7). Per step of length dt::

    predict   q <- q (x) exp((w - b) dt / 2),  R = R(q)
              v <- phi (v + dt (R f)[0:2]),    phi = exp(-dt / vel_tau_s)
              F = I, F[0:2, 2:5] = -dt R[0:2, :], F[5, 5] = F[6, 6] = phi,
                     F[5, 1] = phi dt g, F[6, 0] = -phi dt g
              P <- F P F' + Q dt,  Q = diag(q_gyro, q_gyro, q_bias x 3, q_vel x 2)
              shock, when |f - f_last| > shock (f_last, w_last: the last sample with a reading):
                  per earth axis c = x, y, e = |(R (f - f_last))[c]| - shock,
                  P[5 + c, 5 + c] += (e dt)^2 where e > 0; vk += |(R (w - w_last))[0:2] dt|^2
              gyro scale: H[a] += R[0:2, a] (w - b)[a] dt for each sensor axis a
    measure   one at a time, on the error estimate dx (from 0):
              the accelerometer's direction: z = the rotation vector (earth x, y) taking
                  u = R f / |f| onto e_z, H = [I2 0], R_acc = (r_acc / dt + k_mag ((|f| - g)/g)^2) I2;
                  S = H P H' + R_acc, gated: S <- S NIS / gate when NIS = z' S^-1 z > gate
              the velocity: 0 = v + dx[5:7] + noise (r_vel / dt), each component, gated
              at rest: the gyro reading = b + dx[2:5] + noise (q_gyro / dt), each axis
              K = P H' S^-1, dx <- dx + K (y - H dx), P <- (I - K H) P (I - K H)' + K R K'
              (R the gated S less H P H')
    reset     q <- exp(dtheta / 2) (x) q, b <- b + dx[2:5], v <- v + dx[5:7]
    extra     c = tr(P+[0:2, 0:2]) / tr(P-[0:2, 0:2]),  H <- c H,  vk <- c^2 vk,
              vs = q_scale sum(H^2) + vk  (reported in tilt_std, not in the gain)

with the rest detector and the finite-state guard of the module
doc of :mod:`tiltfusion.estimators.tilt3d`. Written to be read and to check the fast paths
(numba batch, the compiled streaming step, the exported C) against, not to be fast.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from ..estimators.base import given_params
from ..estimators.tilt3d import Tilt3DParams, TiltEstimates
from ..estimators.tilt3d_state import CONSTS, P0_VEL
from ..geometry import GRAVITY_MPS2, quat_exp, quat_matrix, quat_mul

__all__ = ["ReferenceTilt3D", "noisy_imu_log", "compare_tilt3d"]

D2R = math.pi / 180.0


class ReferenceTilt3D:
    """:class:`~tiltfusion.Tilt3D` as dense matrices (module doc); same constructor, and
    ``run`` gives the same :class:`~tiltfusion.estimators.tilt3d.TiltEstimates`."""

    def __init__(self, params: Tilt3DParams | None = None, **kwargs):
        params = given_params(Tilt3DParams, params, kwargs)
        self.params = params

    def run(self, t, gyro, acc, loglik: bool = False) -> TiltEstimates:
        k = dict(zip(CONSTS, self.params.constants()))
        t, gyro, acc = (np.asarray(a, dtype=float) for a in (t, gyro, acc))
        n = len(t)
        out = TiltEstimates.empty(n)
        out.t = t.copy()
        out.loglik = np.zeros(n) if loglik else None
        s = {"q": np.array([1.0, 0.0, 0.0, 0.0]), "b": np.zeros(3), "v": np.zeros(2), "P": np.zeros((7, 7)),
             "lg": np.zeros(3), "la": np.zeros(3), "ra": np.zeros(3), "rest_s": 0.0, "vs": 0.0, "ready": False,
             "ap": np.zeros(3), "gp": np.zeros(3), "hs": np.zeros((3, 2)), "vk": 0.0}
        for i in range(n):
            if i and not t[i] > t[i - 1]:
                raise ParameterError(f"time stamps must increase: t[{i}] = {t[i]!r} after {t[i - 1]!r}")
            dt = t[i] - t[i - 1] if i else 0.0
            before = {key: np.copy(val) for key, val in s.items()}
            nis, rest, ll = self._step(s, k, gyro[i] * D2R, acc[i], dt)
            finite = all(np.isfinite(val).all() for val in s.values())
            if not finite:  # the guard: a step that would leave the state non-finite is dropped
                s = before
                nis, rest, ll = math.nan, False, 0.0
            q, P = s["q"], s["P"]
            out.quat[i] = q
            out.up[i] = quat_matrix(q)[2] if s["ready"] and finite else math.nan  # R' e_z
            out.bias[i] = s["b"] / D2R
            out.tilt_cov_rad2[i] = P[0, 0], P[0, 1], P[1, 1]
            out.bias_var_rad2[i] = np.diag(P)[2:5]
            out.tilt_extra_rad2[i] = s["vs"] + 2.0 * k["tilt_floor"]
            out.nis[i], out.at_rest[i] = nis, rest
            if loglik:
                out.loglik[i] = ll
        return out

    @staticmethod
    def _step(s, k, g, f, dt):
        an2 = float(f @ f)
        acc_ok = 0.0 < an2 < math.inf
        nis, rest, ll = math.nan, False, 0.0
        if not s["ready"]:
            if acc_ok:  # the first tilt: the shortest rotation taking the measured up onto e_z
                u = f / math.sqrt(an2)
                sn = math.hypot(u[0], u[1])
                if sn > 1e-12:
                    s["q"] = quat_exp(np.array([u[1], -u[0], 0.0]) / sn * math.atan2(sn, u[2]))
                else:
                    s["q"] = np.array([1.0, 0.0, 0.0, 0.0]) if u[2] > 0 else np.array([0.0, 1.0, 0.0, 0.0])
                s["v"] = np.zeros(2)
                s["P"] = np.diag([k["p0_tilt"]] * 2 + [k["p0_bias"]] * 3 + [P0_VEL] * 2)
                s["lg"], s["la"], s["ra"] = g.copy(), f.copy(), f.copy()
                s["rest_s"], s["ready"] = 0.0, True
                s["ap"], s["gp"], s["hs"], s["vs"], s["vk"] = f.copy(), g.copy(), np.zeros((3, 2)), 0.0, 0.0
            return nis, rest, ll
        # predict
        rotvec = (g - s["b"]) * dt
        q = quat_mul(s["q"], quat_exp(rotvec))
        q = q / np.linalg.norm(q)
        R = quat_matrix(q)
        phi = math.exp(-dt * k["inv_tau_v"])
        s["v"] = phi * (s["v"] + dt * (R @ f)[:2]) if acc_ok else phi * s["v"]
        F = np.eye(7)
        F[0:2, 2:5] = -dt * R[0:2, :]
        F[5, 5] = F[6, 6] = phi
        F[5, 1], F[6, 0] = phi * dt * k["g0"], -phi * dt * k["g0"]
        Q = np.diag([k["q_gyro"]] * 2 + [k["q_bias"]] * 3 + [k["q_vel"]] * 2) * dt
        P = F @ s["P"] @ F.T + Q
        if acc_ok:  # the shock model: an accelerometer jump beyond `shock` is not integrated as motion
            if np.sum((f - s["ap"]) ** 2) > k["shock"] ** 2:
                e = np.abs(R[0:2] @ (f - s["ap"])) - k["shock"]
                for c in range(2):
                    if e[c] > 0:
                        P[5 + c, 5 + c] += (e[c] * dt) ** 2
                turn = R[0:2] @ (g - s["gp"]) * dt  # the turn's error: reported, not in the gain
                s["vk"] += float(turn @ turn)
            s["ap"], s["gp"] = f.copy(), g.copy()
        s["hs"] = s["hs"] + R[0:2].T * rotvec[:, None]  # each axis' turned angle, earth x, y
        tp = P[0, 0] + P[1, 1]
        shrink = 1.0
        if k["use_rest"]:
            rest = ReferenceTilt3D._rest(s, k, P, g, f, acc_ok, dt)
        if acc_ok or rest:
            dx = np.zeros(7)
            if acc_ok:
                an = math.sqrt(an2)
                u = R @ f / an
                sn = math.hypot(u[0], u[1])
                z = np.array([u[1], -u[0]]) * (math.atan2(sn, u[2]) / sn if sn > 0 else 1.0)
                H = np.hstack([np.eye(2), np.zeros((2, 5))])
                r = k["r_acc"] / dt + k["k_mag"] * ((an - k["g0"]) / k["g0"]) ** 2
                S = H @ P @ H.T + r * np.eye(2)
                nis = float(z @ np.linalg.solve(S, z))
                if nis > k["gate_acc"]:
                    S = S * (nis / k["gate_acc"])
                ll -= 0.5 * (min(nis, k["gate_acc"]) + math.log(np.linalg.det(S))) + math.log(2 * math.pi)
                dx, P = ReferenceTilt3D._update(dx, P, H, z, S)
                if k["use_vel"]:
                    for c in range(2):
                        y = -(s["v"][c] + dx[5 + c])
                        dx, P, _ = ReferenceTilt3D._scalar(dx, P, 5 + c, y, k["r_vel"] / dt, k["gate_vel"])
            if rest:
                for a in range(3):
                    y = g[a] - (s["b"][a] + dx[2 + a])
                    dx, P, term = ReferenceTilt3D._scalar(dx, P, 2 + a, y, k["q_gyro"] / dt, math.inf)
                    ll += term
            # reset
            q = quat_mul(quat_exp(np.array([dx[0], dx[1], 0.0])), q)
            q = q / np.linalg.norm(q)
            s["b"] = s["b"] + dx[2:5]
            s["v"] = s["v"] + dx[5:7]
            if tp > 0:
                shrink = (P[0, 0] + P[1, 1]) / tp
        s["hs"] = s["hs"] * shrink  # a fixed error shrinks as the filter's own variance does
        s["vk"] = s["vk"] * shrink ** 2
        s["vs"] = k["q_scale"] * float(np.sum(s["hs"] ** 2)) + s["vk"]
        s["q"], s["P"] = q, P
        return nis, rest, ll

    @staticmethod
    def _update(dx, P, H, y, S):
        """The Kalman update with the (gated) innovation covariance S, Joseph form; y is the
        innovation of the error state (its estimate dx included)."""
        K = P @ H.T @ np.linalg.inv(S)
        Rm = S - H @ P @ H.T
        IKH = np.eye(len(dx)) - K @ H
        return dx + K @ y, IKH @ P @ IKH.T + K @ Rm @ K.T

    @staticmethod
    def _scalar(dx, P, j, y, r, gate):
        """A scalar reading of error-state component j, gated: S raised until y^2 / S = gate."""
        H = np.zeros((1, len(dx)))
        H[0, j] = 1.0
        S = P[j, j] + r
        if y * y > gate * S:
            S = y * y / gate
        dx, P = ReferenceTilt3D._update(dx, P, H, np.array([y]), np.array([[S]]))
        return dx, P, -0.5 * (y * y / S + math.log(S) + math.log(2 * math.pi))

    @staticmethod
    def _rest(s, k, P, g, f, acc_ok, dt) -> bool:
        """The rest detector: gyro and accelerometer close to their low-passes, the low-passed
        rate less the bias within its bound on every axis, no tilt since the window began."""
        al = dt / (k["rest_tau"] + dt)
        s["lg"] = s["lg"] + al * (g - s["lg"])
        if not acc_ok:
            s["rest_s"] = 0.0
            return s["rest_s"] >= k["rest_time"]
        s["la"] = s["la"] + al * (f - s["la"])
        calm = (np.sum((g - s["lg"]) ** 2) < k["rest_g2"] and np.sum((f - s["la"]) ** 2) < k["rest_a2"]
                and np.sum((s["la"] - s["ra"]) ** 2) < k["rest_tilt2"])
        bound = np.minimum(k["rest_rate"] + 3.0 * np.sqrt(np.diag(P)[2:5]), k["bias_max"])
        calm = calm and bool(np.all((s["lg"] - s["b"]) ** 2 < bound ** 2))
        if calm:
            if s["rest_s"] < k["rest_tau"]:
                s["ra"] = s["la"].copy()
            s["rest_s"] += dt
        else:
            s["rest_s"] = 0.0
            s["ra"] = s["la"].copy()
        return s["rest_s"] >= k["rest_time"]


def noisy_imu_log(seed: int = 0, n: int = 3000, rate_hz: float = 100.0):
    """A 6-axis log where every part of the filter acts: 4 s at rest (the rest detector and
    its bias measurements), then turning about all axes with a gyro bias, white noise on
    both sensors, accelerometer bumps (the gate fires), missing readings and irregular steps.
    Returns t [s], gyro [deg/s] (n, 3), acc [m/s^2] (n, 3)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.8, 1.2, n) / rate_hz)
    moving = t > t[0] + 4.0
    freq, phase = rng.uniform(0.1, 0.8, 3), rng.uniform(0, 2 * np.pi, 3)
    omega = 40.0 * np.sin(2 * np.pi * freq * t[:, None] + phase) * moving[:, None]  # [deg/s]
    q = np.array([0.97, 0.1, -0.2, 0.05])
    q = q / np.linalg.norm(q)
    acc = np.empty((n, 3))
    for i in range(n):
        if i:
            q = quat_mul(q, quat_exp(np.radians(omega[i]) * (t[i] - t[i - 1])))
        acc[i] = quat_matrix(q).T @ np.array([0.0, 0.0, GRAVITY_MPS2])
    gyro = omega + np.array([0.4, -0.3, 0.2]) + rng.normal(0, 0.05, (n, 3))
    acc += rng.normal(0, 0.03, (n, 3))
    bumps = moving & (rng.random(n) < 0.02)
    acc[bumps] += rng.normal(0, 4.0, (bumps.sum(), 3))
    acc[moving & (rng.random(n) < 0.01)] = np.nan
    return t, gyro, acc


def compare_tilt3d(seed: int = 0) -> dict[str, float]:
    """Largest difference between Tilt3D's fast paths and the reference on a noisy log: the
    quaternion and the up vector (unitless), the bias [deg/s]."""
    from ..estimators.tilt3d import Tilt3D

    t, gyro, acc = noisy_imu_log(seed)
    ref = ReferenceTilt3D().run(t, gyro, acc)
    fast = Tilt3D().run(t, gyro, acc)
    f = Tilt3D()
    dt = np.diff(t, prepend=t[0])
    stream = np.array([f.update(*gyro[i], *acc[i], dt[i])[5:9] for i in range(len(t))])
    ok = np.isfinite(ref.up[:, 0])
    return {"Tilt3D.run quaternion": float(np.max(np.abs(fast.quat - ref.quat))),
            "Tilt3D.run bias [deg/s]": float(np.max(np.abs(fast.bias - ref.bias))),
            "Tilt3D.run up": float(np.max(np.abs(fast.up[ok] - ref.up[ok]))),
            "Tilt3D.update quaternion": float(np.max(np.abs(stream - ref.quat)))}
