"""`tiltfusion stream` with a 6-axis IMU: the CSV lines of the exported 3-D sketch and the
34-byte 6-axis binary frame, live from a pseudo-terminal and replayed, with --axis and
--tilt3d; live equals `filter` on the recording, to the byte."""

import math
import os
import threading

import numpy as np
import pytest

from helpers import send_then_interrupt
from test_cli import one_error_line, run
from tiltfusion.io import stream as st
from tiltfusion.cli import main
from tiltfusion.estimators import Tilt3D
from tiltfusion.estimators.adaptive import AdaptiveTiltKalman
from tiltfusion.sim.fakedevice import FakeDevice
from tiltfusion.sim.imu import cli_motion, simulate_imu
from tiltfusion.io.logs import write_csv
from tiltfusion.io.protocol import IMU_FRAME_SIZE, BinaryParser, CsvParser, ImuFrame, encode_binary, encode_binary_imu
from tiltfusion.sensors.models import get_profile

PAPER = get_profile("paper")
needs_pty = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX pseudo-terminals")


@pytest.fixture(scope="module")
def imu_log(tmp_path_factory):
    """6 s of an MPU-6050 in free 3-D motion at 100 Hz, as `simulate imu` writes it."""
    d = tmp_path_factory.mktemp("imu")
    log = simulate_imu(6, 100, cli_motion("free", 6), seed=8)
    write_csv(d / "imu.csv", log.as_columns())
    return d / "imu.csv", log


def sketch_lines(log, n):
    """What the exported tiltfusion_tilt3d.ino prints: a header, then t with 6 decimals,
    the gyro with 3, the accelerometer with 4, pitch and roll (ignored by the host)."""
    out = [b"t,gx,gy,gz,ax,ay,az,pitch,roll\n"]
    for k in range(n):
        g, a = log.gyro[k], log.acc[k]
        out.append((f"{log.t[k]:.6f}," + ",".join(f"{v:.3f}" for v in g) + "," + ",".join(f"{v:.4f}" for v in a)
                    + ",1.234,-5.678\n").encode())
    return out


def test_imu_frames_decode_resync_and_count_drops():
    frames = [encode_binary_imu(10_000 * k, (k, -1.5, 2.0), (0.0, 0.5, 9.8), seq=k) for k in range(20)]
    bad = bytearray(frames[5])
    bad[12] ^= 0xFF  # a flipped byte: bad checksum
    data = b"".join(frames[:5]) + bytes(bad) + b"\x00junk" + b"".join(frames[6:10]) + b"".join(frames[11:])
    data += encode_binary(5, 1.0, 2.0, seq=20)  # a single-axis frame in the same stream still decodes
    p = BinaryParser()
    got = []
    for k in range(0, len(data), 7):  # in odd pieces: frames split across reads
        got += p.feed(data[k:k + 7])
    imu = [f for f in got if isinstance(f, ImuFrame)]
    assert [f.gyro[0] for f in imu] == [float(k) for k in range(20) if k not in (5, 10)]
    assert imu[0].acc[2] == np.float32(9.8) and imu[3].t_s == 0.03 and len(frames[0]) == IMU_FRAME_SIZE
    assert p.stats.dropped == 2 and p.stats.garbled == 1 and len(got) == 19


def test_csv_of_the_3d_sketch_decodes(imu_log):
    _, log = imu_log
    p = CsvParser()
    frames = p.feed(b"".join(sketch_lines(log, 50)) + b"0.5,1,2\n")
    assert len(frames) == 50 and isinstance(frames[0], ImuFrame) and p.stats.garbled == 1
    assert frames[3].gyro == tuple(round(v, 3) for v in log.gyro[3]) and frames[3].t_s == round(log.t[3], 6)


