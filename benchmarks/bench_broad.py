"""BROAD benchmark: tiltfusion's 3-D tilt filter and smoother beside vqf, offlineVQF,
imufusion and ahrs' Madgwick, accuracy and batch cost in one run.

    python benchmarks/bench_broad.py                       # the sample trials in ../shared/data/broad
    python benchmarks/bench_broad.py DIR_OR_FILES... --json out.json --plot out.png
    python benchmarks/bench_broad.py --sensitivity         # also: the defaults' neighbourhood
    python benchmarks/bench_broad.py --loo                 # also: the leave-one-out rule for the defaults

The same as `tiltfusion bench broad`, plus ``--sensitivity``: the online filter and the
smoother with each default halved and doubled (one at a time), to show how flat the
defaults sit; one set of parameters for every trial, nothing tuned per trial; and
``--loo``: the rule the defaults must pass, as there are only four shipped trials: for
each trial, choose the accuracy parameters (a grid about the defaults) on the other three
and on simulated logs (still, moving, bumped, vibrating; relative RMSE, equal weight per
log), then score the held-out trial. The mean held-out RMSE is the honest figure for
trials the defaults were not shaped on.

The ``+latency`` rows (as in `tiltfusion bench broad`): the IMU's readings lag the optical
reference (2.4 ms); the rule for that one number: each trial's latency is fitted (0-10 ms,
0.1-ms steps) on the other trials' reference only, then compensated on the held-out trial
(tiltfusion.estimators.latency). Simulated logs cannot choose it (it belongs to the
recording); simulated logs with a known lag check the compensation (tests/test_latency.py,
bench_imu_sim.py --honesty).
BROAD: Laidig et al., Data 6(7):72, 2021, doi:10.3390/data6070072, CC BY 4.0.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tiltfusion.experiments.broad import ATTRIBUTION, find_trials, format_table, inclination_error_deg, load_trial, plot_bars, run_benchmark, write_json
from tiltfusion.estimators.tilt3d import Tilt3D, Tilt3DParams

DEFAULT_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
VARIED = ("gyro_noise_dps_per_sqrt_hz", "bias_rw_dps_per_sqrt_s", "vel_noise_mps_per_sqrt_hz", "vel_tau_s",
          "acc_tilt_noise_deg_per_sqrt_hz")


def sensitivity(paths) -> list[tuple[str, float, float]]:
    """(setting, online mean RMSE, offline mean RMSE) for the defaults and each one halved/doubled."""
    trials = [load_trial(p) for p in find_trials(paths)]

    def score(params: Tilt3DParams) -> tuple[float, float]:
        on, off = [], []
        for tr in trials:
            for out, fn in ((on, Tilt3D(params).run), (off, Tilt3D(params).smooth)):
                e = inclination_error_deg(fn(tr.t, tr.gyro, tr.acc).quat, tr.quat_ref)[tr.scored]
                out.append(np.sqrt(np.mean(e ** 2)))
        return float(np.mean(on)), float(np.mean(off))

    base = Tilt3DParams()
    rows = [("defaults", *score(base))]
    for name in VARIED:
        for factor in (0.5, 2.0):
            rows.append((f"{name} x{factor:g}", *score(base.replace(**{name: getattr(base, name) * factor}))))
    rows.append(("rest=False", *score(base.replace(rest=False))))
    return rows


LOO_GRID = {"acc_tilt_noise_deg_per_sqrt_hz": (0.25, 0.5, 1.0), "vel_noise_mps_per_sqrt_hz": (0.005, 0.01, 0.02),
            "acc_mag_weight": (0.5, 1.0, 2.0)}


def _sim_logs():
    """Simulated logs with truth for the rule: the four conditions of tests/test_tilt3d.py."""
    from tiltfusion.sim.imu import ImuMotion, simulate_imu

    sensor = dict(gyro_bias_dps=(0.5, -0.3, 0.2), gyro_noise_dps_per_sqrt_hz=0.005, acc_noise_mps2_per_sqrt_hz=0.004,
                  gyro_bias_rw_dps_per_sqrt_s=0.0005)
    logs = []
    for k, m in enumerate((ImuMotion(rate_dps=0, q0=(0.98, 0.1, 0.17, 0.0), **sensor),
                           ImuMotion(rate_dps=60, sway_mps2=0.5, **sensor),
                           ImuMotion(rate_dps=60, bumps_per_s=0.5, bump_mps=0.5, **sensor),
                           ImuMotion(rate_dps=30, **sensor))):
        log = simulate_imu(30, 200, m, seed=50 + k)
        if k == 3:
            log.acc += 3.0 * np.sin(2 * np.pi * 25 * log.t)[:, None] * np.array([0.6, 0.48, 0.64])
        logs.append(log)
    return logs


def leave_one_out(paths) -> list[tuple[str, dict, float, float]]:
    """(held-out trial, parameters chosen without it, its RMSE with them, with the defaults)."""
    import itertools

    from tiltfusion.sim.imu import tilt_error_deg

    trials = [load_trial(p) for p in find_trials(paths)]
    sims = _sim_logs()
    names = list(LOO_GRID)
    grid = [dict(zip(names, v)) for v in itertools.product(*LOO_GRID.values())]

    def rmse_trial(params, tr):
        e = inclination_error_deg(Tilt3D(params).run(tr.t, tr.gyro, tr.acc).quat, tr.quat_ref)[tr.scored]
        return float(np.sqrt(np.mean(e ** 2)))

    def rmse_sim(params, log):
        e = tilt_error_deg(Tilt3D(params).run(log.t, log.gyro, log.acc).up, log.up)[log.t > 5]
        return float(np.sqrt(np.mean(e ** 2)))

    base = Tilt3DParams()
    table = {i: [rmse_trial(base.replace(**g), tr) for tr in trials] for i, g in enumerate(grid)}
    sim = {i: [rmse_sim(base.replace(**g), lg) for lg in sims] for i, g in enumerate(grid)}
    ref_t = [rmse_trial(base, tr) for tr in trials]
    ref_s = [rmse_sim(base, lg) for lg in sims]
    rows = []
    for h, tr in enumerate(trials):
        def cost(i):
            rel = [table[i][j] / ref_t[j] for j in range(len(trials)) if j != h]
            rel += [sim[i][j] / ref_s[j] for j in range(len(sims))]
            return float(np.mean(rel))

        best = min(table, key=cost)
        rows.append((tr.name, grid[best], table[best][h], ref_t[h]))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="*", default=[str(DEFAULT_DIR)])
    ap.add_argument("--json")
    ap.add_argument("--plot")
    ap.add_argument("--sensitivity", action="store_true")
    ap.add_argument("--loo", action="store_true")
    args = ap.parse_args()
    res = run_benchmark(args.paths)
    print(format_table(res))
    if args.json:
        write_json(res, args.json)
    if args.plot:
        plot_bars(res, args.plot)
    if args.sensitivity:
        print("\n| setting | online mean [deg] | offline mean [deg] |\n|---|---|---|")
        for name, on, off in sensitivity(args.paths):
            print(f"| {name} | {on:.3f} | {off:.3f} |")
        print(f"\n{ATTRIBUTION}.")
    if args.loo:
        rows = leave_one_out(args.paths)
        print("\n| held-out trial | chosen without it | its RMSE [deg] | defaults [deg] |\n|---|---|---|---|")
        for name, g, r, d in rows:
            print(f"| {name} | " + ", ".join(f"{k}={v:g}" for k, v in g.items()) + f" | {r:.3f} | {d:.3f} |")
        print(f"\nLeave-one-out mean (online, trials the choice did not see): {np.mean([r[2] for r in rows]):.3f} deg; "
              f"the defaults on the same trials: {np.mean([r[3] for r in rows]):.3f} deg.\n{ATTRIBUTION}.")


if __name__ == "__main__":
    main()
