"""Tilt estimators behind one interface (see :mod:`tiltfusion.estimators.base`).

* :mod:`.kalman` -- the paper's [angle, drift] filter; :mod:`.adaptive` -- its adaptive variant;
  :mod:`.kalman_equations` -- their one step, ``kalman_step`` (eq. (5)-(7), a plain function), and
  its streaming wrappers; :mod:`.rewrite` -- the one syntax-tree rewriter: a step inlined into
  its wrapper with the flags folded (the streaming closures), into another step (model-aided
  calls ``kalman_step``), into the source numba caches and the C translator reads;
* :mod:`.matched` -- the model-matched filter (its step: :mod:`.matched_step`);
  :mod:`.model_aided` -- the balancing robot's model-aided filter (its step:
  :mod:`.model_aided_step`); :mod:`.baselines` -- inclinometer only, gyro integration, complementary;
* :mod:`.tilt3d` -- the 3-D tilt filter of a 6-axis IMU, :mod:`.tilt3d_step` its step as plain
  functions, :mod:`.tilt3d_compiled` that step compiled, :mod:`.tilt3d_smoother` its offline
  pass, :mod:`.tilt3d_state` the layout of their shared buffer; :mod:`.flatten` -- the 3-D step
  functions' small arrays as scalars, straight-line code (for numba and C); :mod:`.rts` -- the single-axis smoother.

May import: the bottom layer (errors, files, geometry) and :mod:`tiltfusion.sensors`. Everything
above (io, tuning, sim, export, ...) may import this.
"""

from typing import TYPE_CHECKING

from ..lazy import lazy_names
from ..registry import Registry
from .base import Estimate, Estimates, Estimator
from .baselines import Complementary, GyroIntegration, InclinometerOnly
from .kalman import KalmanParams, TiltKalman, kalman_step
from .adaptive import AdaptiveTiltKalman  # noqa: E402  (after kalman, whose step it uses)

# the 3-D and model-aided filters on first use: a single-axis `filter` does not load them
__getattr__, __dir__ = lazy_names(__name__, {".tilt3d": ("Tilt3D", "Tilt3DParams", "TiltEstimates", "TiltSample"),
                                             ".model_aided": ("ModelAidedParams", "ModelAidedTilt")})
if TYPE_CHECKING:
    from .model_aided import ModelAidedParams, ModelAidedTilt
    from .tilt3d import Tilt3D, Tilt3DParams, TiltEstimates, TiltSample

__all__ = ["Estimate", "Estimates", "Estimator", "TiltKalman", "KalmanParams", "kalman_step",
           "InclinometerOnly", "GyroIntegration", "Complementary", "ESTIMATORS", "make_estimator",
           "AdaptiveTiltKalman", "Tilt3D", "Tilt3DParams", "TiltEstimates", "TiltSample",
           "ModelAidedTilt", "ModelAidedParams"]

#: estimators by the name used on the command line and in tables
ESTIMATORS: Registry = Registry("estimator", {
    "kalman": TiltKalman,
    "inclinometer": InclinometerOnly,
    "gyro": GyroIntegration,
    "complementary": Complementary,
})


def make_estimator(name: str, **kwargs) -> Estimator:
    """The estimator registered as ``name``, built with ``kwargs`` (an unknown name: the
    registry's one-line error)."""
    return ESTIMATORS[name](**kwargs)
