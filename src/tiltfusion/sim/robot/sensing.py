"""The robot's sensors sample by sample, for closed loop.

:func:`tiltfusion.sensors.models.measure` runs the sensors on a whole trajectory known in
advance; in closed loop the trajectory is made as the loop runs, so :class:`SensorStepper`
does the same work one fine step at a time, with the same sensor parameters and the
same conversions: the analog parts (gyro bandwidth low-pass, drift, inclinometer lag)
advance on every integration sub-step (:meth:`advance`), and every control period the ADC
samples them (:meth:`sample`) with the white and correlated noise, the sensors' own
resolution and clipping, the ADC's clipping and quantisation, and the firmware's linear
conversion back to deg/s and deg. With the noise off it gives ``measure``'s numbers
(``tests/test_robot_sensing.py`` checks it).

One addition that ``measure`` does not have, because its trajectories have no forces: a
gravity-sensing inclinometer on an accelerating body also feels the acceleration. The
inclinometer sits ``sensor_height_m`` above the axle; what it senses along its axis is
``g sin(theta) - (a_axle cos(theta) + h theta'')``, so a robot accelerating forward reads
as leaning back. :meth:`advance` takes that acceleration term; pass 0 for ``measure``'s
pure-angle model.
"""

from __future__ import annotations

import math

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2

from tiltfusion.sensors.models import SensorProfile

__all__ = ["SensorStepper"]


class SensorStepper:
    """Streaming gyro + inclinometer + ADC of one :class:`~tiltfusion.sensors.models.SensorProfile`.

    h_s:        the fine step [s] at which :meth:`advance` is called.
    rng:        noise source; each :meth:`sample` draws exactly two normals, so runs with
                one seed see the same noise whatever the robot does.
    gyro_on_s:  how long the gyro has been powered at t = 0 [s]: its drift is
                ``GyroModel.drift(t + gyro_on_s)`` (0 = a cold start, the paper's warm-up).
    angle0_deg, rate0_dps: the truth at t = 0; the analog filters start settled on it.
    gravity_mps2: converts the acceleration term of :meth:`advance` into an apparent tilt.
    """

    def __init__(self, profile: SensorProfile, h_s: float, rng: np.random.Generator, gyro_on_s: float = 0.0,
                 angle0_deg: float = 0.0, rate0_dps: float = 0.0, gravity_mps2: float = GRAVITY_MPS2):
        self.profile = profile
        g, inc = profile.gyro, profile.inclinometer
        self.rng = rng
        self.gyro_on_s = float(gyro_on_s)
        self._g = gravity_mps2
        self._h = float(h_s)
        self._a_gyro = math.exp(-h_s * 2 * math.pi * g.bandwidth_hz)
        self._a_lag = math.exp(-h_s / inc.lag_s) if inc.lag_s > 0 else 0.0
        ts = profile.adc.ts_s
        self._a_noise = math.exp(-ts / inc.noise_corr_s) if inc.noise_corr_s > 0 else 0.0
        self._s_noise = math.sqrt(1.0 - self._a_noise ** 2)
        self._rw_step = g.drift_rw_dps_per_sqrt_s * math.sqrt(h_s)
        self._sine = inc.sensitivity_law == "sine"
        self._drift_rw = 0.0
        self._t = 0.0
        self.drift_dps = self._drift(0.0)
        self._gyro_analog = rate0_dps + self.drift_dps
        self._incl_analog = self._indicated(angle0_deg, 0.0)
        self._noise = None  # correlated inclinometer noise; the first sample starts it stationary

    def _drift(self, t: float) -> float:
        g = self.profile.gyro
        return (g.drift_c1_dps + g.drift_c2_dps - g.drift_c1_dps * math.exp(-(t + self.gyro_on_s) / g.drift_T_s)
                + self._drift_rw)

    def _indicated(self, angle_deg: float, accel_mps2: float) -> float:
        """What the inclinometer element senses [deg]: the sine law, less the acceleration along its axis."""
        th = math.radians(angle_deg)
        s = math.sin(th) if self._sine else th
        return math.degrees(s - accel_mps2 / self._g)

    def advance(self, t_s: float, angle_deg: float, rate_dps: float, accel_mps2: float = 0.0) -> None:
        """Move the analog parts to time ``t_s`` (one fine step on) with the truth there.

        accel_mps2: acceleration of the inclinometer along its sensitive axis (the body's
        forward axis), ``a_axle cos(theta) + sensor_height theta''``; 0 ignores it.
        """
        self._t = t_s
        if self._rw_step > 0:
            self._drift_rw += self._rw_step * float(self.rng.standard_normal())
        self.drift_dps = d = self._drift(t_s)
        a = self._a_gyro
        self._gyro_analog = a * self._gyro_analog + (1.0 - a) * (rate_dps + d)
        a = self._a_lag
        self._incl_analog = a * self._incl_analog + (1.0 - a) * self._indicated(angle_deg, accel_mps2)

    def sample(self, incl_available: bool = True) -> tuple[float, float | None]:
        """The ADC samples both sensors now: (gyro [deg/s], inclinometer [deg] or None if
        it gives no reading), converted as firmware does. The noise is drawn either way."""
        g, inc, adc = self.profile.gyro, self.profile.inclinometer, self.profile.adc
        n_gyro, white = self.rng.standard_normal(2)
        gyro = self._gyro_analog + n_gyro * g.noise_std_dps
        if g.resolution_dps > 0:
            gyro = round(gyro / g.resolution_dps) * g.resolution_dps
        gyro = min(max(gyro, -g.range_dps), g.range_dps)
        self._noise = white if self._noise is None else self._a_noise * self._noise + self._s_noise * white
        incl = self._incl_analog + self._noise * inc.noise_std_deg
        if inc.resolution_deg > 0:
            incl = round(incl / inc.resolution_deg) * inc.resolution_deg
        incl = min(max(incl, -inc.range_deg), inc.range_deg)
        gyro_dps = _adc_units(adc, g.zero_v + g.sensitivity_v_per_dps * gyro, g.zero_v, g.sensitivity_v_per_dps)
        if not incl_available:
            return gyro_dps, None
        return gyro_dps, _adc_units(adc, inc.zero_v + inc.sensitivity_v_per_deg * incl, inc.zero_v,
                                    inc.sensitivity_v_per_deg)


def _adc_units(adc, volts: float, zero_v: float, sens: float) -> float:
    """The ADC's reading of ``volts`` (clipped to [0, vref], quantised), in the sensor's unit.
    Same arithmetic as ``ADC.sample`` and ``to_units``, on one float."""
    lsb = adc.lsb_v
    counts = min(max(round(volts / lsb), 0), 2 ** adc.bits - 1)
    return (counts * lsb - zero_v) / sens
