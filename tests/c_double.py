"""The exported C, built in double precision, to hold it to a reference at 1e-9.

The export is float32 (a float32 build can only agree with float64 Python to ~1e-4 deg); the
translation itself, every operation in its order, is what a 1e-9 check can test. So the
exported sources are rewritten mechanically before compiling: ``float`` -> ``double``, the
float32 literal suffix dropped (the literals are the shortest exact decimals of the doubles
Python computed), ``sinf`` -> ``sin`` and the like, outputs printed with 17 digits. Nothing
else changes: the statements are the translator's."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

GCC = shutil.which("gcc")
_LITERAL = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?)[fF]\b")
_FUNCTIONS = ("sqrt", "sin", "cos", "exp", "atan2", "fabs", "log")


def as_double(text: str) -> str:
    text = _LITERAL.sub(r"\1", text)
    text = re.sub(r"\bfloat\b", "double", text)
    for fn in _FUNCTIONS:
        text = re.sub(rf"\b{fn}f\b", fn, text)
    return re.sub(r"%\.(9|10)g", "%.17g", text)


def build_double(folder: Path, sources: list[str], exe: str = "run") -> Path:
    """Rewrite every .c and .h under ``folder`` to double, compile ``sources`` (relative to it)
    with gcc (C99, no contraction of a*b+c into one rounding) and return the program."""
    for f in list(folder.rglob("*.c")) + list(folder.rglob("*.h")):
        f.write_text(as_double(f.read_text()))
    out = folder / exe
    subprocess.run([GCC, "-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Werror", f"-I{folder}",
                    *(str(folder / s) for s in sources), "-lm", "-o", str(out)], check=True, capture_output=True,
                   text=True)
    return out


def csv_text(header: str, *columns) -> str:
    """Rows of full-precision numbers (repr: the double round-trips), nan as 'nan'."""
    rows = (",".join(repr(float(v)) for v in row) for row in zip(*columns))
    return header + "\n" + "\n".join(rows) + "\n"


def read_csv(text: str) -> dict:
    import numpy as np

    lines = text.strip().splitlines()
    names = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return {n: data[:, k] for k, n in enumerate(names)}
