"""Plain references of the fast filters, written to be read, not to be fast.

Each class here takes the same constructor arguments as its fast counterpart and its
``run(...)`` returns the same :class:`~tiltfusion.estimators.base.Estimates`, but it is the
textbook Kalman filter in dense NumPy matrices: a state vector ``x``, its covariance ``P``,
the transition ``F``, the process noise ``Q``, the measurement row ``H``, the gain ``K``
and the Joseph-form covariance update. No code generation, no numba, no closures. The tests
hold every fast path (numba batch, streaming closure, C export) equal to these per step on
noisy data where the update acts; ``python -m tiltfusion.reference`` prints the same check.

Units as everywhere: angles deg, rates deg/s, time s, variances in those units squared.

One module a family: ``single_axis`` (TiltKalman, AdaptiveTiltKalman), ``matched``
(MatchedFilter), ``model_aided`` (ModelAidedTilt), ``tilt3d`` (Tilt3D, the error-state filter of a
6-axis IMU). A module here may import
``estimators`` (for the parameter dataclasses and the fast classes it is compared with), ``geometry``
and numpy; nothing above it imports it except the tests and ``experiments``.
"""

from __future__ import annotations

from .matched import ReferenceMatchedFilter, compare_matched
from .model_aided import ReferenceModelAided, compare_model_aided
from .single_axis import ReferenceAdaptiveTiltKalman, ReferenceTiltKalman, compare_single_axis, noisy_log
from .tilt3d import ReferenceTilt3D, compare_tilt3d, noisy_imu_log

__all__ = ["ReferenceTiltKalman", "ReferenceAdaptiveTiltKalman", "ReferenceMatchedFilter", "ReferenceModelAided",
           "ReferenceTilt3D", "compare", "noisy_log", "noisy_imu_log"]

# one comparison per family of filters; each returns {path name: max |fast - reference|}
_COMPARISONS = (compare_single_axis, compare_matched, compare_model_aided, compare_tilt3d)


def compare(seed: int = 0) -> dict[str, float]:
    """Largest difference [deg] between each fast path and its reference on noisy logs."""
    out: dict[str, float] = {}
    for comparison in _COMPARISONS:
        out.update(comparison(seed))
    return out
