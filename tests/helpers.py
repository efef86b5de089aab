"""Helpers several test files (and benchmarks/bench_identify_height.py) share: one place each."""

from __future__ import annotations

import numpy as np


class SensorRecorder:
    """A `simulate_balance` estimator that balances on the true state and records, per step,
    what the IMU and encoders gave: gy [deg/s], ax, az [m/s^2], wheel [rad], the true tilt [deg]."""

    name = "recorder"

    def reset(self):
        self.rows = []

    def step(self, s, dt, truth):
        self.rows.append((s.gy, s.ax, s.az, s.wheel_rad, truth[0]))
        return truth


def recorded_balance(scenario: str, imu, seed: int, robot: str = "small"):
    """The closed-loop run of ``scenario`` (LQR on the true state) with ``imu``, and its
    sensors' rows (n, 5): gy, ax, az, wheel, true tilt (:class:`SensorRecorder`)."""
    from tiltfusion.sim.robot import simulate_balance

    rec = SensorRecorder()
    run = simulate_balance(scenario, rec, "lqr", robot, imu, seed=seed)
    return run, np.array(rec.rows)
