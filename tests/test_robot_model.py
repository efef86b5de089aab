"""The robot model: conservation, power balance, linearisation, fall time, parameters, TOML."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from tiltfusion.errors import InputError, ParameterError
from tiltfusion.sim.robot import RobotModel, RobotParams, get_robot, load_robot, save_robot
from tiltfusion.sim.robot.control import LQRWeights, PIDGains, tunings_from_dict
from tiltfusion.sim.robot.model import read_robot_file


def integrate(model, s, h, n, vl=0.0, vr=0.0, push=0.0):
    for _ in range(n):
        s = model.rk4_step(s, h, vl, vr, push)
    return s


def test_energy_is_conserved_with_motors_and_friction_off():
    m = RobotModel(motors=False, friction=False)
    # a large tilt, rolling, pitching and turning at once: every coupling term at work
    s = (0.0, math.radians(35.0), 0.0, 3.0, -1.0, 2.5, 0.0, 0.0)
    e0 = m.energy(s)
    es = []
    for _ in range(50):
        s = integrate(m, s, 1e-3, 40)
        es.append(m.energy(s))
    assert abs(s[1]) > 0.5  # it really moved (the body swings through large angles)
    assert np.max(np.abs(np.array(es) - e0)) < 1e-7 * abs(e0)


def test_energy_changes_by_the_work_of_motors_friction_and_push():
    """dE/dt equals the power of the generalised forces: the motor, friction and push
    forces enter the equations with the right lever arms and signs."""
    m = RobotModel()
    s = (0.0, math.radians(5.0), 0.0, 1.0, 0.5, 0.8, 0.0, 0.0)
    vl, vr, push = 6.0, 2.0, 4.0
    h = 2e-4
    e0 = m.energy(s)
    work = 0.0
    for _ in range(2000):  # 0.4 s, Simpson's rule on the power along each RK4 step
        s1 = m.rk4_step(s, h, vl, vr, push)
        mid = m.rk4_step(s, h / 2, vl, vr, push)
        work += h / 6 * (m.power_in(s, vl, vr, push) + 4 * m.power_in(mid, vl, vr, push) + m.power_in(s1, vl, vr, push))
        s = s1
    de = m.energy(s) - e0
    assert abs(work) > 0.01
    assert de == pytest.approx(work, rel=1e-5, abs=1e-8)


def test_linearisation_matches_finite_difference_jacobian():
    m = RobotModel()
    lin = m.linearise(0.02)
    x0 = np.zeros(8)
    f0 = np.array(m.derivative(tuple(x0), 0.0, 0.0))
    assert np.allclose(f0, 0.0)
    eps = 1e-6
    J = np.zeros((6, 6))
    for j in range(6):
        dp, dm = x0.copy(), x0.copy()
        dp[j] += eps
        dm[j] -= eps
        J[:, j] = (np.array(m.derivative(tuple(dp), 0.0, 0.0))[:6] - np.array(m.derivative(tuple(dm), 0.0, 0.0))[:6]) / (2 * eps)
    Ju = np.zeros((6, 2))
    for j in range(2):
        u = [0.0, 0.0]
        u[j] = eps
        fp = np.array(m.derivative(tuple(x0), *u))[:6]
        u[j] = -eps
        fm = np.array(m.derivative(tuple(x0), *u))[:6]
        Ju[:, j] = (fp - fm) / (2 * eps)
    np.testing.assert_allclose(lin.A, J, rtol=1e-6, atol=1e-6 * np.max(np.abs(J)))
    np.testing.assert_allclose(lin.B, Ju, rtol=1e-6, atol=1e-6 * np.max(np.abs(Ju)))
    # the zero-order-hold sampling
    np.testing.assert_allclose(lin.Ad, expm(lin.A * 0.02), rtol=1e-10, atol=1e-12)
    # upright is unstable: one eigenvalue with positive real part, the fall mode
    assert np.sum(np.linalg.eigvals(lin.A).real > 1e-9) == 1


def test_small_angle_fall_time_matches_the_analytic_value():
    """Wheels free (no motors, no friction): theta'' = lambda^2 theta, so from rest at
    theta0 the tilt is theta0 cosh(lambda t), and 0.1 deg becomes 10 deg after
    acosh(100) / lambda."""
    m = RobotModel(motors=False, friction=False)
    p = m.params
    nJ = p.gear_ratio ** 2 * p.motor_rotor_inertia_kgm2
    m11 = (p.body_mass_kg + 2 * p.wheel_mass_kg) * p.wheel_radius_m ** 2 + 2 * p.wheel_axle_inertia_kgm2 + 2 * nJ
    m12 = p.body_mass_kg * p.body_com_height_m * p.wheel_radius_m - 2 * nJ
    m22 = p.body_pitch_inertia_kgm2 + p.body_mass_kg * p.body_com_height_m ** 2 + 2 * nJ
    lam = math.sqrt(p.body_mass_kg * p.gravity_mps2 * p.body_com_height_m / (m22 - m12 ** 2 / m11))
    assert m.fall_rate_free() == pytest.approx(lam, rel=1e-12)
    # and the linearisation's unstable eigenvalue with the motors out is the same lambda
    assert np.max(np.linalg.eigvals(m.linearise().A).real) == pytest.approx(lam, rel=1e-9)
    th0, th1 = math.radians(0.1), math.radians(10.0)
    s, t, h = (0.0, th0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0, 1e-3
    while s[1] < th1:
        prev, s, t = s, m.rk4_step(s, h, 0.0, 0.0), t + h
    t_cross = t - h * (s[1] - th1) / (s[1] - prev[1])
    assert t_cross == pytest.approx(math.acosh(th1 / th0) / lam, rel=2e-3)
    assert 0.5 < t_cross < 0.8  # a small robot falls in about two thirds of a second


def test_motor_figures_of_the_preset():
    p = RobotParams()
    assert p.stall_torque_nm == pytest.approx(1.37, rel=0.01)  # 14 kg cm, the gearmotor's datasheet figure
    assert p.no_load_speed_rad_s * 60 / (2 * math.pi) == pytest.approx(341, rel=0.02)  # ~330 rpm under load
    assert 1.2 < p.top_speed_mps < 1.6


@pytest.mark.parametrize("change, words", [
    (dict(body_mass_kg=-1.0), "body_mass_kg must be > 0"),
    (dict(wheel_radius_m=0.0), "wheel_radius_m must be > 0"),
    (dict(body_com_height_m=-0.05), "centre of mass must be above the axle"),
    (dict(gear_efficiency=1.5), "gear_efficiency"),
    (dict(motor_resistance_ohm=0.0), "motor_resistance_ohm"),
    (dict(body_roll_inertia_kgm2=1.0), "impossible"),
    (dict(wheel_axle_inertia_kgm2=1.0), "impossible"),
    (dict(track_width_m=math.nan), "finite"),
    (dict(encoder_counts_per_rev=0), "encoder_counts_per_rev"),
    (dict(battery_voltage_v="12"), "finite number"),
])
def test_impossible_parameters_are_refused(change, words):
    with pytest.raises(ParameterError, match=words):
        RobotParams().replace(**change)


def test_robot_toml_round_trip_with_tunings(tmp_path):
    p = RobotParams(name="mine", body_mass_kg=2.0, wheel_radius_m=0.05)
    tunings = {"lqr": LQRWeights(tilt_deg=4.0), "pid": PIDGains(tilt_kp_v_per_deg=1.5)}
    path = tmp_path / "robot.toml"
    save_robot(p, path, tunings)
    assert load_robot(path) == p
    assert get_robot(str(path)) == p
    assert tunings_from_dict(read_robot_file(path), str(path)) == tunings


@pytest.mark.parametrize("text, words", [
    ("[robot]\nbody_mass_kg = -2.0\n", r"bad\.toml: robot\.body_mass_kg must be > 0"),
    ("[robot]\nbody_mass = 2.0\n", "unknown key 'body_mass'"),
    ("[robot]\nbody_mass_kg = 'heavy'\n", "is not a float"),
    ("[robot\n", "not valid TOML"),
    ("[pid]\ntilt_kp = 1\n", "needs a \\[robot\\] table"),
])
def test_robot_toml_errors_name_file_and_key(tmp_path, text, words):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(InputError, match=words):
        load_robot(bad)


def test_robot_toml_tunings_and_a_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[pid]\ntilt_kp = 1\n")
    with pytest.raises(InputError, match="unknown key 'tilt_kp' in \\[pid\\]"):
        tunings_from_dict(read_robot_file(bad), str(bad))
    with pytest.raises(InputError, match="no such robot file"):
        load_robot(tmp_path / "missing.toml")
    with pytest.raises(ParameterError, match="unknown robot preset 'big'"):
        get_robot("big")


def test_missing_keys_take_the_preset_values(tmp_path):
    path = tmp_path / "light.toml"
    path.write_text("[robot]\nbody_mass_kg = 0.8\n")
    p = load_robot(path)
    assert p.body_mass_kg == 0.8
    assert dataclasses.replace(p, body_mass_kg=1.2, name="small") == RobotParams()
