"""Live input without hardware: a simulated microcontroller on a pseudo-terminal sends
frames at 200 Hz, with garbled frames and a disconnect; the live estimates must equal the
batch filter's on the same samples, and a replay must equal `tiltfusion filter`."""

import _thread
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import serial

from helpers import signal_when_read
from tiltfusion import KalmanParams, TiltKalman, get_profile, simulate
from tiltfusion.io import stream as st
from tiltfusion.cli import main
from tiltfusion.sim.fakedevice import FakeDevice, play
from tiltfusion.io.logs import read_log, write_csv
from tiltfusion.io.protocol import KIND_VOLTS, Frame, encode_binary

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX pseudo-terminals")

PAPER = get_profile("paper")


@pytest.fixture(scope="module")
def samples():
    """600 samples of the dynamic test, sent at 200 Hz: 3 s."""
    log = simulate("dynamic", seed=5, duration_s=12)
    return np.arange(len(log.t)) * 0.005, log.gyro, log.incl


@pytest.fixture
def device(tmp_path):
    dev = FakeDevice(tmp_path / "ttyFAKE")
    yield dev
    dev.close()


def interrupt_after(pb, dev, extra_s=0.15):
    """Ctrl-C (SIGINT to this process) once the device has sent everything and it was read."""
    def run():
        pb.join(20)
        dev.drain()
        time.sleep(extra_s)
        _thread.interrupt_main()
    threading.Thread(target=run, daemon=True).start()


@pytest.mark.parametrize("protocol", ["binary", "csv"])
def test_pty_live_equals_batch(device, samples, tmp_path, protocol):
    t, gyro, incl = samples
    source = st.PortSource(str(device.path), 115200, PAPER, timeouts=st.PortTimeouts(reconnect_s=5, retry_s=0.05))
    pb = play(device, t, gyro, incl, protocol=protocol, garble_at=(40, 90, 150), disconnect_at=300)
    interrupt_after(pb, device)
    live, messages = [], []
    sinks = [st.RecordSink(tmp_path / "run.csv"), st.EstimateSink(tmp_path / "est.csv")]
    summary = st.run_stream(source, TiltKalman(), sinks, notify=messages.append, duration_s=20,
                            on_estimate=lambda s, e: live.append(e))
    assert summary.interrupted
    assert sorted(summary.files) == [str(tmp_path / "est.csv"), str(tmp_path / "run.csv")]
    assert not list(tmp_path.glob("*.part"))
    s = summary.stats
    # the three junk items are always counted; the partial frame at the pull only if it was read in time
    assert s.disconnects == 1 and pb.garbled - 1 <= s.garbled <= pb.garbled + 1 and s.samples == len(live)
    assert any("vanished" in m for m in messages) and any("reconnected" in m for m in messages)

    # the recording holds exactly the samples sent intact (as the wire carried them)
    rec = read_log(tmp_path / "run.csv", PAPER)
    sent = np.array(pb.sent)
    t_wire = np.round(t * 1e6) / 1e6 if protocol == "binary" else t
    g_wire = gyro.astype(np.float32).astype(float) if protocol == "binary" else gyro
    got = np.searchsorted(t_wire, rec.t)
    assert np.array_equal(t_wire[got], rec.t) and np.array_equal(g_wire[got], rec.gyro)
    missing = sorted(set(sent) - set(got))
    # at most a few, around the pull and the reopening (bytes in the kernel's buffer when the pty closed)
    assert len(missing) <= 6 and all(m >= 297 for m in missing), missing
    assert set(got) <= set(sent)

    # live == batch, to the bit
    batch = TiltKalman().run(rec.t, rec.gyro, rec.incl)
    live = np.array(live)
    for k, name in enumerate(("angle", "rate", "drift", "angle_var", "drift_var")):
        np.testing.assert_array_equal(live[:, k], getattr(batch, name), err_msg=name)

    # and the estimates written live are `tiltfusion filter`'s output on the recording
    # (a tuning option given: without one `filter` would tune on the log first)
    assert main(["filter", str(tmp_path / "run.csv"), "--out", str(tmp_path / "filter.csv"), "--q-angle", "0.001"]) == 0
    assert (tmp_path / "est.csv").read_bytes() == (tmp_path / "filter.csv").read_bytes()


