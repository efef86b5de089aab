"""Logs as users have them: mapped and headerless columns, delimiters, time units, fixed
rates, units; the fast reader's guarantees (same errors, right lines, exact numbers)."""

import json
import math

import numpy as np
import pytest

from tiltfusion import InputError, ParameterError, get_profile
from tiltfusion.cli import main
from tiltfusion.io.imu_logs import read_imu_chunks
from tiltfusion.io.logs import CsvLog, CsvWriter, LogFormat, LogReport, read_log, read_log_chunks, read_units, write_csv

PAPER = get_profile("paper")


def _r(x) -> str:
    return repr(float(x))


def _log(n=400, seed=7):
    rng = np.random.default_rng(seed)
    t = 0.013 + np.arange(n) * 0.02 + rng.uniform(0, 0.004, n)
    angle = 6 * np.sin(0.9 * t)
    return t, 5.4 * np.cos(0.9 * t) + 0.6 + rng.normal(0, 0.2, n), angle + rng.normal(0, 0.3, n)


def _write_rows(path, header, rows, sep=","):
    with open(path, "w") as f:
        if header is not None:
            f.write(sep.join(header) + "\n")
        for r in rows:
            f.write(sep.join(r) + "\n")
    return path


def test_mapped_semicolon_ms_log_reads_as_the_plain_one(tmp_path):
    t, g, i = _log()
    plain = _write_rows(tmp_path / "plain.csv", ["t", "gyro", "incl"], [(_r(a), _r(b), _r(c)) for a, b, c in zip(t, g, i)])
    ms = _write_rows(tmp_path / "ms.csv", ["time_ms", "gyro_dps", "acc_angle", "temp"],
                     [(_r(a * 1000), _r(b), _r(c), "25.1") for a, b, c in zip(t, g, i)], sep=";")
    fmt = LogFormat.parse("t=time_ms,gyro=gyro_dps,incl=acc_angle", time_unit="ms")
    rep = LogReport(file=str(ms))
    a, b = read_log(plain, PAPER), read_log(ms, PAPER, fmt=fmt, report=rep)
    np.testing.assert_allclose(b.t, a.t, rtol=1e-15, atol=1e-15)
    assert np.array_equal(b.gyro, a.gyro) and np.array_equal(b.incl, a.incl)
    assert rep.time_source == "time_ms [ms]" and rep.columns == ("t", "gyro", "incl")


@pytest.mark.parametrize("sep", ["\t", "  ", " \t "])
def test_headerless_whitespace_and_radians(tmp_path, sep):
    t, g, i = _log()
    p = _write_rows(tmp_path / "raw.txt", None, [(_r(a), _r(math.radians(b)), _r(math.radians(c)))
                                                 for a, b, c in zip(t, g, i)], sep=sep)
    fmt = LogFormat.parse("t,gyro,incl", header=False, gyro_unit="rad/s", angle_unit="rad")
    log = read_log(p, PAPER, fmt=fmt)
    assert log.first_row == 1 and len(log.t) == len(t)
    np.testing.assert_allclose(log.gyro, g, rtol=1e-14)
    np.testing.assert_allclose(log.incl, i, rtol=1e-14)


def test_rate_gives_the_time_stamps(tmp_path):
    _, g, i = _log(50)
    p = _write_rows(tmp_path / "norate.csv", ["gyro", "incl"], [(_r(b), _r(c)) for b, c in zip(g, i)])
    with pytest.raises(InputError, match="missing column"):
        read_log(p, PAPER)
    rep = LogReport(file=str(p))
    log = read_log(p, PAPER, fmt=LogFormat(rate_hz=50.0), report=rep)
    np.testing.assert_allclose(log.t, np.arange(50) / 50.0)
    assert rep.time_source == "k / 50 Hz"


def test_milliseconds_read_as_seconds_are_refused_and_slow_steps_warned(tmp_path):
    t, g, i = _log(100)
    ms = _write_rows(tmp_path / "ms.csv", ["t", "gyro", "incl"], [(f"{k * 20}", _r(b), _r(c))
                                                                  for k, (b, c) in enumerate(zip(g, i))])
    with pytest.raises(InputError, match="`time_unit`") as e:
        read_log(ms, PAPER)
    assert e.value.column == "t" and "20 s" in str(e.value)
    assert len(read_log(ms, PAPER, fmt=LogFormat(time_unit="ms")).t) == 100
    slow = _write_rows(tmp_path / "slow.csv", ["t", "gyro", "incl"], [(f"{k * 2}", "0", "0") for k in range(10)])
    rep = LogReport(file=str(slow))
    read_log(slow, PAPER, report=rep)
    assert any("`time_unit`" in w and "median time step is 2 s" in w for w in rep.warnings())


