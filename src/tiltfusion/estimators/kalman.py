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

One core: the arithmetic of a step is written once (``_STEP``) and compiled into the
general :func:`kalman_step` on plain floats, which numba compiles for the batch ``run``,
and into the streaming ``update`` closures (no numpy, no attribute look-ups per sample).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..errors import ParameterError, TiltfusionWarning
from .base import MAX_TIME_S, DerivedEstimates, Estimate, Estimates, Estimator, _check_lengths
from .native import NativeKernel

__all__ = ["FilterRecord", "KalmanParams", "TiltKalman", "kalman_step"]

_NAN = float("nan")
_new_estimate = tuple.__new__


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


# The arithmetic of one step, written once. It becomes five functions (see _generate):
# kalman_step (general, on plain floats: the reference, and what numba compiles for the
# batch loop) and four closures for the streaming path, specialised for the gyro timing
# and for the random-walk drift, where 1/T = 0 drops the multiplications by a = 1 and the
# additions of 0. Those are exact in IEEE arithmetic, so every variant gives the same
# bits (the tests check it).
_STEP = """\
{g}
{a}
angle = angle + dt * (g - drift)
{drift}
# P <- F P F' + Qd,  F = [[1, -dt], [0, a]]
p01_dt = p01 - dt * p11
p00 = p00 + dt * (q_angle - p01 - p01_dt)
p01 = {a_}p01_dt
p11 = {aa_}p11 + q_drift * dt
s = p00 + r
{gate}if incl == incl:
    y = incl - angle
    k0 = p00 / s
    k1 = p01 / s
    angle = angle + k0 * y
    drift = drift + k1 * y
    p11 = p11 - k1 * p01
    p00 = k0 * r
    p01 = k1 * r
else:
    y = incl
"""

_GENERAL = dict(g="g = gyro_prev if use_prev else gyro", a="a = 1.0 / (1.0 + dt * inv_T)",
                drift="drift = a * (drift + dt * inv_T * drift_target)", a_="a * ", aa_="a * a * ",
                gate="")  # the opt-in variant of estimators/adaptive.py fills this; "" here changes nothing

_STEP_FUNCTION = """
def kalman_step(angle, drift, p00, p01, p11, gyro_prev, gyro, incl, dt,
                inv_T, drift_target, q_angle, q_drift, r, use_prev):
    '''One predict + update of the [angle, drift] filter on plain floats.

    ``inv_T`` is 1/T (0 for the random-walk drift), ``drift_target`` is C1 + C2,
    ``use_prev`` selects the paper's literal timing. A ``nan`` inclinometer reading
    skips the update. Returns the new state, the innovation and its variance.
    '''
{body}
    return angle, drift, p00, p01, p11, y, s
"""

# {r}, {params}, {args} and {r_line} are filled by variants with a per-reading variance
# (estimators/adaptive.py); TiltKalman's own leave them plain.
_STREAM_FACTORY = """
def make_update(angle, drift, p00, p01, p11, gyro_prev, inv_T, drift_target, q_angle, q_drift, {r}{params}):
    def update(gyro, incl, dt{args}):
        nonlocal angle, drift, p00, p01, p11, gyro_prev
        if incl is None:
            incl = _NAN
        # the arguments are checked before the state is touched (ints, numpy scalars: converted)
        if type(gyro) is not float or type(incl) is not float or type(dt) is not float{arg_types}:
            gyro, incl, dt{arg_names} = _as_floats(gyro, incl, dt{arg_names})
        if not (0.0 <= dt <= _MAX_DT and -_MAX_X <= gyro <= _MAX_X and (-_MAX_X <= incl <= _MAX_X or incl != incl){arg_checks}):
            _refuse(gyro, incl, dt{arg_names})
{r_line}{body}
        {keep_prev}
        return _new_estimate(Estimate, (angle, gyro - drift, drift, p00, p11, y, s))

    def get_state():
        return angle, drift, p00, p01, p11, gyro_prev

    def set_state(state):
        nonlocal angle, drift, p00, p01, p11, gyro_prev
        angle, drift, p00, p01, p11, gyro_prev = state

    return update, get_state, set_state
"""


