"""Calibration and tuning accuracy (issues 3 and 9) and the tuning time, in tables.

    python benchmarks/bench_tuning.py                  # everything, seeds 0-2: a few minutes
    python benchmarks/bench_tuning.py --part heldout   # issue 9's targets on the held-out logs
    python benchmarks/bench_tuning.py --seeds 1        # one seed, quicker

Held-out part (issue 9): the logs of ``tiltfusion.sim.heldout`` (a simulator written apart
from sensors.py: white and correlated noise, a 0.1-s lag, irregular steps with dropped
rows, 500 Hz, a thermal bias ramp, a clipping gyro, the issue's case 1), self-tuned with
no truth and no profile, against the exact-model filter (the simulation's true model run
as the filter); the Arduino defaults beside it; NEES and NIS of the self-tuned filter,
the identified noise levels and lag against the truth, and what the 2-state structure
costs under the identified model (the model-matched filter pays where it exceeds 1.05).

For each scenario (static, dynamic, balance on the `paper` sensors) the angle RMSE after
the 1-s lock-on of: the auto-tuned filter (no ground truth, no profile: what `tiltfusion
filter` does by itself), the filter tuned with a calibrated profile (`calibrate` on a 60-s
static log, then `tune`), the true-noise reference, the best filter of this model
(minimum RMSE on the truth, `--truth`), the paper-style hand values, the Arduino
defaults, the naive innovation MLE of the [angle, drift] model, and the RTS smoother
beside its filter. Then the identified noise levels against the simulator's truth and
the time to tune a 5-minute log at 50 Hz. docs/tuning.md explains every row.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from tiltfusion import PRESETS, KalmanParams, TiltKalman, simulate
from tiltfusion.tuning.calibrate import apply_calibration, calibrate
from tiltfusion.io.robot_profile import Profile, calibration_table, read_profile, tuning_inputs
from tiltfusion.estimators.rts import smooth
from tiltfusion.tuning.selftune import angle_rmse, naive_innovation_mle, true_noise_reference, tune

PAPER = PRESETS["paper"]
SCENARIOS = ("static", "dynamic", "balance")


def heldout(seeds) -> None:
    """Issue 9's targets table on the held-out logs."""
    from tiltfusion.sim.heldout import SCENARIOS as HELD_OUT, score, simulate_log

    med = lambda xs: float(np.median(xs))  # noqa: E731
    print(f"## Self-tuning on held-out logs (tiltfusion.sim.heldout), median of seeds 0-{len(seeds) - 1}\n")
    print("| log | exact 2-state | auto / exact-model | Arduino / exact-model | NEES | NIS | q_angle err | "
          "incl_var err | lag err | 2-state cost | choice |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    miss = []
    for name, spec in HELD_OUT.items():
        rows = []
        for seed in seeds:
            log = simulate_log(name, seed)
            sc = score(log)
            keep = log.t >= 1.0
            ard = TiltKalman(KalmanParams.arduino()).run(log.t, log.gyro, log.incl).angle
            ard_rmse = float(np.sqrt(np.mean((ard[keep] - log.true_angle[keep]) ** 2)))
            rows.append((sc.ratio, ard_rmse / sc.exact_rmse_deg, sc.nees, sc.nis, sc.identified["q_angle"],
                         sc.identified["incl_var"], sc.identified["incl_lag_s"], sc.result.cost_ratio,
                         sc.result.choice))
        col = lambda j: [r[j] for r in rows]  # noqa: E731
        ratio, nees, nis = med(col(0)), med(col(2)), med(col(3))
        lag = f"{100 * med(col(6)):+.1f} %" if spec.incl_lag_s > 0 else "(none)"
        print(f"| {name} | {'yes' if spec.exact_two_state else 'no'} | {ratio:.3f} | {med(col(1)):.2f} | "
              f"{nees:.2f} | {nis:.2f} | {100 * med(col(4)):+.0f} % | {100 * med(col(5)):+.1f} % | {lag} | "
              f"{med(col(7)):.3g} | {'/'.join(sorted(set(col(8))))} |")
        if spec.exact_two_state and ratio > 1.02:
            miss.append(f"{name}: auto/exact {ratio:.3f} > 1.02")
        if not 0.7 <= nees <= 1.4:
            miss.append(f"{name}: NEES {nees:.2f} outside [0.7, 1.4]")
        if not 0.8 <= nis <= 1.25:
            miss.append(f"{name}: NIS {nis:.2f} outside [0.8, 1.25]")
        if abs(med(col(5))) > 0.10 or (spec.incl_lag_s > 0 and abs(med(col(6))) > 0.10):
            miss.append(f"{name}: identified inclinometer noise or lag beyond 10 %")
    print("\ntargets (issue 9): auto/exact <= 1.02 where the 2-state structure is exact; NEES in [0.7, 1.4] "
          "and NIS in [0.8, 1.25] on every log; noise levels and lag within 10 %")
    print("missed: " + ("; ".join(miss) if miss else "none"))
    print("\n| tuning a 5-min 50 Hz log, warm | wall s | CPU s | target (CPU) |")
    print("|---|---|---|---|")
    for name in ("case1", "lag"):
        log = simulate_log(name, 0, duration_s=300.0)
        tune(log.t[:600], log.gyro[:600], log.incl[:600])
        t0, c0 = time.perf_counter(), time.process_time()
        tune(log.t, log.gyro, log.incl)
        secs, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"| {name} (generic: sine law, lag, correlation decided by likelihood) | {secs:.2f} | {cpu:.2f} | "
              f"< 5 s: {'pass' if cpu < 5 else 'MISS'} |")
    print("\n(CPU time: the machine may be shared; the tuning is single-threaded)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (median reported)")
    ap.add_argument("--part", choices=("all", "paper", "heldout"), default="all")
    args = ap.parse_args()
    seeds = range(args.seeds)
    if args.part in ("all", "heldout"):
        heldout(seeds)
        if args.part == "heldout":
            return
        print()
    rows: dict[str, dict[str, list[float]]] = {}
    ident: dict[str, list[float]] = {k: [] for k in ("gyro_std", "incl_std", "incl_corr", "t_incl_std",
                                                     "t_incl_corr", "t_lag", "t_T")}
    plain = tuning_inputs(read_profile("paper"))
    for seed in seeds:
        still = simulate("static", PAPER, seed=100 + seed, duration_s=60)
        cal = calibrate(still.t, still.gyro, still.incl, PAPER)
        ident["gyro_std"].append(cal.gyro_noise_std_dps.value)
        ident["incl_std"].append(cal.incl_noise_std_deg.value)
        ident["incl_corr"].append(cal.incl_corr_s.value)
        calibrated = Profile(apply_calibration(PAPER, cal), calibration=calibration_table(cal, "still"))
        for sc in SCENARIOS:
            log = simulate(sc, PAPER, seed=seed)
            args_ = (log.t, log.gyro, log.incl)
            err = lambda p: angle_rmse(p, *args_, log.true_angle)  # noqa: E731
            auto = tune(*args_, **plain)
            withcal = tune(*args_, **tuning_inputs(calibrated))
            best = tune(*args_, truth=log.true_angle, **plain)
            if sc == "balance":
                m = auto.identified.estimates
                ident["t_incl_std"].append(math.sqrt(m["incl_var"].value))
                ident["t_incl_corr"].append(m["incl_corr_s"].value)
                ident["t_lag"].append(m["incl_lag_s"].value)
                ident["t_T"].append(m["drift_T_s"].value)
            keep = log.t >= log.t[0] + 1.0
            sm = smooth(auto.params, *args_)
            sm_paper = smooth(KalmanParams.paper(), *args_)
            smooth_err = lambda e: float(np.sqrt(np.mean((e.angle[keep] - log.true_angle[keep]) ** 2)))  # noqa
            vals = {
                "auto-tuned (no truth, no profile)": err(auto.params),
                "tuned with calibrated profile": err(withcal.params),
                "true-noise reference": err(true_noise_reference(PAPER)),
                "best of this model (--truth)": err(best.params),
                "paper-style hand values": err(KalmanParams.paper()),
                "Arduino defaults": err(KalmanParams.arduino()),
                "naive innovation MLE": err(naive_innovation_mle(*args_)),
                "RTS smoother, auto-tuned": smooth_err(sm),
                "RTS smoother, paper values": smooth_err(sm_paper),
            }
            for k, v in vals.items():
                rows.setdefault(k, {}).setdefault(sc, []).append(v)

    med = lambda xs: float(np.median(xs))  # noqa: E731
    print(f"## Angle RMSE [deg] after the 1-s lock-on, median of seeds 0-{args.seeds - 1}, `paper` sensors\n")
    print("| filter | " + " | ".join(SCENARIOS) + " |")
    print("|---|" + "---|" * len(SCENARIOS))
    for k, per in rows.items():
        print(f"| {k} | " + " | ".join(f"{med(per[s]):.4f}" for s in SCENARIOS) + " |")
    ref = rows["true-noise reference"]
    auto = rows["auto-tuned (no truth, no profile)"]
    cal_ = rows["tuned with calibrated profile"]
    print("| **auto-tuned / reference** (target <= 1.05) | " +
          " | ".join(f"{med(auto[s]) / med(ref[s]):.3f}" for s in SCENARIOS) + " |")
    print("| **calibrated-tuned / reference** | " +
          " | ".join(f"{med(cal_[s]) / med(ref[s]):.3f}" for s in SCENARIOS) + " |")
    print("| auto-tuned / paper-style | " +
          " | ".join(f"{med(auto[s]) / med(rows['paper-style hand values'][s]):.3f}" for s in SCENARIOS) + " |")
    print("| auto-tuned / Arduino | " +
          " | ".join(f"{med(auto[s]) / med(rows['Arduino defaults'][s]):.3f}" for s in SCENARIOS) + " |")
    worst = max(med(auto[s]) / med(ref[s]) for s in SCENARIOS)
    print(f"\nauto-tuned within 5 % of the reference (or better) on every scenario: "
          f"{'pass' if worst <= 1.05 else 'MISS'} (worst ratio {worst:.3f})")

    g, inc = PAPER.gyro, PAPER.inclinometer
    print("\n## Identified noise levels against the simulator's truth (median)\n")
    print("| quantity | identified | truth | error | target |")
    print("|---|---|---|---|---|")
    table = [
        ("gyro white noise per sample [deg/s] (calibrate, 60-s static)", "gyro_std", g.noise_std_dps, 0.10),
        ("inclinometer noise std [deg] (calibrate)", "incl_std", inc.noise_std_deg, 0.10),
        ("inclinometer noise correlation time [s] (calibrate)", "incl_corr", inc.noise_corr_s, None),
        ("inclinometer noise std [deg] (tune, balance, no truth)", "t_incl_std", inc.noise_std_deg, 0.10),
        ("inclinometer noise correlation time [s] (tune, balance)", "t_incl_corr", inc.noise_corr_s, None),
        ("inclinometer lag [s] (tune, balance)", "t_lag", inc.lag_s, None),
        ("drift time constant T [s] (tune, balance)", "t_T", g.drift_T_s, None),
    ]
    ok_all = True
    for name, key, truth, tol in table:
        v = med(ident[key])
        e = v / truth - 1
        status = "" if tol is None else ("pass" if abs(e) <= tol else "MISS")
        ok_all &= status != "MISS"
        print(f"| {name} | {v:.4g} | {truth:g} | {100 * e:+.1f} % | {'' if tol is None else '10 %: ' + status} |")
    print(f"\nnoise levels within 10 %: {'pass' if ok_all else 'MISS'}")

    # tuning time: a 5-minute log at 50 Hz, against one run of the filter over it in the same process
    log = simulate("balance", PAPER, seed=0, duration_s=300)
    tune(log.t[:600], log.gyro[:600], log.incl[:600], **plain)  # compile / load caches
    kf_runs, best_t = 200, math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(kf_runs):
            TiltKalman(KalmanParams()).run(log.t, log.gyro, log.incl)
        best_t = min(best_t, (time.perf_counter() - t0) / kf_runs)
    t0, c0 = time.perf_counter(), time.process_time()
    res = tune(log.t, log.gyro, log.incl, **plain)
    secs, cpu = time.perf_counter() - t0, time.process_time() - c0
    print("\n## Tuning time, a 5-minute log at 50 Hz (15,000 samples)\n")
    print("| what | seconds | ratio |")
    print("|---|---|---|")
    print(f"| one `TiltKalman.run` over the log (reference, same run) | {best_t:.2e} | 1 |")
    print(f"| `tune` (identification + smoother + filter choice; {res.identified.evaluations} model "
          f"likelihoods) | {secs:.2f} | {secs / best_t:,.0f} |")
    print(f"\ntuning under 5 s: {'pass' if cpu < 5 else 'MISS'} ({secs:.2f} s wall, {cpu:.2f} s CPU)")


if __name__ == "__main__":
    main()