@pytest.mark.parametrize("mode", [["--tilt3d"], ["--tilt2d"], ["--axis", "y"], ["--axis", "x", "--up", "y"]])
def test_replay_equals_filter(imu_log, tmp_path, mode):
    """stream --replay and filter give the same bytes, with the profile's [filter] (--axis)
    or [tilt3d] table (--tilt3d; without one filter would tune on the log, a stream cannot)."""
    path, _ = imu_log
    profile = tmp_path / "imu.toml"
    assert main(["sensors", "paper", "--out", str(profile)]) == 0
    with open(profile, "a") as f:
        f.write("\n[filter]\nq_angle = 0.002\nr = 0.05\n\n[tilt3d]\ngyro_noise_dps_per_sqrt_hz = 0.006\n"
                "acc_tilt_noise_deg_per_sqrt_hz = 0.4\n")
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    res = run("stream", "--replay", path, "--speed", 0, "--out", a, "--no-view", "--no-readout", *mode,
              "--profile", profile)
    assert res.returncode == 0, res.stderr
    assert ("[tilt3d] table of" in res.stderr) == ("--axis" not in mode)
    assert main(["filter", str(path), "--out", str(b), *mode, "--profile", str(profile)]) == 0
    assert a.read_bytes() == b.read_bytes()
    # --axis checks its premise on the stream as filter does: this log turns in 3-D
    assert ("does not turn about" in res.stderr) == ("--axis" in mode), res.stderr
    c = tmp_path / "c.csv"  # and the table is used: the defaults give other estimates
    assert main(["stream", "--replay", str(path), "--speed", "0", "--out", str(c), "--no-view", "--no-readout",
                 *mode]) == 0
    assert c.read_bytes() != a.read_bytes()


def test_replay_of_a_6axis_log_needs_a_mode(imu_log, tmp_path):
    path, _ = imu_log
    one_error_line(run("stream", "--replay", path, "--no-view", "--speed", 0), "6-axis", "--axis", "--tilt3d")
    one_error_line(run("stream", "--replay", path, "--no-view", "--axis", "y", "--tilt3d"), "exclude")
    one_error_line(run("stream", "--replay", path, "--no-view", "--axis", "z"), "--up")


@needs_pty
@pytest.mark.parametrize("protocol", ["csv", "binary"])
@pytest.mark.parametrize("mode", ["tilt3d", "axis"])
def test_pty_6axis_live_equals_filter_on_the_recording(imu_log, tmp_path, protocol, mode):
    """A 6-axis device on a pty (the 3-D sketch's lines, or 6-axis binary frames with a
    garbled one): the recording is a 6-axis log, and `filter` on it gives the estimates
    written live, to the byte."""
    _, log = imu_log
    n = 300
    dev = FakeDevice(tmp_path / "ttyIMU")
    try:
        imu = st.ImuMode(tilt3d=True) if mode == "tilt3d" else st.ImuMode(axis="y")
        filt = Tilt3D() if mode == "tilt3d" else AdaptiveTiltKalman(st_kalman_params())
        source = st.PortSource(str(dev.path), 115200, PAPER, imu=imu)
        if protocol == "csv":
            items = sketch_lines(log, n)
        else:
            items = [encode_binary_imu(round(log.t[k] * 1e6), log.gyro[k], log.acc[k], seq=k) for k in range(n)]
            items.insert(100, b"\xa5\x5a\x03garbage")
        send_then_interrupt(dev, items)
        est = tmp_path / "est.csv"
        sinks = [st.RecordSink(tmp_path / "run.csv"),
                 st.Tilt3DEstimateSink(est, filt) if mode == "tilt3d" else st.EstimateSink(est)]
        summary = st.run_stream(source, filt, sinks, duration_s=30, step=st.imu_step(imu, filt))
    finally:
        dev.close()
    assert summary.interrupted and summary.stats.samples == n, summary.stats
    assert (summary.stats.garbled >= 1) == (protocol == "binary")
    args = ["--tilt3d", "--no-tune"] if mode == "tilt3d" else ["--axis", "y", "--q-angle", "0.002"]
    assert main(["filter", str(tmp_path / "run.csv"), "--out", str(tmp_path / "f.csv"), *args]) == 0
    assert est.read_bytes() == (tmp_path / "f.csv").read_bytes()
    head = (tmp_path / "run.csv").read_text().splitlines()[0]
    # the sketch's own pitch and roll are carried into the recording (filter reads past them)
    assert head == "t,gx,gy,gz,ax,ay,az" + (",pitch,roll" if protocol == "csv" else "")


