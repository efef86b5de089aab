"""Speed of the closed-loop balance simulation: simulated seconds per wall-clock second.

    python benchmarks/bench_balance.py              # every scenario x estimator, best of 3
    python benchmarks/bench_balance.py --repeats 1  # quicker
    python benchmarks/bench_balance.py --sensors mpu6050  # the MEMS IMU at 200 Hz (issue 14: >= 50x)

The target (issue 4) is at least 50x real time, i.e. a 60 s run in about a second. Each
figure is the best of a few repeats (the machine is shared); the time covers the whole
loop: sensors, estimator, controller and the robot's RK4 sub-steps, not the plots.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time

from tiltfusion.robot import SCENARIOS, simulate_balance

ESTIMATORS = ("kalman", "complementary", "inclinometer", "gyro")
IMU_ESTIMATORS = ("kalman", "adaptive", "tilt3d", "model-aided", "perfect")
TARGET = 50.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--controller", default="lqr")
    ap.add_argument("--sensors", default="paper", help="paper (50 Hz) or mpu6050 (the MEMS IMU at 200 Hz)")
    args = ap.parse_args(argv)
    estimators = IMU_ESTIMATORS if args.sensors == "mpu6050" else ESTIMATORS
    print(f"# balance loop speed, {platform.python_implementation()} {platform.python_version()}, "
          f"controller {args.controller}, sensors {args.sensors}, best of {args.repeats}")
    print(f"{'scenario':10s} {'estimator':14s} {'sim [s]':>8s} {'wall [s]':>9s} {'x real time':>12s}")
    total_sim = total_wall = 0.0
    worst = float("inf")
    for sc in SCENARIOS:
        for est in estimators:
            best = float("inf")
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                run = simulate_balance(sc, est, args.controller, sensors=args.sensors, seed=0)
                best = min(best, time.perf_counter() - t0)
            sim = float(run.t[-1])
            total_sim += sim
            total_wall += best
            if sim >= 10.0:  # runs that fall in a second are dominated by set-up, not the loop
                worst = min(worst, sim / best)
            print(f"{sc:10s} {est:14s} {sim:8.2f} {best:9.3f} {sim / best:11.0f}x")
    stand = min(_timed("stand") for _ in range(args.repeats))
    print(f"\nall runs: {total_sim:.0f} s simulated in {total_wall:.2f} s: {total_sim / total_wall:.0f}x real time")
    print(f"slowest run of 10 s or more: {worst:.0f}x; a 60 s stand with the Kalman filter: {stand:.2f} s")
    ok = worst >= TARGET
    print(f"target >= {TARGET:.0f}x real time: {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


def _timed(scenario: str) -> float:
    t0 = time.perf_counter()
    simulate_balance(scenario, "kalman", seed=0)
    return time.perf_counter() - t0


if __name__ == "__main__":
    sys.exit(main())
