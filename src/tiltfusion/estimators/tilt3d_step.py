"""One step of the 3-D tilt filter (:class:`~tiltfusion.estimators.tilt3d.Tilt3D`) as plain
Python functions: the equations of :mod:`.tilt3d`'s module doc, written once.

They run as they are (the tests run them, in Python), and :mod:`.flatten` turns them into
straight-line scalar code: it inlines the calls, unrolls the loops over the error state,
fixes the flags and turns the buffer's slots into named locals (``x[ip(0, 2)]`` -> ``p02``,
``x[QW]`` -> ``qw``). numba compiles that code into the batch loop (:func:`run_batch`,
``Tilt3D.run``) and the one-sample step (:func:`update_one`, ``Tilt3D.update``); both go
through :func:`guarded_step`, so both give the same bits. The C export translates the same
code (:func:`c_step` is what it runs) with :func:`~tiltfusion.export.codegen.to_c`. So the
code keeps to what all three understand: float arithmetic, the ``math`` functions,
``if``/``else``, ``for`` over a ``range`` of constants, subscripts the translation can fold, calls with names,
constants or subscripts as arguments, and one ``return`` at the end of a function. The
arrays (state ``x``, constants ``k``, scratch ``w``) and their slots: :mod:`.tilt3d_state`.

Variants are flags, constant at each call: ``loglik`` (each sample's innovation
log-likelihood, for tuning) and ``record`` (the priors the smoother needs): the flattening
fixes them, so their branches are folded away before numba or C sees the code (one compiled
batch loop per value; the C has both False).
"""

from __future__ import annotations

from math import atan2, cos, exp, log, sin, sqrt

from ..geometry import quat_mul_terms
from .base import next_dt
from .tilt3d_state import (AP, BIAS_MAX, BX, D2R, GP, G0, GATE_ACC, GATE_VEL, HS, INF, INV_TAU_V, K_MAG, LA, LG,
                           LOG_2PI, NAN, N_ERR,
                           N_F, N_STATE, P0, P0_BIAS, P0_TILT, P0_VEL, PAIRS, QW, QX, QY, QZ, Q_BIAS, Q_GYRO,
                           Q_SCALE, Q_VEL, R2D, RA, READY, REST_A2, REST_G2, REST_RATE, REST_S, REST_TAU,
                           REST_TILT2, REST_TIME, R_ACC, R_VEL, SHOCK, TILT_FLOOR, USE_REST, USE_VEL, VS, VX, VY, WA,
                           VK, WD, WF, WG, WK, WKV, WM, WSAVE, WY)

def ip(i, j):
    """x[ip(i, j)] is P[i, j], the error covariance (both halves kept)."""
    return P0 + N_ERR * i + j


def ia(i, j):
    """w[ia(i, j)] is A[i, j], F P (the prediction's scratch)."""
    return WA + N_ERR * i + j


def ik(i, c):
    """w[ik(i, c)] is K[i, c], the accelerometer's gain (7 x 2)."""
    return WK + 2 * i + c


def im(i, c):
    """w[im(i, c)] is (K S)[i, c]."""
    return WM + 2 * i + c


def half_angle(th2):
    """c = cos(th/2) and s = sin(th/2)/th for a rotation by th (th2 = th^2): the Taylor series
    below (th/2)^2 = 0.01, whose first omitted term is under 3e-17, so exact to rounding and
    cheaper than sin and cos; a turn of up to 0.2 rad per sample takes this branch."""
    u = 0.25 * th2
    if u < 0.01:
        c = 1.0 - u * (0.5 - u * (1.0 / 24.0 - u * (1.0 / 720.0 - u / 40320.0)))
        s = 0.5 * (1.0 - u * (1.0 / 6.0 - u * (1.0 / 120.0 - u * (1.0 / 5040.0 - u / 362880.0))))
    else:
        th = sqrt(th2)
        c = cos(0.5 * th)
        s = sin(0.5 * th) / th
    return c, s


