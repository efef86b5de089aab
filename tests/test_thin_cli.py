"""The thin command line (issue 13 items 4-5, issue 11 item 6): the policy and the loops live in
the library and give what the commands give; the library's messages name settings, which the
command line shows as its flags; one registry per concept; one CSV header for the C programs;
progress bars on the long commands."""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltfusion.cli import FLAGS, main
from tiltfusion.errors import ParameterError, as_flags, setting
from tiltfusion.estimators import KalmanParams, TiltKalman
from tiltfusion.filtering import filter_single_log, smooth_single_log
from tiltfusion.io.logs import read_log, write_csv
from tiltfusion.registry import Registry
from tiltfusion.sensors.models import PRESETS
from tiltfusion.sim.scenarios import simulate
from tiltfusion.tuning.policy import TUNE_STAGES, calibrate_profile, tune_profile, tuning_source

SRC = Path(__file__).resolve().parent.parent / "src" / "tiltfusion"
PAPER = PRESETS["paper"]


def _cli(args, tmp_path):
    return subprocess.run([sys.executable, "-m", "tiltfusion", *map(str, args)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("thin")
    for name, scenario, seed, dur in (("run", "dynamic", 11, 14.0), ("still", "static", 12, 30.0)):
        write_csv(d / f"{name}.csv", simulate(scenario, PAPER, seed=seed, duration_s=dur).as_columns())
    return d


# ------------------------------------------------------------------ settings in messages, flags on the CLI

def test_a_setting_reads_as_its_flag():
    msg = f"use {setting('bad_acc', 'predict')} or give {setting('gyro_range')}; {setting('view', False)}"
    assert msg == "use `bad_acc='predict'` or give `gyro_range`; `view=False`"
    assert as_flags(msg, FLAGS) == "use --bad-acc predict or give --gyro-range; --no-view"
    assert as_flags(f"{setting('baud', 115200)} {setting('rate_hz')} `nobody`", FLAGS) == "--baud 115200 --rate `nobody`"


def _library_strings():
    """Every string literal of the library (not the CLI), docstrings left out."""
    for f in SRC.rglob("*.py"):
        if f.name == "cli.py":
            continue
        tree = ast.parse(f.read_text(encoding="utf-8"))
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and n.body
                and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if isinstance(node, ast.JoinedStr):
                text = "".join(v.value for v in node.values if isinstance(v, ast.Constant))
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
                text = node.value
            else:
                continue
            yield f.relative_to(SRC), node.lineno, text


def test_library_messages_name_no_command_line_flag():
    flag = re.compile(r"(?<![\w`-])--[a-z][a-z0-9-]+")
    bad = [f"{f}:{line}: {text[:70]!r}" for f, line, text in _library_strings()
           if flag.search(text) and "tiltfusion " not in text]  # a whole command line shown as an example is fine
    assert not bad, "library strings that name a CLI flag (use tiltfusion.errors.setting):\n" + "\n".join(bad)


def test_the_cli_shows_the_library_setting_as_its_flag(tmp_path):
    write_csv(tmp_path / "imu.csv", {"t": np.arange(50) * 0.01, "gx": np.zeros(50), "gy": np.zeros(50),
                                     "gz": np.zeros(50), "ax": np.zeros(50), "ay": np.zeros(50),
                                     "az": np.full(50, 9.8)})
    res = _cli(["filter", "imu.csv", "--axis", "x", "--up", "x", "--out", "e.csv"], tmp_path)
    assert res.returncode == 2 and "choose --up as one of the other axes" in res.stderr and "`" not in res.stderr
    assert not (tmp_path / "e.csv").exists()


# ------------------------------------------------------------------ the policy, one place

def test_the_tuning_comes_from_one_rule(tmp_path):
    prof = tmp_path / "p.toml"
    assert main(["sensors", "paper", "--out", str(prof)]) == 0
    assert tuning_source(str(prof), {}) == "defaults" and tuning_source("paper", {"q_drift": None}) == "defaults"
    assert tuning_source("paper", {"r": 0.1}) == "options"
    prof.write_text(prof.read_text() + "\n[filter]\nq_angle = 0.002\n")
    assert tuning_source(str(prof), {"r": 0.1}) == "profile [filter]"


def test_tune_and_calibrate_profiles_from_the_library(logs, tmp_path):
    stages = []
    done = tune_profile(str(logs / "run.csv"), str(tmp_path / "t.toml"), "paper", drift="random-walk",
                        stage=stages.append)
    assert stages == list(TUNE_STAGES) and len(done.data.t) == 700 and not done.cut
    text = (tmp_path / "t.toml").read_text()
    assert "[filter]" in text and "[tuning]" in text and f"q_angle = {done.res.params.q_angle!r}" in text
    cut = tune_profile(str(logs / "run.csv"), str(tmp_path / "w.toml"), "paper", drift="random-walk", window_s=11.0)
    assert cut.cut and cut.data.t[-1] < 11.0
    with pytest.raises(ParameterError, match="`drift='profile'`: 'paper' has no calibrated drift model"):
        tune_profile(str(logs / "run.csv"), str(tmp_path / "x.toml"), "paper", drift="profile")
    cal = calibrate_profile(str(logs / "still.csv"), str(tmp_path / "c.toml"), "paper")
    assert cal.kind == "single-axis" and "[calibration]" in (tmp_path / "c.toml").read_text()


@pytest.mark.parametrize("matched", [False, True])
def test_the_single_axis_loop_is_the_filter_chunk_by_chunk(logs, tmp_path, matched):
    from tiltfusion.estimators.matched import MatchedFilter, MatchedParams

    params = KalmanParams(q_angle=0.002, q_drift=0.004, r=0.05)
    mp = MatchedParams(q_angle=0.002, q_drift=0.004, incl_var=0.05, incl_corr_s=0.05) if matched else None
    lines = []
    for rows in (7, 65536):  # chunks of 7 rows: the filter's state carries over, the output is the same
        n = filter_single_log(str(logs / "run.csv"), str(tmp_path / f"e{rows}.csv"), PAPER, params, matched=mp,
                              chunk_rows=rows, echo=lines.append, precision=None)
        assert n == 700
    assert (tmp_path / "e7.csv").read_bytes() == (tmp_path / "e65536.csv").read_bytes()
    log = read_log(logs / "run.csv", PAPER)
    want = (MatchedFilter(mp) if matched else TiltKalman(params)).run(log.t, log.gyro, log.incl)
    got = np.genfromtxt(tmp_path / "e7.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(got["angle"], want.angle)
    np.testing.assert_array_equal(got["drift_std"], want.drift_std)
    assert lines[-1].startswith("filtered 700 rows")
    smooth_single_log(str(logs / "run.csv"), str(tmp_path / "s.csv"), PAPER, params, matched=mp)
    s = np.genfromtxt(tmp_path / "s.csv", delimiter=",", names=True)
    assert len(s) == 700 and np.mean(s["angle_std"]) < np.mean(got["angle_std"])  # the smoother knows more


# ------------------------------------------------------------------ one TOML table check for every table

def test_every_table_is_checked_by_one_rule():
    from dataclasses import dataclass

    from tiltfusion.errors import InputError
    from tiltfusion.files import toml_table

    @dataclass
    class T:
        x: float = 1.0
        n: int = 2
        on: bool = True
        name: str = "a"

    assert toml_table({"t": {"x": 3, "n": 4, "on": False}}, "t", T, "f.toml") == {"x": 3.0, "n": 4, "on": False}
    assert toml_table({}, "t", T, "f.toml") == {}
    for table, words in (({"y": 1.0}, "unknown key 'y' in [t] (known: x, n, on, name)"),
                         ({"x": True}, "[t] x = True is not a number"), ({"n": 2.5}, "is not a whole number"),
                         ({"on": 1}, "is not true or false"), ({"name": 3}, "is not a string")):
        with pytest.raises(InputError, match=re.escape(words)):
            toml_table({"t": table}, "t", T, "f.toml")
    with pytest.raises(InputError, match=r"f.toml: \[t\] must be a table, got t = 3"):
        toml_table({"t": 3}, "t", T, "f.toml")


# ------------------------------------------------------------------ one registry per concept

def test_a_registry_names_what_it_holds(tmp_path):
    reg = Registry("gadget", {"a": 1, "b": 2}, label="presets", hint="; or give a .toml file")
    with pytest.raises(ParameterError, match=r"unknown gadget 'c' \(presets: a, b; or give a .toml file\)"):
        reg["c"]
    assert reg.named_or_file("a", lambda p: 0) == 1
    assert reg.named_or_file(tmp_path / "x.toml", lambda p: p.name) == "x.toml"
    from tiltfusion.sim.logs import SIMULATIONS

    with pytest.raises(ParameterError, match="unknown scenario 'walk' .*static, dynamic, balance, imu, pendulum"):
        SIMULATIONS["walk"]


# ------------------------------------------------------------------ the C programs share tf_csv_io.h

@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_exported_log_filter_reads_through_the_shared_header(tmp_path):
    from tiltfusion.export.c import export_c

    files = export_c(tmp_path, KalmanParams(), PAPER)
    assert str(tmp_path / "tf_csv_io.h") in files
    for src in tmp_path.rglob("*.[ci]*"):  # every program and sketch reads and prints through it
        if src.name.startswith(("tf_log_", "tiltfusion_")):
            assert '#include "tf_csv_io.h"' in src.read_text(), src
    exe = tmp_path / "run"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", f"-I{tmp_path}",
                    str(tmp_path / "extras/tf_log_filter.c"), str(tmp_path / "tf_tilt.c"), "-lm", "-o", str(exe)],
                   check=True)
    (tmp_path / "ok.csv").write_text("incl,t,other,gyro\n0.5,0,x,1\n\n,0.02,y,1\n0.7,0.04,z,1\n")
    out = subprocess.run([str(exe), str(tmp_path / "ok.csv")], capture_output=True, text=True, check=True).stdout
    rows = out.splitlines()
    assert rows[0] == "t,angle,rate,drift,angle_std,drift_std" and len(rows) == 4  # the blank line skipped
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "0.02", "0.04"]
    (tmp_path / "short.csv").write_text("t,gyro,incl\n0,1,0.5\n0.02,1\n")
    bad = subprocess.run([str(exe), str(tmp_path / "short.csv")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip() == f"{tmp_path / 'short.csv'}:3: too few fields"
    (tmp_path / "nogyro.csv").write_text("t,incl\n0,1\n")
    bad = subprocess.run([str(exe), str(tmp_path / "nogyro.csv")], capture_output=True, text=True)
    assert bad.returncode == 2 and "need the columns t, gyro" in bad.stderr


# ------------------------------------------------------------------ progress bars

def test_progress_bars_on_tune_and_balance(logs, tmp_path):
    shutil.copy(logs / "run.csv", tmp_path / "run.csv")
    res = _cli(["tune", "run.csv", "--sensors", "paper", "--drift", "random-walk", "--out", "t.toml", "--progress"],
               tmp_path)
    assert res.returncode == 0, res.stderr
    assert "run.csv:" in res.stderr and "step" in res.stderr and TUNE_STAGES[-1] in res.stderr
    plain = _cli(["tune", "run.csv", "--sensors", "paper", "--drift", "random-walk", "--out", "u.toml"], tmp_path)
    assert plain.returncode == 0 and "step" not in plain.stderr and "\r" not in plain.stderr  # not a terminal
    args = ["balance", "--scenario", "stand", "--estimator", "kalman,gyro", "--animate", "none"]
    res = _cli(args + ["--out", "bal", "--progress"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "balance:" in res.stderr and "2/2" in res.stderr and "stand" in res.stderr
    plain = _cli(args + ["--out", "bal2"], tmp_path)
    assert plain.returncode == 0 and "\r" not in plain.stderr and "2/2" not in plain.stderr


def test_progress_bar_on_bench_broad(tmp_path):
    from test_broad import write_trial

    write_trial(tmp_path / "a.hdf5", n_s=4.0)
    write_trial(tmp_path / "b.hdf5", seed=1, n_s=4.0)
    res = _cli(["bench", "broad", "a.hdf5", "b.hdf5", "--estimators", "tiltfusion", "--no-timing", "--progress"],
               tmp_path)
    assert res.returncode == 0, res.stderr
    assert "bench broad:" in res.stderr and "2/2" in res.stderr and "| tiltfusion |" in res.stdout


# ------------------------------------------------------------------ stream and export-c: one library call each

def _body_lines(func) -> int:
    """The lines of a command's body, its docstring left out."""
    import inspect

    node = ast.parse(inspect.getsource(func).lstrip()).body[0]
    body = node.body[1:] if isinstance(node.body[0], ast.Expr) else node.body
    return body[-1].end_lineno - body[0].lineno + 1


def test_stream_and_export_c_are_thin(tmp_path, monkeypatch):
    import tiltfusion.export.firmware as firmware
    import tiltfusion.live as live
    from tiltfusion import cli

    seen = {}

    class Summary:
        warnings, files = ["a warning"], ["x.csv"]

        def line(self):
            return "streamed 0 samples"

    def fake_open(opts, echo, signals):
        seen["stream"] = opts
        return type("L", (), {"run": lambda self: Summary()})()

    def fake_export(req):
        seen["export"] = req
        return firmware.ExportResult(["fw/tf_tilt.c"], ["a note"])

    monkeypatch.setattr(live, "open_stream", fake_open)
    monkeypatch.setattr(firmware, "export_firmware", fake_export)
    assert main(["stream", "--replay", "log.csv", "--speed", "0", "--axis", "x", "--up", "y", "--r", "0.3",
                 "--time-unit", "ms", "--no-view", "--duration", "2.5", "--imu-height", "0.2"]) == 0
    o = seen["stream"]
    assert (o.replay, o.speed, o.axis, o.up, o.view, o.duration_s, o.imu_height_m) == ("log.csv", 0.0, "x", "y",
                                                                                       False, 2.5, 0.2)
    assert o.tuning["r"] == 0.3 and o.format_given == ("time_unit",) and o.fmt.time_unit == "ms"
    assert main(["export-c", "--filter", "tilt", "--q-drift", "0.01", "--axis", "z", "--out", "fw"]) == 0
    r = seen["export"]
    assert (r.out_dir, r.filter, r.tuning["q_drift"], r.axis, r.up, r.two_state) == ("fw", "tilt", 0.01, "z", None,
                                                                                      False)
    # the commands parse, call, print: the setting up lives in the library
    assert _body_lines(cli.stream_cmd.callback) <= 40 and _body_lines(cli.export_c_cmd.callback) <= 15


def test_stream_and_export_c_refuse_in_settings_shown_as_flags(tmp_path):
    from tiltfusion.export.firmware import ExportRequest, export_firmware
    from tiltfusion.io.stream import StopSignals
    from tiltfusion.live import StreamOptions, open_stream

    with pytest.raises(ParameterError, match=re.escape("`q_angle` sets the single-axis filter, which "
                                                       "`filter='tilt3d'` does not export")):
        export_firmware(ExportRequest(out_dir=tmp_path / "fw", filter="tilt3d", tuning={"q_angle": 0.1}))
    with pytest.raises(ParameterError, match=re.escape("`model_aided` goes with `filter='model-aided'`")):
        export_firmware(ExportRequest(out_dir=tmp_path / "fw", model_aided="m.toml"))
    assert not (tmp_path / "fw").exists()
    signals = StopSignals()
    with pytest.raises(ParameterError, match=re.escape("give either `port` PORT or `replay` LOG")):
        open_stream(StreamOptions(), echo=print, signals=signals)
    with pytest.raises(ParameterError, match=re.escape("`time_unit` applies to `replay` LOG only")):
        open_stream(StreamOptions(port="/dev/null", format_given=("time_unit",)), echo=print, signals=signals)
    assert not signals._old  # refused before the signals are taken
    res = _cli(["export-c", "--filter", "tilt3d", "--drift-T", "5", "--out", "fw"], tmp_path)
    assert res.returncode == 2 and "--drift-T sets the single-axis filter, which --filter tilt3d" in res.stderr


def test_the_estimators_are_a_registry():
    from tiltfusion.estimators import ESTIMATORS, make_estimator

    assert isinstance(ESTIMATORS, Registry) and ESTIMATORS["gyro"].__name__ == "GyroIntegration"
    with pytest.raises(ParameterError, match=r"^unknown estimator 'kalmann' \(known: kalman, inclinometer, gyro"):
        make_estimator("kalmann")


def test_one_lazy_import_for_the_packages():
    import tiltfusion
    import tiltfusion.sim.robot as robot
    from tiltfusion.lazy import lazy_names

    assert tiltfusion.__getattr__.__module__ == robot.__getattr__.__module__ == "tiltfusion.lazy"
    assert "Tilt3D" in dir(tiltfusion) and "simulate_balance" in dir(robot)
    with pytest.raises(AttributeError, match="module 'tiltfusion.sim.robot' has no attribute 'nope'"):
        robot.nope
    get, _ = lazy_names("tiltfusion.sim.robot", {".model": ("RobotParams",)})
    assert get("RobotParams") is robot.RobotParams


# ------------------------------------------------------------------ filter and tune: one library call each

def test_filter_and_tune_are_thin(monkeypatch):
    import tiltfusion.batch as batch
    import tiltfusion.tune_log as tune_log
    from tiltfusion import cli

    seen = {}

    def fake_filter(req, echo, error=None):
        seen["filter"] = req
        return batch.FilterOutcome(files=["e.csv"])

    def fake_tune(req, say, echo):
        seen["tune"] = req

    monkeypatch.setattr(batch, "run_filter", fake_filter)
    monkeypatch.setattr(tune_log, "run_tune", fake_tune)
    assert main(["filter", "a.csv", "b.csv", "--out-dir", "est", "--jobs", "2", "--tilt3d", "--latency-ms", "12",
                 "--q-angle", "0.01", "--no-rest", "--time-unit", "ms", "--imu-height", "0.2"]) == 0
    f = seen["filter"]
    assert (f.logs, f.out_dir, f.jobs, f.job.tilt2d, f.latency_ms, f.job.rest, f.imu_height_m) == (
        ("a.csv", "b.csv"), "est", 2, True, 12.0, False, 0.2)
    assert dict(f.job.overrides) == {"q_angle": 0.01} and f.job.fmt.time_unit == "ms" and f.up is None
    assert f.job.axis is None and f.job.bad_acc == "refuse"
    assert main(["tune", "run.csv", "--out", "p.toml", "--axis", "x", "--up", "y", "--window", "5",
                 "--drift", "fit", "--wheel-radius", "0.04"]) == 0
    t = seen["tune"]
    assert (t.log, t.out, t.axis, t.up, t.window_s, t.drift, t.wheel_radius_m, t.tilt3d) == (
        "run.csv", "p.toml", "x", "y", 5.0, "fit", 0.04, False)
    # the commands parse, call, print: the setting up lives in the library
    assert _body_lines(cli.filter_cmd.callback) <= 40 and _body_lines(cli.tune.callback) <= 20


def test_filter_and_tune_refuse_in_settings_shown_as_flags(tmp_path):
    from tiltfusion.batch import FilterJob, FilterRequest, run_filter
    from tiltfusion.errors import OptionError
    from tiltfusion.tune_log import TuneRequest, run_tune

    write_csv(tmp_path / "imu.csv", {"t": np.arange(50) * 0.01, "gx": np.zeros(50), "gy": np.zeros(50),
                                     "gz": np.zeros(50), "ax": np.zeros(50), "ay": np.zeros(50),
                                     "az": np.full(50, 9.8)})
    log = str(tmp_path / "imu.csv")
    for kw, words in (({"latency_ms": 5.0}, "`latency_ms` applies with `tilt3d` only"),
                      ({"up": "y"}, "`up` applies with `axis` only"),
                      ({"job": FilterJob(rest=False)}, "`rest=False` applies with `tilt2d` only"),
                      ({"jobs": 2, "job": FilterJob(axis="x")}, "`jobs` applies with `out_dir` only"),
                      ({"out": None, "job": FilterJob(axis="x")}, "give `out` FILE for the estimates (or `out_dir` DIR)"),
                      ({"robot": "small"}, "`model_aided`, `robot`, `imu_height_m` and `wheel_radius_m` need a "
                                           "robot log")):
        with pytest.raises(OptionError, match=re.escape(words)):
            run_filter(FilterRequest(logs=(log,), **{"out": str(tmp_path / "e.csv"), **kw}), echo=print)
    assert not (tmp_path / "e.csv").exists()
    with pytest.raises(OptionError, match=re.escape("a 6-axis log: give `tilt3d` (the 3-D filter) or `axis` x|y|z")):
        run_tune(TuneRequest(log=log, out=str(tmp_path / "p.toml")), say=print, echo=print)
    assert not (tmp_path / "p.toml").exists()
    res = _cli(["filter", "imu.csv", "--axis", "x", "--jobs", "2", "--out", "e.csv"], tmp_path)
    assert res.returncode == 2 and "error: --jobs applies with --out-dir only (see 'tiltfusion filter --help')" \
        in res.stderr
