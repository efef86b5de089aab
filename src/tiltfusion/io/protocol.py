"""The wire protocol between a robot's microcontroller and ``tiltfusion stream``.

Two encodings, documented in ``docs/stream.md``; the parsers resynchronise after
garbage and count what they skip, so a garbled or partial frame is never fatal.

CSV lines (text, one sample a line, ``\\n`` or ``\\r\\n``):

    t,gyro,incl            header line, optional; any of the log's column names
    0.020,1.25,-0.31       t [s], gyro [deg/s], incl [deg] (empty or nan: no reading)
    0.040,1.31,-0.29*0F    the same with the optional checksum (NMEA style, below)
    # boot v1.2            a comment (counted, ignored)

  The checksum ``*HH`` is the XOR of the line's characters before the ``*``, as two hex
  digits. A plain CSV line has no integrity check: a line cut short that still parses
  (``0.040,1.31,-0.2`` after lost bytes) is taken as it is. With checksums, a line whose
  checksum does not fit is garbled; and once a line with one has arrived (``checksum=
  "auto"``), or from the start (``"required"``), a sample line without one (cut short)
  is garbled too.

  Columns are those of the log format (``t``; ``gyro`` or ``gyro_v``; ``incl`` or
  ``incl_v``; others carried along as ``extra``, below). Without a header the columns are the parser's
  ``columns`` (default ``t,gyro,incl``); a header line may come at any time (a device
  that reboots prints it again). Without a ``t`` column the host stamps the samples.

Binary frame, 18 bytes, little-endian:

    offset size  field
    0      2     sync bytes 0xA5 0x5A
    2      1     kind: 1 = gyro [deg/s], incl [deg]; 2 = gyro_v [V], incl_v [V]
    3      1     seq, a frame counter mod 256 (gaps are counted as dropped frames)
    4      4     t_us, device time [us], uint32 (wraps after 71.6 min; unwrapped)
    8      4     gyro, float32
    12     4     incl, float32 (NaN: no reading)
    16     2     CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 2..15

6-axis IMUs (docs/stream.md): CSV lines whose header names ``gx, gy, gz, ax, ay, az``
(deg/s, m/s^2; ``t`` optional), or only what one axis filter reads (``t,gy,ax,az``: the
others read 0, and ``ImuFrame.columns`` names those sent), as the exported MPU-6050 sketches print them, and the
34-byte binary frame of kind 3:

    0      2     sync bytes 0xA5 0x5A
    2      1     kind = 3
    3      1     seq
    4      4     t_us, uint32
    8      12    gx, gy, gz [deg/s], float32
    20     12    ax, ay, az [m/s^2], float32 (NaN: no reading)
    32     2     CRC-16/CCITT-FALSE of bytes 2..31

Both decode to :class:`ImuFrame`.

Robots with wheel encoders (docs/stream.md): CSV lines whose header names an encoder column,
``wheel`` [rad] or ``x`` [m], beside the pitch rate (``gyro`` or ``gy``) and the tilt sensor
(``ax, az`` [m/s^2] or ``incl`` [deg]) -- the columns of a robot log (:mod:`.robot_logs`),
e.g. ``t,gy,ax,az,wheel`` -- decode to :class:`RobotFrame`, every column by name; and the
26-byte binary frame of kind 4 (encoder ``wheel``) or 5 (``x``):

    0      2     sync bytes 0xA5 0x5A
    2      1     kind = 4 (wheel [rad]) or 5 (x [m])
    3      1     seq
    4      4     t_us, uint32
    8      4     gyro, the pitch rate [deg/s], float32
    12     8     ax, az [m/s^2], float32 (NaN: no reading)
    20     4     the encoder, float32 (an AVR has no 64-bit double; its 24-bit mantissa
                 holds one count of a 1920-count wheel to 50,000 rad, 2 km on a 4 cm wheel)
    24     2     CRC-16/CCITT-FALSE of bytes 2..23

Columns a layout does not use (a sketch's own pitch, a PWM duty) are carried along as
``extra`` (numbers; anything else is nan), so that a recording keeps them.

The exported C firmware (``tiltfusion export-c``) has an encoder for it (``tf_frame.h``).
"""