def transition(f, o, dt, phi, g0, r00, r01, r02, r10, r11, r12):
    """The terms of the error state's transition F over a step into f[o:o + N_F] (R: the
    rotation's first two rows): dtheta' = dtheta - dt R[0:2] db, db' = db,
    dv' = phi (dv + dt g (dtheta_y, -dtheta_x)). F = I but for these; :func:`f_times` says
    where they go."""
    f[o] = -dt * r00
    f[o + 1] = -dt * r01
    f[o + 2] = -dt * r02
    f[o + 3] = -dt * r10
    f[o + 4] = -dt * r11
    f[o + 5] = -dt * r12
    f[o + 6] = phi
    f[o + 7] = phi * dt * g0


def f_times(f, o, u0, u1, u2, u3, u4, u5, u6):
    """F u for a vector u of the error state, F's terms in f[o:o + N_F]: the structure of
    F, written once (the covariance's prediction below, the smoother's F via
    :func:`transition_matrix`)."""
    return (u0 + f[o] * u2 + f[o + 1] * u3 + f[o + 2] * u4,
            u1 + f[o + 3] * u2 + f[o + 4] * u3 + f[o + 5] * u4,
            u2,
            u3,
            u4,
            f[o + 6] * u5 + f[o + 7] * u1,
            f[o + 6] * u6 - f[o + 7] * u0)


def transition_matrix(f, F):
    """F, dense (7 x 7), from the terms of :func:`transition`: F e_j column by column."""
    for j in range(N_ERR):
        for i in range(N_ERR):
            F[i, j] = 0.0
        F[j, j] = 1.0
        F[0, j], F[1, j], F[2, j], F[3, j], F[4, j], F[5, j], F[6, j] = f_times(
            f, 0, F[0, j], F[1, j], F[2, j], F[3, j], F[4, j], F[5, j], F[6, j])


def predict_covariance(x, w, q_gyro, q_bias, q_vel, dt):
    """P <- F P F' + Q dt with Q = diag(q_gyro, q_gyro, q_bias x 3, q_vel x 2): A = F P column
    by column, then F A' (= F P F', P symmetric) column by column, its upper half mirrored."""
    for j in range(N_ERR):
        w[ia(0, j)], w[ia(1, j)], w[ia(2, j)], w[ia(3, j)], w[ia(4, j)], w[ia(5, j)], w[ia(6, j)] = f_times(
            w, WF, x[ip(0, j)], x[ip(1, j)], x[ip(2, j)], x[ip(3, j)], x[ip(4, j)], x[ip(5, j)], x[ip(6, j)])
    for i in range(N_ERR):  # column i of F A' is F times row i of A
        w[WY], w[WY + 1], w[WY + 2], w[WY + 3], w[WY + 4], w[WY + 5], w[WY + 6] = f_times(
            w, WF, w[ia(i, 0)], w[ia(i, 1)], w[ia(i, 2)], w[ia(i, 3)], w[ia(i, 4)], w[ia(i, 5)], w[ia(i, 6)])
        for j in range(i + 1):
            x[ip(j, i)] = w[WY + j]
            x[ip(i, j)] = w[WY + j]
    x[ip(0, 0)] = x[ip(0, 0)] + q_gyro * dt
    x[ip(1, 1)] = x[ip(1, 1)] + q_gyro * dt
    x[ip(2, 2)] = x[ip(2, 2)] + q_bias * dt
    x[ip(3, 3)] = x[ip(3, 3)] + q_bias * dt
    x[ip(4, 4)] = x[ip(4, 4)] + q_bias * dt
    x[ip(5, 5)] = x[ip(5, 5)] + q_vel * dt
    x[ip(6, 6)] = x[ip(6, 6)] + q_vel * dt


def tilt_update(x, w, z0, z1, s00, s01, s11, i00, i01, i11):
    """The accelerometer's direction z = (z0, z1), H = [I2 0]: the gain K = P H' S^-1 (S^-1 =
    [[i00, i01], [i01, i11]], S gated), d = K z (d starts at 0), P <- P - K S K'."""
    for i in range(N_ERR):
        w[ik(i, 0)] = x[ip(i, 0)] * i00 + x[ip(i, 1)] * i01
        w[ik(i, 1)] = x[ip(i, 0)] * i01 + x[ip(i, 1)] * i11
    for i in range(N_ERR):
        w[WD + i] = w[ik(i, 0)] * z0 + w[ik(i, 1)] * z1
    for i in range(N_ERR):
        w[im(i, 0)] = s00 * w[ik(i, 0)] + s01 * w[ik(i, 1)]
        w[im(i, 1)] = s01 * w[ik(i, 0)] + s11 * w[ik(i, 1)]
    for i in range(N_ERR):
        for j in range(i, N_ERR):
            x[ip(i, j)] = x[ip(i, j)] - (w[ik(i, 0)] * w[im(j, 0)] + w[ik(i, 1)] * w[im(j, 1)])
            x[ip(j, i)] = x[ip(i, j)]


