"""Tilt3D.update from Python, one sample at a time, beside vqf's VQF.update (its C++ core
called from Python) and the numba call of the same compiled step through the dispatcher,
all in one process and one run (issue 12 item 5: <= 2 us a sample on this machine).

    python benchmarks/bench_update3d.py            # 200,000 calls, best of 7
    python benchmarks/bench_update3d.py --n 20000  # a smoke run

Each figure is the best of the repeats of n calls on a realistic stream (a moving, noisy
6-axis log at 200 Hz, so the updates act), in CPU time; the ratio to vqf is measured in the same run.
``Tilt3D.update`` is timed as an install with a compiler runs it (the C extension calling the
compiled step, estimators/extension.py) and as the Python closure it falls back to.
"""

from __future__ import annotations

import argparse
import os
import time
import timeit

import numpy as np

from tiltfusion.estimators.extension import NO_EXTENSION_ENV, enabled
from tiltfusion.estimators.tilt3d import Tilt3D
from tiltfusion.sim.imu import ImuMotion, simulate_imu


def best_us(fn, n: int, repeat: int) -> float:
    # CPU time: on a shared machine wall time counts the others' work too
    return min(timeit.repeat(fn, number=1, repeat=repeat, timer=time.process_time)) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    log = simulate_imu(a.n / 200.0, 200, ImuMotion(rate_dps=60, sway_mps2=0.5, gyro_bias_dps=(0.5, -0.3, 0.2),
                                                   gyro_noise_dps_per_sqrt_hz=0.01,
                                                   acc_noise_mps2_per_sqrt_hz=0.002), seed=0)
    n = len(log.t)
    dt = float(np.median(np.diff(log.t)))
    rows = [tuple(map(float, (*g, *acc))) for g, acc in zip(log.gyro, log.acc)]
    have_c = enabled()
    os.environ[NO_EXTENSION_ENV] = "1"
    f = Tilt3D()  # the Python closure around the compiled step
    del os.environ[NO_EXTENSION_ENV]
    fc = Tilt3D() if have_c else None  # the extension calling it from C
    f.update(*rows[0], dt)  # compiles, or loads numba's cache

    def loop(filt):
        def run():
            up = filt.update
            for gx, gy, gz, ax, ay, az in rows:
                up(gx, gy, gz, ax, ay, az, dt)
        return run

    from tiltfusion.estimators.tilt3d_compiled import compiled

    buf = f._buf

    def dispatcher_loop():  # the same compiled step through numba's dispatcher (type checks per call)
        step = compiled("update_one")
        for gx, gy, gz, ax, ay, az in rows:
            step(buf, gx, gy, gz, ax, ay, az, dt)

    out = {}
    if fc is not None:
        out["Tilt3D.update"] = best_us(loop(fc), n, a.repeat)
    else:
        print("the extension is not built (or TILTFUSION_NO_EXTENSION is set): the closure only")
    out["  (the Python closure, without the extension)"] = best_us(loop(f), n, a.repeat)
    if fc is None:
        out["Tilt3D.update"] = out["  (the Python closure, without the extension)"]
    out["  (numba dispatcher call of the same step)"] = best_us(dispatcher_loop, n, a.repeat)
    try:
        from vqf import VQF

        v = VQF(dt)
        arr = [(np.radians(np.array(r[:3])), np.array(r[3:])) for r in rows]

        def vqf_loop():
            up = v.update
            for g, acc in arr:
                up(g, acc)

        out["vqf VQF.update (C++)"] = best_us(vqf_loop, n, a.repeat)
    except ImportError:
        print("vqf not installed: pip install -e '.[peers]'")
    print(f"{n} samples, best of {a.repeat}, one process")
    for name, us in out.items():
        print(f"{name:45s} {us:6.3f} us/sample")
    if "vqf VQF.update (C++)" in out:
        print(f"{'Tilt3D.update / VQF.update':45s} {out['Tilt3D.update'] / out['vqf VQF.update (C++)']:6.2f}")
        print(f"{'  closure / VQF.update':45s} "
              f"{out['  (the Python closure, without the extension)'] / out['vqf VQF.update (C++)']:6.2f}")
    target = 2.0
    print(f"target Tilt3D.update <= {target} us: {'met' if out['Tilt3D.update'] <= target else 'MISSED'}")


if __name__ == "__main__":
    main()
