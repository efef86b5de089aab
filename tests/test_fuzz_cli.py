"""Fuzzing the commands through their file readers: any bytes, CSV logs with random
defects (single-axis and 6-axis), any TOML profile. The CLI runs in-process.

Properties: the command exits 0 or 2, never with a traceback; exit 2 leaves every
pre-existing file byte-identical and creates none (one line on stderr); exit 0 writes
finite estimates, one row per data row."""

from __future__ import annotations

import csv
import math
import tempfile
from pathlib import Path

import numpy as np
import tomli_w
from hypothesis import event, given
from hypothesis import strategies as st

from inproc import assert_clean_exit, cli, snapshot
from tiltfusion.errors import TiltfusionError
from tiltfusion.io.robot_profile import read_profile
from tiltfusion.sensors.models import PRESETS, save_profile

EARLIER = b"an earlier output\n"

# a field of a log: a number, a troublesome number, or not a number
number = st.one_of(st.floats(-40, 40).map(repr), st.integers(-40, 40).map(str))
field = st.one_of(
    number, number, number,
    st.floats().map(repr),
    st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e154", "5e-324", "abc", "1,5",
                     '"3"', "0x10", "1e", "--1", "\x00", "\u00b0", "1_000"]),
)
SINGLE = ["t", "gyro", "incl"]
SIX = ["t", "gx", "gy", "gz", "ax", "ay", "az"]


@st.composite
def csv_logs(draw, columns: list[str]):
    """A log whose header and rows may have defects: a column missing, renamed or
    repeated, rows short or long, blank lines, time stamps in any order."""
    header = list(columns)
    if draw(st.integers(0, 3)) == 0:
        header = draw(st.permutations(header + draw(st.lists(st.sampled_from(["x", "gyro_v", "incl_v", "t", ""]),
                                                                max_size=2))))
    if draw(st.integers(0, 9)) == 0:
        header.pop(draw(st.integers(0, len(header) - 1)))
    n = draw(st.integers(0, 40))
    t0, dt = draw(st.floats(-1e3, 1e3)), draw(st.floats(1e-4, 1.0))
    rows = [[repr(t0 + k * dt) if h == "t" else draw(number) for h in header] for k in range(n)]
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 1, 3])) if rows else 0):  # defects
        row = rows[draw(st.integers(0, len(rows) - 1))]
        kind = draw(st.integers(0, 4))
        if kind == 0 and row:
            row[draw(st.integers(0, len(row) - 1))] = draw(field)
        elif kind == 1 and row:
            row.pop()
        elif kind == 2:
            row.append(draw(field))
        elif kind == 3:
            row.clear()
        else:
            row[:] = [draw(field) for _ in header]
    lines = [",".join(header)] + [",".join(r) for r in rows]
    text = "\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n", "\n\n"]))
    return text.encode("utf-8")


def run_case(data: bytes, make_args, extra_files=None):
    """Write ``data`` as in.csv beside an earlier output e.csv, run, check the properties."""
    with tempfile.TemporaryDirectory() as d:
        w = Path(d)
        (w / "in.csv").write_bytes(data)
        (w / "e.csv").write_bytes(EARLIER)
        for name, content in (extra_files or {}).items():
            (w / name).write_bytes(content)
        before = snapshot(w)
        res = cli(*make_args(), cwd=w)
        after = snapshot(w)
        assert_clean_exit(res, before, after, {"e.csv"})
        event(f"exit {res.code}")
        if res.code == 0:
            text = (w / "e.csv").read_text()
            rows = np.loadtxt(w / "e.csv", delimiter=",", skiprows=1, ndmin=2)
            assert np.all(np.isfinite(rows)), text[:500]
            with open(w / "in.csv", newline="", encoding="utf-8-sig") as f:
                given = [r for r in list(csv.reader(f))[1:] if r and "".join(r).strip()]
            assert len(rows) == len(given), "one estimate per data row"
        return res


@given(csv_logs(SINGLE))
def test_filter_on_any_single_axis_log(data):
    run_case(data, lambda: ["filter", "in.csv", "--no-tune", "--out", "e.csv", "--chunk-rows", "7"])


@given(csv_logs(SINGLE))
def test_stream_replay_of_any_log(data):
    run_case(data, lambda: ["stream", "--replay", "in.csv", "--speed", "0", "--no-view", "--no-readout",
                            "--out", "e.csv"])


@given(csv_logs(SIX), st.sampled_from([["--tilt2d"], ["--axis", "x"], ["--axis", "z", "--up", "x"]]))
def test_filter_on_any_six_axis_log(data, mode):
    run_case(data, lambda: ["filter", "in.csv", *mode, "--out", "e.csv", "--chunk-rows", "5"])


@given(st.binary(max_size=400), st.sampled_from([["filter", "in.csv", "--no-tune", "--out", "e.csv"],
                                                  ["filter", "in.csv", "--tilt2d", "--out", "e.csv"],
                                                  ["calibrate", "in.csv", "--out", "e.csv"],
                                                  ["tune", "in.csv", "--out", "e.csv"]]))