def scalar_update(x, w, j, y, r, gate, loglik):
    """A scalar measurement of error-state component j: the residual y (the measurement less
    the estimate, d included) with variance r, gated at gate (S raised until y^2/S is at the
    gate; inf: no gate); d and P updated. Returns its log-likelihood term (0 without loglik)."""
    sj = x[ip(j, j)] + r
    if y * y > gate * sj:
        sj = y * y / gate
    hj = 1.0 / sj
    lj = 0.0
    if loglik:
        lj = -0.5 * (y * y * hj + log(sj)) - 0.5 * LOG_2PI
    for i in range(N_ERR):
        w[WKV + i] = x[ip(i, j)] * hj
    for i in range(N_ERR):
        w[WD + i] = w[WD + i] + w[WKV + i] * y
    for a in range(N_ERR):
        for b in range(a, N_ERR):
            x[ip(a, b)] = x[ip(a, b)] - sj * w[WKV + a] * w[WKV + b]
            x[ip(b, a)] = x[ip(a, b)]
    return lj


def initialise(x, k, w, ax, ay, az, an2):
    """The first tilt: the shortest rotation taking the measured up onto earth z; the
    covariance from the parameters; the rest detector's low-passes from this sample."""
    an = sqrt(an2)
    ux = ax / an
    uy = ay / an
    uz = az / an
    sn = sqrt(ux * ux + uy * uy)
    if sn > 1e-12:
        h = 0.5 * atan2(sn, uz)
        c = sin(h) / sn
        x[QW] = cos(h)
        x[QX] = uy * c
        x[QY] = -ux * c
        x[QZ] = 0.0
    elif uz > 0.0:
        x[QW] = 1.0
        x[QX] = 0.0
        x[QY] = 0.0
        x[QZ] = 0.0
    else:  # exactly upside down: half a turn about x
        x[QW] = 0.0
        x[QX] = 1.0
        x[QY] = 0.0
        x[QZ] = 0.0
    x[VX] = 0.0
    x[VY] = 0.0
    for i in range(N_ERR):
        for j in range(i, N_ERR):
            x[ip(i, j)] = 0.0
            x[ip(j, i)] = 0.0
    x[ip(0, 0)] = k[P0_TILT]
    x[ip(1, 1)] = k[P0_TILT]
    x[ip(2, 2)] = k[P0_BIAS]
    x[ip(3, 3)] = k[P0_BIAS]
    x[ip(4, 4)] = k[P0_BIAS]
    x[ip(5, 5)] = P0_VEL
    x[ip(6, 6)] = P0_VEL
    for a in range(3):
        x[LG + a] = w[WG + a]
    x[LA] = ax
    x[LA + 1] = ay
    x[LA + 2] = az
    x[RA] = ax
    x[RA + 1] = ay
    x[RA + 2] = az
    x[REST_S] = 0.0
    x[READY] = 1.0
    x[AP] = ax
    x[AP + 1] = ay
    x[AP + 2] = az
    for a in range(3):
        x[GP + a] = w[WG + a]
    for a in range(6):
        x[HS + a] = 0.0
    x[VS] = 0.0
    x[VK] = 0.0


