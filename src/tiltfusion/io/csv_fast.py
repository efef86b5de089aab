"""The CSV reader under every log: whole or refused, with the file, row and column named.

A log is read in blocks of whole lines; polars parses each block (the fast path) and numpy
checks it. Only a block polars cannot take as it is (text in a number field, quotes, blank
lines, a line with more or fewer fields than the header, bad bytes) goes through the
line-by-line reader, which finds the defect's exact line or reads what is fine there (blank
lines, quoted numbers, spaces, extra fields). Blocks are re-cut into chunks of ``chunk_rows``
rows, so memory stays bounded however long the log is.

The fast path takes a block only if every line has exactly the header's number of fields.
polars refuses a line with more fields than its schema when every column is read, and reads a
short (or blank) line's missing fields as nulls: a block without nulls is whole as it is;
with some (also empty fields), the block's total of delimiters (one count) settles it.
When some columns are not read, polars ignores the fields beyond the last one it reads, so a
short line and a long one would add up to the right total: the delimiters are then counted
per line (numpy, one more pass over the block, paid only by such logs).
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import re
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from tiltfusion.errors import InputError
from tiltfusion.io.log_format import DELIMITERS, LogFormat

__all__ = ["CsvLog", "RawChunk", "open_csv", "data_rows", "fields_per_line_ok"]


@contextlib.contextmanager
def open_csv(path: str | os.PathLike, expected: str):
    """Open a CSV log and read its header line (stripped names) with Python's csv module;
    ``expected`` names the columns for the message about an empty file. Yields
    ``(reader, header)``. (The line-by-line reader; logs are read by :class:`CsvLog`.)"""
    file = str(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(file, "no such file") from None
    except IsADirectoryError:
        raise InputError(file, "is a directory, not a log file") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InputError(file, f"empty file: expected a header line with {expected}") from None
        except (csv.Error, UnicodeDecodeError) as e:
            raise InputError(file, f"not a CSV text file ({e})", row=1) from None
        yield reader, header


def data_rows(reader, file: str, ncols: int) -> Iterator[tuple[int, list[str]]]:
    """(file line, fields) of each data row after the header: blank lines are skipped, an
    unreadable line or one with fewer fields than the header is refused."""
    line = reader.line_num
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except (csv.Error, UnicodeDecodeError) as e:
            raise InputError(file, f"unreadable line ({e})", row=line + 1) from None
        line = reader.line_num
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        if len(row) < ncols:
            raise InputError(file, f"has {len(row)} field(s), the header has {ncols}", row=line)
        yield line, row


@dataclass
class RawChunk:
    """Rows of named float columns as read, before any check of their values: ``lines``
    holds each row's file line; ``error`` is a defect found right after these rows (the
    caller checks the rows' values first, so the first defect of the file is the one told)."""

    lines: np.ndarray
    values: dict[str, np.ndarray]
    error: InputError | None = None

    def __len__(self) -> int:
        return len(self.lines)


_WS_RUN = re.compile(rb"[ \t]+")
_WS_EDGE = re.compile(rb"(?m)^ | (?=\r?$)")
_BOM = b"\xef\xbb\xbf"


def _not_utf8(file: str, e: UnicodeDecodeError, line: int) -> InputError:
    byte = e.object[e.start:e.start + 1].hex() if isinstance(e.object, bytes) else "?"
    return InputError(file, f"byte 0x{byte} is not UTF-8 text (save the log as UTF-8)", row=line)


