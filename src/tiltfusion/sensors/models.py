"""Sensor models: what the robot's gyro, inclinometer and ADC make of a true tilt.

Each model goes both ways. Forward (``to_volts``; :func:`measure` for a whole trajectory
on a fine grid) turns a true trajectory into the voltages the sensor puts out; backward
(``to_units``) turns a voltage into the physical unit the way a user's firmware does,
with the datasheet's linear scale and the profile's zero voltage. Whatever the forward model adds that the linear scale does not
undo (drift, noise, lag, the sensitivity loss at large tilt, quantisation) is the error
the estimators have to deal with.

Units are in the field names: ``_v`` volts, ``_dps`` degrees per second, ``_deg``
degrees, ``_s`` seconds, ``_hz`` hertz.

The physics is written once here for :func:`measure` (a whole trajectory, numpy) and for
the closed loop's :class:`tiltfusion.sim.robot.sensing.SensorStepper` (one sample at a
time): the laws (``GyroModel.drift``, ``InclinometerModel.indicated``), the sensors' own
output (``reading``: resolution and range), the ADC (``ADC.sample``) and the volts
conversions take a float or an array; on a float they use :mod:`math`, ~20x faster than
a numpy ufunc on one number. The filter coefficients (:func:`lowpass_pole`,
``InclinometerModel.noise_ar1``) are shared; the one-line recurrences they drive are
``scipy.signal.lfilter`` here and a multiply-add in the stepper.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tiltfusion.errors import InputError, ParameterError
from tiltfusion.files import read_toml, toml_table, write_toml
from tiltfusion.registry import Registry

__all__ = [
    "ADC", "GyroModel", "InclinometerModel", "SensorProfile", "PRESETS", "register_preset",
    "get_profile", "load_profile", "save_profile", "profile_from_dict",
]


def _check(cond: bool, what: str) -> None:
    if not cond:
        raise ParameterError(what)


def _one(x) -> bool:
    """One sample (the streaming path): math, not numpy, on it."""
    return isinstance(x, float)


def _arr(x):
    return x if isinstance(x, float) else np.asarray(x, dtype=float)


def lowpass_pole(dt_s: float, tau_s: float) -> float:
    """Pole ``a`` of ``tau*y' + y = x`` discretised exactly over ``dt_s`` (``x`` held):
    ``y <- a*y + (1-a)*x``; 0 (no lag) when ``tau_s <= 0``."""
    return math.exp(-dt_s / tau_s) if tau_s > 0 else 0.0


def quantise_clip(x, resolution: float, limit: float):
    """A sensor's own output: rounded to its ``resolution`` (0 = none; half to even, as
    ``np.rint``) and clipped to ``+-limit``."""
    if _one(x):
        if resolution > 0:
            x = round(x / resolution) * resolution
        return min(max(x, -limit), limit)
    if resolution > 0:
        x = np.rint(x / resolution) * resolution
    return np.clip(x, -limit, limit)


def first_order_lowpass(x: np.ndarray, dt: float, tau: float, x0: float | None = None) -> np.ndarray:
    """Exact discretisation of ``tau*y' + y = x`` for ``x`` held over each step."""
    if tau <= 0:
        return np.asarray(x, dtype=float).copy()
    from scipy.signal import lfilter

    a = lowpass_pole(dt, tau)
    x = np.asarray(x, dtype=float)
    zi = [a * (x[0] if x0 is None else x0)]
    y, _ = lfilter([1.0 - a], [1.0, -a], x, zi=zi)
    return y


