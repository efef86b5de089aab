"""Every benchmark of the project, one after the other: the one command for all targets.

    python benchmarks/all.py            # about 3 minutes on a 2-core machine
    python benchmarks/all.py --quick    # the short variants, for a smoke run

Each script prints its own table with tiltfusion's figures beside the references measured
in the same run (see benchmarks/README.md); this exits non-zero if any of them fails.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (script, full arguments, quick arguments)
SCRIPTS = [
    ("run.py", [], ["--quick"]),                      # filter speed vs filterpy, vqf, C; gyro timing
    ("bench_update.py", [], ["--rounds", "10"]),      # update from Python beside vqf's C++ update
    ("bench_tuning.py", [], ["--seeds", "1"]),        # calibration and tuning accuracy, tuning time
    ("bench_balance.py", [], ["--repeats", "1"]),     # closed-loop simulation vs real time
    ("bench_broad.py", [], []),                       # BROAD inclination RMSE and batch cost vs vqf
    ("bench_stream.py", [], ["--n", "500"]),          # live path latency over a pseudo-terminal
    ("bench_imu_sim.py", [], ["--seeds", "1"]),       # 6-axis calibration and tilt accuracy, simulated MPU-6050
    ("bench_io.py", [], ["--quick"]),                 # logs in, estimates out: filter vs polars, memory, --jobs
    ("bench_matched.py", [], ["--seeds", "1"]),       # model-matched filter, clipping gyro, moving bodies
]


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    failed = []
    for name, full, short in SCRIPTS:
        args = short if quick else full
        print(f"\n######## {name} {' '.join(args)}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(HERE / name), *args])
        print(f"######## {name}: exit {rc}, {time.perf_counter() - t0:.0f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print(f"\nfailed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