def test_duplicate_column_names_are_refused(tmp_path):
    p = _write_rows(tmp_path / "dup.csv", ["t", "gyro", "incl", "gyro"], [("0", "1", "2", "3")])
    with pytest.raises(InputError) as e:
        read_log(p, PAPER)
    assert e.value.row == 1 and "'gyro' appears twice (columns 2 and 4)" in str(e.value)


@pytest.mark.parametrize("row", [3, 5000, 150_001])
def test_a_latin1_byte_is_reported_on_its_line(tmp_path, row):
    lines = ["t,gyro,incl"] + [f"{0.01 * k:.2f},1.5,0.25" for k in range(160_000)]
    data = ("\n".join(lines) + "\n").encode()
    p = tmp_path / "latin1.csv"
    k = data.index(f"\n{0.01 * (row - 2):.2f},".encode()) + 1  # start of file line `row`
    p.write_bytes(data[:k + 5] + b"\xb0" + data[k + 6:])  # a degree sign in ISO-8859-1
    with pytest.raises(InputError) as e:
        for _ in read_log_chunks(p, PAPER, chunk_rows=4096):
            pass
    assert e.value.row == row and "0xb0" in str(e.value) and "UTF-8" in str(e.value)


@pytest.mark.parametrize("chunk_rows", [1000, 65536])
def test_defects_far_into_a_long_log_are_told_as_the_line_by_line_reader_tells_them(tmp_path, chunk_rows):
    rows = [f"{0.01 * k:.2f},1.5,0.25" for k in range(200_000)]
    for text, words, column in ((" abc", "'abc' is not a number", "gyro"), ("", "empty field", "gyro"),
                                ("500", "beyond the gyro's range", "gyro")):
        bad = list(rows)
        bad[123_456] = f"{0.01 * 123_456:.2f},{text},0.25"
        p = tmp_path / "long.csv"
        p.write_text("t,gyro,incl\n" + "\n".join(bad) + "\n")
        with pytest.raises(InputError) as e:
            for _ in read_log_chunks(p, PAPER, chunk_rows=chunk_rows):
                pass
        assert (e.value.row, e.value.column) == (123_456 + 2, column) and words in str(e.value)
    # the first defect of the file is the one told, whichever path found it
    bad = list(rows)
    bad[1000] = f"{0.01 * 1000:.2f},500,0.25"
    bad[1001] = f"{0.01 * 1001:.2f},abc,0.25"
    p.write_text("t,gyro,incl\n" + "\n".join(bad) + "\n")
    with pytest.raises(InputError) as e:
        list(read_log_chunks(p, PAPER, chunk_rows=chunk_rows))
    assert e.value.row == 1002 and "beyond" in str(e.value)


@pytest.mark.parametrize("header, short, long_", [
    (["t", "gyro", "incl", "temp"], "0.02,1.5,0.25", "0.03,1.5,0.25,20,7"),  # 'temp' not read: no polars error
    (["t", "gyro", "incl", "temp"], "0.02,1.5", "0.03,1.5,0.25,20,7,8"),     # the short one lacks incl too
    (["t", "gyro", "incl"], "0.02,1.5", "0.03,1.5,0.25,20"),                   # every column read
])
def test_a_short_and_a_long_line_that_add_up_are_refused_as_line_by_line(tmp_path, header, short, long_):
    """A block with the right total of fields (one line short, one long) is not taken by the
    fast path: the short line is refused as the line-by-line reader refuses it."""
    n = len(header)
    rows = [",".join([f"{0.01 * k:.2f}", "1.5", "0.25", "20"][:n]) for k in range(2)] + [short, long_] + \
        [",".join([f"{0.01 * k:.2f}", "1.5", "0.25", "20"][:n]) for k in range(4, 5000)]
    path = tmp_path / "ragged.csv"
    path.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError) as e:
        read_log(path, PAPER)
    assert e.value.row == 4 and f"has {short.count(',') + 1} field(s), the header has {n}" in str(e.value)
    path.write_text(",".join(header) + "\n" + "\n".join(r for r in rows if r != short) + "\n")
    assert len(read_log(path, PAPER).t) == len(rows) - 1  # a long line alone is read (its extra fields ignored)