@dataclass(frozen=True)
class ADC:
    """Analog-to-digital converter sampling both sensors every ``ts_s`` seconds.

    bits:    resolution; 12 bits over 5 V is 1.22 mV a count, i.e. 0.061 deg/s of the
             CRS03 and 0.022 deg of the WQ90.
    vref_v:  full-scale voltage; readings are clipped to [0, vref_v].
    ts_s:    sampling period, the paper's Ts = 0.02 s (50 Hz).
    """

    bits: int = 12
    vref_v: float = 5.0
    ts_s: float = 0.02

    def __post_init__(self):
        _check(isinstance(self.bits, int) and 1 <= self.bits <= 32, f"adc.bits must be 1..32, got {self.bits!r}")
        _check(self.vref_v > 0, f"adc.vref_v must be positive, got {self.vref_v!r} V")
        _check(self.ts_s > 0, f"adc.ts_s must be positive, got {self.ts_s!r} s")

    @property
    def lsb_v(self) -> float:
        """One count in volts."""
        return self.vref_v / (2 ** self.bits - 1)

    def volts_to_counts(self, v):
        if _one(v):
            return min(max(round(v / self.lsb_v), 0), 2 ** self.bits - 1)
        return np.clip(np.rint(np.asarray(v, dtype=float) / self.lsb_v), 0, 2 ** self.bits - 1).astype(np.int64)

    def counts_to_volts(self, counts):
        if isinstance(counts, int):
            return counts * self.lsb_v
        return np.asarray(counts, dtype=float) * self.lsb_v

    def sample(self, v):
        """What the converter reports, in volts: clipped to its range and quantised."""
        return self.counts_to_volts(self.volts_to_counts(v))


@dataclass(frozen=True)
class GyroModel:
    """Single-axis rate gyro; defaults are the paper's Silicon Sensing CRS03.

    Output ``v = zero_v + sensitivity_v_per_dps * (rate + drift + noise)``, band-limited,
    quantised and clipped. ``to_units`` inverts it with the nominal zero, so the drift
    shows up in deg/s, as it does for the paper's robot (Fig. 5).

    zero_v:                 output at zero rate and zero drift (datasheet: 2.5 V at 5 V supply, 23 degC).
    sensitivity_v_per_dps:  scale factor, 20 mV/(deg/s).
    range_dps:              measuring range; the output clips at +-range_dps.
    resolution_dps:         smallest step of the output, 0.05 deg/s (datasheet, 0-10 Hz).
    bandwidth_hz:           -3 dB bandwidth of the output, modelled as a first-order low-pass (10 Hz).
    noise_std_dps:          standard deviation of the white noise in each sample.
    drift_T_s, drift_c1_dps, drift_c2_dps:
                            first-order drift of the paper's eq. (2): b' = (C1 + C2)/T - b/T,
                            b(0) = C2, i.e. b(t) = C1 + C2 - C1 exp(-t/T). The defaults make the
                            integrated rate reach 57.3 deg near 14 s and the drift about 5 deg/s,
                            as the paper reports for its robot at rest.
    drift_rw_dps_per_sqrt_s: standard deviation growth of an extra random-walk drift.
    """

    zero_v: float = 2.5
    sensitivity_v_per_dps: float = 0.020
    range_dps: float = 100.0
    resolution_dps: float = 0.05
    bandwidth_hz: float = 10.0
    noise_std_dps: float = 0.1
    drift_T_s: float = 12.0
    drift_c1_dps: float = 1.5
    drift_c2_dps: float = 3.5
    drift_rw_dps_per_sqrt_s: float = 0.0

    def __post_init__(self):
        _check(self.sensitivity_v_per_dps > 0, f"gyro.sensitivity_v_per_dps must be positive, got {self.sensitivity_v_per_dps!r}")
        _check(self.range_dps > 0, f"gyro.range_dps must be positive, got {self.range_dps!r}")
        _check(self.resolution_dps >= 0, "gyro.resolution_dps must be >= 0")
        _check(self.bandwidth_hz > 0, "gyro.bandwidth_hz must be positive")
        _check(self.noise_std_dps >= 0, "gyro.noise_std_dps must be >= 0")
        _check(self.drift_T_s > 0, "gyro.drift_T_s must be positive (use a large value for a constant drift)")
        _check(self.drift_rw_dps_per_sqrt_s >= 0, "gyro.drift_rw_dps_per_sqrt_s must be >= 0")

    @property
    def tau_s(self) -> float:
        """Time constant of the bandwidth's first-order low-pass."""
        return 1.0 / (2 * math.pi * self.bandwidth_hz)

    def drift(self, t_s):
        """Deterministic part of the drift at time ``t_s`` after power-on, eq. (2) solved."""
        e = math.exp(-t_s / self.drift_T_s) if _one(t_s) else np.exp(-np.asarray(t_s, dtype=float) / self.drift_T_s)
        return self.drift_c1_dps + self.drift_c2_dps - self.drift_c1_dps * e

    def drift_steps(self, white, dt_s: float):
        """Increments of the random-walk drift over steps of ``dt_s`` from standard normals ``white``."""
        return white * self.drift_rw_dps_per_sqrt_s * math.sqrt(dt_s)

    def reading(self, rate_dps):
        """The gyro's own output of an analog rate: its resolution and its range."""
        return quantise_clip(rate_dps, self.resolution_dps, self.range_dps)

    def to_volts(self, rate_dps):
        return self.zero_v + self.sensitivity_v_per_dps * _arr(rate_dps)

    def to_units(self, volts):
        return (_arr(volts) - self.zero_v) / self.sensitivity_v_per_dps

    def output_range_v(self) -> tuple[float, float]:
        return (float(self.to_volts(-self.range_dps)), float(self.to_volts(self.range_dps)))


