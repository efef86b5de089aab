"""The whole TOML profile: sensors, [filter], [calibration], [tuning] round trips."""

import math

import pytest

from tiltfusion import PRESETS, InputError, KalmanParams
from tiltfusion.io.robot_profile import Profile, filter_table, load_filter_section, read_profile, tuning_inputs, write_profile


def test_roundtrip_with_tables(tmp_path):
    params = KalmanParams.paper().replace(r=0.2)
    prof = Profile(PRESETS["paper"], filter=filter_table(params),
                   calibration={"log": "still.csv", "date": "2026-01-02", "drift_fit": {"constant": False},
                                "incl_zero_v": {"value": 2.51, "unit": "V", "source": "calibrated"}},
                   tuning={"method": "likelihood", "r": {"value": 0.2, "unit": "deg^2", "source": "tuned"}})
    path = tmp_path / "robot.toml"
    write_profile(prof, path)
    back = read_profile(path)
    assert back.sensors.gyro == prof.sensors.gyro
    assert KalmanParams(**back.filter) == params
    assert back.calibration["incl_zero_v"]["unit"] == "V"
    assert back.tuning["r"]["source"] == "tuned"
    assert load_filter_section(str(path)) == back.filter


def test_inf_drift_time_constant_survives(tmp_path):
    path = tmp_path / "p.toml"
    write_profile(Profile(PRESETS["paper"], filter=filter_table(KalmanParams())), path)
    assert math.isinf(KalmanParams(**read_profile(path).filter).drift_T_s)


def test_preset_has_no_tables():
    p = read_profile("paper")
    assert p.filter == {} and p.calibration == {}
    assert tuning_inputs(p)["drift"] == "auto"  # a preset's drift is not this robot's


def test_bad_filter_key(tmp_path):
    path = tmp_path / "p.toml"
    write_profile(Profile(PRESETS["paper"]), path)
    path.write_text(path.read_text() + "\n[filter]\nq_angel = 1.0\n")
    with pytest.raises(InputError, match="q_angel"):
        read_profile(path)