#: the largest |gyro| [deg/s] and |incl| [deg] update() takes: far beyond any sensor, and
#: a square of it (the adaptive gate's y^2) still far from overflow
MAX_READING = 1e100


def _as_floats(*values):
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


def _refuse(gyro, incl, dt, extra_var=0.0):
    """The ParameterError for update() arguments that failed its check."""
    if not 0.0 <= dt <= MAX_TIME_S:
        raise ParameterError(f"dt must be a step in s, 0 <= dt <= {MAX_TIME_S:g}, got {dt!r} (the filter is unchanged)")
    if not -MAX_READING <= gyro <= MAX_READING:
        raise ParameterError(f"gyro must be a finite rate in deg/s (at most {MAX_READING:g}), got {gyro!r} "
                             f"(the filter is unchanged)")
    if not 0.0 <= extra_var < math.inf:
        raise ParameterError(f"extra_var must be a finite variance >= 0 in deg^2, got {extra_var!r} "
                             f"(the filter is unchanged)")
    raise ParameterError(f"incl must be a finite angle in deg (at most {MAX_READING:g}), or None/nan for no "
                         f"reading, got {incl!r} "
                         f"(the filter is unchanged)")


# the argument checks of update() with no extra argument (the adaptive filter adds extra_var)
_PLAIN_ARGS = dict(arg_types="", arg_names="", arg_checks="")


def _generate(first_order: bool, use_prev: bool | None):
    """Compile one variant of _STEP; ``use_prev=None`` is the general kalman_step."""
    import textwrap

    if use_prev is None:
        src = _STEP_FUNCTION.format(body=textwrap.indent(_STEP.format(**_GENERAL), "    "))
        name = "kalman_step"
    else:
        parts = dict(_GENERAL, g="g = gyro_prev" if use_prev else "g = gyro")
        if not first_order:
            parts.update(a="", drift="", a_="", aa_="")
        body = textwrap.indent(_STEP.format(**parts), "        ")
        src = _STREAM_FACTORY.format(body=body, keep_prev="gyro_prev = gyro" if use_prev else "pass",
                                     r="r", params="", args="", r_line="", **_PLAIN_ARGS)
        name = "make_update"
    return compile_generated(src, name, __file__, __name__)


def compile_generated(src: str, name: str, filename: str, module: str):
    """Compile generated source and return its function ``name``. It is compiled under
    ``filename`` (a real file) so that numba's on-disk cache can locate it."""
    namespace = {"_NAN": _NAN, "_new_estimate": _new_estimate, "Estimate": Estimate, "_INF": math.inf,
                 "_MAX_DT": MAX_TIME_S, "_MAX_X": MAX_READING, "_as_floats": _as_floats, "_refuse": _refuse}
    exec(compile(src, filename, "exec"), namespace)
    fn = namespace[name]
    fn.__module__ = module
    fn.source = src  # for the curious: the code that runs
    return fn


kalman_step = _generate(first_order=True, use_prev=None)
_STREAM_FACTORIES = {(fo, prev): _generate(fo, prev) for fo in (False, True) for prev in (False, True)}


def next_dt(t_i, t_prev, steps_given):
    """The step to sample ``t_i`` in a batch loop: ``(dt, t_prev, ok)``. ``t_i`` is a step
    length if ``steps_given`` (ok if >= 0), else a time stamp (ok if after ``t_prev``);
    the first time stamp of a fresh filter (``t_prev`` nan) gives dt = 0, an update only."""
    if steps_given:
        return t_i, t_prev, t_i >= 0.0
    if t_prev == t_prev:
        dt = t_i - t_prev
        return dt, t_i, dt > 0.0
    return 0.0, t_i, t_i == t_i


# numba's step functions, module globals the kernels call (bound by _bind_steps): a closure
# cell would enter numba's cache key, and a dispatcher pickles differently in each process
_step = _step_dt = None


def _bind_steps() -> None:
    global _step, _step_dt
    if _step is None:
        import numba

        _step = numba.njit(cache=True, inline="always")(kalman_step)
        _step_dt = numba.njit(cache=True, inline="always")(next_dt)


