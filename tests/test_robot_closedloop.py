"""The closed loop: the paper's point on the default scenarios, and what users plug in."""

import math

import numpy as np
import pytest

from tiltfusion import Complementary, TiltKalman
from tiltfusion.errors import ParameterError
from tiltfusion.sim.robot import SCENARIOS, BalanceScenario, Push, RobotParams, SimConfig, kalman_for_balance, simulate_balance
from tiltfusion.sim.robot.closedloop import DEFAULT_SCENARIOS, DRIFT_LIMIT_M
from tiltfusion.sensors.models import PRESETS

ESTIMATORS = ("kalman", "complementary", "inclinometer", "gyro")


@pytest.fixture(scope="module")
def default_runs():
    """Every default scenario with every estimator, LQR, seed 0: what `tiltfusion balance` runs."""
    return {sc: {est: simulate_balance(sc, est, "lqr", seed=0).metrics for est in ESTIMATORS}
            for sc in DEFAULT_SCENARIOS}


def test_kalman_keeps_the_robot_up_and_in_place_in_every_scenario(default_runs):
    for sc, per in default_runs.items():
        m = per["kalman"]
        assert m["survived"], sc
        assert m["time_up_s"] == SCENARIOS[sc].duration_s
        assert not m["drifted_away"], sc
        assert m["rms_tilt_deg"] < 4.0, sc
    assert default_runs["push"]["kalman"]["largest_push_survived_ns"] == pytest.approx(1.2)
    assert default_runs["stand"]["kalman"]["rms_tilt_deg"] < 0.3


def test_gyro_alone_falls_or_runs_off_in_every_scenario(default_runs):
    for sc, per in default_runs.items():
        m = per["gyro"]
        assert (not m["survived"]) or m["drifted_away"], sc
        assert m["max_wheel_travel_m"] > DRIFT_LIMIT_M or not m["survived"], sc
    assert not default_runs["push"]["gyro"]["survived"]


def test_inclinometer_alone_balances_worse_than_kalman(default_runs):
    for sc, per in default_runs.items():
        assert per["inclinometer"]["rms_tilt_deg"] > 3 * per["kalman"]["rms_tilt_deg"], sc
        # its 0.15 s lag is longer than the robot's 0.12 s fall time constant: it cannot hold it
        assert not per["inclinometer"]["survived"], sc


def test_kalman_balances_better_than_the_complementary_filter(default_runs):
    for sc, per in default_runs.items():
        assert per["complementary"]["survived"], sc
        assert per["kalman"]["rms_tilt_deg"] < per["complementary"]["rms_tilt_deg"], sc
        assert per["kalman"]["rms_wheel_travel_m"] < per["complementary"]["rms_wheel_travel_m"], sc


def test_metrics_have_the_documented_keys_and_types(default_runs):
    m = default_runs["push"]["inclinometer"]
    assert isinstance(m["survived"], bool) and m["survived"] is False
    for key in ("time_up_s", "rms_tilt_deg", "rms_wheel_travel_m", "peak_voltage_v"):
        assert isinstance(m[key], float) and math.isfinite(m[key]), key
    assert m["time_up_s"] == m["fell_at_s"] < 2.0
    assert m["peak_voltage_v"] <= RobotParams().battery_voltage_v
    assert m["largest_push_survived_ns"] == 0.0
    assert default_runs["stand"]["kalman"]["largest_push_survived_ns"] is None


def test_runs_are_reproducible_and_seeds_matter():
    a = simulate_balance("dropout", "kalman", seed=3)
    b = simulate_balance("dropout", "kalman", seed=3)
    c = simulate_balance("dropout", "kalman", seed=4)
    np.testing.assert_array_equal(a.tilt_deg, b.tilt_deg)
    assert not np.array_equal(a.tilt_deg, c.tilt_deg)
    # during the dropout the inclinometer reads nothing, and the Kalman filter carries on
    t = a.t
    assert np.all(np.isnan(a.incl_deg[(t >= 14.0) & (t < 16.0)]))
    assert not np.any(np.isnan(a.incl_deg[t < 14.0]))


def test_a_robot_that_cannot_balance_is_a_result():
    weak = RobotParams(battery_voltage_v=0.5)  # the motors cannot catch anything
    run = simulate_balance("stand", "kalman", "lqr", robot=weak, seed=0)
    assert not run.survived
    assert run.metrics["survived"] is False and run.metrics["time_up_s"] < 5.0
    assert abs(run.tilt_deg[-1]) >= 45.0
    assert run.metrics["peak_voltage_v"] == pytest.approx(0.5)


