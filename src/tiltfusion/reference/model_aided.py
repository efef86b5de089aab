"""Plain reference of the model-aided tilt filter: :class:`~tiltfusion.estimators.model_aided.ModelAidedTilt`
as three textbook Kalman filters in dense NumPy matrices."""

from __future__ import annotations

import math

import numpy as np

from ..estimators.base import given_params
from ..estimators.model_aided import ModelAidedEstimates, ModelAidedParams, ModelAidedTilt
from ..geometry import GRAVITY_MPS2

__all__ = ["ReferenceModelAided", "compare_model_aided", "robot_log"]


def _kalman_update(x, P, H, z, R):
    """The textbook update with one scalar reading: gain, state, Joseph-form covariance;
    returns x, P, the innovation and its variance."""
    y = z - (H @ x)[0]
    S = (H @ P @ H.T)[0, 0] + R
    K = P @ H.T / S
    IKH = np.eye(len(x)) - K @ H
    return x + K[:, 0] * y, IKH @ P @ IKH.T + R * (K @ K.T), y, S


class ReferenceModelAided:
    """The model-aided filter, written as the equations (module doc of
    :mod:`tiltfusion.estimators.model_aided`). Per sample, with dt the step:

    1. gyro filter, x = (omega, alpha) in deg/s and deg/s^2, white d(alpha)/dt of density q_a::

           F = [[1, dt], [0, 1]],  Q = q_a [[dt^3/3, dt^2/2], [dt^2/2, dt]],  H = [1, 0],  R = gyro_var

    2. encoder filter, x = (p, v, a) of the axle's travel in m, m/s and m/s^2, white jerk of
       density q_j, and with the robot's dynamics the known input u = gain sin(theta) - (k + r) alpha::

           F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]],  B = [dt^2/2, dt, 0]',
           Q = q_j [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]],
           H = [1, 0, 0],  z = scale * unit * encoder,  R = encoder_noise^2

    3. the correction at the predicted tilt theta: the acceleration apart from gravity
       c = [acc cos th + h alpha - d omega^2, acc sin th - h omega^2 - d alpha], acc = a + u + r alpha,
       and its covariance J diag(var a, var alpha, var h) J' with J = dc/d(a, alpha, h); the
       tilt reading atan2(cx - ax, az - cz) and the extra variance m^2 . diag(J Sigma J') / g^2,
       m = (cos th, sin th) (the two components' variances mapped, their covariance left out,
       as in the fast filter);

    4. the paper's [angle, drift] filter with the chi-square gate on that reading::

           F = [[1, -dt], [0, a]],  a = 1 / (1 + dt / T),  Q = diag(q_angle, q_drift) dt,
           H = [1, 0],  R = r + extra; if y^2 > gate S: R = y^2 / gate - H P H'

    The first sample starts the filters (gyro and encoder read as they are, the tilt at rest:
    no correction variance).
    """

    def __init__(self, params: ModelAidedParams | None = None, **kwargs):
        params = given_params(ModelAidedParams, params, kwargs)
        self.params = params
        #: how often each branch acted in the last run (the tests check that they did)
        self.counts: dict[str, int] = {}

    def run(self, t, gyro, ax, az, enc) -> ModelAidedEstimates:
        p, k = self.params, self.params.kalman
        t, gyro, ax, az, enc = (np.asarray(a, dtype=float) for a in (t, gyro, ax, az, enc))
        n = len(t)
        inv_T = 0.0 if math.isinf(k.drift_T_s) else 1.0 / k.drift_T_s
        wheel = p.encoder == "wheel"
        r_body = p.wheel_radius_m if wheel else 0.0  # the axle's travel is r (wheel + theta)
        unit = p.encoder_scale * (p.wheel_radius_m if wheel else 1.0)
        dyn = p.dyn_gain_mps2 != 0.0 or p.dyn_k_m != 0.0
        H1 = np.array([[1.0, 0.0]])
        H3 = np.array([[1.0, 0.0, 0.0]])
        x = np.array([k.angle0_deg, k.drift0_dps])
        P = np.diag([k.p0_angle, k.p0_drift])
        out = ModelAidedEstimates(*(np.full(n, np.nan) for _ in range(8)), axle_acc_mps2=np.full(n, np.nan),
                                  correction_deg=np.full(n, np.nan), correction_var=np.full(n, np.nan))
        out.t = t.copy()
        gyro_prev = 0.0
        counts = {"updates": 0, "gated": 0}
        for i in range(n):
            pos = unit * enc[i]
            if i == 0:
                xg, Pg = np.array([gyro[i], 0.0]), np.diag([p.gyro_noise_dps ** 2, 1e4])
                xe, Pe = np.array([pos, 0.0, 0.0]), np.diag([p.encoder_noise_m ** 2, 1.0, 1.0])
                gyro_prev = gyro[i]
                dt = 0.0
            else:
                dt = t[i] - t[i - 1]
                Fg = np.array([[1.0, dt], [0.0, 1.0]])
                Qg = p.ang_jerk_psd * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
                xg, Pg = Fg @ xg, Fg @ Pg @ Fg.T + Qg
                xg, Pg, _, _ = _kalman_update(xg, Pg, H1, gyro[i], p.gyro_noise_dps ** 2)
                u = (p.dyn_gain_mps2 * math.sin(math.radians(x[0]))
                     - (p.dyn_k_m + r_body) * math.radians(xg[1])) if dyn else 0.0
                Fe = np.array([[1.0, dt, dt ** 2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
                Qe = p.jerk_psd * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                                            [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                                            [dt ** 3 / 6, dt ** 2 / 2, dt]])
                xe, Pe = Fe @ xe + np.array([dt ** 2 / 2, dt, 0.0]) * u, Fe @ Pe @ Fe.T + Qe
                xe, Pe, _, _ = _kalman_update(xe, Pe, H3, pos, p.encoder_noise_m ** 2)
            # 3. the correction at the predicted tilt
            th = math.radians(x[0] + dt * (gyro[i] - x[1]))
            om, al = math.radians(gyro[i] - x[1]), math.radians(xg[1])
            u = (p.dyn_gain_mps2 * math.sin(th) - (p.dyn_k_m + r_body) * al) if dyn else 0.0
            acc = xe[2] + u + r_body * al
            d_acc_d_al = r_body - ((p.dyn_k_m + r_body) if dyn else 0.0)
            c = np.array([acc * math.cos(th) + p.height_m * al - p.offset_m * om ** 2,
                          acc * math.sin(th) - p.height_m * om ** 2 - p.offset_m * al])
            J = np.array([[math.cos(th), d_acc_d_al * math.cos(th) + p.height_m, al],
                          [math.sin(th), d_acc_d_al * math.sin(th) - p.offset_m, -om ** 2]])
            Sigma = np.diag([Pe[2, 2], math.radians(math.radians(Pg[1, 1])), p.height_std_m ** 2])
            m = np.array([math.cos(th), math.sin(th)])
            extra = 0.0 if dt == 0.0 else math.degrees(math.degrees(m ** 2 @ np.diag(J @ Sigma @ J.T))) \
                / p.gravity_mps2 ** 2
            z = corr = math.nan
            if not (math.isnan(ax[i]) or math.isnan(az[i])):
                z = math.degrees(math.atan2(c[0] - ax[i], az[i] - c[1]))
                corr = z - math.degrees(math.atan2(-ax[i], az[i]))
            # 4. the [angle, drift] filter
            g = gyro_prev if k.gyro_timing == "previous" else gyro[i]
            a = 1.0 / (1.0 + dt * inv_T)
            F = np.array([[1.0, -dt], [0.0, a]])
            x = F @ x + np.array([dt * g, a * dt * inv_T * (k.drift_c1_dps + k.drift_c2_dps)])
            P = F @ P @ F.T + np.diag([k.q_angle, k.q_drift]) * dt
            R = k.r + extra
            y, s = z, (H1 @ P @ H1.T)[0, 0] + R
            if not math.isnan(z):
                nu = z - x[0]
                counts["updates"] += 1
                if nu * nu > p.chi2_gate * s:  # implausible: the variance that puts the NIS at the gate
                    counts["gated"] += 1
                    R = nu * nu / p.chi2_gate - P[0, 0]
                x, P, y, s = _kalman_update(x, P, H1, z, R)
            gyro_prev = gyro[i]
            out.angle[i], out.drift[i], out.rate[i] = x[0], x[1], gyro[i] - x[1]
            out.angle_var[i], out.drift_var[i] = P[0, 0], P[1, 1]
            out.innovation[i], out.innovation_var[i] = y, s
            out.axle_acc_mps2[i], out.correction_deg[i], out.correction_var[i] = acc, corr, extra
        self.counts = counts
        return out


def robot_log(seed: int = 0, n: int = 3000, dt: float = 0.005, height_m: float = 0.12):
    """A noisy log of a robot rocking and driving to and fro (no simulator: the motion is
    made up, the readings follow from it): t [s], gyro [deg/s], ax, az [m/s^2] as the
    accelerometer at ``height_m`` feels them, the encoders' wheel angle [rad] (r = 0.04 m),
    with a drifting gyro, noisy and now and then bumped accelerometer readings (the gate
    acts) and missing ones."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.8, 1.2, n) * dt)
    th = np.radians(3.0 * np.sin(1.3 * t) + 1.5 * np.sin(4.1 * t))
    om = np.gradient(th, t)
    al = np.gradient(om, t)
    x = 0.3 * np.sin(0.8 * t) + 0.05 * np.sin(3.0 * t)
    a = -0.3 * 0.8 ** 2 * np.sin(0.8 * t) - 0.05 * 9.0 * np.sin(3.0 * t)
    g = GRAVITY_MPS2
    ax = a * np.cos(th) + height_m * al - g * np.sin(th) + rng.normal(0, 0.05, n)
    az = a * np.sin(th) - height_m * om ** 2 + g * np.cos(th) + rng.normal(0, 0.05, n)
    bump = rng.random(n) < 0.02
    ax[bump] += rng.normal(0, 3.0, bump.sum())
    gone = rng.random(n) < 0.03
    ax[gone] = az[gone] = np.nan
    gyro = np.degrees(om) + 0.8 + 0.02 * t + rng.normal(0, 0.05, n)
    wheel = np.round((x / 0.04 - th) / (2 * np.pi / 1920)) * (2 * np.pi / 1920)  # 1920 counts a turn
    return t, gyro, ax, az, wheel


def _params() -> dict[str, ModelAidedParams]:
    """The variants compared: the defaults; the robot's dynamics, an uncertain height, an
    offset, a tight gate, the paper's gyro timing and first-order drift; a travel encoder."""
    from ..estimators.kalman import KalmanParams

    base = ModelAidedParams(height_m=0.12, wheel_radius_m=0.04)
    return {"defaults": base,
            "dynamics, previous timing": base.replace(
                dyn_gain_mps2=0.5, dyn_k_m=0.01, height_std_m=0.02, offset_m=0.01, chi2_gate=6.0,
                kalman=KalmanParams(q_angle=1e-3, q_drift=1e-4, r=0.1, gyro_timing="previous", drift_T_s=20.0,
                                    drift_c1_dps=0.5, p0_angle=100.0, p0_drift=4.0)),
            "travel encoder": base.replace(encoder="x", encoder_scale=0.04)}


def compare_model_aided(seed: int = 0) -> dict[str, float]:
    """Largest difference [deg] between ModelAidedTilt's batch and streaming paths and the reference."""
    t, gy, ax, az, w = robot_log(seed)
    out = {}
    for label, params in _params().items():
        ref = ReferenceModelAided(params).run(t, gy, ax, az, w)
        fast = ModelAidedTilt(params).run(t, gy, ax, az, w)
        f = ModelAidedTilt(params)
        stream = np.array([f.update(gy[i], ax[i], az[i], w[i], 0.0 if i == 0 else t[i] - t[i - 1]).angle
                           for i in range(len(t))])
        out[f"ModelAidedTilt.run {label}"] = float(np.max(np.abs(fast.angle - ref.angle)))
        out[f"ModelAidedTilt.update {label}"] = float(np.max(np.abs(stream - ref.angle)))
    return out
