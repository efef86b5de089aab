"""Model-aided tilt: subtract the acceleration the robot knows it has before the tilt update.

An accelerometer on a balancing robot reads, along its forward axis,

    ax = a cos(theta) + h theta'' - d theta'^2 - g sin(theta)
    az = a sin(theta) - h theta'^2 - d theta'' + g cos(theta)

(a: the axle's acceleration, h, d: the sensor's height above the axle and offset ahead
of the body, see :mod:`tiltfusion.sim.robot.imu`). The paper's filter and its adaptive
variant treat a, theta'' and theta'^2 as noise; but the robot measures most of them:

* the wheel encoders give the axle's travel; a constant-acceleration Kalman filter on it
  (state position, speed, acceleration; white jerk of spectral density ``jerk_psd``)
  differentiates it twice. Its jerk model is the model of its lag, and its variance of
  the acceleration is the correction's uncertainty;
* the gyro gives theta' (less the estimated drift) and, through a constant-rate-change
  filter of its own (``ang_jerk_psd``), theta'';
* the geometry gives h and d (:func:`tiltfusion.tuning.geometry_fit.identify_geometry`
  estimates h and the encoders' scale from a log).

Per sample the filter subtracts the predicted ``(ax, az)`` apart from gravity, takes
``atan2(-ax', az')`` as the inclinometer reading and adds the correction's variance
(mapped to deg^2) to r; then it is the adaptive [angle, drift] step (:mod:`.adaptive`:
the paper's eq. (7) step with a chi-square gate): the step function calls
:func:`~.kalman_equations.kalman_step`, and the rewriter (:mod:`.rewrite`) inlines it for the
streaming closure, numba and the C translation.

Encoder input: ``encoder="wheel"``: the mean of the two wheels' encoder angles, wheel
against body [rad] (what the encoders count: the axle then travels r (wheel + theta));
``encoder="x"``: the axle's travel over the floor [m].

The first sample sets the tilt from the accelerometer as it reads (the robot at rest, as
it is when it is switched on); from then on the corrections' variances hold.

The step is one plain function, :func:`.model_aided_step.model_aided_step`: streaming
(:meth:`ModelAidedTilt.update`) calls it, batch (:meth:`ModelAidedTilt.run`) is a numba loop
over it (they agree to the bit) and ``export-c`` translates it to C.
:class:`tiltfusion.reference.ReferenceModelAided` is the same filter as dense matrices.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..errors import ParameterError
from ..geometry import GRAVITY_MPS2
from .adaptive import CHI2_1DOF_999
from .base import ClosureFilter, Estimate, Estimates, _check_lengths, closure_state
from .kalman import KalmanParams, next_dt
from .kalman_equations import kalman_step
from .model_aided_step import CONSTS, OUTPUTS, STATE, model_aided_step
from .rewrite import compile_for_numba, specialize

__all__ = ["ModelAidedParams", "ModelAidedTilt", "ModelAidedEstimates"]

_NAN = float("nan")
_ENCODERS = ("wheel", "x")


def _default_kalman() -> KalmanParams:
    # r: the MPU-6050's accelerometer tilt noise at 200 Hz is about (0.23 deg)^2; what the
    # correction leaves is in the per-sample extra variance, so r stays near the noise.
    return KalmanParams(q_angle=1e-3, q_drift=1e-4, r=0.1, p0_angle=100.0, p0_drift=4.0)


@dataclass(frozen=True)
class ModelAidedParams:
    """Model and tuning of :class:`ModelAidedTilt`; units are in the names.

    height_m, offset_m:   the accelerometer above the axle along the body, and ahead of it.
    height_std_m:         uncertainty of height_m (enters r through h theta'').
    encoder:              "wheel" (encoder angle wheel-against-body [rad]) or "x" (axle travel [m]).
    wheel_radius_m:       turns "wheel" into travel.
    encoder_scale:        multiplies the encoder reading (a wrong radius or count; tune finds it).
    encoder_noise_m:      std of one travel reading: quantisation of 1920 counts a turn on
                          a 40 mm wheel is 0.13 mm / sqrt(12).
    jerk_psd:             white-jerk density of the axle [(m/s^3)^2/s]: the encoder
                          filter's bandwidth and its lag.
    gyro_noise_dps:       std of one gyro sample.
    ang_jerk_psd:         white density of theta''' [(deg/s^3)^2/s]: the theta'' filter's bandwidth.
    dyn_gain_mps2, dyn_k_m: the robot's dynamics as the encoder filter's process model:
                          a = dyn_gain sin(theta) - dyn_k theta'' + b (the sum of the two
                          equations of motion, in which the motor torque cancels), the
                          encoders then track the slow remainder b (friction, pushes, a slope)
                          with jerk_psd. Both 0: a free constant-acceleration model.
    kalman:               the [angle, drift] filter: q_angle, q_drift, r (the accelerometer
                          tilt's own noise [deg^2]), drift model, initial state.
    chi2_gate:            NIS above which a reading's variance is raised (inf: off).
    gravity_mps2:         g.
    """

    height_m: float = 0.12
    offset_m: float = 0.0
    height_std_m: float = 0.0
    encoder: str = "wheel"
    wheel_radius_m: float = 0.04
    encoder_scale: float = 1.0
    encoder_noise_m: float = 4e-5
    jerk_psd: float = 10.0
    gyro_noise_dps: float = 0.05
    ang_jerk_psd: float = 1e7
    dyn_gain_mps2: float = 0.0
    dyn_k_m: float = 0.0
    kalman: KalmanParams = field(default_factory=_default_kalman)
    chi2_gate: float = CHI2_1DOF_999
    gravity_mps2: float = GRAVITY_MPS2

    def __post_init__(self):
        if self.encoder not in _ENCODERS:
            raise ParameterError(f"encoder must be 'wheel' [rad] or 'x' [m], got {self.encoder!r}")
        if not isinstance(self.kalman, KalmanParams):
            raise ParameterError(f"kalman must be KalmanParams, got {self.kalman!r}")
        for n in ("dyn_gain_mps2", "dyn_k_m", "height_m", "offset_m", "height_std_m", "wheel_radius_m", "encoder_scale",
                  "encoder_noise_m", "jerk_psd", "gyro_noise_dps", "ang_jerk_psd", "chi2_gate", "gravity_mps2"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise ParameterError(f"{n} must be a number, got {v!r}")
        for n in ("wheel_radius_m", "encoder_noise_m", "jerk_psd", "gyro_noise_dps", "ang_jerk_psd", "chi2_gate",
                  "gravity_mps2"):
            if not getattr(self, n) > 0:
                raise ParameterError(f"{n} must be > 0, got {getattr(self, n)!r}")
        if not (math.isfinite(self.height_m) and abs(self.height_m) <= 2.0):
            raise ParameterError(f"height_m must be within 2 m of the axle, got {self.height_m!r}")
        if not (math.isfinite(self.height_std_m) and self.height_std_m >= 0):
            raise ParameterError(f"height_std_m must be a finite number >= 0, got {self.height_std_m!r}")
        if not (math.isfinite(self.encoder_scale) and self.encoder_scale != 0):
            raise ParameterError(f"encoder_scale must be finite and not 0, got {self.encoder_scale!r}")

    def replace(self, **changes) -> "ModelAidedParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["kalman"] = self.kalman.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelAidedParams":
        d = dict(d)
        if isinstance(d.get("kalman"), dict):
            d["kalman"] = KalmanParams(**d["kalman"])
        return cls(**d)

    def constants(self) -> tuple:
        """The step's constants, in the order of ``model_aided_step.CONSTS``."""
        k = self.kalman
        inv_T = 0.0 if math.isinf(k.drift_T_s) else 1.0 / k.drift_T_s
        unit = self.encoder_scale * (self.wheel_radius_m if self.encoder == "wheel" else 1.0)
        return (inv_T, k.drift_c1_dps + k.drift_c2_dps, k.q_angle, k.q_drift, k.r, float(k.gyro_timing == "previous"),
                self.chi2_gate, self.height_m, self.offset_m, self.height_std_m ** 2,
                self.wheel_radius_m if self.encoder == "wheel" else 0.0, unit, self.encoder_noise_m ** 2,
                self.jerk_psd, self.gyro_noise_dps ** 2, self.ang_jerk_psd, self.gravity_mps2,
                float(self.dyn_gain_mps2 != 0.0 or self.dyn_k_m != 0.0), self.dyn_gain_mps2, self.dyn_k_m)


_CONSTS, _STATE = CONSTS, STATE
_N_STATE = len(STATE)
_I_READY = STATE.index("ready")


#: the step functions kalman_step is inlined into (the rewriter's rule 2)
_INLINE = {"kalman_step": kalman_step}
#: model_aided_step with kalman_step inlined, as the streaming closure runs it (made on first use)
_stream_step = None


def _make_update(state: tuple, consts: tuple, last: list):
    """The streaming step: ``update`` and the state's getter and setter, closures over the
    state; ``last[0]`` gets the sample's (axle acceleration, correction, its variance)."""
    global _stream_step
    if _stream_step is None:
        _stream_step = specialize(model_aided_step, inline=_INLINE)
    st = state
    step = _stream_step

    def update(gyro, ax, az, enc, dt):
        """One sample: gyro [deg/s], ax, az [m/s^2] (nan: no reading), encoder [rad or m],
        step [s] (ignored for the first sample)."""
        nonlocal st
        if st[_I_READY] != 0.0 and not dt > 0.0:
            raise ParameterError(f"dt must be > 0 after the first sample, got {dt!r}")
        if not (gyro == gyro and enc == enc):
            raise ParameterError(f"the gyro and the encoder need a reading every sample, got {gyro!r}, {enc!r}")
        st, o = step(*st, gyro, ax, az, enc, dt, *consts)
        last[0] = o[7:]
        return Estimate(*o[:7])

    return closure_state(update, "st")


# the step compiled by numba, set by _kernel() before the loop is compiled (module globals,
# not closure cells: a closure over dispatchers would miss numba's on-disk cache)
_jit_step = _jit_next_dt = None
_N_OUT = len(OUTPUTS)


def _loop(t, gyro, ax, az, enc, st, c, io, state_out, out):
    """The batch loop over :func:`model_aided_step` (numba compiles it): the outputs to
    ``out`` (one row each), the state to ``state_out``, the last time stamp to ``io[0]``.
    Returns -1, or the index of the first time stamp that does not increase."""
    t_prev = io[0]
    for i in range(t.shape[0]):
        dt, t_prev, ok = _jit_next_dt(t[i], t_prev, False)
        if not ok:
            return i
        st, o = _jit_step(*st, gyro[i], ax[i], az[i], enc[i], dt, *c)
        for j in range(_N_OUT):
            out[j, i] = o[j]
    for j in range(_N_STATE):
        state_out[j] = st[j]
    io[0] = t_prev
    return -1


_batch_kernel = None


def _kernel():
    global _batch_kernel, _jit_step, _jit_next_dt
    if _batch_kernel is None:
        import numba

        step = compile_for_numba(model_aided_step, inline=_INLINE)
        _jit_step = numba.njit(cache=True)(step)
        _jit_next_dt = numba.njit(cache=True, inline="always")(next_dt)
        _batch_kernel = numba.njit(cache=True)(compile_for_numba(_loop, depends=(step, next_dt)))
    return _batch_kernel


@dataclass
class ModelAidedEstimates(Estimates):
    """:class:`Estimates` plus, per sample, the axle's estimated acceleration [m/s^2], the
    correction applied to the accelerometer's tilt [deg] and its variance [deg^2]."""

    axle_acc_mps2: np.ndarray = None
    correction_deg: np.ndarray = None
    correction_var: np.ndarray = None


class ModelAidedTilt(ClosureFilter):
    """Tilt from gyro, accelerometer and wheel encoders with the robot's own acceleration
    subtracted (module doc).

    >>> f = ModelAidedTilt(ModelAidedParams(height_m=0.12))
    >>> e = f.update(gy, ax, az, wheel, dt)          # streaming: deg/s, m/s^2, rad (or m), s  # doctest: +SKIP
    >>> est = ModelAidedTilt().run(t, gy, ax, az, wheel)   # batch, the same bits            # doctest: +SKIP

    gyro is the rate about the pitch axis (the wheel axis); ax, az the accelerometer along
    the body's forward axis and along the body (up when upright); nan skips the tilt update.
    """

    name = "model-aided"
    params_class = ModelAidedParams

    def _configure(self) -> None:
        self._consts = self.params.constants()
        self._last = [(_NAN, _NAN, _NAN)]

    def _bind(self) -> tuple:
        k = self.params.kalman
        self._last[0] = (_NAN, _NAN, _NAN)
        state = (k.angle0_deg, k.drift0_dps, k.p0_angle, 0.0, k.p0_drift) + (0.0,) * (_N_STATE - 5)
        return _make_update(state, self._consts, self._last)

    @property
    def last_correction(self) -> tuple:
        """The last sample's axle acceleration [m/s^2], correction [deg] and its variance [deg^2]."""
        return self._last[0]

    def update(self, gyro: float, ax: float, az: float, enc: float, dt: float) -> Estimate:  # replaced in reset()
        """One sample: gyro [deg/s], ax, az [m/s^2] (nan: no reading), encoder [rad or m],
        step [s] (ignored for the first sample)."""
        raise AssertionError("reset() binds the streaming step")  # pragma: no cover

    def run(self, t, gyro, ax, az, enc) -> ModelAidedEstimates:
        """Filter a log (arrays of one length); continues from the current state."""
        t = np.ascontiguousarray(t, dtype=float)
        gyro, ax, az, enc = (np.ascontiguousarray(a, dtype=float) for a in (gyro, ax, az, enc))
        _check_lengths(t, gyro, ax)
        _check_lengths(t, az, enc)
        if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(enc))):
            k = int(np.argmin(np.isfinite(gyro) & np.isfinite(enc)))
            raise ParameterError(f"the gyro and the encoder need a reading every sample: row {k} has "
                                 f"gyro {gyro[k]!r}, encoder {enc[k]!r}")
        n = len(t)
        out = np.empty((10, n))
        io = np.array([_NAN if self._t_prev is None else self._t_prev])
        state = np.empty(_N_STATE)
        bad = _kernel()(t, gyro, ax, az, enc, tuple(self._get_state()), tuple(self._consts), io, state, out)
        if bad >= 0:
            before = t[bad - 1] if bad else self._t_prev
            raise ParameterError(f"time stamps must increase: t[{bad}] = {t[bad]!r} after {before!r}")
        self._set_state(tuple(float(v) for v in state))
        if n:
            self._t_prev = float(t[-1])
            self._last[0] = tuple(float(v) for v in out[7:, -1])
        return ModelAidedEstimates(t, *out[:7], axle_acc_mps2=out[7], correction_deg=out[8], correction_var=out[9])
