"""The MEMS IMU on the robot: its specific force and rates against a sympy differentiation,
and the closed loop on it."""

import math

import numpy as np
import pytest

from tiltfusion.errors import ParameterError
from tiltfusion.robot import simulate_balance
from tiltfusion.robot.imu import MemsImuParams, body_rates, get_imu, specific_force

sympy = pytest.importorskip("sympy")


def _sympy_reference():
    """Position of the sensor in the world, differentiated twice by sympy, rotated into body axes."""
    t = sympy.symbols("t")
    th, psi, X, Y = (sympy.Function(n)(t) for n in ("theta", "psi", "X", "Y"))
    h, d, g = sympy.symbols("h d g")
    fwd = sympy.Matrix([sympy.cos(psi), sympy.sin(psi), 0])
    left = sympy.Matrix([-sympy.sin(psi), sympy.cos(psi), 0])
    up = sympy.Matrix([0, 0, 1])
    xb = sympy.cos(th) * fwd - sympy.sin(th) * up      # body forward axis
    zb = sympy.sin(th) * fwd + sympy.cos(th) * up      # body axis, up when upright
    p = sympy.Matrix([X, Y, 0]) + h * zb + d * xb
    f = p.diff(t, 2) + g * up                          # specific force: acceleration less gravity's
    return t, (th, psi, X, Y), (h, d, g), sympy.Matrix([f.dot(xb), f.dot(left), f.dot(zb)])


def test_specific_force_matches_sympy_on_a_known_motion():
    t, (th, psi, X, Y), (h, d, g), fb = _sympy_reference()
    # a known motion: pitching, turning and accelerating along the heading (no side slip)
    th_e = 0.3 * sympy.sin(2.0 * t) + 0.1 * t ** 2
    psi_e = 0.5 * t + 0.2 * t ** 2
    v_e = 0.4 + 0.7 * t - 0.3 * t ** 2
    vals = {h: 0.12, d: 0.03, g: 9.81}
    expr = fb.subs(vals)
    for tv in (0.0, 0.37, 1.3):
        # derivatives of X, Y from the no-slip kinematics: X' = v cos psi, Y' = v sin psi
        rep = {}
        for fn, e in ((th, th_e), (psi, psi_e)):
            for k in (2, 1, 0):
                rep[fn.diff(t, k) if k else fn] = e.diff(t, k) if k else e
        for fn, comp in ((X, sympy.cos), (Y, sympy.sin)):
            rep[fn.diff(t, 2)] = (v_e * comp(psi_e)).diff(t)
            rep[fn.diff(t)] = v_e * comp(psi_e)
            rep[fn] = 0
        ref = [float(c.subs(rep).subs(t, tv)) for c in expr]
        f = lambda e, k=0: float(e.diff(t, k).subs(t, tv)) if k else float(e.subs(t, tv))
        got = specific_force(f(th_e), f(th_e, 1), f(th_e, 2), f(v_e), f(v_e, 1), f(psi_e, 1), f(psi_e, 2),
                             0.12, 0.03, 9.81)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)


def test_specific_force_by_hand_and_body_rates():
    # at rest, tilted 30 deg: gravity alone, -g sin, g cos
    fx, fy, fz = specific_force(math.radians(30), 0, 0, 0, 0, 0, 0, 0.12)
    assert fx == pytest.approx(-9.81 * 0.5) and fy == 0 and fz == pytest.approx(9.81 * math.sqrt(3) / 2)
    # upright, axle accelerating at 1 m/s^2, body spinning back at 2 rad/s with theta'' = 3:
    # fx = a + h theta'' = 1.36, fz = g - h theta'^2 = 9.33
    fx, _, fz = specific_force(0.0, 2.0, 3.0, 0.5, 1.0, 0.0, 0.0, 0.12)
    assert fx == pytest.approx(1.36) and fz == pytest.approx(9.81 - 0.48)
    # turning at 1 rad/s at 0.5 m/s: 0.5 m/s^2 to the left
    assert specific_force(0.0, 0, 0, 0.5, 0, 1.0, 0, 0.12)[1] == pytest.approx(0.5)
    wx, wy, wz = body_rates(math.radians(90), 0.7, 1.0)
    assert (wx, wy, wz) == pytest.approx((-1.0, 0.7, 0.0), abs=1e-12)


def test_imu_params_are_checked():
    with pytest.raises(ParameterError, match="height_m"):
        MemsImuParams(height_m=-0.1)
    with pytest.raises(ParameterError, match="rate_hz"):
        get_imu("mpu6050", rate_hz=0.5)
    with pytest.raises(ParameterError, match="unknown IMU preset 'bmi'"):
        get_imu("bmi")
    assert get_imu("mpu6050", height_m=0.2).height_m == 0.2


@pytest.fixture(scope="module")
def stop_runs():
    return {e: simulate_balance("stop", e, "lqr", "small", "mpu6050", seed=3).metrics
            for e in ("perfect", "model-aided", "adaptive")}


def test_model_aided_in_closed_loop_beats_the_adaptive_filter(stop_runs):
    # held-out seed and scenario (tuned on push and drive, seed 0)
    ma, ad, pf = stop_runs["model-aided"], stop_runs["adaptive"], stop_runs["perfect"]
    assert pf["rms_tilt_error_deg"] == 0 and pf["survived"]
    assert ma["survived"]
    assert ma["rms_tilt_error_deg"] < 0.5 * ad["rms_tilt_error_deg"]
    assert ma["peak_tilt_error_deg"] < 1.0
    assert abs(ma["rms_tilt_deg"] - pf["rms_tilt_deg"]) < 0.2 * pf["rms_tilt_deg"]


def test_imu_loop_refuses_unknown_estimators():
    with pytest.raises(ParameterError, match="unknown estimator 'vqf' on the IMU"):
        simulate_balance("stand", "vqf", sensors="mpu6050")


def test_slope_model_conserves_energy_and_the_imu_feels_the_slope():
    from tiltfusion.robot.model import RobotModel, RobotParams

    m = RobotModel(RobotParams(), motors=False, friction=False, slope_deg=10.0)
    s = (0.0, 0.2, 0.0, 3.0, -1.0, 0.0, 0.0, 0.0)
    e0 = m.energy(s)
    for _ in range(1000):
        s = m.rk4_step(s, 0.001, 0.0, 0.0)
    assert abs(m.energy(s) - e0) < 1e-7 * max(1.0, abs(e0))
    assert s[3] < 3.0 - 0.5  # gravity slows the wheels rolling uphill
    # an accelerometer on a body upright on a 10 deg slope, accelerating along it at 1 m/s^2:
    # fx = a cos(theta + slope) + h theta'' - g sin(theta) = cos(10 deg)
    b = math.radians(10.0)
    fx, _, fz = specific_force(0.0, 0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.12, slope_rad=b)
    assert fx == pytest.approx(math.cos(b)) and fz == pytest.approx(9.81 + math.sin(b))
    with pytest.raises(ParameterError, match="cannot turn"):
        from tiltfusion.robot import BalanceScenario, Turn

        BalanceScenario("x", "x", 5.0, turns=(Turn(1.0, 1.0, 90.0),), slope_deg=5.0)