def predict(x, k, w, ax, ay, az, acc_ok, dt):
    """The prediction over dt: the exact rotation for a constant rate, the high-passed
    velocity, the transition, P <- F P F' + Q, the gyro-scale term's turned angles, the
    shock model. Returns the first two rows of the rotation (sensor to earth)."""
    qw = x[QW]
    qx = x[QX]
    qy = x[QY]
    qz = x[QZ]
    wx = (w[WG] - x[BX]) * dt
    wy = (w[WG + 1] - x[BX + 1]) * dt
    wz = (w[WG + 2] - x[BX + 2]) * dt
    th2 = wx * wx + wy * wy + wz * wz
    c, s = half_angle(th2)
    ex = s * wx
    ey = s * wy
    ez = s * wz
    nw, nx, ny, nz = quat_mul_terms(qw, qx, qy, qz, c, ex, ey, ez)
    # renormalise by one Newton step for 1/sqrt from 1: |q| stays within rounding of 1
    s = 1.5 - 0.5 * (nw * nw + nx * nx + ny * ny + nz * nz)
    qw = nw * s
    qx = nx * s
    qy = ny * s
    qz = nz * s
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    h = dt * k[INV_TAU_V]
    if h < 0.01:  # the series, exact to rounding here (and cheaper than exp)
        phi = 1.0 - h * (1.0 - h * (0.5 - h * (1.0 / 6.0 - h * (1.0 / 24.0 - h * (1.0 / 120.0 - h / 720.0)))))
    else:
        phi = exp(-h)
    if acc_ok:
        x[VX] = phi * (x[VX] + dt * (r00 * ax + r01 * ay + r02 * az))
        x[VY] = phi * (x[VY] + dt * (r10 * ax + r11 * ay + r12 * az))
    else:
        x[VX] = phi * x[VX]
        x[VY] = phi * x[VY]
    transition(w, WF, dt, phi, k[G0], r00, r01, r02, r10, r11, r12)
    # the gyro-scale error's tilt (reported, not in the gain): a scale error s_a of axis a
    # tilts the estimate by s_a times the angle turned about a, its earth x, y components
    # summed here (and shrunk as the filter corrects its own error, scale_variance)
    x[HS] = x[HS] + r00 * wx
    x[HS + 1] = x[HS + 1] + r10 * wx
    x[HS + 2] = x[HS + 2] + r01 * wy
    x[HS + 3] = x[HS + 3] + r11 * wy
    x[HS + 4] = x[HS + 4] + r02 * wz
    x[HS + 5] = x[HS + 5] + r12 * wz
    predict_covariance(x, w, k[Q_GYRO], k[Q_BIAS], k[Q_VEL], dt)
    if acc_ok:
        shock(x, k, w, ax, ay, az, r00, r01, r02, r10, r11, r12, dt)
    x[QW] = qw
    x[QX] = qx
    x[QY] = qy
    x[QZ] = qz
    return r00, r01, r02, r10, r11, r12


def jump_excess(jump, limit, dt):
    """dt (|jump| - limit) where |jump| > limit, else 0: a jump's part beyond smooth, as a velocity."""
    u = jump
    if u < 0.0:
        u = -u
    u = (u - limit) * dt
    if u < 0.0:
        u = 0.0
    return u


def shock(x, k, w, ax, ay, az, r00, r01, r02, r10, r11, r12, dt):
    """The shock model. The filter integrates the sampled specific force (into v) and rate
    (into q), which is the body's motion only if both change slowly against the sampling.
    An impact (a tap, a knock: up to 15 g for a sample or two, the sensor ringing) does not:
    the samples' integrals are not the velocity change nor the turn. So a sample whose
    accelerometer reading jumps from the last valid one by more than k[SHOCK] m/s^2 (a
    smooth motion changes far less per sample) is a shock, and the error of what it
    integrates is taken to be as large as the jump beyond smooth: each velocity component's
    standard deviation grows by dt (|jump, earth x or y| - k[SHOCK]), so the kick is not
    learnt as velocity (nor, through it, as tilt), and the tilt's by dt |the gyro's jump,
    earth x or y|, in the reported variance only (x[VK]): in the gain it would hand the
    tilt to the accelerometer while the sensor still rings (BROAD trial 25: 0.4 -> 2.1 deg).
    inf: off."""
    d0 = ax - x[AP]
    d1 = ay - x[AP + 1]
    d2 = az - x[AP + 2]
    if d0 * d0 + d1 * d1 + d2 * d2 > k[SHOCK] * k[SHOCK]:
        h = r00 * d0 + r01 * d1 + r02 * d2
        h = jump_excess(h, k[SHOCK], dt)
        x[ip(5, 5)] = x[ip(5, 5)] + h * h
        h = r10 * d0 + r11 * d1 + r12 * d2
        h = jump_excess(h, k[SHOCK], dt)
        x[ip(6, 6)] = x[ip(6, 6)] + h * h
        d0 = w[WG] - x[GP]
        d1 = w[WG + 1] - x[GP + 1]
        d2 = w[WG + 2] - x[GP + 2]
        h = (r00 * d0 + r01 * d1 + r02 * d2) * dt
        u = (r10 * d0 + r11 * d1 + r12 * d2) * dt
        x[VK] = x[VK] + h * h + u * u
    x[AP] = ax
    x[AP + 1] = ay
    x[AP + 2] = az
    x[GP] = w[WG]
    x[GP + 1] = w[WG + 1]
    x[GP + 2] = w[WG + 2]


