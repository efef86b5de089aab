"""The model-matched filter: the tuner's identified sensor-error model run as the filter.

The [angle, drift] filter of the paper is optimal only where the inclinometer's error is
white and without lag. :mod:`tiltfusion.tuning` identifies a richer model (state angle,
drift, lagged indicated angle, correlated inclinometer noise; sine or linear law); run as
an extended Kalman filter, that model *is* the optimal causal estimator under it. Three
extensions make it hold on the sensors users have (docs/tuning.md, "The model-matched
filter"):

* **a clipping gyro**: a sample at the gyro's range is a bound, not a value. The true rate
  is beyond it by an unknown excess, modelled as half-normal with scale
  ``clip_rate_std_dps`` and the same over one clipping episode (so its integral grows
  like the episode's length): the step adds its mean to the angle and its variance to
  the angle's, and the inclinometer pulls the estimate back.
* **an accelerometer on a moving body**: its tilt reads the motion too. At a lever arm L
  from the centre of rotation the tangential acceleration L*alpha and the centripetal
  L*omega^2 add to the specific force: it reads atan2(g sin(angle) + L alpha,
  g cos(angle) + L omega^2); omega comes from the gyro, alpha from its differences.
  ``lever_arm_m`` (identified by likelihood) puts that term into the measurement.
* **vibration**: a body in motion shakes its accelerometer; ``motion_var`` adds a white
  measurement variance that grows with the squared gyro rate.
* **a robust update**: what is left can be heavy-tailed. With ``robust_k`` finite, a
  normalised innovation |y|/sqrt(s) > k gets the Huber weight k sqrt(s)/|y|, applied as
  an inflated innovation variance s |y| / (k sqrt(s)). The correction is then bounded by
  k sigma per reading but never zero, so unlike a chi-square gate it cannot lock the
  filter out: a filter far off is pulled back k sigma per reading until it is inside.

One core: the step is written once, as the two plain functions of :mod:`.matched_step`
(the prediction and the update, with the structure of F); numba compiles them into the
batch loop of ``run`` (and the recording loop of the smoother), ``update`` runs them inlined
into one closure by the rewriter (:mod:`.rewrite`; the same bits), and ``export-c`` translates
their bodies to C99
(:mod:`tiltfusion.export.codegen`). :class:`tiltfusion.reference.ReferenceMatchedFilter`
is the same model as dense textbook matrices; the tests hold every path equal to it.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..errors import ParameterError
from ..geometry import GRAVITY_MPS2
from .base import ClosureFilter, Estimate, Estimates, Estimator, _check_lengths, check_fields, closure_state
from .kalman import FilterRecord
from .matched_step import ADAPT_MAX, ADAPT_MIN, HALF_NORMAL_MEAN  # noqa: F401  (the step's, re-exported)
from .matched_step import CONSTS, F_ENTRIES, STATE, matched_predict, matched_update
from .rewrite import compile_for_numba, specialize

__all__ = ["MatchedParams", "MatchedFilter", "G0"]

_NAN = float("nan")
#: standard gravity [m/s^2] (the lever-arm term's scale)
G0 = GRAVITY_MPS2


@dataclass(frozen=True)
class MatchedParams:
    """The model-matched filter: the identified sensor-error model and its extensions.

    q_angle:          gyro white-noise density integrated into the angle [deg^2/s]
    q_drift:          random-walk density of the drift [(deg/s)^2/s]
    incl_var:         variance of the (correlated) inclinometer noise [deg^2]
    incl_corr_s:      correlation time of that noise [s]; 0: white
    incl_lag_s:       first-order lag of the inclinometer [s]; 0: none
    drift_T_s, drift_target_dps: first-order drift (T [s], C1 + C2 [deg/s]); T = inf: random walk
    sine_law:         the inclinometer indicates degrees(sin(angle))
    quant_var:        white measurement variance (quantisation) [deg^2]
    gyro_range_dps:   the gyro's range: a sample at or beyond it is clipped [deg/s]; inf: never
    clip_rate_std_dps: scale of the true rate's excess over the range while clipped [deg/s]
    lever_arm_m:      distance of an accelerometer inclinometer from the centre of rotation [m]; 0: none
    motion_var:       white measurement variance per squared gyro rate [deg^2/(deg/s)^2]: the
                      vibration of a body in motion; 0: none
    robust_k:         Huber threshold in innovation sigmas; inf: the plain Gaussian update
    held_readings:    the log holds a slower inclinometer's readings between its samples: a
                      reading equal to the one before is no new measurement
    adapt_rate:       adaptive disturbance: after each reading the inclinometer noise's driving
                      variance is scaled by exp(adapt_rate (u^2 - 1)), u the normalised
                      innovation (kept in [ADAPT_MIN, ADAPT_MAX]), so the filter's variance
                      follows bursts of motion and their stops; 0: off
    angle0_deg, drift0_dps, p0_angle, p0_drift: initial state [deg], [deg/s] and variances
    """

    q_angle: float
    q_drift: float
    incl_var: float
    incl_corr_s: float = 0.0
    incl_lag_s: float = 0.0
    drift_T_s: float = math.inf
    drift_target_dps: float = 0.0
    sine_law: bool = False
    quant_var: float = 1e-6
    gyro_range_dps: float = math.inf
    clip_rate_std_dps: float = 0.0
    lever_arm_m: float = 0.0
    motion_var: float = 0.0
    robust_k: float = math.inf
    held_readings: bool = False
    adapt_rate: float = 0.0
    angle0_deg: float = 0.0
    drift0_dps: float = 0.0
    p0_angle: float = 100.0
    p0_drift: float = 25.0

    def __post_init__(self):
        check_fields(self, flags=("sine_law", "held_readings"),
                     nonnegative=("q_angle", "q_drift", "incl_corr_s", "incl_lag_s", "quant_var", "clip_rate_std_dps",
                                  "lever_arm_m", "motion_var", "adapt_rate", "p0_angle", "p0_drift"))
        if not (math.isfinite(self.incl_var) and self.incl_var > 0):
            raise ParameterError(f"incl_var must be a finite number > 0 [deg^2], got {self.incl_var!r}")
        if not self.drift_T_s > 0:
            raise ParameterError(f"drift_T_s must be > 0 (inf for a random-walk drift), got {self.drift_T_s!r}")
        if not self.gyro_range_dps > 0:
            raise ParameterError(f"gyro_range_dps must be > 0 (inf: no clipping), got {self.gyro_range_dps!r}")
        if not self.robust_k > 0:
            raise ParameterError(f"robust_k must be > 0 (inf: no robust weight), got {self.robust_k!r}")
        for name in ("drift_target_dps", "angle0_deg", "drift0_dps"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(f"{name} must be finite, got {getattr(self, name)!r}")

    @classmethod
    def from_model(cls, model, **changes) -> "MatchedParams":
        """From a :class:`~tiltfusion.tuning.selftune.NoiseModel` (the identified model)."""
        keys = ("q_angle", "q_drift", "incl_var", "incl_corr_s", "incl_lag_s", "drift_T_s", "drift_target_dps",
                "sine_law", "quant_var")
        return cls(**{k: getattr(model, k) for k in keys}, **changes)

    def replace(self, **changes) -> "MatchedParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)

    def features(self) -> list[str]:
        """The model's optional parts that are on, in words (the `filter` summary and the
        exported C's comment both list them)."""
        out = []
        if math.isfinite(self.gyro_range_dps):
            out.append(f"gyro clips at {self.gyro_range_dps:.4g} deg/s")
        if self.lever_arm_m > 0:
            out.append(f"lever arm {self.lever_arm_m:.3g} m")
        if math.isfinite(self.robust_k):
            out.append(f"Huber k={self.robust_k:g}")
        if self.held_readings:
            out.append("held readings")
        return out

    def constants(self) -> tuple:
        """The step's constants, in the order of ``matched_step.CONSTS``."""
        inv = lambda x: math.inf if x == 0 else 1.0 / x  # noqa: E731  (0 lag / correlation time: instant)
        return (self.q_angle, self.q_drift, self.incl_var, inv(self.incl_corr_s), inv(self.incl_lag_s),
                0.0 if math.isinf(self.drift_T_s) else 1.0 / self.drift_T_s, self.drift_target_dps,
                1.0 if self.sine_law else 0.0, self.quant_var, self.gyro_range_dps,
                self.clip_rate_std_dps, self.lever_arm_m / G0, self.motion_var, self.robust_k,
                1.0 if self.held_readings else 0.0, self.adapt_rate)

    def initial_state(self) -> tuple:
        p0 = self.p0_angle
        # the lagged reading starts with the angle (fully correlated), the noise stationary
        return (self.angle0_deg, self.drift0_dps, self.angle0_deg, 0.0, 0.0, 0.0, _NAN, 1.0,
                p0 + 1e-6, 0.0, p0, 0.0, self.p0_drift, 0.0, 0.0, p0, 0.0, self.incl_var)


