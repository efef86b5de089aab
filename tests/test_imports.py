"""A command loads the rooms it runs (the package doc's promise): a single-axis `filter` with its
parameters given imports neither the 3-D filter nor numba nor scipy, so it starts in the time
numpy and polars take (benchmarks/bench_io.py's end-to-end figure)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parent.parent / "src"

CODE = """
import sys
from tiltfusion.cli import main
rc = main(["filter", sys.argv[1], "--out", sys.argv[2], "--q-angle", "0.001", "--q-drift", "0.003", "--r", "0.03"])
heavy = ("numba", "scipy", "matplotlib", "tiltfusion.estimators.tilt3d", "tiltfusion.estimators.tilt3d_compiled")
print(rc, " ".join(m for m in heavy if m in sys.modules) or "-")
"""


def test_single_axis_filter_loads_no_3d_filter_numba_or_scipy(tmp_path):
    log = tmp_path / "run.csv"
    log.write_text("t,gyro,incl\n" + "".join(f"{0.01 * k:.2f},0.5,{0.1 * (k % 7)}\n" for k in range(500)))
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, "-c", CODE, str(log), str(tmp_path / "est.csv")], env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split("\n")[-2] == "0 -", res.stdout
