"""One sample of the model-aided tilt filter (:mod:`.model_aided`), as one plain function on floats.

Per sample, three small Kalman filters run in turn:

1. the gyro's rate filter, state (w, w') with a white third derivative of the angle of
   density ``q_ajerk``: w' is the body's angular acceleration theta'' [deg/s^2];
2. the encoders' filter, state (p, v, a) of the axle's travel with a white jerk of density
   ``q_jerk``, F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]] (with the robot's dynamics,
   ``use_dyn``, a is the remainder on top of the modelled u = dyn_gain sin(theta) - dyn_k theta'');
3. the paper's [angle, drift] filter with the chi-square gate of :mod:`.adaptive`, updated
   with the accelerometer's tilt once the acceleration the robot knows it has is taken out,
   atan2(cx - ax, az - cz), where cx = acc cos(theta) + h theta'' - d theta'^2 and
   cz = acc sin(theta) - h theta'^2 - d theta'' are what the sensor feels apart from
   gravity; the correction's own variance (from the encoder filter's, the theta'' filter's
   and ``h_var``) is added to r.

This function is the filter, and its [angle, drift] part is
:func:`~.kalman_equations.kalman_step` itself (called with the first-order drift model and the
gate on: the equations are written once). The rewriter (:mod:`.rewrite`) inlines that call: numba
compiles the result for ``ModelAidedTilt.run``, the streaming ``update`` runs it (the same bits),
and :func:`tiltfusion.export.codegen.to_c` translates its body to the C99 of
``export-c --filter model-aided``; so it keeps to the translator's subset of Python. The variants (wheel or travel encoder, the dynamics model,
the paper's gyro timing) are constants of the step (``ModelAidedParams.constants()``).
"""

from __future__ import annotations

from math import atan2, cos, sin

from .kalman_equations import kalman_step

__all__ = ["model_aided_step", "STATE", "CONSTS", "OUTPUTS"]

NAN = float("nan")
R2D = 57.29577951308232
D2R = 0.017453292519943295

#: the step's state: the [angle, drift] filter, the encoder's (p, v, a) filter, the gyro's (w, w') filter
STATE = ("angle", "drift", "p00", "p01", "p11", "gyro_prev", "ep", "ev", "ea", "e00", "e01", "e02", "e11", "e12",
         "e22", "w", "wa", "g00", "g01", "g11", "ready")
#: the step's constants (``ModelAidedParams.constants()``), in the order the function takes them
CONSTS = ("inv_T", "drift_target", "q_angle", "q_drift", "r_base", "use_prev", "chi2_gate", "h", "d", "h_var",
          "r_body", "unit", "enc_var", "q_jerk", "gyro_var", "q_ajerk", "grav", "use_dyn", "dyn_gain", "dyn_k")
#: what it returns after the state
OUTPUTS = ("angle", "rate", "drift", "p00", "p11", "y", "s", "acc", "corr", "corr_var")


