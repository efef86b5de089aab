"""The streaming step from Python: ``TiltKalman.update`` beside vqf's C++ ``VQF.update``, one process.

    python benchmarks/bench_update.py             # 20,000 calls each, best of 60 rounds

Issue 12's target: ``TiltKalman.update`` called from a Python loop at or below vqf's
``update`` (a C++ call with two 3-element float64 arrays made beforehand). The loops take
turns within each round, so a burst of load from elsewhere hits them alike; the figure is
the best round in CPU time (process_time: on a shared machine wall time counts the others'
work too), garbage collector off (as in timeit). ``benchmarks/run.py`` times the same
loop beside filterpy and a C loop on 1M samples.
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time

import numpy as np

from tiltfusion import AdaptiveTiltKalman, KalmanParams, TiltKalman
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


def loops(n: int) -> dict:
    gyro, incl = inputs(n)
    G, I = gyro.tolist(), incl.tolist()

    def make(kf_factory):
        def loop():
            u = kf_factory().update
            for g, i in zip(G, I):
                u(g, i, DT)
        return loop

    out = {
        "TiltKalman.update (random-walk drift, default)": make(lambda: TiltKalman(KalmanParams())),
        "TiltKalman.update (eq. (7), KalmanParams.paper())": make(lambda: TiltKalman(KalmanParams.paper())),
        "TiltKalman.update (gyro_timing='previous')": make(lambda: TiltKalman(gyro_timing="previous")),
        "AdaptiveTiltKalman.update (gate on)": make(lambda: AdaptiveTiltKalman(KalmanParams())),
    }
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
    print(f"{'':52s} {'ns/call':>8s} {'/ vqf':>6s}")
    for key, sec in best.items():
        ns = sec / args.n * 1e9
        ratio = f"{sec / ref:6.2f}" if ref else ""
        print(f"{key:52s} {ns:8.0f} {ratio}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
