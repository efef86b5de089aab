"""Fuzzing the wire protocol's decoders (tiltfusion.io.protocol): any bytes, in any chunks.

Properties: feeding never raises; every frame decoded is usable (finite gyro and time
stamp, incl finite or nan); valid frames come back as they were sent, however the bytes
are split; the binary parser decodes the same frames whatever the chunking."""

from __future__ import annotations

import math
import struct

from hypothesis import given
from hypothesis import strategies as st

from tiltfusion.io.protocol import (AutoParser, BinaryParser, CsvParser, FRAME_SIZE, ImuFrame, RobotFrame, encode_binary,
                                    encode_binary_robot, encode_csv, make_parser)

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
any_f32 = st.floats(width=32)


def chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    """``data`` split at the positions ``cuts`` (taken mod its length)."""
    if not data:
        return [data]
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


def feed_all(parser, parts: list[bytes]):
    frames = []
    for p in parts:
        frames += parser.feed(p)
    return frames


def usable(frame) -> bool:
    if frame.t_s is not None and not math.isfinite(frame.t_s):
        return False
    if isinstance(frame, RobotFrame):  # the pitch rate and the encoder finite, the tilt sensor finite or nan
        v = dict(zip(frame.columns, frame.values))
        g = v.get("gyro", v.get("gy"))
        enc = v.get("wheel", v.get("x"))
        tilt = [v[c] for c in ("ax", "az", "incl") if c in v]
        return g is not None and enc is not None and math.isfinite(g) and math.isfinite(enc) and tilt \
            and not any(math.isinf(x) for x in tilt)
    if isinstance(frame, ImuFrame):
        return all(math.isfinite(x) for x in frame.gyro) and not any(math.isinf(x) for x in frame.acc)
    return math.isfinite(frame.gyro) and not math.isinf(frame.incl)


@given(st.binary(max_size=600), st.lists(st.integers(0, 10_000), max_size=8),
       st.sampled_from(["auto", "csv", "binary"]))
def test_any_bytes_in_any_chunks_decode_without_error(data, cuts, protocol):
    parser = make_parser(protocol)
    frames = feed_all(parser, chunks(data, cuts))
    assert all(usable(f) for f in frames)
    s = parser.stats
    assert s.bytes_in == len(data) or protocol == "auto"
    assert 0 <= s.bytes_skipped <= len(data) and s.frames >= 0 and s.garbled >= 0


# bytes that look like the protocol: sync bytes, frames, CSV lines and junk mixed
piece = st.one_of(
    st.just(b"\xa5\x5a"), st.binary(max_size=20),
    st.builds(lambda t, g, i, s: encode_binary(t, g, i, s), st.integers(0, 2 ** 32 - 1), any_f32, any_f32,
              st.integers(0, 255)),
    st.builds(lambda v: encode_csv(v), st.tuples(st.floats(), st.floats(), st.floats())),
    st.sampled_from([b"t,gyro,incl\n", b"# comment\n", b"\r\n", b"gyro_v,incl_v\n", b",,\n", b"1,2\n",
                     b"t,gy,ax,az,wheel,pwm\n", b"t,gyro,incl,x\n", b"1,2,,,4\n", b"1,2,3,inf,5,x\n"]),
    st.builds(lambda t, v, s, e: encode_binary_robot(t, *v, seq=s, encoder=e), st.integers(0, 2 ** 32 - 1),
              st.tuples(any_f32, any_f32, any_f32, any_f32), st.integers(0, 255), st.sampled_from(["wheel", "x"])),
)


@given(st.lists(piece, max_size=30), st.lists(st.integers(0, 10_000), max_size=10))
def test_protocol_like_garbage_decodes_without_error(pieces, cuts):
    data = b"".join(pieces)
    for parser in (CsvParser(), BinaryParser(), AutoParser()):
        assert all(usable(f) for f in feed_all(parser, chunks(data, cuts)))


@given(st.lists(piece, max_size=30), st.lists(st.integers(0, 10_000), max_size=10))
def test_binary_frames_do_not_depend_on_the_chunking(pieces, cuts):
    data = b"".join(pieces)
    whole = BinaryParser().feed(data)
    split = feed_all(BinaryParser(), chunks(data, cuts))
    assert [tuple(map(repr, f)) for f in split] == [tuple(map(repr, f)) for f in whole]


@given(st.lists(st.tuples(st.integers(0, 2 ** 32 - 1), f32, st.one_of(f32, st.just(math.nan))), max_size=20),
       st.lists(st.integers(0, 10_000), max_size=10))
def test_valid_binary_frames_come_back_in_any_chunks(samples, cuts):
    data = b"".join(encode_binary(t, g, i, seq=k) for k, (t, g, i) in enumerate(samples))
    assert len(data) == FRAME_SIZE * len(samples)
    frames = feed_all(BinaryParser(), chunks(data, cuts))
    assert len(frames) == len(samples)
    for f, (t, g, i) in zip(frames, samples):
        assert f.t_s == t / 1e6 and f.gyro == g
        assert f.incl == i or (math.isnan(i) and math.isnan(f.incl))


finite = st.floats(allow_nan=False, allow_infinity=False)


@given(st.lists(st.tuples(finite, finite, st.one_of(finite, st.just(math.nan))), max_size=20),
       st.lists(st.integers(0, 10_000), max_size=10))
def test_valid_csv_lines_come_back_in_any_chunks(samples, cuts):
    data = b"".join(encode_csv(s) for s in samples)
    frames = feed_all(CsvParser(), chunks(data, cuts))
    assert len(frames) == len(samples)
    for f, (t, g, i) in zip(frames, samples):
        assert (f.t_s, f.gyro) == (t, g)
        assert f.incl == i or (math.isnan(i) and math.isnan(f.incl))


def test_a_frame_with_one_flipped_bit_is_never_decoded():
    frame = encode_binary(123456, 1.5, -0.25, seq=7)
    for bit in range(8 * 2, 8 * FRAME_SIZE):  # every bit after the sync bytes
        bad = bytearray(frame)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert BinaryParser().feed(bytes(bad)) == [], bit
    assert struct.unpack("<f", frame[8:12])[0] == 1.5