def model_aided_step(angle, drift, p00, p01, p11, gyro_prev, ep, ev, ea, e00, e01, e02, e11, e12, e22, w, wa,
                     g00, g01, g11, ready,
                     gyro, ax, az, enc, dt,
                     inv_T, drift_target, q_angle, q_drift, r_base, use_prev, chi2_gate, h, d, h_var, r_body, unit,
                     enc_var, q_jerk, gyro_var, q_ajerk, grav, use_dyn, dyn_gain, dyn_k):
    """One sample: gyro [deg/s], ax, az [m/s^2] (nan: no tilt update), enc [rad or m], dt [s]
    (the first sample, ``ready = 0``, starts the filters and ignores dt). Returns the state
    and (angle [deg], rate [deg/s], drift [deg/s], P00 [deg^2], P11, innovation [deg], its
    variance [deg^2], the axle's acceleration [m/s^2], the correction [deg] and its variance [deg^2])."""
    pos = unit * enc
    if ready == 0.0:
        ep = pos
        ev = 0.0
        ea = 0.0
        e00 = enc_var
        e01 = 0.0
        e02 = 0.0
        e11 = 1.0
        e12 = 0.0
        e22 = 1.0
        w = gyro
        wa = 0.0
        g00 = gyro_var
        g01 = 0.0
        g11 = 1e4
        gyro_prev = gyro
        ready = 1.0
        dt = 0.0
    else:
        dt2 = dt * dt
        # the gyro's rate filter (w, w'): theta'' is w'
        w = w + dt * wa
        g00 = g00 + dt * (2.0 * g01 + dt * g11) + q_ajerk * dt2 * dt / 3.0
        g01 = g01 + dt * g11 + q_ajerk * dt2 / 2.0
        g11 = g11 + q_ajerk * dt
        sg = g00 + gyro_var
        yg = gyro - w
        k0 = g00 / sg
        k1 = g01 / sg
        w = w + k0 * yg
        wa = wa + k1 * yg
        g11 = g11 - k1 * g01
        g01 = g01 - k0 * g01
        g00 = g00 - k0 * g00
        # the encoder's filter (p, v, a): a is the acceleration, or with the dynamics the
        # remainder b on top of the modelled u; predict over dt ...
        u = use_dyn * (dyn_gain * sin(angle * D2R) - (dyn_k + r_body) * wa * D2R)
        h2 = 0.5 * dt2
        ep = ep + dt * ev + h2 * (ea + u)
        ev = ev + dt * (ea + u)
        r00 = e00 + dt * e01 + h2 * e02
        r01 = e01 + dt * e11 + h2 * e12
        r02 = e02 + dt * e12 + h2 * e22
        r11 = e11 + dt * e12
        r12 = e12 + dt * e22
        e00 = r00 + dt * r01 + h2 * r02 + q_jerk * dt2 * dt2 * dt / 20.0
        e01 = r01 + dt * r02 + q_jerk * dt2 * dt2 / 8.0
        e02 = r02 + q_jerk * dt2 * dt / 6.0
        e11 = r11 + dt * r12 + q_jerk * dt2 * dt / 3.0
        e12 = r12 + q_jerk * dt2 / 2.0
        e22 = e22 + q_jerk * dt
        # ... and update with the travel read now
        se = e00 + enc_var
        ye = pos - ep
        k0 = e00 / se
        k1 = e01 / se
        k2 = e02 / se
        ep = ep + k0 * ye
        ev = ev + k1 * ye
        ea = ea + k2 * ye
        e22 = e22 - k2 * e02
        e12 = e12 - k1 * e02
        e11 = e11 - k1 * e01
        e02 = e02 - k0 * e02
        e01 = e01 - k0 * e01
        e00 = e00 - k0 * e00
    # what the accelerometer feels apart from gravity, at the predicted tilt
    th = (angle + dt * (gyro - drift)) * D2R
    cth = cos(th)
    sth = sin(th)
    om = (gyro - drift) * D2R
    al = wa * D2R
    al_var = g11 * D2R * D2R
    u = use_dyn * (dyn_gain * sth - (dyn_k + r_body) * al)
    acc = ea + u + r_body * al
    k_al = r_body - use_dyn * (dyn_k + r_body)  # d acc / d theta''
    cx = acc * cth + h * al - d * om * om
    cz = acc * sth - h * om * om - d * al
    vx = cth * cth * e22 + (k_al * cth + h) * (k_al * cth + h) * al_var + al * al * h_var
    vz = sth * sth * e22 + (k_al * sth - d) * (k_al * sth - d) * al_var + om * om * om * om * h_var
    corr_var = (cth * cth * vx + sth * sth * vz) / (grav * grav) * R2D * R2D
    if dt == 0.0:
        corr_var = 0.0  # the first sample sets the tilt from the accelerometer as it reads: start at rest
    if ax == ax and az == az:
        incl = atan2(cx - ax, az - cz) * R2D
        corr = incl - atan2(-ax, az) * R2D
    else:
        incl = NAN
        corr = NAN
    r = r_base + corr_var
    # the [angle, drift] step of the adaptive filter (Gao et al. 2010, eq. (6)-(7) with the
    # chi-square gate of estimators/adaptive.py) on the corrected reading incl and its variance r
    angle, drift, p00, p01, p11, y, s = kalman_step(angle, drift, p00, p01, p11, gyro_prev, gyro, incl, dt,
                                                    inv_T, drift_target, q_angle, q_drift, r, use_prev,
                                                    True, True, chi2_gate)
    gyro_prev = gyro  # the next step's, with the paper's timing (use_prev)
    return ((angle, drift, p00, p01, p11, gyro_prev, ep, ev, ea, e00, e01, e02, e11, e12, e22, w, wa, g00, g01, g11,
             ready),
            (angle, gyro - drift, drift, p00, p11, y, s, acc, corr, corr_var))
