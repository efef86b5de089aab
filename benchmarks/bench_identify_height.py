"""How well `identify_geometry` (`tiltfusion tune ROBOTLOG`) finds the accelerometer's height
and the encoders' scale, and whether their standard errors hold.

    python benchmarks/bench_identify_height.py [scenario ...]

Seeded logs (LQR balancing on the true state, MPU-6050, robot `small`) of push, drive and
stop, fitted from a guess of h 30 % low. Three sets, printed apart:

* shaping: h = 0.08, 0.12, 0.2 m at 100, 200 and 500 Hz, seeds 1 and 2 (18 logs a scenario):
  the fit's terms were chosen looking at these;
* held out: h = 0.1, 0.15 m at 150 and 1000 Hz, seed 9 with the 0.04 m wheels and seed 10
  with 0.05 m wheels (8 logs a scenario), never looked at while shaping;
* gyro scale: h = 0.15 m at 200 Hz, seeds 11 and 12, the gyro reading 0.5 % and 2 % high,
  fitted stating that much as the gyro's scale uncertainty (``gyro_scale_std``; the two
  sets above have an exact gyro and state 0, so their σ hold without that term).

Per log h, its standard error, the error in % and z = (h - h_true) / std, and the same for
the encoder scale (the logs' encoders are exact: true scale 1); per scenario and set the
largest |error| of h, the RMS z of h and of the scale (honest: about 1) and the scale's
mean error against its RMS standard error (a bias would show as a mean beyond it).
"""

import os
import sys

import numpy as np

from tiltfusion.errors import ParameterError
from tiltfusion.tuning.geometry_fit import identify_geometry
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from helpers import recorded_balance  # noqa: E402 (the tests' recorder: one place for it)
from tiltfusion.sim.robot.imu import get_imu  # noqa: E402
from tiltfusion.sim.robot.imu_loop import model_aided_for  # noqa: E402
from tiltfusion.sim.robot.model import RobotParams  # noqa: E402
from tiltfusion.sim.robot.robot_log import robot_dynamics  # noqa: E402

SHAPING = [(h, rate, seed, 0.04) for h in (0.08, 0.12, 0.2) for rate in (100.0, 200.0, 500.0) for seed in (1, 2)]
HELD_OUT = [(h, rate, seed, radius) for h in (0.1, 0.15) for rate in (150.0, 1000.0)
            for seed, radius in ((9, 0.04), (10, 0.05))]
GYRO_SCALE = [(0.15, 200.0, seed, 0.04, gs) for gs in (0.005, 0.02) for seed in (11, 12)]


def fit_one(sc, h, rate, seed, radius, gyro_scale=0.0):
    rp = RobotParams().replace(wheel_radius_m=radius)
    imu = get_imu("mpu6050", height_m=h, rate_hz=rate, gyro_scale_error=gyro_scale)
    run, d = recorded_balance(sc, imu, seed=seed, robot=rp)
    return identify_geometry(run.t, *d[:, :4].T, model_aided_for(imu, rp, height_m=0.7 * h),
                             dynamics=robot_dynamics(rp), gyro_scale_std=gyro_scale)


def main(scenarios):
    print("| set | scenario | h [m] | rate [Hz] | seed | wheel r [m] | fit h [m] | std [m] | error | z | scale | "
          "scale std | scale z |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    summary = {}
    sets = [("shaping", [c + (0.0,) for c in SHAPING]), ("held out", [c + (0.0,) for c in HELD_OUT]),
            ("gyro scale", GYRO_SCALE)]
    for name, cases in sets:
        for sc in scenarios:
            for h, rate, seed, radius, gs in cases:
                row = f"| {name}{f' {100 * gs:g} %' if gs else ''} | {sc} | {h} | {rate:.0f} | {seed} | {radius} |"
                try:
                    f = fit_one(sc, h, rate, seed, radius, gs)
                except ParameterError as e:
                    print(f"{row} refused: {e} ||||||")
                    summary.setdefault((name, sc), []).append((np.nan,) * 5)
                    continue
                err, z = (f.height_m - h) / h, (f.height_m - h) / f.height_std_m
                z_scale = (f.encoder_scale - 1.0) / f.encoder_scale_std
                summary.setdefault((name, sc), []).append((err, z, z_scale, f.encoder_scale - 1.0,
                                                           f.encoder_scale_std))
                print(f"{row} {f.height_m:.4f} | {f.height_std_m:.4f} | {100 * err:+.1f} % | {z:+.1f} | "
                      f"{f.encoder_scale:.4f} | {f.encoder_scale_std:.4f} | {z_scale:+.1f} |", flush=True)
    print("\n| set | scenario | logs fitted | largest abs error of h | RMS z of h | RMS z of the scale | "
          "scale's mean error / RMS std |\n|---|---|---|---|---|---|---|")
    for (name, sc), v in summary.items():
        a = np.array(v)
        ok = np.isfinite(a[:, 0])
        a = a[ok]
        print(f"| {name} | {sc} | {ok.sum()}/{len(ok)} | {100 * np.max(np.abs(a[:, 0])):.1f} % | "
              f"{np.sqrt(np.mean(a[:, 1] ** 2)):.2f} | {np.sqrt(np.mean(a[:, 2] ** 2)):.2f} | "
              f"{100 * np.mean(a[:, 3]):+.2f} % / {100 * np.sqrt(np.mean(a[:, 4] ** 2)):.2f} % |")


if __name__ == "__main__":
    main(sys.argv[1:] or ("push", "drive", "stop"))
