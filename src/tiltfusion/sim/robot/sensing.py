"""The robot's sensors sample by sample, for closed loop.

:func:`tiltfusion.sensors.models.measure` runs the sensors on a whole trajectory known in
advance; in closed loop the trajectory is made as the loop runs, so :class:`SensorStepper`
does the same work one fine step at a time, with the same sensor parameters and the
same conversions: the analog parts (gyro bandwidth low-pass, drift, inclinometer lag)
advance on every integration sub-step (:meth:`advance`), and every control period the ADC
samples them (:meth:`sample`) with the white and correlated noise, the sensors' own
resolution and clipping, the ADC's clipping and quantisation, and the firmware's linear
conversion back to deg/s and deg. The physics is ``measure``'s own: the laws, the
sensors' resolution and range, the ADC and the conversions are the model classes'
methods on one float, the low-pass and noise coefficients theirs; only the one-line
recurrences are written out here. With the noise off it gives ``measure``'s numbers
(``tests/test_robot_sensing.py`` checks it).

One addition that ``measure`` does not have, because its trajectories have no forces: a
gravity-sensing inclinometer on an accelerating body also feels the acceleration. The
inclinometer sits ``sensor_height_m`` above the axle; what it senses along its axis is
``g sin(theta) - (a_axle cos(theta) + h theta'')``, so a robot accelerating forward reads
as leaning back. :meth:`advance` takes that acceleration term; pass 0 for ``measure``'s
pure-angle model.
"""

from __future__ import annotations


import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2

from tiltfusion.sensors.models import SensorProfile, lowpass_pole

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
        self._a_gyro = lowpass_pole(h_s, g.tau_s)
        self._a_lag = lowpass_pole(h_s, inc.lag_s)
        self._a_noise, self._s_noise = inc.noise_ar1(profile.adc.ts_s)
        self._walk = g.drift_rw_dps_per_sqrt_s > 0
        self._law, self._sensed = g.drift, inc.indicated  # bound once: advance runs every fine step
        self._drift_rw = 0.0
        self._t = 0.0
        self.drift_dps = self._drift(0.0)
        self._gyro_analog = rate0_dps + self.drift_dps
        self._incl_analog = inc.indicated(float(angle0_deg))
        self._noise = None  # correlated inclinometer noise; the first sample starts it stationary

    def _drift(self, t: float) -> float:
        return self._law(float(t) + self.gyro_on_s) + self._drift_rw

    def advance(self, t_s: float, angle_deg: float, rate_dps: float, accel_mps2: float = 0.0) -> None:
        """Move the analog parts to time ``t_s`` (one fine step on) with the truth there.

        accel_mps2: acceleration of the inclinometer along its sensitive axis (the body's
        forward axis), ``a_axle cos(theta) + sensor_height theta''``; 0 ignores it.
        """
        self._t = t_s
        if self._walk:
            self._drift_rw += self.profile.gyro.drift_steps(float(self.rng.standard_normal()), self._h)
        self.drift_dps = d = self._drift(t_s)
        a = self._a_gyro
        self._gyro_analog = a * self._gyro_analog + (1.0 - a) * (rate_dps + d)
        a = self._a_lag
        sensed = self._sensed(float(angle_deg), accel_mps2 / self._g)
        self._incl_analog = a * self._incl_analog + (1.0 - a) * sensed

    def sample(self, incl_available: bool = True) -> tuple[float, float | None]:
        """The ADC samples both sensors now: (gyro [deg/s], inclinometer [deg] or None if
        it gives no reading), converted as firmware does. The noise is drawn either way."""
        g, inc, adc = self.profile.gyro, self.profile.inclinometer, self.profile.adc
        n_gyro, white = (float(x) for x in self.rng.standard_normal(2))
        gyro = g.reading(self._gyro_analog + n_gyro * g.noise_std_dps)
        self._noise = white if self._noise is None else self._a_noise * self._noise + self._s_noise * white
        incl = inc.reading(self._incl_analog + self._noise * inc.noise_std_deg)
        gyro_dps = g.to_units(adc.sample(g.to_volts(gyro)))
        if not incl_available:
            return gyro_dps, None
        return gyro_dps, inc.to_units(adc.sample(inc.to_volts(incl)))
