"""tiltfusion benchmarks: speed against peers and a C loop, and the gyro timing convention.

    python benchmarks/run.py                  # 1,000,000 samples, a few minutes at most
    python benchmarks/run.py --quick          # ~20,000 samples, a smoke run
    python benchmarks/run.py --json out.json  # also write the results as JSON

Timings on a shared 2-core machine are noisy, so every figure is the best of a few
repeats and every target is a ratio to a reference measured in the same run.
See benchmarks/README.md for what each row means.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import math
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tiltfusion import KalmanParams, TiltKalman, simulate
from tiltfusion.estimators.base import time_steps
from tiltfusion.estimators.kalman import _kernel

HERE = Path(__file__).resolve().parent
BUILD = HERE / "_build"
DT = 0.02  # the paper's Ts

# ----------------------------------------------------------------------------- inputs


def make_input(n: int, seed: int = 0):
    """``n`` samples of the paper-like ``balance`` scenario, tiled: realistic values
    (drift, noise, quantisation) without simulating hours. Regular dt = 0.02 s, so that
    filterpy's fixed F and vqf's fixed Ts do the same work as ours."""
    log = simulate("balance", seed=seed)
    reps = -(-n // len(log))
    gyro = np.tile(log.gyro, reps)[:n].copy()
    incl = np.tile(log.incl, reps)[:n].copy()
    return np.arange(n) * DT, gyro, incl


def best_of(fn, repeats: int) -> float:
    """Best wall time of ``repeats`` calls [s], with the garbage collector off, as timeit does."""
    best = math.inf
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
    finally:
        gc.enable()
    return best


# ----------------------------------------------------------------------------- the C loop

# The same arithmetic as kalman_step, in the same order, on doubles; the same six outputs
# as the numba kernel. No -ffast-math, so the compiler may not reorder it.
C_SOURCE = r"""
void run_kernel(long n, const double *dt, const double *gyro, const double *incl,
                double *state, double inv_T, double drift_target,
                double q_angle, double q_drift, double r, int use_prev,
                double *angle_out, double *drift_out, double *p00_out, double *p11_out,
                double *innov_out, double *s_out)
{
    double angle = state[0], drift = state[1], p00 = state[2], p01 = state[3],
           p11 = state[4], gyro_prev = state[5];
    for (long i = 0; i < n; i++) {
        double g = use_prev ? gyro_prev : gyro[i];
        double d = dt[i], z = incl[i], y, s;
        double a = 1.0 / (1.0 + d * inv_T);
        angle = angle + d * (g - drift);
        drift = a * drift + a * d * inv_T * drift_target;
        double p01_dt = p01 - d * p11;
        p00 = p00 - d * (p01 + p01_dt) + q_angle * d;
        p01 = a * p01_dt;
        p11 = a * a * p11 + q_drift * d;
        if (z == z) {
            y = z - angle;
            s = p00 + r;
            double k0 = p00 / s, k1 = p01 / s;
            angle = angle + k0 * y;
            drift = drift + k1 * y;
            p11 = p11 - k1 * p01;
            p01 = p01 * (1.0 - k0);
            p00 = p00 * (1.0 - k0);
        } else {
            y = z;
            s = p00 + r;
        }
        gyro_prev = gyro[i];
        angle_out[i] = angle; drift_out[i] = drift; p00_out[i] = p00; p11_out[i] = p11;
        innov_out[i] = y; s_out[i] = s;
    }
    state[0] = angle; state[1] = drift; state[2] = p00; state[3] = p01; state[4] = p11;
    state[5] = gyro_prev;
}
"""


def build_c():
    """Compile the C loop into benchmarks/_build/ and load it; None (and why) if no gcc."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None, "gcc not found"
    BUILD.mkdir(exist_ok=True)
    src, lib = BUILD / "kalman_loop.c", BUILD / "kalman_loop.so"
    src.write_text(C_SOURCE)
    res = subprocess.run([gcc, "-O3", "-shared", "-fPIC", "-o", str(lib), str(src)], capture_output=True, text=True)
    if res.returncode:
        return None, f"gcc failed: {res.stderr.strip()}"
    so = ctypes.CDLL(str(lib))
    f = so.run_kernel
    arr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    f.argtypes = [ctypes.c_long, arr, arr, arr, arr] + [ctypes.c_double] * 5 + [ctypes.c_int] + [arr] * 6
    f.restype = None
    return f, subprocess.run([gcc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]


def kernel_args(kf: TiltKalman):
    p = kf.params
    return (np.array(kf._s, dtype=float), kf._inv_T, kf._target, p.q_angle, p.q_drift, p.r, kf._use_prev)


# ----------------------------------------------------------------------------- section 1: speed


def speed(n: int, quick: bool) -> dict:
    params = KalmanParams.paper()  # the finite-T drift model: every term of the step is live
    t, gyro, incl = make_input(n)
    dt = time_steps(t, None)
    G, I, D = gyro.tolist(), incl.tolist(), dt.tolist()
    rep_slow, rep_fast = (2, 3) if quick else (3, 7)
    rows, checks, info = [], {}, {}

    def row(name, ns, ref=None, ref_name="", target=None, cmp="", samples=n):
        ratio = None if ref is None or ns is None else ns / ref
        ok = None
        if target is not None and ratio is not None:
            ok = ratio <= target if cmp == "<=" else (1 / ratio) >= target
        rows.append(dict(name=name, ns_per_sample=ns, samples=samples, ref=ref_name, ratio=ratio,
                         target=(f"{cmp} {target:g}" if target is not None else ""), passed=ok))

    # --- TiltKalman.update in a CPython loop
    def loop_update():
        u = TiltKalman(params).update
        for g, i, d in zip(G, I, D):
            u(g, i, d)
    ns_update = best_of(loop_update, rep_slow) / n * 1e9

    # --- TiltKalman.run, numba compiled; warm-up first so compilation (or cache load) is excluded
    TiltKalman(params).run(t[:100], gyro[:100], incl[:100])
    ns_run = best_of(lambda: TiltKalman(params).run(t, gyro, incl), rep_fast) / n * 1e9
    est = TiltKalman(params).run(t, gyro, incl)

    # the kernel alone on preallocated outputs: separates the loop from run()'s allocation
    outs = [np.empty(n) for _ in range(6)]
    kern = _kernel()
    kf0 = TiltKalman(params)
    ns_kernel = best_of(lambda: kern(dt, gyro, incl, *kernel_args(kf0), *outs), rep_fast) / n * 1e9

    # irregular dt (+-10 % jitter): the same loop, for information
    tj = np.cumsum(DT * np.random.default_rng(1).uniform(0.9, 1.1, n))
    ns_run_jit = best_of(lambda: TiltKalman(params).run(tj, gyro, incl), rep_fast) / n * 1e9

    # --- run == per-sample update, checked in chunks to keep memory small
    kf = TiltKalman(params)
    diff = 0.0
    step = 100_000
    for k in range(0, n, step):
        e = np.array([kf.update(g, i, d)[:4] for g, i, d in zip(G[k:k + step], I[k:k + step], D[k:k + step])])
        sl = slice(k, k + len(e))
        diff = max(diff, np.max(np.abs(e[:, 0] - est.angle[sl])), np.max(np.abs(e[:, 2] - est.drift[sl])),
                   np.max(np.abs(e[:, 3] - est.angle_var[sl])))
    checks["run_vs_update_max_abs_diff"] = float(diff)

    # --- the plain C loop
    cfun, cinfo = build_c()
    info["c_compiler"] = cinfo
    if cfun is not None:
        c_outs = [np.empty(n) for _ in range(6)]
        ns_c = best_of(lambda: cfun(n, dt, gyro, incl, *kernel_args(TiltKalman(params)), *c_outs), rep_fast) / n * 1e9
        cdiff = max(float(np.max(np.abs(c_outs[j] - getattr(est, f)))) for j, f in
                    enumerate(("angle", "drift", "angle_var", "drift_var", "innovation", "innovation_var")))
        checks["c_vs_run_max_abs_diff"] = cdiff
    else:
        ns_c = None

    # --- filterpy: the same F, B, Q, H, R; fixed dt so F, B and Q are set once
    m_fp = min(n, 5_000 if quick else 20_000)
    try:
        from filterpy.kalman import KalmanFilter
    except ImportError:
        ns_fp = None
    else:
        kf_ref = TiltKalman(params)
        F, Qd = kf_ref.transition(DT)
        a = F[1, 1]

        def make_fp():
            f = KalmanFilter(dim_x=2, dim_z=1, dim_u=2)
            f.F, f.Q, f.H, f.R = F, Qd, np.array([[1.0, 0.0]]), np.array([[params.r]])
            # u = [gyro, 1]: the gyro into the angle, the drift's pull towards C1 + C2 into the drift
            f.B = np.array([[DT, 0.0], [0.0, a * DT * kf_ref._inv_T * kf_ref._target]])
            f.x = np.array([[params.angle0_deg], [params.drift0_dps]])
            f.P = np.diag([params.p0_angle, params.p0_drift])
            return f

        U = [np.array([[g], [1.0]]) for g in G[:m_fp]]
        Z = I[:m_fp]

        def loop_fp():
            f = make_fp()
            for u, z in zip(U, Z):
                f.predict(u=u)
                f.update(z)
        ns_fp = best_of(loop_fp, rep_slow) / m_fp * 1e9
        # agreement on the same fixed-dt steps (our dt[0] = 0 step differs, so use run_dt)
        f = make_fp()
        xs = []
        for u, z in zip(U, Z):
            f.predict(u=u)
            f.update(z)
            xs.append(f.x[0, 0])
        ours = TiltKalman(params).run_dt(np.full(m_fp, DT), gyro[:m_fp], incl[:m_fp]).angle
        checks["filterpy_vs_ours_max_abs_diff_angle"] = float(np.max(np.abs(np.array(xs) - ours)))

    # --- vqf: C++ 9-D orientation filter, per-sample from Python with 3-element float64 arrays
    m_vqf = min(n, 200_000)
    try:
        from vqf import VQF
    except ImportError:
        ns_vqf = ns_vqf_batch = None
    else:
        # a tilt about x: gyro [rad/s] on x, gravity [m/s^2] in the y-z plane
        gyr = np.zeros((n, 3))
        gyr[:, 0] = np.radians(gyro)
        th = np.radians(incl)
        acc = np.stack([np.zeros(n), 9.81 * np.sin(th), 9.81 * np.cos(th)], axis=1)
        GY, AC = list(gyr[:m_vqf]), list(acc[:m_vqf])  # row views built beforehand: time only the calls

        def loop_vqf():
            u = VQF(DT).update
            for g, ac in zip(GY, AC):
                u(g, ac)
        ns_vqf = best_of(loop_vqf, rep_slow) / m_vqf * 1e9
        ns_vqf_batch = best_of(lambda: VQF(DT).updateBatch(gyr, acc), rep_fast) / n * 1e9
        info["vqf_version"] = _version("vqf")
    info["filterpy_version"] = _version("filterpy")

    # --- the table
    row("TiltKalman.update, Python loop", ns_update, ns_c, "C loop")
    row("filterpy KalmanFilter predict+update", ns_fp, ns_update, "update", samples=m_fp)
    rows[-1]["ratio"] = None if ns_fp is None else ns_fp / ns_update
    rows[-1]["target"], rows[-1]["passed"] = ">= 30", None if ns_fp is None else ns_fp / ns_update >= 30
    row("vqf VQF.update, Python loop", ns_vqf, ns_update, "update", samples=m_vqf)
    rows[-1]["ratio"] = None if ns_vqf is None else ns_vqf / ns_update
    rows[-1]["target"], rows[-1]["passed"] = ">= 1", None if ns_vqf is None else ns_vqf / ns_update >= 1
    row("vqf VQF.updateBatch (info)", ns_vqf_batch, ns_c, "C loop")
    row("TiltKalman.run (numba)", ns_run, ns_c, "C loop", 1.5, "<=")
    row("TiltKalman.run, irregular dt (info)", ns_run_jit, ns_c, "C loop")
    row("numba kernel, preallocated out (info)", ns_kernel, ns_c, "C loop")
    row("C loop, gcc -O3, ctypes", ns_c, ns_c, "C loop")
    return dict(n=n, params="KalmanParams.paper()", rows=rows, checks=checks, info=info)


def _version(mod: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(mod)
    except PackageNotFoundError:
        return None


def print_speed(res: dict) -> None:
    print(f"\n== 1. Speed: {res['n']:,} samples of the tiled 'balance' scenario, dt = {DT} s, {res['params']}")
    print("   (ratio: for update and run, ns / reference; for peers, peer ns / update ns, i.e. how many times faster update is)")
    hdr = f"{'':40s} {'ns/sample':>10s} {'samples':>9s} {'ratio':>8s}  {'to':8s} {'target':>7s}  result"
    print(hdr)
    print("-" * len(hdr))
    for r in res["rows"]:
        if r["ns_per_sample"] is None:
            print(f"{r['name']:40s} {'not installed' if 'C loop' not in r['name'] else 'no gcc':>10s}")
            continue
        ratio = "" if r["ratio"] is None else f"{r['ratio']:8.2f}"
        result = "" if r["passed"] is None else ("PASS" if r["passed"] else "MISS")
        print(f"{r['name']:40s} {r['ns_per_sample']:10.1f} {r['samples']:9,d} {ratio:>8s}  {r['ref']:8s} "
              f"{r['target']:>7s}  {result}")
    u = next(r for r in res["rows"] if r["name"].startswith("TiltKalman.update"))
    ok = u["ns_per_sample"] <= 1000
    print(f"{'TiltKalman.update absolute':40s} {u['ns_per_sample']:10.1f} {'':9s} {'':8s}  {'':8s} {'<= 1000':>7s}  "
          f"{'PASS' if ok else 'MISS'}")
    u["abs_target"], u["abs_passed"] = "<= 1000 ns", ok
    c = res["checks"]
    print("\nchecks:")
    d = c["run_vs_update_max_abs_diff"]
    print(f"  run vs per-sample update, max |diff| of angle, drift, angle_var: {d:.3g}  "
          f"({'PASS' if d <= 1e-12 else 'FAIL'}, <= 1e-12)")
    if "c_vs_run_max_abs_diff" in c:
        d = c["c_vs_run_max_abs_diff"]
        print(f"  C loop vs run, max |diff| of all six outputs:                  {d:.3g}  "
              f"({'PASS' if d <= 1e-9 else 'FAIL'}, <= 1e-9)")
    if "filterpy_vs_ours_max_abs_diff_angle" in c:
        d = c["filterpy_vs_ours_max_abs_diff_angle"]
        print(f"  filterpy vs ours (same F, B, Q, H, R), max |diff| of angle:    {d:.3g}  "
              f"({'PASS' if d <= 1e-9 else 'FAIL'}, <= 1e-9)")


# ----------------------------------------------------------------------------- section 2: timing convention

SEEDS = range(5)
SETTINGS = {
    "paper()": KalmanParams.paper(),
    "arduino()": KalmanParams.arduino(),
    "gyro-trusting (1e-5, 1e-5, 0.1)": KalmanParams(q_angle=1e-5, q_drift=1e-5, r=0.1),
}


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def timing_convention() -> dict:
    rows = []
    for scen in ("dynamic", "balance"):
        logs = [simulate(scen, seed=s) for s in SEEDS]
        for name, p in SETTINGS.items():
            cur, prev = (np.mean([rmse(TiltKalman(p.replace(gyro_timing=tm)).run(lg.t, lg.gyro, lg.incl).angle,
                                       lg.true_angle) for lg in logs]) for tm in ("current", "previous"))
            rows.append(dict(scenario=scen, setting=name, current=float(cur), previous=float(prev)))
        # the pure timing effect: the gyro with the true drift removed, integrated from the true start
        # as a right Riemann sum (sample k over (t[k-1], t[k]]) and as a left one (sample k-1)
        cur, prev = [], []
        for lg in logs:
            w, h = lg.gyro - lg.true_drift, np.diff(lg.t)
            start = lg.true_angle[0]
            cur.append(rmse(start + np.concatenate([[0.0], np.cumsum(h * w[1:])]), lg.true_angle))
            prev.append(rmse(start + np.concatenate([[0.0], np.cumsum(h * w[:-1])]), lg.true_angle))
        rows.append(dict(scenario=scen, setting="gyro integration, true drift removed",
                         current=float(np.mean(cur)), previous=float(np.mean(prev))))
    for r in rows:
        r["ratio"] = r["previous"] / r["current"]
    return dict(seeds=list(SEEDS), rows=rows)


def print_timing(res: dict) -> None:
    print(f"\n== 2. Gyro timing convention: angle RMSE [deg] against the truth, whole log, "
          f"mean over seeds {res['seeds'][0]}-{res['seeds'][-1]}")
    print("   current = gyro of row k integrated in step k (default); previous = the paper's eq. (6) read literally")
    hdr = f"{'scenario':9s} {'setting':38s} {'current':>9s} {'previous':>9s} {'prev/cur':>9s}"
    print(hdr)
    print("-" * len(hdr))
    for r in res["rows"]:
        print(f"{r['scenario']:9s} {r['setting']:38s} {r['current']:9.4f} {r['previous']:9.4f} {r['ratio']:9.2f}")


# ----------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=None, help="samples for the speed section (default 1,000,000)")
    ap.add_argument("--quick", action="store_true", help="a smoke run on ~20,000 samples with fewer repeats")
    ap.add_argument("--json", metavar="FILE", help="also write the results to FILE as JSON")
    args = ap.parse_args(argv)
    n = args.n if args.n is not None else (20_000 if args.quick else 1_000_000)
    if n < 100:
        ap.error("--n must be at least 100")

    import numba

    print(f"tiltfusion benchmarks: Python {platform.python_version()}, numpy {np.__version__}, "
          f"numba {numba.__version__}, {platform.machine()}, {_cpus()} CPUs; best of a few repeats")
    t0 = time.perf_counter()
    sp = speed(n, args.quick)
    print_speed(sp)
    tc = timing_convention()
    print_timing(tc)
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    if args.json:
        meta = dict(python=platform.python_version(), numpy=np.__version__, numba=numba.__version__,
                    machine=platform.machine(), cpus=_cpus(), quick=args.quick)
        Path(args.json).write_text(json.dumps(dict(meta=meta, speed=sp, timing=tc), indent=2) + "\n")
    return 0


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


if __name__ == "__main__":
    sys.exit(main())
