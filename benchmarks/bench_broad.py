"""BROAD benchmark: tiltfusion's 3-D tilt filter and smoother beside vqf, offlineVQF,
imufusion and ahrs' Madgwick, accuracy and batch cost in one run.

    python benchmarks/bench_broad.py                       # the sample trials in ../shared/data/broad
    python benchmarks/bench_broad.py DIR_OR_FILES... --json out.json --plot out.png
    python benchmarks/bench_broad.py --sensitivity         # also: the defaults' neighbourhood

The same as `tiltfusion bench broad`, plus ``--sensitivity``: the online filter and the
smoother with each default halved and doubled (one at a time), to show how flat the
defaults sit; one set of parameters for every trial, nothing tuned per trial.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="*", default=[str(DEFAULT_DIR)])
    ap.add_argument("--json")
    ap.add_argument("--plot")
    ap.add_argument("--sensitivity", action="store_true")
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


if __name__ == "__main__":
    main()