from __future__ import annotations

import math

from tiltfusion.errors import ParameterError, setting
from tiltfusion.io.imu_logs import is_imu_columns
from tiltfusion.io.robot_logs import ENCODER_COLUMNS, GYRO_COLUMNS
from .frames import (_CRC, _BODY, _GYRO_NAMES, _IMU_BODY, _INCL_NAMES, _KIND_COLUMNS, _ROBOT_BODY, CHECKSUMS,  # noqa: F401
                     FRAME_SIZE, IMU_COLUMNS, IMU_FRAME_SIZE, KIND_IMU, KIND_ROBOT, KIND_UNITS, KIND_VOLTS,
                     MAX_LINE_BYTES, PROTOCOLS, ROBOT_FRAME_SIZE, SYNC, US_WRAP_S, Frame, ImuFrame, ParserStats,
                     RobotFrame, _Parser, crc16, csv_checksum, encode_binary, encode_binary_imu,
                     encode_binary_robot, encode_csv)

__all__ = ["Frame", "ParserStats", "Parser", "CsvParser", "BinaryParser", "AutoParser", "make_parser",
           "encode_binary", "encode_csv", "diagnose", "FRAME_SIZE", "KIND_UNITS", "KIND_VOLTS", "csv_checksum",
           "CHECKSUMS", "ImuFrame", "encode_binary_imu", "IMU_FRAME_SIZE", "KIND_IMU", "IMU_COLUMNS",
           "RobotFrame", "encode_binary_robot", "ROBOT_FRAME_SIZE", "KIND_ROBOT"]


