"""The command line end to end, in a subprocess, as a user runs it."""

import csv
import os
import subprocess
import sys

import numpy as np
import pytest

from tiltfusion import TiltKalman, simulate
from tiltfusion.logio import write_csv


def run(*args, cwd=None):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, "-m", "tiltfusion", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, env=env, timeout=600)


def one_error_line(res, *words):
    assert res.returncode == 2, res
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def dyn_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    res = run("simulate", "dynamic", "--out", d / "dyn.csv", "--seed", 4)
    assert res.returncode == 0, res.stderr
    return d / "dyn.csv"


def read_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def test_simulate_writes_log_with_truth(dyn_log):
    header, data = read_csv(dyn_log)
    assert header[:3] == ["t", "gyro", "incl"]
    assert {"gyro_v", "incl_v", "true_angle", "true_rate", "true_drift"} <= set(header)
    assert len(data) == 1000
    sim = simulate("dynamic", seed=4)
    np.testing.assert_allclose(data[:, header.index("true_angle")], sim.true_angle, atol=1e-8)


def test_filter_matches_python_api(dyn_log, tmp_path):
    out = tmp_path / "est.csv"
    res = run("filter", dyn_log, "--out", out, "--q-angle", 1e-4, "--q-drift", 1e-3, "--r", 0.05,
              "--chunk-rows", 128)
    assert res.returncode == 0, res.stderr
    assert "wrote" in res.stdout
    header, data = read_csv(out)
    assert header == ["t", "angle", "rate", "drift", "angle_std", "drift_std"]
    sim = simulate("dynamic", seed=4)
    est = TiltKalman(q_angle=1e-4, q_drift=1e-3, r=0.05).run(sim.t, sim.gyro, sim.incl)
    np.testing.assert_allclose(data[:, 1], est.angle, atol=1e-6)
    np.testing.assert_allclose(data[:, 4], est.angle_std, rtol=1e-8)


def test_filter_from_voltages_and_plot(dyn_log, tmp_path):
    header, data = read_csv(dyn_log)
    volts = tmp_path / "volts.csv"
    write_csv(volts, {"t": data[:, 0], "gyro_v": data[:, header.index("gyro_v")],
                      "incl_v": data[:, header.index("incl_v")]})
    res = run("filter", volts, "--out", tmp_path / "e.csv", "--plot", tmp_path / "e.png", "--sensors", "paper")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"
    _, est = read_csv(tmp_path / "e.csv")
    truth = data[:, header.index("true_angle")]
    assert np.sqrt(np.mean((est[:, 1] - truth) ** 2)) < 3.0


def test_filter_profile_filter_section(dyn_log, tmp_path):
    prof = tmp_path / "robot.toml"
    assert run("sensors", "paper", "--out", prof).returncode == 0
    prof.write_text(prof.read_text() + "\n[filter]\nq_angle = 0.0001\nq_drift = 0.001\nr = 0.05\n")
    res = run("filter", dyn_log, "--out", tmp_path / "a.csv", "--profile", prof)
    assert res.returncode == 0, res.stderr
    assert "q_angle=0.0001" in res.stderr
    prof.write_text(prof.read_text() + "bogus = 1\n")
    one_error_line(run("filter", dyn_log, "--out", tmp_path / "b.csv", "--profile", prof), "bogus", "robot.toml")


def test_filter_repairs_missing_incl(tmp_path):
    p = tmp_path / "gappy.csv"
    p.write_text("t,gyro,incl\n0,0,1\n0.02,0,\n0.04,0,1\n")
    res = run("filter", p, "--out", tmp_path / "e.csv")
    assert res.returncode == 0
    assert "prediction-only" in res.stderr
    assert len(read_csv(tmp_path / "e.csv")[1]) == 3


@pytest.mark.parametrize("text,words", [
    ("t,gyro\n0,1\n", ["log.csv:1", "missing column", "incl"]),
    ("t,gyro,incl\n0,1,0\n0.02,x1,0\n", ["log.csv:3", "gyro", "'x1' is not a number"]),
    ("t,gyro,incl\n0,1,0\n0.02,nan,0\n", ["log.csv:3", "gyro", "nan"]),
    ("t,gyro,incl\n0,1,0\n0.02,1,inf\n", ["log.csv:3", "incl", "finite"]),
    ("", ["log.csv", "empty file"]),
    ("t,gyro,incl\n0,1,0\n0,1,0\n", ["log.csv:3", "'t'", "repeats"]),
    ("t,gyro,incl\n0,1,0\n-1,1,0\n", ["log.csv:3", "'t'", "backwards"]),
    ("t,gyro,incl\n0,20000,0\n", ["log.csv:2", "gyro", "range"]),  # generic: beyond physical plausibility
    ("t,gyro_v,incl\n0,2.5,0\n", ["log.csv:1", "gyro_v", "volts", "profile"]),
])
def test_filter_bad_input_one_line_no_output(tmp_path, text, words):
    p = tmp_path / "log.csv"
    p.write_text(text)
    out = tmp_path / "est.csv"
    one_error_line(run("filter", p, "--out", out), *words)
    assert not out.exists()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["log.csv"]  # no temporary left


def test_failed_filter_keeps_previous_output(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("t,gyro,incl\n" + "".join(f"{k * 0.02},0,0\n" for k in range(100)) + "2.0,abc,0\n")
    out = tmp_path / "est.csv"
    out.write_text("previous\n")
    one_error_line(run("filter", p, "--out", out, "--chunk-rows", 10), "log.csv:102")
    assert out.read_text() == "previous\n"


@pytest.mark.parametrize("args,words", [
    (["filter", "x.csv", "--out", "y.csv", "--bogus"], ["No such option", "--bogus"]),
    (["filter", "x.csv"], ["--out"]),
    (["filter", "x.csv", "--out", "y.csv", "--r", "abc"], ["--r"]),
    (["filter", "x.csv", "--out", "y.csv", "--r", "-1"], ["--r", ">= 0"]),
    (["filter", "x.csv", "--out", "y.csv", "--r", "0"], ["r must be"]),
    (["filter", "x.csv", "--out", "y.csv", "--timing", "later"], ["--timing"]),
    (["filter", "x.csv", "--out", "y.csv", "--sensors", "wq91"], ["unknown sensor preset", "wq91"]),
    (["filter", "x.csv", "--out", "y.csv"], ["x.csv", "no such file"]),
    (["simulate", "sideways", "--out", "y.csv"], ["unknown scenario", "sideways"]),
    (["simulate", "static", "--out", "y.csv", "--duration", "-3"], ["duration"]),
    (["frobnicate"], ["No such command"]),
    (["sensors", "nope"], ["unknown sensor preset"]),
])
def test_bad_options_one_line(tmp_path, args, words):
    one_error_line(run(*args, cwd=tmp_path), *words)
    assert not (tmp_path / "y.csv").exists()


def test_help_and_version():
    res = run("--help")
    assert res.returncode == 0 and "reproduce" in res.stdout and "filter" in res.stdout
    assert run("--version").returncode == 0
    assert run("filter", "--help").returncode == 0


def test_sensors_profile_roundtrip(tmp_path):
    res = run("sensors", "paper", "--out", tmp_path / "p.toml")
    assert res.returncode == 0
    res = run("simulate", "static", "--out", tmp_path / "s.csv", "--sensors", tmp_path / "p.toml", "--duration", 2)
    assert res.returncode == 0, res.stderr
    assert len(read_csv(tmp_path / "s.csv")[1]) == 100
