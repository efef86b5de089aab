"""The 6-axis journey on simulated MPU-6050 logs: calibration accuracy and tilt accuracy,
in one run (issue 12, items 1, 6).

    python benchmarks/bench_imu_sim.py            # seeds 100-104 (held out: the code was shaped on 0-40)
    python benchmarks/bench_imu_sim.py --seeds 2  # quicker
    python benchmarks/bench_imu_sim.py --honesty  # also: NEES per condition, gyro scale, latency

Calibration: `calibrate_imu` on a 60-s still log per seed: the gyro bias error against
the log's mean true bias and its NEES (mean z^2, 1 is honest), the noise densities
against the preset, and on a six-face log the accelerometer offsets' error and NEES.

Tilt: inclination RMSE [deg] after 3 s on 60-s free-motion logs (`simulate imu`'s
motion: 3-D turns, sway, bumps, vibration, rest phases) of Tilt3D with its defaults and
tuned on the log (no truth), of the gyro alone (from the true first attitude), and of
Tilt3D on the same logs without the zero-g offset: the part of the error no run can
remove (only a six-face calibration measures it), and with the offset a six-face
calibration of the same part measured subtracted (what `filter --profile` does).

``--honesty`` (issue 12, item 2): the tilt NEES (mean squared tilt-error angle over the mean
tilt_std^2; 1 is honest) of Tilt3D with its defaults and tuned on the log, on 40-s logs of a
real-like sensor in five conditions (still, moving, bumped, vibrating at 25 Hz, 3 m/s^2, fast
turns at 200 deg/s, where the gyro's scale matters most; gyro
bias, walk and noise; the defaults' residual accelerometer bias, random signs), each with a
gyro scale-factor error drawn per axis from N(0, s^2) for s = 0, 0.1, 0.2 (the default
gyro_scale_std), 0.5 %: the NEES should sit near 1 where s equals gyro_scale_std and tell
how far off a wrong s is. Then the latency: the same conditions with readings that lag the
motion by 10 ms, RMSE of the filter and the smoother with and without it compensated.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2

from tiltfusion.tuning.calibrate import calibrate_imu
from tiltfusion.estimators import Tilt3D
from tiltfusion.estimators.latency import compensate_latency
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


SENSOR = dict(gyro_bias_dps=(0.5, -0.3, 0.2), gyro_noise_dps_per_sqrt_hz=0.005, acc_noise_mps2_per_sqrt_hz=0.004,
              gyro_bias_rw_dps_per_sqrt_s=0.0005)
CONDITIONS = {"still": dict(rate_dps=0, q0=(0.98, 0.1, 0.17, 0.0)), "moving": dict(rate_dps=60, sway_mps2=0.5),
              "bumped": dict(rate_dps=60, bumps_per_s=0.5, bump_mps=0.5),
              "vibrating": dict(rate_dps=30, vibration_mps2=3.0, vibration_hz=25.0),
              "fast turns": dict(rate_dps=200, sway_mps2=0.5)}
SCALES = (0.0, 0.001, 0.002, 0.005)


def condition_log(name: str, seed: int, scale_std: float = 0.002, latency_s: float = 0.0, seconds: float = 40):
    """A real-like sensor's log in one of CONDITIONS: the gyro's scale error per axis drawn
    from N(0, scale_std^2), the defaults' residual accelerometer bias with random signs."""
    rng = np.random.default_rng([seed, 12])
    scale = tuple(float(v) for v in scale_std * rng.standard_normal(3))
    log = simulate_imu(seconds, 200, ImuMotion(**CONDITIONS[name], **SENSOR, gyro_scale=scale, latency_s=latency_s),
                       seed=seed)
    log.acc += Tilt3D().params.acc_bias_mps2 * rng.choice([-1.0, 1.0], 3)
    return log


def bias_share(seeds) -> float:
    """The still logs' NEES if the tilt error were the residual accelerometer bias alone:
    |b across up|^2 / g^2 over the 2 (b/g)^2 tilt_std counts, per seed's signs, averaged (a
    bias of +-b per axis across a fixed up varies 0.45-1.42 with the signs)."""
    out = []
    for seed in seeds:
        rng = np.random.default_rng([seed, 12])
        rng.standard_normal(3)  # the scale draw condition_log makes first
        b = rng.choice([-1.0, 1.0], 3)
        u = quat_up(np.asarray(CONDITIONS["still"]["q0"], dtype=float)[None] / np.linalg.norm(
            CONDITIONS["still"]["q0"]))[0]
        out.append((b @ b - (b @ u) ** 2) / 2)
    return float(np.mean(out))


def honesty_tables(seeds) -> None:
    def nees(est, log):
        k = log.t > 5
        return float(np.mean(tilt_error_deg(est.up, log.up)[k] ** 2) / np.mean(est.tilt_std[k] ** 2))

    print(f"\n| tilt NEES, mean over seeds {seeds.start}-{seeds.stop - 1} (gyro scale error s per axis) | "
          + " | ".join(f"s = {100 * s:g} %" for s in SCALES) + " |")
    print("|---" * (len(SCALES) + 1) + "|")
    for name in CONDITIONS:
        for tuned in (False, True):
            cells = []
            for s in SCALES:
                vals = []
                for seed in seeds:
                    log = condition_log(name, seed, s)
                    p = tune_tilt3d(log.t, log.gyro, log.acc).params if tuned else None
                    vals.append(nees(Tilt3D(p).run(log.t, log.gyro, log.acc), log))
                cells.append(f"{np.mean(vals):.2f}")
            print(f"| {name}, {'tuned on the log' if tuned else 'defaults'} | " + " | ".join(cells) + " |")
        if name == "still":  # what the accelerometer bias's draws alone give (the filter's error ~0)
            print(f"| still, the residual bias's own share for these draws | {bias_share(seeds):.2f} "
                  f"(seeds 100-119: {bias_share(range(100, 120)):.2f}) | | | |")
    lat = 0.010
    print(f"\n| inclination RMSE after 5 s [deg], readings {1000 * lat:g} ms late | filter | filter, compensated | "
          "smoother | smoother, compensated |\n|---|---|---|---|---|")
    for name in CONDITIONS:
        cells = np.zeros(4)
        for seed in seeds:
            log = condition_log(name, seed, latency_s=lat)
            k = log.t > 5
            for j, (off, comp) in enumerate(((False, 0.0), (False, lat), (True, 0.0), (True, lat))):
                est = (Tilt3D().smooth if off else Tilt3D().run)(log.t, log.gyro, log.acc)
                compensate_latency(est, log.gyro, comp, offline=off)
                cells[j] += np.sqrt(np.mean(tilt_error_deg(est.up, log.up)[k] ** 2)) / len(seeds)
        print(f"| {name} | " + " | ".join(f"{c:.3f}" for c in cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--honesty", action="store_true")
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
    if args.honesty:
        honesty_tables(seeds)


if __name__ == "__main__":
    main()
