"""Tilt estimators behind one interface (see :mod:`tiltfusion.estimators.base`)."""

from .base import Estimate, Estimates, Estimator
from .baselines import Complementary, GyroIntegration, InclinometerOnly
from .kalman import KalmanParams, TiltKalman, kalman_step
from .adaptive import AdaptiveTiltKalman  # noqa: E402  (after kalman, whose template it uses)
from .tilt3d import Tilt3D, Tilt3DParams, TiltEstimates, TiltSample
from .model_aided import ModelAidedParams, ModelAidedTilt, identify_geometry  # noqa: E402  (uses adaptive's step)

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