_CONSTS = CONSTS
_STATE = STATE
_N_STATE = len(_STATE)
_PAIRS = [(i, j) for i in range(4) for j in range(i, 4)]
_P = tuple(f"p{i}{j}" for i, j in _PAIRS)
_I_P00, _I_P11 = _STATE.index("p00"), _STATE.index("p11")


def make_update(th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33,
                qa, qd, var, inv_tc, inv_lag, inv_T, target, sine, quant, grange, clip_std, kl, mv, rk, hold, ad):
    """The streaming step over the state (``matched_step.STATE``) with the constants
    (``CONSTS``): ``update`` and the state's getter and setter, closures over the state. It runs
    as written (calling the step functions); :func:`_stream_update` inlines them."""
    def update(gyro, incl, dt):
        nonlocal th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33
        if incl is None:
            incl = _NAN
        if not dt >= 0.0:
            raise ParameterError(f"dt must be >= 0 [s], got {dt!r}")
        (th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33), \
            (alpha, f01, f11, f20, f21, f22, f33) = matched_predict(
                th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33, gyro, dt,
                qa, qd, var, inv_tc, inv_lag, inv_T, target, sine, quant, grange, clip_std, kl, mv, rk, hold, ad)
        (th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33), (y, s, s0) = matched_update(
            th, b, li, n, gp, nc, zp, w, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33, alpha, gyro, incl,
            qa, qd, var, inv_tc, inv_lag, inv_T, target, sine, quant, grange, clip_std, kl, mv, rk, hold, ad)
        return _new(Estimate, (th, gyro - b, b, p00, p11, y, s))

    return closure_state(update, *STATE)