@pytest.mark.parametrize("checksum", ["auto", "required"])
def test_pty_csv_checksums_catch_lines_cut_short(device, samples, tmp_path, checksum):
    """Lines cut short that still parse never reach the filter when the device sends checksums."""
    t, gyro, incl = samples
    n = 200
    source = st.PortSource(str(device.path), 115200, PAPER, protocol="csv", checksum=checksum)
    # "auto" turns checksums on with the first line that has one: a cut first line would be taken
    cuts = (0, 50, 51, 120) if checksum == "required" else (50, 51, 120)
    pb = play(device, t[:n], gyro[:n], incl[:n], protocol="csv", checksum=True, garble_at=(30, 90), cut_at=cuts)
    interrupt_after(pb, device)
    summary = st.run_stream(source, TiltKalman(), [st.RecordSink(tmp_path / "run.csv")], duration_s=20)
    rec = read_log(tmp_path / "run.csv", PAPER)
    assert pb.sent == [i for i in range(n) if i not in cuts]
    np.testing.assert_array_equal(rec.t, t[pb.sent])  # exactly the intact lines, values as sent
    np.testing.assert_array_equal(rec.incl, incl[pb.sent])
    assert summary.stats.garbled >= 4 and summary.stats.samples == len(pb.sent)


def test_cli_stream_ctrl_c_completes_the_recording(device, samples, tmp_path):
    t, gyro, incl = samples
    pb = play(device, t[:400], gyro[:400], incl[:400], protocol="csv", start=False)
    proc, rec, est = start_cli_stream(device, tmp_path)
    out, err = signal_when_read(proc, device, signal.SIGINT, first=lambda: played(pb))
    log = check_complete(proc, rec, est, tmp_path, out, err)
    assert "interrupted (Ctrl-C)" in err
    np.testing.assert_array_equal(log.t, t[:400])


def played(pb):
    """Start the playback ``pb`` (made with start=False) and wait until it has sent everything."""
    pb.thread.start()
    pb.join(20)


