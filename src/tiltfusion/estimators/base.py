"""The interface every tilt estimator shares: a streaming ``update`` and a batch ``run``.

``update(gyro, incl, dt)`` is for a control loop: one sample in, one :class:`Estimate`
out. ``run(t, gyro, incl)`` is for a log: arrays in, an :class:`Estimates` of arrays out.
Both continue from the estimator's current state, so a long log can be fed to ``run``
in chunks and the result is the same as one call, and the same as calling ``update``
on every row.

Units everywhere: angles in degrees, rates in degrees per second, time in seconds.
A missing inclinometer sample is ``nan`` (or ``None`` in ``update``): the estimator
then predicts from the gyro alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import ParameterError

__all__ = ["Estimate", "Estimates", "DerivedEstimates", "Estimator", "ClosureFilter", "given_params", "time_steps",
           "MAX_TIME_S", "check_fields", "next_dt"]

_NAN = float("nan")

#: the largest time stamp magnitude and step the filters take [s], about 317 years: Unix
#: time in seconds fits, a time in ms or ns does not, and far beyond it (1e154 s) a
#: step's covariance overflows to nan
MAX_TIME_S = 1e10


def next_dt(t_i, t_prev, steps_given):
    """The step to sample ``t_i`` in a batch loop: ``(dt, t_prev, ok)``. ``t_i`` is a step
    length if ``steps_given`` (ok if >= 0), else a time stamp (ok if after ``t_prev``);
    the first time stamp of a fresh filter (``t_prev`` nan) gives dt = 0, an update only.
    Every batch loop's rule (the 1-D, model-aided, matched and 3-D kernels); one return, at the
    end: the kernels inline it (estimators/rewrite.py, estimators/flatten.py)."""
    if steps_given:
        dt, t_next, ok = t_i, t_prev, t_i >= 0.0
    elif t_prev == t_prev:
        dt = t_i - t_prev
        t_next, ok = t_i, dt > 0.0
    else:
        dt, t_next, ok = 0.0, t_i, t_i == t_i
    return dt, t_next, ok


class Estimate(NamedTuple):
    """One sample's estimate.

    angle:           tilt angle [deg]
    rate:            tilt rate, the gyro reading less the estimated drift [deg/s]
    drift:           gyro drift (zero-rate offset) [deg/s]
    angle_var:       variance of the angle estimate [deg^2] (nan where the estimator has none)
    drift_var:       variance of the drift estimate [(deg/s)^2]
    innovation:      inclinometer reading less the predicted angle [deg]; nan if no reading was used
    innovation_var:  the innovation's predicted variance [deg^2]
    """

    angle: float
    rate: float
    drift: float
    angle_var: float = _NAN
    drift_var: float = _NAN
    innovation: float = _NAN
    innovation_var: float = _NAN

    @property
    def angle_std(self) -> float:
        """Standard deviation of the angle estimate [deg]."""
        return math.sqrt(self.angle_var)

    @property
    def drift_std(self) -> float:
        """Standard deviation of the drift estimate [deg/s]."""
        return math.sqrt(self.drift_var)


_FIELDS = ("t", "angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")
_DERIVED = ("rate", "angle_var", "drift_var", "innovation", "innovation_var")


@dataclass
class Estimates:
    """A run's estimates, one element per input sample; fields as in :class:`Estimate`.

    A batch ``run`` with fresh outputs returns one whose rate, variances and innovations
    are derived on demand (:class:`DerivedEstimates`)."""

    t: np.ndarray
    angle: np.ndarray
    rate: np.ndarray
    drift: np.ndarray
    angle_var: np.ndarray
    drift_var: np.ndarray
    innovation: np.ndarray
    innovation_var: np.ndarray

    @property
    def angle_std(self) -> np.ndarray:
        return np.sqrt(self.angle_var)

    @property
    def drift_std(self) -> np.ndarray:
        return np.sqrt(self.drift_var)

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls, n: int) -> "Estimates":
        return cls(*(np.full(n, np.nan) for _ in range(8)))

    @classmethod
    def concatenate(cls, parts: list["Estimates"]) -> "Estimates":
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in _FIELDS))


class DerivedEstimates(Estimates):
    """:class:`Estimates` of which only t, angle and drift were written (the two arrays a
    C loop would fill); rate, the variances and the innovations are computed by
    ``derive()`` on the first access of any of them (a second pass of the same compiled
    loop from the same start, so every field has the bits a one-pass run gives). The
    inputs given to ``run`` must stay as they were until then."""

    def __init__(self, t, angle, drift, derive):
        self.__dict__["_v"] = {}
        self.__dict__["_derive"] = derive
        self.t, self.angle, self.drift = t, angle, drift

    def _get(self, name: str) -> np.ndarray:
        v = self._v
        if name not in v:
            full = self._derive()
            for k in _DERIVED:
                v.setdefault(k, getattr(full, k))
            self.__dict__["_derive"] = None
        return v[name]

    def __repr__(self) -> str:
        return f"DerivedEstimates({len(self)} samples)"

    @classmethod
    def concatenate(cls, parts: list[Estimates]) -> Estimates:
        return Estimates.concatenate(parts)


for _name in _DERIVED:
    setattr(DerivedEstimates, _name, property(lambda self, _n=_name: self._get(_n),
                                              lambda self, value, _n=_name: self._v.__setitem__(_n, value)))


def check_fields(params, flags: tuple[str, ...] = (), nonnegative: tuple[str, ...] = ()) -> None:
    """The checks every parameter dataclass makes (a ParameterError naming the field): the
    ``flags`` are true or false, every other field a number (not nan), and the ``nonnegative``
    ones finite and >= 0. A class's own bounds follow in its ``__post_init__``."""
    for name in params.__dataclass_fields__:
        v = getattr(params, name)
        if name in flags:
            if not isinstance(v, bool):
                raise ParameterError(f"{name} must be true or false, got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
            raise ParameterError(f"{name} must be a number, got {v!r}")
    for name in nonnegative:
        v = getattr(params, name)
        if not (math.isfinite(v) and v >= 0):
            raise ParameterError(f"{name} must be a finite number >= 0, got {v!r}")


def given_params(params_class: type, params, kwargs: dict):
    """A filter's parameters from its constructor's arguments: ``params`` (a dataclass with a
    ``replace`` method) with ``kwargs`` replaced, or ``params_class(**kwargs)`` when none is given
    (every filter and reference takes ``(params=None, **kwargs)`` this way)."""
    if params is None:
        return params_class(**kwargs)
    return params.replace(**kwargs) if kwargs else params


def time_steps(t: np.ndarray, t_prev: float | None) -> np.ndarray:
    """Step lengths for samples at times ``t``; the first step is 0 with no previous time,
    so the first sample is a measurement update only."""
    t = np.asarray(t, dtype=float)
    dt = np.empty_like(t)
    if len(t):
        dt[0] = 0.0 if t_prev is None else t[0] - t_prev
        np.subtract(t[1:], t[:-1], out=dt[1:])
        ok = dt > 0
        if t_prev is None:
            ok[0] = True
        if not np.all(ok):
            k = int(np.argmin(ok))
            raise ParameterError(f"time stamps must increase: t[{k}] = {t[k]!r} after {t[k - 1] if k else t_prev!r}")
    return dt


class Estimator:
    """Base of all estimators. Subclasses implement ``update`` and ``reset``; the batch
    ``run`` here loops over ``update``, and fast estimators replace it with a compiled
    loop over the same arithmetic."""

    #: short name used in tables, figures and on the command line
    name: str = "estimator"

    def __init__(self) -> None:
        self._t_prev: float | None = None

    def reset(self) -> None:
        self._t_prev = None

    def update(self, gyro: float, incl: float | None, dt: float) -> Estimate:  # pragma: no cover
        raise NotImplementedError

    def run(self, t, gyro, incl) -> Estimates:
        t = np.asarray(t, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        incl = np.asarray(incl, dtype=float)
        _check_lengths(t, gyro, incl)
        dt = time_steps(t, self._t_prev)
        out = Estimates.empty(len(t))
        out.t[:] = t
        cols = (out.angle, out.rate, out.drift, out.angle_var, out.drift_var, out.innovation, out.innovation_var)
        update = self.update
        for i in range(len(t)):
            e = update(float(gyro[i]), float(incl[i]), float(dt[i]))
            for c, v in zip(cols, e):
                c[i] = v
        if len(t):
            self._t_prev = float(t[-1])
        return out


class ClosureFilter:
    """A filter whose streaming step is a closure over its state: ``update`` is bound per
    instance (no attribute look-ups per sample), and the state is read and written through
    the two functions bound beside it. A subclass gives

    * ``params_class``: its parameter dataclass (with a ``replace`` method);
    * ``_configure()``: what it derives from ``self.params`` once (optional);
    * ``_bind()``: ``(update, get_state, set_state)`` for a fresh state, the state's first
      two entries being the angle [deg] and the drift [deg/s].

    ``Filter(params)``, ``Filter(**fields)`` and ``Filter(params, **changes)`` all work.
    Mix it in before :class:`Estimator` (``class F(ClosureFilter, Estimator)``) where the
    filter is an estimator of gyro and inclinometer; ``reset`` also forgets the last time
    stamp ``_t_prev`` of a batch ``run``."""

    params_class: type = type(None)

    def __init__(self, params=None, **kwargs):
        self.params = given_params(self.params_class, params, kwargs)
        self._configure()
        self.reset()

    def _configure(self) -> None:
        """Derive what the step needs from ``self.params`` (once, before the first reset)."""

    def _bind(self) -> tuple:  # pragma: no cover
        raise NotImplementedError

    def reset(self) -> None:
        """Back to the initial state and covariance."""
        self._t_prev = None
        self.update, self._get_state, self._set_state = self._bind()

    @property
    def angle(self) -> float:
        """Current angle estimate [deg]."""
        return self._get_state()[0]

    @property
    def drift(self) -> float:
        """Current drift estimate [deg/s]."""
        return self._get_state()[1]


def closure_state(update, *names: str) -> tuple:
    """``(update, get_state, set_state)`` of a streaming closure whose state is its nonlocal
    variables ``names``: the getter reads and the setter writes their cells, so ``update``
    stays a plain closure (nothing to index per sample). One name: that variable holds the
    state tuple; several: the state is their values in that order."""
    cells = [update.__closure__[update.__code__.co_freevars.index(n)] for n in names]
    if len(cells) == 1:
        (cell,) = cells

        def get_state():
            return cell.cell_contents

        def set_state(value):
            cell.cell_contents = tuple(value)
    else:
        def get_state():
            return tuple(c.cell_contents for c in cells)

        def set_state(value):
            value = tuple(value)
            if len(value) != len(cells):
                raise ValueError(f"the state has {len(cells)} entries ({', '.join(names)}), got {len(value)}")
            for c, v in zip(cells, value):
                c.cell_contents = v
    return update, get_state, set_state


def _check_lengths(t, gyro, incl) -> None:
    if not (t.ndim == gyro.ndim == incl.ndim == 1 and len(t) == len(gyro) == len(incl)):
        raise ParameterError(f"t, gyro and incl must be 1-D arrays of one length, got shapes "
                             f"{t.shape}, {gyro.shape}, {incl.shape}")
