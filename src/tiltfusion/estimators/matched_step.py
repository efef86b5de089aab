"""One step of the model-matched filter (:mod:`.matched`), as two plain functions on floats.

The state is x = [th, b, li, n]: the angle [deg], the gyro drift [deg/s], the lagged
indicated angle li [deg] and the correlated inclinometer noise [deg]; P its 4x4 covariance,
kept as its upper triangle p00, p01, ..., p33. Beside them the step carries gp (the
previous gyro sample), nc (the length of the current clipping episode, in samples), zp
(the last inclinometer reading) and w (the adaptive scale of the noise's driving
variance). The model, for a step of length dt:

    th <- th + dt (g - b)                   g: the gyro, or beyond a clip bound its expected rate
    b  <- a (b + dt target / T),             a = 1 / (1 + dt / T)
    li <- al li + (1 - cl) S(th) + (cl - al) S(th_prev)
                                             al = exp(-dt / lag), cl = (1 - al) lag / dt,
                                             S the inclinometer's law (sin or linear)
    n  <- rho n,                             rho = exp(-dt / corr)
    z   = li + n + e(th) + v                  e: the lever arm's reading less the angle

so the (linearised) transition is

    F = [[1,   f01, 0,   0  ],
         [0,   f11, 0,   0  ],
         [f20, f21, f22, 0  ],
         [0,   0,   0,   f33]]

with the entries :func:`matched_predict` returns (:data:`F_ENTRIES` says where each goes; the
smoother builds F from them), and H = [h0, 0, 1, 1], h0 = de/dth.

These functions are the filter: numba compiles them for the batch loop, the streaming
``update`` calls them as they are (the same operations, the same bits), and
:func:`tiltfusion.export.codegen.to_c` translates their bodies to the C99 of ``export-c``.
So they keep to the translator's subset of Python: assignments, ``if``, arithmetic and
the math functions; the variants (clipping, the lever arm, the sine law, held readings,
Huber, the adaptive variance) are constants of the step, not code written apart.
"""

from __future__ import annotations

from math import atan2, cos, exp, sin, sqrt

__all__ = ["matched_predict", "matched_update", "F_ENTRIES", "STATE", "CONSTS", "HALF_NORMAL_MEAN",
           "ADAPT_MIN", "ADAPT_MAX"]

NAN = float("nan")
D2R = 0.017453292519943295
R2D = 57.29577951308232
#: mean of a half-normal variable of scale 1, sqrt(2 / pi)
HALF_NORMAL_MEAN = 0.7978845608028654
HNM = HALF_NORMAL_MEAN
#: bounds of the adaptive disturbance scale w (``MatchedParams.adapt_rate``)
ADAPT_MIN = 1e-3
ADAPT_MAX = 1e3

#: the step's state, in the order the functions take and return it
STATE = ("th", "b", "li", "n", "gp", "nc", "zp", "w",
         "p00", "p01", "p02", "p03", "p11", "p12", "p13", "p22", "p23", "p33")
#: the step's constants (``MatchedParams.constants()``), in the order the functions take them
CONSTS = ("qa", "qd", "var", "inv_tc", "inv_lag", "inv_T", "target", "sine", "quant", "grange", "clip_std",
          "kl", "mv", "rk", "hold", "ad")
#: where each transition entry :func:`matched_predict` returns sits in F (f00 = 1 always)
F_ENTRIES = {"f01": (0, 1), "f11": (1, 1), "f20": (2, 0), "f21": (2, 1), "f22": (2, 2), "f33": (3, 3)}


