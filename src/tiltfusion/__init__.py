"""tiltfusion: tilt angle, tilt rate and gyro drift of a balancing robot by Kalman fusion
of an inclinometer (or accelerometer) with a rate gyro (after Gao et al. 2010).

The map (one room per idea; an import points down this list, never up; tests/test_layout.py
holds it)::

    errors.py, files.py, geometry.py   errors; whole-or-nothing writes, the TOML reader; gravity, quaternions, tilt errors
    lazy.py         a package's public names imported on first use (this one's, sim.robot's)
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
    kernel_cache.py the compiled-kernel files on disk (`tiltfusion cache [--clean]`)
    filtering.py    the filtering loops of a single-axis and a 6-axis log (`tiltfusion filter`, the stream)
    batch.py        the per-file filter job of `tiltfusion filter` (tunes first where nothing is given), many logs
    live.py         the live stream of `tiltfusion stream`: its options, filter, source and sinks
    export/         the filters as C99 (translator, templates; what `tiltfusion export-c` exports)
    experiments/    the paper's reproduction, the BROAD benchmark
    plots/          figures
    cli.py          the command line: parses options, calls the library, prints

The public API below is the package's top level (``tiltfusion.TiltKalman``, ...).
"""

from typing import TYPE_CHECKING

from .errors import InputError, ParameterError, TiltfusionError
from .lazy import lazy_names

# The public names are imported on first use (PEP 562), so a command such as `tiltfusion filter`
# imports only the rooms it runs (the 3-D filter, the simulations and scipy stay unloaded).
_LAZY = {
    ".estimators": ("ESTIMATORS", "Complementary", "Estimate", "Estimates", "Estimator", "GyroIntegration",
                    "InclinometerOnly", "KalmanParams", "TiltKalman", "make_estimator", "AdaptiveTiltKalman",
                    "Tilt3D", "Tilt3DParams"),
    ".sim.scenarios": ("SCENARIOS", "Scenario", "SimLog", "simulate"),
    ".sensors.models": ("ADC", "PRESETS", "GyroModel", "InclinometerModel", "SensorProfile", "get_profile",
                        "load_profile", "save_profile"),
}
__getattr__, __dir__ = lazy_names(__name__, _LAZY)

if TYPE_CHECKING:  # the same names, for readers and type checkers
    from .estimators import (ESTIMATORS, AdaptiveTiltKalman, Complementary, Estimate, Estimates, Estimator,
                             GyroIntegration, InclinometerOnly, KalmanParams, Tilt3D, Tilt3DParams, TiltKalman,
                             make_estimator)
    from .sensors.models import (ADC, PRESETS, GyroModel, InclinometerModel, SensorProfile, get_profile,
                                 load_profile, save_profile)
    from .sim.scenarios import SCENARIOS, Scenario, SimLog, simulate


__version__ = "0.1.0"

__all__ = [
    "TiltKalman", "KalmanParams", "InclinometerOnly", "GyroIntegration", "Complementary",
    "Estimate", "Estimates", "Estimator", "ESTIMATORS", "make_estimator",
    "GyroModel", "InclinometerModel", "ADC", "SensorProfile", "PRESETS", "get_profile", "load_profile",
    "save_profile", "Scenario", "SCENARIOS", "SimLog", "simulate",
    "InputError", "ParameterError", "TiltfusionError", "__version__",
    "AdaptiveTiltKalman", "Tilt3D", "Tilt3DParams",
]
