"""The IMU's latency on BROAD trials: the inclination error of a Tilt3D run with each latency
of a grid compensated (tiltfusion.estimators.latency), and the latency that fits a set of
trials best. ``tiltfusion bench broad`` fits each trial's on the *other* trials' reference
(leave-one-out): the latency belongs to the recording (the IMU's low-pass filter, the clock
offset against the optical system), and the log alone does not tell it. A trial is a
:class:`~tiltfusion.experiments.broad.BroadTrial`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tiltfusion.geometry import inclination_error_deg

__all__ = ["LATENCY_GRID_S", "tilt3d_run", "latency_table", "fit_latency"]

#: the latencies tried [s]: 0 to 10 ms (three samples at BROAD's 286 Hz) in 0.1-ms steps
LATENCY_GRID_S = tuple(np.round(np.arange(0.0, 10.05e-3, 0.1e-3), 7))


def tilt3d_run(tr, offline: bool):
    """Tilt3D's defaults on a trial: the online filter, or the smoother (``offline``)."""
    from tiltfusion.estimators.tilt3d import Tilt3D

    return (Tilt3D().smooth if offline else Tilt3D().run)(tr.t, tr.gyro, tr.acc)


def latency_table(tr, est, offline: bool, grid=LATENCY_GRID_S) -> np.ndarray:
    """The inclination RMSE [deg] of a Tilt3D run ``est`` on a trial with each latency of
    ``grid`` compensated (tiltfusion.estimators.latency)."""
    from tiltfusion.estimators.latency import compensate_latency

    out = np.empty(len(grid))
    for k, lat in enumerate(grid):
        e = dataclasses.replace(est, quat=est.quat.copy(), up=est.up.copy())
        q = compensate_latency(e, tr.gyro, lat, offline=offline).quat
        out[k] = np.sqrt(np.mean(inclination_error_deg(q, tr.quat_ref)[tr.scored] ** 2))
    return out


def fit_latency(tables: list[np.ndarray], grid=LATENCY_GRID_S) -> float:
    """The latency [s] of ``grid`` with the least mean RMSE over trials (their latency_table rows)."""
    return float(grid[int(np.argmin(np.mean(tables, axis=0)))])