_new = tuple.__new__  # an Estimate from one tuple: no NamedTuple.__new__ call per sample
_STREAM: dict[tuple, object] = {}


def _stream_update(state: tuple, consts: tuple) -> tuple:
    """``make_update(*state, *consts)`` as it runs: specialised (estimators/rewrite.py), the two
    step functions inlined (no calls of 36 arguments, no tuples per sample) and the flags of the
    model's optional parts folded where they are off (the sine law and held readings either way,
    the lever arm and the adaptive variance when 0): at most 16 variants, made once each."""
    given = dict(zip(STATE + CONSTS, state + consts))
    folded = {k: float(given[k]) for k in ("sine", "hold")}
    folded.update({k: 0.0 for k in ("kl", "ad") if given[k] == 0.0})
    inline = {"matched_predict": matched_predict, "matched_update": matched_update}
    key = (tuple(sorted(folded.items())), *inline.values())
    if key not in _STREAM:
        if tuple(inspect.signature(make_update).parameters) != STATE + CONSTS:
            raise AssertionError("make_update must take matched_step.STATE, then CONSTS")
        _STREAM[key] = specialize(make_update, folded, inline=inline)
    return _STREAM[key](**{k: v for k, v in given.items() if k not in folded})


# the step functions compiled by numba, set by _kernel() before the loop is compiled (module
# globals, not closure cells: a closure over dispatchers would miss numba's on-disk cache)
_jit_predict = _jit_update = _jit_next_dt = None


def _loop(t, gyro_arr, incl_arr, st, c, io, burn, record, angle_out, rate_out, drift_out, p00_out, p11_out, y_out,
          s_out, state_out, rec_x, rec_f):
    """The batch loop over the step functions (numba compiles it). ``record`` also writes
    each step's prior and posterior state (rec_x) and its step and F entries (rec_f), for the
    smoother. The log-likelihood of the innovations (their nominal variance, after ``burn``
    readings) goes to ``io[1]``, the last time stamp to ``io[0]``. Returns -1, or the index
    of the first time stamp that does not increase."""
    t_prev = io[0]
    nll = 0.0
    seen = 0
    rk = c[13]
    for i in range(t.shape[0]):
        dt, t_prev, ok = _jit_next_dt(t[i], t_prev, False)
        if not ok:
            io[1] = nll
            return i
        gyro = gyro_arr[i]
        incl = incl_arr[i]
        x, f = _jit_predict(*st, gyro, dt, *c)
        if record:
            for j in range(_N_STATE):
                rec_x[i, 0, j] = x[j]
            rec_f[i, 0] = dt
            for j in range(_N_F):
                rec_f[i, j + 1] = f[j + 1]
        st, o = _jit_update(*x, f[0], gyro, incl, *c)
        if record:
            for j in range(_N_STATE):
                rec_x[i, 1, j] = st[j]
        y, s, s0 = o
        if y == y:  # a reading was used (a held one is not)
            seen += 1
            if seen > burn:
                # Gaussian, or with the Huber update Huber's density (its tails are exponential)
                u = y * y / s0
                if u > rk * rk:
                    nll += 0.5 * math.log(2.0 * math.pi * s0) + rk * math.sqrt(u) - 0.5 * rk * rk
                else:
                    nll += 0.5 * (math.log(2.0 * math.pi * s0) + u)
        angle_out[i] = st[0]
        rate_out[i] = gyro - st[1]
        drift_out[i] = st[1]
        p00_out[i] = st[_I_P00]
        p11_out[i] = st[_I_P11]
        y_out[i] = y
        s_out[i] = s
    for j in range(_N_STATE):
        state_out[j] = st[j]
    io[0] = t_prev
    io[1] = nll
    return -1