def start_cli_stream(device, tmp_path, *extra):
    rec, est = tmp_path / "run.csv", tmp_path / "est.csv"
    proc = subprocess.Popen([sys.executable, "-m", "tiltfusion", "stream", "--port", str(device.path),
                             "--record", str(rec), "--out", str(est), "--no-view", "--q-angle", "0.002",
                             "--duration", "30", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert device.wait_for_reader(timeout_s=20)
    return proc, rec, est


def check_complete(proc, rec, est, tmp_path, out, err):
    """Exit 0, the summary, both files renamed and whole; the estimates are `filter`'s on the recording."""
    assert proc.returncode == 0, err
    assert "Traceback" not in err and f"wrote {rec}" in out and f"wrote {est}" in out, err
    assert not list(tmp_path.glob("*.part"))
    log = read_log(rec, PAPER)
    n = int(re.search(r"interrupted \([A-Za-z-]+\) after [\d.]+ s: (\d+) samples", err).group(1))
    assert len(log.t) == n  # every sample the stream took in is in the recording
    assert main(["filter", str(rec), "--out", str(tmp_path / "f.csv"), "--q-angle", "0.002"]) == 0
    assert est.read_bytes() == (tmp_path / "f.csv").read_bytes()
    return log


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_cli_stream_sigterm_and_sighup_complete_the_files(device, samples, tmp_path, sig):
    t, gyro, incl = samples
    pb = play(device, t[:300], gyro[:300], incl[:300], protocol="binary", start=False)
    proc, rec, est = start_cli_stream(device, tmp_path)
    out, err = signal_when_read(proc, device, sig, first=lambda: played(pb))
    log = check_complete(proc, rec, est, tmp_path, out, err)
    assert f"interrupted ({signal.Signals(sig).name})" in err
    np.testing.assert_array_equal(log.t, np.round(t[:300] * 1e6) / 1e6)  # all that arrived


def test_cli_stream_sighup_with_its_terminal_gone(device, samples, tmp_path):
    """The terminal closed (its read-out and summary cannot be written): files complete, exit 0."""
    t, gyro, incl = samples
    pb = play(device, t[:200], gyro[:200], incl[:200], protocol="csv", start=False)
    master, slave = os.openpty()
    rec = tmp_path / "run.csv"
    proc = subprocess.Popen([sys.executable, "-m", "tiltfusion", "stream", "--port", str(device.path), "--record",
                             str(rec), "--no-view", "--duration", "30"], stdout=slave, stderr=slave)
    os.close(slave)
    try:
        assert device.wait_for_reader(timeout_s=20)
        pb.thread.start()
        pb.join(20)
        device.drain(5)
        time.sleep(0.5)
        os.close(master)  # the terminal hangs up: writing to it fails from now on
        proc.send_signal(signal.SIGHUP)
        assert proc.wait(20) == 0
    finally:
        proc.kill()
    assert not list(tmp_path.glob("*.part"))
    np.testing.assert_array_equal(read_log(rec, PAPER).t, t[:200])


def test_cli_stream_signal_mid_stream_and_a_burst_of_ctrl_c(device, samples, tmp_path):
    """SIGTERM while samples flow, followed by a burst of Ctrl-Cs: exit 0, the files whole,
    the recording a gapless prefix of what was sent."""
    t, gyro, incl = samples
    pb = play(device, t, gyro, incl, protocol="csv", start=False)
    proc, rec, est = start_cli_stream(device, tmp_path)
    try:
        pb.thread.start()
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        # Python runs pending signal handlers in signal-number order (SIGINT before SIGTERM):
        # give the process a moment to see SIGTERM first, then the burst
        time.sleep(0.1)
        for _ in range(8):
            time.sleep(0.002)
            proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        pb.stop.set()
        proc.kill()
    log = check_complete(proc, rec, est, tmp_path, out, err)
    assert "interrupted (SIGTERM)" in err
    assert len(log.t) > 20
    np.testing.assert_array_equal(log.t, t[:len(log.t)])


def test_cli_stream_burst_of_ctrl_c(device, samples, tmp_path):
    t, gyro, incl = samples
    pb = play(device, t[:200], gyro[:200], incl[:200], protocol="csv", start=False)
    proc, rec, est = start_cli_stream(device, tmp_path)
    out, err = signal_when_read(proc, device, *[signal.SIGINT] * 10, first=lambda: played(pb))
    log = check_complete(proc, rec, est, tmp_path, out, err)
    assert "interrupted (Ctrl-C)" in err
    np.testing.assert_array_equal(log.t, t[:200])


@pytest.mark.parametrize("protocol", ["binary", "csv"])
def test_sigterm_takes_the_samples_already_received(device, samples, tmp_path, protocol):
    """SIGTERM right after the device's last write: the bytes in the port's buffer are
    samples that arrived, and are filtered and recorded too."""
    t, gyro, incl = samples
    n = 400
    source = st.PortSource(str(device.path), 115200, PAPER, protocol=protocol)
    pb = play(device, t[:n], gyro[:n], incl[:n], protocol=protocol, rate_hz=4000, start=False)

    def burst():
        device.wait_for_reader()
        pb.thread.start()
        pb.join(20)
        os.kill(os.getpid(), signal.SIGTERM)  # at once: the last frames are still in the buffer

    threading.Thread(target=burst, daemon=True).start()
    summary = st.run_stream(source, TiltKalman(), [st.RecordSink(tmp_path / "run.csv")], duration_s=20)
    assert summary.interrupted and summary.signum == signal.SIGTERM and "SIGTERM" in summary.line()
    assert summary.stats.samples == n
    np.testing.assert_array_equal(read_log(tmp_path / "run.csv", PAPER).t,
                                  np.round(t[:n] * 1e6) / 1e6 if protocol == "binary" else t[:n])


def test_stop_signals_count_a_burst_and_restore(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    with st.StopSignals() as s:
        signal.raise_signal(signal.SIGTERM)  # not armed: counted only
        assert s.signum == signal.SIGTERM and s.count == 1
        with pytest.raises(st.Stopped):
            s.arm()  # a signal that came during the set-up stops the stream at its start
        s.signum = None
        s.arm()
        signal.raise_signal(signal.SIGHUP)  # recorded, never raised inside whatever runs now
        assert s.requested and s.signum == signal.SIGHUP
        for _ in range(5):
            signal.raise_signal(signal.SIGINT)  # the rest of a burst: counted, nothing raised
        with pytest.raises(st.Stopped):
            s.check()  # the loop's safe point
        s.check()  # once only
        assert s.count == 7 and s.signum == signal.SIGHUP
    assert signal.getsignal(signal.SIGTERM) is before


def test_replay_out_equals_filter(tmp_path):
    log = simulate("dynamic", seed=2)
    cols = log.as_columns()
    cols["incl"][100:110] = np.nan  # missing readings replay as prediction-only steps
    write_csv(tmp_path / "log.csv", cols)
    profile = tmp_path / "robot.toml"
    assert main(["sensors", "paper", "--out", str(profile)]) == 0
    with open(profile, "a") as f:
        f.write("\n[filter]\nq_angle = 0.0005\nr = 0.05\ndrift_T_s = 12.0\ndrift_c1_dps = 1.5\n")
    # a tuning given each time: without one `filter` would tune on the log, which a live stream cannot
    for args in (["--q-angle", "0.001"], ["--profile", str(profile)], ["--timing", "previous", "--r", "0.2"]):
        a, b = tmp_path / "a.csv", tmp_path / "b.csv"
        assert main(["stream", "--replay", str(tmp_path / "log.csv"), "--speed", "0", "--out", str(a),
                     "--no-view", "--no-readout", *args]) == 0
        assert main(["filter", str(tmp_path / "log.csv"), "--out", str(b), *args]) == 0
        assert a.read_bytes() == b.read_bytes(), args


def test_replay_that_stops_at_a_bad_row_leaves_no_partial_output(tmp_path, capsys):
    """Whole or nothing: the bad row is in the second chunk, after rows were written."""
    n = 70000  # more than a chunk (65,536 rows)
    t = np.arange(n) * 0.005
    cols = {"t": t, "gyro": np.sin(t), "incl": np.cos(t)}
    write_csv(tmp_path / "log.csv", cols)
    lines = (tmp_path / "log.csv").read_text().splitlines(keepends=True)
    lines[69000] = lines[69000].replace(",", ",x", 1)
    (tmp_path / "log.csv").write_text("".join(lines))
    est = tmp_path / "est.csv"
    est.write_text("old estimates\n")
    one_line(capsys, main(["stream", "--replay", str(tmp_path / "log.csv"), "--speed", "0", "--out", str(est),
                           "--no-view", "--no-readout", "--q-angle", "0.001"]), "log.csv:69001", "not a number")
    assert est.read_text() == "old estimates\n" and not list(tmp_path.glob("*.part"))
    # the API: the same, and a port's partial recording is kept (live data cannot be had again)
    sink = st.EstimateSink(tmp_path / "api.csv")
    with pytest.raises(st.InputError):
        st.run_stream(st.ReplaySource(str(tmp_path / "log.csv"), PAPER, speed=0, chunk_rows=1000), TiltKalman(),
                      [sink])
    assert sink.written > 0 and not list(tmp_path.glob("*.part")) and not (tmp_path / "api.csv").exists()
    live = st.EstimateSink(tmp_path / "live.csv")
    live.rows.append((0.0, 1.0, 2.0, 3.0, 4.0, 5.0))
    assert live.close(False) == [str(tmp_path / "live.csv.part")]


def test_replay_paces_and_feeds_the_sinks(tmp_path):
    log = simulate("static", seed=1, duration_s=2)
    write_csv(tmp_path / "log.csv", {"t": log.t, "gyro_v": log.gyro_v, "incl_v": log.incl_v})
    seen = []
    source = st.ReplaySource(str(tmp_path / "log.csv"), PAPER, speed=20)
    summary = st.run_stream(source, TiltKalman(), [], on_estimate=lambda s, e: seen.append(s), duration_s=30)
    assert not summary.interrupted and summary.stats.samples == len(log.t) == len(seen)
    written = read_log(tmp_path / "log.csv", PAPER)
    np.testing.assert_array_equal([s.t for s in seen], written.t)
    np.testing.assert_array_equal([s.gyro for s in seen], written.gyro)


def test_clock_unwraps_skips_stale_and_bridges_resets():
    stats, notes = st.StreamStats(), []
    c = st.Clock(False, stats, notes.append)
    wrap = 2 ** 32 / 1e6
    assert c.stamp(wrap - 0.01, wrap, 100.0) == wrap - 0.01
    assert c.stamp(0.01, wrap, 100.02) == pytest.approx(wrap + 0.01)  # the counter wrapped
    assert c.stamp(0.005, wrap, 100.03) is None and stats.stale == 1  # out of order
    t = c.stamp(0.02, wrap, 100.04)
    assert t == pytest.approx(wrap + 0.02)
    t2 = c.stamp(500.0, wrap, 100.06)  # far ahead of the host clock: a reset, bridged
    assert t2 == pytest.approx(t + 0.02) and stats.clock_jumps == 1 and "jumped" in notes[0]
    assert c.stamp(500.01, wrap, 100.07) == pytest.approx(t2 + 0.01)
    c.reanchor = True  # after a reconnect a device that restarted its clock is bridged too
    assert c.stamp(0.001, wrap, 100.5) == pytest.approx(t2 + 0.01 + 0.43) and stats.clock_jumps == 2
    h = st.Clock(True, stats, notes.append)
    assert [h.stamp(None, None, x) for x in (5.0, 5.0, 5.5)] == [0.0, 1e-6, 0.5]


def test_checker_converts_volts_refuses_out_of_range_and_marks_saturation():
    stats, notes = st.StreamStats(), []
    check = st.SampleChecker(PAPER, st.Clock(False, stats, notes.append), stats, notes.append)
    volts = ("gyro_v", "incl_v")
    s = check(Frame(0.0, 2.6, 2.7, volts), 0.0)
    assert s.gyro == float(PAPER.gyro.to_units(2.6)) and s.incl == float(PAPER.inclinometer.to_units(2.7))
    assert s.raw == (2.6, 2.7) and s.columns == volts
    assert check(Frame(0.01, 7.0, 2.5, volts), 0.01) is None and stats.out_of_range == 1 and notes
    assert math.isnan(check(Frame(0.02, 2.5, 5.0, volts), 0.02).incl) and stats.saturated_incl == 1
    assert check(Frame(0.03, 2.5, 2.5, ("gyro", "incl")), 0.03) is None and stats.column_changes == 1


def test_record_of_volts_replays_to_the_same_estimates(device, tmp_path):
    log = simulate("static", seed=3, duration_s=2)
    source = st.PortSource(str(device.path), 115200, PAPER, protocol="binary")
    live = []
    for i in range(len(log.t)):
        device.write(encode_binary(20000 * i, log.gyro_v[i], log.incl_v[i], seq=i, kind=KIND_VOLTS))
    threading.Timer(1.0, _thread.interrupt_main).start()
    st.run_stream(source, TiltKalman(KalmanParams.paper()), [st.RecordSink(tmp_path / "v.csv")],
                  on_estimate=lambda s, e: live.append(e.angle), duration_s=20)
    rec = read_log(tmp_path / "v.csv", PAPER)
    assert len(rec.t) == len(log.t)
    np.testing.assert_array_equal(TiltKalman(KalmanParams.paper()).run(rec.t, rec.gyro, rec.incl).angle, live)


def test_host_time_stamps_for_a_device_without_a_clock(device, tmp_path):
    source = st.PortSource(str(device.path), 115200, PAPER, columns=("gyro", "incl"))
    for k in range(5):  # five bursts of ten lines, 0.1 s apart
        threading.Timer(0.2 + 0.1 * k, device.write, (b"".join(b"1.5,%d\n" % i for i in range(10)),)).start()
    stop = threading.Event()
    threading.Timer(1.2, stop.set).start()
    seen = []
    summary = st.run_stream(source, TiltKalman(), [st.RecordSink(tmp_path / "h.csv")], stop=stop, duration_s=20,
                            on_estimate=lambda s, e: seen.append(s.t))
    assert summary.stats.samples == 50 and summary.stats.encoding == "csv"
    assert seen[0] == 0.0 and np.all(np.diff(seen) > 0) and seen[-1] > 0.3  # the host's clock, from 0
    np.testing.assert_array_equal(read_log(tmp_path / "h.csv", PAPER).t, seen)


# ---------------------------------------------------------------------------- bad input

def one_line(capsys, code, *words):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error" in ln or "Traceback" in ln]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]


def test_port_that_does_not_exist(capsys, tmp_path):
    one_line(capsys, main(["stream", "--port", str(tmp_path / "ttyNONE"), "--no-view"]),
             "no such serial port", "ports found")


def test_port_that_is_busy(capsys, device):
    holder = serial.Serial(str(device.path), exclusive=True)
    try:
        one_line(capsys, main(["stream", "--port", str(device.path), "--no-view"]), "busy", "another program")
    finally:
        holder.close()


def test_not_a_serial_port(capsys, tmp_path):
    (tmp_path / "file").write_text("hello")
    one_line(capsys, main(["stream", "--port", str(tmp_path / "file"), "--no-view"]), "not a serial port")


def test_wrong_baud_rate_garbage(capsys, device):
    junk = bytes(np.random.default_rng(7).integers(0, 256, 3000, dtype=np.uint8)).replace(b"\xa5", b"\x11")
    threading.Timer(0.3, device.write, (junk,)).start()
    one_line(capsys, main(["stream", "--port", str(device.path), "--no-view", "--no-readout", "--duration", "20"]),
             "no sample in", "wrong baud rate", "--baud")


def test_protocol_mismatch(capsys, device):
    frames = b"".join(encode_binary(5000 * i, 1.0, 2.0, seq=i) for i in range(200))
    threading.Timer(0.3, device.write, (frames,)).start()
    one_line(capsys, main(["stream", "--port", str(device.path), "--protocol", "csv", "--no-view",
                           "--no-readout", "--duration", "20"]),
             "binary frames", "--protocol binary")


@pytest.mark.parametrize("args, words", [
    ([], ["--port PORT or --replay LOG"]),
    (["--port", "/dev/null", "--replay", "x.csv"], ["either"]),
    (["--replay", "x.csv", "--record", "y.csv"], ["--record"]),
])
def test_option_mistakes(capsys, args, words):
    one_line(capsys, main(["stream", *args]), *words)
