"""The model-matched filter (issue 9, item 2): one step text for streaming, batch, the
smoother and C; the identified model's likelihood; auto-tuned accuracy against the
exact-model filter on held-out logs with lag and correlated noise; the [matched] profile
table through tune, filter, stream and export-c."""

import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tiltfusion import tuning
from tiltfusion.cli import main
from tiltfusion.errors import ParameterError
from tiltfusion.estimators.matched import MatchedFilter, MatchedParams, looks_held
from tiltfusion.export_c import export_c
from tiltfusion.logio import write_csv
from tiltfusion.matched_fit import auto_filter
from tiltfusion.sensors import get_profile
from tiltfusion.sim_logs import exact_model, simulate_log
from tiltfusion.sim_pendulum import simulate_pendulum
from tiltfusion.tuning import SETTLE_S

EVERYTHING = MatchedParams(q_angle=0.01, q_drift=4e-4, incl_var=0.5, incl_corr_s=0.05, incl_lag_s=0.03, sine_law=True,
                           quant_var=0.005, gyro_range_dps=150.0, clip_rate_std_dps=30.0, lever_arm_m=0.3,
                           motion_var=1e-4, robust_k=2.0, held_readings=True)


@pytest.fixture(scope="module")
def pendulum():
    return simulate_pendulum(20.0, seed=7)


def _stream(p, t, gyro, incl):
    f = MatchedFilter(p)
    dt = np.diff(t, prepend=t[0])
    return [f.update(float(g), float(z), float(d)) for g, z, d in zip(gyro, incl, dt)]


def test_streaming_batch_and_chunks_are_bit_equal(pendulum):
    log = pendulum
    assert np.count_nonzero(np.abs(log.gyro) >= 150.0) > 10  # the clipping branch runs
    rows = _stream(EVERYTHING, log.t, log.gyro, log.incl)
    est = MatchedFilter(EVERYTHING).run(log.t, log.gyro, log.incl)
    for k, name in enumerate(("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")):
        np.testing.assert_array_equal(np.array([r[k] for r in rows]), getattr(est, name), err_msg=name)
    f = MatchedFilter(EVERYTHING)
    parts = [f.run(log.t[a:b], log.gyro[a:b], log.incl[a:b]) for a, b in ((0, 700), (700, 1313), (1313, len(log)))]
    np.testing.assert_array_equal(np.concatenate([p.angle for p in parts]), est.angle)


def test_likelihood_and_angles_are_the_identified_models():
    log = simulate_log("lag", seed=11, duration_s=40)
    for m in (exact_model("lag"), exact_model("correlated")):
        f = MatchedFilter(MatchedParams.from_model(m))
        est = f.run(log.t, log.gyro, log.incl)
        nll, _ = tuning._model_nll(m, log.t, log.gyro, log.incl)
        assert f.nll == pytest.approx(nll, rel=1e-10, abs=1e-8)
        np.testing.assert_allclose(est.angle, tuning.model_filter(m, log.t, log.gyro, log.incl).angle, atol=1e-9)


def test_parameters_are_checked():
    with pytest.raises(ParameterError, match="incl_var"):
        MatchedParams(q_angle=1e-3, q_drift=0.0, incl_var=0.0)
    with pytest.raises(ParameterError, match="robust_k"):
        MatchedParams(q_angle=1e-3, q_drift=0.0, incl_var=0.1, robust_k=-1.0)
    with pytest.raises(ParameterError, match="dt"):
        MatchedFilter(EVERYTHING).update(1.0, 0.0, -0.01)


def test_held_readings_are_told_from_a_quantised_sensor(pendulum):
    assert looks_held(pendulum.incl)
    rng = np.random.default_rng(0)
    quantised = np.round(0.02 * rng.standard_normal(3000), 2)  # a still, coarse sensor: chance repeats
    assert not looks_held(quantised)
    assert not looks_held(simulate_log("white", seed=1, duration_s=20).incl)


def _rmse(a, truth, keep):
    return float(np.sqrt(np.mean((a - truth)[keep] ** 2)))


@pytest.mark.parametrize("name,seed,matched", [("lag", 21, True), ("correlated", 22, None)])
def test_auto_tuned_filter_is_within_5_percent_of_the_exact_model(name, seed, matched):
    """Held-out seeds: tune with no truth, the filter `filter` would choose (the matched
    one with a 0.1-s lag; either where the 2-state filter costs under 5 %), against the
    filter and the RTS smoother of the true model; its angle_std is honest (NEES)."""
    log = simulate_log(name, seed=seed)
    keep = log.t >= log.t[0] + SETTLE_S
    auto = auto_filter(log.t, log.gyro, log.incl, sine_law=False)
    assert (auto.matched is not None) == bool(auto.why)
    if matched:
        assert auto.matched is not None
    est = auto.run(log.t, log.gyro, log.incl)
    exact = MatchedParams.from_model(exact_model(name), drift0_dps=float(log.true_bias[0]), p0_drift=1e-4)
    ex = MatchedFilter(exact).run(log.t, log.gyro, log.incl)
    assert _rmse(est.angle, log.true_angle, keep) / _rmse(ex.angle, log.true_angle, keep) <= 1.05
    sm = auto.smooth(log.t, log.gyro, log.incl)
    ex_s = MatchedFilter(exact).smooth(log.t, log.gyro, log.incl)
    assert _rmse(sm.angle, log.true_angle, keep) / _rmse(ex_s.angle, log.true_angle, keep) <= 1.05
    assert _rmse(sm.angle, log.true_angle, keep) < 0.9 * _rmse(est.angle, log.true_angle, keep)
    nees = np.mean(((est.angle - log.true_angle) ** 2 / est.angle_var)[keep])
    ok = keep & np.isfinite(est.innovation)
    nis = np.mean(est.innovation[ok] ** 2 / est.innovation_var[ok])
    assert 0.7 <= nees <= 1.4 and 0.8 <= nis <= 1.25