def st_kalman_params():
    from tiltfusion import KalmanParams

    return KalmanParams(q_angle=0.002)


@needs_pty
def test_single_axis_stream_refuses_a_6axis_device(tmp_path):
    dev = FakeDevice(tmp_path / "ttyIMU")
    try:
        source = st.PortSource(str(dev.path), 115200, PAPER)

        def send():
            assert dev.wait_for_reader(timeout_s=20)
            dev.write(b"t,gx,gy,gz,ax,ay,az\n0.01,1,2,3,0,0,9.8\n0.02,1,2,3,0,0,9.8\n")

        threading.Thread(target=send, daemon=True).start()
        with pytest.raises(st.ProtocolMismatch, match="`axis` or `tilt3d`"):
            st.run_stream(source, AdaptiveTiltKalman(), [], duration_s=10)
    finally:
        dev.close()


@needs_pty
def test_the_3d_sketch_streams_as_is(tmp_path):
    """The exported tiltfusion_tilt3d.ino, built on the PC against the Arduino and MPU-6050
    stubs, prints lines that `stream --tilt3d` reads from a port as they are (its micros()
    wraps once: the clock bridges it)."""
    import subprocess

    from test_export_c import ARDUINO_STUB, GCC, GXX, STRICT
    from test_export_c_tilt3d import WIRE_STUB
    from tiltfusion import KalmanParams
    from tiltfusion.export.c import export_c

    if GCC is None or GXX is None:
        pytest.skip("needs gcc and g++")
    export_c(tmp_path, KalmanParams(), PAPER, filters=("tilt3d",))
    (tmp_path / "Arduino.h").write_text(ARDUINO_STUB)
    (tmp_path / "Wire.h").write_text(WIRE_STUB)
    (tmp_path / "main.cpp").write_text('#include "Arduino.h"\n#include "examples/tiltfusion_tilt3d/tiltfusion_tilt3d.ino"\n'
                                       "int main() { setup(); for (int i = 0; i < 20000; i++) loop(); return 0; }\n")
    subprocess.run([GCC, *STRICT, "-c", str(tmp_path / "tf_tilt3d.c"), "-o", str(tmp_path / "t3.o")], check=True)
    subprocess.run([GXX, "-std=c++11", "-Wno-unused-function", f"-I{tmp_path}", str(tmp_path / "main.cpp"),
                    str(tmp_path / "t3.o"), "-o", str(tmp_path / "sketch")], check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "sketch")], capture_output=True, check=True).stdout
    dev = FakeDevice(tmp_path / "tty3D")
    try:
        send_then_interrupt(dev, [out[k:k + 4096] for k in range(0, len(out), 4096)], every=1, pause_s=0.005)
        imu = st.ImuMode(tilt3d=True)
        f = Tilt3D()
        est = []
        summary = st.run_stream(st.PortSource(str(dev.path), 115200, PAPER, imu=imu), f, [], duration_s=30,
                                step=st.imu_step(imu, f), on_estimate=lambda s, e: est.append(e))
    finally:
        dev.close()
    assert summary.stats.samples == 2000 and summary.stats.garbled == 0 and summary.stats.clock_jumps == 1
    last = out.decode().splitlines()[-1].split(",")
    assert est[-1].pitch == pytest.approx(float(last[7]), abs=0.01) and est[-1].roll == pytest.approx(float(last[8]),
                                                                                                    abs=0.01)


def test_tilt3d_live_view_and_readout_show_pitch(imu_log, tmp_path):
    """With --tilt3d the live view gets pitch (as its angle) and the read-out pitch, roll,
    bias and the rest flag."""
    path, log = imu_log
    res = run("stream", "--replay", path, "--tilt3d", "--speed", 0, "--view-port", 0, "--no-readout")
    assert res.returncode == 0 and "(pitch)" in res.stderr, res.stderr
    f = Tilt3D()
    view_rows = []

    class View:
        def add(self, s, e):
            view_rows.append((s.t, e.angle, e.drift, e.angle_var))

    pv = st.PitchView(View())
    ro = st.Readout(out=open(os.devnull, "w"))
    sampler = st.ImuSampler(st.ImuMode(tilt3d=True))
    for k in range(200):
        s = sampler(log.t[k], log.gyro[k], log.acc[k])
        e = f.update(*s.imu, 0.0 if k == 0 else log.t[k] - log.t[k - 1])
        pv.add(s, e)
        ro.add(s, e)
    assert view_rows[-1][1] == e.pitch and view_rows[-1][2] == e.bias_y and view_rows[-1][3] == e.tilt_var
    text = ro.text(st.StreamStats(state="streaming"))
    assert f"pitch {e.pitch:+7.2f}" in text and "roll" in text and "bias" in text