class CsvParser(_Parser):
    """CSV lines; ``columns`` are assumed until the device sends a header line."""

    name = "csv"

    def __init__(self, columns: tuple[str, ...] = ("t", "gyro", "incl"), checksum: str = "auto") -> None:
        super().__init__()
        if checksum not in CHECKSUMS:
            raise ParameterError(f"unknown checksum mode {checksum!r} (known: {', '.join(CHECKSUMS)})")
        self._set_columns(tuple(columns), adopt=False)
        self._need_checksum = checksum == "required"  # "auto": from the first line that has one

    def _set_columns(self, columns: tuple[str, ...], adopt: bool) -> bool:
        """Take a header's columns; False (``adopt``) or an error if the filters can use none."""
        if len(set(columns)) != len(columns):
            if adopt:
                return False
            raise ParameterError(f"columns {','.join(columns)!r} name a column twice")
        ti = columns.index("t") if "t" in columns else -1
        used: tuple[str, ...]
        robot = imu = None
        if any(c in columns for c in ENCODER_COLUMNS):  # a robot with wheel encoders: every column by name
            gyro = next((c for c in GYRO_COLUMNS if c in columns), None)
            tilt = ("ax", "az") if "ax" in columns and "az" in columns else ("incl",) if "incl" in columns else None
            if gyro is None or tilt is None:
                if adopt:
                    return False
                raise ParameterError(f"columns {','.join(columns)!r} have an encoder column: they need gyro or gy, "
                                     f"and ax, az or incl")
            robot = [j for j in range(len(columns)) if j != ti]
            names = [columns[j] for j in robot]
            enc = next(c for c in ENCODER_COLUMNS if c in columns)
            self._must = [names.index(gyro), names.index(enc)]  # finite in every sample
            self._need = [names.index(c) for c in (gyro, *tilt, enc)]  # numbers (or empty) in every sample
            used = tuple(names)
            need = (gyro, *tilt, enc)
        elif is_imu_columns(columns):  # a 6-axis device, or the subset one axis filter reads
            imu = [columns.index(c) if c in columns else -1 for c in IMU_COLUMNS]
            used = need = tuple(c for c in IMU_COLUMNS if c in columns)
        else:
            gyro = next((c for c in _GYRO_NAMES if c in columns), None)
            incl = next((c for c in _INCL_NAMES if c in columns), None)
            if gyro is None or incl is None:
                if adopt:
                    return False
                raise ParameterError(f"columns {','.join(columns)!r} need gyro or gyro_v, and incl or incl_v")
            self._names = (gyro, incl)
            self._gi, self._ii = columns.index(gyro), columns.index(incl)
            used = need = (gyro, incl)
        self.columns = columns
        self._robot, self._imu, self._ti = robot, imu, ti
        self._robot_names = used if robot is not None else ()
        self._imu_names = used if imu is not None else ()
        # the columns no layout uses, carried along (a recording keeps them)
        self._xi = [j for j, c in enumerate(columns) if j != ti and c not in used]
        self._extra_names = tuple(columns[j] for j in self._xi)
        # a line needs the fields up to the last one used; missing extras at its end are nan
        self._n = max([ti] + [j for j, c in enumerate(columns) if c in need]) + 1
        return True

    def _extras(self, fields: list[str]) -> tuple[float, ...]:
        out = []
        for j in self._xi:
            try:
                out.append(float(fields[j]) if j < len(fields) else math.nan)
            except ValueError:
                out.append(math.nan)
        return tuple(out)

    def _parse(self) -> list[Frame]:
        out: list[Frame] = []
        buf = self._buf
        start = 0
        while True:
            end = buf.find(b"\n", start)
            if end < 0:
                break
            line = bytes(buf[start:end])
            start = end + 1
            if len(line) > MAX_LINE_BYTES:
                self._skip(len(line) + 1, f"a line of {len(line)} bytes")
                continue
            frame = self._line(line)
            if frame is not None:
                out.append(frame)
        del buf[:start]
        if len(buf) > MAX_LINE_BYTES:  # no newline in sight: junk; keep looking for one
            self._skip(len(buf), f"{len(buf)} bytes without a line end")
            buf.clear()
        return out

    def _line(self, raw: bytes) -> Frame | None:
        st = self.stats
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            self._skip(len(raw) + 1, f"non-text bytes {raw[:24]!r}")
            return None
        if not text:
            return None
        if text[0] == "#":
            st.comments += 1
            return None
        star = text.rfind("*")
        if star >= 0:
            digits = text[star + 1:]
            if len(digits) != 2 or not all(c in "0123456789abcdefABCDEF" for c in digits) or \
                    int(digits, 16) != csv_checksum(text[:star]):
                self._skip(len(raw) + 1, f"a line with a bad checksum {text[:60]!r}")
                return None
            text = text[:star]
            self._need_checksum = True  # the device sends them: a line without one was cut short
        fields = text.split(",")
        if len(fields) >= self._n and (star >= 0 or not self._need_checksum):
            frame = self._sample(fields)
            if frame is not None:
                st.frames += 1
                self._skipping = False
                return frame
        names = tuple(f.strip() for f in fields)
        if all(n.isidentifier() for n in names) and self._set_columns(names, adopt=True):
            st.comments += 1  # a header: the columns of the lines that follow
            self._skipping = False
            return None
        what = "a line without its checksum (cut short?)" if self._need_checksum and star < 0 else "the line"
        self._skip(len(raw) + 1, f"{what} {text[:60]!r}")
        return None


    def _sample(self, fields: list[str]):
        """The frame of a line's fields in the current layout, or None (not a sample)."""
        def num(j):
            return float(fields[j]) if fields[j].strip() else math.nan

        try:
            t = float(fields[self._ti]) if self._ti >= 0 else None
            if t is not None and not math.isfinite(t):
                return None
            if self._robot is not None:
                v = [math.nan] * len(self._robot)
                for k, j in enumerate(self._robot):
                    try:
                        v[k] = num(j) if j < len(fields) else math.nan
                    except ValueError:
                        if k in self._need:
                            raise
                if any(math.isinf(v[k]) for k in self._need) or not all(math.isfinite(v[k]) for k in self._must):
                    return None
                return RobotFrame(t, tuple(v), self._robot_names)
            if self._imu is not None:
                v = [num(j) if j >= 0 else 0.0 for j in self._imu]  # a column not sent reads 0, as in a log
                if all(math.isfinite(x) for x in v[:3]) and not any(math.isinf(x) for x in v[3:]):
                    return ImuFrame(t, tuple(v[:3]), tuple(v[3:]), self._imu_names, None, self._extra_names,
                                    self._extras(fields))
                return None
            g = float(fields[self._gi])
            i = num(self._ii)
        except ValueError:
            return None
        if math.isfinite(g) and not math.isinf(i):
            return Frame(t, g, i, self._names, None, self._extra_names, self._extras(fields))
        return None


