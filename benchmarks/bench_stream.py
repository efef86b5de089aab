"""Latency of the live path: from a frame's arrival on the serial port to its estimate.

A simulated microcontroller (tiltfusion.fakedevice) writes one frame every 5 ms (200 Hz)
into a pseudo-terminal; `tiltfusion stream`'s path reads it with pyserial, decodes,
checks, stamps and filters it, and hands it to the recorder, the estimate writer and the
live view. Measured per sample, with time.perf_counter:

    pty transfer     the device's write -> pyserial's read returning it   (the baseline:
                     also measured alone, by a bare pyserial read loop, in the same run)
    arrival->estimate  read returning -> TiltKalman.update's estimate   (what the live path adds)
    arrival->sinks   read returning -> recorder, writer and live view have it
    write->estimate  end to end

    python benchmarks/bench_stream.py [--n 2000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import serial

from tiltfusion import TiltKalman, get_profile, simulate
from tiltfusion import stream as st
from tiltfusion.fakedevice import FakeDevice, encode_sample, play
from tiltfusion.liveview import LiveView

RATE_HZ = 200.0


def baseline(dev: FakeDevice, n: int, protocol: str) -> np.ndarray:
    """A bare pyserial loop reading the same frames: write -> read latency [s]."""
    ser = serial.Serial(str(dev.path), 115200, timeout=0.05, exclusive=True)
    size = len(encode_sample("binary", 0, 0.0, 0.0, 0.0))
    lat = []

    def reader():
        pending = 0
        while len(lat) < n:
            data = ser.read(1)
            if data:
                data += ser.read(ser.in_waiting)
            now = time.perf_counter()
            if protocol == "csv":  # a frame is complete at its line end
                lat.extend([now] * data.count(b"\n"))
            else:
                pending += len(data)
                lat.extend([now] * (pending // size))
                pending %= size

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    writes = []
    for i in range(n):
        frame = encode_sample(protocol, i, i / RATE_HZ, 1.0, 2.0)
        writes.append(time.perf_counter())
        dev.write(frame)
        time.sleep(1 / RATE_HZ)
    th.join(10)
    ser.close()
    return np.array(lat[:n]) - np.array(writes[: len(lat)])


def live(dev: FakeDevice, n: int, protocol: str, folder: Path) -> dict[str, np.ndarray]:
    log = simulate("balance", seed=0)
    t = np.arange(n) / RATE_HZ
    source = st.PortSource(str(dev.path), 115200, get_profile("paper"), protocol=protocol)
    arrival, estimate, after_sinks = {}, {}, {}

    class LastSink:  # runs after the other sinks
        def add(self, s, e):
            after_sinks[round(s.t * RATE_HZ)] = time.perf_counter()

        def tick(self, stats):
            pass

        def close(self, complete, keep_partial=True):
            return []

    def on_estimate(s, e):
        i = round(s.t * RATE_HZ)
        estimate[i] = time.perf_counter()
        arrival[i] = source.last_read_s

    sinks = [st.RecordSink(folder / "run.csv"), st.EstimateSink(folder / "est.csv"), LiveView(port=0), LastSink()]
    pb = play(dev, t, log.gyro[:n], log.incl[:n], rate_hz=RATE_HZ, protocol=protocol, record_times=True)
    stop = threading.Event()
    threading.Thread(target=lambda: (pb.join(60), dev.drain(), time.sleep(0.2), stop.set()), daemon=True).start()
    st.run_stream(source, TiltKalman(), sinks, stop=stop, on_estimate=on_estimate, duration_s=120)
    idx = sorted(set(estimate) & set(pb.write_times))
    w = np.array([pb.write_times[i] for i in idx])
    a = np.array([arrival[i] for i in idx])
    e = np.array([estimate[i] for i in idx])
    k = np.array([after_sinks[i] for i in idx])
    return {"pty transfer": a - w, "arrival->estimate": e - a, "arrival->sinks": k - a, "write->estimate": e - w}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="frames per protocol (at 200 Hz: n/200 s)")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for protocol in ("binary", "csv"):
            dev = FakeDevice(folder / f"tty-{protocol}")
            try:
                rows.append((protocol, "baseline: bare pyserial read loop, write->read", baseline(dev, args.n, protocol)))
                for name, v in live(dev, args.n, protocol, folder).items():
                    rows.append((protocol, name, v))
            finally:
                dev.close()
    print(f"live path latency, {args.n} frames per protocol at {RATE_HZ:g} Hz, "
          f"{platform.python_implementation()} {platform.python_version()}, {platform.machine()}")
    print(f"{'protocol':8s}  {'what':48s} {'median':>9s} {'p99':>9s} {'max':>9s}  (microseconds)")
    out = []
    for protocol, name, v in rows:
        us = np.asarray(v) * 1e6
        med, p99, mx = np.median(us), np.percentile(us, 99), us.max()
        print(f"{protocol:8s}  {name:48s} {med:9.1f} {p99:9.1f} {mx:9.1f}")
        out.append({"protocol": protocol, "what": name, "n": int(len(us)), "median_us": med, "p99_us": p99, "max_us": mx})
    worst = max(r["p99_us"] for r in out if r["what"] == "arrival->estimate")
    verdict = "pass" if worst < 1000 else "MISS"
    print(f"target: the live path adds < 1000 us from arrival to estimate: p99 {worst:.1f} us: {verdict}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": out, "target_us": 1000, "verdict": verdict}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