@dataclass(frozen=True)
class InclinometerModel:
    """Single-axis inclinometer; defaults are the paper's WQ90 on its 0-5 V output.

    The datasheet scale is linear, 0-5 V over +-45 deg, so ``to_units`` is linear. The
    sensing element feels gravity, whose component along it goes as sin(angle), so the
    forward model uses ``sensitivity_law = "sine"``: the indicated angle is
    ``degrees(sin(angle))``; at 45 deg it reads 40.5 deg. That is how "the sensitivity
    falls at large tilt" is modelled; ``"linear"`` turns it off.

    zero_v:               output at zero tilt (the paper measures it at balance, Fig. 4).
    v_min_v, v_max_v:     output span matching -range_deg..+range_deg.
    range_deg:            measuring range; the output clips at +-range_deg.
    resolution_deg:       smallest step of the output (0.01 deg).
    lag_s:                time constant of the slow dynamic response (first-order).
    noise_std_deg:        standard deviation of the output noise.
    noise_corr_s:         correlation time of that noise (first-order Gauss-Markov); 0 is white.
                          With white noise the paper's two inclinometer figures (0.5 deg angle
                          error, 23 deg/s differentiated error) cannot both hold: see results.md.
    """

    zero_v: float = 2.5
    v_min_v: float = 0.0
    v_max_v: float = 5.0
    range_deg: float = 45.0
    resolution_deg: float = 0.01
    lag_s: float = 0.15
    noise_std_deg: float = 0.15
    noise_corr_s: float = 0.035
    sensitivity_law: str = "sine"

    def __post_init__(self):
        _check(self.v_max_v > self.v_min_v, "inclinometer.v_max_v must be above v_min_v")
        _check(self.range_deg > 0, f"inclinometer.range_deg must be positive, got {self.range_deg!r}")
        _check(self.resolution_deg >= 0, "inclinometer.resolution_deg must be >= 0")
        _check(self.lag_s >= 0, "inclinometer.lag_s must be >= 0")
        _check(self.noise_std_deg >= 0, "inclinometer.noise_std_deg must be >= 0")
        _check(self.noise_corr_s >= 0, "inclinometer.noise_corr_s must be >= 0")
        _check(self.sensitivity_law in ("sine", "linear"),
               f"inclinometer.sensitivity_law must be 'sine' or 'linear', got {self.sensitivity_law!r}")

    @property
    def sensitivity_v_per_deg(self) -> float:
        return (self.v_max_v - self.v_min_v) / (2.0 * self.range_deg)

    def indicated(self, angle_deg, accel_g: float = 0.0):
        """The angle the element senses, before lag and noise.

        accel_g: acceleration along the sensitive axis in g (the closed loop's moving
        body); it reads as a tilt the other way, ``asin``'s argument less ``accel_g``.
        """
        if _one(angle_deg):
            if self.sensitivity_law == "sine":
                return math.degrees(math.sin(math.radians(angle_deg)) - accel_g)
            return angle_deg - math.degrees(accel_g)
        a = np.asarray(angle_deg, dtype=float)
        if self.sensitivity_law == "sine":
            return np.degrees(np.sin(np.radians(a)) - accel_g)
        return a - np.degrees(accel_g)

    def noise_ar1(self, ts_s: float) -> tuple[float, float]:
        """``(a, s)`` of the correlated noise sampled every ``ts_s``: ``n <- a*n + s*w`` with
        standard normals ``w`` keeps unit variance; ``(0, 1)`` is white."""
        if self.noise_corr_s <= 0:
            return 0.0, 1.0
        a = math.exp(-ts_s / self.noise_corr_s)
        return a, math.sqrt(1 - a * a)

    def reading(self, angle_deg):
        """The inclinometer's own output of an analog angle: its resolution and its range."""
        return quantise_clip(angle_deg, self.resolution_deg, self.range_deg)

    def to_volts(self, angle_deg):
        return self.zero_v + self.sensitivity_v_per_deg * _arr(angle_deg)

    def to_units(self, volts):
        return (_arr(volts) - self.zero_v) / self.sensitivity_v_per_deg


