"""Sensor models (CRS03 gyro, WQ90 inclinometer, ADC), the drift model and TOML profiles."""

from __future__ import annotations

import dataclasses
import datetime
import math

import numpy as np
import pytest

import tiltfusion as tf
from tiltfusion import (ADC, PRESETS, GyroModel, InclinometerModel, InputError, ParameterError, SensorProfile,
                        get_profile, load_profile, save_profile)
from tiltfusion.sensors.models import first_order_lowpass, measure

# --------------------------------------------------------------------------- scales


def test_gyro_volts_units_round_trip():
    g = GyroModel()
    rates = np.linspace(-100, 100, 41)
    np.testing.assert_allclose(g.to_units(g.to_volts(rates)), rates, rtol=0, atol=1e-12)
    volts = np.linspace(0.5, 4.5, 17)
    np.testing.assert_allclose(g.to_volts(g.to_units(volts)), volts, rtol=0, atol=1e-12)
    g2 = GyroModel(zero_v=2.43, sensitivity_v_per_dps=0.0125)
    np.testing.assert_allclose(g2.to_units(g2.to_volts(rates)), rates, rtol=0, atol=1e-12)
    assert g2.to_units(2.43) == 0.0


def test_inclinometer_volts_units_round_trip():
    inc = InclinometerModel()
    angles = np.linspace(-45, 45, 31)
    np.testing.assert_allclose(inc.to_units(inc.to_volts(angles)), angles, rtol=0, atol=1e-12)
    inc2 = InclinometerModel(zero_v=2.61, v_min_v=1.0, v_max_v=5.0)
    np.testing.assert_allclose(inc2.to_units(inc2.to_volts(angles)), angles, rtol=0, atol=1e-12)
    assert inc2.sensitivity_v_per_deg == pytest.approx(4.0 / 90.0)


def test_crs03_defaults():
    g = GyroModel()
    assert g.zero_v == 2.5
    assert g.sensitivity_v_per_dps == 0.020
    assert g.range_dps == 100.0
    assert g.to_volts(0.0) == 2.5
    assert g.to_volts(10.0) == pytest.approx(2.7)
    assert g.to_units(3.0) == pytest.approx(25.0)
    assert g.output_range_v() == pytest.approx((0.5, 4.5))


def test_wq90_scale():
    inc = InclinometerModel()
    assert inc.range_deg == 45.0
    assert inc.to_volts(0.0) == pytest.approx(2.5)
    assert inc.to_volts(-45.0) == pytest.approx(0.0, abs=1e-12)
    assert inc.to_volts(45.0) == pytest.approx(5.0)
    assert inc.sensitivity_v_per_deg == pytest.approx(5.0 / 90.0)
    assert inc.to_units(3.75) == pytest.approx(22.5)


def test_sensitivity_laws():
    sine = InclinometerModel()
    assert sine.sensitivity_law == "sine"
    assert float(sine.indicated(45.0)) == pytest.approx(40.5, abs=0.05)
    assert float(sine.indicated(-45.0)) == pytest.approx(-40.5, abs=0.05)
    a = np.linspace(-45, 45, 91)
    np.testing.assert_allclose(sine.indicated(a), np.degrees(np.sin(np.radians(a))), rtol=1e-15)
    small = np.abs(sine.indicated(a) - a)
    assert small[45] == 0.0 and np.all(np.diff(small[45:]) > 0)  # the loss grows with the tilt
    lin = InclinometerModel(sensitivity_law="linear")
    np.testing.assert_array_equal(lin.indicated(a), a)


# --------------------------------------------------------------------------- ADC

@pytest.mark.parametrize("bits,vref", [(12, 5.0), (10, 3.3), (16, 5.0), (1, 1.0)])
def test_adc_quantisation(bits, vref):
    adc = ADC(bits=bits, vref_v=vref)
    lsb = vref / (2 ** bits - 1)
    assert adc.lsb_v == pytest.approx(lsb, rel=1e-15)
    v = np.random.default_rng(bits).uniform(0, vref, 2000)
    s = adc.sample(v)
    assert np.max(np.abs(s - v)) <= lsb / 2 * (1 + 1e-9)
    np.testing.assert_allclose(s / lsb, np.rint(s / lsb), atol=1e-6)  # on the grid
    assert adc.sample(vref) == pytest.approx(vref)
    assert adc.counts_to_volts(2 ** bits - 1) == pytest.approx(vref)
    assert adc.volts_to_counts(vref) == 2 ** bits - 1  # an int for a float: the streaming path


