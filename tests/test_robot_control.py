"""Balance controllers: stable by design, bad gains refused, the interface they share."""

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from tiltfusion.errors import ParameterError
from tiltfusion.sim.robot import LQR, CascadedPID, LQRWeights, Observation, PIDGains, Reference, RobotModel, RobotParams, make_controller, wheel_feedback


def test_lqr_closed_loop_is_stable_and_optimal():
    c = LQR()
    poles = c.closed_loop_poles()
    assert np.all(np.abs(poles) < 1.0)
    # K solves the discrete Riccati equation of its own weights
    Q, R = LQRWeights().matrices(RobotParams())
    Ad, Bd = c.linear.Ad, c.linear.Bd
    P = solve_discrete_are(Ad, Bd, Q, R)
    np.testing.assert_allclose(c.K, np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad), rtol=1e-8)
    # leaning forward drives both wheels forward; the sum channel is symmetric, the turn channel opposite
    assert c.K[0, 1] < 0 and c.K[0, 1] == pytest.approx(c.K[1, 1])
    assert c.K[0, 2] == pytest.approx(-c.K[1, 2])


def test_lqr_is_stable_for_other_robots_too():
    heavy = RobotParams(body_mass_kg=3.0, body_com_height_m=0.15, body_pitch_inertia_kgm2=0.02,
                        body_roll_inertia_kgm2=0.03, body_yaw_inertia_kgm2=0.015)
    assert np.all(np.abs(LQR(heavy).closed_loop_poles()) < 1.0)


def test_default_pid_is_stable():
    c = CascadedPID()
    assert np.all(np.abs(c.closed_loop_poles()) < 1.0)


@pytest.mark.parametrize("make", [
    lambda: LQR(K=np.zeros((2, 6))),                                     # no feedback: it falls
    lambda: LQR(K=-LQR().K),                                             # the wrong sign
    lambda: CascadedPID(gains=PIDGains(tilt_kd_v_per_dps=0.0)),          # no damping
    lambda: CascadedPID(gains=PIDGains(tilt_kp_v_per_deg=0.1)),          # too weak to catch a fall
])
def test_unstable_gains_are_refused(make):
    with pytest.raises(ParameterError, match="unstable controller gains"):
        make()


@pytest.mark.parametrize("make, words", [
    (lambda: LQRWeights(tilt_deg=0.0), "tilt_deg must be a positive number"),
    (lambda: PIDGains(tilt_kp_v_per_deg=-1.0), "must be a number >= 0"),
    (lambda: LQRWeights(yaw_deg=math.inf), "LQR weight yaw_deg must be a positive number"),
    (lambda: LQRWeights(yaw_deg=math.nan), "yaw_deg must be a number"),
    (lambda: PIDGains(yaw_kp_v_per_rad=True), "yaw_kp_v_per_rad must be a number"),
    (lambda: PIDGains(speed_ki_deg_per_m="8"), "speed_ki_deg_per_m must be a number"),
    (lambda: LQR(K=np.zeros((6, 2))), "2 x 6"),
    (lambda: LQR(Q=np.eye(6)), "give both Q and R"),
    (lambda: LQR(Q=-np.eye(6), R=np.eye(2)), "positive semi-definite"),
    (lambda: LQR(ts_s=0.0), "control period"),
    (lambda: make_controller("mpc", RobotParams(), 0.02), "unknown controller 'mpc'"),
    (lambda: make_controller("lqr", RobotParams(), 0.02, PIDGains()), "takes a LQRWeights"),
])
def test_bad_settings_are_refused(make, words):
    with pytest.raises(ParameterError, match=words):
        make()


def obs(angle_deg=0.0, rate_dps=0.0, enc=(0.0, 0.0), enc_rate=(0.0, 0.0), ref=Reference()):
    return Observation(1.0, 0.02, angle_deg, rate_dps, enc[0], enc[1], enc_rate[0], enc_rate[1], ref)


def test_wheel_feedback_adds_the_tilt_to_the_encoders():
    rp = RobotParams()
    phi, th, psi, dphi, dth, dpsi = wheel_feedback(obs(10.0, 20.0, (1.0, 2.0), (0.5, 1.5)), rp)
    assert th == pytest.approx(math.radians(10.0)) and dth == pytest.approx(math.radians(20.0))
    assert phi == pytest.approx(1.5 + th) and dphi == pytest.approx(1.0 + dth)
    k = rp.wheel_radius_m / rp.track_width_m
    assert psi == pytest.approx(k * 1.0) and dpsi == pytest.approx(k * 1.0)


@pytest.mark.parametrize("c", [LQR(), CascadedPID()], ids=["lqr", "pid"])
def test_controllers_push_the_wheels_under_a_lean_and_turn_as_told(c):
    vl, vr = c(obs(angle_deg=2.0))
    assert vl > 0 and vr > 0 and vl == pytest.approx(vr)
    c.reset()
    vl, vr = c(obs(ref=Reference(yaw_rad=0.5)))
    assert vr > vl  # turning left: the right wheel runs ahead


def test_feedforward_holds_the_reference_speed():
    """At the reference speed, upright and in place, the voltage is exactly what back-EMF
    needs: the wheels neither speed up nor slow down. (With rolling friction the body has
    to lean a little against the motors' reaction, so it is left out here.)"""
    rp = RobotParams(rolling_friction_nm_s_per_rad=0.0)
    m = RobotModel(rp)
    c = LQR(rp)
    speed = 0.5
    w = speed / rp.wheel_radius_m
    vl, vr = c(obs(enc=(w, w), enc_rate=(w, w), ref=Reference(travel_m=speed, speed_mps=speed)))
    d = m.derivative((w, 0.0, 0.0, w, 0.0, 0.0, 0.0, 0.0), vl, vr)
    assert vl == pytest.approx(vr) and vl > 0
    assert abs(d[3]) < 1e-9 and abs(d[4]) < 1e-9