_N_F = len(F_ENTRIES)
_KERNEL = None


def _kernel():
    """The numba batch loop (compiled on first use, cached on disk)."""
    global _KERNEL, _jit_predict, _jit_update, _jit_next_dt
    if _KERNEL is None:
        import numba

        from .kalman import next_dt

        _jit_predict = numba.njit(cache=True)(matched_predict)  # numba's own inliner takes no *args; LLVM inlines
        _jit_update = numba.njit(cache=True)(matched_update)
        _jit_next_dt = numba.njit(cache=True, inline="always")(next_dt)
        # the loop's cache entry holds the step's code: named by its hash (rewrite.compile_for_numba)
        loop = compile_for_numba(_loop, depends=(matched_predict, matched_update, next_dt))
        _KERNEL = numba.njit(cache=True, error_model="numpy")(loop)
    return _KERNEL


def looks_held(incl) -> bool:
    """Whether the log holds its inclinometer between samples (an accelerometer's tilt at
    25 Hz in a 100-Hz log): most readings repeat the one before and the changes come at
    a regular spacing, not the chance repeats of a quantised sensor at rest. A repeated
    value is then no new measurement; counting it as one would treat one error as
    several independent ones (``MatchedParams.held_readings``)."""
    z = np.asarray(incl, dtype=float)
    ok = np.isfinite(z)
    z = z[ok]
    if len(z) < 20:
        return False
    change = np.flatnonzero(z[1:] != z[:-1]) + 1
    if len(change) < 10 or len(change) > 0.7 * len(z):
        return False
    gaps = np.diff(change)
    mode = np.bincount(gaps).argmax()
    return bool(mode >= 2 and np.mean(np.abs(gaps - mode) <= 1) > 0.8)