class BinaryParser(_Parser):
    """Binary frames; after junk or a bad checksum it looks for the next sync bytes."""

    name = "binary"

    def __init__(self) -> None:
        super().__init__()
        self._seq: int | None = None

    def reset(self) -> None:
        super().reset()
        self._seq = None

    def _parse(self) -> list[Frame]:
        out: list[Frame] = []
        buf = self._buf
        pos = 0
        n = len(buf)
        while True:
            k = buf.find(SYNC, pos)
            if k < 0:
                keep = 1 if n > pos and buf[-1] == SYNC[0] else 0  # half a sync at the end
                if n - keep > pos:
                    self._skip(n - keep - pos, f"bytes without sync {bytes(buf[pos:pos + 16]).hex(' ')}")
                pos = n - keep
                break
            if k > pos:
                self._skip(k - pos, f"bytes without sync {bytes(buf[pos:min(k, pos + 16)]).hex(' ')}")
            if n - k < 3:  # the kind is not here yet
                pos = k
                break
            size = IMU_FRAME_SIZE if buf[k + 2] == KIND_IMU else ROBOT_FRAME_SIZE if buf[k + 2] in KIND_ROBOT \
                else FRAME_SIZE
            if n - k < max(FRAME_SIZE, size):
                pos = k
                break
            if size != FRAME_SIZE:
                frame = (self._imu_frame if size == IMU_FRAME_SIZE else self._robot_frame)(buf, k)
                if frame is None:
                    pos = k + 1
                    continue
                pos = k + size
                if frame is not True:
                    out.append(frame)
                continue
            body = bytes(buf[k + 2:k + 16])
            kind, seq, t_us, g, i = _BODY.unpack(body)
            if _CRC.unpack_from(buf, k + 16)[0] != crc16(body) or kind not in _KIND_COLUMNS:
                what = "a frame with a bad checksum" if kind in _KIND_COLUMNS else f"a frame of unknown kind {kind}"
                self._skip(1, what)
                pos = k + 1
                continue
            pos = k + FRAME_SIZE
            st = self.stats
            if self._seq is not None:
                st.dropped += (seq - self._seq - 1) & 0xFF
            self._seq = seq
            if not math.isfinite(g) or math.isinf(i):
                self._skip(FRAME_SIZE, "a frame with a non-finite gyro reading")
                continue
            st.frames += 1
            self._skipping = False
            out.append(Frame(t_us / 1e6, g, i, _KIND_COLUMNS[kind], US_WRAP_S))
        del buf[:pos]
        return out


    def _count_seq(self, seq: int) -> None:
        if self._seq is not None:
            self.stats.dropped += (seq - self._seq - 1) & 0xFF
        self._seq = seq

    def _imu_frame(self, buf: bytearray, k: int):
        """The 6-axis frame at ``k``: an ImuFrame, None for a bad checksum (skip a byte),
        True for a frame with a non-finite gyro (skipped whole)."""
        body = bytes(buf[k + 2:k + IMU_FRAME_SIZE - 2])
        if _CRC.unpack_from(buf, k + IMU_FRAME_SIZE - 2)[0] != crc16(body):
            self._skip(1, "a frame with a bad checksum")
            return None
        _, seq, t_us, *v = _IMU_BODY.unpack(body)
        self._count_seq(seq)
        if not all(math.isfinite(x) for x in v[:3]) or any(math.isinf(x) for x in v[3:]):
            self._skip(IMU_FRAME_SIZE, "a frame with a non-finite gyro reading")
            return True
        self.stats.frames += 1
        self._skipping = False
        return ImuFrame(t_us / 1e6, tuple(v[:3]), tuple(v[3:]), IMU_COLUMNS, US_WRAP_S)


    def _robot_frame(self, buf: bytearray, k: int):
        """The robot frame at ``k``, as :meth:`_imu_frame` returns."""
        body = bytes(buf[k + 2:k + ROBOT_FRAME_SIZE - 2])
        if _CRC.unpack_from(buf, k + ROBOT_FRAME_SIZE - 2)[0] != crc16(body):
            self._skip(1, "a frame with a bad checksum")
            return None
        kind, seq, t_us, g, ax, az, enc = _ROBOT_BODY.unpack(body)
        self._count_seq(seq)
        if not (math.isfinite(g) and math.isfinite(enc)) or math.isinf(ax) or math.isinf(az):
            self._skip(ROBOT_FRAME_SIZE, "a frame with a non-finite gyro or encoder reading")
            return True
        self.stats.frames += 1
        self._skipping = False
        return RobotFrame(t_us / 1e6, (g, ax, az, enc), ("gyro", "ax", "az", KIND_ROBOT[kind]), US_WRAP_S)