@dataclass(frozen=True)
class SensorProfile:
    """The sensors of one robot: gyro, inclinometer and the ADC that samples them.

    ``source`` says where the values came from (``preset``, ``calibrated``, ...) and
    ``created`` when; both are written to the TOML file.
    """

    name: str = "paper"
    gyro: GyroModel = field(default_factory=GyroModel)
    inclinometer: InclinometerModel = field(default_factory=InclinometerModel)
    adc: ADC = field(default_factory=ADC)
    source: str = "preset"
    created: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "profile": {"name": self.name, "source": self.source,
                        "created": self.created or _dt.date.today().isoformat()},
            "gyro": dataclasses.asdict(self.gyro),
            "inclinometer": dataclasses.asdict(self.inclinometer),
            "adc": dataclasses.asdict(self.adc),
        }


PRESETS: Registry = Registry("sensor preset", {
    # WQ90 inclinometer + CRS03 gyro + 12-bit ADC at Ts = 0.02 s, noise and drift set so
    # that the raw sensors behave as the paper reports (see docs/model.md).
    "paper": SensorProfile(name="paper"),
    # the same parts with no noise, drift, lag or quantisation: for checking estimators
    "ideal": SensorProfile(
        name="ideal",
        gyro=GyroModel(resolution_dps=0.0, noise_std_dps=0.0, drift_c1_dps=0.0, drift_c2_dps=0.0,
                       bandwidth_hz=1e6),
        inclinometer=InclinometerModel(resolution_deg=0.0, lag_s=0.0, noise_std_deg=0.0,
                                       noise_corr_s=0.0, sensitivity_law="linear"),
        adc=ADC(bits=32),
    ),
    # a user's log of unknown sensors (the default of filter, tune and calibrate): a linear
    # inclinometer, ranges only at physical plausibility (no MEMS gyro reaches 10,000 deg/s),
    # no lag, drift or quantisation assumed; the tuner decides the sine law, the lag and the
    # correlated noise from the log itself
    "generic": SensorProfile(
        name="generic",
        gyro=GyroModel(range_dps=10000.0, resolution_dps=0.0, bandwidth_hz=1e6, drift_c1_dps=0.0,
                       drift_c2_dps=0.0),
        inclinometer=InclinometerModel(range_deg=180.0, resolution_deg=0.0, lag_s=0.0, noise_corr_s=0.0,
                                       sensitivity_law="linear"),
        adc=ADC(bits=32),
    ),
}, label="presets", hint="; or give a .toml profile")

#: the profile of a log given with no --sensors (filter, tune, calibrate)
DEFAULT_LOG_PROFILE = "generic"


def register_preset(profile: SensorProfile) -> SensorProfile:
    """Add a preset to the registry under its name (what --sensors NAME finds)."""
    return PRESETS.add(profile.name, profile)


def _register_datasheets() -> None:
    from .presets import DATASHEETS, profile_from_datasheet

    for name, ds in DATASHEETS.items():
        register_preset(profile_from_datasheet(name, ds))


_register_datasheets()


def get_profile(name_or_path: str | Path) -> SensorProfile:
    """A preset by name, or a profile read from a TOML file."""
    return PRESETS.named_or_file(name_or_path, load_profile)


_SECTIONS = {"gyro": GyroModel, "inclinometer": InclinometerModel, "adc": ADC}


