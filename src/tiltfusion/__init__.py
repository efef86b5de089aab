"""tiltfusion: tilt angle, tilt rate and gyro drift of a balancing robot by Kalman fusion
of an inclinometer (or accelerometer) with a rate gyro (after Gao et al. 2010).

The map (one room per idea; an import points down this list, never up; tests/test_layout.py
holds it)::

    errors.py, files.py, geometry.py   errors; whole-or-nothing writes, the TOML reader; gravity, quaternions, tilt errors
    registry.py     one registry per concept (presets, scenarios, estimators): one lookup, one error
    sensors/        the sensor models, the ADC, the presets (what the sensors report)
    estimators/     the filters: single-axis Kalman, adaptive, model-matched, model-aided,
                    baselines, the 3-D tilt filter and its smoother, the RTS smoother
    reference.py    plain dense-matrix versions of the filters, written to be read
    io/             logs (single-axis, 6-axis), TOML profiles, wire protocol, serial stream,
                    live view, output-path checks
    tuning/         calibration, self-tuning, expected error, the matched filter's fit, the policy
                    of filter/tune/calibrate (which tuning applies; the profiles they write)
    sim/            simulated logs with truth, held-out logs, a fake device, the balancing robot
    filtering.py    the filtering loops of a single-axis and a 6-axis log (`tiltfusion filter`, the stream)
    batch.py        the per-file filter job of `tiltfusion filter` (tunes first where nothing is given), many logs
    export/         the filters as C99 (translator, templates)
    experiments/    the paper's reproduction, the BROAD benchmark
    plots/          figures
    cli.py          the command line: parses options, calls the library, prints

The public API below is the package's top level (``tiltfusion.TiltKalman``, ...).
"""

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