def test_clean_logs_take_the_fast_path(tmp_path, monkeypatch):
    rows = [f"{0.01 * k:.2f},1.5,0.25" for k in range(50_000)]
    p = tmp_path / "clean.csv"
    p.write_text("t,gyro,incl\n" + "\n".join(rows) + "\n")

    def no_slow(*a, **k):
        raise AssertionError("the line-by-line reader ran on a clean log")

    monkeypatch.setattr(CsvLog, "_parse_slow", no_slow)
    assert len(read_log(p, PAPER).t) == 50_000
    # blank lines and quoted numbers are read (by the line-by-line reader) all the same
    monkeypatch.undo()
    p.write_text('t,gyro,incl\n0,"1.5",0.25\n\n0.01,1.5,0.25\n')
    log = read_log(p, PAPER)
    assert log.gyro.tolist() == [1.5, 1.5]


def test_estimates_read_back_to_the_same_float64(tmp_path):
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 1, 1000) * 10.0 ** rng.integers(-300, 300, 1000), [np.nan, 0.0, -0.0, 1e-310]])
    p = tmp_path / "x.csv"
    write_csv(p, {"a": x})
    back = np.array([float(s) for s in p.read_text().split()[1:]])
    assert np.array_equal(back, x, equal_nan=True)
    assert "nan" in p.read_text()
    import io

    f = io.StringIO()
    CsvWriter(f, ("a",), "%.3g").write({"a": np.array([1.23456])})
    assert f.getvalue() == "a\n1.23\n"


def test_six_axis_log_headerless_in_g_and_rad(tmp_path):
    n = 300
    t = np.arange(n) * 0.01
    rows = [(_r(a), "0.01", "-0.02", "0.0", "0.0", "0.0", "1.0") for a in t]
    p = _write_rows(tmp_path / "imu.txt", None, rows, sep=" ")
    fmt = LogFormat.parse("t,gx,gy,gz,ax,ay,az", header=False, gyro_unit="rad/s", acc_unit="g")
    c = list(read_imu_chunks(p, fmt=fmt))[0]
    np.testing.assert_allclose(c.acc[:, 2], 9.80665)
    np.testing.assert_allclose(c.gyro[:, 0], math.degrees(0.01))
    with pytest.raises(InputError, match="angle unit"):
        list(read_imu_chunks(p, fmt=LogFormat.parse("t,gx,gy,gz,ax,ay,az", header=False, angle_unit="rad")))


def test_format_mistakes_are_parameter_errors():
    for bad in (lambda: LogFormat.parse("t:time"), lambda: LogFormat.parse("speed=x"),
                lambda: LogFormat.parse("t=a,t=b"), lambda: LogFormat.parse("t=a", header=False),
                lambda: LogFormat(time_unit="min"), lambda: LogFormat(rate_hz=0.0)):
        with pytest.raises(ParameterError):
            bad()


# ---------------------------------------------------------------------------- the command line

def _err_line(capsys):
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    return err[0]