def test_adc_clips_to_range():
    adc = ADC(bits=12, vref_v=5.0)
    np.testing.assert_allclose(adc.sample([-1.0, -1e-3, 5.0 + 1e-3, 7.0]), [0.0, 0.0, 5.0, 5.0])
    assert adc.volts_to_counts(-3.0) == 0 and adc.volts_to_counts(np.array([-3.0]))[0] == 0
    assert adc.volts_to_counts(9.0) == 4095
    assert ADC().lsb_v == pytest.approx(5.0 / 4095)
    assert ADC().ts_s == 0.02


def test_first_order_lowpass():
    x = np.ones(2000)
    y = first_order_lowpass(x, 0.001, 0.1, x0=0.0)
    t = np.arange(1, 2001) * 0.001
    np.testing.assert_allclose(y, 1.0 - np.exp(-t / 0.1), rtol=1e-9)  # exact for a held step
    np.testing.assert_array_equal(first_order_lowpass(x * 3, 0.001, 0.1), 3.0)  # starts settled
    z = np.arange(5.0)
    np.testing.assert_array_equal(first_order_lowpass(z, 0.01, 0.0), z)


# --------------------------------------------------------------------------- measure

def _fine(seconds, dt=0.001):
    return np.arange(int(round(seconds / dt))) * dt


def test_measure_clips_gyro_and_inclinometer():
    ideal = PRESETS["ideal"]
    t = _fine(4.0)
    angle = 80.0 * np.sin(2 * np.pi * 0.5 * t)  # beyond +-45
    rate = 160.0 * np.sin(2 * np.pi * 0.5 * t)  # beyond +-100 (need not match angle here)
    m = measure(ideal, t, angle, rate, 20, np.random.default_rng(0))
    gyro = ideal.gyro.to_units(m["gyro_v"])
    incl = ideal.inclinometer.to_units(m["incl_v"])
    assert np.max(gyro) == pytest.approx(100.0, abs=1e-6) and np.min(gyro) == pytest.approx(-100.0, abs=1e-6)
    assert np.max(incl) == pytest.approx(45.0, abs=1e-6) and np.min(incl) == pytest.approx(-45.0, abs=1e-6)
    inside = np.abs(m["true_rate"]) < 99
    np.testing.assert_allclose(gyro[inside], m["true_rate"][inside], atol=1e-4)  # ideal: exact inside the range
    inside = np.abs(m["true_angle"]) < 44
    np.testing.assert_allclose(incl[inside], m["true_angle"][inside], atol=1e-4)
    assert np.sum(np.abs(gyro) >= 100.0 - 1e-6) > 10 and np.sum(np.abs(incl) >= 45.0 - 1e-6) > 10
    # the paper preset clips too (and stays inside the ADC span)
    p = PRESETS["paper"]
    m = measure(p, t, angle, rate, 20, np.random.default_rng(0))
    assert np.max(np.abs(p.gyro.to_units(m["gyro_v"]))) <= 100.0 + p.adc.lsb_v / p.gyro.sensitivity_v_per_dps
    assert np.max(np.abs(p.inclinometer.to_units(m["incl_v"]))) <= 45.0 + 1e-9


def test_measure_samples_every_nth_point():
    t = _fine(1.0)
    m = measure(PRESETS["paper"], t, np.zeros_like(t), np.zeros_like(t), 20, np.random.default_rng(0))
    assert len(m["t"]) == 50
    np.testing.assert_allclose(m["t"], t[::20])
    for k in ("gyro_v", "incl_v", "true_angle", "true_rate", "true_drift"):
        assert m[k].shape == (50,)


def test_measure_is_seeded():
    t = _fine(1.0)
    z = np.zeros_like(t)
    a = measure(PRESETS["paper"], t, z, z, 20, np.random.default_rng(3))
    b = measure(PRESETS["paper"], t, z, z, 20, np.random.default_rng(3))
    c = measure(PRESETS["paper"], t, z, z, 20, np.random.default_rng(4))
    np.testing.assert_array_equal(a["gyro_v"], b["gyro_v"])
    assert not np.array_equal(a["incl_v"], c["incl_v"])