def test_user_estimators_and_controllers_plug_in():
    kf = TiltKalman(kalman_for_balance(PRESETS["paper"]).replace(r=0.05))
    run = simulate_balance("stand", kf, "pid", seed=1)
    assert run.survived and run.estimator == "kalman" and run.controller == "pid"

    class Hold:
        """A hand-written controller: PD on the estimated tilt only (no wheel position)."""
        name = "pd"

        def reset(self):
            self.calls = 0

        def __call__(self, obs):
            self.calls += 1
            v = 0.5 * obs.angle_deg + 0.06 * obs.rate_dps
            return v, v

    ctrl = Hold()
    sc = BalanceScenario("short", "a short stand", 5.0)
    run = simulate_balance(sc, lambda: Complementary(0.3), ctrl, seed=0)
    assert ctrl.calls == len(run.t)  # once a period, up to the end or the fall
    assert run.controller == "pd" and run.estimator == "complementary"
    # with nothing holding its place, the complementary filter's drift-biased tilt drives it off
    assert run.metrics["max_wheel_travel_m"] > 0.1


def test_bad_inputs_are_refused_with_a_message():
    with pytest.raises(ParameterError, match="unknown scenario 'sit'"):
        simulate_balance("sit")
    with pytest.raises(ParameterError, match="unknown estimator 'kalmann'"):
        simulate_balance("stand", "kalmann")
    with pytest.raises(ParameterError, match="unknown controller 'mpc'"):
        simulate_balance("stand", "kalman", "mpc")
    with pytest.raises(ParameterError, match="controller must be"):
        simulate_balance("stand", "kalman", 42)
    with pytest.raises(ParameterError, match="duration"):
        BalanceScenario("x", "", -1.0)
    with pytest.raises(ParameterError, match="substeps"):
        SimConfig(substeps=0)

    class Broken:
        name = "broken"

        def reset(self):
            pass

        def __call__(self, obs):
            return float("nan"), 0.0

    for sensors in ("paper", "mpu6050"):  # both loops (loop_parts.command)
        with pytest.raises(ParameterError, match="controller 'broken' returned a voltage that is not a number at t = 0 s"):
            simulate_balance(BalanceScenario("x", "", 1.0), "kalman", Broken(), sensors=sensors)


def test_a_push_of_the_documented_size_tips_the_robot_as_physics_says():
    """A short sharp push J at the centre of mass, wheels free: the rates right after follow
    from the impulse and the mass matrix (a check of the push's lever arms)."""
    from tiltfusion.sim.robot import RobotModel

    m = RobotModel(motors=False, friction=False)
    J, dur = 0.5, 0.002
    s = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(20):
        s = m.rk4_step(s, dur / 20, 0.0, 0.0, J / dur)
    # momentum balance: [M11 M12; M12 M22] (dphi, dtheta) = J (r, l)
    p = m.params
    M = np.array([[m.m11, m.mlr - m.two_nJ], [m.mlr - m.two_nJ, m.m22]])
    dphi, dth = np.linalg.solve(M, J * np.array([p.wheel_radius_m, p.body_com_height_m]))
    assert s[4] == pytest.approx(dth, rel=0.01)
    assert s[3] == pytest.approx(dphi, rel=0.01)


def test_pushes_survived_counts_the_pushes_before_a_fall():
    sc = BalanceScenario("big", "pushes the robot cannot take", 8.0,
                         pushes=(Push(1.0, 0.3), Push(3.0, 4.0), Push(6.0, 0.2)))
    run = simulate_balance(sc, "kalman", seed=0)
    assert not run.survived and 3.0 < run.fell_at_s < 6.0
    assert run.metrics["pushes_survived"] == 1
    assert run.metrics["largest_push_survived_ns"] == pytest.approx(0.3)


def test_run_balance_takes_the_profiles_filter_table(tmp_path):
    from tiltfusion.sim.robot import run_balance
    from tiltfusion.sensors.models import save_profile

    prof = tmp_path / "mine.toml"
    save_profile(PRESETS["paper"], prof, extra={"filter": {"r": 0.05}})
    res = run_balance(tmp_path / "out", scenarios=["dropout"], estimators=["kalman"], sensors=str(prof),
                      animate=False)
    assert res["settings"]["kalman"]["r"] == 0.05
    assert res["metrics"]["dropout"]["kalman"]["survived"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "balance_dropout.png", "metrics.json", "robot.toml", "settings.json", "table.md"]
