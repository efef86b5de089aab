"""Logs in, estimates out: `tiltfusion filter` end to end against polars reading and writing
the same data, memory on a long log, many logs two at a time (--jobs 2), and TiltKalman.run's
output allocation against a C loop, all measured in one run (issue 11's targets).

    python benchmarks/bench_io.py            # 1M-row logs, a 10M-row log for memory: ~2-4 min
    python benchmarks/bench_io.py --quick    # 100k rows, 1M for memory: a smoke run

Every time is the best of ``--repeats`` runs, the timed things taking turns within a
repeat. The end-to-end figures are subprocesses (`python -m tiltfusion filter ...`, and
`python -c` running polars' read_csv + write_csv of the same data), so both sides pay
for starting Python and importing their libraries; the in-process ratio (the library's
filter_log against polars in the same process) is printed beside it. Both filter runs get
their parameters (PARAMS; a [tilt3d] table tuned once on the 6-axis log's first 30k rows), as
the issue's targets are about I/O; the 6-axis run that tunes itself first is printed as info.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
BUILD = HERE / "_build"
ENV = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
PARAMS = ["--q-angle", "0.001", "--q-drift", "0.003", "--r", "0.03"]  # a tuned profile's worth

C_LOOP = r"""
/* The [angle, drift] filter (random-walk drift, current gyro timing), writing angle and
   drift only into arrays the caller allocated: the lower bound for TiltKalman.run. */
void loop(long n, const double *t, const double *gyro, const double *incl, double q_angle,
          double q_drift, double r, double *angle_out, double *drift_out)
{
    double angle = 0, drift = 0, p00 = 100, p01 = 0, p11 = 25, t_prev = t[0];
    for (long i = 0; i < n; i++) {
        double d = t[i] - t_prev;
        t_prev = t[i];
        angle = angle + d * (gyro[i] - drift);
        double p01_dt = p01 - d * p11;
        p00 = p00 + d * (q_angle - p01 - p01_dt);
        p01 = p01_dt;
        p11 = p11 + q_drift * d;
        double s = p00 + r, z = incl[i];
        if (z == z) {
            double y = z - angle, k0 = p00 / s, k1 = p01 / s;
            angle += k0 * y; drift += k1 * y; p11 -= k1 * p01; p00 = k0 * r; p01 = k1 * r;
        }
        angle_out[i] = angle; drift_out[i] = drift;
    }
}
"""


def write_single(path: Path, n: int, seed: int = 0) -> None:
    import polars as pl

    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    angle = 10 * np.sin(0.3 * t)
    pl.DataFrame({"t": t, "gyro": 3 * np.cos(0.3 * t) + 0.7 + rng.normal(0, 0.3, n),
                  "incl": angle + rng.normal(0, 0.4, n)}).write_csv(path)


def write_imu(path: Path, n: int, seed: int = 0) -> None:
    import polars as pl

    sys.path.insert(0, str(SRC))  # this checkout's tiltfusion, for its one gravity
    from tiltfusion.geometry import GRAVITY_MPS2 as g

    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    pitch = np.radians(20 * np.sin(0.5 * t))
    pl.DataFrame({"t": t, "gx": rng.normal(0, 0.2, n), "gy": 10 * np.cos(0.5 * t) + rng.normal(0, 0.2, n),
                  "gz": rng.normal(0, 0.2, n), "ax": -g * np.sin(pitch) + rng.normal(0, 0.05, n),
                  "ay": rng.normal(0, 0.05, n), "az": g * np.cos(pitch) + rng.normal(0, 0.05, n)}).write_csv(path)


def polars_roundtrip_code(log: Path, out: Path, ncols: int) -> str:
    """polars reads the log and writes an estimate-shaped file (``ncols`` float columns)."""
    return (f"import polars as pl; d = pl.read_csv({str(log)!r}); c = d.columns; "
            f"pl.DataFrame({{f'c{{k}}': d[c[k % len(c)]] for k in range({ncols})}}).write_csv({str(out)!r})")


def best_of(fns: dict, repeats: int, clock=None) -> tuple[dict, dict]:
    """The best wall time [s] of each, and the CPU time of that same run (``clock``: user + sys
    of the subprocesses it ran by default): CPU time depends little on what else the machine runs."""
    clock = clock or _children_cpu
    best, cpu = dict.fromkeys(fns, math.inf), dict.fromkeys(fns, math.inf)
    for _ in range(repeats):
        for k, fn in fns.items():
            c0 = clock()
            t0 = time.perf_counter()
            fn()
            wall = time.perf_counter() - t0
            if wall < best[k]:
                best[k], cpu[k] = wall, clock() - c0
    return best, cpu


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(cmd: list[str]) -> None:
    res = subprocess.run(cmd, env=ENV, capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"failed: {' '.join(cmd)}\n{res.stderr}")


def peak_rss_mb(cmd: list[str]) -> float:
    """Peak resident memory of ``cmd`` [MB] (GNU time's maximum RSS, else getrusage)."""
    if Path("/usr/bin/time").exists():
        res = subprocess.run(["/usr/bin/time", "-f", "%M", *cmd], env=ENV, capture_output=True, text=True)
        if res.returncode:
            raise SystemExit(f"failed: {' '.join(cmd)}\n{res.stderr}")
        return int(res.stderr.strip().splitlines()[-1]) / 1024
    code = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code, *cmd], env=ENV, capture_output=True, text=True, check=True)
    return int(out.stdout) / 1024


