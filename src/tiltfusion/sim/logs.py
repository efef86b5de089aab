"""Every simulation `tiltfusion simulate` writes as a log, in one registry
(:data:`SIMULATIONS`): the paper's scenarios through the sensor models (:mod:`.scenarios`),
a 6-axis IMU (:mod:`.imu`), and an accelerometer's tilt on a moving body (:mod:`.pendulum`);
:func:`simulate_file` runs one and writes it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from tiltfusion.errors import ParameterError, setting
from tiltfusion.registry import Registry

__all__ = ["ImuOptions", "SIMULATIONS", "simulate_file"]


@dataclass(frozen=True)
class ImuOptions:
    """What only the `imu` simulation takes: the motion (free, axis, still), the rate [Hz],
    the gyro's and the accelerometer's full scale [deg/s, g] (None: the part's), rest phases."""

    motion: str | None = None
    rate_hz: float | None = None
    gyro_range_dps: float | None = None
    acc_range_g: float | None = None
    rest: bool = True

    def given(self) -> bool:
        return self != ImuOptions()


def _paper(name: str, out: str, seed: int, sensors: str, duration_s: float | None, imu: ImuOptions) -> str:
    from tiltfusion.io.logs import write_csv
    from tiltfusion.io.robot_profile import sensors_of
    from tiltfusion.sim.scenarios import simulate

    log = simulate(name, sensors_of(sensors), seed=seed, duration_s=duration_s)
    write_csv(out, log.as_columns())
    return (f"simulated '{log.scenario}' ({len(log)} samples, {log.t[-1] + log.profile.adc.ts_s:g} s, "
            f"seed {seed}, sensors '{log.profile.name}')")


def _body(name: str, out: str, seed: int, sensors: str, duration_s: float | None, imu: ImuOptions) -> str:
    from tiltfusion.io.logs import write_csv
    from tiltfusion.sim.pendulum import BODY_SCENARIOS

    body = BODY_SCENARIOS[name](60.0 if duration_s is None else duration_s, seed=seed)
    write_csv(out, body.as_columns())
    return (f"simulated '{name}' ({len(body)} samples at 100 Hz, accelerometer tilt at 25 Hz held, "
            f"+-500 deg/s gyro, seed {seed})")


def _imu(name: str, out: str, seed: int, sensors: str, duration_s: float | None, imu: ImuOptions) -> str:
    from tiltfusion.io.logs import write_csv
    from tiltfusion.sim.imu import cli_motion, simulate_imu

    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise ParameterError(f"{setting('duration_s')} must be a positive number of seconds, got {duration_s}")
    dur = 20.0 if duration_s is None else duration_s
    rate = 100.0 if imu.rate_hz is None else imu.rate_hz
    m = cli_motion(imu.motion or "free", dur, "mpu6050" if sensors == "paper" else sensors,
                   gyro_range_dps=imu.gyro_range_dps, acc_range_g=imu.acc_range_g, rest=imu.rest)
    log = simulate_imu(dur, rate, m, seed=seed)
    write_csv(out, log.as_columns())
    return (f"simulated 'imu' ({len(log)} samples at {rate:g} Hz, seed {seed}, {imu.motion or 'free'} motion, "
            f"sensors '{m.sensor.name}' +-{m.sensor.gyro_range_dps:g} deg/s +-{m.sensor.acc_range_g:g} g)")


def _simulations() -> Registry:
    from tiltfusion.sim.pendulum import BODY_SCENARIOS
    from tiltfusion.sim.scenarios import SCENARIOS

    return Registry("scenario", {**dict.fromkeys(SCENARIOS, _paper), "imu": _imu,
                                 **dict.fromkeys(BODY_SCENARIOS, _body)})


#: scenario name -> the function that simulates it into a log file
SIMULATIONS: Registry = _simulations()
Simulation = Callable[[str, str, int, str, "float | None", ImuOptions], str]


def simulate_file(scenario: str, out: str, *, seed: int = 0, sensors: str = "paper", duration_s: float | None = None,
                  imu: ImuOptions = ImuOptions()) -> str:
    """Simulate ``scenario`` (a name of :data:`SIMULATIONS`) and write it as a log to ``out``
    (with the truth in extra columns); ``sensors`` a preset or profile (for `imu` a 6-axis
    part; the default `paper` means the MPU-6050 there), ``duration_s`` None for the
    scenario's own. Returns what was simulated, in words."""
    run = SIMULATIONS[scenario]
    if run is not _imu and imu.given():
        raise ParameterError(f"{setting('motion')}, {setting('rate_hz')}, {setting('gyro_range_dps')}, "
                             f"{setting('acc_range_g')} and {setting('rest', False)} are for `simulate imu`")
    return run(scenario, out, seed, sensors, duration_s, imu)