def run_kernel(n, t, steps_given, gyro, incl, state, inv_T, drift_target, q_angle, q_drift, r, use_prev, full,
               angle_out, rate_out, drift_out, p00_out, p11_out, innov_out, s_out):
    """Filter ``n`` samples (pointers: compiled by :data:`BATCH_KERNEL`); ``t`` holds time
    stamps, or step lengths if ``steps_given``; the rate, variances and innovations are
    written only if ``full``. Returns -1, or the index of the first time stamp that does
    not increase (the state is then left as it was)."""
    angle, drift, p00, p01, p11 = state[0], state[1], state[2], state[3], state[4]
    gyro_prev, t_prev = state[5], state[6]
    for i in range(n):
        dt, t_prev, ok = _step_dt(t[i], t_prev, steps_given)
        if not ok:
            return i
        g = gyro[i]
        angle, drift, p00, p01, p11, y, s = _step(angle, drift, p00, p01, p11, gyro_prev, g, incl[i],
                                                  dt, inv_T, drift_target, q_angle, q_drift, r, use_prev)
        gyro_prev = g
        angle_out[i] = angle
        drift_out[i] = drift
        if full:
            rate_out[i] = g - drift
            p00_out[i] = p00
            p11_out[i] = p11
            innov_out[i] = y
            s_out[i] = s
    state[0], state[1], state[2], state[3], state[4] = angle, drift, p00, p01, p11
    state[5], state[6] = gyro_prev, t_prev
    return -1


#: the batch loop as machine code a `filter` run loads without importing numba (estimators/native.py)
BATCH_KERNEL = NativeKernel("kalman_run", run_kernel, "i8 p b1 p p p f8 f8 f8 f8 f8 b1 b1 p p p p p p p",
                             [__file__], prepare=_bind_steps)
_OUT_FIELDS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")


def _build_record_kernel():
    """A batch loop that also records each step's prior (predicted) state and covariance
    and the posterior P01, for the Rauch-Tung-Striebel smoother. It calls the same
    :func:`kalman_step` twice per sample: once with no reading (the prediction), then
    with dt = 0 (an exact identity prediction in IEEE arithmetic) and the reading, so
    its posterior is the batch ``run``'s to the bit."""
    import numba

    _bind_steps()

    @numba.njit(cache=True)
    def record_kernel(t, gyro, incl, state, inv_T, drift_target, q_angle, q_drift, r, use_prev, post, prior):
        angle, drift, p00, p01, p11 = state[0], state[1], state[2], state[3], state[4]
        gyro_prev, t_prev = state[5], state[6]
        for i in range(t.shape[0]):
            dt, t_prev, ok = _step_dt(t[i], t_prev, False)
            if not ok:
                return i
            g = gyro[i]
            angle, drift, p00, p01, p11, y, s = _step(angle, drift, p00, p01, p11, gyro_prev, g, _NAN,
                                                     dt, inv_T, drift_target, q_angle, q_drift, r, use_prev)
            prior[i, 0], prior[i, 1], prior[i, 2], prior[i, 3], prior[i, 4] = angle, drift, p00, p01, p11
            angle, drift, p00, p01, p11, y, s = _step(angle, drift, p00, p01, p11, gyro_prev, g, incl[i],
                                                     0.0, inv_T, drift_target, q_angle, q_drift, r, use_prev)
            gyro_prev = g
            post[i, 0], post[i, 1], post[i, 2], post[i, 3], post[i, 4] = angle, drift, p00, p01, p11
            post[i, 5], post[i, 6] = y, s
        state[0], state[1], state[2], state[3], state[4] = angle, drift, p00, p01, p11
        state[5], state[6] = gyro_prev, t_prev
        return -1

    return record_kernel


_record_kernel = None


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


