"""The model-matched filter, the clipping gyro and the robust update (issue 9, items 2-4).

    python benchmarks/bench_matched.py             # seeds 0-1
    python benchmarks/bench_matched.py --seeds 1   # quicker

For each scenario, with no truth given (what `tiltfusion filter LOG` does: tune, then
the 2-state or the model-matched filter by expected error):

* t9a's held-out logs (tiltfusion.sim_logs): white, correlated, lag, irregular, 500hz,
  thermal, clipping, case1. Ratio: auto-tuned angle RMSE / the exact-model filter's (the
  true sensor-error model run as the filter: the optimal causal estimator; with
  clipping it does not know the gyro clips; a second line gives the ratio to the exact
  model told the range), and the same for `--smooth` against the exact model's RTS
  smoother. Beside them the Arduino defaults / exact.
* pendulum and drive (tiltfusion.sim_pendulum): an accelerometer's tilt on a moving
  body. Ratio: auto-tuned RMSE / the better of gyro integration (from the first reading)
  and a complementary filter (0.98 at 100 Hz: tau = 0.49 s).

NEES = mean(error^2 / angle_std^2) and NIS = mean(y^2 / s) of the auto-tuned filter
after the 1-s lock-on. Targets: matched <= 1.05 (lag, correlated), clipping <= 1.5,
smoother <= 1.05, moving body <= 0.85, NEES in [0.7, 1.4], NIS in [0.8, 1.25].
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from tiltfusion.estimators import Complementary, GyroIntegration, KalmanParams, TiltKalman
from tiltfusion.estimators.matched import MatchedFilter, MatchedParams
from tiltfusion.matched_fit import auto_filter
from tiltfusion.sim_logs import SCENARIOS as LOGS, exact_model, simulate_log
from tiltfusion.sim_pendulum import BODY_SCENARIOS
from tiltfusion.tuning import SETTLE_S


def _rmse(a, truth, keep):
    return float(np.sqrt(np.mean((a - truth)[keep] ** 2)))


def _consistency(est, truth, keep):
    nees = float(np.mean(((est.angle - truth) ** 2 / est.angle_var)[keep]))
    ok = keep & np.isfinite(est.innovation)
    nis = float(np.mean(est.innovation[ok] ** 2 / est.innovation_var[ok]))
    return nees, nis


def held_out(name: str, seed: int) -> dict:
    log = simulate_log(name, seed=seed)
    keep = log.t >= log.t[0] + SETTLE_S
    t0 = time.perf_counter()
    auto = auto_filter(log.t, log.gyro, log.incl, sine_law=False)
    secs = time.perf_counter() - t0
    est = auto.run(log.t, log.gyro, log.incl)
    exact = MatchedParams.from_model(exact_model(name), drift0_dps=float(log.true_bias[0]), p0_drift=1e-4)
    ex = MatchedFilter(exact).run(log.t, log.gyro, log.incl)
    ex_s = MatchedFilter(exact).smooth(log.t, log.gyro, log.incl)
    sm = auto.smooth(log.t, log.gyro, log.incl)
    ard = TiltKalman(KalmanParams.arduino()).run(log.t, log.gyro, log.incl)
    nees, nis = _consistency(est, log.true_angle, keep)
    r_ex = _rmse(ex.angle, log.true_angle, keep)
    clip_aware = math.nan
    if math.isfinite(log.spec.gyro_range_dps):
        # the exact model told the range, its excess-rate scale by likelihood: the best
        # this filter structure can do with the true noise levels
        from scipy.optimize import minimize_scalar

        ec = exact.replace(gyro_range_dps=log.spec.gyro_range_dps)

        def nll(u):
            f = MatchedFilter(ec.replace(clip_rate_std_dps=math.exp(u)))
            f.run(log.t, log.gyro, log.incl)
            return f.nll

        u = minimize_scalar(nll, bounds=(math.log(0.1), math.log(1e3)), method="bounded").x
        exc = MatchedFilter(ec.replace(clip_rate_std_dps=math.exp(u))).run(log.t, log.gyro, log.incl)
        clip_aware = _rmse(est.angle, log.true_angle, keep) / _rmse(exc.angle, log.true_angle, keep)
    return {"filter": "matched" if auto.matched is not None else "2-state", "cost": auto.ratio,
            "clip_aware": clip_aware,
            "ratio": _rmse(est.angle, log.true_angle, keep) / r_ex,
            "smooth": _rmse(sm.angle, log.true_angle, keep) / _rmse(ex_s.angle, log.true_angle, keep),
            "arduino": _rmse(ard.angle, log.true_angle, keep) / r_ex, "nees": nees, "nis": nis, "s": secs}


def moving_body(name: str, seed: int) -> dict:
    log = BODY_SCENARIOS[name](60.0, seed=seed)
    keep = log.t >= log.t[0] + SETTLE_S
    t0 = time.perf_counter()
    auto = auto_filter(log.t, log.gyro, log.incl, gyro_range_dps=500.0, sine_law=False)
    secs = time.perf_counter() - t0
    est = auto.run(log.t, log.gyro, log.incl)
    gi = GyroIntegration(angle0_deg=float(log.incl[0])).run(log.t, log.gyro, log.incl).angle
    cf = Complementary(tau_s=0.49).run(log.t, log.gyro, log.incl).angle
    base = min(_rmse(gi, log.true_angle, keep), _rmse(cf, log.true_angle, keep))
    nees, nis = _consistency(est, log.true_angle, keep)
    return {"filter": "matched" if auto.matched is not None else "2-state", "cost": auto.ratio,
            "ratio": _rmse(est.angle, log.true_angle, keep) / base, "smooth": math.nan, "arduino": math.nan,
            "clip_aware": math.nan,
            "nees": nees, "nis": nis, "s": secs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2, help="seeds 0..N-1 (median reported)")
    ap.add_argument("--only", default=None, help="comma-separated scenario names")
    args = ap.parse_args()
    names = [(n, held_out) for n in LOGS] + [(n, moving_body) for n in BODY_SCENARIOS]
    if args.only:
        names = [(n, f) for n, f in names if n in args.only.split(",")]
    print(f"{'scenario':<11} {'filter':<8} {'2-state/matched MSE':>19} {'RMSE/ref':>9} {'smooth/ref':>10} "
          f"{'Arduino/ref':>11} {'NEES':>6} {'NIS':>6} {'tune s':>7}")
    for name, fn in names:
        rows = [fn(name, seed) for seed in range(args.seeds)]
        med = {k: float(np.median([r[k] for r in rows])) for k in rows[0] if k != "filter"}
        kinds = "/".join(sorted({r["filter"] for r in rows}))
        print(f"{name:<11} {kinds:<8} {med['cost']:>19.3g} {med['ratio']:>9.3f} {med['smooth']:>10.3f} "
              f"{med['arduino']:>11.3f} {med['nees']:>6.2f} {med['nis']:>6.2f} {med['s']:>7.1f}")
        if math.isfinite(med["clip_aware"]):
            print(f"{'':<11} RMSE / the exact model told the gyro's range (its excess scale by likelihood): "
                  f"{med['clip_aware']:.3f}")
    print("ref: the exact-model filter / smoother (held-out logs); the better of gyro integration and a "
          "complementary filter (pendulum, drive)")


if __name__ == "__main__":
    main()
