"""Tilt estimators behind one interface (see :mod:`tiltfusion.estimators.base`).

* :mod:`.kalman` -- the paper's [angle, drift] filter; :mod:`.adaptive` -- its adaptive variant;
* :mod:`.matched` -- the model-matched filter; :mod:`.model_aided` -- the balancing robot's
  model-aided filter; :mod:`.baselines` -- inclinometer only, gyro integration, complementary;
* :mod:`.tilt3d` -- the 3-D tilt filter of a 6-axis IMU, :mod:`.tilt3d_smoother` its offline
  pass, :mod:`.tilt3d_state` their shared error state; :mod:`.rts` -- the single-axis smoother.

May import: the bottom layer (errors, files, geometry) and :mod:`tiltfusion.sensors`. Everything
above (io, tuning, sim, export, ...) may import this.
"""

from .base import Estimate, Estimates, Estimator
from .baselines import Complementary, GyroIntegration, InclinometerOnly
from .kalman import KalmanParams, TiltKalman, kalman_step
from typing import TYPE_CHECKING

# the other filters are imported on first use (PEP 562): a single-axis run loads none of them
_LAZY = {"AdaptiveTiltKalman": ".adaptive", "Tilt3D": ".tilt3d", "Tilt3DParams": ".tilt3d",
         "TiltEstimates": ".tilt3d", "TiltSample": ".tilt3d", "ModelAidedParams": ".model_aided",
         "ModelAidedTilt": ".model_aided", "identify_geometry": ".model_aided"}
if TYPE_CHECKING:
    from .adaptive import AdaptiveTiltKalman
    from .model_aided import ModelAidedParams, ModelAidedTilt, identify_geometry
    from .tilt3d import Tilt3D, Tilt3DParams, TiltEstimates, TiltSample


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'tiltfusion.estimators' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod, __name__), name)
    globals()[name] = value
    return value

__all__ = ["Estimate", "Estimates", "Estimator", "TiltKalman", "KalmanParams", "kalman_step",
           "InclinometerOnly", "GyroIntegration", "Complementary", "ESTIMATORS", "make_estimator",
           "AdaptiveTiltKalman", "Tilt3D", "Tilt3DParams", "TiltEstimates", "TiltSample",
           "ModelAidedTilt", "ModelAidedParams", "identify_geometry"]

#: estimators by the name used on the command line and in tables
ESTIMATORS = {
    "kalman": TiltKalman,
    "inclinometer": InclinometerOnly,
    "gyro": GyroIntegration,
    "complementary": Complementary,
}


def make_estimator(name: str, **kwargs) -> Estimator:
    from ..errors import ParameterError

    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ParameterError(f"unknown estimator '{name}' (known: {', '.join(ESTIMATORS)})") from None
    return cls(**kwargs)