# --------------------------------------------------------------------------- drift, eq. (2)-(3)

def test_drift_eq2_closed_form():
    g = GyroModel()
    c1, c2, T = g.drift_c1_dps, g.drift_c2_dps, g.drift_T_s
    assert float(g.drift(0.0)) == pytest.approx(c2)
    assert float(g.drift(50 * T)) == pytest.approx(c1 + c2, abs=1e-12)
    assert float(g.drift(T)) == pytest.approx(c1 + c2 - c1 / math.e)
    # it solves b' = (C1 + C2)/T - b/T
    t = np.linspace(0, 5 * T, 5001)
    b = g.drift(t)
    np.testing.assert_allclose(np.gradient(b, t)[1:-1], ((c1 + c2) / T - b / T)[1:-1], rtol=0, atol=1e-6)
    g2 = GyroModel(drift_T_s=3.0, drift_c1_dps=-2.0, drift_c2_dps=1.0)
    assert float(g2.drift(0)) == pytest.approx(1.0) and float(g2.drift(300)) == pytest.approx(-1.0)
    assert np.all(np.diff(g2.drift(t)) < 0)


def test_drift_matches_discretised_eq3():
    g = GyroModel()
    c1, c2, T = g.drift_c1_dps, g.drift_c2_dps, g.drift_T_s
    ts = 0.02
    n = int(20 * T / ts)
    b = np.empty(n)
    b[0] = c2
    for k in range(n - 1):
        b[k + 1] = T / (T + ts) * b[k] + ts * (c1 + c2) / (T + ts)
    cont = g.drift(np.arange(n) * ts)
    assert np.max(np.abs(b - cont)) < c1 * ts / T  # backward Euler: O(Ts/T) away
    assert np.max(np.abs(b - cont)) > 0  # and not the same arithmetic
    assert b[-1] == pytest.approx(c1 + c2, abs=1e-6)
    assert cont[-1] == pytest.approx(c1 + c2, abs=1e-6)
    # the filter's first-order model uses exactly this recursion
    kf = tf.TiltKalman(tf.KalmanParams.paper(g))
    F, _ = kf.transition(ts)
    assert F[1, 1] == pytest.approx(T / (T + ts), rel=1e-15)


def test_simulated_drift_follows_model():
    log = tf.simulate("static", seed=0)
    g = log.profile.gyro
    np.testing.assert_allclose(log.true_drift, g.drift(log.t), rtol=1e-12)
    # the gyro at rest reads the drift (plus noise): a 2-second mean at the end
    assert np.mean(log.gyro[-100:]) == pytest.approx(np.mean(log.true_drift[-100:]), abs=0.1)


def test_random_walk_drift_grows_like_sqrt_t():
    rw = 0.5
    prof = SensorProfile(gyro=GyroModel(drift_rw_dps_per_sqrt_s=rw))
    t = _fine(9.02)
    z = np.zeros_like(t)
    det = prof.gyro.drift(t[::20])
    samples = np.array([measure(prof, t, z, z, 20, np.random.default_rng(s))["true_drift"] - det
                        for s in range(300)])
    ts = t[::20]
    at = [np.searchsorted(ts, x) for x in (1.0, 4.0, 9.0)]
    std = samples[:, at].std(axis=0)
    np.testing.assert_allclose(std, rw * np.sqrt(ts[at]), rtol=0.2)
    assert std[2] / std[0] == pytest.approx(3.0, rel=0.25)
    assert np.all(samples[:, 0] == 0.0)  # starts at the model value
    # with no random walk the drift is the deterministic model
    base = measure(SensorProfile(), t, z, z, 20, np.random.default_rng(0))["true_drift"]
    np.testing.assert_allclose(base, det, rtol=1e-12)


# --------------------------------------------------------------------------- one law, two paths

