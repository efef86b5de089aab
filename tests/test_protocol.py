"""The wire protocol: frames round-trip, the parsers resynchronise and count what they skip,
and a stream that cannot be decoded is diagnosed."""

import math
import shutil
import struct
import subprocess
from importlib import resources

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st_

from tiltfusion.errors import ParameterError
from tiltfusion.io.protocol import FRAME_SIZE, KIND_VOLTS, US_WRAP_S, AutoParser, BinaryParser, CsvParser, crc16, csv_checksum, diagnose, encode_binary, encode_csv, make_parser


def frames(n, start=0):
    return b"".join(encode_binary(5000 * i, 0.5 * i, -0.25 * i, seq=i) for i in range(start, start + n))


def test_crc_is_ccitt_false():
    assert crc16(b"123456789") == 0x29B1  # the standard check value


def test_binary_layout_is_the_documented_one():
    f = encode_binary(123456, 1.5, float("nan"), seq=7, kind=KIND_VOLTS)
    assert len(f) == FRAME_SIZE and f[:2] == b"\xa5\x5a"
    kind, seq, t_us, g, i = struct.unpack_from("<BBIff", f, 2)
    assert (kind, seq, t_us, g) == (KIND_VOLTS, 7, 123456, 1.5) and math.isnan(i)
    assert struct.unpack_from("<H", f, 16)[0] == crc16(f[2:16])


def test_binary_round_trip_in_pieces():
    data = frames(50)
    p = BinaryParser()
    out = []
    for k in range(0, len(data), 7):  # bytes arrive in arbitrary pieces
        out += p.feed(data[k:k + 7])
    assert [f.t_s for f in out] == [5000 * i / 1e6 for i in range(50)]
    assert [f.gyro for f in out] == [0.5 * i for i in range(50)]
    assert out[0].columns == ("gyro", "incl") and out[0].wrap_s == US_WRAP_S
    assert (p.stats.frames, p.stats.garbled, p.stats.dropped) == (50, 0, 0)


def test_binary_frame_ending_in_a_sync_byte():
    f = next(f for i in range(5000) if (f := encode_binary(i, 1.0, 2.0, seq=i))[-1] == 0xA5)
    p = BinaryParser()
    for piece in (f[:1], f[1:], f[:1], f[1:]):  # as pyserial's read(1) + read(in_waiting) deliver them
        p.feed(piece)
    assert (p.stats.frames, p.stats.garbled) == (2, 0)


def test_binary_resyncs_after_garbage_and_counts():
    good = frames(3)
    bad = bytearray(encode_binary(1, 1.0, 2.0, seq=3))
    bad[9] ^= 0x10  # a flipped bit in the payload
    junk = b"\x00\xa5\x13\xa5\x5a\xff" + bytes(range(40))
    stream = good + junk + bytes(bad) + frames(2, start=4)[:FRAME_SIZE + 5]
    p = BinaryParser()
    out = p.feed(stream)
    out += p.feed(frames(2, start=4)[FRAME_SIZE + 5:])
    assert [f.gyro for f in out] == [0.0, 0.5, 1.0, 2.0, 2.5]
    assert p.stats.garbled == 1  # one run of junk, including the bad frame
    assert p.stats.dropped == 1  # seq 3 never arrived intact
    assert p.stats.bytes_skipped == len(junk) + FRAME_SIZE


def test_binary_nan_incl_is_no_reading_and_nan_gyro_is_garbled():
    p = BinaryParser()
    out = p.feed(encode_binary(0, 1.0, float("nan"), seq=0) + encode_binary(5, float("nan"), 1.0, seq=1))
    assert len(out) == 1 and math.isnan(out[0].incl)
    assert p.stats.garbled == 1


def test_csv_lines_header_comments_and_garbage():
    p = CsvParser()
    text = (b"# firmware 1.2 booting\r\n"
            b"t,gyro_v,incl\r\n"
            b"0.00,2.5,0.1\r\n"
            b"0.01,2.6,\n"          # empty incl: no reading
            b"0.0\xff2,2.6,1\n"       # non-text
            b"0.03,abc,1\n"         # not a number
            b"0.04,2.5\n"           # a field short
            b"0.05,2.4,nan\n")
    out = []
    for k in range(0, len(text), 5):
        out += p.feed(text[k:k + 5])
    assert [(f.t_s, f.gyro) for f in out] == [(0.0, 2.5), (0.01, 2.6), (0.05, 2.4)]
    assert out[0].columns == ("gyro_v", "incl") and out[0].incl == 0.1
    assert math.isnan(out[1].incl) and math.isnan(out[2].incl)
    assert p.stats.garbled == 1  # three bad lines in a row: one place out of step
    assert p.stats.comments == 2 and p.stats.frames == 3


