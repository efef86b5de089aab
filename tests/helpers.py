"""Helpers several test files (and benchmarks/bench_identify_height.py) share: one place each."""

from __future__ import annotations

import numpy as np


class SensorRecorder:
    """A `simulate_balance` estimator that balances on the true state and records, per step,
    what the IMU and encoders gave: gy [deg/s], ax, az [m/s^2], wheel [rad], the true tilt [deg]."""

    name = "recorder"

    def reset(self):
        self.rows = []

    def step(self, s, dt, truth):
        self.rows.append((s.gy, s.ax, s.az, s.wheel_rad, truth[0]))
        return truth


def recorded_balance(scenario: str, imu, seed: int, robot: str = "small"):
    """The closed-loop run of ``scenario`` (LQR on the true state) with ``imu``, and its
    sensors' rows (n, 5): gy, ax, az, wheel, true tilt (:class:`SensorRecorder`)."""
    from tiltfusion.sim.robot import simulate_balance

    rec = SensorRecorder()
    run = simulate_balance(scenario, rec, "lqr", robot, imu, seed=seed)
    return run, np.array(rec.rows)


def send_in_pieces(dev, items, every: int = 20, pause_s: float = 0.01) -> None:
    """Write ``items`` (bytes) to a FakeDevice ``every`` at a time with a pause between, so
    that frames and lines arrive split across reads."""
    import time

    for k in range(0, len(items), every):
        dev.write(b"".join(items[k:k + every]))
        time.sleep(pause_s)


def interrupt_when_sent(dev, extra_s: float = 0.3) -> None:
    """Ctrl-C the main thread once the device's bytes have been read (and ``extra_s`` more)."""
    import _thread
    import threading
    import time

    def go():
        dev.drain(5)
        time.sleep(extra_s)
        _thread.interrupt_main()
    threading.Thread(target=go, daemon=True).start()


def send_then_interrupt(dev, items, every: int = 20, pause_s: float = 0.01, timeout_s: float = 20) -> None:
    """In a thread: wait for a reader on ``dev``, send ``items`` in pieces, then Ctrl-C the
    main thread once they are read (a live stream's run, ended as a user ends it)."""
    import threading

    def send():
        assert dev.wait_for_reader(timeout_s=timeout_s)
        send_in_pieces(dev, items, every, pause_s)
        interrupt_when_sent(dev)
    threading.Thread(target=send, daemon=True).start()


def signal_when_read(proc, dev, *signals, first=None, settle_s: float = 0.3, timeout_s: float = 20):
    """``first()`` (the device's sending), then once ``dev``'s bytes have been read (and
    ``settle_s`` more) send the process ``proc`` the ``signals`` in turn: its (stdout, stderr).
    It is killed whatever happens (a test that fails leaves no stream running)."""
    import time

    try:
        if first is not None:
            first()
        dev.drain(5)
        time.sleep(settle_s)
        for sig in signals:
            proc.send_signal(sig)
        return proc.communicate(timeout=timeout_s)
    finally:
        proc.kill()


def assert_close(a, b, what: str, tol: float = 1e-9) -> None:
    """``a`` equals the reference ``b`` to ``tol`` relative (absolute below 1), nan where ``b`` is."""
    a, b = np.asarray(a), np.asarray(b)
    assert np.array_equal(np.isnan(a), np.isnan(b)), what
    ok = ~np.isnan(a)
    err = np.max(np.abs(a[ok] - b[ok]) / np.maximum(1.0, np.abs(b[ok])))
    assert err < tol, f"{what}: {err:.3g}"