def _law_pairs():
    """Each shared piece of sensor physics (measure's arrays, the closed loop's floats)."""
    g = GyroModel(drift_rw_dps_per_sqrt_s=0.3)
    sine, lin = InclinometerModel(), InclinometerModel(sensitivity_law="linear")
    adc = ADC()
    rng = np.random.default_rng(0)  # off the rounding grid
    return {
        "drift": (g.drift, np.linspace(0, 60, 41)),
        "drift_steps": (lambda w: g.drift_steps(w, 0.002), np.linspace(-3, 3, 41)),
        "indicated sine": (lambda a: sine.indicated(a, 0.05), np.linspace(-80, 80, 41)),
        "indicated linear": (lambda a: lin.indicated(a, 0.05), np.linspace(-80, 80, 41)),
        "gyro reading": (g.reading, rng.uniform(-130, 130, 101)),
        "incl reading": (sine.reading, rng.uniform(-60, 60, 101)),
        "adc": (adc.sample, rng.uniform(-0.5, 5.5, 101)),
        "gyro volts": (lambda r: g.to_units(g.to_volts(r)), np.linspace(-100, 100, 41)),
        "incl volts": (lambda a: sine.to_units(sine.to_volts(a)), np.linspace(-45, 45, 41)),
    }


@pytest.mark.parametrize("name", list(_law_pairs()))
def test_float_path_is_the_array_law(name):
    """The stepper's math path and measure's numpy path of one function give the same numbers."""
    fn, xs = _law_pairs()[name]
    arr = fn(xs)
    one = [fn(float(x)) for x in xs]
    assert all(type(v) is float for v in one)  # math, not 0-d arrays, on a float
    np.testing.assert_allclose(one, arr, rtol=1e-14, atol=1e-14)


def test_indicated_takes_the_acceleration_off_the_sine():
    inc = InclinometerModel()
    assert inc.indicated(30.0, 0.1) == pytest.approx(math.degrees(0.5 - 0.1))
    assert inc.indicated(30.0) == pytest.approx(math.degrees(0.5))
    assert InclinometerModel(sensitivity_law="linear").indicated(30.0, 0.1) == pytest.approx(30 - math.degrees(0.1))


def test_noise_ar1_keeps_unit_variance():
    a, s = InclinometerModel(noise_corr_s=0.05).noise_ar1(0.02)
    assert a == pytest.approx(math.exp(-0.4)) and a * a + s * s == pytest.approx(1.0, abs=1e-15)
    assert InclinometerModel(noise_corr_s=0.0).noise_ar1(0.02) == (0.0, 1.0)


# --------------------------------------------------------------------------- validation

@pytest.mark.parametrize("cls,kwargs", [
    (GyroModel, {"sensitivity_v_per_dps": -0.02}),
    (GyroModel, {"sensitivity_v_per_dps": 0.0}),
    (GyroModel, {"range_dps": 0.0}),
    (GyroModel, {"resolution_dps": -0.1}),
    (GyroModel, {"bandwidth_hz": 0.0}),
    (GyroModel, {"noise_std_dps": -1.0}),
    (GyroModel, {"drift_T_s": 0.0}),
    (GyroModel, {"drift_rw_dps_per_sqrt_s": -0.1}),
    (InclinometerModel, {"v_max_v": 0.0}),
    (InclinometerModel, {"range_deg": -45.0}),
    (InclinometerModel, {"resolution_deg": -0.01}),
    (InclinometerModel, {"lag_s": -0.1}),
    (InclinometerModel, {"noise_std_deg": -0.1}),
    (InclinometerModel, {"noise_corr_s": -0.1}),
    (InclinometerModel, {"sensitivity_law": "cubic"}),
    (ADC, {"bits": 0}),
    (ADC, {"bits": 33}),
    (ADC, {"bits": 12.0}),
    (ADC, {"vref_v": 0.0}),
    (ADC, {"ts_s": -0.02}),
])
def test_model_validation(cls, kwargs):
    with pytest.raises(ParameterError):
        cls(**kwargs)


# --------------------------------------------------------------------------- profiles (TOML)

@pytest.mark.parametrize("preset", list(PRESETS))
def test_profile_round_trip(tmp_path, preset):
    prof = PRESETS[preset]
    path = tmp_path / "p.toml"
    save_profile(prof, path)
    loaded = load_profile(path)
    assert loaded.gyro == prof.gyro
    assert loaded.inclinometer == prof.inclinometer
    assert loaded.adc == prof.adc
    assert (loaded.name, loaded.source) == (prof.name, prof.source)
    assert loaded.created == (prof.created or datetime.date.today().isoformat())
    assert loaded == dataclasses.replace(prof, created=loaded.created)
    # and again: the file written from the loaded profile is the same file
    path2 = tmp_path / "p2.toml"
    save_profile(loaded, path2)
    assert path2.read_text() == path.read_text()
    assert get_profile(str(path)) == loaded