def test_csv_without_time_and_extra_columns():
    p = CsvParser(columns=("gyro", "incl"))
    out = p.feed(b"1.5,2.5\ngyro,incl,temp\n1.0,2.0,25.5\n")
    assert [(f.t_s, f.gyro, f.incl) for f in out] == [(None, 1.5, 2.5), (None, 1.0, 2.0)]


def test_csv_junk_without_newline_is_bounded():
    p = CsvParser()
    p.feed(b"x" * 5000)
    assert p.stats.garbled == 1 and len(p._buf) == 0
    assert [f.gyro for f in p.feed(b"\n0.1,1,2\n")] == [1.0]


def test_csv_encoder_round_trip():
    line = encode_csv((0.1, -3.25, float("nan")))
    assert line == b"0.1,-3.25,\n"
    (f,) = CsvParser().feed(line)
    assert (f.t_s, f.gyro) == (0.1, -3.25) and math.isnan(f.incl)


def test_csv_checksum_is_nmea_xor():
    assert csv_checksum("GPGLL,5300.97914,N,00259.98174,E,125926,A") == 0x28  # an NMEA sentence's
    line = encode_csv((0.04, 1.31, -0.29), checksum=True)
    assert line == b"0.04,1.31,-0.29*%02X\n" % csv_checksum(b"0.04,1.31,-0.29")
    (f,) = CsvParser().feed(line.replace(b"*", b"*").lower())  # hex digits in either case
    assert (f.t_s, f.gyro, f.incl) == (0.04, 1.31, -0.29)


def cut(line):
    """A line that lost its last 4 characters and its newline (a UART overrun), then got a newline
    from the next line; what is left still parses."""
    return line[:-5] + b"\n"


def test_csv_lines_cut_short_are_taken_without_a_checksum_and_caught_with_one():
    lines = [encode_csv((0.01 * i, 1.25 + i, -0.3125 - i)) for i in range(4)]
    plain = CsvParser().feed(lines[0] + cut(lines[1]) + lines[2])
    assert [f.incl for f in plain] == [-0.3125, -1.0, -2.3125]  # the cut line reads a wrong value: undetectable
    lines = [encode_csv((0.01 * i, 1.25 + i, -0.3125 - i), checksum=True) for i in range(5)]
    flipped = lines[3].replace(b"3.3125", b"3.3135")  # one wrong digit, its checksum kept
    p = CsvParser()
    out = p.feed(b"t,gyro,incl\n" + lines[0] + cut(lines[1]) + lines[2] + flipped + lines[4] + b"#x\n")
    assert [f.t_s for f in out] == [0.0, 0.02, 0.04]
    assert p.stats.garbled == 2 and p.stats.comments == 2 and p.stats.frames == 3
    # auto: the first checksum turns them on; before it, plain lines are taken
    p = CsvParser()
    assert len(p.feed(b"0.0,1,2\n" + lines[1] + b"0.03,1,2\n")) == 2 and p.stats.garbled == 1
    assert "without its checksum" in p.stats.example
    # required: from the first line
    p = make_parser("csv", checksum="required")
    assert p.feed(b"t,gyro,incl\n0.0,1,2\n" + lines[1]) == CsvParser().feed(lines[1])
    assert p.stats.garbled == 1
    p = make_parser("auto", checksum="required")
    assert len(p.feed(b"0.0,1,2\n" + lines[1])) == 1
    for bad in (b"0.0,1,2*\n", b"0.0,1,2*4\n", b"0.0,1,2*ZZ\n", b"0.0,1,2*123\n"):
        p = CsvParser()
        assert p.feed(bad) == [] and p.stats.garbled == 1, bad
    with pytest.raises(ParameterError, match="checksum"):
        CsvParser(checksum="sometimes")


def test_auto_picks_the_encoding_that_decodes():
    a = AutoParser()
    assert len(a.feed(b"\x00\x01" + frames(3))) == 3 and a.chosen.name == "binary"
    c = AutoParser()
    assert len(c.feed(b"boot\n0.1,1,2\n")) == 1 and c.chosen.name == "csv"
    assert c.stats.garbled == 1


def test_reset_counts_a_partial_frame():
    p = BinaryParser()
    p.feed(frames(1) + frames(1, start=1)[:9])
    p.reset()
    assert p.stats.garbled == 1
    assert len(p.feed(frames(2, start=2))) == 2


def test_bad_columns_and_protocol():
    with pytest.raises(ParameterError, match="gyro"):
        CsvParser(columns=("t", "x", "incl"))
    with pytest.raises(ParameterError, match="protocol"):
        make_parser("morse")


