"""calibrate, tune and the self-tuning filter end to end, in a subprocess."""

import tomllib

import numpy as np
import pytest

from test_cli import one_error_line, read_csv, run
from tiltfusion import KalmanParams, simulate
from tiltfusion.estimators.rts import smooth


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    assert run("simulate", "static", "--duration", 60, "--seed", 7, "--out", d / "still.csv").returncode == 0
    assert run("simulate", "balance", "--duration", 30, "--seed", 8, "--out", d / "run.csv").returncode == 0
    return d


def test_calibrate_tune_filter_workflow(logs, tmp_path):
    prof = tmp_path / "robot.toml"
    res = run("calibrate", logs / "still.csv", "--out", prof, "--plot", tmp_path / "cal.png")
    assert res.returncode == 0, res.stderr
    assert "drift b(t)" in res.stdout and (tmp_path / "cal.png").read_bytes()[:4] == b"\x89PNG"
    data = tomllib.loads(prof.read_text())
    assert data["profile"]["source"] == "calibrated"
    assert data["calibration"]["incl_zero_v"]["unit"] == "V"
    assert data["calibration"]["incl_zero_v"]["source"] == "calibrated" and "date" in data["calibration"]
    res = run("tune", logs / "run.csv", "--profile", prof, "--out", prof, "--plot", tmp_path / "nis.png")
    assert res.returncode == 0, res.stderr
    assert "NIS" in res.stdout and "drift model held at the calibration" in res.stderr
    data = tomllib.loads(prof.read_text())
    assert {"calibration", "tuning", "filter"} <= set(data)
    assert data["tuning"]["r"]["source"] == "tuned" and data["tuning"]["identified"]["incl_var"]["unit"] == "deg^2"
    params = KalmanParams(**data["filter"])
    res = run("filter", logs / "run.csv", "--profile", prof, "--out", tmp_path / "est.csv")
    assert res.returncode == 0 and "tuned on" not in res.stderr
    header, sim = read_csv(logs / "run.csv")
    _, est = read_csv(tmp_path / "est.csv")
    truth = sim[:, header.index("true_angle")]
    err = np.sqrt(np.mean((est[50:, 1] - truth[50:]) ** 2))
    arduino = KalmanParams.arduino()
    from tiltfusion import TiltKalman

    e0 = TiltKalman(arduino).run(sim[:, 0], sim[:, 1], sim[:, 2]).angle
    assert err < 0.6 * np.sqrt(np.mean((e0[50:] - truth[50:]) ** 2))
    assert params.r > 0


def test_filter_tunes_itself_and_no_tune(logs, tmp_path):
    res = run("filter", logs / "run.csv", "--out", tmp_path / "a.csv")
    assert res.returncode == 0, res.stderr
    assert "tuned on the log" in res.stderr
    res = run("filter", logs / "run.csv", "--out", tmp_path / "b.csv", "--no-tune")
    assert res.returncode == 0 and "tuned on" not in res.stderr and "q_angle=0.001," in res.stderr


def test_filter_smooth_matches_api(logs, tmp_path):
    res = run("filter", logs / "run.csv", "--out", tmp_path / "s.csv", "--smooth", "--q-angle", 1e-4,
              "--q-drift", 1e-4, "--r", 0.1)
    assert res.returncode == 0, res.stderr
    _, est = read_csv(tmp_path / "s.csv")
    sim = simulate("balance", seed=8, duration_s=30)
    ref = smooth(KalmanParams(q_angle=1e-4, q_drift=1e-4, r=0.1), sim.t, sim.gyro, sim.incl)
    np.testing.assert_allclose(est[:, 1], ref.angle, atol=1e-6)


def test_tune_with_truth(logs, tmp_path):
    """`tune --truth` writes the filter with the least angle error against the truth: the
    error, computed here, is below the self-tuned filter's (which never saw the truth) and
    no single parameter halved or doubled lowers it (a local minimum of the RMSE)."""
    from tiltfusion import TiltKalman

    res = run("tune", logs / "run.csv", "--truth", "true_angle", "--out", tmp_path / "t.toml")
    assert res.returncode == 0, res.stderr
    data = tomllib.loads((tmp_path / "t.toml").read_text())
    assert data["tuning"]["method"] == "truth"
    assert run("tune", logs / "run.csv", "--out", tmp_path / "self.toml").returncode == 0
    header, sim = read_csv(logs / "run.csv")
    t, gyro, incl, truth = (sim[:, header.index(c)] for c in ("t", "gyro", "incl", "true_angle"))
    after = t >= t[0] + 1.0  # past the lock-on

    def rmse(p: KalmanParams) -> float:
        return float(np.sqrt(np.mean((TiltKalman(p).run(t, gyro, incl).angle - truth)[after] ** 2)))

    tuned = KalmanParams(**data["filter"])
    best = rmse(tuned)
    self_tuned = rmse(KalmanParams(**tomllib.loads((tmp_path / "self.toml").read_text())["filter"]))
    assert best <= self_tuned * 1.001, (best, self_tuned)
    for name in ("q_angle", "q_drift", "r"):
        for f in (0.5, 2.0):
            other = rmse(tuned.replace(**{name: getattr(tuned, name) * f}))
            assert other >= best * 0.999, (name, f, other, best)