def scale_variance(x, k, shrink):
    """The variance of the errors not estimated, after the measurements: a fixed error e
    shrinks as e <- (1 - K) e, and 1 - K = P+ / P- for one component, so by ``shrink``, the
    filter's own tilt variance after over before them. The gyro scale's: the turned angles
    (x[HS:HS + 6]) shrunk, their variance for scale errors drawn per axis with std
    gyro_scale_std q_scale times the sum of their squares; the shocks' (x[VK]) by shrink^2."""
    u = 0.0
    for a in range(6):
        x[HS + a] = x[HS + a] * shrink
        u = u + x[HS + a] * x[HS + a]
    x[VK] = x[VK] * shrink * shrink
    x[VS] = k[Q_SCALE] * u + x[VK]


def rest_detect(x, k, w, ax, ay, az, acc_ok, dt):
    """The rest detector: small change (gyro and accelerometer close to their low-passed
    values), small rate (per axis, the low-passed rate less the bias within what the bias may
    be) and no tilt since the window began, for rest_time. Returns the verdict."""
    al = dt / (k[REST_TAU] + dt)
    for a in range(3):
        x[LG + a] = x[LG + a] + al * (w[WG + a] - x[LG + a])
    if acc_ok:
        x[LA] = x[LA] + al * (ax - x[LA])
        x[LA + 1] = x[LA + 1] + al * (ay - x[LA + 1])
        x[LA + 2] = x[LA + 2] + al * (az - x[LA + 2])
        e1 = w[WG] - x[LG]
        e2 = w[WG + 1] - x[LG + 1]
        e3 = w[WG + 2] - x[LG + 2]
        dg2 = e1 * e1 + e2 * e2 + e3 * e3
        e1 = ax - x[LA]
        e2 = ay - x[LA + 1]
        e3 = az - x[LA + 2]
        da2 = e1 * e1 + e2 * e2 + e3 * e3
        e1 = x[LA] - x[RA]
        e2 = x[LA + 1] - x[RA + 1]
        e3 = x[LA + 2] - x[RA + 2]
        dr2 = e1 * e1 + e2 * e2 + e3 * e3
        calm = dg2 < k[REST_G2] and da2 < k[REST_A2] and dr2 < k[REST_TILT2]
        for a in range(3):  # the per-axis rate bound, never above bias_max
            if calm:
                h = k[REST_RATE] + 3.0 * sqrt(x[ip(2 + a, 2 + a)])
                if h > k[BIAS_MAX]:
                    h = k[BIAS_MAX]
                e1 = x[LG + a] - x[BX + a]
                calm = e1 * e1 < h * h
        if calm:
            if x[REST_S] < k[REST_TAU]:  # the window's tilt: once the low-pass has settled
                x[RA] = x[LA]
                x[RA + 1] = x[LA + 1]
                x[RA + 2] = x[LA + 2]
            x[REST_S] = x[REST_S] + dt
        else:
            x[REST_S] = 0.0
            x[RA] = x[LA]
            x[RA + 1] = x[LA + 1]
            x[RA + 2] = x[LA + 2]
    else:
        x[REST_S] = 0.0
    return x[REST_S] >= k[REST_TIME]