class CsvLog:
    """An open log file: its header (as tiltfusion names, after the format's mapping), its
    delimiter, and :meth:`chunks` of named float columns (module doc: the fast path and
    the line-by-line path). Use as a context manager."""

    def __init__(self, path: str | os.PathLike, fmt: LogFormat | None = None, expected: str = "t, gyro, incl"):
        self.file = file = str(path)
        self.fmt = fmt = fmt or LogFormat()
        try:
            self._fh = open(path, "rb")
        except FileNotFoundError:
            raise InputError(file, "no such file") from None
        except IsADirectoryError:
            raise InputError(file, "is a directory, not a log file") from None
        try:
            self._read_header(expected)
        except BaseException:
            self._fh.close()
            raise

    def __enter__(self) -> "CsvLog":
        return self

    def __exit__(self, *exc) -> None:
        self._fh.close()

    def _read_header(self, expected: str) -> None:
        file, fmt, fh = self.file, self.fmt, self._fh
        first = fh.readline()
        if first.startswith(_BOM):
            first = first[len(_BOM):]
        while fmt.header and first and not first.strip():  # leading blank lines before the header
            first = fh.readline()
        if not first.strip():
            raise InputError(file, f"empty file: expected a header line with {expected}" if fmt.header
                             else f"empty file: expected rows of {', '.join(fmt.names)}")
        try:
            text = first.decode("utf-8").rstrip("\r\n")
        except UnicodeDecodeError as e:
            raise _not_utf8(file, e, 1) from None
        sep = fmt.delimiter
        if sep is None:  # the more frequent of , and ; on line 1, else tabs alone, else runs of blanks
            counts = {d: text.count(d) for d in (",", ";")}
            best = max(counts, key=counts.get)
            body = text.strip()
            sep = best if counts[best] else "\t" if "\t" in body and " " not in body else \
                " " if (" " in body or "\t" in body) else ","
        self.delimiter = sep
        fields = self._split(text)
        self.ncols = len(fields)
        if fmt.header:
            raw = [h.strip() for h in fields]
            self.first_line = 2
        else:
            if len(fmt.names) > self.ncols:
                raise InputError(file, f"{len(fmt.names)} column names given ({', '.join(fmt.names)}) but line 1 has "
                                 f"{self.ncols} field(s) with delimiter {DELIMITERS[sep]}", row=1)
            raw = list(fmt.names) + [""] * (self.ncols - len(fmt.names))
            self.first_line = 1
            fh.seek(0)
            if fh.read(3) != _BOM:
                fh.seek(0)
        for j, h in enumerate(raw):
            if h and h in raw[:j]:
                raise InputError(file, f"column name '{h}' appears twice (columns {raw.index(h) + 1} and {j + 1}): "
                                 f"rename one, so it is clear which is meant", row=1)
        names = list(raw)
        for name, hdr in fmt.columns:
            if hdr not in raw:
                raise InputError(file, f"missing column '{hdr}' (given for '{name}'); the header has "
                                 f"{', '.join(repr(h) for h in raw if h) or 'nothing'}", row=1)
            for k, n in enumerate(names):  # a column already named like a mapped one steps aside
                if n == name and raw[k] != hdr:
                    names[k] = ""
            names[raw.index(hdr)] = name
        self.header = names
        self.pos = fh.tell()

    def _split(self, text: str) -> list[str]:
        if self.delimiter == " ":
            return text.split()
        return next(csv.reader([text], delimiter=self.delimiter), [])

    def index(self, name: str) -> int:
        return self.header.index(name)

    def chunks(self, wanted: list[str], required: set[str], chunk_rows: int = 65536) -> Iterator[RawChunk]:
        """Chunks of exactly ``chunk_rows`` rows (the last may be shorter) of the columns
        ``wanted`` (names in :attr:`header`) as float64; ``required`` columns may not be
        empty or nan (the others read nan there)."""
        idx = [self.index(n) for n in wanted]
        # blocks of a few chunks, 16 MB at most: memory stays bounded (peak RSS measured), and
        # each polars call parses enough (4 MB blocks cost ~10 % more time per row)
        block_bytes = int(min(16 << 20, max(1 << 16, 256 * chunk_rows)))
        pending: list[RawChunk] = []
        count = 0
        line = self.first_line
        fh = self._fh
        while True:
            block = fh.read(block_bytes)
            if block and not block.endswith(b"\n"):
                block += fh.readline()
            if not block:
                break
            raw, nlines = self._parse_block(block, line, wanted, idx, required)
            line += nlines
            self.pos = fh.tell()
            pending.append(raw)
            count += len(raw)
            while count >= chunk_rows or (raw.error is not None and pending):
                out, pending, count = _take(pending, chunk_rows, wanted)
                yield out
                if out.error is not None:
                    return
        while pending:
            out, pending, count = _take(pending, chunk_rows, wanted)
            if len(out) or out.error is not None:
                yield out

    def _parse_block(self, block: bytes, line: int, wanted, idx, required) -> tuple[RawChunk, int]:
        """The rows of a block of whole lines, and its number of lines."""
        vals = self._parse_fast(block, wanted, idx)
        if vals is not None:
            # a finite sum: every value finite (one pass); else the exact checks (nan allowed where not required)
            ok = all(np.isfinite(v.sum()) for v in vals.values()) or \
                all(not np.isnan(vals[n]).any() for n in wanted if n in required) and \
                all(not np.isinf(v).any() for v in vals.values())
            if ok:  # one row per line (a blank line would be a row of nulls, refused above)
                n = len(vals[wanted[0]])
                return RawChunk(np.arange(line, line + n), vals), n
        return self._parse_slow(block, line, wanted, idx, required), block.count(b"\n")

    def _parse_fast(self, block: bytes, wanted, idx) -> dict[str, np.ndarray] | None:
        import polars as pl

        if not wanted or b'"' in block or b"\r" in block[:4096] and b"\r\n" not in block[:4096]:
            return None
        sep = self.delimiter
        if sep == " ":
            block = _WS_EDGE.sub(b"", _WS_RUN.sub(b" ", block))
        schema = {f"c{j}": (pl.Float64 if j in idx else pl.String) for j in range(self.ncols)}
        try:
            df = pl.read_csv(block, has_header=False, separator=sep, columns=sorted(set(idx)), schema=schema,
                             quote_char=None)
        except Exception:  # anything polars cannot take as it is: the line-by-line path tells what
            return None
        every = len(set(idx)) == self.ncols  # polars refused any long line: the total settles it (module doc)
        # a short or blank line reads as nulls: without any, every line had all its fields (no count needed)
        if every and df.null_count().sum_horizontal()[0] and block.count(sep.encode()) != df.height * (self.ncols - 1) or \
                not every and not fields_per_line_ok(block, sep.encode(), self.ncols):  # a short, long or blank line
            return None
        return {n: df.get_column(f"c{j}").to_numpy().astype(np.float64, copy=False) for n, j in zip(wanted, idx)}

    def _parse_slow(self, block: bytes, line: int, wanted, idx, required) -> RawChunk:
        file = self.file
        error = None
        try:
            text = block.decode("utf-8")
        except UnicodeDecodeError as e:
            good = block[:e.start]
            bad_line = line + good.count(b"\n")
            error = _not_utf8(file, e, bad_line)
            text = good[:good.rfind(b"\n") + 1].decode("utf-8")
        rows: list[list[float]] = []
        lines: list[int] = []
        allow = [n not in required for n in wanted]
        try:
            for k, fields in enumerate(self._rows(text)):
                ln = line + k
                if fields is None:
                    continue
                if len(fields) < self.ncols:
                    raise InputError(file, f"has {len(fields)} field(s), the header has {self.ncols}"
                                     if self.fmt.header else f"has {len(fields)} field(s), line {self.first_line} "
                                     f"has {self.ncols}", row=ln)
                rows.append([_number(fields[j], file, ln, n, a) for n, j, a in zip(wanted, idx, allow)])
                lines.append(ln)
        except InputError as e:
            error = e
        arr = np.array(rows, dtype=float).reshape(len(rows), len(wanted))
        return RawChunk(np.array(lines, dtype=np.int64), {n: arr[:, k].copy() for k, n in enumerate(wanted)}, error)

    def _rows(self, text: str) -> Iterator[list[str] | None]:
        """The fields of each physical line of ``text`` (None for a blank line)."""
        for ln in text.splitlines() if self.delimiter == " " else _csv_lines(text, self.delimiter):
            if isinstance(ln, str):
                ln = ln.split()
            yield ln if ln and not (len(ln) == 1 and not ln[0].strip()) else None