@pytest.mark.parametrize("protocol, data, words", [
    ("auto", b"", ["no data"]),
    ("auto", bytes(np.random.default_rng(3).integers(0, 256, 400, dtype=np.uint8)).replace(b"\xa5", b"\x00"),
     ["wrong baud rate", "--baud 115200"]),
    ("csv", frames(10), ["binary frames", "--protocol binary"]),
    ("binary", b"0.1;1;2\n" * 30, ["text lines", "--protocol csv"]),
    ("csv", b"angle=1.0 rate=2.0\n" * 30, ["text lines", "header line", "--columns"]),
    ("binary", b"\xa5\x5a" + b"\x00" * 40, ["checksum", "export-c"]),
])
def test_diagnose_says_what_was_seen_and_what_to_try(protocol, data, words):
    p = make_parser(protocol)
    assert p.feed(data) == []
    from tiltfusion.cli import FLAGS
    from tiltfusion.errors import as_flags

    msg = as_flags(diagnose(p.stats, protocol), FLAGS)  # as the command line shows it
    for w in words:
        assert w in msg, msg


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_c_encoder_csv_checksum_is_read_by_the_parser(tmp_path):
    """The exported firmware's tf_csv_finish (tf_frame.c) writes lines the host checks."""
    src = resources.files("tiltfusion.export").joinpath("templates")
    for name in ("tf_frame.h", "tf_frame.c"):
        (tmp_path / name).write_bytes(src.joinpath(name).read_bytes())
    (tmp_path / "main.c").write_text('''
#include <stdio.h>
#include "tf_frame.h"
int main(void) {
    char line[40];
    int i;
    for (i = 0; i < 50; i++) {
        int n = snprintf(line, sizeof line, "%.3f,%.4f,%.4f", 0.005 * i, 1.5 - 0.1 * i, -0.25 * i);
        if (tf_csv_finish(line, (unsigned)n, sizeof line) != (unsigned)n + 4) return 1;
        fputs(line, stdout);
    }
    return tf_csv_finish(line, 36, sizeof line) != 0;  /* does not fit */
}
''')
    exe = tmp_path / "enc"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Werror", "-o", str(exe), str(tmp_path / "main.c"),
                    str(tmp_path / "tf_frame.c")], check=True)
    data = subprocess.run([str(exe)], capture_output=True, check=True).stdout
    p = make_parser("csv", checksum="required")
    out = p.feed(data)
    assert [f.gyro for f in out] == [round(1.5 - 0.1 * i, 4) for i in range(50)] and p.stats.garbled == 0
    assert data.splitlines()[1] == b"0.005,1.4000,-0.2500*%02X" % csv_checksum(b"0.005,1.4000,-0.2500")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(values=st_.lists(st_.tuples(st_.floats(-1e3, 1e3), st_.floats(-90, 90)), min_size=1, max_size=12),
       damage=st_.lists(st_.tuples(st_.integers(0, 11), st_.integers(0, 40), st_.sampled_from(["drop", "swap", "cut"]),
                                   st_.integers(32, 126)), max_size=12),
       mode=st_.sampled_from(["required", "auto"]))
def test_csv_checksums_let_no_damaged_line_through(values, damage, mode):
    """Any lost or changed character, anywhere in a checksummed line (its newline included),
    or a line cut short: no frame that was not sent comes out, and every line untouched by
    damage does."""
    lines = [bytearray(encode_csv((0.01 * k, g, i), checksum=True)) for k, (g, i) in enumerate(values)]
    hit = set()
    for k, pos, how, ch in damage:
        if k >= len(lines) or k in hit:  # one change a line: an XOR lets two cancel
            continue
        line = lines[k]
        pos %= len(line)
        if how == "cut":  # the tail lost, the newline kept: cut short
            if pos >= len(line) - 1:
                continue
            del line[pos:-1]
        elif how == "drop":
            del line[pos]
        elif line[pos] != ch:
            line[pos] = ch
        else:
            continue
        hit.add(k)
        if pos == len(line) - (0 if how == "drop" else 1):  # the newline went: this line ran into the next
            hit.add(k + 1)
    p = make_parser("csv", checksum=mode)
    # "auto" needs one good line first to turn the checks on
    head = encode_csv((-1.0, 0.0, 0.0), checksum=True) if mode == "auto" else b""
    out = p.feed(head + b"".join(bytes(x) for x in lines) + b"\n")[1 if mode == "auto" else 0:]
    sent = {(0.01 * k, g, i) for k, (g, i) in enumerate(values)}
    got = [(f.t_s, f.gyro, f.incl) for f in out]
    assert set(got) <= sent
    assert {(0.01 * k, g, i) for k, (g, i) in enumerate(values) if k not in hit} <= set(got)
