"""The [angle, drift] filter's step, written once: Gao et al. (2010), eq. (5)-(7), as a plain function.

:func:`kalman_step` is the whole filter arithmetic of :class:`~tiltfusion.estimators.kalman.TiltKalman`
and :class:`~tiltfusion.estimators.adaptive.AdaptiveTiltKalman`. Its variants are flag arguments, not
text: ``first_order`` (the drift model of eq. (7), else the random walk of eq. (5)), ``use_prev``
(the gyro timing) and ``gated`` (the adaptive filter's chi-square gate). From this one function come

* the numba batch kernels (``kalman.py``): the rewriter inlines it into their loops with the flags
  folded (:func:`~tiltfusion.estimators.rewrite.compile_for_numba`, named by a hash of the code);
* the streaming ``update`` closures: :func:`make_update` and :func:`make_adaptive_update` below call it;
  :func:`~tiltfusion.estimators.rewrite.specialize` inlines it into them with the flags folded
  (the same operations in the same order: the stream equals the batch to the bit);
* the model-aided filter: :func:`~.model_aided_step.model_aided_step` calls it for its [angle,
  drift] part (first order, gated), inlined there by the same rewriter;
* the C export: ``export/c.py`` translates its source (``export/codegen.py``) into ``tf_tilt.c``.

The reference it is held to is the dense-matrix filter of ``tiltfusion/reference/single_axis.py``.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from .base import MAX_TIME_S, Estimate, closure_state

__all__ = ["kalman_step", "make_update", "make_adaptive_update", "MAX_READING", "as_floats", "refuse"]

NAN = math.nan
INF = math.inf
new_estimate = tuple.__new__  # an Estimate from one tuple: no NamedTuple.__new__ call per sample

#: the largest |gyro| [deg/s] and |incl| [deg] update() takes: far beyond any sensor, and
#: a square of it (the adaptive gate's y^2) still far from overflow
MAX_READING = 1e100


def kalman_step(angle, drift, p00, p01, p11, gyro_prev, gyro, incl, dt,
                inv_T, drift_target, q_angle, q_drift, r, use_prev,
                first_order=True, gated=False, chi2_gate=INF):
    """One predict + update of the [angle, drift] filter on plain floats.

    State ``x = [angle, drift]`` (deg, deg/s) with covariance ``[[p00, p01], [p01, p11]]``; the
    gyro reading (deg/s) is the input, the inclinometer reading ``incl`` (deg) the measurement
    (nan: none, predict only); ``dt`` (s) the step. ``inv_T`` = 1/T and ``drift_target`` = C1 + C2 of
    eq. (7); ``q_angle``, ``q_drift`` spectral densities, ``r`` the reading's variance [deg^2].
    Flags: ``use_prev`` integrates the previous row's gyro sample (eq. (6) read literally);
    ``first_order`` the drift model of eq. (7) (False: the random walk of eq. (5), where
    inv_T = 0 and the same bits come out either way); ``gated`` raises r when y^2 > chi2_gate s.
    Returns the new state, the innovation y [deg] (the reading if there was none) and its
    variance s [deg^2].
    """
    # the gyro sample integrated over (t[k-1], t[k]]: this row's, or the previous row's (eq. (6))
    g = gyro_prev if use_prev else gyro
    # predict, eq. (5)/(7) with Ts = dt: angle(k) = angle(k-1) + dt (gyro - drift(k-1))
    angle = angle + dt * (g - drift)
    # F = [[1, -dt], [0, a]]; the random walk (eq. (5)) keeps the drift: a = 1
    a = 1.0
    if first_order:
        # eq. (7), backward Euler: drift(k) = a (drift(k-1) + dt (C1 + C2) / T), a = T / (T + dt)
        # (written as an increment towards C1 + C2: the same value, and a float32 C keeps its rounding)
        a = 1.0 / (1.0 + dt * inv_T)
        drift = drift + a * dt * inv_T * (drift_target - drift)
    # P <- F P F' + Qd, Qd = diag(q_angle, q_drift) dt, on the three numbers of a symmetric P
    p01_dt = p01 - dt * p11
    p00 = p00 + dt * (q_angle - p01 - p01_dt)
    p01 = a * p01_dt
    p11 = a * a * p11 + q_drift * dt
    # the innovation's variance, H P H' + r with H = [1, 0]
    s = p00 + r
    if incl == incl:
        # update: y = incl - H x
        y = incl - angle
        if gated:
            if y * y > chi2_gate * s:
                # implausible (NIS above the gate): raise r until the NIS is at the gate
                r = y * y / chi2_gate - p00
                s = p00 + r
        # gain K = P H' / s, x <- x + K y
        k0 = p00 / s
        k1 = p01 / s
        angle = angle + k0 * y
        drift = drift + k1 * y
        # P <- (I - K H) P, with (1 - k0) p00 = k0 r and (1 - k0) p01 = k1 r: no cancellation
        p11 = p11 - k1 * p01
        p00 = k0 * r
        p01 = k1 * r
    else:
        y = incl
    return angle, drift, p00, p01, p11, y, s


def as_floats(*values):
    """update()'s arguments as floats: Python and numpy numbers are taken, anything else
    (an array, a string, a bool) is refused."""
    out = []
    for name, v in zip(("gyro", "incl", "dt", "extra_var"), values):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ParameterError(f"{name} must be a number (one sample), got {type(v).__name__} {_short(v)}")
        out.append(float(v))
    return out


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def refuse(gyro, incl, dt, extra_var=0.0):
    """The ParameterError for update() arguments that failed its check."""
    if not 0.0 <= dt <= MAX_TIME_S:
        raise ParameterError(f"dt must be a step in s, 0 <= dt <= {MAX_TIME_S:g}, got {dt!r} (the filter is unchanged)")
    if not -MAX_READING <= gyro <= MAX_READING:
        raise ParameterError(f"gyro must be a finite rate in deg/s (at most {MAX_READING:g}), got {gyro!r} "
                             f"(the filter is unchanged)")
    if not 0.0 <= extra_var < INF:
        raise ParameterError(f"extra_var must be a finite variance >= 0 in deg^2, got {extra_var!r} "
                             f"(the filter is unchanged)")
    raise ParameterError(f"incl must be a finite angle in deg (at most {MAX_READING:g}), or None/nan for no "
                         f"reading, got {incl!r} (the filter is unchanged)")


def checked(gyro, incl, dt, extra_var=0.0):
    """The slow path of update()'s check: None -> nan, numbers -> floats, the rest refused."""
    if incl is None:
        incl = NAN
    gyro, incl, dt, extra_var = as_floats(gyro, incl, dt, extra_var)
    if not (0.0 <= dt <= MAX_TIME_S and -MAX_READING <= gyro <= MAX_READING
            and (-MAX_READING <= incl <= MAX_READING or incl != incl) and 0.0 <= extra_var < INF):
        refuse(gyro, incl, dt, extra_var)
    return gyro, incl, dt, extra_var