def _bad(tmp_path, name, text=None):
    p = tmp_path / name
    if text is not None:
        p.write_text(text)
    return p


@pytest.mark.parametrize("case", ["moving", "short_cal", "short_tune", "no_column", "no_transient",
                                  "no_profile_drift", "flat"])
def test_bad_input_one_line_no_output(logs, tmp_path, case):
    out = tmp_path / "out.toml"
    if case == "moving":
        assert run("simulate", "dynamic", "--out", tmp_path / "dyn.csv").returncode == 0
        args, words = ["calibrate", tmp_path / "dyn.csv"], ["not static", "held still"]
    elif case == "short_cal":
        assert run("simulate", "static", "--duration", 3, "--out", tmp_path / "s.csv").returncode == 0
        args, words = ["calibrate", tmp_path / "s.csv"], ["too short", "at least 10 s"]
    elif case == "short_tune":
        assert run("simulate", "balance", "--duration", 4, "--out", tmp_path / "s.csv").returncode == 0
        args, words = ["tune", tmp_path / "s.csv"], ["too short", "at least 10 s"]
    elif case == "no_column":
        args, words = ["tune", logs / "run.csv", "--truth", "mocap"], ["missing column", "mocap"]
    elif case == "no_transient":
        prof = tmp_path / "flat.toml"
        assert run("sensors", "paper", "--out", prof).returncode == 0
        prof.write_text(prof.read_text().replace("drift_c1_dps = 1.5", "drift_c1_dps = 0.0"))
        assert run("simulate", "balance", "--duration", 20, "--sensors", prof, "--out", tmp_path / "f.csv").returncode == 0
        args, words = ["tune", tmp_path / "f.csv", "--drift", "fit"], ["no drift transient", "power-on"]
    elif case == "no_profile_drift":
        args, words = ["tune", logs / "run.csv", "--drift", "profile"], ["no calibrated drift model", "calibrate"]
    else:
        header, data = read_csv(logs / "run.csv")
        from tiltfusion.io.logs import write_csv

        write_csv(tmp_path / "flat.csv", {"t": data[:, 0], "gyro": data[:, 1], "incl": 0 * data[:, 2]})
        args, words = ["tune", tmp_path / "flat.csv"], ["did not converge", "inclinometer"]
    one_error_line(run(*args, "--out", out), *words)
    assert not out.exists()


def test_user_log_generic_profile_honest_sigma(tmp_path):
    """Issue 9: a user's log (not a CRS03/WQ90: gyro beyond the paper's +-100 deg/s) with no
    --sensors is read with the generic profile, the ranges seen are reported, the self-tuned
    filter's angle_std is honest (NEES near 1) and `tune` records the expected-error choice."""
    from tiltfusion.io.logs import write_csv
    from tiltfusion.sim.heldout import LogSpec, simulate_log

    log = simulate_log(LogSpec(duration_s=60.0, motion=((30.0, 0.2), (6.0, 2.0))), seed=2)
    assert np.max(np.abs(log.gyro)) > 100
    p = tmp_path / "user.csv"
    write_csv(p, {"t": log.t, "gyro": log.gyro, "incl": log.incl})
    res = run("filter", p, "--out", tmp_path / "est.csv")
    assert res.returncode == 0, res.stderr
    assert "sensors 'generic'" in res.stderr and "gyro spans" in res.stderr and "tuned on the log" in res.stderr
    assert "expected angle RMSE" in res.stderr
    _, est = read_csv(tmp_path / "est.csv")
    k = log.t >= 1
    nees = np.mean((est[k, 1] - log.true_angle[k]) ** 2 / est[k, 4] ** 2)
    assert 0.7 <= nees <= 1.4
    res = run("tune", p, "--out", tmp_path / "u.toml")
    assert res.returncode == 0, res.stderr
    tun = tomllib.loads((tmp_path / "u.toml").read_text())["tuning"]
    assert tun["choice"] == "identified" and 0.99 < tun["two_state_cost_ratio"] < 1.01
    assert tun["expected_nees"] == pytest.approx(1.0, rel=1e-3) and "warnings" not in tun
    assert tomllib.loads((tmp_path / "u.toml").read_text())["profile"]["name"] == "generic"
    # the paper preset, named, still refuses the fast gyro
    one_error_line(run("filter", p, "--out", tmp_path / "x.csv", "--sensors", "paper"), "beyond the gyro's range")
