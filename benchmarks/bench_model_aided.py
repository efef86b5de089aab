"""Model-aided tilt on the MPU-6050 in closed loop, against issue 14's targets.

    python benchmarks/bench_model_aided.py

Prints: RMS tilt-estimate error in push and drive (model-aided over the best of the
adaptive filter and Tilt3D on the same IMU), the largest single push survived (bisection,
model-aided over perfect state), model-aided with h 30 % wrong, and the simulation speed
with the IMU at 200 Hz. Seed 0, LQR, robot `small`.
"""

import time

import numpy as np

from tiltfusion.sim.robot import BalanceScenario, Push, simulate_balance
from tiltfusion.sim.robot.imu import get_imu
from tiltfusion.sim.robot.imu_loop import _ModelAided, model_aided_for
from tiltfusion.sim.robot.model import RobotParams
from tiltfusion.sim.robot.robot_log import robot_dynamics
from tiltfusion.tuning.geometry_fit import identify_geometry

IMU = get_imu("mpu6050", height_m=0.12)


def rms(sc, est):
    return simulate_balance(sc, est, "lqr", "small", IMU, seed=0).metrics["rms_tilt_error_deg"]


def largest_push(est, lo=0.5, hi=3.0, steps=9):
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        kick = BalanceScenario("kick", "one push", 5.0, pushes=(Push(1.0, mid),))
        if simulate_balance(kick, est, "lqr", "small", IMU, seed=0).survived:
            lo = mid
        else:
            hi = mid
    return lo


class Logged(_ModelAided):
    """The model-aided filter balancing the robot, and the log a robot would record."""

    def reset(self):
        super().reset()
        self.rows = []

    def step(self, s, dt, truth):
        self.rows.append((s.gy, s.ax, s.az, s.wheel_rad))
        return super().step(s, dt, truth)


def tuned_from_log(guess, scenario="stop"):
    """Run `stop` (a start and a hard stop: `drive` has too little theta'' to tell h) with
    the wrong guess, record it, identify h and the scale from the log."""
    est = Logged(guess)
    run = simulate_balance(scenario, est, "lqr", "small", IMU, seed=5)
    d = np.array(est.rows)
    fit = identify_geometry(run.t, d[:, 0], d[:, 1], d[:, 2], d[:, 3], guess, dynamics=robot_dynamics("small"))
    return guess.replace(height_m=fit.height_m, height_std_m=fit.height_std_m, encoder_scale=fit.encoder_scale), fit


def main():
    wrong = model_aided_for(IMU, RobotParams(), height_m=0.12 * 1.3)
    tuned, fit = tuned_from_log(wrong)
    print(f"# tuned on a logged stop run from h = {wrong.height_m:.3f} m: h = {fit.height_m:.4f} "
          f"+- {fit.height_std_m:.4f} m, encoder scale {fit.encoder_scale:.4f} (truth 0.12 m, 1)\n")
    print("| what | value | target |\n|---|---:|---|")
    for sc in ("push", "drive", "stop", "slope"):
        ma = rms(sc, "model-aided")
        best = min(rms(sc, "adaptive"), rms(sc, "tilt3d"))
        print(f"| {sc}: RMS error model-aided / best(adaptive, tilt3d) | {ma:.3f} / {best:.3f} = {ma / best:.2f} | <= 0.5 |")
        mw, mt = rms(sc, wrong), rms(sc, tuned)
        print(f"| {sc}: RMS error with h +30 % / true h | {mw:.3f} / {ma:.3f} = {mw / ma:.2f} | within 1.10 |")
        print(f"| {sc}: RMS error tuned from the log / true h | {mt:.3f} / {ma:.3f} = {mt / ma:.2f} | within 1.10 |")
    pm, pp = largest_push("model-aided"), largest_push("perfect")
    print(f"| largest push model-aided / perfect [N s] | {pm:.3f} / {pp:.3f} = {pm / pp:.3f} | >= 0.97 |")
    pw, pt = largest_push(wrong), largest_push(tuned)
    print(f"| largest push with h +30 % / true h [N s] | {pw:.3f} / {pm:.3f} = {pw / pm:.3f} | within 10 % |")
    print(f"| largest push tuned from the log / true h [N s] | {pt:.3f} / {pm:.3f} = {pt / pm:.3f} | within 10 % |")
    t0 = time.perf_counter()
    r = simulate_balance("drive", "model-aided", "lqr", "small", IMU, seed=0)
    print(f"| closed-loop speed, IMU 200 Hz, model-aided (drive, 30 s) | {r.t[-1] / (time.perf_counter() - t0):.0f}x "
          f"real time | >= 50x |")
    r = simulate_balance("drive", "perfect", "lqr", "small", IMU, seed=0)
    print(f"| closed-loop speed, IMU 200 Hz, perfect state | {r.metrics['realtime_factor']:.0f}x real time | |")


if __name__ == "__main__":
    main()