class MatchedFilter(ClosureFilter, Estimator):
    """The model-matched filter (module doc) for one tilt axis.

    >>> f = MatchedFilter(MatchedParams(q_angle=1e-3, q_drift=1e-6, incl_var=0.01, incl_lag_s=0.1))
    >>> e = f.update(gyro=1.2, incl=0.4, dt=0.02)       # streaming
    >>> est = MatchedFilter(p).run(t, gyro, incl)       # batch, bit-equal  # doctest: +SKIP
    >>> est = MatchedFilter(p).smooth(t, gyro, incl)    # RTS on the same model  # doctest: +SKIP
    """

    name = "matched"
    params_class = MatchedParams

    def _configure(self) -> None:
        self._consts = self.params.constants()
        self.nll = math.nan

    def _bind(self) -> tuple:
        return _stream_update(self.params.initial_state(), self._consts)

    def update(self, gyro: float, incl: float | None, dt: float) -> Estimate:  # replaced in reset()
        """Advance by ``dt`` [s] with a gyro [deg/s] and an inclinometer reading [deg]
        (None or nan: none). ``dt = 0``: an update only (the first sample)."""
        raise AssertionError("reset() binds the streaming step")  # pragma: no cover

    @property
    def P(self) -> np.ndarray:
        """The 4x4 covariance of [angle, drift, lagged reading, inclinometer noise]."""
        return _full(np.array([self._get_state()[_N_STATE - len(_P):]]))[0]

    def run(self, t, gyro, incl, out: Estimates | None = None, burn: int = 3) -> Estimates:
        """Filter a log (time stamps [s], gyro [deg/s], inclinometer [deg], nan where
        missing), continuing from the current state. ``self.nll`` is then the negative
        log-likelihood of the innovations after the first ``burn`` readings."""
        t, gyro, incl = self._inputs(t, gyro, incl)
        n = len(t)
        if out is None:
            out = Estimates(t, *(np.empty(n) for _ in range(7)))
        else:
            if len(out) != n:
                raise ParameterError(f"out has {len(out)} rows, the input {n}")
            out.t = t
        self._batch(t, gyro, incl, out, None, burn)
        return out

    def _inputs(self, t, gyro, incl):
        t = np.ascontiguousarray(t, dtype=float)
        gyro = np.ascontiguousarray(gyro, dtype=float)
        incl = np.ascontiguousarray(incl, dtype=float)
        _check_lengths(t, gyro, incl)
        return t, gyro, incl

    def _batch(self, t, gyro, incl, out, rec, burn) -> None:
        io = np.array([_NAN if self._t_prev is None else self._t_prev, 0.0])
        state = np.empty(_N_STATE)
        rec_x, rec_f = rec if rec is not None else (np.empty((1, 2, _N_STATE)), np.empty((1, 1 + len(F_ENTRIES))))
        bad = _kernel()(t, gyro, incl, tuple(self._get_state()), tuple(self._consts), io, burn, rec is not None,
                                       out.angle, out.rate, out.drift, out.angle_var, out.drift_var,
                                       out.innovation, out.innovation_var, state, rec_x, rec_f)
        if bad >= 0:
            before = t[bad - 1] if bad else self._t_prev
            raise ParameterError(f"time stamps must increase: t[{bad}] = {t[bad]!r} after {before!r}")
        self._set_state(tuple(float(v) for v in state))
        self.nll = float(io[1])
        if len(t):
            self._t_prev = float(t[-1])

    def run_record(self, t, gyro, incl) -> tuple[Estimates, FilterRecord, np.ndarray]:
        """From a fresh filter (it resets first): the estimates, the priors and posteriors
        (``FilterRecord`` with 4 states and the 10 covariance entries p00, p01, ...) and
        each step's transition (n, 4, 4), for the smoother."""
        self.reset()
        t, gyro, incl = self._inputs(t, gyro, incl)
        n = len(t)
        out = Estimates(t, *(np.empty(n) for _ in range(7)))
        rec_x, rec_f = np.empty((n, 2, _N_STATE)), np.empty((n, 1 + len(F_ENTRIES)))
        self._batch(t, gyro, incl, out, (rec_x, rec_f), 3)
        cols = [0, 1, 2, 3] + [_STATE.index(name) for name in _P]
        return out, FilterRecord(prior=rec_x[:, 0, cols], posterior=rec_x[:, 1, cols], dt=rec_f[:, 0].copy()), \
            transition_matrices(rec_f[:, 1:])

    def smooth(self, t, gyro, incl) -> Estimates:
        """Offline: this filter forwards from a fresh state and the Rauch-Tung-Striebel pass
        backwards on the same model; ``innovation`` is the forward filter's."""
        from .rts import rts_backward

        est, rec, F = self.run_record(t, gyro, incl)
        xs, Ps = rts_backward(rec.posterior[:, :4], _full(rec.posterior[:, 4:]), rec.prior[:, :4],
                              _full(rec.prior[:, 4:]), F)
        return Estimates(est.t, xs[:, 0].copy(), np.asarray(gyro, dtype=float) - xs[:, 1], xs[:, 1].copy(),
                         Ps[:, 0, 0].copy(), Ps[:, 1, 1].copy(), est.innovation, est.innovation_var)


def _full(cols: np.ndarray) -> np.ndarray:
    """(n, 10) upper-triangle entries -> (n, 4, 4) covariances."""
    P = np.empty((len(cols), 4, 4))
    for k, (i, j) in enumerate(_PAIRS):
        P[:, i, j] = cols[:, k]
        P[:, j, i] = cols[:, k]
    return P


def transition_matrices(entries: np.ndarray) -> np.ndarray:
    """(n, 6) F entries as :func:`~.matched_step.matched_predict` returns them (after alpha)
    -> (n, 4, 4) transitions, placed by :data:`~.matched_step.F_ENTRIES`."""
    F = np.zeros((len(entries), 4, 4))
    F[:, 0, 0] = 1.0
    for k, (i, j) in enumerate(F_ENTRIES.values()):
        F[:, i, j] = entries[:, k]
    return F
