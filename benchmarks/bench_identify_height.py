"""How well `identify_geometry` (`tiltfusion tune ROBOTLOG`) finds the accelerometer's height.

    python benchmarks/bench_identify_height.py [scenario ...]

Seeded logs (LQR balancing on the true state, MPU-6050, robot `small`) of push, drive and
stop at 100, 200 and 500 Hz with h = 0.08, 0.12, 0.2 m, fitted from a guess 30 % low.
Prints h, its standard error, the error in % and z = (h - h_true) / std per log, and per
scenario the largest |error| and the RMS of z (honest: about 1), for h and for the encoder scale
(true scale 1). Target: within 10 %.
"""

import sys

import numpy as np

from tiltfusion.errors import ParameterError
import os

from tiltfusion.tuning.geometry_fit import RobotDynamics, identify_geometry
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from helpers import recorded_balance  # noqa: E402 (the tests' recorder: one place for it)
from tiltfusion.sim.robot.imu import get_imu
from tiltfusion.sim.robot.imu_loop import model_aided_for
from tiltfusion.sim.robot.model import RobotParams


FULL = os.environ.get("LINEAR") is None


def robot_dynamics_of(rp):
    from tiltfusion.sim.robot.model import RobotModel

    m = RobotModel(rp)
    return RobotDynamics(m.m11, m.m22, m.mlr, m.two_nJ, m.mgl, m.r)


def main(scenarios):
    print("| scenario | h [m] | rate [Hz] | seed | fit h [m] | std [m] | error | z | scale | scale std | scale z |\n|---|---|---|---|---|---|---|---|---|---|---|")
    summary = {}
    for sc in scenarios:
        for h in (0.08, 0.12, 0.2):
            for rate in (100.0, 200.0, 500.0):
                for seed in (1, 2):
                    imu = get_imu("mpu6050", height_m=h, rate_hz=rate)
                    run, d = recorded_balance(sc, imu, seed=seed)
                    try:
                        f = identify_geometry(run.t, *d[:, :4].T, model_aided_for(imu, RobotParams(), height_m=0.7 * h),
                                              dynamics=robot_dynamics_of(RobotParams()) if FULL else None)
                    except ParameterError as e:
                        print(f"| {sc} | {h} | {rate:.0f} | {seed} | refused: {e} |||||||")
                        summary.setdefault(sc, []).append((np.nan, np.nan, np.nan))
                        continue
                    err, z = (f.height_m - h) / h, (f.height_m - h) / f.height_std_m
                    z_scale = (f.encoder_scale - 1.0) / f.encoder_scale_std  # the logs' encoders are exact
                    summary.setdefault(sc, []).append((err, z, z_scale))
                    print(f"| {sc} | {h} | {rate:.0f} | {seed} | {f.height_m:.4f} | {f.height_std_m:.4f} | "
                          f"{100 * err:+.1f} % | {z:+.1f} | {f.encoder_scale:.4f} | {f.encoder_scale_std:.4f} | {z_scale:+.1f} |")
    print("\n| scenario | logs fitted | largest abs error | RMS z | RMS z of the encoder scale |\n|---|---|---|---|---|")
    for sc, v in summary.items():
        a = np.array(v)
        ok = np.isfinite(a[:, 0])
        print(f"| {sc} | {ok.sum()}/{len(a)} | {100 * np.max(np.abs(a[ok, 0])):.1f} % | "
              f"{np.sqrt(np.mean(a[ok, 1] ** 2)):.2f} | {np.sqrt(np.mean(a[ok, 2] ** 2)):.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ("push", "drive", "stop"))