class AutoParser:
    """Tries both encodings on the same bytes and keeps the first that decodes a frame
    (text never contains the binary sync byte 0xA5, so the choice is safe)."""

    name = "auto"

    def __init__(self, columns: tuple[str, ...] = ("t", "gyro", "incl"), checksum: str = "auto") -> None:
        self._candidates: list[_Parser] = [CsvParser(columns, checksum), BinaryParser()]
        self.chosen: _Parser | None = None

    def feed(self, data: bytes) -> list[Frame]:
        if self.chosen is not None:
            return self.chosen.feed(data)
        for p in self._candidates:
            frames = p.feed(data)
            if frames:
                self.chosen = p
                return frames
        return []

    @property
    def stats(self) -> ParserStats:
        """The chosen parser's, or before a choice the candidate that skipped least."""
        if self.chosen is not None:
            return self.chosen.stats
        return min(self._candidates, key=lambda p: p.stats.bytes_skipped).stats

    def reset(self) -> None:
        for p in self._candidates:
            p.reset()


Parser = CsvParser | BinaryParser | AutoParser


def make_parser(protocol: str, columns: tuple[str, ...] = ("t", "gyro", "incl"), checksum: str = "auto") -> Parser:
    """A parser for ``protocol``: ``auto``, ``csv`` or ``binary``; ``checksum``: the CSV
    lines' (``auto`` or ``required``; binary frames always carry one)."""
    if protocol == "csv":
        return CsvParser(columns, checksum)
    if protocol == "binary":
        return BinaryParser()
    if protocol == "auto":
        return AutoParser(columns, checksum)
    raise ParameterError(f"unknown protocol {protocol!r} (known: {', '.join(PROTOCOLS)})")


def diagnose(stats: ParserStats, protocol: str, columns: tuple[str, ...] = ("t", "gyro", "incl")) -> str:
    """Say what the bytes received look like and what to try, for a stream in which no
    frame could be decoded."""
    head = stats.head
    if not head:
        return ("no data received: check that the firmware is running and sends samples, "
                "and that this is its port")
    shown = head[:24]
    printable = sum(32 <= b < 127 or b in (9, 10, 13) for b in head) / len(head)
    if SYNC in head:
        if protocol == "csv":
            return (f"binary frames (sync bytes a5 5a in {shown.hex(' ')}) but {setting('protocol', 'csv')}: "
                    f"try {setting('protocol', 'binary')} or auto")
        return (f"binary frames whose checksum or kind is wrong ({stats.example or shown.hex(' ')}): "
                f"the firmware's frame layout differs from docs/stream.md (re-export it with "
                f"tiltfusion export-c), or the baud rate is wrong")
    if printable > 0.9 and (b"\n" in head or len(head) < 64):
        text = head.decode("ascii", "replace").strip().splitlines()[0][:60] if head.strip() else ""
        if protocol == "binary":
            return (f"text lines (e.g. {text!r}) but {setting('protocol', 'binary')}: try {setting('protocol', 'csv')} "
                    f"or auto")
        return (f"text lines that are not samples with columns {','.join(columns)} (e.g. {text!r}): "
                f"the firmware must print numbers separated by commas; send a header line naming the "
                f"columns, or give {setting('columns')} in the firmware's order")
    return (f"unreadable bytes ({shown.hex(' ')}): most likely a wrong baud rate; use the firmware's "
            f"Serial.begin() rate, e.g. {setting('baud', 115200)} (common: 9600, 57600, 115200, 230400, 460800)")