def test_white_noise_keeps_the_two_state_filter():
    log = simulate_log("white", seed=23, duration_s=60)
    auto = auto_filter(log.t, log.gyro, log.incl, sine_law=False)
    assert auto.matched is None and auto.ratio <= 1.05 and not auto.why


# ---------------------------------------------------------------------------- CLI and C

def _csv(path):
    return np.genfromtxt(path, delimiter=",", names=True)


@pytest.fixture(scope="module")
def lag_profile(tmp_path_factory):
    d = tmp_path_factory.mktemp("matched")
    log = simulate_log("lag", seed=31, duration_s=60)
    write_csv(d / "lag.csv", {"t": log.t, "gyro": log.gyro, "incl": log.incl, "true_angle": log.true_angle})
    from tiltfusion.sensors import GyroModel, InclinometerModel, SensorProfile, save_profile

    save_profile(SensorProfile(name="generic", gyro=GyroModel(range_dps=500.0),
                               inclinometer=InclinometerModel(range_deg=90.0, sensitivity_law="linear")),
                 d / "generic.toml")
    assert main(["tune", str(d / "lag.csv"), "--sensors", str(d / "generic.toml"), "--out", str(d / "tuned.toml")]) == 0
    return d


def test_tune_writes_matched_and_filter_uses_it(lag_profile, capsys):
    d = lag_profile
    text = (d / "tuned.toml").read_text()
    assert "[matched]" in text and "incl_lag_s" in text
    capsys.readouterr()
    assert main(["filter", str(d / "lag.csv"), "--sensors", str(d / "tuned.toml"), "--out", str(d / "m.csv")]) == 0
    assert "model-matched filter" in capsys.readouterr().err
    assert main(["filter", str(d / "lag.csv"), "--sensors", str(d / "tuned.toml"), "--out", str(d / "k.csv"),
                 "--two-state"]) == 0
    assert "model-matched" not in capsys.readouterr().err
    assert main(["filter", str(d / "lag.csv"), "--sensors", str(d / "tuned.toml"), "--out", str(d / "s.csv"),
                 "--smooth"]) == 0
    truth = _csv(d / "lag.csv")["true_angle"]
    err = {k: np.sqrt(np.mean((_csv(d / f"{k}.csv")["angle"] - truth)[50:] ** 2)) for k in "mks"}
    assert err["s"] < err["m"] < err["k"]


def test_replayed_stream_uses_the_matched_filter(lag_profile):
    d = lag_profile
    r = subprocess.run([sys.executable, "-m", "tiltfusion", "stream", "--replay", str(d / "lag.csv"), "--speed", "0",
                        "--sensors", str(d / "tuned.toml"), "--no-view", "--no-readout", "--out", str(d / "st.csv")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "model-matched" in r.stderr
    np.testing.assert_allclose(_csv(d / "st.csv")["angle"], _csv(d / "m.csv")["angle"], atol=1e-6)


def test_a_bad_matched_table_is_one_line_exit_2(lag_profile, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((lag_profile / "tuned.toml").read_text().replace("[matched]\n", "[matched]\nlever = 2.0\n"))
    r = subprocess.run([sys.executable, "-m", "tiltfusion", "filter", str(lag_profile / "lag.csv"), "--sensors",
                        str(bad), "--out", str(tmp_path / "e.csv")], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "lever" in r.stderr
    assert not (tmp_path / "e.csv").exists()


GCC = shutil.which("gcc")


@pytest.mark.skipif(GCC is None, reason="needs gcc")
def test_c_export_matches_python(tmp_path):
    """Every branch on (clipping, lever arm, Huber, held readings, sine law, lag, noise):
    the C99 float32 filter within 1e-3 deg of Python over 5 minutes."""
    log = simulate_pendulum(300.0, seed=8)
    export_c(tmp_path, tuning.KalmanParams(), get_profile("paper"), filters=("matched",), matched_params=EVERYTHING)
    write_csv(tmp_path / "log.csv", log.as_columns())
    exe = tmp_path / "lm"
    subprocess.run([GCC, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", f"-I{tmp_path}",
                    str(tmp_path / "extras" / "tf_log_matched.c"), str(tmp_path / "tf_matched.c"), "-lm", "-o",
                    str(exe)], check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe), str(tmp_path / "log.csv")], check=True, capture_output=True, text=True).stdout
    (tmp_path / "c.csv").write_text(out)
    c = _csv(tmp_path / "c.csv")
    py = MatchedFilter(EVERYTHING).run(log.t, log.gyro, log.incl)
    assert np.max(np.abs(c["angle"] - py.angle)) < 1e-3
    assert np.max(np.abs(c["angle_std"] / np.sqrt(py.angle_var) - 1)) < 1e-3
    with pytest.raises(ParameterError, match="MatchedParams"):
        export_c(tmp_path / "x", tuning.KalmanParams(), get_profile("paper"), filters=("matched",))
