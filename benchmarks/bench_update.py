"""The streaming step from Python: ``TiltKalman.update`` beside vqf's C++ ``VQF.update``, one process.

    python benchmarks/bench_update.py             # 20,000 calls each, best of 60 rounds

Issue 12's target: ``TiltKalman.update`` called from a Python loop at or below vqf's
``update`` (a C++ call with two 3-element float64 arrays made beforehand). Each variant is timed
twice: with the compiled step (the optional extension ``tiltfusion.estimators._update``, what an
install with a compiler runs) and with the Python closure it falls back to
(``TILTFUSION_NO_EXTENSION=1``, or an install without a compiler). The loops take
turns within each round, so a burst of load from elsewhere hits them alike; the figure is
the best round in CPU time (process_time: on a shared machine wall time counts the others'
work too), garbage collector off (as in timeit). ``benchmarks/run.py`` times the same
loop beside filterpy and a C loop on 1M samples.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import sys
import time

import numpy as np

from tiltfusion import AdaptiveTiltKalman, KalmanParams, TiltKalman
from tiltfusion.estimators.extension import NO_EXTENSION_ENV, enabled
from tiltfusion.geometry import GRAVITY_MPS2

DT = 0.02


def inputs(n: int, seed: int = 0):
    """A tilt that moves, a drifting noisy gyro, a noisy inclinometer; Python floats."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    angle = 10.0 * np.sin(0.5 * t)
    gyro = np.gradient(angle, t) + 1.5 + rng.normal(0, 0.2, n)
    incl = angle + rng.normal(0, 0.3, n)
    return gyro, incl


def bound(kf_factory, compiled: bool):
    """A fresh filter's update, compiled or the closure (the variable is read when it binds its step)."""
    before = os.environ.get(NO_EXTENSION_ENV)
    os.environ[NO_EXTENSION_ENV] = "0" if compiled else "1"
    try:
        return kf_factory().update
    finally:
        if before is None:
            del os.environ[NO_EXTENSION_ENV]
        else:
            os.environ[NO_EXTENSION_ENV] = before


def loops(n: int) -> dict:
    gyro, incl = inputs(n)
    G, I = gyro.tolist(), incl.tolist()

    def make(kf_factory, compiled):
        def loop():
            u = bound(kf_factory, compiled)
            for g, i in zip(G, I):
                u(g, i, DT)
        return loop

    variants = {
        "TiltKalman.update (random-walk drift, default)": lambda: TiltKalman(KalmanParams()),
        "TiltKalman.update (eq. (7), KalmanParams.paper())": lambda: TiltKalman(KalmanParams.paper()),
        "TiltKalman.update (gyro_timing='previous')": lambda: TiltKalman(gyro_timing="previous"),
        "AdaptiveTiltKalman.update (gate on)": lambda: AdaptiveTiltKalman(KalmanParams()),
    }
    out = {}
    for key, factory in variants.items():
        if enabled():
            out[key + " [C]"] = make(factory, True)
        out[key + " [closure]"] = make(factory, False)
    try:
        from vqf import VQF
    except ImportError:
        return out
    gyr = np.zeros((n, 3))
    gyr[:, 0] = np.radians(gyro)
    th = np.radians(incl)
    acc = np.stack([np.zeros(n), GRAVITY_MPS2 * np.sin(th), GRAVITY_MPS2 * np.cos(th)], axis=1)
    GY, AC = list(gyr), list(acc)  # the row arrays made beforehand: the calls alone are timed

    def loop_vqf():
        u = VQF(DT).update
        for g, a in zip(GY, AC):
            u(g, a)
    out["vqf VQF.update (C++, arrays made beforehand)"] = loop_vqf
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20_000, help="calls per loop (default 20,000)")
    ap.add_argument("--rounds", type=int, default=60, help="rounds; the best is reported (default 60)")
    args = ap.parse_args(argv)
    have_c = enabled()
    fns = loops(args.n)
    best = dict.fromkeys(fns, math.inf)
    gc.disable()
    try:
        for _ in range(args.rounds):
            for key, fn in fns.items():
                t0 = time.process_time()
                fn()
                best[key] = min(best[key], time.process_time() - t0)
    finally:
        gc.enable()
    ref = best.get("vqf VQF.update (C++, arrays made beforehand)")
    if not have_c:
        print("the compiled step is not built (or TILTFUSION_NO_EXTENSION is set): the closure only")
    rows = [k for k in best if not k.endswith("]")]
    for key in best:
        if key.endswith("]"):
            base = key.rsplit(" [", 1)[0]
            if base not in rows:
                rows.insert(len(rows) - (ref is not None), base)
    print(f"{'':52s} {'C ns':>7s} {'/ vqf':>6s} {'closure':>8s} {'/ vqf':>6s}")
    for row in rows:
        cells = []
        for kind in (" [C]", " [closure]") if not row.startswith("vqf") else ("",):
            sec = best.get(row + kind)
            cells.append(f"{sec / args.n * 1e9:7.0f} {sec / ref:6.2f}" if sec and ref else
                         f"{sec / args.n * 1e9:7.0f} {'':6s}" if sec else f"{'-':>7s} {'':6s}")
        print(f"{row:52s} " + "  ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