def profile_from_dict(data: dict[str, Any], file: str | None = None) -> SensorProfile:
    """Build a profile from parsed TOML, naming the file and key of anything wrong.

    Sections other than [profile], [gyro], [inclinometer] and [adc] are left for other
    parts of tiltfusion: tiltfusion.io.robot_profile reads and checks the whole file ([filter],
    [calibration], [tuning], ...).
    """
    meta = data.get("profile", {})
    if not isinstance(meta, dict):
        raise InputError(file, f"[profile] must be a table, got profile = {meta!r}")
    kwargs: dict[str, Any] = {}
    for section, cls in _SECTIONS.items():
        vals = toml_table(data, section, cls, file)
        try:
            kwargs[section] = cls(**vals)
        except ParameterError as e:
            raise InputError(file, str(e)) from None
    prof = SensorProfile(name=str(meta.get("name", Path(file).stem if file else "custom")),
                         source=str(meta.get("source", "file")), created=str(meta.get("created", "")),
                         **kwargs)
    base = PRESETS.get(prof.name)
    if file and base is not None and (base.gyro, base.inclinometer, base.adc) != (prof.gyro, prof.inclinometer, prof.adc):
        # an edited copy of a preset is not that preset: it goes by its file's name
        prof = dataclasses.replace(prof, name=Path(file).stem, source=f"edited from preset '{prof.name}'")
    return prof


def load_profile(path: str | Path) -> SensorProfile:
    return profile_from_dict(read_toml(path), str(path))


def save_profile(profile: SensorProfile, path: str | Path, extra: dict[str, Any] | None = None) -> None:
    """Write a profile as TOML, whole or not at all."""
    data = profile.to_dict()
    if extra:
        data.update(extra)
    write_toml(path, data, "# tiltfusion sensor profile; units are in the key names (_v volts, _dps deg/s, _deg deg, "
                           "_s s, _hz Hz)\n")


def measure(profile: SensorProfile, t_fine_s: np.ndarray, angle_deg: np.ndarray, rate_dps: np.ndarray,
            every: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Run the sensors on a true trajectory given on a fine uniform grid.

    The analog parts (the gyro's bandwidth, the inclinometer's lag, the drift) run on the
    fine grid; every ``every``-th point is sampled by the ADC, where the white and the
    correlated noise, the sensors' own resolution and their clipping are applied.

    Returns the sampled ``t``, ``gyro_v``, ``incl_v`` and the truth at those instants:
    ``true_angle``, ``true_rate``, ``true_drift``.
    """
    g, inc, adc = profile.gyro, profile.inclinometer, profile.adc
    t_fine_s = np.asarray(t_fine_s, dtype=float)
    dt_fine = float(t_fine_s[1] - t_fine_s[0])
    idx = np.arange(0, len(t_fine_s), every)
    n = len(idx)

    drift = g.drift(t_fine_s)
    if g.drift_rw_dps_per_sqrt_s > 0:
        steps = g.drift_steps(rng.standard_normal(len(t_fine_s)), dt_fine)
        steps[0] = 0.0
        drift = drift + np.cumsum(steps)
    analog = first_order_lowpass(rate_dps + drift, dt_fine, g.tau_s)
    gyro = g.reading(analog[idx] + rng.standard_normal(n) * g.noise_std_dps)

    lagged = first_order_lowpass(inc.indicated(angle_deg), dt_fine, inc.lag_s)
    ts = dt_fine * every
    white = rng.standard_normal(n)
    if inc.noise_corr_s > 0:
        a, s = inc.noise_ar1(ts)
        from scipy.signal import lfilter

        # stationary start: noise[0] = white[0]
        noise = lfilter([s], [1.0, -a], white, zi=[(1 - s) * white[0]])[0]
    else:
        noise = white
    incl = inc.reading(lagged[idx] + noise * inc.noise_std_deg)

    return {
        "t": t_fine_s[idx],
        "gyro_v": adc.sample(g.to_volts(gyro)),
        "incl_v": adc.sample(inc.to_volts(incl)),
        "true_angle": np.asarray(angle_deg, dtype=float)[idx],
        "true_rate": np.asarray(rate_dps, dtype=float)[idx],
        "true_drift": drift[idx],
    }
