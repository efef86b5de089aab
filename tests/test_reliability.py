"""The fault and bad-input audit of issue 10, rebuilt as tests: every case exits 0 with
correct output or 2 with one line, never with a traceback, and changes no file it should
not (a refused command leaves every file byte-identical and creates none).

The commands run in-process (tests/inproc.py); a few signal cases run a subprocess."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from inproc import assert_clean_exit, assert_refused, cli, snapshot
from tiltfusion import simulate
from tiltfusion.errors import ParameterError, TiltfusionWarning
from tiltfusion.estimators import AdaptiveTiltKalman, KalmanParams, TiltKalman
from tiltfusion.sim.imu import simulate_imu
from tiltfusion.io.logs import write_csv
from tiltfusion.sim.robot.model import get_robot, save_robot
from tiltfusion.sensors.models import PRESETS, save_profile

REPLAY = ("--speed", "0", "--no-view", "--no-readout")


@pytest.fixture(scope="module")
def seed_dir(tmp_path_factory):
    """The files every case starts from (copied into each case's own folder)."""
    d = tmp_path_factory.mktemp("reliability")
    write_csv(d / "run.csv", simulate("balance", seed=3, duration_s=12.0).as_columns())
    write_csv(d / "still.csv", simulate("static", seed=5).as_columns())
    write_csv(d / "imu.csv", simulate_imu(3.0, 100.0, seed=2).as_columns())
    save_profile(PRESETS["paper"], d / "prof.toml")
    save_robot(get_robot("small"), d / "robot.toml")
    (d / "trial.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n not really")
    (d / "adir").mkdir()
    (d / "rlog.csv").write_text("t,gyro,ax,az,wheel\n" + "".join(f"{0.005 * k:.3f},0.1,0.0,9.81,0.0\n"
                                                                   for k in range(50)))
    (d / "ma.toml").write_text("# model-aided parameters\n")
    return d


@pytest.fixture
def ws(seed_dir, tmp_path):
    """A fresh copy of the seed files for one case."""
    w = tmp_path / "ws"
    shutil.copytree(seed_dir, w, symlinks=True)
    return w


def refused(ws, args, *words):
    before = snapshot(ws)
    res = cli(*args, cwd=ws)
    return assert_refused(res, before, snapshot(ws), *words)


# ------------------------------------------------------------------ 1. no command writes over its inputs

# (case, args with "@" for the path that aliases the input, the input, words of the message)
OVERWRITES = [
    ("calibrate --out", ["calibrate", "still.csv", "--out", "@"], "still.csv", "input log"),
    ("calibrate --plot", ["calibrate", "still.csv", "--out", "c.toml", "--plot", "@"], "still.csv", "input log"),
    ("calibrate --plot profile", ["calibrate", "still.csv", "--profile", "prof.toml", "--out", "c.toml",
                                  "--plot", "@"], "prof.toml", "the profile"),
    ("tune --out", ["tune", "run.csv", "--out", "@"], "run.csv", "input log"),
    ("tune --plot", ["tune", "run.csv", "--out", "t.toml", "--plot", "@"], "run.csv", "input log"),
    ("tune --plot profile", ["tune", "run.csv", "--profile", "prof.toml", "--out", "prof.toml", "--plot", "@"],
     "prof.toml", "the profile"),
    ("filter --out", ["filter", "run.csv", "--no-tune", "--out", "@"], "run.csv", "input log"),
    ("filter --plot", ["filter", "run.csv", "--no-tune", "--out", "e.csv", "--plot", "@"], "run.csv", "input log"),
    ("filter --out profile", ["filter", "run.csv", "--profile", "prof.toml", "--out", "@"], "prof.toml",
     "the profile"),
    ("filter --smooth --out", ["filter", "run.csv", "--no-tune", "--smooth", "--out", "@"], "run.csv", "input log"),
    ("filter --smooth --plot", ["filter", "run.csv", "--no-tune", "--smooth", "--out", "e.csv", "--plot", "@"],
     "run.csv", "input log"),
    ("filter --tilt2d --out", ["filter", "imu.csv", "--tilt2d", "--out", "@"], "imu.csv", "input log"),
    ("filter --tilt2d --plot", ["filter", "imu.csv", "--tilt2d", "--out", "e.csv", "--plot", "@"], "imu.csv",
     "input log"),
    ("filter --tilt2d --smooth --plot", ["filter", "imu.csv", "--tilt2d", "--smooth", "--out", "e.csv", "--plot",
                                         "@"], "imu.csv", "input log"),
    ("filter --axis --out", ["filter", "imu.csv", "--axis", "x", "--out", "@"], "imu.csv", "input log"),
    ("filter --axis --plot", ["filter", "imu.csv", "--axis", "x", "--out", "e.csv", "--plot", "@"], "imu.csv",
     "input log"),
    ("simulate --out profile", ["simulate", "static", "--sensors", "prof.toml", "--out", "@"], "prof.toml",
     "the profile"),
    ("simulate imu --out profile", ["simulate", "imu", "--sensors", "prof.toml", "--out", "@"], "prof.toml",
     "the profile"),
    ("sensors --out", ["sensors", "prof.toml", "--out", "@"], "prof.toml", "the profile"),
    ("stream --out", ["stream", "--replay", "run.csv", *REPLAY, "--out", "@"], "run.csv", "replayed log"),
    ("stream --out profile", ["stream", "--replay", "run.csv", *REPLAY, "--profile", "prof.toml", "--out", "@"],
     "prof.toml", "the profile"),
    ("filter robot log --out", ["filter", "rlog.csv", "--out", "@"], "rlog.csv", "input log"),
    ("tune robot log --out", ["tune", "rlog.csv", "--out", "@"], "rlog.csv", "input log"),
    ("filter robot log --model-aided", ["filter", "rlog.csv", "--model-aided", "ma.toml", "--out", "@"], "ma.toml",
     "model-aided file"),
    ("tune robot log --robot", ["tune", "rlog.csv", "--robot", "robot.toml", "--out", "@"], "robot.toml",
     "robot file"),
    ("bench --json", ["bench", "broad", "trial.hdf5", "--json", "@"], "trial.hdf5", "trial file"),
    ("bench --plot", ["bench", "broad", "trial.hdf5", "--plot", "@"], "trial.hdf5", "trial file"),
]


def _alias(ws: Path, target: str, kind: str, name: str = "alias") -> str:
    """``target`` itself, a symlink to it, or a hard link to it."""
    if kind == "same":
        return target
    alias = ws / f"{name}{Path(target).suffix}"
    if kind == "symlink":
        alias.symlink_to(ws / target)
    else:
        os.link(ws / target, alias)
    return alias.name


@pytest.mark.parametrize("kind", ["same", "symlink", "hardlink"])
@pytest.mark.parametrize("case, args, target, words", OVERWRITES, ids=[c[0] for c in OVERWRITES])
def test_no_command_writes_over_an_input(ws, case, args, target, words, kind):
    alias = _alias(ws, target, kind)
    refused(ws, [alias if a == "@" else a for a in args], "would overwrite", words)


# two outputs of one command that are one file (the first exists beforehand)
TWO_OUTPUTS = [
    ("filter", ["filter", "run.csv", "--no-tune", "--out", "e.csv", "--plot", "@"]),
    ("filter --tilt2d", ["filter", "imu.csv", "--tilt2d", "--out", "e.csv", "--plot", "@"]),
    ("tune", ["tune", "run.csv", "--out", "e.csv", "--plot", "@"]),
    ("calibrate", ["calibrate", "still.csv", "--out", "e.csv", "--plot", "@"]),
    ("bench broad", ["bench", "broad", "trial.hdf5", "--json", "e.csv", "--plot", "@"]),
]


@pytest.mark.parametrize("kind", ["same", "symlink", "hardlink"])
@pytest.mark.parametrize("case, args", TWO_OUTPUTS, ids=[c[0] for c in TWO_OUTPUTS])
def test_one_output_never_over_another(ws, case, args, kind):
    (ws / "e.csv").write_text("an earlier output\n")
    alias = _alias(ws, "e.csv", kind, "other")
    refused(ws, [alias if a == "@" else a for a in args], "same file")


@pytest.mark.parametrize("args, words", [
    (["--record", "r.csv", "--out", "r.csv"], "same file"),
    (["--record", "r.csv", "--out", "r.csv.part"], "same file"),
    (["--record", "prof.toml", "--profile", "prof.toml"], "would overwrite the profile"),
    (["--record", "nodir/r.csv"], "does not exist"),
    (["--out", "adir/"], "adir"),
])
def test_stream_recording_paths_are_checked_before_the_port_opens(ws, args, words):
    refused(ws, ["stream", "--port", str(ws / "no-such-port"), "--no-view", "--no-readout", *args], words)


def test_folder_outputs_never_over_an_input(ws):
    shutil.copy(ws / "robot.toml", ws / "adir" / "robot.toml")
    refused(ws, ["balance", "--robot", "adir/robot.toml", "--out", "adir", "--scenario", "stand"],
            "would overwrite the robot file")
    shutil.copy(ws / "prof.toml", ws / "adir" / "tf_frame.h")
    refused(ws, ["export-c", "--profile", "adir/tf_frame.h", "--out", "adir"], "would overwrite the profile")
    shutil.copy(ws / "prof.toml", ws / "adir" / "balance_stand.png")
    refused(ws, ["balance", "--sensors", "adir/balance_stand.png", "--out", "adir", "--scenario", "stand"],
            "would overwrite the profile")


# every output option, given a missing folder, a folder as the file, or a file as the folder
OUTPUT_OPTIONS = [
    ("filter --out", ["filter", "run.csv", "--no-tune", "--out", "@"]),
    ("filter --plot", ["filter", "run.csv", "--no-tune", "--out", "e.csv", "--plot", "@"]),
    ("filter --tilt2d --out", ["filter", "imu.csv", "--tilt2d", "--out", "@"]),
    ("filter --tilt2d --plot", ["filter", "imu.csv", "--tilt2d", "--out", "e.csv", "--plot", "@"]),
    ("filter --axis --plot", ["filter", "imu.csv", "--axis", "y", "--out", "e.csv", "--plot", "@"]),
    ("filter --smooth --plot", ["filter", "run.csv", "--no-tune", "--smooth", "--out", "e.csv", "--plot", "@"]),
    ("tune --out", ["tune", "run.csv", "--out", "@"]),
    ("tune --plot", ["tune", "run.csv", "--out", "t.toml", "--plot", "@"]),
    ("calibrate --out", ["calibrate", "still.csv", "--out", "@"]),
    ("calibrate --plot", ["calibrate", "still.csv", "--out", "c.toml", "--plot", "@"]),
    ("simulate --out", ["simulate", "static", "--out", "@"]),
    ("simulate imu --out", ["simulate", "imu", "--out", "@"]),
    ("sensors --out", ["sensors", "paper", "--out", "@"]),
    ("stream --out", ["stream", "--replay", "run.csv", *REPLAY, "--out", "@"]),
    ("bench --json", ["bench", "broad", "trial.hdf5", "--json", "@"]),
    ("bench --plot", ["bench", "broad", "trial.hdf5", "--plot", "@"]),
]
FOLDER_OPTIONS = [
    ("balance --out", ["balance", "--scenario", "stand", "--out", "@"]),
    ("export-c --out", ["export-c", "--out", "@"]),
    ("reproduce --out", ["reproduce", "--out", "@"]),
]


@pytest.mark.parametrize("bad, words", [("nodir/x.out", "does not exist"), ("adir", "adir"),
                                        ("run.csv/x.out", "not a folder")], ids=["missing", "folder", "under-file"])
@pytest.mark.parametrize("case, args", OUTPUT_OPTIONS, ids=[c[0] for c in OUTPUT_OPTIONS])
def test_every_output_file_is_checked_before_any_work(ws, case, args, bad, words):
    refused(ws, [bad if a == "@" else a for a in args], words)


@pytest.mark.parametrize("bad, words", [("run.csv", "run.csv"), ("run.csv/sub", "not a folder")],
                         ids=["file", "under-file"])
@pytest.mark.parametrize("case, args", FOLDER_OPTIONS, ids=[c[0] for c in FOLDER_OPTIONS])
def test_every_output_folder_is_checked_before_any_work(ws, case, args, bad, words):
    refused(ws, [bad if a == "@" else a for a in args], words)


@pytest.mark.parametrize("via", ["same", "symlink"])
def test_tune_may_update_the_profile_it_was_given(ws, via):
    out = _alias(ws, "prof.toml", via)
    before = snapshot(ws)
    res = cli("tune", "run.csv", "--profile", "prof.toml", "--out", out, cwd=ws)
    assert_clean_exit(res, before, snapshot(ws), {"prof.toml", out})
    assert res.code == 0, res.err
    assert "[filter]" in (ws / "prof.toml").read_text() and "[tuning]" in (ws / "prof.toml").read_text()


# ------------------------------------------------------------------ 4. profiles: one line, never a traceback

PROFILE_DEFECTS = {
    "non-utf8": b'[profile]\nname = "\xff\xfe robot"\n',
    "profile=3": b"profile = 3\n",
    "gyro=3": b"gyro = 3\n",
    "gyro key type": b'[gyro]\nrange_dps = "fast"\n',
    "unknown key": b"[inclinometer]\nrange = 45.0\n",
    "bad value": b"[adc]\nts_s = -1.0\n",
    "filter=3": b"filter = 3\n",
    "filter key type": b'[filter]\nq_angle = "small"\n',
    "filter unknown": b"[filter]\nbogus = 1.0\n",
    "filter timing type": b"[filter]\ngyro_timing = 3\n",
    "calibration=3": b"calibration = 3\n",
    "tuning list": b"tuning = [1, 2]\n",
    "not toml": b"[gyro\nrange_dps = 1\n",
    "binary": bytes(range(256)),
}
PROFILE_COMMANDS = {
    "filter": ["filter", "run.csv", "--no-tune", "--out", "e.csv", "--profile", "@"],
    "filter --tilt2d": ["filter", "imu.csv", "--axis", "x", "--out", "e.csv", "--profile", "@"],
    "tune": ["tune", "run.csv", "--out", "t.toml", "--profile", "@"],
    "calibrate": ["calibrate", "still.csv", "--out", "c.toml", "--profile", "@"],
    "stream": ["stream", "--replay", "run.csv", *REPLAY, "--out", "e.csv", "--profile", "@"],
    "export-c": ["export-c", "--out", "fw", "--profile", "@"],
    "balance": ["balance", "--scenario", "stand", "--out", "bal", "--sensors", "@"],
    "simulate": ["simulate", "static", "--out", "s.csv", "--sensors", "@"],
    "sensors": ["sensors", "@", "--out", "s.toml"],
}


@pytest.mark.parametrize("defect", PROFILE_DEFECTS)
@pytest.mark.parametrize("command", PROFILE_COMMANDS)
def test_profile_defects_are_one_line(ws, command, defect):
    (ws / "bad.toml").write_bytes(PROFILE_DEFECTS[defect])
    refused(ws, ["bad.toml" if a == "@" else a for a in PROFILE_COMMANDS[command]], "bad.toml")


@pytest.mark.parametrize("defect", ["non-utf8", "profile=3", "not toml"])
def test_robot_file_defects_are_one_line(ws, defect):
    (ws / "bad.toml").write_bytes(PROFILE_DEFECTS[defect].replace(b"profile", b"robot"))
    refused(ws, ["balance", "--scenario", "stand", "--out", "bal", "--robot", "bad.toml"], "bad.toml")


# ------------------------------------------------------------------ 4. seeds and durations

@pytest.mark.parametrize("args, words", [
    (["simulate", "static", "--out", "s.csv", "--seed", "-1"], ("seed", "-1")),
    (["simulate", "imu", "--out", "s.csv", "--seed", "-1"], ("seed", "-1")),
    (["balance", "--scenario", "stand", "--out", "bal", "--seed", "-1"], ("seed", "-1")),
    (["simulate", "static", "--out", "s.csv", "--duration", "0.01"], ("too short", "0.04 s")),
    (["simulate", "imu", "--out", "s.csv", "--duration", "0.001"], ("too short", "0.02 s")),
    (["simulate", "balance", "--out", "s.csv", "--duration", "1e7"], ("too long", "5000 s")),
    (["simulate", "imu", "--out", "s.csv", "--duration", "1e7"], ("too long", "2500 s")),
    (["simulate", "static", "--out", "s.csv", "--duration", "nan"], ("duration",)),
    (["simulate", "static", "--out", "s.csv", "--duration", "inf"], ("duration",)),
    (["simulate", "static", "--out", "s.csv", "--duration", "-3"], ("duration",)),
    (["simulate", "imu", "--out", "s.csv", "--duration", "inf"], ("duration",)),
    (["simulate", "walk", "--out", "s.csv"], ("unknown scenario",)),
    (["reproduce", "--out", "res", "--seed", "-2"], ("seed", "-2")),
    (["simulate", "pendulum", "--out", "s.csv", "--seed", "-1"], ("seed", "-1")),
    (["simulate", "drive", "--out", "s.csv", "--seed", "-1"], ("seed", "-1")),
    (["simulate", "pendulum", "--out", "s.csv", "--duration", "1e7"], ("duration",)),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_seed_and_duration_are_checked(ws, args, words):
    refused(ws, args, *words)  # balance leaves no empty folder: the snapshot has no 'bal'


def test_the_longest_simulation_runs(ws):
    res = cli("simulate", "static", "--out", "s.csv", "--duration", "5000", cwd=ws)
    assert res.code == 0, res.err
    assert sum(1 for _ in open(ws / "s.csv")) == 250_001


# ------------------------------------------------------------------ 5 and more: bad logs

def _log(rows: list[str], header: str = "t,gyro,incl") -> bytes:
    return ("\n".join([header] + rows) + "\n").encode()


_GOOD = [f"{0.02 * k:.2f},1.0,0.5" for k in range(8)]
LOG_DEFECTS = {
    "gap 1e154": _log(_GOOD + ["1e154,1.0,0.5", "2e154,1.0,0.5"]),
    "gap 1e200": _log(_GOOD + ["1e200,1.0,0.5"]),
    "last 1e308": _log(_GOOD + ["1e308,1.0,0.5"]),
    "first 1e308": _log(["1e308,1.0,0.5"]),
    "time in ns": _log(["1700000000000000000,1.0,0.5", "1700000000020000000,1.0,0.5"]),
    "negative huge": _log(["-1e300,1.0,0.5", "0,1.0,0.5"]),
    "empty": b"",
    "header only": b"t,gyro,incl\n",
    "text": _log(_GOOD + ["0.3,fast,0.5"]),
    "nan t": _log(_GOOD + ["nan,1.0,0.5"]),
    "nan gyro": _log(_GOOD + ["0.3,nan,0.5"]),
    "inf gyro": _log(_GOOD + ["0.3,inf,0.5"]),
    "inf incl": _log(_GOOD + ["0.3,1.0,-inf"]),
    "1e308 gyro": _log(_GOOD + ["0.3,1e308,0.5"]),
    "backwards": _log(_GOOD + ["0.01,1.0,0.5"]),
    "repeated": _log(_GOOD + ["0.14,1.0,0.5"]),
    "short row": _log(_GOOD + ["0.3,1.0"]),
    "missing column": _log(["0,1.0"], "t,gyro"),
    "binary": bytes(range(256)) * 4,
    "nul bytes": _log(_GOOD + ["0.3,1.0,0.5\x00"]),
    "latin-1": _log(_GOOD) + "0.3,1.0,0.5 \xb0\n".encode("latin-1"),
}
LOG_COMMANDS = {
    "filter": ["filter", "@", "--no-tune", "--out", "e.csv"],
    "filter --smooth": ["filter", "@", "--no-tune", "--smooth", "--out", "e.csv"],
    "filter (self-tune)": ["filter", "@", "--out", "e.csv"],
    "tune": ["tune", "@", "--out", "t.toml"],
    "calibrate": ["calibrate", "@", "--out", "c.toml"],
    "stream --replay": ["stream", "--replay", "@", *REPLAY, "--out", "e.csv"],
}


@pytest.mark.parametrize("defect", LOG_DEFECTS)
@pytest.mark.parametrize("command", LOG_COMMANDS)
def test_bad_logs_are_one_line_and_leave_no_output(ws, command, defect):
    (ws / "bad.csv").write_bytes(LOG_DEFECTS[defect])
    (ws / "e.csv").write_text("an earlier output\n")  # must survive byte-identical
    refused(ws, ["bad.csv" if a == "@" else a for a in LOG_COMMANDS[command]], "bad.csv")


def _imu_log(last_t: str) -> bytes:
    rows = [f"{0.01 * k:.2f},1.0,0.0,0.0,0.0,0.0,9.81" for k in range(8)] + [f"{last_t},1.0,0.0,0.0,0.0,0.0,9.81"]
    return _log(rows, "t,gx,gy,gz,ax,ay,az")


@pytest.mark.parametrize("mode", [["--tilt2d"], ["--tilt2d", "--smooth"], ["--axis", "x"]])
@pytest.mark.parametrize("last_t", ["1e154", "1e308", "-1e300"])
def test_six_axis_time_stamps_beyond_range_are_refused(ws, mode, last_t):
    (ws / "bad.csv").write_bytes(_imu_log(last_t))
    refused(ws, ["filter", "bad.csv", *mode, "--out", "e.csv"], "bad.csv", "time stamp")


def test_a_long_gap_within_range_is_bridged_finitely(ws):
    (ws / "gap.csv").write_bytes(_log(_GOOD + ["9e9,1.0,0.5", "9.00000001e9,1.0,0.4"]))
    res = cli("filter", "gap.csv", "--no-tune", "--out", "e.csv", cwd=ws)
    assert res.code == 0, res.err
    data = np.loadtxt(ws / "e.csv", delimiter=",", skiprows=1)
    assert np.all(np.isfinite(data))
    assert "gap of 9e+09 s" in res.err


# ------------------------------------------------------------------ 8. export-c holds only float32 values

@pytest.mark.parametrize("option, value, words", [
    ("--q-angle", "1e308", "float32 holds at most"), ("--q-drift", "1e39", "float32 holds at most"),
    ("--r", "3.5e38", "float32 holds at most"), ("--q-drift", "1e-40", "no normal number"),
    ("--r", "1e-45", "no normal number"), ("--drift-c1", "-1e300", "float32 holds at most"),
])
def test_export_c_refuses_values_float32_cannot_hold(ws, option, value, words):
    refused(ws, ["export-c", "--out", "fw", option, value], words, value.lstrip("-").replace("e", "e+")
            if "e-" not in value else value)


def test_export_c_takes_the_largest_float32(ws):
    res = cli("export-c", "--out", "fw", "--filter", "tilt", "--r", "3.4e38", cwd=ws)
    assert res.code == 0, res.err
    assert "3.4e+38f" in (ws / "fw" / "tf_tilt.c").read_text() + (ws / "fw" / "tf_tilt.h").read_text()


# ------------------------------------------------------------------ 8. I/O errors name the file

def test_a_full_disk_names_the_file_and_keeps_the_old_output(ws, monkeypatch):
    import errno

    from tiltfusion.io import logs as logio

    (ws / "e.csv").write_text("an earlier output\n")

    def full(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(logio.CsvWriter, "write", full)
    line = refused(ws, ["filter", "run.csv", "--no-tune", "--out", "e.csv"], "e.csv", "No space left")
    assert line.startswith("tiltfusion filter: error: e.csv: ")


# ------------------------------------------------------------------ 6. temp files: SIGTERM, kill -9

def _big_log(path: Path, rows: int = 400_000) -> None:
    t = np.arange(rows) * 0.02
    with open(path, "w") as f:
        f.write("t,gyro,incl\n")
        np.savetxt(f, np.column_stack([t, np.sin(t), np.cos(t)]), fmt="%.6f", delimiter=",")


def _wait_for_temp(folder: Path, name: str, proc, timeout_s: float = 120.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        temps = [p for p in folder.iterdir() if p.name.startswith(f".{name}.") and p.name.endswith(".tmp")]
        if temps and temps[0].stat().st_size > 0:
            return temps
        time.sleep(0.05)
    return []


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_a_terminated_filter_leaves_no_temp_file(tmp_path, sig):
    _big_log(tmp_path / "big.csv")
    proc = subprocess.Popen([sys.executable, "-m", "tiltfusion", "filter", "big.csv", "--no-tune", "--out",
                             "e.csv", "--chunk-rows", "2048"], cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    assert _wait_for_temp(tmp_path, "e.csv", proc), "the filter wrote no temp file"
    signum = getattr(signal, sig)
    proc.send_signal(signum)
    err = proc.communicate(timeout=120)[1]
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err and f"terminated by signal {signum}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.csv"]


def test_a_kill_9_temp_is_removed_by_the_next_run(tmp_path, seed_dir):
    _big_log(tmp_path / "big.csv", 200_000)
    proc = subprocess.Popen([sys.executable, "-m", "tiltfusion", "filter", "big.csv", "--no-tune", "--out",
                             "e.csv", "--chunk-rows", "2048"], cwd=tmp_path, stderr=subprocess.DEVNULL)
    stale = _wait_for_temp(tmp_path, "e.csv", proc)
    assert stale
    proc.kill()
    proc.wait(timeout=60)
    assert stale[0].exists()
    live = tmp_path / f".e.csv.{os.getppid()}.abcdefgh.tmp"  # a live writer's temp: left alone
    live.write_text("another writer")
    shutil.copy(seed_dir / "run.csv", tmp_path / "run.csv")
    res = cli("filter", "run.csv", "--no-tune", "--out", "e.csv", cwd=tmp_path)
    assert res.code == 0, res.err
    assert not stale[0].exists() and live.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["big.csv", "run.csv", "e.csv", "e.csv.json", live.name])  # and its units sidecar


# ------------------------------------------------------------------ 5. update() in the Python API

def _fresh(cls):
    kf = cls(KalmanParams())
    kf.update(1.0, 0.5, 0.02)
    kf.update(1.1, 0.6, 0.02)
    return kf


BAD_UPDATES = [
    ("dt < 0", (1.0, 0.5, -0.02), "dt"), ("dt nan", (1.0, 0.5, math.nan), "dt"),
    ("dt inf", (1.0, 0.5, math.inf), "dt"), ("dt 1e200", (1.0, 0.5, 1e200), "dt"),
    ("gyro nan", (math.nan, 0.5, 0.02), "gyro"), ("gyro inf", (math.inf, 0.5, 0.02), "gyro"),
    ("gyro -inf", (-math.inf, 0.5, 0.02), "gyro"), ("gyro 1e300", (1e300, 0.5, 0.02), "gyro"),
    ("incl inf", (1.0, math.inf, 0.02), "incl"), ("incl -inf", (1.0, -math.inf, 0.02), "incl"),
    ("incl 1e300", (1.0, 1e300, 0.02), "incl"),
    ("gyro array", (np.array([1.0]), 0.5, 0.02), "gyro"), ("incl array", (1.0, np.array([0.5, 0.6]), 0.02), "incl"),
    ("dt array", (1.0, 0.5, np.array(0.02)), "dt"), ("gyro list", ([1.0], 0.5, 0.02), "gyro"),
    ("gyro str", ("1.0", 0.5, 0.02), "gyro"), ("dt bool", (1.0, 0.5, True), "dt"),
]


@pytest.mark.parametrize("cls", [TiltKalman, AdaptiveTiltKalman])
@pytest.mark.parametrize("case, args, name", BAD_UPDATES, ids=[c[0] for c in BAD_UPDATES])
def test_update_refuses_bad_arguments_and_keeps_its_state(cls, case, args, name):
    kf, ref = _fresh(cls), _fresh(cls)
    with pytest.raises(ValueError, match=name):
        kf.update(*args)
    assert kf._get_state() == ref._get_state()
    assert kf.update(1.2, 0.7, 0.02) == ref.update(1.2, 0.7, 0.02)  # and goes on as if never called


@pytest.mark.parametrize("extra", [-1.0, math.nan, math.inf, np.array([1.0])])
def test_adaptive_update_refuses_a_bad_extra_variance(extra):
    kf, ref = _fresh(AdaptiveTiltKalman), _fresh(AdaptiveTiltKalman)
    with pytest.raises(ParameterError, match="extra_var"):
        kf.update(1.0, 0.5, 0.02, extra)
    assert kf._get_state() == ref._get_state()


@pytest.mark.parametrize("cls", [TiltKalman, AdaptiveTiltKalman])
def test_update_takes_ints_numpy_scalars_none_and_nan(cls):
    a, b = _fresh(cls), _fresh(cls)
    ea = a.update(np.float64(1.0), np.float32(0.5), 1)
    eb = b.update(1.0, 0.5, 1.0)
    assert ea == eb and all(type(v) is float for v in ea)
    assert a.update(1, None, 0.02)[:5] == b.update(1.0, math.nan, 0.02)[:5]
    assert a.update(1.0, 0.5, 0.0) == b.update(1.0, 0.5, 0.0)  # dt = 0: an update only


# ------------------------------------------------------------------ a filter that ignores a sensor says so

@pytest.mark.parametrize("changes, words", [
    (dict(q_angle=0.0, q_drift=0.0), "ignores the inclinometer"),
    (dict(q_angle=0.0), "overconfident"),
    (dict(r=1e7), "ignores the inclinometer"),
    (dict(r=1e-12), "ignores the gyro"),
])
def test_settings_that_ignore_a_sensor_warn(changes, words):
    with pytest.warns(TiltfusionWarning, match=words):
        TiltKalman(KalmanParams(**changes))


def test_ordinary_settings_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        TiltKalman(KalmanParams())
        TiltKalman(KalmanParams.paper())
        AdaptiveTiltKalman(KalmanParams(q_drift=0.0))


def test_the_cli_prints_the_warning_as_one_line(ws):
    res = cli("filter", "run.csv", "--q-angle", "0", "--q-drift", "0", "--out", "e.csv", cwd=ws)
    assert res.code == 0, res.err
    warned = [ln for ln in res.lines if "warning" in ln]
    assert warned == ["tiltfusion filter: warning: q_angle = q_drift = 0: the gain decays to zero, so after the "
                      "first readings the filter ignores the inclinometer and angle_std shrinks towards 0 "
                      "whatever the error"]
