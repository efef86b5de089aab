"""What both closed loops do alike each control period (:func:`.closedloop.simulate_balance`
on the paper's sensors, :func:`.imu_loop.simulate_imu_loop` on a MEMS IMU): the columns they
record, the wheel encoders as the firmware reads them, and the controller's voltages checked
and clipped to the battery. The loops differ in how they sense and estimate."""

from __future__ import annotations

import math

from tiltfusion.errors import ParameterError

__all__ = ["COLUMNS", "Encoders", "command"]

#: the columns of a run, one row a control period (BalanceRun's fields, by these short names)
COLUMNS = ("t", "tilt", "rate", "est", "est_rate", "gyro", "incl", "vl", "vr", "travel", "travel_ref", "wheel",
           "yaw", "x", "y", "push")


class Encoders:
    """The wheel encoders: each wheel's angle against the body [rad], whole counts of
    ``2 pi / counts_per_rev``, and their rates over the period ``ts_s`` (0 at the first read)."""

    def __init__(self, counts_per_rev: int, k_yaw: float, ts_s: float):
        self.q = 2 * math.pi / counts_per_rev
        self.k = k_yaw
        self.ts = ts_s
        self.prev = None

    def read(self, phi: float, psi: float, th: float) -> tuple[float, float, float, float]:
        """(left, right, left rate, right rate) at the wheels' mean angle ``phi``, heading ``psi``
        and tilt ``th`` [rad]."""
        q, floor = self.q, math.floor
        enc_l = floor((phi - self.k * psi - th) / q) * q
        enc_r = floor((phi + self.k * psi - th) / q) * q
        if self.prev is None:
            rate_l = rate_r = 0.0
        else:
            rate_l = (enc_l - self.prev[0]) / self.ts
            rate_r = (enc_r - self.prev[1]) / self.ts
        self.prev = (enc_l, enc_r)
        return enc_l, enc_r, rate_l, rate_r


def command(ctrl, obs, name: str, vmax: float) -> tuple[float, float]:
    """The controller's (left, right) voltages for the observation ``obs``, clipped to
    +-``vmax`` [V]; a voltage that is not a number is the controller's fault, said so."""
    vl, vr = ctrl(obs)
    if not (vl == vl and vr == vr):
        raise ParameterError(f"controller '{name}' returned a voltage that is not a number at t = {obs.t_s:g} s")
    return min(max(vl, -vmax), vmax), min(max(vr, -vmax), vmax)
