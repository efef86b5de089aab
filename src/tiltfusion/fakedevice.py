"""A simulated microcontroller on a pseudo-terminal, for tests, benchmarks and demos
without hardware (POSIX only).

:class:`FakeDevice` opens a pty pair and points a symlink (``path``) at its slave end, as
udev's ``/dev/serial/by-id/...`` links point at a USB serial device: ``tiltfusion stream
--port PATH`` reads it with pyserial like a real port. ``disconnect()`` closes the pair
(a reader gets an I/O error, as when a cable is pulled) and ``reconnect()`` makes a new
pair behind the same link. :func:`play` sends a log's samples at a fixed rate in a
thread, with garbled frames and a disconnect where asked, and returns exactly what a
reader can have received intact.
"""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .protocol import KIND_UNITS, encode_binary, encode_csv

__all__ = ["FakeDevice", "Playback", "play", "encode_sample"]


class FakeDevice:
    """The device end of a pty pair behind the symlink ``path``."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.master = self.slave = -1
        self.reconnect()

    def reconnect(self) -> None:
        """(Re)appear: a new pty pair behind ``path``."""
        self.close()
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line editing, before any reader configures it
        tmp = self.path.with_name(self.path.name + ".new")
        tmp.unlink(missing_ok=True)
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.path)

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def pending(self) -> int:
        """Bytes written but not yet read by the reader."""
        return struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0]

    def drain(self, timeout_s: float = 1.0, quiet_s: float = 0.02) -> bool:
        """Wait until the reader has taken everything written (at most ``timeout_s``).
        Written bytes reach the reader's queue through a kernel buffer a moment later, so
        the queue must stay empty for ``quiet_s`` (best effort under heavy load)."""
        end = time.monotonic() + timeout_s
        empty_since = None
        while time.monotonic() < end:
            now = time.monotonic()
            if self.pending():
                empty_since = None
            elif empty_since is None:
                empty_since = now
            elif now - empty_since >= quiet_s:
                return True
            time.sleep(0.002)
        return False

    def wait_for_reader(self, timeout_s: float = 2.0, settle_s: float = 0.05) -> bool:
        """Wait until a reader has opened the port (pyserial's exclusive lock is held), and
        ``settle_s`` more for it to flush its input, as pyserial does on opening; like an
        Arduino that starts sending when the host opens its port."""
        end = time.monotonic() + timeout_s
        fd = os.open(os.ttyname(self.slave), os.O_RDWR | os.O_NOCTTY)
        try:
            while time.monotonic() < end:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    time.sleep(settle_s)
                    return True
                fcntl.flock(fd, fcntl.LOCK_UN)
                time.sleep(0.005)
            return False
        finally:
            os.close(fd)

    def disconnect(self) -> None:
        """Vanish, as a pulled cable: the pair is closed and the link removed."""
        self.close()
        self.path.unlink(missing_ok=True)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1


def encode_sample(protocol: str, i: int, t_s: float, gyro: float, incl: float, checksum: bool = False) -> bytes:
    """Sample ``i`` as the device sends it: a binary frame (time in whole microseconds)
    or a CSV line ``t,gyro,incl`` (with ``checksum``: ending in ``*HH``)."""
    if protocol == "binary":
        return encode_binary(round(t_s * 1e6), gyro, incl, seq=i, kind=KIND_UNITS)
    return encode_csv((t_s, gyro, incl), checksum=checksum)


@dataclass
class Playback:
    """What :func:`play` sent. ``sent`` holds the indices of the samples that went out
    intact while connected (what a reader can have received); ``thread`` runs it."""

    sent: list[int] = field(default_factory=list)
    garbled: int = 0
    disconnects: int = 0
    thread: threading.Thread | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    write_times: dict[int, float] = field(default_factory=dict)

    def join(self, timeout_s: float = 30.0) -> None:
        if self.thread is not None:
            self.thread.join(timeout_s)


def play(device: FakeDevice, t, gyro, incl, rate_hz: float = 200.0, protocol: str = "binary",
         garble_at: tuple[int, ...] = (), disconnect_at: int | None = None, gap_s: float = 0.3,
         seed: int = 0, start: bool = True, record_times: bool = False, checksum: bool = False,
         cut_at: tuple[int, ...] = ()) -> Playback:
    """Send sample ``i`` of (t, gyro, incl) every 1/rate_hz s from a thread. Before each
    index in ``garble_at`` junk goes out (random bytes, a frame with a bad checksum, half a
    line); before ``disconnect_at`` half a frame goes out, then the device vanishes for
    ``gap_s`` and comes back (the samples due meanwhile are lost). Values go out as the
    protocol carries them (float32 in binary frames). CSV lines end in a checksum with
    ``checksum``; the samples in ``cut_at`` go out cut short (their last 4 characters
    lost, as in a UART overrun: a line that still parses, to a wrong value) and are not
    counted as sent."""
    rng = np.random.default_rng(seed)
    pb = Playback()
    if protocol == "binary":  # what the frame carries: float32 values
        gyro = np.asarray(gyro, dtype=np.float32).astype(float)
        incl = np.asarray(incl, dtype=np.float32).astype(float)

    def junk(kind: int) -> bytes:
        good = encode_sample(protocol, 0, 0.0, 1.0, 2.0, checksum)
        if kind == 0:  # noise; a line of it in csv, so that it spoils no good line
            noise = bytes(rng.integers(0, 256, 23, dtype=np.uint8)).replace(b"\n", b"")
            return noise + (b"\n" if protocol == "csv" else b"")
        if kind == 1:
            bad = bytearray(good)
            bad[-3] ^= 0x40  # a flipped bit: the checksum (binary) or a digit (csv) no longer fits
            return bytes(bad) if protocol == "binary" else b"1.0,2.0,x3\n"
        return good[: len(good) // 2] + (b"\n" if protocol == "csv" else b"")

    def run() -> None:
        period = 1.0 / rate_hz
        t0 = time.perf_counter()
        n = len(t)
        for i in range(n):
            if pb.stop.is_set():
                return
            due = t0 + i * period
            while (now := time.perf_counter()) < due:
                time.sleep(min(due - now, 0.002))
            if i == disconnect_at:
                device.write(junk(2)[:7])  # half a frame, then the cable is pulled
                pb.garbled += 1
                device.drain()
                device.disconnect()
                pb.disconnects += 1
                time.sleep(gap_s)
                device.reconnect()
                device.wait_for_reader()  # the device's clock ran on: the samples due meanwhile are lost
                continue
            if disconnect_at is not None and i > disconnect_at and time.perf_counter() - due > period:
                continue  # lost while disconnected
            if i in garble_at:
                device.write(junk(len(pb.sent) % 3))
                pb.garbled += 1
            frame = encode_sample(protocol, i, float(t[i]), float(gyro[i]), float(incl[i]), checksum)
            if i in cut_at:
                device.write(frame[:-5] + b"\n")
                pb.garbled += 1
                continue
            if record_times:
                pb.write_times[i] = time.perf_counter()
            device.write(frame)
            pb.sent.append(i)

    pb.thread = threading.Thread(target=run, name="fake-device", daemon=True)
    if start:
        pb.thread.start()
    return pb
