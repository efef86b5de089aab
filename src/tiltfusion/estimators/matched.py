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
  g cos(angle) + L omega^2); omega comes from the gyro, alpha from its differences. ``lever_arm_m`` (identified by likelihood) puts that term
  into the measurement.
* **vibration**: a body in motion shakes its accelerometer; ``motion_var`` adds a white
  measurement variance that grows with the squared gyro rate.
* **a robust update**: what is left can be heavy-tailed. With ``robust_k`` finite, a
  normalised innovation |y|/sqrt(s) > k gets the Huber weight k sqrt(s)/|y|, applied as
  an inflated innovation variance s |y| / (k sqrt(s)). The correction is then bounded by
  k sigma per reading but never zero, so unlike a chi-square gate it cannot lock the
  filter out: a filter far off is pulled back k sigma per reading until it is inside.

One core, as for :class:`~tiltfusion.estimators.kalman.TiltKalman`: the step is written
once as scalar source text (``_STEP``), compiled by numba for ``run`` (and the recording
loop of the smoother), run as a closure for ``update`` (the same bits), and translated to
C99 for ``export-c`` (:mod:`tiltfusion.c_codegen`).
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..errors import ParameterError
from .base import Estimate, Estimates, Estimator, _check_lengths
from .kalman import FilterRecord

__all__ = ["MatchedParams", "MatchedFilter", "G0"]