def test_any_bytes_as_a_log(data, args):
    run_case(data, lambda: args)


# ------------------------------------------------------------------------- profiles

SECTIONS = {"profile": ["name", "source", "created"],
            "gyro": ["zero_v", "sensitivity_v_per_dps", "range_dps", "noise_std_dps", "drift_T_s", "bogus"],
            "inclinometer": ["zero_v", "range_deg", "lag_s", "sensitivity_law", "v_min_v", "v_max_v"],
            "adc": ["bits", "vref_v", "ts_s"],
            "filter": ["q_angle", "q_drift", "r", "drift_T_s", "gyro_timing", "p0_angle", "x"],
            "calibration": ["drift_fit", "log"], "tuning": ["log", "method"], "other": ["a"]}
scalar = st.one_of(st.floats(), st.integers(-2 ** 63, 2 ** 63 - 1), st.booleans(), st.text(max_size=8),
                   st.sampled_from(["sine", "linear", "current", "previous"]), st.floats(1e-6, 10.0))
value = st.recursive(scalar, lambda v: st.one_of(st.lists(v, max_size=3),
                                                 st.dictionaries(st.sampled_from(["constant", "a", "b"]), v,
                                                                 max_size=2)), max_leaves=4)


@st.composite
def profiles(draw) -> bytes:
    """A TOML profile: the paper preset with random changes (keys replaced, removed,
    added; tables replaced by values), or an arbitrary TOML document."""
    doc = PRESETS["paper"].to_dict()
    if draw(st.booleans()):
        doc["filter"] = {"q_angle": 0.001}
    for _ in range(draw(st.integers(0, 4))):
        section = draw(st.sampled_from(sorted(SECTIONS)))
        if draw(st.integers(0, 5)) == 0:
            doc[section] = draw(value)
        else:
            table = doc.setdefault(section, {})
            if not isinstance(table, dict):
                continue
            key = draw(st.sampled_from(SECTIONS[section]))
            if draw(st.integers(0, 3)) == 0:
                table.pop(key, None)
            else:
                table[key] = draw(value)
    return tomli_w.dumps(doc).encode()


any_profile = st.one_of(profiles(), profiles(), st.binary(max_size=200))


@given(any_profile)
def test_read_profile_raises_only_its_own_errors(data):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.toml"
        path.write_bytes(data)
        try:
            read_profile(path)
        except TiltfusionError:
            pass


_LOG = None


def _log_bytes() -> bytes:
    global _LOG
    if _LOG is None:
        from tiltfusion import simulate
        from tiltfusion.io.logs import write_csv

        with tempfile.TemporaryDirectory() as d:
            write_csv(Path(d) / "run.csv", simulate("balance", seed=1, duration_s=2.0).as_columns())
            _LOG = (Path(d) / "run.csv").read_bytes()
    return _LOG


@given(any_profile, st.sampled_from([
    ["filter", "in.csv", "--no-tune", "--out", "e.csv", "--profile", "p.toml"],
    ["stream", "--replay", "in.csv", "--speed", "0", "--no-view", "--no-readout", "--out", "e.csv",
     "--profile", "p.toml"],
    ["sensors", "p.toml", "--out", "e.csv"],
    ["simulate", "static", "--duration", "1", "--sensors", "p.toml", "--out", "e.csv"],
    ["export-c", "--out", "fw", "--profile", "p.toml"],
]))
def test_commands_on_any_profile(data, args):
    with tempfile.TemporaryDirectory() as d:
        w = Path(d)
        (w / "in.csv").write_bytes(_log_bytes())
        (w / "p.toml").write_bytes(data)
        (w / "e.csv").write_bytes(EARLIER)
        before = snapshot(w)
        res = cli(*args, cwd=w)
        after = snapshot(w)
        allowed = {"e.csv"} | {k for k in after if k == "fw" or k.startswith("fw/")}
        assert_clean_exit(res, before, after, allowed)
        event(f"exit {res.code}")
        if res.code == 0 and args[0] == "sensors":
            read_profile(w / "e.csv")  # what it wrote reads back
        if res.code == 0 and args[0] in ("filter", "stream"):
            assert np.all(np.isfinite(np.loadtxt(w / "e.csv", delimiter=",", skiprows=1)))


def test_the_profile_strategy_reaches_good_and_bad_profiles():
    """The generator is no straw man: the untouched preset passes, and one changed key fails."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "p.toml"
        save_profile(PRESETS["paper"], p)
        assert read_profile(p).sensors.gyro.range_dps == 100.0
        p.write_text(tomli_w.dumps(dict(PRESETS["paper"].to_dict(), adc={"bits": math.inf})))
        try:
            read_profile(p)
        except TiltfusionError as e:
            assert "bits" in str(e)
        else:
            raise AssertionError("a float for adc.bits was taken")