def test_profile_round_trip_custom_values(tmp_path):
    prof = SensorProfile(name="bot7", source="calibrated", created="2024-05-01",
                         gyro=GyroModel(zero_v=2.4871, drift_T_s=math.inf, drift_c1_dps=0.1 + 0.2),
                         inclinometer=InclinometerModel(sensitivity_law="linear", noise_corr_s=0.0),
                         adc=ADC(bits=10, vref_v=3.3, ts_s=0.005))
    path = tmp_path / "bot7.toml"
    save_profile(prof, path, extra={"filter": {"r": 0.1}})
    assert load_profile(path) == prof  # the [filter] section is left for others


def _write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("text,key", [
    ("[gyro]\nfoo_v = 1.0\n", "foo_v"),
    ("[inclinometer]\nrange = 45.0\n", "range"),
    ("[gyro]\nrange_dps = \"big\"\n", "range_dps"),
    ("[adc]\nbits = 12.5\n", "bits"),
    ("[adc]\nbits = true\n", "bits"),
    ("[inclinometer]\nsensitivity_law = 1\n", "sensitivity_law"),
    ("[gyro]\nnoise_std_dps = [0.1]\n", "noise_std_dps"),
    ("[gyro]\nsensitivity_v_per_dps = -0.02\n", "sensitivity_v_per_dps"),
    ("[inclinometer]\nsensitivity_law = \"cubic\"\n", "sensitivity_law"),
    ("gyro = 3\n", "gyro"),
])
def test_bad_profile_names_file_and_key(tmp_path, text, key):
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as ei:
        load_profile(path)
    msg = str(ei.value)
    assert str(path) in msg and key in msg
    assert ei.value.file == str(path)
    with pytest.raises(InputError):
        get_profile(path)


def test_int_accepted_for_float(tmp_path):
    prof = load_profile(_write(tmp_path, "[gyro]\nrange_dps = 150\n", "ok.toml"))
    assert prof.gyro.range_dps == 150.0 and isinstance(prof.gyro.range_dps, float)
    assert prof.inclinometer == InclinometerModel()
    assert prof.name == "ok" and prof.source == "file"


def test_bad_toml(tmp_path):
    path = _write(tmp_path, "[gyro\nzero_v = 2.5\n")
    with pytest.raises(InputError, match="TOML") as ei:
        load_profile(path)
    assert str(path) in str(ei.value)


def test_missing_profile_file(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(InputError) as ei:
        load_profile(path)
    assert str(path) in str(ei.value)
    with pytest.raises(InputError):
        get_profile(str(path))


def test_get_profile():
    assert get_profile("paper") is PRESETS["paper"]
    assert get_profile("ideal").gyro.noise_std_dps == 0.0
    with pytest.raises(ParameterError, match="nope"):
        get_profile("nope")


def test_input_error_is_a_tiltfusion_error(tmp_path):
    with pytest.raises(tf.TiltfusionError):
        load_profile(tmp_path / "missing.toml")


def test_the_simulated_imus_take_the_datasheet_figures_from_the_presets():
    """One place for a part's figures: the robot's IMU and the 6-axis simulator read the MPU-6050's
    (and BMI160's) noise densities from sensors/presets.py."""
    from tiltfusion.sensors.presets import DATASHEETS
    from tiltfusion.sim.imu import IMU_PRESETS
    from tiltfusion.sim.robot.imu import MemsImuParams

    mpu = DATASHEETS["mpu6050"]
    robot = MemsImuParams()
    assert (robot.gyro_noise_dps_per_sqrt_hz, robot.rate_hz) == (mpu.gyro_noise_dps_rthz, mpu.rate_hz)
    assert robot.acc_noise_mps2_per_sqrt_hz == mpu.acc_noise_ug_rthz / 1e6 * 9.80665
    for name in ("mpu6050", "bmi160"):
        assert IMU_PRESETS[name].gyro_noise_dps_per_sqrt_hz == DATASHEETS[name].gyro_noise_dps_rthz
        assert IMU_PRESETS[name].acc_noise_ug_per_sqrt_hz == DATASHEETS[name].acc_noise_ug_rthz
