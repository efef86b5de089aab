"""Tilt (pitch and roll) for any 3-D motion from a 3-axis gyro and a 3-axis accelerometer.

A multiplicative (error-state) Kalman filter. The nominal state is the attitude
quaternion ``q`` (sensor to earth, earth z up, heading free: it follows the gyro and
is never corrected), the gyro bias ``b`` [rad/s, sensor frame] and ``v``, the horizontal
velocity in the earth frame high-passed with time constant ``vel_tau_s`` [m/s]. The
error state is 7-D: the tilt error ``dtheta`` (earth x, y: a small rotation taking the
estimate to the truth, q_true = exp(dtheta/2) (x) q), the bias error (3) and the
velocity error (2). The heading error is left out: no measurement sees it and it feeds
back into nothing, so the tilt filter is exact without it.

Per step of length dt (from the time stamps, so irregular sampling is fine):

* predict: q <- q (x) exp((w - b) dt / 2), the exact rotation for a constant rate over
  the step (no small-angle or single-axis assumption); v <- phi (v + dt (R f)_xy),
  phi = exp(-dt / vel_tau_s); P <- F P F' + Q with dtheta' = dtheta - dt R[0:2] db and
  dv' = phi (dv + dt g (dtheta_y, -dtheta_x)).
* the accelerometer's direction: z = the rotation (earth x, y) that takes the measured
  up (R f / |f|) onto the earth's z axis, exactly (atan2), H = [I2 0 0]. Its variance per
  sample is acc_tilt_noise^2 / dt plus ((|f| - g) / g)^2 * acc_mag_weight (a magnitude
  away from g means the body accelerates), and a chi-square gate inflates it further
  when the innovation is implausible (its NIS is scaled down to the gate, so a wrong
  estimate is still pulled back, only more slowly).
* bounded velocity: the pseudo-measurement v = 0 with variance vel_noise^2 / dt. A
  tilt error makes the integrated specific force run away (g * dtheta * t), the body's
  own accelerations integrate to a bounded velocity: this is the accelerometer seen
  through a second-order low-pass, which is what rejects the accelerations of a
  moving body (the single most effective part on the BROAD benchmark, docs/imu.md).
* shocks: a sample whose accelerometer reading jumps from the last by more than
  ``shock_mps2`` (an impact the sampling cannot integrate) widens the velocity's variance
  by the jump's excess x dt and the reported tilt variance by the gyro's jump x dt
  (:func:`~.tilt3d_step.shock`).
* at rest (optional, a VQF-like detector: gyro and accelerometer within thresholds of
  their low-passed values for ``rest_time_s``) the gyro reading is a measurement of the
  bias, which learns it in seconds, including the axis that points up.
* reset: q <- exp(dtheta/2) (x) q, b += db, v += dv.

One core: the arithmetic of a step is written once, as plain Python functions in
:mod:`.tilt3d_step` (F's structure in one of them, :func:`~.tilt3d_step.f_times`), compiled
by numba into the batch loop and into the one-sample step of ``update`` (its state in one
preallocated array); they give the same bits. The C export translates the same functions.
A step that would leave the state non-finite is dropped. The smoother (offline mode) runs
the same loop, recording priors, then a Rauch-Tung-Striebel pass backwards over the error
state. A plain dense-matrix version of the filter, to read and to check this one against:
:class:`tiltfusion.reference.ReferenceTilt3D`.

Units at the interface: gyro [deg/s], accelerometer [m/s^2], time [s], angles [deg],
variances in those units squared. The gyro's offset is called ``drift`` (as in the
single-axis filters) and ``bias`` (its older name here, kept).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import NamedTuple

import numpy as np

from ..errors import ParameterError
from ..geometry import GRAVITY_MPS2

__all__ = ["Tilt3DParams", "Tilt3D", "TiltSample", "TiltEstimates", "N_ERR", "pitch_roll_deg"]

from . import tilt3d_state as _s
from .base import check_fields, given_params
from . import extension
from .tilt3d_compiled import RECORD_WIDTHS, batch_kernel, compiled_update, native_update, pitch_roll_kernel, pointers
from .tilt3d_state import CONSTS as _CONSTS, N_ERR, P0_VEL, PAIRS as _PAIRS  # noqa: F401  (re-exported)

_NAN = float("nan")
_D2R = math.pi / 180.0
_R2D = 180.0 / math.pi


@dataclass(frozen=True)
class Tilt3DParams:
    """Noise model and options of :class:`Tilt3D`; units are in the names.

    gyro_noise_dps_per_sqrt_hz:   white-noise density of each gyro axis (angle random
                                  walk). 0.01 is a typical MEMS gyro (MPU-6050: 0.005).
    bias_rw_dps_per_sqrt_s:       random walk of the gyro bias: how fast it may change.
    bias0_std_dps:                initial bias uncertainty (before rest or motion teach it).
    tilt0_std_deg:                uncertainty of the first tilt, set from the first accelerometer sample.
    acc_noise_mps2_per_sqrt_hz:   white-noise density of the accelerometer (drives the velocity error).
    acc_tilt_noise_deg_per_sqrt_hz: density of the error of the accelerometer's direction
                                  as a tilt reading, the body's own accelerations included:
                                  per sample its variance is this squared over dt.
    acc_mag_weight:               extra variance [rad^2] per ((|f| - g)/g)^2; 0 turns the
                                  magnitude adaptation off.
    acc_gate:                     chi-square (2 dof) gate on the direction's NIS; 13.8 is the
                                  99.9 % point; inf turns it off.
    vel_noise_mps_per_sqrt_hz:    density of the high-passed horizontal velocity, the
                                  pseudo-measurement v = 0; inf turns the velocity model off
                                  (then the filter is the classic direction-only MEKF).
    vel_tau_s:                    the velocity's high-pass time constant (a robot may drive
                                  at constant speed: only velocity changes over ~this matter).
    vel_gate:                     chi-square (1 dof) gate on each velocity component; inf: off.
    gravity_mps2:                 nominal magnitude of gravity.
    gyro_scale_std:               the gyro's scale-factor error per axis (1 sigma), a fraction: a
                                  reported tilt variance, this^2 x the squared angle each axis turned
                                  (earth x, y), shrunk as the filter corrects its own error (not in
                                  the gain: as a noise it made the filter far worse on BROAD).
    shock_mps2:                   the shock model: a change of the accelerometer reading from one
                                  sample to the next (earth x or y) beyond this is an impact the
                                  sampling cannot integrate; its excess x dt is added to that
                                  velocity component's std for the sample; inf turns it off.
    acc_bias_mps2:                the accelerometer's residual bias per axis (1 sigma): a tilt
                                  offset no filter can see, added to the reported tilt variance
                                  ((this / g)^2 per axis) but not to the gain.
    rest:                         learn the bias from the gyro when the sensor is at rest.
    rest_gyro_dps, rest_acc_mps2: at rest, the gyro and the accelerometer stay this close to
                                  their low-passed values (time constant rest_tau_s) ...
    rest_rate_dps:                ... the low-passed rate less the bias estimate stays under this
                                  plus 3 bias standard deviations (small rate, not only small
                                  change: a steady turn is not rest) ...
    bias_max_dps:                 ... and never above this, the gyro's plausible bias range: a rest
                                  hypothesis can move the bias by no more ...
    rest_tilt_deg:                ... the low-passed accelerometer turns less than this since the
                                  rest window began (a slow steady turn about a horizontal axis) ...
    rest_time_s:                  ... for this long.
    """

    gyro_noise_dps_per_sqrt_hz: float = 0.01
    bias_rw_dps_per_sqrt_s: float = 0.001
    bias0_std_dps: float = 2.0
    tilt0_std_deg: float = 2.0
    acc_noise_mps2_per_sqrt_hz: float = 0.002
    acc_tilt_noise_deg_per_sqrt_hz: float = 0.5
    acc_mag_weight: float = 1.0
    acc_gate: float = 13.8
    vel_noise_mps_per_sqrt_hz: float = 0.01
    vel_tau_s: float = 10.0
    vel_gate: float = math.inf
    gravity_mps2: float = GRAVITY_MPS2
    gyro_scale_std: float = 0.002
    shock_mps2: float = 30.0
    acc_bias_mps2: float = 0.03
    rest: bool = True
    rest_gyro_dps: float = 2.0
    rest_acc_mps2: float = 0.5
    rest_time_s: float = 1.5
    rest_tau_s: float = 0.5
    rest_rate_dps: float = 0.5
    bias_max_dps: float = 3.0
    rest_tilt_deg: float = 0.5

    def __post_init__(self):
        check_fields(self, flags=("rest",),
                     nonnegative=("acc_mag_weight", "rest_gyro_dps", "rest_acc_mps2", "rest_time_s", "rest_rate_dps",
                                  "bias_max_dps", "rest_tilt_deg", "gyro_scale_std", "acc_bias_mps2"))
        positive = ("gyro_noise_dps_per_sqrt_hz", "bias_rw_dps_per_sqrt_s", "bias0_std_dps", "tilt0_std_deg",
                    "acc_noise_mps2_per_sqrt_hz", "acc_tilt_noise_deg_per_sqrt_hz", "vel_noise_mps_per_sqrt_hz",
                    "vel_tau_s", "gravity_mps2", "acc_gate", "vel_gate", "rest_tau_s", "shock_mps2")
        for f in positive:
            if not getattr(self, f) > 0:
                raise ParameterError(f"{f} must be > 0, got {getattr(self, f)!r}")
        for f in ("gyro_noise_dps_per_sqrt_hz", "bias_rw_dps_per_sqrt_s", "bias0_std_dps", "tilt0_std_deg",
                  "acc_noise_mps2_per_sqrt_hz", "acc_tilt_noise_deg_per_sqrt_hz", "vel_tau_s", "gravity_mps2",
                  "rest_tau_s"):
            if math.isinf(getattr(self, f)):
                raise ParameterError(f"{f} must be finite")

    @classmethod
    def fixed_r(cls, **changes) -> "Tilt3DParams":
        """No adaptation: the accelerometer's variance never changes, no gate."""
        return cls(**{"acc_mag_weight": 0.0, "acc_gate": math.inf, "vel_gate": math.inf, **changes})

    def replace(self, **changes) -> "Tilt3DParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)

    def constants(self) -> tuple:
        """The step's constants in SI units and radians, in the order of ``tilt3d_state.CONSTS``."""
        d2 = _D2R * _D2R
        use_vel = math.isfinite(self.vel_noise_mps_per_sqrt_hz)
        return (self.gyro_noise_dps_per_sqrt_hz ** 2 * d2, self.bias_rw_dps_per_sqrt_s ** 2 * d2,
                self.acc_noise_mps2_per_sqrt_hz ** 2, self.acc_tilt_noise_deg_per_sqrt_hz ** 2 * d2,
                float(self.acc_mag_weight), float(self.acc_gate),
                self.vel_noise_mps_per_sqrt_hz ** 2 if use_vel else 0.0, use_vel, 1.0 / self.vel_tau_s,
                float(self.vel_gate), float(self.gravity_mps2), bool(self.rest),
                (self.rest_gyro_dps * _D2R) ** 2, self.rest_acc_mps2 ** 2, float(self.rest_time_s),
                float(self.rest_tau_s), (self.tilt0_std_deg * _D2R) ** 2, (self.bias0_std_dps * _D2R) ** 2,
                self.rest_rate_dps * _D2R, self.bias_max_dps * _D2R,
                (self.gravity_mps2 * 2.0 * math.sin(0.5 * self.rest_tilt_deg * _D2R)) ** 2,
                self.gyro_scale_std ** 2, (self.acc_bias_mps2 / self.gravity_mps2) ** 2, float(self.shock_mps2))