def test_filter_mapped_log_output_unit_and_sidecar(tmp_path, capsys):
    t, g, i = _log()
    ms = _write_rows(tmp_path / "mpu.csv", ["time_ms", "gyro_dps", "acc_angle"],
                     [(f"{a * 1000:.3f}", _r(b), _r(c)) for a, b, c in zip(t, g, i)], sep=";")
    plain = _write_rows(tmp_path / "plain.csv", ["t", "gyro", "incl"],
                        [(f"{a * 1000:.3f}e-3", _r(b), _r(c)) for a, b, c in zip(t, g, i)])
    common = ["--q-angle", "0.001", "--q-drift", "0.003", "--r", "0.03"]
    assert main(["filter", str(plain), "--out", str(tmp_path / "a.csv"), *common]) == 0
    assert main(["filter", str(ms), "--out", str(tmp_path / "b.csv"), "--columns",
                 "t=time_ms,gyro=gyro_dps,incl=acc_angle", "--time-unit", "ms", "--output-unit", "rad", *common]) == 0
    a = np.genfromtxt(tmp_path / "a.csv", delimiter=",", names=True)
    b = np.genfromtxt(tmp_path / "b.csv", delimiter=",", names=True)
    np.testing.assert_allclose(np.degrees(b["angle"]), a["angle"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.degrees(b["drift_std"]), a["drift_std"], rtol=1e-9)
    assert read_units(tmp_path / "b.csv")["angle"] == "rad" and read_units(tmp_path / "b.csv")["rate"] == "rad/s"
    assert json.loads((tmp_path / "a.csv.json").read_text())["columns"]["drift"] == "deg/s"
    assert "time from time_ms [ms]" in capsys.readouterr().err


@pytest.mark.parametrize("args,words", [
    (["--gyro-unit", "rad/s"], "does not apply"),            # a voltage log: the profile converts it
    (["--acc-unit", "g"], "does not apply to a single-axis log"),
    (["--up", "x"], "--up applies with --axis only"),
    (["--rate", "100", "--time-unit", "ms"], "exclude each other"),
    (["--no-header"], "--no-header"),
    (["--columns", "t=nope"], "missing column 'nope'"),
])
def test_filter_options_that_cannot_apply_are_errors(tmp_path, capsys, args, words):
    p = _write_rows(tmp_path / "v.csv", ["t", "gyro_v", "incl_v"], [(f"{0.02 * k}", "2.5", "2.5") for k in range(20)])
    out = tmp_path / "e.csv"
    assert main(["filter", str(p), "--out", str(out), "--no-tune", "--sensors", "paper", *args]) == 2
    assert words in _err_line(capsys)
    assert not out.exists()


def test_export_c_tilt3d_refuses_single_axis_options(tmp_path, capsys):
    assert main(["export-c", "--filter", "tilt3d", "--q-angle", "0.01", "--out", str(tmp_path / "fw")]) == 2
    assert "--q-angle" in _err_line(capsys)
    assert not (tmp_path / "fw").exists()


def test_sensors_list_and_edited_copy_goes_by_its_name(tmp_path, capsys):
    assert main(["sensors", "--list"]) == 0
    listed = capsys.readouterr().out
    for name in ("paper", "mpu6050", "mpu6500", "mpu9250", "icm20948", "bmi160", "bmi270", "lsm6ds3", "lsm6dso",
                 "adxl345-itg3200", "bno055"):
        assert f"\n{name} " in listed
    robot = tmp_path / "robot.toml"
    assert main(["sensors", "paper", "--out", str(robot)]) == 0
    robot.write_text(robot.read_text().replace("range_dps = 100.0", "range_dps = 250.0"))
    assert get_profile(robot).name == "robot"
    old = tmp_path / "old.toml"  # a copy made before, still named "paper" inside, then edited
    old.write_text(robot.read_text().replace('name = "robot"', 'name = "paper"'))
    assert get_profile(old).name == "old" and "paper" in get_profile(old).source
    t, g, i = _log(60)
    log = _write_rows(tmp_path / "l.csv", ["t", "gyro", "incl"], [(_r(a), _r(b), _r(c)) for a, b, c in zip(t, g, i)])
    capsys.readouterr()
    assert main(["filter", str(log), "--out", str(tmp_path / "e.csv"), "--sensors", str(old), "--no-tune"]) == 0
    assert "sensors 'old'" in capsys.readouterr().err


def test_datasheet_presets_check_their_ranges(tmp_path):
    p = _write_rows(tmp_path / "fast.csv", ["t", "gyro", "incl"], [(f"{0.005 * k}", "400", "120") for k in range(20)])
    with pytest.raises(InputError, match="beyond the gyro's range"):
        read_log(p, PAPER)  # the paper's gyro reads +-100 deg/s
    log = read_log(p, get_profile("mpu6050"))  # +-2000 deg/s, and the accelerometer's tilt any angle
    assert log.gyro[0] == 400 and log.incl[0] == 120
    ds = get_profile("lsm6dso")
    assert ds.adc.ts_s == pytest.approx(1 / 208) and 0.01 < ds.gyro.noise_std_dps < 0.1


def test_replay_of_a_mapped_log_equals_filter_of_it(tmp_path, capsys):
    t, g, i = _log(300)
    p = _write_rows(tmp_path / "mpu.csv", None, [(f"{a * 1e6:.0f}", _r(b), _r(c)) for a, b, c in zip(t, g, i)], sep="\t")
    fmt = ["--no-header", "--columns", "t,gyro,incl", "--time-unit", "us", "--q-angle", "0.001"]
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["stream", "--replay", str(p), "--speed", "0", "--out", str(a), "--no-view", "--no-readout", *fmt]) == 0
    assert main(["filter", str(p), "--out", str(b), *fmt]) == 0
    assert a.read_bytes() == b.read_bytes()
    capsys.readouterr()
    assert main(["stream", "--port", "/dev/null", "--time-unit", "ms", "--no-view"]) == 2
    assert "applies to --replay LOG only" in _err_line(capsys)
