"""tiltfusion: tilt angle, tilt rate and gyro drift of a balancing robot by Kalman fusion
of an inclinometer (or accelerometer) with a rate gyro (after Gao et al. 2010)."""

from .errors import InputError, ParameterError, TiltfusionError
from .estimators import (ESTIMATORS, Complementary, Estimate, Estimates, Estimator, GyroIntegration,
                         InclinometerOnly, KalmanParams, TiltKalman, make_estimator)
from .estimators import AdaptiveTiltKalman, Tilt3D, Tilt3DParams
from .sim.scenarios import SCENARIOS, Scenario, SimLog, simulate
from .sensors.models import ADC, PRESETS, GyroModel, InclinometerModel, SensorProfile, get_profile, load_profile, save_profile

__version__ = "0.1.0"

__all__ = [
    "TiltKalman", "KalmanParams", "InclinometerOnly", "GyroIntegration", "Complementary",
    "Estimate", "Estimates", "Estimator", "ESTIMATORS", "make_estimator",
    "GyroModel", "InclinometerModel", "ADC", "SensorProfile", "PRESETS", "get_profile", "load_profile",
    "save_profile", "Scenario", "SCENARIOS", "SimLog", "simulate",
    "InputError", "ParameterError", "TiltfusionError", "__version__",
    "AdaptiveTiltKalman", "Tilt3D", "Tilt3DParams",
]