class TiltSample(NamedTuple):
    """One sample's tilt estimate (what :meth:`Tilt3D.update` returns).

    pitch, roll:        [deg], ZYX Euler angles of the sensor (pitch in [-90, 90], roll the full circle)
    up_x, up_y, up_z:   the unit vector pointing up, in the sensor frame
    qw, qx, qy, qz:     attitude quaternion, sensor to earth (earth z up, heading free)
    bias_x, bias_y, bias_z: gyro bias [deg/s] (also ``drift_x``, ``drift_y``, ``drift_z``)
    tilt_var:           expected squared inclination error [deg^2] (trace of the tilt covariance)
    nis:                normalised innovation squared of the accelerometer's direction (nan if none)
    at_rest:            the rest detector's verdict
    """

    pitch: float
    roll: float
    up_x: float
    up_y: float
    up_z: float
    qw: float
    qx: float
    qy: float
    qz: float
    bias_x: float
    bias_y: float
    bias_z: float
    tilt_var: float
    nis: float
    at_rest: bool

    @property
    def drift_x(self) -> float:
        """The gyro's drift (bias) about x [deg/s], the single-axis filters' name."""
        return self.bias_x

    @property
    def drift_y(self) -> float:
        """The gyro's drift (bias) about y [deg/s]."""
        return self.bias_y

    @property
    def drift_z(self) -> float:
        """The gyro's drift (bias) about z [deg/s]."""
        return self.bias_z