def matched_predict(th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33,
                    gyro, dt,
                    qa, qd, var, inv_tc, inv_lag, inv_T, target, sine, quant, grange, clip_std,
                    kl, mv, rk, hold, ad):
    """The prediction over a step of ``dt`` [s] with the gyro [deg/s]: x <- f(x), P <- F P F' + Q.
    Returns the state, then the body's angular acceleration alpha [deg/s^2] and F's entries.
    ``dt = 0`` (the first sample of a fresh filter) predicts nothing."""
    alpha = 0.0
    f01 = 0.0
    f11 = 1.0
    f20 = 0.0
    f21 = 0.0
    f22 = 1.0
    f33 = 1.0
    if dt > 0.0:
        # the clipped gyro: the true rate is beyond the range by a half-normal excess that
        # stays the same over the episode (nc samples), so its variance grows like nc^2
        g = gyro
        q0 = qa * dt
        if gyro >= grange or gyro <= -grange:
            nc = nc + 1.0
            ce = dt * clip_std
            q0 = q0 + ce * ce * (1.0 - HNM * HNM) * (2.0 * nc - 1.0)
            if gyro > 0.0:
                g = gyro + clip_std * HNM
            else:
                g = gyro - clip_std * HNM
        else:
            nc = 0.0
        alpha = (gyro - gp) / dt
        a = 1.0 / (1.0 + dt * inv_T)
        th0 = th
        th = th + dt * (g - b)
        b = a * (b + dt * inv_T * target)
        # the lag, exact for an indicated angle that moves linearly over the step (as the
        # identification's): li = al li + (1 - cl) S(angle) + (cl - al) S(previous angle)
        al = exp(-dt * inv_lag)
        cl = (1.0 - al) / (dt * inv_lag)
        if sine != 0.0:
            ind = sin(th * D2R) * R2D
            c = cos(th * D2R)
            ind0 = sin(th0 * D2R) * R2D
            c0 = cos(th0 * D2R)
        else:
            ind = th
            c = 1.0
            ind0 = th0
            c0 = 1.0
        rho = exp(-dt * inv_tc)
        li = al * li + (1.0 - cl) * ind + (cl - al) * ind0
        n = rho * n
        # F's entries (F_ENTRIES) and Q = [[q0, 0, q02, 0], [0, qd dt, 0, 0], [q02, 0, q22, 0], [0, 0, 0, q33]]
        gc = (1.0 - cl) * c
        f01 = -dt
        f11 = a
        f20 = gc + (cl - al) * c0
        f21 = -(gc * dt)
        f22 = al
        f33 = rho
        q02 = gc * q0
        q22 = gc * q02 + 1e-9 * dt  # keeps Pp invertible for the smoother at lag 0
        q33 = var * (1.0 - rho * rho) * w
        # A = F P (rows of F by the columns of P) ...
        a00 = p00 + f01 * p01
        a01 = p01 + f01 * p11
        a02 = p02 + f01 * p12
        a03 = p03 + f01 * p13
        a10 = f11 * p01
        a11 = f11 * p11
        a12 = f11 * p12
        a13 = f11 * p13
        a20 = f20 * p00 + f21 * p01 + f22 * p02
        a21 = f20 * p01 + f21 * p11 + f22 * p12
        a22 = f20 * p02 + f21 * p12 + f22 * p22
        a23 = f20 * p03 + f21 * p13 + f22 * p23
        a33 = f33 * p33  # (A's row 3 is needed only where F' has column 3 nonzero)
        # ... then P = A F' + Q, the upper triangle
        p00 = a00 + f01 * a01 + q0
        p01 = f11 * a01
        p02 = f20 * a00 + f21 * a01 + f22 * a02 + q02
        p03 = f33 * a03
        p11 = f11 * a11 + qd * dt
        p12 = f20 * a10 + f21 * a11 + f22 * a12
        p13 = f33 * a13
        p22 = f20 * a20 + f21 * a21 + f22 * a22 + q22
        p23 = f33 * a23
        p33 = f33 * a33 + q33
    gp = gyro
    return ((th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33),
            (alpha, f01, f11, f20, f21, f22, f33))


