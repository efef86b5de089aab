"""The paper's Kalman filter: state [angle, drift], gyro as input, inclinometer as measurement.

Model, for a step of length dt (the paper's eq. (6)-(7) with Ts replaced by each step's dt):

    angle(k) = angle(k-1) + dt * (gyro - drift(k-1))
    drift(k) = a * drift(k-1) + a * dt * (C1 + C2) / T,     a = T / (T + dt)
    incl(k)  = angle(k) + v,                                 v ~ N(0, r)

so F = [[1, -dt], [0, a]]. With T = inf (the default) a = 1 and the drift is a random walk,
eq. (5); with a finite T it relaxes towards C1 + C2, eq. (7) (the backward-Euler
discretisation the paper uses, exact as dt/T -> 0). The process noise is
Qd = diag(q_angle * dt, q_drift * dt): q_angle and q_drift are spectral densities, so the
same values serve any sampling rate. This is the convention of the common Arduino
angle+bias filter, whose defaults Q_angle = 0.001, Q_bias = 0.003, R = 0.03 mean the same here.

Timing: by default (``gyro_timing="current"``) the gyro sample that arrives with row k
covers (t[k-1], t[k]] and is integrated in step k. ``"previous"`` integrates the sample
of row k-1, the paper's eq. (6)-(7) read literally. A band-limited gyro's sample already
lags the rate (the CRS03's 10 Hz low-pass: 16 ms), so "previous" adds a second step of
delay: about 4 times the angle error wherever the gyro's error dominates; with the WQ90's
lag dominating instead, the two are within 10 % (``benchmarks/run.py`` measures both).

One core: the arithmetic of a step is the plain function :func:`kalman_step` in
``kalman_equations.py`` (the paper's equations, with the variants as flags). numba compiles the
batch loops with the step inlined and the flags folded by the one rewriter (a changed step is
a kernel of another name, never a stale disk-cache entry), and :func:`stream_factory` inlines
it into the streaming ``update`` closures the same way (no numpy, no attribute look-ups per
sample): the same operations in the same order, so stream and batch agree to the bit. Where the
optional C extension is built (estimators/extension.py), ``update`` is that step translated to C
(:func:`bind_update`), to the same bits.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import ParameterError, TiltfusionWarning
from .base import (MAX_TIME_S, ClosureFilter, DerivedEstimates, Estimate, Estimates, Estimator, _check_lengths,
                   next_dt)
from . import extension
from .kalman_equations import MAX_READING, checked, kalman_step, make_adaptive_update, make_update
from .native import NativeKernel
from .rewrite import compile_for_numba, specialize

__all__ = ["FilterRecord", "KalmanParams", "TiltKalman", "kalman_step", "next_dt", "stream_factory", "bind_update",
           "MAX_READING"]

_NAN = float("nan")


#: r [deg^2] from which the inclinometer carries no weight (a noise beyond 1000 deg), and
#: to which the gyro carries none
R_IGNORED_ABOVE = 1e6
R_GYRO_IGNORED_BELOW = 1e-10


@dataclass(frozen=True)
class KalmanParams:
    """Tuning and model of :class:`TiltKalman`.

    q_angle:      spectral density of the angle process noise [deg^2/s]: how far the
                  gyro-integrated angle may wander per second (gyro white noise, scale
                  error). Default 0.001, the Arduino convention's value.
    q_drift:      spectral density of the drift process noise [(deg/s)^2/s]: how fast the
                  drift may change. Larger follows drift changes faster, noisier rate.
    r:            variance of the inclinometer noise [deg^2]. The default 0.03 is
                  (0.17 deg)^2, about the WQ90's noise on the paper's robot.
    drift_T_s:    time constant T of the first-order drift model, eq. (2)/(7) [s];
                  ``inf`` (default) is the random-walk model, eq. (5).
    drift_c1_dps, drift_c2_dps: C1, C2 of eq. (2) [deg/s]; the drift relaxes towards
                  C1 + C2. Unused with drift_T_s = inf.
    gyro_timing:  ``"current"`` (default) or ``"previous"`` (eq. (6) literally); see module doc.
    angle0_deg, drift0_dps: initial state [deg], [deg/s].
    p0_angle, p0_drift: initial variances [deg^2], [(deg/s)^2]. The default angle
                  variance (10 deg)^2 lets the first inclinometer reading set the angle; the
                  drift variance (5 deg/s)^2 covers the CRS03's zero drift.
    """

    q_angle: float = 0.001
    q_drift: float = 0.003
    r: float = 0.03
    drift_T_s: float = math.inf
    drift_c1_dps: float = 0.0
    drift_c2_dps: float = 0.0
    gyro_timing: str = "current"
    angle0_deg: float = 0.0
    drift0_dps: float = 0.0
    p0_angle: float = 100.0
    p0_drift: float = 25.0

    def __post_init__(self):
        for name in ("q_angle", "q_drift", "r", "drift_T_s", "drift_c1_dps", "drift_c2_dps",
                     "angle0_deg", "drift0_dps", "p0_angle", "p0_drift"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParameterError(f"{name} must be a number, got {v!r}")
        for name in ("q_angle", "q_drift", "p0_angle", "p0_drift"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(self.r) and self.r > 0):
            raise ParameterError(f"r must be a finite number > 0 (the inclinometer variance, deg^2), got {self.r!r}")
        if not (self.drift_T_s > 0):
            raise ParameterError(f"drift_T_s must be > 0 (inf for a random-walk drift), got {self.drift_T_s!r}")
        for name in ("drift_c1_dps", "drift_c2_dps", "angle0_deg", "drift0_dps"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(f"{name} must be finite")
        if self.gyro_timing not in ("current", "previous"):
            raise ParameterError(f"gyro_timing must be 'current' or 'previous', got {self.gyro_timing!r}")

    def ignored_sensors(self) -> list[str]:
        """What these values make the filter ignore or overstate, one sentence each (empty
        if nothing): :class:`TiltKalman` warns with them."""
        out = []
        if self.q_angle == 0 and self.q_drift == 0:
            out.append("q_angle = q_drift = 0: the gain decays to zero, so after the first readings the filter "
                       "ignores the inclinometer and angle_std shrinks towards 0 whatever the error")
        elif self.q_angle == 0:
            out.append("q_angle = 0 says the gyro integrates without error: angle_std will be overconfident "
                       "(tune the filter, or give q_angle > 0)")
        if self.r >= R_IGNORED_ABOVE:
            out.append(f"r = {self.r:g} deg^2 (a {math.sqrt(self.r):.3g} deg inclinometer noise): the filter "
                       f"ignores the inclinometer and integrates the gyro alone")
        elif self.r <= R_GYRO_IGNORED_BELOW:
            out.append(f"r = {self.r:g} deg^2: the filter takes each inclinometer reading as the angle and "
                       f"ignores the gyro for it")
        return out

    @classmethod
    def arduino(cls) -> "KalmanParams":
        """The defaults of the widely copied Arduino angle+bias filter (TKJ Electronics)."""
        return cls(q_angle=0.001, q_drift=0.003, r=0.03)

    @classmethod
    def paper(cls, gyro=None) -> "KalmanParams":
        """The paper's filter, eq. (7): the first-order drift model with the gyro's T, C1, C2
        (fitted to the measured drift, as the paper does; here taken from a
        :class:`~tiltfusion.sensors.models.GyroModel`, the ``paper`` preset's by default), the drift
        started at b(0) = C2, and Q, R set by hand on the paper-like simulation the way the
        paper set them "by experiment". R is larger than the WQ90's noise variance because
        that noise is correlated and the inclinometer lags: trusting it less is what works.
        """
        if gyro is None:
            from ..sensors.models import GyroModel

            gyro = GyroModel()
        return cls(q_angle=1e-4, q_drift=1e-5, r=0.1, drift_T_s=gyro.drift_T_s,
                   drift_c1_dps=gyro.drift_c1_dps, drift_c2_dps=gyro.drift_c2_dps,
                   drift0_dps=gyro.drift_c2_dps)

    def replace(self, **changes) -> "KalmanParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)


# The step is estimators/kalman_equations.py's kalman_step; here it becomes the streaming closures
# (specialised, flags folded) and the numba kernels (the same rewriter: flags folded, the step inlined).

#: the limits update() checks, as literals of the specialised closures
_LIMITS = dict(MAX_TIME_S=MAX_TIME_S, MAX_READING=MAX_READING, INF=math.inf)


def bind_update(first_order: bool, use_prev: bool, adaptive: bool, state: tuple, params: tuple,
                chi2_gate: float = math.inf) -> tuple:
    """``(update, get_state, set_state)`` of one variant from ``state`` (angle, drift, p00, p01, p11,
    gyro_prev) and ``params`` (inv_T, drift_target, q_angle, q_drift, r): the extension's step where
    :func:`.extension.enabled`, else :func:`stream_factory`'s closure. The two give the same bits."""
    if extension.enabled():
        step = extension.ext.Step(Estimate, checked, *state, *params, chi2_gate, first_order, use_prev, adaptive,
                         MAX_TIME_S, MAX_READING)
        return step.update, step.get_state, step.set_state
    return stream_factory(first_order, use_prev, adaptive)(*state, *params, *((chi2_gate,) if adaptive else ()))


@functools.cache
def stream_factory(first_order: bool, use_prev: bool, adaptive: bool = False):
    """The streaming factory of one variant: :func:`~.kalman_equations.make_update` (or, ``adaptive``,
    ``make_adaptive_update``) with the flags folded and :func:`kalman_step` inlined; its ``source``
    attribute shows the code that runs."""
    factory = make_adaptive_update if adaptive else make_update
    return specialize(factory, dict(_LIMITS, first_order=first_order, use_prev=use_prev),
                      inline={"kalman_step": kalman_step})


def _loop(first_order, use_prev, adaptive, record, n, t, steps_given, gyro, incl, extra, state, inv_T,
          drift_target, q_angle, q_drift, r, chi2_gate, full, angle_out, rate_out, drift_out, p00_out, p11_out,
          innov_out, s_out, p01_out, prior):
    """Filter ``n`` samples; ``t`` holds time stamps, or step lengths if ``steps_given``. Returns -1,
    or the index of the first time stamp that does not increase (the state is then left as it was).
    The flags are folded by the rewriter into each kernel (no branch on them runs per sample):
    ``adaptive``: each reading's variance is r + extra[i] and the chi-square gate acts
    (AdaptiveTiltKalman; otherwise ``extra`` and ``chi2_gate`` are not read); ``full``: the rate,
    variances and innovations are written too (else angle and drift only); ``record``: for the
    Rauch-Tung-Striebel smoother, the prior (predicted) state and covariance in ``prior`` and the
    posterior P01 in ``p01_out`` (otherwise neither is read)."""
    angle, drift, p00, p01, p11 = state[0], state[1], state[2], state[3], state[4]
    gyro_prev, t_prev = state[5], state[6]
    for i in range(n):
        dt, t_prev, ok = next_dt(t[i], t_prev, steps_given)
        if not ok:
            return i
        g = gyro[i]
        if record:
            # the prediction alone (no reading), then the reading with dt = 0: an exact identity
            # prediction in IEEE arithmetic, so the posterior is the plain run's to the bit
            angle, drift, p00, p01, p11, y, s = kalman_step(angle, drift, p00, p01, p11, gyro_prev, g, _NAN, dt,
                                                            inv_T, drift_target, q_angle, q_drift, r, use_prev,
                                                            first_order)
            prior[i, 0], prior[i, 1], prior[i, 2], prior[i, 3], prior[i, 4] = angle, drift, p00, p01, p11
            dt = 0.0
        angle, drift, p00, p01, p11, y, s = kalman_step(angle, drift, p00, p01, p11, gyro_prev, g, incl[i], dt,
                                                        inv_T, drift_target, q_angle, q_drift,
                                                        r + extra[i] if adaptive else r, use_prev,
                                                        first_order, adaptive, chi2_gate)
        gyro_prev = g
        angle_out[i] = angle
        drift_out[i] = drift
        if full:
            rate_out[i] = g - drift
            p00_out[i] = p00
            p11_out[i] = p11
            innov_out[i] = y
            s_out[i] = s
        if record:
            p01_out[i] = p01
    state[0], state[1], state[2], state[3], state[4] = angle, drift, p00, p01, p11
    state[5], state[6] = gyro_prev, t_prev
    return -1


#: what the kernels inline: the step's code is then in the kernel's own text, so its name
#: (rewrite.compile_for_numba: a hash of that text) changes with kalman_equations.py (and base.py) and numba's
#: disk cache, keyed by this file alone, never loads a kernel with an old step
_INLINE = {"kalman_step": kalman_step, "next_dt": next_dt}
#: the loop's arguments a variant does not read, as literals (their parameters dropped)
_PLAIN = dict(adaptive=False, extra=None, chi2_gate=0.0)
_NOT_RECORDED = dict(record=False, p01_out=None, prior=None)


def _loop_copy(first_order: bool, use_prev: bool, **constants):
    """:func:`_loop` with the flags and ``constants`` folded and the step inlined."""
    return compile_for_numba(_loop, dict(first_order=first_order, use_prev=use_prev, **constants), _INLINE)


@functools.cache
def _kernel(first_order: bool = True, use_prev: bool = False, adaptive: bool = False):
    """:func:`_loop` of one variant writing every output, compiled by numba (cached on disk):
    ``(n, t, steps_given, gyro, incl, extra, state, inv_T, drift_target, q_angle, q_drift, r,
    chi2_gate, angle_out, rate_out, drift_out, p00_out, p11_out, innov_out, s_out)``."""
    import numba

    return numba.njit(cache=True)(_loop_copy(first_order, use_prev, adaptive=adaptive, full=True, **_NOT_RECORDED))


@functools.cache
def native_kernel(first_order: bool = True, use_prev: bool = False) -> NativeKernel:
    """The plain (not adaptive) batch loop of one variant over pointers, as machine code a
    `filter` run loads without importing numba (estimators/native.py): :func:`_loop` as
    :func:`_kernel` has it, the rate, variances and innovations written only if ``full``."""
    here = Path(__file__).resolve().parent
    return NativeKernel(f"kalman_run_{int(first_order)}{int(use_prev)}", None,
                        "i8 p b1 p p p f8 f8 f8 f8 f8 b1 p p p p p p p",
                        [__file__, str(here / "kalman_equations.py"), str(here / "rewrite.py")],
                        prepare=lambda: _loop_copy(first_order, use_prev, **_PLAIN, **_NOT_RECORDED))


#: the default variant's loop (random-walk drift, current timing): what `filter` loads first
BATCH_KERNEL = native_kernel(False, False)


_OUT_FIELDS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")
_NO_EXTRA = np.zeros(1)  # the kernels' extra-variance argument where it is not read


@functools.cache
def _record_kernel(first_order: bool, use_prev: bool):
    """:func:`_loop` recording for the smoother (time stamps, every output), compiled by numba
    (cached on disk): ``(n, t, gyro, incl, state, inv_T, drift_target, q_angle, q_drift, r,
    angle_out, rate_out, drift_out, p00_out, p11_out, innov_out, s_out, p01_out, prior)``."""
    import numba

    return numba.njit(cache=True)(_loop_copy(first_order, use_prev, record=True, steps_given=False, full=True,
                                             **_PLAIN))


@dataclass
class FilterRecord:
    """What a smoother needs from a filter run, one row per sample.

    prior:      predicted state and covariance before the sample's reading:
                columns angle [deg], drift [deg/s], P00 [deg^2], P01 [deg^2/s], P11 [(deg/s)^2]
    posterior:  the same after the reading (what ``run`` reports), plus the innovation
                [deg] and its variance [deg^2] in columns 5 and 6
    dt:         step lengths [s] (0 for the first sample of a fresh filter)
    """

    prior: np.ndarray
    posterior: np.ndarray
    dt: np.ndarray


class TiltKalman(ClosureFilter, Estimator):
    """The paper's Kalman filter (Gao et al. 2010, eq. (5)-(7)) for one tilt axis.

    >>> kf = TiltKalman(KalmanParams(q_angle=0.001, q_drift=0.003, r=0.03))
    >>> e = kf.update(gyro=1.2, incl=0.4, dt=0.02)       # streaming, in a control loop
    >>> est = TiltKalman().run(t, gyro, incl)            # batch, a whole log  # doctest: +SKIP

    ``params`` may also be given as keyword arguments: ``TiltKalman(r=0.05)``.
    The state is exposed (``angle``, ``drift``, ``P``) so a user can see what it did.

    ``update`` is compiled where the install had a C compiler: the optional extension
    ``tiltfusion.estimators._update`` (built by ``pip install``, setup.py; its step is
    :func:`kalman_step` translated to C), about 0.3 of vqf's ``update`` per call. Without it, or with
    ``TILTFUSION_NO_EXTENSION=1`` when the filter is made, ``update`` is the Python closure
    (:func:`stream_factory`): the same results to the bit, several times slower (docs/model.md).
    """

    name = "kalman"
    params_class = KalmanParams
    _chi2_gate = math.inf  # no gate (AdaptiveTiltKalman has one)

    def _configure(self) -> None:
        p = self.params
        for msg in p.ignored_sensors():
            warnings.warn(msg, TiltfusionWarning, stacklevel=3)  # at the caller of TiltKalman(...)
        self._inv_T = 0.0 if math.isinf(p.drift_T_s) else 1.0 / p.drift_T_s
        self._target = p.drift_c1_dps + p.drift_c2_dps
        self._use_prev = p.gyro_timing == "previous"

    def _bind(self) -> tuple:
        p = self.params
        return bind_update(self._inv_T != 0.0, self._use_prev, False,
                           (p.angle0_deg, p.drift0_dps, p.p0_angle, 0.0, p.p0_drift, 0.0),
                           (self._inv_T, self._target, p.q_angle, p.q_drift, p.r))

    @property
    def P(self) -> np.ndarray:
        """Current 2x2 state covariance [[deg^2, deg^2/s], [deg^2/s, (deg/s)^2]]."""
        _, _, p00, p01, p11, _ = self._get_state()
        return np.array([[p00, p01], [p01, p11]])

    def update(self, gyro: float, incl: float | None, dt: float) -> Estimate:  # bound by reset()
        """Advance by ``dt`` seconds with this gyro reading [deg/s] and inclinometer
        reading [deg] (``None`` or nan: no reading, predict only). ``dt = 0`` is a
        measurement update only.

        Refused with a ``ParameterError`` (a ``ValueError``) that leaves the state as it
        was: dt < 0, nan, inf or beyond MAX_TIME_S; a gyro that is nan or inf; an infinite
        incl; anything but a number (an array, a string) in any argument.

        With ``gyro_timing="previous"`` the first call integrates nothing of the gyro
        (there is no previous sample): give it ``dt=0``."""
        raise AssertionError("reset() binds the streaming step")  # pragma: no cover

    def run(self, t, gyro, incl, out: Estimates | None = None) -> Estimates:
        """Filter a whole log: time stamps [s], gyro [deg/s], inclinometer [deg] (nan where
        missing). Continues from the current state. The first sample of a fresh filter is
        a measurement update only; after an earlier ``run`` the first step is measured
        from that run's last time stamp (``update`` carries no time stamps: after it the
        first sample is again an update only). ``Estimates.t`` is ``t`` itself.

        ``out``: an :class:`Estimates` of the same length to write into (its ``t`` is
        replaced), so a caller filtering chunk after chunk reuses its buffers."""
        return self._run(np.ascontiguousarray(t, dtype=float), False, gyro, incl, out)

    def run_dt(self, dt, gyro, incl, out: Estimates | None = None) -> Estimates:
        """Like :meth:`run`, with step lengths dt[k] = t[k] - t[k-1] >= 0 [s] instead of time
        stamps; ``Estimates.t`` is their running sum from the last time stamp (or 0)."""
        dt = np.ascontiguousarray(dt, dtype=float)
        out = self._run(dt, True, gyro, incl, out)
        out.t = (0.0 if self._t_prev is None else self._t_prev) + np.cumsum(dt)
        if len(dt):
            self._t_prev = float(out.t[-1])
        return out

    def _run(self, t, steps_given, gyro, incl, out, extra=None) -> Estimates:
        gyro = np.ascontiguousarray(gyro, dtype=float)
        incl = np.ascontiguousarray(incl, dtype=float)
        _check_lengths(t, gyro, incl)
        n = len(t)
        fresh = out is None
        if fresh:
            # angle and drift only; the rest goes to one 8-byte sink (a stride-0 view) and is
            # derived on demand: five fewer 8-byte-per-sample arrays to allocate and fault in
            sink = np.lib.stride_tricks.as_strided(np.empty(1), shape=(n,), strides=(0,), writeable=True)
            out = Estimates(t, np.empty(n), sink, np.empty(n), sink, sink, sink, sink)
        else:
            out.t = t
            for name in _OUT_FIELDS:
                a = getattr(out, name)
                if not (isinstance(a, np.ndarray) and a.shape == (n,) and a.dtype == np.float64
                        and a.flags.c_contiguous and a.flags.writeable):
                    raise ParameterError(f"out.{name} must be a writeable contiguous float64 array of length {n}")
        t_prev = _NAN if self._t_prev is None or steps_given else self._t_prev
        state = np.array(self._get_state() + (t_prev,), dtype=float)
        state0 = state.copy() if fresh else None
        bad = self._batch(t, steps_given, gyro, incl, state, out, extra)
        if bad >= 0:
            if steps_given:
                raise ParameterError(f"dt must be >= 0 and not nan: dt[{bad}] = {t[bad]!r}")
            before = t[bad - 1] if bad else self._t_prev
            raise ParameterError(f"time stamps must increase: t[{bad}] = {t[bad]!r} after {before!r}")
        if not np.isfinite(state[:6]).all():  # O(1) on success; nan or inf in, or a step of 1e154 s
            k = int(np.argmin(np.isfinite(out.angle) & np.isfinite(out.rate) & np.isfinite(out.angle_var)))
            raise ParameterError(f"sample {k} (t = {t[k]!r}, gyro = {gyro[k]!r}, incl = {incl[k]!r}) makes the "
                                 f"filter's state non-finite: give finite readings and steps of at most "
                                 f"{MAX_TIME_S:g} s (the filter is left as it was)")
        self._set_state(tuple(float(v) for v in state[:6]))
        if n and not steps_given:
            self._t_prev = float(t[-1])
        if fresh:
            out = DerivedEstimates(t, out.angle, out.drift, self._deriver(t, steps_given, gyro, incl, state0, extra))
        return out

    def _deriver(self, t, steps_given, gyro, incl, state0, extra):
        """The second pass that fills every field of a fresh run's Estimates (see Estimates)."""
        def derive() -> Estimates:
            full = Estimates(t, *(np.empty(len(t)) for _ in range(7)))
            self._batch(t, steps_given, gyro, incl, state0.copy(), full, extra)
            return full

        return derive

    def _batch(self, t, steps_given, gyro, incl, state, out, extra) -> int:
        """Run the compiled loop over the samples (``extra``: a subclass's per-sample input)."""
        p = self.params
        if extra is None:  # the compiled loop loaded without numba
            return self._native(t, steps_given, gyro, incl, state, out)
        kernel = _kernel(self._inv_T != 0.0, self._use_prev, extra is not None)
        return kernel(len(t), t, steps_given, gyro, incl, extra, state, self._inv_T,
                      self._target, p.q_angle, p.q_drift, p.r, self._chi2_gate, out.angle, out.rate, out.drift,
                      out.angle_var, out.drift_var, out.innovation, out.innovation_var)

    def _native(self, t, steps_given, gyro, incl, state, out) -> int:
        p = self.params
        n = len(t)
        derived = (out.rate, out.angle_var, out.drift_var, out.innovation, out.innovation_var)
        full = derived[0].strides != (0,)  # a fresh run's stride-0 sink: derived on demand
        for a in (t, gyro, incl, out.angle, out.drift) + (derived if full else ()):
            if not (a.dtype == np.float64 and a.shape == (n,) and a.flags.c_contiguous):  # pointers below
                raise AssertionError("the batch loop takes contiguous float64 arrays of one length")
        if not (state.dtype == np.float64 and state.shape == (7,)):
            raise AssertionError("the batch loop's state is 7 float64")
        kernel = native_kernel(self._inv_T != 0.0, self._use_prev)
        return kernel(n, t.ctypes.data, steps_given, gyro.ctypes.data, incl.ctypes.data, state.ctypes.data,
                      self._inv_T, self._target, p.q_angle, p.q_drift, p.r, full, out.angle.ctypes.data,
                      derived[0].ctypes.data, out.drift.ctypes.data, *(a.ctypes.data for a in derived[1:]))

    def run_record(self, t, gyro, incl) -> FilterRecord:
        """Like :meth:`run` from a fresh filter (it resets first), recording priors and
        posteriors for a smoother (see :mod:`tiltfusion.estimators.rts`)."""
        self.reset()
        t = np.ascontiguousarray(t, dtype=float)
        gyro = np.ascontiguousarray(gyro, dtype=float)
        incl = np.ascontiguousarray(incl, dtype=float)
        _check_lengths(t, gyro, incl)
        n = len(t)
        post, prior = np.empty((n, 7)), np.empty((n, 5))
        state = np.array(self._get_state() + (_NAN,), dtype=float)
        p = self.params
        # the posterior's columns: angle, drift, P00, P01, P11, innovation, its variance (the rate: not kept)
        outs = (post[:, 0], np.empty(n), post[:, 1], post[:, 2], post[:, 4], post[:, 5], post[:, 6], post[:, 3])
        bad = _record_kernel(self._inv_T != 0.0, self._use_prev)(n, t, gyro, incl, state, self._inv_T, self._target,
                                                                   p.q_angle, p.q_drift, p.r, *outs, prior)
        if bad >= 0:
            raise ParameterError(f"time stamps must increase: t[{bad}] = {t[bad]!r} after {t[bad - 1]!r}")
        self._set_state(tuple(float(v) for v in state[:6]))
        if n:
            self._t_prev = float(t[-1])
        dt = np.diff(t, prepend=t[0] if n else 0.0)
        return FilterRecord(prior=prior, posterior=post, dt=dt)

    def steady_state_gain(self, dt: float) -> np.ndarray:
        """Kalman gain [angle, drift] the filter converges to at a constant step ``dt`` [s],
        from the discrete algebraic Riccati equation: what a fixed-gain filter on a
        microcontroller would use."""
        from scipy.linalg import solve_discrete_are

        F, Qd = self.transition(dt)
        H = np.array([[1.0, 0.0]])
        P = solve_discrete_are(F.T, H.T, Qd, np.array([[self.params.r]]))
        return (P @ H.T / (H @ P @ H.T + self.params.r)).ravel()

    def transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """F and Qd for a step of ``dt`` seconds."""
        a = 1.0 / (1.0 + dt * self._inv_T)
        F = np.array([[1.0, -dt], [0.0, a]])
        Qd = np.diag([self.params.q_angle * dt, self.params.q_drift * dt])
        return F, Qd
