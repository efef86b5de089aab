"""The 6-axis journey on simulated MPU-6050 logs: calibration accuracy and tilt accuracy,
in one run (issue 12, items 1, 6).

    python benchmarks/bench_imu_sim.py            # seeds 100-104 (held out: the code was shaped on 0-40)
    python benchmarks/bench_imu_sim.py --seeds 2  # quicker

Calibration: `calibrate_imu` on a 60-s still log per seed: the gyro bias error against
the log's mean true bias and its NEES (mean z^2, 1 is honest), the noise densities
against the preset, and on a six-face log the accelerometer offsets' error and NEES.

Tilt: inclination RMSE [deg] after 3 s on 60-s free-motion logs (`simulate imu`'s
motion: 3-D turns, sway, bumps, vibration, rest phases) of Tilt3D with its defaults and
tuned on the log (no truth), of the gyro alone (from the true first attitude), and of
Tilt3D on the same logs without the zero-g offset: the part of the error no run can
remove (only a six-face calibration measures it), and with the offset a six-face
calibration of the same part measured subtracted (what `filter --profile` does).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2

from tiltfusion.tuning.calibrate import calibrate_imu
from tiltfusion.estimators import Tilt3D
from tiltfusion.sim.imu import ImuMotion, cli_motion, get_imu_sensor, quat_exp, quat_mul, quat_up, simulate_imu, tilt_error_deg
from tiltfusion.tuning.tune3d import tune_tilt3d

FACES = np.vstack([np.eye(3), -np.eye(3)])


def gyro_only_up(t, gyro, q0):
    q = np.empty((len(t), 4))
    q[0] = q0
    steps = quat_exp(np.radians(gyro) * np.diff(t, prepend=t[0])[:, None])
    for k in range(1, len(t)):
        q[k] = quat_mul(q[k - 1], steps[k])
    return quat_up(q)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    seeds = range(100, 100 + args.seeds)
    part = get_imu_sensor("mpu6050")
    zg, za, dens_g, dens_a, err_b = [], [], [], [], []
    rows = {k: [] for k in ("Tilt3D defaults", "Tilt3D tuned on the log",
                            "Tilt3D defaults, six-face calibrated offset subtracted", "gyro alone",
                            "Tilt3D defaults, no zero-g offset")}
    for seed in seeds:
        still = simulate_imu(60, 100, ImuMotion(rate_dps=0.0, q0=(1, 0, 0, 0), sensor=part), seed=seed)
        cal = calibrate_imu(still.t, still.gyro, still.acc)
        for k in range(3):
            b = cal.gyro_bias_dps[k]
            err_b.append(b.value - still.bias[:, k].mean())
            zg.append(err_b[-1] / b.std)
            dens_g.append(cal.gyro_noise_dps_per_sqrt_hz[k].value / part.gyro_noise_dps_per_sqrt_hz - 1)
            dens_a.append(cal.acc_noise_mps2_per_sqrt_hz[k].value / part.acc_noise_mps2_per_sqrt_hz - 1)
        six = simulate_imu(120, 100, ImuMotion(rate_dps=0.0, q0=(1, 0, 0, 0), sensor=part), seed=seed)
        acc = six.acc - [0, 0, GRAVITY_MPS2]
        per = 2000
        for k, up in enumerate(FACES):
            acc[k * per:(k + 1) * per + (k == 5)] += GRAVITY_MPS2 * up
        cal6 = calibrate_imu(six.t, six.gyro, acc)
        za += [(cal6.acc_bias_mps2[k].value - six.acc_bias[k]) / cal6.acc_bias_mps2[k].std for k in range(3)]

        m = cli_motion("free", 60)
        log = simulate_imu(60, 100, m, seed=seed)
        clean = simulate_imu(60, 100, dataclasses.replace(m, sensor=dataclasses.replace(part, acc_bias_std_mg=0.0)),
                             seed=seed)
        late = log.t > 3

        def rmse(up, truth):
            return float(np.sqrt(np.mean(tilt_error_deg(up, truth)[late] ** 2)))

        rows["Tilt3D defaults"].append(rmse(Tilt3D().run(log.t, log.gyro, log.acc).up, log.up))
        tuned = tune_tilt3d(log.t, log.gyro, log.acc).params
        rows["Tilt3D tuned on the log"].append(rmse(Tilt3D(tuned).run(log.t, log.gyro, log.acc).up, log.up))
        off = np.array([m.value for m in cal6.acc_bias_mps2])  # the same part (seed): its offsets
        rows["Tilt3D defaults, six-face calibrated offset subtracted"].append(
            rmse(Tilt3D().run(log.t, log.gyro, log.acc - off).up, log.up))
        rows["gyro alone"].append(rmse(gyro_only_up(log.t, log.gyro, log.quat[0]), log.up))
        rows["Tilt3D defaults, no zero-g offset"].append(rmse(Tilt3D().run(clean.t, clean.gyro, clean.acc).up,
                                                              clean.up))
    n = len(seeds)
    print(f"simulated MPU-6050, seeds {seeds.start}-{seeds.stop - 1} ({n} each)\n")
    print("| calibration (60-s still log; six faces for the offsets) | figure |")
    print("|---|---|")
    print(f"| gyro bias error, RMS [deg/s] | {math.sqrt(np.mean(np.square(err_b))):.2g} |")
    print(f"| gyro bias NEES (mean z^2) | {np.mean(np.square(zg)):.2f} |")
    print(f"| gyro noise density, worst error | {100 * np.max(np.abs(dens_g)):.1f} % |")
    print(f"| accelerometer noise density, worst error | {100 * np.max(np.abs(dens_a)):.1f} % |")
    print(f"| accelerometer offset NEES (mean z^2, six faces) | {np.mean(np.square(za)):.2f} |")
    print("\n| inclination RMSE after 3 s, 60-s free motion [deg] | mean | worst |")
    print("|---|---|---|")
    for k, v in rows.items():
        print(f"| {k} | {np.mean(v):.3f} | {np.max(v):.3f} |")


if __name__ == "__main__":
    main()
