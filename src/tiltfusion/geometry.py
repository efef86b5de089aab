"""Geometry, written once: standard gravity, the quaternion product and the tilt errors.

Quaternions are sensor-to-earth, (..., 4) arrays w x y z (Hamilton). The bottom layer: it
imports nothing of tiltfusion, and every module that needs g or a quaternion takes it from here.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GRAVITY_MPS2", "quat_mul", "quat_mul_terms", "quat_exp", "quat_matrix", "quat_up", "tilt_error_deg",
           "inclination_error_deg"]

#: standard gravity [m/s^2] (CGPM 1901): the sensors' g unit and every model's default gravity
GRAVITY_MPS2 = 9.80665


def quat_mul_terms(aw, ax, ay, az, bw, bx, by, bz):
    """The Hamilton product a b, component by component: w, x, y, z. Plain arithmetic, so
    it takes floats or arrays, and numba or the flattener (estimators/flatten.py) inline it
    into compiled loops (the 3-D step, its smoother)."""
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions w x y z."""
    return np.stack(quat_mul_terms(*np.moveaxis(np.asarray(a, dtype=float), -1, 0),
                                   *np.moveaxis(np.asarray(b, dtype=float), -1, 0)), -1)


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation vectors (..., 3) [rad]."""
    r = np.asarray(rotvec, dtype=float)
    th = np.linalg.norm(r, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(th > 1e-12, np.sin(0.5 * th) / np.where(th > 0, th, 1.0), 0.5 - th * th / 48.0)
    return np.concatenate([np.cos(0.5 * th)[..., None], r * s[..., None]], -1)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices R (..., 3, 3) of unit sensor-to-earth quaternions: R v is the
    sensor-frame vector v in the earth frame."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def quat_up(q: np.ndarray) -> np.ndarray:
    """The earth's up (z) seen in the sensor frame, R' e_z (R's last row), of sensor-to-earth
    quaternions."""
    return quat_matrix(q)[..., 2, :]


def tilt_error_deg(up_est: np.ndarray, up_true: np.ndarray) -> np.ndarray:
    """Angle between two up vectors [deg]: the inclination error (atan2: exact at small angles)."""
    a, b = np.asarray(up_est, dtype=float), np.asarray(up_true, dtype=float)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def inclination_error_deg(q_est: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """BROAD's inclination error [deg] of sensor-to-earth quaternions (w x y z)."""
    e = quat_mul(q_est, np.asarray(q_ref, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0]))
    return np.degrees(2.0 * np.arccos(np.clip(np.sqrt(e[:, 0] ** 2 + e[:, 3] ** 2), 0.0, 1.0)))