class TiltKalman(Estimator):
    """The paper's Kalman filter (Gao et al. 2010, eq. (5)-(7)) for one tilt axis.

    >>> kf = TiltKalman(KalmanParams(q_angle=0.001, q_drift=0.003, r=0.03))
    >>> e = kf.update(gyro=1.2, incl=0.4, dt=0.02)       # streaming, in a control loop
    >>> est = TiltKalman().run(t, gyro, incl)            # batch, a whole log  # doctest: +SKIP

    ``params`` may also be given as keyword arguments: ``TiltKalman(r=0.05)``.
    The state is exposed (``angle``, ``drift``, ``P``) so a user can see what it did.
    """

    name = "kalman"

    def __init__(self, params: KalmanParams | None = None, **kwargs):
        super().__init__()
        if params is None:
            params = KalmanParams(**kwargs)
        elif kwargs:
            params = params.replace(**kwargs)
        self.params = params
        for msg in params.ignored_sensors():
            warnings.warn(msg, TiltfusionWarning, stacklevel=2)
        p = params
        self._inv_T = 0.0 if math.isinf(p.drift_T_s) else 1.0 / p.drift_T_s
        self._target = p.drift_c1_dps + p.drift_c2_dps
        self._use_prev = p.gyro_timing == "previous"
        self.reset()

    def reset(self) -> None:
        """Back to the initial state and covariance."""
        super().reset()
        p = self.params
        make = _STREAM_FACTORIES[(self._inv_T != 0.0, self._use_prev)]
        # the streaming step is a closure over the state: no attribute look-ups per sample
        self.update, self._get_state, self._set_state = make(
            p.angle0_deg, p.drift0_dps, p.p0_angle, 0.0, p.p0_drift, 0.0,
            self._inv_T, self._target, p.q_angle, p.q_drift, p.r)

    @property
    def angle(self) -> float:
        """Current angle estimate [deg]."""
        return self._get_state()[0]

    @property
    def drift(self) -> float:
        """Current drift estimate [deg/s]."""
        return self._get_state()[1]

    @property
    def P(self) -> np.ndarray:
        """Current 2x2 state covariance [[deg^2, deg^2/s], [deg^2/s, (deg/s)^2]]."""
        _, _, p00, p01, p11, _ = self._get_state()
        return np.array([[p00, p01], [p01, p11]])

    def update(self, gyro: float, incl: float | None, dt: float) -> Estimate:  # replaced in reset()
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
        n = len(t)
        derived = (out.rate, out.angle_var, out.drift_var, out.innovation, out.innovation_var)
        full = derived[0].strides != (0,)  # a fresh run's stride-0 sink: derived on demand
        for a in (t, gyro, incl, out.angle, out.drift) + (derived if full else ()):
            if not (a.dtype == np.float64 and a.shape == (n,) and a.flags.c_contiguous):  # pointers below
                raise AssertionError("the batch loop takes contiguous float64 arrays of one length")
        if not (state.dtype == np.float64 and state.shape == (7,)):
            raise AssertionError("the batch loop's state is 7 float64")
        return BATCH_KERNEL(n, t.ctypes.data, steps_given, gyro.ctypes.data, incl.ctypes.data, state.ctypes.data,
                             self._inv_T, self._target, p.q_angle, p.q_drift, p.r, self._use_prev, full,
                             out.angle.ctypes.data, derived[0].ctypes.data, out.drift.ctypes.data,
                             *(a.ctypes.data for a in derived[1:]))

    def run_record(self, t, gyro, incl) -> FilterRecord:
        """Like :meth:`run` from a fresh filter (it resets first), recording priors and
        posteriors for a smoother (see :mod:`tiltfusion.estimators.rts`)."""
        global _record_kernel
        if _record_kernel is None:
            _record_kernel = _build_record_kernel()
        self.reset()
        t = np.ascontiguousarray(t, dtype=float)
        gyro = np.ascontiguousarray(gyro, dtype=float)
        incl = np.ascontiguousarray(incl, dtype=float)
        _check_lengths(t, gyro, incl)
        n = len(t)
        post, prior = np.empty((n, 7)), np.empty((n, 5))
        state = np.array(self._get_state() + (_NAN,), dtype=float)
        p = self.params
        bad = _record_kernel(t, gyro, incl, state, self._inv_T, self._target, p.q_angle, p.q_drift, p.r,
                             self._use_prev, post, prior)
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
