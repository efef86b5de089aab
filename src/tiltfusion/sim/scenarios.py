"""Seeded test scenarios: a true tilt trajectory and what the sensors make of it.

``static``  the paper's Fig. 6: the robot held at balance for 20 s.
``dynamic`` the paper's Fig. 7: a large tilt given by hand (to +30 deg, over to -25 deg,
            a few swings of +-15 deg), with rest before and after; rates up to ~60 deg/s.
``balance`` a balancing-like motion: a small quick sway of a few degrees, as a robot
            under balance control shows.

Trajectories are sums of raised-cosine moves and sinusoids, so the true rate is exact.
The sensors run on a grid 20 times finer than the sampling period (see
:func:`tiltfusion.sensors.models.measure`); the drift starts at power-on, t = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tiltfusion.errors import ParameterError
from tiltfusion.registry import Registry
from tiltfusion.sensors.models import PRESETS, SensorProfile, measure

__all__ = ["Scenario", "SCENARIOS", "SimLog", "simulate", "get_scenario", "check_seed", "check_samples",
           "MAX_SIM_SAMPLES"]

_OVERSAMPLE = 20


@dataclass(frozen=True)
class Scenario:
    """A true tilt trajectory.

    moves:     (start_s, duration_s, delta_deg): a raised-cosine move of delta_deg.
    sines:     (amplitude_deg, frequency_hz, phase_rad): added sinusoids.
    """

    name: str
    description: str
    duration_s: float
    moves: tuple[tuple[float, float, float], ...] = ()
    sines: tuple[tuple[float, float, float], ...] = ()
    angle0_deg: float = 0.0

    def angle(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        a = np.full_like(t, self.angle0_deg)
        for t0, d, delta in self.moves:
            u = np.clip((t - t0) / d, 0.0, 1.0)
            a += delta * 0.5 * (1.0 - np.cos(math.pi * u))
        for amp, f, ph in self.sines:
            a += amp * np.sin(2 * math.pi * f * t + ph)
        return a

    def rate(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        r = np.zeros_like(t)
        for t0, d, delta in self.moves:
            u = (t - t0) / d
            inside = (u > 0) & (u < 1)
            r[inside] += delta * 0.5 * math.pi / d * np.sin(math.pi * u[inside])
        for amp, f, ph in self.sines:
            r += amp * 2 * math.pi * f * np.cos(2 * math.pi * f * t + ph)
        return r


SCENARIOS: Registry = Registry("scenario", {
    "static": Scenario("static", "robot held at balance (paper Fig. 6)", 20.0),
    "dynamic": Scenario(
        "dynamic", "a large tilt given by hand (paper Fig. 7)", 20.0,
        moves=((2.0, 1.5, 30.0), (5.0, 1.5, -55.0), (8.0, 1.0, 25.0),
               (10.0, 1.0, 15.0), (11.0, 1.0, -30.0), (12.0, 1.0, 30.0), (13.0, 1.0, -30.0),
               (14.0, 1.0, 15.0))),
    "balance": Scenario(
        "balance", "balancing-like sway of a few degrees", 60.0,
        sines=((2.0, 0.7, 0.0), (1.0, 1.9, 1.0), (0.5, 3.3, 2.0), (3.0, 0.11, 0.5))),
})


#: the most samples one simulation makes (its fine grid is 20 times that, held in memory)
MAX_SIM_SAMPLES = 250_000


def check_seed(seed) -> int:
    """A seed of numpy's generator: an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def check_samples(duration_s: float, ts_s: float, what: str = "simulation") -> int:
    """The sample count of a simulation of ``duration_s`` at period ``ts_s``: at least 2,
    at most :data:`MAX_SIM_SAMPLES`, else a ParameterError that says the bounds in s."""
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise ParameterError(f"duration must be a positive number of seconds, got {duration_s!r}")
    n = int(round(duration_s / ts_s))
    if n < 2:
        raise ParameterError(f"duration {duration_s:g} s is too short: a {what} needs at least 2 samples, "
                             f"{2 * ts_s:g} s at {1 / ts_s:g} Hz")
    if n > MAX_SIM_SAMPLES:
        raise ParameterError(f"duration {duration_s:g} s is too long: a {what} makes at most "
                             f"{MAX_SIM_SAMPLES:,} samples, {MAX_SIM_SAMPLES * ts_s:g} s at {1 / ts_s:g} Hz "
                             f"(simulate shorter parts with different seeds)")
    return n


def get_scenario(name: str) -> Scenario:
    return SCENARIOS[name]


@dataclass
class SimLog:
    """A simulated log: sampled sensor outputs and the truth at the same instants.

    t [s]; gyro_v, incl_v [V] (after the ADC); gyro [deg/s], incl [deg] (the voltages
    converted with the profile's linear scales, as firmware would); true_angle [deg],
    true_rate [deg/s], true_drift [deg/s].
    """

    scenario: str
    profile: SensorProfile
    seed: int
    t: np.ndarray
    gyro_v: np.ndarray
    incl_v: np.ndarray
    gyro: np.ndarray
    incl: np.ndarray
    true_angle: np.ndarray
    true_rate: np.ndarray
    true_drift: np.ndarray
    columns: tuple[str, ...] = field(default=("t", "gyro", "incl", "gyro_v", "incl_v",
                                              "true_angle", "true_rate", "true_drift"))

    def __len__(self) -> int:
        return len(self.t)

    def as_columns(self) -> dict[str, np.ndarray]:
        return {c: getattr(self, c) for c in self.columns}


def simulate(scenario: str | Scenario, profile: str | SensorProfile = "paper", seed: int = 0,
             duration_s: float | None = None) -> SimLog:
    """Simulate ``scenario`` on the sensors of ``profile`` with a seeded generator."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    prof = PRESETS[profile] if isinstance(profile, str) and profile in PRESETS else profile
    if isinstance(prof, str):
        from tiltfusion.sensors.models import get_profile

        prof = get_profile(prof)
    dur = sc.duration_s if duration_s is None else duration_s
    seed = check_seed(seed)
    ts = prof.adc.ts_s
    n = check_samples(dur, ts)
    dt_fine = ts / _OVERSAMPLE
    t_fine = np.arange(n * _OVERSAMPLE) * dt_fine
    rng = np.random.default_rng(seed)
    m = measure(prof, t_fine, sc.angle(t_fine), sc.rate(t_fine), _OVERSAMPLE, rng)
    return SimLog(scenario=sc.name, profile=prof, seed=seed, t=m["t"], gyro_v=m["gyro_v"], incl_v=m["incl_v"],
                  gyro=prof.gyro.to_units(m["gyro_v"]), incl=prof.inclinometer.to_units(m["incl_v"]),
                  true_angle=m["true_angle"], true_rate=m["true_rate"], true_drift=m["true_drift"])