_NAN = float("nan")
_D2R = math.pi / 180.0
_R2D = 180.0 / math.pi
#: standard gravity [m/s^2] (the lever-arm term's scale)
G0 = 9.80665
#: mean of a half-normal variable of scale 1
HALF_NORMAL_MEAN = math.sqrt(2.0 / math.pi)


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
    angle0_deg: float = 0.0
    drift0_dps: float = 0.0
    p0_angle: float = 100.0
    p0_drift: float = 25.0

    def __post_init__(self):
        for name, v in asdict(self).items():
            if name in ("sine_law", "held_readings"):
                if not isinstance(v, bool):
                    raise ParameterError(f"{name} must be true or false, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ParameterError(f"{name} must be a number, got {v!r}")
        for name in ("q_angle", "q_drift", "incl_corr_s", "incl_lag_s", "quant_var", "clip_rate_std_dps",
                     "lever_arm_m", "motion_var", "p0_angle", "p0_drift"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be a finite number >= 0, got {v!r}")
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
        """From a :class:`~tiltfusion.tuning.NoiseModel` (the identified model)."""
        keys = ("q_angle", "q_drift", "incl_var", "incl_corr_s", "incl_lag_s", "drift_T_s", "drift_target_dps",
                "sine_law", "quant_var")
        return cls(**{k: getattr(model, k) for k in keys}, **changes)

    def replace(self, **changes) -> "MatchedParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)

    def constants(self) -> tuple:
        """The step's constants, in the order of ``_CONSTS``."""
        inv = lambda x: math.inf if x == 0 else 1.0 / x  # noqa: E731  (0 lag / correlation time: instant)
        return (self.q_angle, self.q_drift, self.incl_var, inv(self.incl_corr_s), inv(self.incl_lag_s),
                0.0 if math.isinf(self.drift_T_s) else 1.0 / self.drift_T_s, self.drift_target_dps,
                1.0 if self.sine_law else 0.0, self.quant_var, self.gyro_range_dps,
                self.clip_rate_std_dps, self.lever_arm_m / G0, self.motion_var, self.robust_k,
                1.0 if self.held_readings else 0.0)

    def initial_state(self) -> tuple:
        p0 = self.p0_angle
        # the lagged reading starts with the angle (fully correlated), the noise stationary
        return (self.angle0_deg, self.drift0_dps, self.angle0_deg, 0.0, 0.0, 0.0, _NAN,
                p0 + 1e-6, 0.0, p0, 0.0, self.p0_drift, 0.0, 0.0, p0, 0.0, self.incl_var)


_CONSTS = ("qa", "qd", "var", "inv_tc", "inv_lag", "inv_T", "target", "sine", "quant", "grange", "clip_std",
           "kl", "mv", "rk", "hold")
_PAIRS = [(i, j) for i in range(4) for j in range(i, 4)]
_P = tuple(f"p{i}{j}" for i, j in _PAIRS)
# th angle, b drift, l lagged indicated angle, n correlated noise, gp the previous gyro
# sample, nc the length of the current clipping episode (samples), zp the last reading
_STATE = ("th", "b", "l", "n", "gp", "nc", "zp") + _P
_N_STATE = len(_STATE)
_F_OUT = ("dt", "a", "f20", "f21", "f22", "rho")  # a step's transition, for the smoother


def _p(i: int, j: int) -> str:
    return f"p{min(i, j)}{max(i, j)}"


def _covariance_code() -> str:
    """P <- F P F' + Qd for the sparse F of one step (entries named as in ``_F_OUT``)."""
    f = {0: {0: "1", 1: "mdt"}, 1: {1: "a"}, 2: {0: "f20", 1: "f21", 2: "f22"}, 3: {3: "rho"}}
    term = lambda c, x: x if c == "1" else f"{c} * {x}"  # noqa: E731
    lines = ["mdt = -dt"]
    A = {}
    for i in range(4):
        for j in range(4):
            A[i, j] = f"a{i}{j}"
            lines.append(f"a{i}{j} = " + " + ".join(term(c, _p(k, j)) for k, c in f[i].items()))
    q = {(0, 0): "q0", (0, 2): "q02", (1, 1): "qd * dt", (2, 2): "q22", (3, 3): "q33"}
    for i, j in _PAIRS:
        terms = [term(c, A[i, k]) for k, c in f[j].items()]
        if (i, j) in q:
            terms.append(q[i, j])
        lines.append(f"n{i}{j} = " + " + ".join(terms))
    lines += [f"p{i}{j} = n{i}{j}" for i, j in _PAIRS]
    return "\n".join(lines)


def _update_code() -> str:
    """The scalar measurement with H = [h0, 0, 1, 1]: ph = P H', s = H P H' + quant."""
    lines = [f"ph{i} = h0 * {_p(i, 0)} + {_p(i, 2)} + {_p(i, 3)}" for i in range(4)]
    lines += ["s = h0 * ph0 + ph2 + ph3 + (quant + mv * gyro * gyro)"]
    return "\n".join(lines)


def _posterior_code() -> str:
    lines = [f"k{i} = ph{i} / s" for i in range(4)]
    lines += ["th = th + k0 * y", "b = b + k1 * y", "l = l + k2 * y", "n = n + k3 * y"]
    lines += [f"p{i}{j} = p{i}{j} - k{i} * ph{j}" for i, j in _PAIRS]
    return "\n".join(lines)


# One step. dt = 0 (the first sample of a fresh filter) is an update only.
_STEP = """\
alpha = 0.0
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
    # identification's): l = al l + (1 - cl) S(angle) + (cl - al) S(previous angle)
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
    l = al * l + (1.0 - cl) * ind + (cl - al) * ind0
    n = rho * n
    gc = (1.0 - cl) * c
    f20 = gc + (cl - al) * c0
    f21 = -(gc * dt)
    f22 = al
    q02 = gc * q0
    q22 = gc * q02 + 1e-9 * dt  # keeps Pp invertible for the smoother at lag 0
    q33 = var * (1.0 - rho * rho)
{covariance}
else:
    a = 1.0
    f20 = 0.0
    f21 = 0.0
    f22 = 1.0
    rho = 1.0
gp = gyro
{record_prior}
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
    y = incl - l - n - e
{update}
    s0 = s
    if y * y > rk * rk * s:
        # Huber: weight k sqrt(s)/|y| as an inflated variance; never zero, so never locked out
        s = s * sqrt(y * y / s) / rk
{posterior}
"""


def _indent(code: str, n: int) -> str:
    return textwrap.indent(code, " " * (4 * n))


def _step(record_prior: str = "") -> str:
    return _STEP.format(covariance=_indent(_covariance_code(), 1), update=_indent(_update_code(), 1),
                        posterior=_indent(_posterior_code(), 1), record_prior=record_prior)


_STREAM_FACTORY = """
def make_update({state}, {consts}):
    def update(gyro, incl, dt):
        nonlocal {state}
        if incl is None:
            incl = NAN
        if not dt >= 0.0:
            raise ParameterError(f"dt must be >= 0 [s], got {{dt!r}}")
{body}
        return new_estimate(Estimate, (th, gyro - b, b, p00, p11, y, s))

    def get_state():
        return ({state},)

    def set_state(st):
        nonlocal {state}
        ({state},) = st

    return update, get_state, set_state
"""

# The batch loop: state in locals, loaded from and stored back to an array; the
# log-likelihood of the innovations (their nominal variance, after ``burn`` readings)
_KERNEL = """
def {name}(t, gyro_arr, incl_arr, state, {consts}, burn, angle_out, rate_out, drift_out, p00_out, p11_out, y_out,
           s_out, {rec_args}):
    {state_tuple} = {state_load}
    t_prev = state[{n_state}]
    nll = 0.0
    seen = 0
    for i in range(t.shape[0]):
        dt, t_prev, ok = next_dt(t[i], t_prev, False)
        if not ok:
            state[{n_state} + 1] = nll
            return i
        gyro = gyro_arr[i]
        incl = incl_arr[i]
{body}
        if incl == incl:
            seen += 1
            if seen > burn:
                # Gaussian, or with the Huber update Huber's density (its tails are exponential)
                u = y * y / s0
                if u > rk * rk:
                    nll += 0.5 * log(2.0 * PI * s0) + rk * sqrt(u) - 0.5 * rk * rk
                else:
                    nll += 0.5 * (log(2.0 * PI * s0) + u)
        angle_out[i] = th
        rate_out[i] = gyro - b
        drift_out[i] = b
        p00_out[i] = p00
        p11_out[i] = p11
        y_out[i] = y
        s_out[i] = s
{record_post}
    {state_store} = {state_tuple}
    state[{n_state}] = t_prev
    state[{n_state} + 1] = nll
    return -1
"""
_RECORD_PRIOR = "\n".join(
    [f"rec_xp[i, {k}] = {v}" for k, v in enumerate(("th", "b", "l", "n"))]
    + [f"rec_pp[i, {k}] = {name}" for k, name in enumerate(_P)]
    + ["rec_f[i, 0] = dt", "rec_f[i, 1] = a", "rec_f[i, 2] = f20", "rec_f[i, 3] = f21", "rec_f[i, 4] = f22",
       "rec_f[i, 5] = rho"])
_RECORD_POST = "\n".join([f"rec_xf[i, {k}] = {v}" for k, v in enumerate(("th", "b", "l", "n"))]
                         + [f"rec_pf[i, {k}] = {name}" for k, name in enumerate(_P)])


def _namespace() -> dict:
    from .kalman import next_dt

    return {"sqrt": math.sqrt, "atan2": math.atan2, "sin": math.sin, "cos": math.cos, "exp": math.exp, "log": math.log,
            "NAN": _NAN, "PI": math.pi, "D2R": _D2R, "R2D": _R2D, "HNM": HALF_NORMAL_MEAN, "Estimate": Estimate,
            "new_estimate": tuple.__new__, "ParameterError": ParameterError, "next_dt": next_dt}


def _compile(src: str, name: str):
    ns = _namespace()
    try:  # compiled under this file's name so that numba's on-disk cache can locate it
        code = compile(src, __file__, "exec")
    except SyntaxError as e:  # pragma: no cover - a bug in the generator: show the generated line
        raise SyntaxError(f"generated {name}, line {e.lineno}: {src.splitlines()[e.lineno - 1]!r}") from None
    exec(code, ns)
    fn = ns[name]
    fn.__module__ = __name__
    fn.source = src
    return fn


def _stream_source() -> str:
    return _STREAM_FACTORY.format(state=", ".join(_STATE), consts=", ".join(_CONSTS), body=_indent(_step(), 2))


def _kernel_source(record: bool) -> tuple[str, str]:
    name = "matched_record_kernel" if record else "matched_kernel"
    st = ", ".join(_STATE)
    src = _KERNEL.format(
        name=name, consts=", ".join(_CONSTS), rec_args="rec_xp, rec_pp, rec_f, rec_xf, rec_pf" if record else "unused",
        state_tuple=st, state_load=", ".join(f"state[{k}]" for k in range(_N_STATE)),
        state_store=", ".join(f"state[{k}]" for k in range(_N_STATE)), n_state=_N_STATE,
        body=_indent(_step(_RECORD_PRIOR if record else ""), 2),
        record_post=_indent(_RECORD_POST, 2) if record else "")
    return src, name


_make_update = _compile(_stream_source(), "make_update")
_KERNELS: dict[bool, object] = {}


def _kernel(record: bool = False):
    """The numba batch loop (compiled on first use, cached on disk)."""
    if record not in _KERNELS:
        import numba

        src, name = _kernel_source(record)
        fn = _compile(src, name)
        fn.__globals__["next_dt"] = numba.njit(cache=True, inline="always")(fn.__globals__["next_dt"])
        _KERNELS[record] = numba.njit(cache=True, error_model="numpy")(fn)
        _KERNELS[record].source = src
    return _KERNELS[record]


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


class MatchedFilter(Estimator):
    """The model-matched filter (module doc) for one tilt axis.

    >>> f = MatchedFilter(MatchedParams(q_angle=1e-3, q_drift=1e-6, incl_var=0.01, incl_lag_s=0.1))
    >>> e = f.update(gyro=1.2, incl=0.4, dt=0.02)       # streaming
    >>> est = MatchedFilter(p).run(t, gyro, incl)       # batch, bit-equal  # doctest: +SKIP
    >>> est = MatchedFilter(p).smooth(t, gyro, incl)    # RTS on the same model  # doctest: +SKIP
    """

    name = "matched"

    def __init__(self, params: MatchedParams | None = None, **kwargs):
        super().__init__()
        if params is None:
            params = MatchedParams(**kwargs)
        elif kwargs:
            params = params.replace(**kwargs)
        self.params = params
        self._consts = params.constants()
        self.nll = math.nan
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.update, self._get_state, self._set_state = _make_update(*self.params.initial_state(), *self._consts)

    def update(self, gyro: float, incl: float | None, dt: float) -> Estimate:  # replaced in reset()
        """Advance by ``dt`` [s] with a gyro [deg/s] and an inclinometer reading [deg]
        (None or nan: none). ``dt = 0``: an update only (the first sample)."""
        raise AssertionError("reset() binds the streaming step")  # pragma: no cover

    @property
    def angle(self) -> float:
        return self._get_state()[0]

    @property
    def drift(self) -> float:
        return self._get_state()[1]

    @property
    def P(self) -> np.ndarray:
        """The 4x4 covariance of [angle, drift, lagged reading, inclinometer noise]."""
        st = self._get_state()
        out = np.empty((4, 4))
        for k, (i, j) in enumerate(_PAIRS):
            out[i, j] = out[j, i] = st[7 + k]
        return out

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
        state = np.array(self._get_state() + (_NAN if self._t_prev is None else self._t_prev, 0.0), dtype=float)
        bad = _kernel(rec is not None)(t, gyro, incl, state, *self._consts, burn, out.angle, out.rate, out.drift,
                                       out.angle_var, out.drift_var, out.innovation, out.innovation_var,
                                       *(rec if rec is not None else (0,)))
        if bad >= 0:
            before = t[bad - 1] if bad else self._t_prev
            raise ParameterError(f"time stamps must increase: t[{bad}] = {t[bad]!r} after {before!r}")
        self._set_state(tuple(float(v) for v in state[:_N_STATE]))
        self.nll = float(state[_N_STATE + 1])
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
        rec = (np.empty((n, 4)), np.empty((n, len(_P))), np.empty((n, len(_F_OUT))), np.empty((n, 4)),
               np.empty((n, len(_P))))
        self._batch(t, gyro, incl, out, rec, 3)
        xp, pp, fo, xf, pf = rec
        F = np.zeros((n, 4, 4))
        F[:, 0, 0] = 1.0
        F[:, 0, 1] = -fo[:, 0]
        F[:, 1, 1] = fo[:, 1]
        F[:, 2, 0], F[:, 2, 1], F[:, 2, 2] = fo[:, 2], fo[:, 3], fo[:, 4]
        F[:, 3, 3] = fo[:, 5]
        return out, FilterRecord(prior=np.hstack([xp, pp]), posterior=np.hstack([xf, pf]),
                                 dt=fo[:, 0].copy()), F

    def smooth(self, t, gyro, incl) -> Estimates:
        """Offline: this filter forwards from a fresh state and the Rauch-Tung-Striebel pass
        backwards on the same model; ``innovation`` is the forward filter's."""
        from ..smoothing import rts_backward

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