def matched_update(th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33,
                   alpha, gyro, incl,
                   qa, qd, var, inv_tc, inv_lag, inv_T, target, sine, quant, grange, clip_std,
                   kl, mv, rk, hold, ad):
    """The update with the inclinometer reading ``incl`` [deg] (nan: none), ``alpha`` and the
    gyro as the prediction gave them. Returns the state, then the innovation y [deg], its
    variance s as used (Huber-inflated) and as predicted, s0 [deg^2] (nan without a reading)."""
    y = NAN
    s = NAN
    s0 = NAN
    if hold != 0.0:
        # a held reading: only a change is a new measurement
        if incl == zp:
            incl = NAN
        elif incl == incl:
            zp = incl
    if incl == incl:
        # an accelerometer's tilt at lever arm L reads atan2(g sin + L alpha, g cos + L omega^2):
        # e is that less the angle [deg], h0 its derivative less 1
        e = 0.0
        h0 = 0.0
        if kl != 0.0:
            sn = sin(th * D2R)
            cs = cos(th * D2R)
            ta = kl * alpha * D2R
            rc = kl * gyro * gyro * D2R * D2R
            fa = sn + ta
            fb = cs + rc
            e = atan2(fa, fb) * R2D - th
            h0 = (1.0 + ta * sn + rc * cs) / (fa * fa + fb * fb) - 1.0
        y = incl - li - n - e
        # H = [h0, 0, 1, 1]: ph = P H', s = H P H' + R
        ph0 = h0 * p00 + p02 + p03
        ph1 = h0 * p01 + p12 + p13
        ph2 = h0 * p02 + p22 + p23
        ph3 = h0 * p03 + p23 + p33
        s = h0 * ph0 + ph2 + ph3 + (quant + mv * gyro * gyro)
        s0 = s
        if y * y > rk * rk * s:
            # Huber: weight k sqrt(s)/|y| as an inflated variance; never zero, so never locked out
            s = s * sqrt(y * y / s) / rk
        k0 = ph0 / s
        k1 = ph1 / s
        k2 = ph2 / s
        k3 = ph3 / s
        th = th + k0 * y
        b = b + k1 * y
        li = li + k2 * y
        n = n + k3 * y
        if s == s0:
            p00 = p00 - k0 * ph0
            p01 = p01 - k0 * ph1
            p02 = p02 - k0 * ph2
            p03 = p03 - k0 * ph3
            p11 = p11 - k1 * ph1
            p12 = p12 - k1 * ph2
            p13 = p13 - k1 * ph3
            p22 = p22 - k2 * ph2
            p23 = p23 - k2 * ph3
            p33 = p33 - k3 * ph3
        else:
            # after a Huber weight (s > s0) the covariance of the estimate the weighted gain
            # gives with the nominal innovation variance s0 (Joseph form): P - (2 - s0/s) K H P
            cj = 2.0 - s0 / s
            p00 = p00 - cj * k0 * ph0
            p01 = p01 - cj * k0 * ph1
            p02 = p02 - cj * k0 * ph2
            p03 = p03 - cj * k0 * ph3
            p11 = p11 - cj * k1 * ph1
            p12 = p12 - cj * k1 * ph2
            p13 = p13 - cj * k1 * ph3
            p22 = p22 - cj * k2 * ph2
            p23 = p23 - cj * k2 * ph3
            p33 = p33 - cj * k3 * ph3
        if ad != 0.0:
            # adaptive disturbance: the driving variance follows the recent innovations
            u2 = y * y / s0
            if u2 > 25.0:
                u2 = 25.0
            w0 = w
            w = w * exp(ad * (u2 - 1.0))
            if w < ADAPT_MIN:
                w = ADAPT_MIN
            elif w > ADAPT_MAX:
                w = ADAPT_MAX
            # the noise's whole variance follows at once (not only its driving term), so
            # the filter is not overconfident at the onset of a burst
            cw = w / w0
            sw = sqrt(cw)
            p33 = p33 * cw
            p03 = p03 * sw
            p13 = p13 * sw
            p23 = p23 * sw
    return ((th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33),
            (y, s, s0))