def write_subset(path, log, columns, fill=None):
    """The log's columns ``columns`` (t and IMU names); ``fill``: also these, as 0."""
    names = columns + tuple(fill or ())
    cols = {c: (np.zeros_like(log.t) if c in (fill or ()) else getattr(log, "t") if c == "t" else
                (log.gyro if c[0] == "g" else log.acc)[:, "xyz".index(c[1])]) for c in names}
    write_csv(path, {c: cols[c] for c in ("t", "gx", "gy", "gz", "ax", "ay", "az") if c in cols})
    return path


def test_axis_subset_log_filters_as_the_full_one(imu_log, tmp_path):
    """A robot's t,gy,ax,az log (no gx, gz, ay) through `filter --axis y` (and `stream
    --replay`) gives the bytes of the same log with those columns as 0; a column the axis
    needs is one error line naming it."""
    _, log = imu_log
    sub = write_subset(tmp_path / "sub.csv", log, ("t", "gy", "ax", "az"))
    full = write_subset(tmp_path / "full.csv", log, ("t", "gy", "ax", "az"), fill=("gx", "gz", "ay"))
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    res = run("filter", sub, "--axis", "y", "--out", a)
    assert res.returncode == 0 and "no column(s) gx, gz, ay: read as 0" in res.stderr, res.stderr
    assert main(["filter", str(full), "--axis", "y", "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes() and len(a.read_text().splitlines()) == len(log.t) + 1
    res = run("stream", "--replay", sub, "--axis", "y", "--speed", 0, "--out", c, "--no-view", "--no-readout")
    assert res.returncode == 0, res.stderr
    assert main(["filter", str(sub), "--axis", "y", "--no-tune", "--out", str(b)]) == 0
    assert c.read_bytes() == b.read_bytes()
    one_error_line(_no_compile_note(run("filter", sub, "--axis", "x", "--out", tmp_path / "x.csv")),
                   "sub.csv:1: missing column(s) 'gx', 'ay'", "the filter about x needs t, gx, ay, az")
    assert not (tmp_path / "x.csv").exists()
    one_error_line(_no_compile_note(run("filter", sub, "--tilt2d", "--out", tmp_path / "x.csv")),
                   "missing column(s) 'gx', 'gz', 'ay'")


def _no_compile_note(res):
    """``res`` without the one-time "compiling the filters" note (a fresh cache prints it)."""
    res.stderr = "\n".join(ln for ln in res.stderr.splitlines() if "compiling the filters" not in ln)
    return res


def test_csv_header_of_an_axis_subset_decodes():
    p = CsvParser()
    frames = p.feed(b"t,gy,ax,az,pwm\n0.01,1.5,-0.2,9.8,12\n0.02,1.25,,9.7,13\n")
    assert len(frames) == 2 and p.stats.garbled == 0
    f = frames[1]
    assert isinstance(f, ImuFrame) and f.columns == ("gy", "ax", "az") and f.gyro == (0.0, 1.25, 0.0)
    assert np.isnan(f.acc[0]) and f.acc[1:] == (0.0, 9.7) and f.extra_columns == ("pwm",) and f.extra == (13.0,)


@needs_pty
@pytest.mark.parametrize("mode", ["axis", "tilt3d"])
def test_pty_axis_subset_records_what_it_got(imu_log, tmp_path, mode):
    """A device printing t,gy,ax,az: `stream --axis y` records those columns, and `filter
    --axis y` on the recording gives the live estimates, to the byte; --tilt3d refuses it,
    naming what is missing."""
    _, log = imu_log
    n = 200
    lines = [b"t,gy,ax,az\n"] + [f"{log.t[k]:.6f},{log.gyro[k, 1]:.3f},{log.acc[k, 0]:.4f},{log.acc[k, 2]:.4f}\n"
                                 .encode() for k in range(n)]
    dev = FakeDevice(tmp_path / "ttySub")
    try:
        imu = st.ImuMode(tilt3d=True) if mode == "tilt3d" else st.ImuMode(axis="y")
        filt = Tilt3D() if mode == "tilt3d" else AdaptiveTiltKalman(st_kalman_params())
        est = tmp_path / "est.csv"
        sinks = [st.RecordSink(tmp_path / "run.csv"), st.EstimateSink(est)]
        source = st.PortSource(str(dev.path), 115200, PAPER, imu=imu)
        if mode == "tilt3d":  # refused at its first sample
            threading.Thread(target=lambda: dev.wait_for_reader(timeout_s=20) and dev.write(b"".join(lines[:5])),
                             daemon=True).start()
            with pytest.raises(st.ProtocolMismatch, match="without gx, gz, ay: `tilt3d` needs all of"):
                st.run_stream(source, filt, [], duration_s=30, step=st.imu_step(imu, filt))
            return
        send_then_interrupt(dev, lines)
        summary = st.run_stream(source, filt, sinks, duration_s=30, step=st.imu_step(imu, filt))
    finally:
        dev.close()
    assert summary.stats.samples == n and summary.stats.garbled == 0, summary.stats
    assert (tmp_path / "run.csv").read_text().splitlines()[0] == "t,gy,ax,az"
    assert main(["filter", str(tmp_path / "run.csv"), "--out", str(tmp_path / "f.csv"), "--axis", "y",
                 "--q-angle", "0.002"]) == 0
    assert est.read_bytes() == (tmp_path / "f.csv").read_bytes()


def test_checker_skips_6axis_samples_beyond_any_imu_and_counts_no_tilt():
    stats, notes = st.StreamStats(), []
    check = st.SampleChecker(PAPER, st.Clock(False, stats, notes.append), stats, notes.append,
                             imu=st.ImuSampler(st.ImuMode(axis="y")))
    cols = ("gy", "ax", "az")
    s = check(ImuFrame(0.0, (0.0, 1.5, 0.0), (-0.5, 0.0, 9.7), cols), 0.0)
    assert s.gyro == 1.5 and s.raw == (1.5, -0.5, 9.7) and s.columns == cols and stats.out_of_range == 0
    assert check(ImuFrame(0.01, (0.0, 4500.0, 0.0), (0.0, 0.0, 9.7), cols), 0.01) is None
    assert check(ImuFrame(0.02, (0.0, 1.0, 0.0), (0.0, 0.0, 400.0), cols), 0.02) is None
    assert stats.out_of_range == 2 and len(notes) == 1 and "beyond any IMU's range" in notes[0]
    s = check(ImuFrame(0.03, (0.0, 1.0, 0.0), (math.nan, 0.0, 9.7), cols), 0.03)
    assert math.isnan(s.incl) and stats.missing_incl == 1 and stats.samples == 0


def test_tune_axis_on_an_axis_subset_log(tmp_path):
    """`tune --axis y` on a t,gy,ax,az log tunes the [filter] table of the same log with gx,
    gz, ay as 0 (a log of 20 s: tuning needs 10)."""
    import tomllib

    log = simulate_imu(20, 100, cli_motion("axis", 20), seed=4)
    sub = write_subset(tmp_path / "sub.csv", log, ("t", "gy", "ax", "az"))
    full = write_subset(tmp_path / "full.csv", log, ("t", "gy", "ax", "az"), fill=("gx", "gz", "ay"))
    for p in (sub, full):
        assert main(["tune", str(p), "--axis", "y", "--out", str(p.with_suffix(".toml"))]) == 0
    a, b = (tomllib.loads(p.with_suffix(".toml").read_text()) for p in (sub, full))
    assert a["filter"] == b["filter"] and a["filter"]["q_angle"] > 0