def correct(x, k, w, ax, ay, az, an2, acc_ok, rest_now, r00, r01, r02, r10, r11, r12, dt,
            loglik):
    """The measurements, each on the error state d (from 0): the accelerometer's direction,
    the bounded velocity (v = 0), at rest the gyro as a reading of the bias; then the reset
    q <- exp(d_tilt/2) (x) q (earth frame), b += d_b, v += d_v. Returns (the direction's NIS,
    the log-likelihood of the innovations)."""
    for i in range(N_ERR):
        w[WD + i] = 0.0
    nis = NAN
    ll = 0.0
    qw = x[QW]
    qx = x[QX]
    qy = x[QY]
    qz = x[QZ]
    if acc_ok:
        # the accelerometer's up in the earth frame, and the rotation taking it onto z
        an = sqrt(an2)
        ux = (r00 * ax + r01 * ay + r02 * az) / an
        uy = (r10 * ax + r11 * ay + r12 * az) / an
        uz = (2.0 * (qx * qz - qw * qy) * ax + 2.0 * (qy * qz + qw * qx) * ay
              + (1.0 - 2.0 * (qx * qx + qy * qy)) * az) / an
        sn2 = ux * ux + uy * uy
        if sn2 < 0.0025 and uz > 0.0:  # angle/sin(angle) by its series: exact to rounding here
            h = 1.0 + sn2 * (1.0 / 6.0 + sn2 * (3.0 / 40.0 + sn2 * (5.0 / 112.0 + sn2 * (
                35.0 / 1152.0 + sn2 * (63.0 / 2816.0)))))
        else:
            sn = sqrt(sn2)
            h = atan2(sn, uz) / sn if sn > 0.0 else 1.0
        z0 = uy * h
        z1 = -ux * h
        dm = (an - k[G0]) / k[G0]
        r = k[R_ACC] / dt + k[K_MAG] * dm * dm
        s00 = x[ip(0, 0)] + r
        s01 = x[ip(0, 1)]
        s11 = x[ip(1, 1)] + r
        h = 1.0 / (s00 * s11 - s01 * s01)
        i00 = s11 * h
        i01 = -s01 * h
        i11 = s00 * h
        nis = z0 * (i00 * z0 + i01 * z1) + z1 * (i01 * z0 + i11 * z1)
        if nis > k[GATE_ACC]:  # implausible: inflate S until the NIS is at the gate
            h = k[GATE_ACC] / nis
            i00 = i00 * h
            i01 = i01 * h
            i11 = i11 * h
            s00 = s00 / h
            s01 = s01 / h
            s11 = s11 / h
        if loglik:
            ll = ll - 0.5 * (min(nis, k[GATE_ACC]) + log(s00 * s11 - s01 * s01)) - LOG_2PI
        tilt_update(x, w, z0, z1, s00, s01, s11, i00, i01, i11)
        if k[USE_VEL]:
            rv = k[R_VEL] / dt
            yv = -(x[VX] + w[WD + 5])
            scalar_update(x, w, 5, yv, rv, k[GATE_VEL], False)
            yv = -(x[VY] + w[WD + 6])
            scalar_update(x, w, 6, yv, rv, k[GATE_VEL], False)
    if rest_now:
        rg = k[Q_GYRO] / dt
        for a in range(3):
            yv = w[WG + a] - (x[BX + a] + w[WD + 2 + a])
            lj = scalar_update(x, w, 2 + a, yv, rg, INF, loglik)
            if loglik:
                ll = ll + lj
    # the reset
    th2 = w[WD] * w[WD] + w[WD + 1] * w[WD + 1]
    c, s = half_angle(th2)
    ex = s * w[WD]
    ey = s * w[WD + 1]
    # (c, ex, ey, 0) q written out: quat_mul_terms' zero terms would change the signs of zeros
    nw = c * qw - ex * qx - ey * qy
    nx = c * qx + ex * qw + ey * qz
    ny = c * qy - ex * qz + ey * qw
    nz = c * qz + ex * qy - ey * qx
    s = 1.5 - 0.5 * (nw * nw + nx * nx + ny * ny + nz * nz)
    x[QW] = nw * s
    x[QX] = nx * s
    x[QY] = ny * s
    x[QZ] = nz * s
    for a in range(3):
        x[BX + a] = x[BX + a] + w[WD + 2 + a]
    x[VX] = x[VX] + w[WD + 5]
    x[VY] = x[VY] + w[WD + 6]
    return nis, ll