def fields_per_line_ok(block: bytes, sep: bytes, ncols: int) -> bool:
    """Whether every line of ``block`` (whole lines; the last may lack its newline) has
    exactly ``ncols`` fields: ``ncols - 1`` delimiters ``sep`` (one byte, no quoting)."""
    b = np.frombuffer(block, np.uint8)
    ends = np.flatnonzero(b == 10)
    if block and not block.endswith(b"\n"):
        ends = np.append(ends, len(block))
    per_line = np.diff(np.searchsorted(np.flatnonzero(b == sep[0]), ends), prepend=0)
    return bool((per_line == ncols - 1).all())


def _csv_lines(text: str, sep: str) -> Iterator[list[str]]:
    """Python's csv reader over ``text``, one item per physical line (a quoted field that
    spans lines yields None for the lines it swallowed, so line numbers stay right)."""
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=sep)
    seen = 0
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as e:
            raise InputError(None, f"unreadable line ({e})") from None
        for _ in range(reader.line_num - seen - 1):
            yield []
        seen = reader.line_num
        yield row


def _take(pending: list[RawChunk], n: int, wanted) -> tuple[RawChunk, list[RawChunk], int]:
    """The first ``n`` rows of ``pending`` as one chunk (with the error of the part that
    ends it), and the rest."""
    out_lines, out_vals, got, error = [], {k: [] for k in wanted}, 0, None
    rest = list(pending)
    while rest and got < n:
        c = rest[0]
        need = n - got
        if len(c) <= need:
            rest.pop(0)
            out_lines.append(c.lines)
            for k in wanted:
                out_vals[k].append(c.values[k])
            got += len(c)
            if c.error is not None:
                error = c.error
                rest = []
                break
        else:
            out_lines.append(c.lines[:need])
            for k in wanted:
                out_vals[k].append(c.values[k][:need])
            rest[0] = RawChunk(c.lines[need:], {k: c.values[k][need:] for k in wanted}, c.error)
            got = n
    if not out_lines:
        out = RawChunk(np.zeros(0, np.int64), {k: np.zeros(0) for k in wanted}, error)
    elif len(out_lines) == 1:
        out = RawChunk(out_lines[0], {k: v[0] for k, v in out_vals.items()}, error)
    else:
        out = RawChunk(np.concatenate(out_lines), {k: np.concatenate(v) for k, v in out_vals.items()}, error)
    return out, rest, sum(len(c) for c in rest)

def _number(text: str, file: str, line: int, column: str, allow_missing: bool) -> float:
    s = text.strip()
    if not s:
        if allow_missing:
            return math.nan
        raise InputError(file, "empty field", row=line, column=column)
    try:
        v = float(s)
    except ValueError:
        raise InputError(file, f"'{s}' is not a number", row=line, column=column) from None
    if v != v:
        if allow_missing:
            return math.nan
        raise InputError(file, "nan is not allowed here", row=line, column=column)
    if math.isinf(v):
        raise InputError(file, f"'{s}' is not a finite number", row=line, column=column)
    return v