def pitch_roll_deg(up: np.ndarray) -> np.ndarray:
    """(n, 2) pitch and roll [deg] (ZYX Euler angles) of (n, 3) up vectors in the sensor
    frame: pitch = atan2(-up_x, hypot(up_y, up_z)) in [-90, 90], roll = atan2(up_y, up_z)."""
    up = np.ascontiguousarray(up, dtype=float).reshape(-1, 3)
    out = np.empty((len(up), 2))
    n = len(up)
    pitch_roll_kernel()(n, *pointers((up, (n, 3)), (out, (n, 2))))
    return out


def _deg2(values_rad2: np.ndarray) -> np.ndarray:
    """Variances [rad^2] as [deg^2], read-only (writing to them would be lost: write the _rad2 field)."""
    out = values_rad2 * (_R2D * _R2D)
    out.flags.writeable = False
    return out


@dataclass
class TiltEstimates:
    """A run's estimates, one row per input sample (nan before the first valid
    accelerometer sample).

    t [s]; quat (n, 4): w x y z, sensor to earth (earth z up, heading free); up (n, 3):
    the unit vector pointing up in the sensor frame; pitch_roll (n, 2) [deg]; bias (n, 3)
    [deg/s], also called :attr:`drift`; tilt_cov_rad2 (n, 3): the tilt error's covariance
    xx, xy, yy (earth frame) [rad^2] (:attr:`tilt_cov` in deg^2); bias_var_rad2 (n, 3)
    [(rad/s)^2] (:attr:`bias_var`, :attr:`drift_var` in (deg/s)^2); nis: of the
    accelerometer's direction; at_rest; cov_full: (n, 28) the upper triangle, row by row, of
    the 7x7 error covariance (rad, rad/s, m/s), from ``run(full_cov=True)`` and ``smooth``,
    else None (see :attr:`P`); tilt_extra_rad2: (n,) the tilt variance [rad^2] beyond the
    filter's covariance, from the errors it does not estimate (gyro_scale_std,
    acc_bias_mps2; in tilt_std; :attr:`tilt_extra` in deg^2); loglik: (n,) each sample's
    innovation log-likelihood (the accelerometer's direction, gated, and the rest
    measurements; 0 where none), from ``run(loglik=True)``, else None.
    """

    t: np.ndarray
    quat: np.ndarray
    up: np.ndarray
    bias: np.ndarray
    tilt_cov_rad2: np.ndarray
    bias_var_rad2: np.ndarray
    nis: np.ndarray
    at_rest: np.ndarray
    cov_full: np.ndarray | None = None
    loglik: np.ndarray | None = None
    tilt_extra_rad2: np.ndarray | None = None
    _pitch_roll: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def empty(cls, n: int) -> "TiltEstimates":
        return cls(np.empty(n), np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)),
                   np.empty((n, 3)), np.empty(n), np.empty(n, dtype=bool), tilt_extra_rad2=np.empty(n))

    def __len__(self) -> int:
        return len(self.t)

    @property
    def pitch_roll(self) -> np.ndarray:
        """(n, 2) pitch and roll [deg] from ``up`` (computed when first asked for)."""
        if self._pitch_roll is None or len(self._pitch_roll) != len(self):
            self._pitch_roll = pitch_roll_deg(self.up)
        return self._pitch_roll

    @property
    def pitch(self) -> np.ndarray:
        """[deg], in [-90, 90]"""
        return self.pitch_roll[:, 0]

    @property
    def roll(self) -> np.ndarray:
        """[deg], the full circle"""
        return self.pitch_roll[:, 1]

    @property
    def drift(self) -> np.ndarray:
        """(n, 3) the gyro's drift [deg/s]: the single-axis filters' name for :attr:`bias` (the same array)."""
        return self.bias

    @property
    def tilt_cov(self) -> np.ndarray:
        """(n, 3) the tilt error's covariance xx, xy, yy (earth frame) [deg^2]."""
        return _deg2(self.tilt_cov_rad2)

    @property
    def bias_var(self) -> np.ndarray:
        """(n, 3) the variance of the bias (drift) per axis [(deg/s)^2]."""
        return _deg2(self.bias_var_rad2)

    drift_var = bias_var

    @property
    def tilt_extra(self) -> np.ndarray | None:
        """(n,) the tilt variance beyond the filter's covariance [deg^2] (see the class doc)."""
        return None if self.tilt_extra_rad2 is None else _deg2(self.tilt_extra_rad2)

    @property
    def tilt_std(self) -> np.ndarray:
        """Expected RMS inclination error [deg]: the square root of the expected squared
        tilt-error angle, the tilt covariance's trace plus ``tilt_extra`` (the errors the
        filter does not estimate); NEES = error^2 / tilt_std^2 averages 1 when it is honest."""
        v = self.tilt_cov_rad2[:, 0] + self.tilt_cov_rad2[:, 2]
        if self.tilt_extra_rad2 is not None:
            v = v + self.tilt_extra_rad2
        return np.sqrt(v) * _R2D

    @property
    def bias_std(self) -> np.ndarray:
        """(n, 3) standard deviation of the bias (drift) [deg/s]."""
        return np.sqrt(self.bias_var_rad2) * _R2D

    drift_std = bias_std

    @property
    def P(self) -> np.ndarray:
        """The full (n, 7, 7) error covariance (needs ``cov_full``)."""
        if self.cov_full is None:
            raise ParameterError("no full covariance kept: use run(..., full_cov=True) or smooth()")
        out = np.empty((len(self), N_ERR, N_ERR))
        for k, (i, j) in enumerate(_PAIRS):
            out[:, i, j] = out[:, j, i] = self.cov_full[:, k]
        return out

    def columns(self) -> dict[str, np.ndarray]:
        """The estimates as named columns in the units of `tiltfusion filter --tilt2d`."""
        cols = {"t": self.t, "pitch": self.pitch, "roll": self.roll, "up_x": self.up[:, 0],
                "up_y": self.up[:, 1], "up_z": self.up[:, 2], "qw": self.quat[:, 0], "qx": self.quat[:, 1],
                "qy": self.quat[:, 2], "qz": self.quat[:, 3], "bias_x": self.bias[:, 0],
                "bias_y": self.bias[:, 1], "bias_z": self.bias[:, 2], "tilt_std": self.tilt_std}
        bs = self.bias_std
        cols.update({"bias_std_x": bs[:, 0], "bias_std_y": bs[:, 1], "bias_std_z": bs[:, 2],
                     "at_rest": self.at_rest.astype(float)})
        return cols