def record_prior(rec_q, rec_v, rec_p, rec_f, i, x, w):
    """What the smoother needs of step i, into row i of the records (flat, row-major): the
    prior attitude (4), velocity (2) and covariance (its upper half in PAIRS' order, 28) and
    the transition's terms (N_F)."""
    for m in range(4):
        rec_q[4 * i + m] = x[QW + m]
    rec_v[2 * i] = x[VX]
    rec_v[2 * i + 1] = x[VY]
    for m in range(len(PAIRS)):
        rec_p[len(PAIRS) * i + m] = x[ip(PAIRS[m][0], PAIRS[m][1])]
    for m in range(N_F):
        rec_f[N_F * i + m] = w[WF + m]


def step(x, k, w, gx, gy, gz, ax, ay, az, dt, loglik, record, rec_q, rec_v, rec_p, rec_f, i):
    """One sample: gyro [deg/s], accelerometer [m/s^2] (nan or zero: none), dt [s] (0 for the
    first). Updates x; returns (the direction's NIS, the rest verdict, whether it predicted,
    the log-likelihood). With ``record``, row i of the rec_* arrays gets the priors."""
    w[WG] = gx * D2R
    w[WG + 1] = gy * D2R
    w[WG + 2] = gz * D2R
    an2 = ax * ax + ay * ay + az * az
    acc_ok = an2 > 0.0 and an2 < INF  # false for nan, zero and inf
    nis = NAN
    rest_now = False
    predicted = False
    ll = 0.0
    if x[READY] == 0.0:
        if acc_ok:
            initialise(x, k, w, ax, ay, az, an2)
    else:
        predicted = True
        r00, r01, r02, r10, r11, r12 = predict(x, k, w, ax, ay, az, acc_ok, dt)
        tp = x[ip(0, 0)] + x[ip(1, 1)]
        if record:
            record_prior(rec_q, rec_v, rec_p, rec_f, i, x, w)
        if k[USE_REST]:
            rest_now = rest_detect(x, k, w, ax, ay, az, acc_ok, dt)
        h = 1.0
        if acc_ok or rest_now:
            nis, ll = correct(x, k, w, ax, ay, az, an2, acc_ok, rest_now, r00, r01, r02, r10, r11, r12, dt,
                              loglik)
            if tp > 0.0:
                h = (x[ip(0, 0)] + x[ip(1, 1)]) / tp
        scale_variance(x, k, h)
    return nis, rest_now, predicted, ll


def up_vector(x):
    """The unit vector up in the sensor frame, R' e_z (what an ideal accelerometer at rest
    reads, normalised); nan before the first tilt."""
    upx = 2.0 * (x[QX] * x[QZ] - x[QW] * x[QY])
    upy = 2.0 * (x[QY] * x[QZ] + x[QW] * x[QX])
    upz = 1.0 - 2.0 * (x[QX] * x[QX] + x[QY] * x[QY])
    if x[READY] == 0.0:
        upx = NAN
        upy = NAN
        upz = NAN
    return upx, upy, upz


def pitch_roll(upx, upy, upz):
    """Pitch and roll [deg] (ZYX Euler angles) of the up vector: pitch in [-90, 90]."""
    pitch = atan2(-upx, sqrt(upy * upy + upz * upz)) * R2D
    roll = atan2(upy, upz) * R2D
    return pitch, roll


def guarded_step(x, k, w, gx, gy, gz, ax, ay, az, dt, loglik, record, rec_q, rec_v, rec_p, rec_f, i):
    """:func:`step`, dropped when it would leave the state non-finite (a nan or overflowing
    gyro reading, a time gap so long that the covariance overflows): the state stays as it
    was and the row has no estimate. Returns (up x, y, z, NIS, rest, predicted, loglik)."""
    for m in range(N_STATE):
        w[WSAVE + m] = x[m]
    nis, rest_now, predicted, ll = step(x, k, w, gx, gy, gz, ax, ay, az, dt, loglik, record, rec_q, rec_v, rec_p,
                                        rec_f, i)
    h = 0.0
    for m in range(N_STATE):
        h = h + x[m]
    upx, upy, upz = up_vector(x)
    if not h - h == 0.0:
        for m in range(N_STATE):
            x[m] = w[WSAVE + m]
        nis = NAN
        rest_now = False
        ll = 0.0
        upx = NAN
        upy = NAN
        upz = NAN
    return upx, upy, upz, nis, rest_now, predicted, ll


