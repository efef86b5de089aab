"""Model-aided tilt on the paper's gyro + inclinometer in closed loop (sim/robot/paper_aided.py):
the inclinometer feels the specific force as an accelerometer does, so the encoders and the
gyro take the robot's own acceleration out of it."""

import numpy as np
import pytest

from tiltfusion.errors import ParameterError
from tiltfusion.sim.robot import simulate_balance
from tiltfusion.sim.robot.closedloop import kalman_for_balance
from tiltfusion.sim.robot.model import RobotParams
from tiltfusion.sim.robot.paper_aided import PaperModelAided, paper_model_aided
from tiltfusion.sensors.models import get_profile


def test_drive_on_the_paper_sensors_model_aided_beats_kalman():
    # seed 0: RMS 0.05 deg against the paper's filter's 0.57 (an accelerating robot reads as
    # leaning back on the inclinometer; the paper's filter can only down-weight it)
    runs = {e: simulate_balance("drive", e, "lqr", "small", "paper", seed=3) for e in ("kalman", "model-aided")}
    assert all(r.survived for r in runs.values())
    rms = {e: r.metrics["rms_tilt_error_deg"] for e, r in runs.items()}
    assert rms["model-aided"] < 0.3 * rms["kalman"], rms
    err = runs["model-aided"].est_angle_deg - runs["model-aided"].tilt_deg
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(rms["model-aided"], rel=0.2)


def test_it_needs_the_encoders():
    prof = get_profile("paper")
    est = PaperModelAided(paper_model_aided(prof, RobotParams(), kalman_for_balance(prof)))
    assert est.params.height_m == RobotParams().sensor_height_m
    with pytest.raises(ParameterError, match="encoders"):
        est.update(0.0, 0.0, 0.01)
    e = est.update_with_encoder(0.0, 2.0, 0.0, 0.0)  # at rest: the first reading is the tilt
    assert e.angle == pytest.approx(2.0, abs=0.01)
    no_reading = est.update_with_encoder(0.0, None, 0.0, 0.01)  # a prediction only: gyro less the drift
    assert no_reading.angle == pytest.approx(e.angle - 0.01 * e.drift, abs=1e-9)
