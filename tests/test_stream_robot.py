"""`tiltfusion stream` with a robot's own columns (issue 14): CSV lines of a robot log
(t,gy,ax,az,wheel and its kin, extra columns carried along) and the 26-byte robot binary
frame, live from a pseudo-terminal and replayed; model-aided tilt runs live, the recording is
a robot log, and `filter` on the recording equals `filter` on the original, to the byte."""

import math
import os

import numpy as np
import pytest

from test_cli import one_error_line, run
from helpers import recorded_balance, send_in_pieces, send_then_interrupt, signal_when_read
from tiltfusion.cli import main
from tiltfusion.io import stream as st
from tiltfusion.io.protocol import (ROBOT_FRAME_SIZE, BinaryParser, CsvParser, Frame, ImuFrame, RobotFrame,
                                    encode_binary, encode_binary_robot)
from tiltfusion.sensors.models import get_profile
from tiltfusion.sim.fakedevice import FakeDevice
from tiltfusion.sim.robot.imu import get_imu
from tiltfusion.sim.robot.robot_log import model_aided_params

PAPER = get_profile("paper")
needs_pty = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX pseudo-terminals")


@pytest.fixture(scope="module")
def robot_run():
    """4 s of the `push` run with an MPU-6050 at 200 Hz, 0.12 m above the axle (seed 5)."""
    r, d = recorded_balance("push", get_imu("mpu6050", height_m=0.12), seed=5)
    n = 800
    return r.t[:n], d[:n, :4]


def firmware_lines(t, d, header="t,gy,ax,az,wheel,pwm"):
    """What a robot's firmware prints: a header, then the columns with a fixed number of
    decimals, and a column of its own (a PWM duty) the filter does not use."""
    out = [(header + "\n").encode()]
    for k in range(len(t)):
        g, ax, az, w = d[k]
        ax_s = "" if k == 40 else f"{ax:.4f}"  # one sample without an accelerometer reading
        out.append(f"{t[k]:.6f},{g:.3f},{ax_s},{az:.4f},{w:.6f},{k % 256}\n".encode())
    return out


@pytest.fixture(scope="module")
def robot_log(robot_run, tmp_path_factory):
    t, d = robot_run
    path = tmp_path_factory.mktemp("robot") / "robot.csv"
    path.write_bytes(b"".join(firmware_lines(t, d)))
    return path


def test_robot_lines_and_frames_decode():
    p = CsvParser()
    got = p.feed(b"t,gy,ax,az,wheel,pwm\n0.01,1.5,0.1,9.8,0.25,abc\n0.02,1.5,,,0.26\n0.03,x,1,1,1\n"
                 b"0.04,1.5,0.1,9.8,\n0.05,1.5,0.1,9.8,0.3,7\n"
                 b"t,gyro,incl,x\n0.06,1.0,2.0,1.5\nt,gyro,incl,note\n0.07,1.0,2.0,3\n")
    assert [type(f) for f in got] == [RobotFrame, RobotFrame, RobotFrame, RobotFrame, Frame]
    assert got[0].columns == ("gy", "ax", "az", "wheel", "pwm") and got[0].values[:4] == (1.5, 0.1, 9.8, 0.25)
    assert math.isnan(got[0].values[4]) and math.isnan(got[1].values[1]) and got[2].values[4] == 7.0
    assert got[3].columns == ("gyro", "incl", "x")
    assert got[4].extra_columns == ("note",) and got[4].extra == (3.0,)
    # the gyro is not a number, then the encoder is missing: one run of skipped lines
    assert p.stats.garbled == 1 and p.stats.bytes_skipped == len("0.03,x,1,1,1\n0.04,1.5,0.1,9.8,\n")
    frames = [encode_binary_robot(5000 * k, 0.5 * k, 0.1, 9.8, 1000.0 + k * 0.003, seq=k) for k in range(10)]
    bad = bytearray(frames[3])
    bad[22] ^= 0x10
    data = b"".join(frames[:3]) + bytes(bad) + b"junk" + b"".join(frames[4:6]) + b"".join(frames[7:])
    data += encode_binary_robot(50_000, 1.0, 0.0, 9.8, 2.5, seq=10, encoder="x") + encode_binary(55_000, 1, 2, seq=11)
    b = BinaryParser()
    out = []
    for k in range(0, len(data), 5):
        out += b.feed(data[k:k + 5])
    robot = [f for f in out if isinstance(f, RobotFrame)]
    assert len(frames[0]) == ROBOT_FRAME_SIZE and len(robot) == 9 and isinstance(out[-1], Frame)
    # a float32 encoder: 1000 rad keeps a count of a 1920-count wheel (3.3 mrad) to 61 urad
    assert robot[4].values[3] == pytest.approx(1000.015, abs=1e-4) and robot[4].t_s == 0.025
    assert robot[-1].columns == ("gyro", "ax", "az", "x") and b.stats.dropped == 2 and b.stats.garbled == 1