def c_step(x, k, w, gx, gy, gz, ax, ay, az, dt):
    """What the C export runs per sample (its caller checks dt): the step without the guard,
    the log-likelihood or the records, and its outputs. Not compiled by numba: the C
    translation reads its source; from Python it runs the compiled parts."""
    nis, rest_now, predicted, ll = step(x, k, w, gx, gy, gz, ax, ay, az, dt, False, False, x, x, x, x, 0)
    upx, upy, upz = up_vector(x)
    pitch, roll = pitch_roll(upx, upy, upz)
    return pitch, roll, upx, upy, upz, nis, rest_now


# -- the two compiled paths: one sample from Python, and the batch loop (tilt3d.py compiles them)

def update_one(buf, gx, gy, gz, ax, ay, az, dt):
    """One sample on the buffer (state, constants, scratch: tilt3d_state): TiltSample's fields
    (bias [deg/s], tilt variance [deg^2]). One array and seven floats, no views: the
    cheapest call from Python."""
    upx, upy, upz, nis, rest_now, predicted, ll = guarded_step(buf, buf, buf, gx, gy, gz, ax, ay, az, dt, False,
                                                               False, buf, buf, buf, buf, 0)
    pitch, roll = pitch_roll(upx, upy, upz)
    tilt_var = (buf[ip(0, 0)] + buf[ip(1, 1)] + (buf[VS] + 2.0 * buf[TILT_FLOOR])) * R2D * R2D
    return (pitch, roll, upx, upy, upz, buf[QW], buf[QX], buf[QY], buf[QZ], buf[BX] * R2D, buf[BX + 1] * R2D,
            buf[BX + 2] * R2D, tilt_var, nis, rest_now)


def run_batch(t, gyro, acc, buf, t_prev, out_q, out_up, out_b, out_tc, out_tx, out_bv, out_nis, out_rest, out_ll,
              rec_q, rec_v, rec_p, rec_f, rec_vpost, rec_ppost, loglik, record):
    """The filter over a log from the state in buf (t_prev: the time of the sample before,
    nan if none); the outputs (covariances in rad^2) row by row, the records (flat) with
    ``record``. Returns -1, or the index of the first time stamp that does not increase.
    ``loglik`` and ``record`` are fixed when it is compiled (their branches folded)."""
    for i in range(t.shape[0]):
        dt, t_prev, ok = next_dt(t[i], t_prev, False)
        if not ok:
            return i
        gx = gyro[i, 0]
        gy = gyro[i, 1]
        gz = gyro[i, 2]
        ax = acc[i, 0]
        ay = acc[i, 1]
        az = acc[i, 2]
        upx, upy, upz, nis, rest_now, predicted, ll = guarded_step(buf, buf, buf, gx, gy, gz, ax, ay, az, dt, loglik,
                                                                   record, rec_q, rec_v, rec_p, rec_f, i)
        out_q[i, 0] = buf[QW]
        out_q[i, 1] = buf[QX]
        out_q[i, 2] = buf[QY]
        out_q[i, 3] = buf[QZ]
        out_up[i, 0] = upx
        out_up[i, 1] = upy
        out_up[i, 2] = upz
        for a in range(3):
            out_b[i, a] = buf[BX + a] * R2D
            out_bv[i, a] = buf[ip(2 + a, 2 + a)]
        out_tc[i, 0] = buf[ip(0, 0)]
        out_tc[i, 1] = buf[ip(0, 1)]
        out_tc[i, 2] = buf[ip(1, 1)]
        out_tx[i] = buf[VS] + 2.0 * buf[TILT_FLOOR]
        out_nis[i] = nis
        out_rest[i] = rest_now
        if loglik:
            out_ll[i] = ll
        if record:
            rec_vpost[2 * i] = buf[VX]
            rec_vpost[2 * i + 1] = buf[VY]
            for m in range(len(PAIRS)):
                rec_ppost[len(PAIRS) * i + m] = buf[ip(PAIRS[m][0], PAIRS[m][1])]
            if not predicted:  # before and at the first tilt: no transition (a nan marks it)
                for m in range(N_F):
                    rec_f[N_F * i + m] = NAN
    return -1


def pitch_roll_rows(up, out):
    """:func:`pitch_roll` of each row of up (n, 3) into out (n, 2)."""
    for i in range(up.shape[0]):
        out[i, 0], out[i, 1] = pitch_roll(up[i, 0], up[i, 1], up[i, 2])