def check_inputs(t, gyro, acc):
    """``t`` (n,), ``gyro`` and ``acc`` (n, 3) as contiguous float arrays, or ParameterError."""
    t, gyro, acc = (np.ascontiguousarray(x, dtype=float) for x in (t, gyro, acc))
    if not (t.ndim == 1 and gyro.shape == (len(t), 3) and acc.shape == (len(t), 3)):
        raise ParameterError(f"t must be (n,), gyro and acc (n, 3); got {t.shape}, {gyro.shape}, {acc.shape}")
    return t, gyro, acc


class Tilt3D:
    """Pitch, roll, the up vector and the gyro bias for any 3-D motion (module doc).

    >>> f = Tilt3D()
    >>> s = f.update(gx, gy, gz, ax, ay, az, dt)     # streaming: deg/s, m/s^2, s  # doctest: +SKIP
    >>> est = Tilt3D().run(t, gyro, acc)             # batch: (n,), (n, 3), (n, 3)  # doctest: +SKIP
    >>> est = Tilt3D().smooth(t, gyro, acc)          # offline: forward + RTS       # doctest: +SKIP

    The first sample with a valid accelerometer reading (finite, not zero) sets the tilt;
    rows with an invalid one are gyro-only predictions. ``update``'s ``dt`` of the first
    sample is ignored.
    """

    name = "tilt3d"

    def __init__(self, params: Tilt3DParams | None = None, **kwargs):
        params = given_params(Tilt3DParams, params, kwargs)
        self.params = params
        self._consts = params.constants()
        self.reset()

    def reset(self) -> None:
        """Back to the uninitialised state: the next valid accelerometer sample sets the tilt."""
        self._t_prev: float | None = None
        # one array holds the state, the constants and the step's scratch: one argument
        self._buf = buf = np.zeros(_s.N_BUF)
        buf[_s.QW] = 1.0
        buf[_s.K0:_s.K0 + _s.N_CONST] = self._consts
        self._state = buf[:_s.N_STATE]
        use_ext = extension.enabled()  # read when the filter is made or reset (extension.py)

        def first_update(*args, **kwargs) -> TiltSample:  # binds the compiled step on first use only
            self.update = self._bound_update(use_ext)
            return self.update(*args, **kwargs)

        first_update.__doc__, self.update = Tilt3D.update.__doc__, first_update

    def _bound_update(self, use_ext: bool):
        buf, ready = self._buf, _s.READY
        if use_ext:  # the compiled step called from C: the same machine code, no numba unboxing
            return extension.ext.Step3D(TiltSample, _refuse_dt, native_update().address(), buf,
                                        buf.ctypes.data, ready).update
        step, new = compiled_update(), tuple.__new__

        def update(gx: float, gy: float, gz: float, ax: float, ay: float, az: float, dt: float) -> TiltSample:
            # a closure over locals: the cheapest Python call around the compiled step
            if not dt > 0.0 and buf[ready] != 0.0:
                _refuse_dt(dt)
            return new(TiltSample, step(buf, gx, gy, gz, ax, ay, az, dt))

        update.__doc__ = Tilt3D.update.__doc__
        return update

    def update(self, gx: float, gy: float, gz: float, ax: float, ay: float, az: float,
               dt: float) -> TiltSample:  # replaced in reset()
        """One sample: gyro [deg/s], accelerometer [m/s^2] (nan: none), step [s] (compiled:
        about a microsecond; the same bits as :meth:`run`)."""
        raise AssertionError("reset() binds the compiled step")  # pragma: no cover

    def _get_state(self) -> tuple:
        return tuple(self._state.tolist())

    def _set_state(self, st) -> None:
        self._state[:] = st

    @property
    def tilt_extra(self) -> float:
        """Current tilt variance beyond the covariance [rad^2] (TiltEstimates.tilt_extra_rad2)."""
        return float(self._buf[_s.VS]) + 2.0 * float(self._buf[_s.TILT_FLOOR])

    @property
    def P(self) -> np.ndarray:
        """Current 7x7 error covariance (rad, rad/s, m/s)."""
        return self._state[_s.P0:_s.P0 + N_ERR * N_ERR].reshape(N_ERR, N_ERR).copy()

    def run(self, t, gyro, acc, out: TiltEstimates | None = None, full_cov: bool = False,
            loglik: bool = False) -> TiltEstimates:
        """Filter a log: time stamps [s] (n,), gyro [deg/s] (n, 3), accelerometer [m/s^2]
        (n, 3). Continues from the current state (chunk after chunk gives the same as one
        call). ``out`` reuses the buffers of an earlier result of the same length;
        ``full_cov`` also keeps the whole 7x7 covariance (``cov_full``), ``loglik`` each
        sample's innovation log-likelihood (for tuning, tiltfusion.tuning.tune3d)."""
        t, gyro, acc = check_inputs(t, gyro, acc)
        n = len(t)
        if out is None:
            out = TiltEstimates.empty(n)
        elif len(out) != n:
            raise ParameterError(f"out has {len(out)} rows, the input {n}")
        out.t = t
        if loglik and (out.loglik is None or len(out.loglik) != n):
            out.loglik = np.empty(n)
        rec = _records(n) if full_cov else None
        self._run(t, gyro, acc, out, rec, loglik)
        if full_cov:
            out.cov_full = rec[-1]
        return out

    def _run(self, t, gyro, acc, out, record, loglik=False):
        out._pitch_roll = None
        n = len(t)
        if out.tilt_extra_rad2 is None or len(out.tilt_extra_rad2) != n:
            out.tilt_extra_rad2 = np.empty(n)
        m = n if record is not None else 0
        rec = record if record is not None else _records(0)
        # the batch loop as machine code loaded without numba (estimators/native.py)
        ptrs = pointers((t, (n,)), (gyro, (n, 3)), (acc, (n, 3)), (self._buf, (_s.N_BUF,)), (out.quat, (n, 4)),
                        (out.up, (n, 3)), (out.bias, (n, 3)), (out.tilt_cov_rad2, (n, 3)), (out.tilt_extra_rad2, (n,)),
                        (out.bias_var_rad2, (n, 3)), (out.nis, (n,)), (out.at_rest, (n,), np.bool_),
                        (out.loglik if loglik else out.nis, (n,)), *((r, (m, w)) for r, w in zip(rec, RECORD_WIDTHS)))
        bad = batch_kernel(bool(loglik), record is not None)(
            n, *ptrs[:4], _NAN if self._t_prev is None else self._t_prev, *ptrs[4:])
        if bad >= 0:
            before = t[bad - 1] if bad else self._t_prev
            raise ParameterError(f"time stamps must increase: t[{bad}] = {t[bad]!r} after {before!r}")
        if len(t):
            self._t_prev = float(t[-1])

    def smooth(self, t, gyro, acc) -> TiltEstimates:
        """Offline mode: the filter forwards from a fresh state, then a Rauch-Tung-Striebel
        pass backwards over the error state, so every estimate uses the whole log. Holds
        about 0.7 kB per sample."""
        t, gyro, acc = check_inputs(t, gyro, acc)
        n = len(t)
        self.reset()
        out = TiltEstimates.empty(n)
        out.t = t
        rec = _records(n)
        self._run(t, gyro, acc, out, rec)
        out.cov_full = rec[-1]
        from .tilt3d_smoother import tilt3d_rts_backward

        tilt3d_rts_backward(out, *rec)
        return out


def _refuse_dt(dt) -> None:
    raise ParameterError(f"dt must be > 0 after the first sample, got {dt!r}")


def _records(n: int) -> tuple[np.ndarray, ...]:
    """Buffers of the recording kernel: prior q, prior v, prior P, transition, posterior v, posterior P."""
    return tuple(np.empty((n, w)) for w in RECORD_WIDTHS)