# The streaming wrappers. They run as written (calling kalman_step); kalman.py specialises them
# (estimators/rewrite.py) with the flags and limits as literals and kalman_step inlined. The
# state lives in the closure: no attribute look-ups, no numpy per sample. The arguments are
# checked before the state is touched; floats in range take the one comparison chain.

#: the streaming closures' state, as get_state() returns it
_STATE = ("angle", "drift", "p00", "p01", "p11", "gyro_prev")


def make_update(angle, drift, p00, p01, p11, gyro_prev, inv_T, drift_target, q_angle, q_drift, r,
                first_order, use_prev):
    """TiltKalman's streaming step and its state's getter and setter."""
    def update(gyro, incl, dt):
        nonlocal angle, drift, p00, p01, p11, gyro_prev
        if not (type(gyro) is float and type(incl) is float and type(dt) is float and 0.0 <= dt <= MAX_TIME_S
                and -MAX_READING <= gyro <= MAX_READING and (-MAX_READING <= incl <= MAX_READING or incl != incl)):
            gyro, incl, dt, _ = checked(gyro, incl, dt)
        angle, drift, p00, p01, p11, y, s = kalman_step(angle, drift, p00, p01, p11, gyro_prev, gyro, incl, dt,
                                                        inv_T, drift_target, q_angle, q_drift, r, use_prev,
                                                        first_order, False, INF)
        if use_prev:  # the current timing never reads it (the batch stores it anyway)
            gyro_prev = gyro
        return new_estimate(Estimate, (angle, gyro - drift, drift, p00, p11, y, s))

    return closure_state(update, *_STATE)


def make_adaptive_update(angle, drift, p00, p01, p11, gyro_prev, inv_T, drift_target, q_angle, q_drift, r_base,
                         chi2_gate, first_order, use_prev):
    """AdaptiveTiltKalman's streaming step (gate on, an extra variance per reading) and its state's
    getter and setter."""
    def update(gyro, incl, dt, extra_var=0.0):
        nonlocal angle, drift, p00, p01, p11, gyro_prev
        if not (type(gyro) is float and type(incl) is float and type(dt) is float and type(extra_var) is float
                and 0.0 <= dt <= MAX_TIME_S and -MAX_READING <= gyro <= MAX_READING
                and (-MAX_READING <= incl <= MAX_READING or incl != incl) and 0.0 <= extra_var < INF):
            gyro, incl, dt, extra_var = checked(gyro, incl, dt, extra_var)
        angle, drift, p00, p01, p11, y, s = kalman_step(angle, drift, p00, p01, p11, gyro_prev, gyro, incl, dt,
                                                        inv_T, drift_target, q_angle, q_drift, r_base + extra_var,
                                                        use_prev,
                                                        first_order, True, chi2_gate)
        gyro_prev = gyro
        return new_estimate(Estimate, (angle, gyro - drift, drift, p00, p11, y, s))

    return closure_state(update, *_STATE)