def build_c():
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    BUILD.mkdir(exist_ok=True)
    src, lib = BUILD / "io_loop.c", BUILD / "io_loop.so"
    src.write_text(C_LOOP)
    subprocess.run([gcc, "-O3", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    f = ctypes.CDLL(str(lib)).loop
    arr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    f.argtypes = [ctypes.c_long, arr, arr, arr, ctypes.c_double, ctypes.c_double, ctypes.c_double, arr, arr]
    f.restype = None
    return f


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-memory", action="store_true", help="skip the 10M-row memory run")
    a = ap.parse_args(argv)
    n = 100_000 if a.quick else 1_000_000
    n_mem = 1_000_000 if a.quick else 10_000_000
    size = f"{n // 1000}k" if n < 1_000_000 else f"{n // 1_000_000}M"
    py = sys.executable
    rows = []  # (what, figure, target, ok)
    # an installed package has its bytecode (pip compiles it); a checkout under PYTHONDONTWRITEBYTECODE
    # would compile every module on every run, a cost polars (installed) does not pay
    subprocess.run([py, "-m", "compileall", "-q", str(SRC / "tiltfusion")], check=True, capture_output=True)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_io.") as tmp:
        d = Path(tmp)
        single, imu = d / "single.csv", d / "imu.csv"
        write_single(single, n)
        write_imu(imu, n)
        print(f"logs: {n} rows; single-axis {single.stat().st_size / 1e6:.0f} MB, 6-axis {imu.stat().st_size / 1e6:.0f} MB",
              flush=True)
        run([py, "-m", "tiltfusion", "filter", str(single), "--out", str(d / "warm.csv"), *PARAMS])  # compiled loop
        # the 6-axis run gets a tuned [tilt3d] table, as the single-axis one gets its parameters: the
        # target is the filter's I/O; a log without one tunes the 3-D filter first (timed apart below)
        head = d / "imu_head.csv"
        with open(imu) as src, open(head, "w") as dst:
            dst.writelines(line for _, line in zip(range(min(n, 30_000) + 1), src))
        prof = d / "imu.toml"
        run([py, "-m", "tiltfusion", "tune", str(head), "--tilt3d", "--out", str(prof)])
        tilt2d = [py, "-m", "tiltfusion", "filter", str(imu), "--tilt2d", "--sensors", str(prof)]
        run([*tilt2d, "--out", str(d / "warm3.csv")])

        # 1. end to end, single-axis and --tilt2d
        fns = {
            "filter": lambda: run([py, "-m", "tiltfusion", "filter", str(single), "--out", str(d / "e1.csv"), *PARAMS]),
            "polars": lambda: run([py, "-c", polars_roundtrip_code(single, d / "p1.csv", 6)]),
            "tilt2d": lambda: run([*tilt2d, "--out", str(d / "e2.csv")]),
            "polars18": lambda: run([py, "-c", polars_roundtrip_code(imu, d / "p2.csv", 18)]),
        }
        b, c = best_of(fns, a.repeats)
        r1, r2 = b["filter"] / b["polars"], b["tilt2d"] / b["polars18"]
        print(f"filter single-axis {b['filter']:.3f} s (cpu {c['filter']:.3f} s); polars read + write (6 columns) "
              f"{b['polars']:.3f} s (cpu {c['polars']:.3f} s)", flush=True)
        print(f"filter --tilt2d     {b['tilt2d']:.3f} s (cpu {c['tilt2d']:.3f} s); polars read + write (18 columns) "
              f"{b['polars18']:.3f} s (cpu {c['polars18']:.3f} s)", flush=True)
        rows.append((f"filter {size} single-axis / polars read+write (subprocesses)", f"{r1:.2f}", "<= 1.5", r1 <= 1.5))
        rows.append(("  the same in CPU time (user + sys)", f"{c['filter'] / c['polars']:.2f}", "(info)", True))
        rows.append((f"filter --tilt2d {size} ([tilt3d] given) / polars read+write", f"{r2:.2f}", "<= 2.0", r2 <= 2.0))
        rows.append(("  the same in CPU time (user + sys)", f"{c['tilt2d'] / c['polars18']:.2f}", "(info)", True))
        t0 = time.perf_counter()
        run([py, "-m", "tiltfusion", "filter", str(imu), "--tilt2d", "--out", str(d / "e2t.csv")])
        r2t = (time.perf_counter() - t0) / b["polars18"]
        print(f"filter --tilt2d tuning itself first (no [tilt3d] table): {r2t * b['polars18']:.3f} s", flush=True)
        rows.append(("  the same, tuning the 3-D filter first (one run)", f"{r2t:.2f}", "(info)", True))

        # the same in process: no interpreter start, no imports on either side
        import polars as pl

        sys.path.insert(0, str(SRC))
        from tiltfusion.batch import FilterJob, filter_log

        job = FilterJob(overrides=(("q_angle", 0.001), ("q_drift", 0.003), ("r", 0.03)))
        filter_log(str(single), str(d / "warm2.csv"), job)

        def pl_inproc():
            df = pl.read_csv(single)
            c = df.columns
            pl.DataFrame({f"c{k}": df[c[k % 3]] for k in range(6)}).write_csv(d / "p3.csv")

        b2, _ = best_of({"lib": lambda: filter_log(str(single), str(d / "e3.csv"), job), "polars": pl_inproc},
                        a.repeats, clock=time.process_time)
        r1b = b2["lib"] / b2["polars"]
        print(f"in process: filter_log {b2['lib']:.3f} s; polars {b2['polars']:.3f} s", flush=True)
        rows.append((f"filter_log {size} single-axis / polars read+write (in process)", f"{r1b:.2f}", "(<= 1.5)",
                     r1b <= 1.5))

        # 2. memory on a 10M-row log
        if not a.no_memory:
            big = d / "big.csv"
            write_single(big, n_mem, seed=1)
            mb = peak_rss_mb([py, "-m", "tiltfusion", "filter", str(big), "--out", str(d / "big_est.csv"), *PARAMS])
            big.unlink()
            print(f"peak RSS filtering {n_mem} rows: {mb:.0f} MB", flush=True)
            rows.append((f"peak RSS, filter of a {n_mem // 1_000_000}M-row log", f"{mb:.0f} MB", "< 300 MB", mb < 300))

        # 3. many logs: --jobs 2 against one at a time
        logs = []
        for k in range(8):
            p = d / "many" / f"log{k}.csv"
            p.parent.mkdir(exist_ok=True)
            write_single(p, n // 4, seed=10 + k)
            logs.append(str(p))
        many = lambda j: run([py, "-m", "tiltfusion", "filter", *logs, "--out-dir", str(d / f"est{j}"),  # noqa: E731
                              "--jobs", str(j), *PARAMS])
        b3, c3 = best_of({"1": lambda: many(1), "2": lambda: many(2)}, a.repeats)
        r3 = b3["2"] / b3["1"]
        print(f"8 logs of {n // 4} rows: one at a time {b3['1']:.2f} s (cpu {c3['1']:.2f} s, {c3['1'] / b3['1']:.2f} "
              f"cores busy), --jobs 2 {b3['2']:.2f} s (cpu {c3['2']:.2f} s, {c3['2'] / b3['2']:.2f} cores busy); "
              f"{os.cpu_count()} cores, shared", flush=True)
        rows.append(("--jobs 2 on 8 logs / one at a time", f"{r3:.2f}", "<= 0.6", r3 <= 0.6))
        rows.append(("  the same in CPU time (user + sys): the threads' own cost", f"{c3['2'] / c3['1']:.2f}", "(info)",
                     True))

        # 4. TiltKalman.run with fresh outputs against a C loop into preallocated arrays
        from tiltfusion import TiltKalman

        rng = np.random.default_rng(0)
        m = 1_000_000
        t = np.arange(m) * 0.01
        g, inc = rng.normal(0, 1, m), rng.normal(0, 1, m)
        TiltKalman().run(t[:10], g[:10], inc[:10])
        c = build_c()
        if c is None:
            rows.append(("TiltKalman.run 1M / C loop", "no gcc", "<= 1.5", False))
        else:
            ang, dr = np.empty(m), np.empty(m)
            fns = {"run": lambda: TiltKalman().run(t, g, inc),
                   "c": lambda: c(m, t, g, inc, 0.001, 0.003, 0.03, ang, dr)}
            b4, _ = best_of(fns, 11)
            est = TiltKalman().run(t, g, inc)
            assert np.allclose(est.angle, ang, rtol=0, atol=1e-9) and np.allclose(est.drift, dr, rtol=0, atol=1e-9)
            r4 = b4["run"] / b4["c"]
            print(f"TiltKalman.run 1M fresh outputs {1e3 * b4['run']:.1f} ms; C loop {1e3 * b4['c']:.1f} ms", flush=True)
            rows.append(("TiltKalman.run 1M (fresh outputs) / C loop -O3 (preallocated)", f"{r4:.2f}", "<= 1.5",
                         r4 <= 1.5))

    print(f"\nload average (1 min) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, "
          f"{os.cpu_count()} cores: the wall-time ratios need a quiet machine; the CPU ones less so")
    w = max(len(r[0]) for r in rows)
    print(f"\n{'what'.ljust(w)}  figure     target    met")
    for what, fig, target, ok in rows:
        met = "-" if target.startswith("(") and not target[1:2] in "<>" else "yes" if ok else "NO"
        print(f"{what.ljust(w)}  {fig.ljust(9)}  {target.ljust(8)}  {met}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