def test_replay_of_a_robot_log_equals_filter(robot_log, tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    res = run("stream", "--replay", robot_log, "--speed", 0, "--out", a, "--no-view", "--no-readout",
              "--imu-height", 0.12)
    assert res.returncode == 0, res.stderr
    assert "model-aided tilt: h = 0.12 m" in res.stderr
    assert main(["filter", str(robot_log), "--out", str(b), "--imu-height", "0.12"]) == 0
    assert a.read_bytes() == b.read_bytes()
    c = tmp_path / "c.csv"  # and the height is used: another gives other estimates
    assert main(["stream", "--replay", str(robot_log), "--speed", "0", "--out", str(c), "--no-view",
                 "--no-readout", "--imu-height", "0.05"]) == 0
    assert c.read_bytes() != a.read_bytes()


@needs_pty
@pytest.mark.parametrize("protocol", ["csv", "binary"])
def test_pty_robot_live_recorded_and_filtered_equals_filter_on_the_original(robot_run, robot_log, tmp_path,
                                                                           protocol):
    """The robot log played by a device on a pty (its firmware's lines, or robot binary
    frames with a garbled one): model-aided tilt live; the recording is a robot log with the
    device's own column; `filter` on the recording gives the estimates written live and,
    for the CSV lines, those of `filter` on the original log, to the byte."""
    t, d = robot_run
    dev = FakeDevice(tmp_path / "ttyRobot")
    try:
        params = model_aided_params(imu_height_m=0.12)
        step = st.RobotStep(params)
        source = st.PortSource(str(dev.path), 115200, PAPER, robot=st.RobotSampler(params.gravity_mps2))
        if protocol == "csv":
            items = firmware_lines(t, d)
        else:
            items = [encode_binary_robot(round(t[k] * 1e6), *d[k], seq=k) for k in range(len(t))]
            items.insert(100, b"\xa5\x5a\x04garbage")
        send_then_interrupt(dev, items, every=25)
        est, rec = tmp_path / "est.csv", tmp_path / "run.csv"
        summary = st.run_stream(source, None, [st.RecordSink(rec), st.ModelAidedEstimateSink(est, step)],
                                duration_s=60, step=step)
    finally:
        dev.close()
    assert summary.interrupted and summary.stats.samples == len(t), summary.stats
    assert (summary.stats.garbled >= 1) == (protocol == "binary")
    head = rec.read_text().splitlines()[0]
    assert head == ("t,gy,ax,az,wheel,pwm" if protocol == "csv" else "t,gyro,ax,az,wheel")
    f_rec = tmp_path / "f_rec.csv"
    assert main(["filter", str(rec), "--out", str(f_rec), "--imu-height", "0.12"]) == 0
    assert est.read_bytes() == f_rec.read_bytes()
    if protocol == "csv":
        f_orig = tmp_path / "f_orig.csv"
        assert main(["filter", str(robot_log), "--out", str(f_orig), "--imu-height", "0.12"]) == 0
        assert f_rec.read_bytes() == f_orig.read_bytes()
        assert rec.read_text().splitlines()[41].split(",")[2] in ("", "nan")  # stays missing


def test_inclinometer_robot_lines_agree_with_filter(robot_run, tmp_path):
    """t,gyro,incl,wheel (the paper's pair with encoders): incl is read as -g sin, g cos."""
    t, d = robot_run
    incl = np.degrees(np.arctan2(-d[:, 1], d[:, 2]))
    path = tmp_path / "incl.csv"
    path.write_text("t,gyro,incl,wheel\n" + "".join(f"{t[k]:.6f},{d[k, 0]:.3f},{incl[k]:.4f},{d[k, 3]:.6f}\n"
                                                    for k in range(len(t))))
    p = CsvParser()
    frames = p.feed(path.read_bytes())
    sampler = st.RobotSampler(9.80665)
    params = model_aided_params()
    step = st.RobotStep(params)
    live = [step(sampler(f.t_s, f, sampler.inputs(f)), 0.0 if k == 0 else frames[k].t_s - frames[k - 1].t_s).angle
            for k, f in enumerate(frames)]
    out = tmp_path / "est.csv"
    assert main(["filter", str(path), "--out", str(out)]) == 0
    est = np.genfromtxt(out, delimiter=",", names=True)
    np.testing.assert_allclose(live, est["angle"], rtol=0, atol=1e-9)


def test_a_robot_device_without_a_robot_mode_is_refused_and_the_other_way(tmp_path):
    checker = st.SampleChecker(PAPER, st.Clock(False, st.StreamStats(), print), st.StreamStats(), print)
    with pytest.raises(st.ProtocolMismatch, match="`robot`"):
        checker(RobotFrame(0.0, (1.0, 0.0, 9.8, 0.0), ("gy", "ax", "az", "wheel")), 0.0)
    robot = st.SampleChecker(PAPER, st.Clock(False, st.StreamStats(), print), st.StreamStats(), print,
                             robot=st.RobotSampler(9.80665))
    with pytest.raises(st.ProtocolMismatch, match="drop `robot`"):
        robot(Frame(0.0, 1.0, 2.0, ("gyro", "incl")), 0.0)
    with pytest.raises(st.ProtocolMismatch, match="6-axis"):
        robot(ImuFrame(0.0, (1.0, 2.0, 3.0), (0.0, 0.0, 9.8)), 0.0)


def test_robot_stream_options_refused(robot_log, tmp_path):
    one_error_line(run("stream", "--replay", robot_log, "--no-view", "--axis", "y"), "model-aided", "--axis")
    one_error_line(run("stream", "--replay", robot_log, "--no-view", "--time-unit", "ms"), "header", "--time-unit")


def test_c_robot_frame_encoder_speaks_the_stream_protocol(tmp_path):
    from test_export_c import GCC, frames_from_c

    if GCC is None:
        pytest.skip("needs gcc")
    frames = frames_from_c(tmp_path, 200, "tf_frame_encode_robot(buf, i < 100 ? TF_FRAME_ROBOT_WHEEL : "
                                          "TF_FRAME_ROBOT_X, (uint8_t)i, 5000u * i, 0.25f * (float)i, 0.5f, 9.75f, "
                                          "0.003f * (float)i);", size="TF_FRAME_ROBOT_SIZE")
    assert all(isinstance(f, RobotFrame) for f in frames)
    assert frames[3].values == (0.75, 0.5, 9.75, float(np.float32(0.003) * np.float32(3)))
    assert frames[0].columns[3] == "wheel" and frames[150].columns[3] == "x" and frames[150].t_s == 0.75


@needs_pty
def test_cli_stream_of_a_robot_device_records_a_log_filter_reads(robot_run, robot_log, tmp_path):
    """From the command line: a robot's firmware lines on a pty, `stream --imu-height 0.12
    --record --out`, ended with SIGTERM: the recording filters to the live estimates."""
    import signal
    import subprocess
    import sys

    t, d = robot_run
    n = 300
    dev = FakeDevice(tmp_path / "ttyRobot")
    rec, est = tmp_path / "run.csv", tmp_path / "est.csv"
    proc = subprocess.Popen([sys.executable, "-m", "tiltfusion", "stream", "--port", str(dev.path), "--imu-height",
                             "0.12", "--record", str(rec), "--out", str(est), "--no-view", "--no-readout",
                             "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    def send():
        assert dev.wait_for_reader(timeout_s=30)
        send_in_pieces(dev, firmware_lines(t[:n], d[:n]), every=25)

    try:
        out, err = signal_when_read(proc, dev, signal.SIGTERM, first=send, settle_s=0.5, timeout_s=30)
    finally:
        dev.close()
    assert proc.returncode == 0, err
    assert "model-aided tilt: h = 0.12 m" in err and f"{n} samples" in err
    f_rec = tmp_path / "f_rec.csv"
    assert main(["filter", str(rec), "--out", str(f_rec), "--imu-height", "0.12"]) == 0
    assert est.read_bytes() == f_rec.read_bytes()
    assert rec.read_text().splitlines()[0] == "t,gy,ax,az,wheel,pwm"
    # the same device without a robot option: one line saying what to give, exit 2
    dev = FakeDevice(tmp_path / "ttyRobot2")
    try:
        proc = subprocess.Popen([sys.executable, "-m", "tiltfusion", "stream", "--port", str(dev.path), "--no-view",
                                 "--no-readout", "--duration", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        assert dev.wait_for_reader(timeout_s=30)
        dev.write(b"".join(firmware_lines(t[:5], d[:5])))
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        dev.close()
    last = err.strip().splitlines()[-1]  # after the start-up notices: one error line
    assert proc.returncode == 2 and last.startswith("tiltfusion stream: error:") and "--robot" in last, err
    assert "Traceback" not in err
