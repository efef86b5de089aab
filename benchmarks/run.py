"""tiltfusion benchmarks: speed against peers and a C loop, and the gyro timing convention.

    python benchmarks/run.py                  # 1,000,000 samples, well under a minute
    python benchmarks/run.py --quick          # ~20,000 samples, a smoke run
    python benchmarks/run.py --json out.json  # also write the results as JSON

Timings on a shared 2-core machine are noisy, so every figure is the best of a few
repeats and every target but one (update <= 1 us) is a ratio to a reference measured
in the same run.
See benchmarks/README.md for what each row means.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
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

from tiltfusion.geometry import GRAVITY_MPS2

from tiltfusion import PRESETS, Estimates, KalmanParams, TiltKalman, simulate
from tiltfusion.estimators.base import time_steps

try:  # private: only for the informational "numba loop alone" row
    from tiltfusion.estimators.kalman import _NO_EXTRA, _kernel
except ImportError:
    _kernel = None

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


def race(fns: dict, repeats: int) -> dict:
    """Best wall time [s] of each callable over ``repeats`` rounds. The callables take
    turns within a round, so a burst of load from elsewhere on the machine hits them
    alike rather than one of them; the garbage collector is off, as in timeit."""
    best = dict.fromkeys(fns, math.inf)
    gc.disable()
    try:
        for _ in range(repeats):
            for key, fn in fns.items():
                t0 = time.perf_counter()
                fn()
                best[key] = min(best[key], time.perf_counter() - t0)
    finally:
        gc.enable()
    return best


# ----------------------------------------------------------------------------- the C loop

# The C reference is export-c's own tf_tilt.c (its step translated from kalman_step), compiled in
# double with plain sums (TF_TILT_COMPENSATED=0): the Python step's operations one for one. The loop
# around it only turns time stamps into steps and stores the seven outputs; tf_tilt.c is included
# so that gcc inlines the step, as numba inlines kalman_step into run's loop.
C_LOOP = r"""
#include "tf_tilt.c"

