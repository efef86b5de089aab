"""The wire protocol's frames (the layouts are in :mod:`tiltfusion.io.protocol`'s doc and
docs/stream.md): the decoded sample types, the binary frames' constants and encoders, the CSV
line encoder and checksum, and the parsers' common base (what they count, a partial frame
kept between reads).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from typing import NamedTuple



SYNC = b"\xa5\x5a"
FRAME_SIZE = 18
KIND_UNITS = 1
KIND_VOLTS = 2
_BODY = struct.Struct("<BBIff")  # kind, seq, t_us, gyro, incl
_CRC = struct.Struct("<H")
_KIND_COLUMNS = {KIND_UNITS: ("gyro", "incl"), KIND_VOLTS: ("gyro_v", "incl_v")}
US_WRAP_S = 2 ** 32 / 1e6  # the binary frame's clock wraps after this many seconds
MAX_LINE_BYTES = 256  # a longer "line" is garbage (a wrong baud rate, binary data)
PROTOCOLS = ("auto", "csv", "binary")
CHECKSUMS = ("auto", "required")  # CSV checksums: checked when sent (then required), or always required

KIND_IMU = 3
IMU_FRAME_SIZE = 34
_IMU_BODY = struct.Struct("<BBI6f")  # kind, seq, t_us, gx, gy, gz, ax, ay, az
IMU_COLUMNS = ("gx", "gy", "gz", "ax", "ay", "az")

#: robot frames: kind -> the encoder column
KIND_ROBOT = {4: "wheel", 5: "x"}
ROBOT_FRAME_SIZE = 26
_ROBOT_BODY = struct.Struct("<BBIffff")  # kind, seq, t_us, gyro, ax, az, encoder

_GYRO_NAMES = ("gyro", "gyro_v")
_INCL_NAMES = ("incl", "incl_v")


class Frame(NamedTuple):
    """One decoded sample, as the device sent it.

    t_s:      device time stamp [s], or None (the host stamps it)
    gyro:     gyro reading, in the unit of ``columns[0]`` (deg/s for ``gyro``, V for ``gyro_v``)
    incl:     inclinometer reading, unit of ``columns[1]``; nan = no reading
    columns:  the log column names of gyro and incl
    wrap_s:   period after which ``t_s`` wraps to 0 (binary frames), or None
    """

    t_s: float | None
    gyro: float
    incl: float
    columns: tuple[str, str]
    wrap_s: float | None = None
    extra_columns: tuple[str, ...] = ()
    extra: tuple[float, ...] = ()


class ImuFrame(NamedTuple):
    """One decoded 6-axis sample: t_s [s] or None, gyro (gx, gy, gz) [deg/s], acc (ax, ay,
    az) [m/s^2] (nan: no reading), columns the IMU_COLUMNS the device sent (one axis
    filter's subset: the others read 0), wrap_s and the extra columns as :class:`Frame`'s."""

    t_s: float | None
    gyro: tuple[float, float, float]
    acc: tuple[float, float, float]
    columns: tuple[str, ...] = IMU_COLUMNS
    wrap_s: float | None = None
    extra_columns: tuple[str, ...] = ()
    extra: tuple[float, ...] = ()


class RobotFrame(NamedTuple):
    """One decoded sample of a robot with wheel encoders: every column the device sent but
    ``t``, by name (``columns``) and value (``values``; nan: empty or not a number in a
    column the filter does not need). The pitch rate and the encoder are finite."""

    t_s: float | None
    values: tuple[float, ...]
    columns: tuple[str, ...]
    wrap_s: float | None = None


@dataclass
class ParserStats:
    """What a parser has seen. ``garbled`` counts the places where data had to be skipped
    (a bad line, a run of junk bytes, a frame with a bad checksum), ``dropped`` the frames
    missing from the binary frame counter."""

    bytes_in: int = 0
    frames: int = 0
    garbled: int = 0
    comments: int = 0
    dropped: int = 0
    bytes_skipped: int = 0
    head: bytes = b""  # the first bytes received, for diagnosing a mismatch
    example: str = ""  # the first garbled item, for diagnosing a mismatch


_HEAD_BYTES = 96


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_binary(t_us: int, gyro: float, incl: float, seq: int = 0, kind: int = KIND_UNITS) -> bytes:
    """One binary frame (see the module doc); ``t_us`` is taken mod 2**32."""
    body = _BODY.pack(kind, seq & 0xFF, t_us & 0xFFFFFFFF, gyro, incl)
    return SYNC + body + _CRC.pack(crc16(body))


def encode_binary_imu(t_us: int, gyro, acc, seq: int = 0) -> bytes:
    """One 6-axis binary frame (kind 3; see the module doc)."""
    body = _IMU_BODY.pack(KIND_IMU, seq & 0xFF, t_us & 0xFFFFFFFF, *gyro, *acc)
    return SYNC + body + _CRC.pack(crc16(body))


def encode_binary_robot(t_us: int, gyro: float, ax: float, az: float, enc: float, seq: int = 0,
                        encoder: str = "wheel") -> bytes:
    """One robot frame (kind 4: ``encoder`` "wheel" [rad], kind 5: "x" [m]; module doc)."""
    kind = next(k for k, c in KIND_ROBOT.items() if c == encoder)
    body = _ROBOT_BODY.pack(kind, seq & 0xFF, t_us & 0xFFFFFFFF, gyro, ax, az, enc)
    return SYNC + body + _CRC.pack(crc16(body))


def csv_checksum(text: str | bytes) -> int:
    """The CSV line checksum: the XOR of its bytes (those before the ``*``)."""
    x = 0
    for b in text.encode("ascii") if isinstance(text, str) else text:
        x ^= b
    return x


def encode_csv(values: tuple[float, ...], checksum: bool = False) -> bytes:
    """One CSV line; nan is written as an empty field; ``checksum`` appends ``*HH``."""
    text = ",".join("" if v != v else repr(float(v)) for v in values)
    return (text + (f"*{csv_checksum(text):02X}" if checksum else "") + "\n").encode()


class _Parser:
    """Bytes in, frames out; keeps a partial frame between calls."""

    name = ""

    def __init__(self) -> None:
        self.stats = ParserStats()
        self._buf = bytearray()
        self._skipping = False

    def feed(self, data: bytes) -> list[Frame]:
        st = self.stats
        st.bytes_in += len(data)
        if len(st.head) < _HEAD_BYTES:
            st.head += data[:_HEAD_BYTES - len(st.head)]
        self._buf += data
        return self._parse()

    def reset(self) -> None:
        """Forget a partial frame (after a reconnect); it counts as garbled."""
        if self._buf:
            self._skip(len(self._buf), "a partial frame before a disconnect")
            self._buf.clear()
        self._skipping = False

    def _skip(self, n: int, what: str) -> None:
        st = self.stats
        st.bytes_skipped += n
        if not self._skipping:
            st.garbled += 1
            self._skipping = True
            if not st.example:
                st.example = what

    def _parse(self) -> list[Frame]:  # pragma: no cover
        raise NotImplementedError