void run_kernel(long n, const double *t, const double *gyro, const double *incl,
                double *state, double inv_T, double drift_target,
                double q_angle, double q_drift, double r, int use_prev,
                double *angle_out, double *rate_out, double *drift_out, double *p00_out,
                double *p11_out, double *innov_out, double *s_out)
{
    tf_tilt f;
    tf_tilt_params p = {q_angle, q_drift, r, inv_T, drift_target, use_prev, state[0], state[1], state[2], state[4]};
    double t_prev = state[6];
    tf_tilt_init(&f, &p);
    f.p01 = state[3];
    f.gyro_prev = state[5];
    for (long i = 0; i < n; i++) {
        double d = (t_prev == t_prev) ? t[i] - t_prev : 0.0;
        t_prev = t[i];
        tf_tilt_update(&f, gyro[i], incl[i], d);
        angle_out[i] = f.angle; rate_out[i] = f.rate; drift_out[i] = f.drift;
        p00_out[i] = f.p00; p11_out[i] = f.p11; innov_out[i] = f.innovation; s_out[i] = f.innovation_var;
    }
    state[0] = f.angle; state[1] = f.drift; state[2] = f.p00; state[3] = f.p01; state[4] = f.p11;
    state[5] = f.gyro_prev; state[6] = t_prev;
}
"""


def build_c():
    """Export the single-axis filter into benchmarks/_build/, compile it in double with the loop
    above and load it; None (and why) if no gcc."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None, "gcc not found"
    from tiltfusion import get_profile
    from tiltfusion.export.c import export_c

    BUILD.mkdir(exist_ok=True)
    export_c(BUILD / "export", KalmanParams(), get_profile("paper"), filters=("tilt",))
    src, lib = BUILD / "kalman_loop.c", BUILD / "kalman_loop.so"
    src.write_text(C_LOOP)
    res = subprocess.run([gcc, "-O3", "-shared", "-fPIC", "-ffp-contract=off", "-DTF_TILT_REAL=double",
                          "-DTF_TILT_SQRT=sqrt", "-DTF_TILT_COMPENSATED=0", f"-I{BUILD / 'export'}",
                          "-o", str(lib), str(src), "-lm"], capture_output=True, text=True)
    if res.returncode:
        return None, f"gcc failed: {res.stderr.strip()}"
    so = ctypes.CDLL(str(lib))
    f = so.run_kernel
    arr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    f.argtypes = [ctypes.c_long, arr, arr, arr, arr] + [ctypes.c_double] * 5 + [ctypes.c_int] + [arr] * 7
    f.restype = None
    return f, subprocess.run([gcc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]


def kernel_args(p: KalmanParams):
    """Initial state and constants of a fresh filter, from the public parameters: the
    arguments after the three input arrays, shared by the numba kernel and the C loop."""
    inv_T = 0.0 if math.isinf(p.drift_T_s) else 1.0 / p.drift_T_s
    state = np.array([p.angle0_deg, p.drift0_dps, p.p0_angle, 0.0, p.p0_drift, 0.0, math.nan])
    return (state, inv_T, p.drift_c1_dps + p.drift_c2_dps, p.q_angle, p.q_drift, p.r, p.gyro_timing == "previous")


OUTPUTS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")


def max_diff(a, b) -> float:
    """Max |a - b|, nan matching nan (a missing reading's innovation); inf if they don't."""
    a, b = np.asarray(a), np.asarray(b)
    if not np.array_equal(np.isnan(a), np.isnan(b)):
        return math.inf
    return float(np.nanmax(np.abs(a - b), initial=0.0))


def max_diff_vs_updates(est, updates: list, start: int = 0) -> float:
    """Max difference of angle, drift, angle_var between ``run``'s output from ``start``
    on and a list of ``update`` results."""
    u = np.array([e[:4] for e in updates])
    sl = slice(start, start + len(u))
    return max(max_diff(u[:, j], getattr(est, f)[sl]) for j, f in ((0, "angle"), (2, "drift"), (3, "angle_var")))


# ----------------------------------------------------------------------------- section 1: speed


def speed(n: int, quick: bool) -> dict:
    # the default filter (random-walk drift), as most users run it; the paper's first-order
    # drift model costs a few more operations per step and has an info row of its own
    params = KalmanParams()
    t, gyro, incl = make_input(n)
    dt = time_steps(t, None)  # what run() integrates: dt[0] = 0, then 0.02
    G, I, D = gyro.tolist(), incl.tolist(), dt.tolist()
    rep_slow, rep_fast = (2 if quick else 3), 11  # a fast repeat costs 20-40 ms at 1M samples
    slow, fast, samples, checks, info = {}, {}, {}, {}, {}  # slow: Python loops, fast: compiled

    # --- TiltKalman.update in a CPython loop, on Python floats as a control loop has them
    def loop_update():
        u = TiltKalman(params).update
        for g, i, d in zip(G, I, D):
            u(g, i, d)
    slow["update"] = loop_update

    def loop_update_first_order():
        u = TiltKalman(KalmanParams.paper()).update
        for g, i, d in zip(G, I, D):
            u(g, i, d)
    slow["update_fo"] = loop_update_first_order

    # --- TiltKalman.run; a warm-up call first so numba's compilation (or cache load) is excluded
    TiltKalman(params).run(t[:100], gyro[:100], incl[:100])
    est = TiltKalman(params).run(t, gyro, incl)
    # outputs reused (out=), like the C loop's: the loop against the loop
    run_out = Estimates.empty(n)
    fast["run"] = lambda: TiltKalman(params).run(t, gyro, incl, out=run_out)
    # fresh outputs each call: adds first-touch page faults of 7 new arrays, as c_fresh does
    fast["run_fresh"] = lambda: TiltKalman(params).run(t, gyro, incl)
    # irregular dt (+-10 % jitter): the same loop, for information
    tj = np.cumsum(DT * np.random.default_rng(1).uniform(0.9, 1.1, n))
    fast["run_irregular"] = lambda: TiltKalman(params).run(tj, gyro, incl)
    # run's compiled loop alone on preallocated outputs: separates the loop from run()'s allocations
    if _kernel is not None:
        outs, kern = [np.empty(n) for _ in OUTPUTS], _kernel(False, False, False)  # random walk, current timing
        state, *consts, _ = kernel_args(params)
        fast["kernel"] = lambda: kern(n, t, False, gyro, incl, _NO_EXTRA, state.copy(), *consts, math.inf, *outs)

    # --- run == per-sample update, compared in chunks to keep memory small
    kf, diff, step = TiltKalman(params), 0.0, 100_000
    for k in range(0, n, step):
        e = [kf.update(g, i, d) for g, i, d in zip(G[k:k + step], I[k:k + step], D[k:k + step])]
        diff = max(diff, max_diff_vs_updates(est, e, k))
    checks["run_vs_update"] = diff

    # --- the plain C loop, on preallocated outputs as a C caller would have them
    cfun, info["c_compiler"] = build_c()
    if cfun is not None:
        c_outs = [np.empty(n) for _ in OUTPUTS]
        fast["c"] = lambda: cfun(n, t, gyro, incl, *kernel_args(params), *c_outs)
        fast["c"]()
        checks["c_vs_run"] = max(max_diff(c, getattr(est, f)) for c, f in zip(c_outs, OUTPUTS))
        # the same with fresh outputs each call, as run() has to make them: first-touch page faults
        fast["c_fresh"] = lambda: cfun(n, t, gyro, incl, *kernel_args(params), *(np.empty(n) for _ in OUTPUTS))

    # --- the branches the timed data leaves out: missing readings (nan), the random-walk
    # drift (1/T = 0) and the "previous" timing; run vs update and C vs run once more
    m = min(n, 20_000)
    p2 = KalmanParams.arduino().replace(gyro_timing="previous")
    incl2 = incl[:m].copy()
    incl2[::7] = np.nan
    est2 = TiltKalman(p2).run(t[:m], gyro[:m], incl2)
    kf2 = TiltKalman(p2)
    checks["run_vs_update_branches"] = max_diff_vs_updates(
        est2, [kf2.update(g, i, d) for g, i, d in zip(G[:m], incl2.tolist(), D[:m])])
    if cfun is not None:
        c2 = [np.empty(m) for _ in OUTPUTS]
        cfun(m, t[:m], gyro[:m], incl2, *kernel_args(p2), *c2)
        checks["c_vs_run_branches"] = max(max_diff(c, getattr(est2, f)) for c, f in zip(c2, OUTPUTS))

    # --- filterpy with the same F, B, Q, H, R; a fixed dt, so they are set once
    samples["filterpy"] = m_fp = min(n, 5_000 if quick else 20_000)
    info["filterpy"] = _version("filterpy")
    if info["filterpy"]:
        from filterpy.kalman import KalmanFilter

        F, Qd = TiltKalman(params).transition(DT)
        _, inv_T, target = kernel_args(params)[:3]

        def make_fp():
            f = KalmanFilter(dim_x=2, dim_z=1, dim_u=2)
            f.F, f.Q, f.H, f.R = F, Qd, np.array([[1.0, 0.0]]), np.array([[params.r]])
            # u = [gyro, 1]: the gyro drives the angle, the constant the drift's pull towards C1 + C2
            f.B = np.array([[DT, 0.0], [0.0, F[1, 1] * DT * inv_T * target]])
            f.x = np.array([[params.angle0_deg], [params.drift0_dps]])
            f.P = np.diag([params.p0_angle, params.p0_drift])
            return f

        U, Z = [np.array([[g], [1.0]]) for g in G[:m_fp]], I[:m_fp]

        def loop_fp(keep=None):
            f = make_fp()
            for u, z in zip(U, Z):
                f.predict(u=u)
                f.update(z)
                if keep is not None:
                    keep.append(f.x[0, 0])
        slow["filterpy"] = loop_fp
        xs = []
        loop_fp(xs)
        # run_dt with dt = 0.02 throughout: filterpy has no dt = 0 first step
        ours = TiltKalman(params).run_dt(np.full(m_fp, DT), gyro[:m_fp], incl[:m_fp]).angle
        checks["filterpy_vs_ours"] = max_diff(xs, ours)

    # --- vqf: a C++ 9-D orientation filter, called per sample with 3-element float64 arrays
    samples["vqf"] = m_vqf = min(n, 200_000)
    info["vqf"] = _version("vqf")
    if info["vqf"]:
        from vqf import VQF

        # a tilt about x: the gyro [rad/s] on x, gravity [m/s^2] in the y-z plane
        gyr = np.zeros((n, 3))
        gyr[:, 0] = np.radians(gyro)
        th = np.radians(incl)
        acc = np.stack([np.zeros(n), GRAVITY_MPS2 * np.sin(th), GRAVITY_MPS2 * np.cos(th)], axis=1)
        GY, AC = list(gyr[:m_vqf]), list(acc[:m_vqf])  # the row arrays made beforehand: time the calls only

        def loop_vqf():
            u = VQF(DT).update
            for g, a in zip(GY, AC):
                u(g, a)
        slow["vqf"] = loop_vqf
        GF = [tuple(r) for r in gyr[:m_vqf].tolist()]
        AF = [tuple(r) for r in acc[:m_vqf].tolist()]

        def loop_vqf_floats():
            # a loop that reads floats (as from a serial line) must make vqf's arrays itself
            u, arr = VQF(DT).update, np.array
            for g, a in zip(GF, AF):
                u(arr(g), arr(a))
        slow["vqf_floats"] = loop_vqf_floats
        samples["vqf_floats"] = m_vqf
        fast["vqf_batch"] = lambda: VQF(DT).updateBatch(gyr, acc)

    ns = {k: sec / samples.get(k, n) * 1e9 for k, sec in (race(slow, rep_slow) | race(fast, rep_fast)).items()}

    # --- the table. Our rows: ns / C loop. Peer rows: peer ns / update ns, i.e. how many times
    # faster update is. ``ok`` tests the ratio, or the ns figure where the target is absolute.
    def row(key, name, ref, target=None, ok=None, absolute=False):
        v, r = ns.get(key), ns.get(ref)
        ratio = v / r if v is not None and r is not None else None
        x = v if absolute else ratio
        return dict(key=key, name=name, ns_per_sample=v, samples=samples.get(key, n), ratio=ratio,
                    ratio_of="ns / C loop" if ref == "c" else "peer / update", target=target,
                    passed=None if ok is None or x is None else bool(ok(x)))

    rows = [
        row("update", "TiltKalman.update, Python loop", "c", "<= 1000 ns", lambda v: v <= 1000, absolute=True),
        row("update_fo", "update, eq. (7) drift model (info)", "c"),
        row("filterpy", "filterpy KalmanFilter predict+update", "update", ">= 30", lambda r: r >= 30),
        row("vqf", "vqf VQF.update, Python loop", "update", ">= 1", lambda r: r >= 1),
        row("vqf_floats", "vqf update, arrays per call (info)", "update"),
        row("vqf_batch", "vqf VQF.updateBatch (info)", "c"),
        row("run", "TiltKalman.run, out= reused", "c", "<= 1.5", lambda r: r <= 1.5),
        row("run_fresh", "TiltKalman.run, fresh outputs (info)", "c"),
        row("run_irregular", "TiltKalman.run, irregular dt (info)", "c"),
        row("kernel", "run's numba loop, preallocated (info)", "c"),
        row("c_fresh", "C loop, fresh outputs each call (info)", "c"),
        row("c", "C loop, gcc -O3, via ctypes", "c"),
    ]
    return dict(n=n, params="KalmanParams()", rows=rows, checks=checks, info=info)


def _version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


CHECKS = {  # key: (what, tolerance)
    "run_vs_update": ("run vs per-sample update, angle, drift, angle_var", 1e-12),
    "c_vs_run": ("C loop vs run, all six outputs", 1e-9),
    "run_vs_update_branches": ("with nan, 1/T = 0, 'previous': run vs update", 1e-12),
    "c_vs_run_branches": ("with nan, 1/T = 0, 'previous': C loop vs run", 1e-9),
    "filterpy_vs_ours": ("filterpy vs ours (same F, B, Q, H, R), angle", 1e-9),
}


def print_speed(res: dict) -> None:
    print(f"\n== 1. Speed: {res['n']:,} samples of the tiled 'balance' scenario, dt = {DT} s, {res['params']}")
    hdr = f"{'':38s} {'ns/sample':>10s} {'samples':>9s} {'ratio':>7s} {'(of)':13s} {'target':>10s}  result"
    print(hdr)
    print("-" * len(hdr))
    for r in res["rows"]:
        if r["ns_per_sample"] is None:
            why = "no C compiler" if r["key"].startswith("c") else "n/a" if r["key"] == "kernel" else "not installed"
            print(f"{r['name']:38s} {why:>10s}")
            continue
        ratio, of = ("", "") if r["ratio"] is None else (f"{r['ratio']:7.2f}", r["ratio_of"])
        result = "" if r["passed"] is None else ("PASS" if r["passed"] else "MISS")
        print(f"{r['name']:38s} {r['ns_per_sample']:10.1f} {r['samples']:9,d} {ratio:>7s} {of:13s} "
              f"{r['target'] or '':>10s}  {result}")
    print("\nchecks (max |difference|):")
    for key, (what, tol) in CHECKS.items():
        if key in res["checks"]:
            d = res["checks"][key]
            print(f"  {what:52s} {d:9.3g}  {'PASS' if d <= tol else 'FAIL'} (<= {tol:g})")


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
    # the WQ90's lag and sine law are errors of their own that can hide the gyro's; the same
    # sensors with a quick, linear inclinometer show what the timing alone does in the filter
    quick_incl = dataclasses.replace(PRESETS["paper"], name="paper, quick linear inclinometer",
                                     inclinometer=dataclasses.replace(PRESETS["paper"].inclinometer, lag_s=0.0,
                                                                      sensitivity_law="linear"))
    for scen in ("dynamic", "balance"):
        logs = [simulate(scen, seed=s) for s in SEEDS]
        quick_logs = [simulate(scen, quick_incl, seed=s) for s in SEEDS]
        for name, p, lgs in [(n, p, logs) for n, p in SETTINGS.items()] + \
                [("paper(), quick linear inclinometer", KalmanParams.paper(), quick_logs)]:
            cur, prev = (np.mean([rmse(TiltKalman(p.replace(gyro_timing=tm)).run(lg.t, lg.gyro, lg.incl).angle,
                                       lg.true_angle) for lg in lgs]) for tm in ("current", "previous"))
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
    # timing targets are reported, not enforced; a failed agreement check is an error
    return 0 if all(sp["checks"][k] <= tol for k, (_, tol) in CHECKS.items() if k in sp["checks"]) else 1


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


if __name__ == "__main__":
    sys.exit(main())
