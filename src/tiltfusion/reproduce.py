"""Reproduce the paper's experiments (Gao et al. 2010, Figs. 6-8) on simulated sensors.

:func:`run_reproduce` simulates the static and the dynamic test with the ``paper`` sensor
preset, runs every estimator on both, measures what the paper reports, and writes the
figures, ``results.md`` and ``results.json`` into one directory, each file whole or not
at all. ``tiltfusion reproduce [--out DIR] [--seed N]`` runs it.

Metric definitions (also written into results.md): see :data:`METRIC_DEFINITIONS`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

import numpy as np

from .estimators import Complementary, GyroIntegration, InclinometerOnly, KalmanParams, TiltKalman
from .logio import atomic_write
from .scenarios import SCENARIOS, check_seed, simulate
from .sensors import PRESETS

__all__ = ["run_reproduce", "paper_comparison", "estimator_table", "white_noise_check", "METRIC_DEFINITIONS",
           "SETTLE_S", "ANGLE_OK_DEG", "RATE_OK_DPS"]

#: time the Kalman filter is given to settle before its error at rest is judged [s]
SETTLE_S = 2.0
#: the paper's bounds on the fused errors at rest
ANGLE_OK_DEG = 0.1
RATE_OK_DPS = 3.0
#: crossover time constant of the complementary filter [s]
COMPLEMENTARY_TAU_S = 0.5
#: static tests (consecutive seeds from the given one) over which each figure's scatter is measured
SPREAD_SEEDS = 20
#: the key of THE Kalman filter of the paper comparison
PAPER_KALMAN = "kalman_paper"

FIGURES = ("fig6a_static_angle.png", "fig6b_static_rate.png", "fig7a_dynamic_angle.png",
           "fig7b_dynamic_rate.png", "fig8_drift.png")


def _estimators(profile) -> list[tuple[str, str, object]]:
    """(key, label, estimator) for every estimator compared."""
    return [
        ("inclinometer", "inclinometer alone (rate by differencing)", InclinometerOnly()),
        ("gyro", "gyro integration alone", GyroIntegration()),
        ("complementary", f"complementary filter, tau {COMPLEMENTARY_TAU_S:g} s", Complementary(COMPLEMENTARY_TAU_S)),
        ("kalman_arduino", "kalman, eq. (5) random-walk drift, Arduino tuning", TiltKalman(KalmanParams.arduino())),
        (PAPER_KALMAN, "kalman, eq. (7) first-order drift (paper)", TiltKalman(KalmanParams.paper(profile.gyro))),
    ]


# (key, quantity, unit, paper text, paper value, lo, hi, definition)
_ROWS = (
    ("incl_angle_err", "inclinometer error at rest", "deg", "about 0.5", 0.5, 0.35, 0.65,
     "peak |inclinometer - true angle| over the static test"),
    ("gyro_57_3_time", "gyro integration reaching 57.3 deg", "s", "about 14", 14.0, 12.0, 16.0,
     "first time |integrated gyro angle| >= 57.3 deg in the static test (gyro integrated from 0 with the "
     "datasheet zero)"),
    ("kalman_angle_err", "fused angle error at rest", "deg", "within 0.1", 0.1, None, 0.1,
     f"peak |Kalman angle - true angle| in the static test after a settling time of {SETTLE_S:g} s"),
    ("gyro_zero_drift", "gyro zero drift", "deg/s", "about 5", 5.0, 3.5, 6.5,
     "mean of (gyro reading - true rate) over the static test"),
    ("incl_rate_noise", "differentiated-inclinometer noise", "deg/s", "about 23", 23.0, 17.0, 29.0,
     "peak |differenced inclinometer rate - true rate| over the static test"),
    ("kalman_rate_err", "fused rate error", "deg/s", "within 3", 3.0, None, 3.0,
     f"peak |Kalman rate - true rate| in the static test after {SETTLE_S:g} s"),
    ("lock_on_time", "lock-on time", "s", "about 1", 1.0, None, 2.0,
     f"earliest time after which |angle error| <= {ANGLE_OK_DEG:g} deg and |rate error| <= {RATE_OK_DPS:g} deg/s "
     f"hold for the rest of the static test (Kalman, paper)"),
)

#: metric name -> definition, as written into results.md
METRIC_DEFINITIONS = {r[1]: r[7] for r in _ROWS}


def _tolerance_text(lo, hi, unit) -> str:
    if lo is None:
        return f"<= {hi:g} {unit}"
    return f"{lo:g} to {hi:g} {unit}"


def _lock_on_time(t, angle_err, rate_err) -> float:
    ok = (np.abs(angle_err) <= ANGLE_OK_DEG) & (np.abs(rate_err) <= RATE_OK_DPS)
    bad = np.flatnonzero(~ok)
    if len(bad) == 0:
        return float(t[0])
    if bad[-1] == len(t) - 1:
        return math.nan  # never locks on
    return float(t[bad[-1] + 1])


def paper_comparison(static, runs: dict) -> list[dict]:
    """The paper-vs-measured rows for the static test ``static`` (a SimLog) and the runs
    of the estimators on it (key -> Estimates)."""
    t = static.t
    inc, gyro, kf = runs["inclinometer"], runs["gyro"], runs[PAPER_KALMAN]
    settled = t >= SETTLE_S
    reach = np.flatnonzero(np.abs(gyro.angle) >= 57.3)
    ka = np.abs(kf.angle - static.true_angle)
    kr = np.abs(kf.rate - static.true_rate)
    lock = _lock_on_time(t, ka, kr)
    i_ka = int(np.argmax(np.where(settled, ka, -1.0)))
    i_kr = int(np.argmax(np.where(settled, kr, -1.0)))
    late = np.flatnonzero((ka > ANGLE_OK_DEG) | (kr > RATE_OK_DPS))
    detail = {
        "kalman_angle_err": f"peak at t = {t[i_ka]:.2f} s",
        "kalman_rate_err": f"peak at t = {t[i_kr]:.2f} s",
        "lock_on_time": (f"last excursion at t = {t[late[-1]]:.2f} s: angle error {ka[late[-1]]:.3f} deg, "
                         f"rate error {kr[late[-1]]:.2f} deg/s") if len(late) else "never out of bounds",
    }
    measured = {
        "incl_angle_err": np.max(np.abs(inc.angle - static.true_angle)),
        "gyro_57_3_time": t[reach[0]] if len(reach) else math.nan,
        "kalman_angle_err": np.max(ka[settled]),
        "gyro_zero_drift": np.mean(static.gyro - static.true_rate),
        "incl_rate_noise": np.max(np.abs(inc.rate - static.true_rate)),
        "kalman_rate_err": np.max(kr[settled]),
        "lock_on_time": lock,
    }
    rows = []
    for key, quantity, unit, paper_text, paper_value, lo, hi, definition in _ROWS:
        row = {"key": key, "quantity": quantity, "unit": unit, "paper": paper_text,
               "paper_value": paper_value, "measured": float(measured[key]),
               "tolerance": _tolerance_text(lo, hi, unit), "tolerance_lo": lo, "tolerance_hi": hi,
               "definition": definition, "detail": detail.get(key, "")}
        row["verdict"] = "agrees" if _within(row["measured"], row) else "differs"
        rows.append(row)
    return rows


def _add_seed_spread(rows: list[dict], profile, seed: int) -> None:
    """Add each quantity's median and range over SPREAD_SEEDS seeded static tests, and how
    many of them agree; the verdict is the median's. One 20-s test's peak error scatters
    from seed to seed, so one seed alone can land on either side of a bound."""
    values: dict[str, list[float]] = {r["key"]: [] for r in rows}
    for s in range(seed, seed + SPREAD_SEEDS):
        log = simulate("static", profile=profile, seed=s)
        runs = {key: est.run(log.t, log.gyro, log.incl) for key, _, est in _estimators(profile)
                if key in ("inclinometer", "gyro", PAPER_KALMAN)}
        for r in paper_comparison(log, runs):
            values[r["key"]].append(r["measured"])
    for r in rows:
        v = np.array(values[r["key"]])
        ok = np.isfinite(v) & (v <= r["tolerance_hi"])
        if r["tolerance_lo"] is not None:
            ok &= v >= r["tolerance_lo"]
        med = float(np.median(v))
        r.update(median=med, min=float(np.min(v)), max=float(np.max(v)), seeds=len(v),
                 seeds_agreeing=int(ok.sum()), verdict="agrees" if _within(med, r) else "differs")


def _within(m: float, row: dict) -> bool:
    lo, hi = row["tolerance_lo"], row["tolerance_hi"]
    return math.isfinite(m) and (lo is None or m >= lo) and m <= hi


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def estimator_table(log, runs: dict, labels: dict) -> dict:
    """Errors of every estimator on one scenario, over the whole test: RMS and peak angle
    error [deg], RMS rate error [deg/s], and (estimators that track drift) the final drift
    error [deg/s]."""
    out = {}
    for key, est in runs.items():
        ea = est.angle - log.true_angle
        tracks_drift = key.startswith("kalman")
        out[key] = {
            "label": labels[key],
            "rms_angle_err_deg": _rms(ea),
            "peak_angle_err_deg": float(np.max(np.abs(ea))),
            "rms_rate_err_dps": _rms(est.rate - log.true_rate),
            "final_drift_err_dps": float(est.drift[-1] - log.true_drift[-1]) if tracks_drift else None,
        }
    return out


def white_noise_check(profile, seed: int, static, incl_run) -> dict:
    """Re-simulate the static test with WHITE inclinometer noise of the same std and compare
    the peak (and the RMS) angle error with that of the differenced rate, for the white
    noise and for the correlated noise of ``static`` (the preset's static test, with
    ``incl_run`` the InclinometerOnly estimates on it)."""
    inc = profile.inclinometer
    white_profile = dataclasses.replace(profile, inclinometer=dataclasses.replace(inc, noise_corr_s=0.0))
    log = simulate("static", profile=white_profile, seed=seed)
    est = InclinometerOnly().run(log.t, log.gyro, log.incl)
    pa = float(np.max(np.abs(est.angle - log.true_angle)))
    pr = float(np.max(np.abs(est.rate - log.true_rate)))
    ca = float(np.max(np.abs(incl_run.angle - static.true_angle)))
    cr = float(np.max(np.abs(incl_run.rate - static.true_rate)))
    # RMS over the samples that have a differenced rate (the first has none)
    rms_ratio = lambda e, lg: _rms((e.rate - lg.true_rate)[1:]) / _rms((e.angle - lg.true_angle)[1:])
    ts = profile.adc.ts_s
    a = math.exp(-ts / inc.noise_corr_s) if inc.noise_corr_s > 0 else 0.0
    return {
        "noise_std_deg": inc.noise_std_deg,
        "noise_corr_s": inc.noise_corr_s,
        "ts_s": ts,
        "white_angle_peak_deg": pa,
        "white_rate_peak_dps": pr,
        "white_ratio_per_s": pr / pa,
        "white_ratio_theory_per_s": math.sqrt(2.0) / ts,
        "paper_ratio_per_s": 23.0 / 0.5,
        "white_rms_ratio_per_s": rms_ratio(est, log),
        "correlated_angle_peak_deg": ca,
        "correlated_rate_peak_dps": cr,
        "correlated_ratio_per_s": cr / ca,
        "correlated_rms_ratio_per_s": rms_ratio(incl_run, static),
        "correlated_ratio_theory_per_s": math.sqrt(2.0 * (1.0 - a)) / ts,
    }


def _jsonable(x):
    """Plain Python values for json: numpy scalars to float/int, nan to None, inf to a string."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    return x


def _fmt(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"


def _markdown(results: dict) -> str:
    seed = results["seed"]
    L = [f"# tiltfusion: reproduction of Gao et al. 2010, Figs. 6-8 (seed {seed})", "",
         "Simulated sensors (`paper` preset: CRS03 gyro, WQ90 inclinometer, 12-bit ADC at Ts = "
         f"{results['settings']['sensors']['adc']['ts_s']:g} s); regenerate with "
         f"`tiltfusion reproduce --out DIR --seed {seed}`. "
         "The Kalman filter of the comparison is the paper's eq. (7) filter, "
         "`TiltKalman(KalmanParams.paper(profile.gyro))`.", "",
         "## Paper vs measured (static test)", "",
         f"The figures are drawn from seed {seed}. Each quantity is also measured on {SPREAD_SEEDS} static "
         f"tests (seeds {seed} to {seed + SPREAD_SEEDS - 1}): a peak over one 20-s test scatters from seed to seed, "
         "so the verdict is that of the median, and the last column counts the seeds that agree on their own.", "",
         f"| quantity | paper | seed {seed} | median over seeds (range) | tolerance | verdict | seeds agreeing |",
         "|---|---|---|---|---|---|---|"]
    for r in results["paper_comparison"]:
        L.append(f"| {r['quantity']} | {r['paper']} {r['unit']} | {_fmt(r['measured'], 4)} {r['unit']} "
                 f"| {_fmt(r['median'], 3)} ({_fmt(r['min'], 3)} to {_fmt(r['max'], 3)}) {r['unit']} "
                 f"| {r['tolerance']} | {r['verdict']} | {r['seeds_agreeing']}/{r['seeds']} |")
    differ = [r["quantity"] for r in results["paper_comparison"] if r["verdict"] != "agrees"]
    L += ["", ("Every quantity's median agrees with the paper within its tolerance." if not differ else
               f"Quantities whose median differs: {', '.join(differ)}. The values are reported as measured; "
               f"nothing was tuned to pass.")]
    notes = [r for r in results["paper_comparison"] if r["detail"]]
    L += ["", f"Seed {seed}: " + "; ".join(f"{r['quantity']}: {r['detail']}" for r in notes) + "."]
    L += ["", "Definitions:", ""]
    L += [f"- **{r['quantity']}**: {r['definition']}." for r in results["paper_comparison"]]
    L += ["", "## All estimators", "",
          "Errors over the whole test (the first samples included). Final drift error: the drift estimate "
          "less the true drift at the last sample, for the estimators that estimate drift.", ""]
    for sc, table in results["estimators"].items():
        L += [f"### {sc} test: {SCENARIOS[sc].description}", "",
              "| estimator | RMS angle error [deg] | peak angle error [deg] | RMS rate error [deg/s] "
              "| final drift error [deg/s] |", "|---|---|---|---|---|"]
        for row in table.values():
            L.append(f"| {row['label']} | {_fmt(row['rms_angle_err_deg'])} | {_fmt(row['peak_angle_err_deg'])} "
                     f"| {_fmt(row['rms_rate_err_dps'])} | {_fmt(row['final_drift_err_dps'])} |")
        L.append("")
    k = results["estimators"]["dynamic"][PAPER_KALMAN]
    L += [f"On the dynamic test the paper's Kalman filter has an RMS angle error of {_fmt(k['rms_angle_err_deg'])} deg "
          f"and an RMS rate error of {_fmt(k['rms_rate_err_dps'])} deg/s "
          f"(inclinometer alone: {_fmt(results['estimators']['dynamic']['inclinometer']['rms_angle_err_deg'])} deg, "
          f"{_fmt(results['estimators']['dynamic']['inclinometer']['rms_rate_err_dps'])} deg/s).", ""]
    c = results["consistency"]
    L += ["## Consistency note: the two inclinometer figures", "",
          "With WHITE inclinometer noise of std sigma, the peak angle error over a test is about k*sigma "
          "and the peak error of the differenced rate (x[k] - x[k-1]) / Ts about k*sqrt(2)*sigma/Ts "
          "(the difference of two independent samples has std sqrt(2)*sigma), so the ratio of the two "
          f"peaks would be about sqrt(2)/Ts = {c['white_ratio_theory_per_s']:.1f} 1/s. The paper reports "
          f"23 deg/s and 0.5 deg, a ratio of {c['paper_ratio_per_s']:.0f} 1/s: white noise cannot give both.", "",
          f"Demonstration: the static test re-simulated (seed {seed}) with `noise_corr_s = 0` and the same "
          f"noise std ({c['noise_std_deg']:g} deg):", "",
          "| inclinometer noise | peak angle error [deg] | peak differenced-rate error [deg/s] | ratio of peaks [1/s] "
          "| ratio of RMS errors [1/s] | expected ratio [1/s] |", "|---|---|---|---|---|---|",
          f"| white | {c['white_angle_peak_deg']:.3f} | {c['white_rate_peak_dps']:.1f} | {c['white_ratio_per_s']:.1f} "
          f"| {c['white_rms_ratio_per_s']:.1f} | {c['white_ratio_theory_per_s']:.1f} |",
          f"| correlated, noise_corr_s = {c['noise_corr_s']:g} s (`paper` preset) | {c['correlated_angle_peak_deg']:.3f} "
          f"| {c['correlated_rate_peak_dps']:.1f} | {c['correlated_ratio_per_s']:.1f} "
          f"| {c['correlated_rms_ratio_per_s']:.1f} | {c['correlated_ratio_theory_per_s']:.1f} |",
          "| paper | 0.5 | 23 | 46 | | |", "",
          f"With white noise, 0.5 deg of angle noise would come with about {0.5 * c['white_ratio_theory_per_s']:.0f} "
          "deg/s of differenced noise. "
          "The `paper` preset instead gives the WQ90's noise a correlation time of "
          f"{c['noise_corr_s']:g} s (first-order Gauss-Markov, the inclinometer's output filter): successive "
          f"samples are correlated by a = exp(-Ts/tau) = {math.exp(-c['ts_s'] / c['noise_corr_s']):.3f}, so the "
          "differenced noise has std sqrt(2(1-a))*sigma instead of sqrt(2)*sigma, and the expected ratio falls "
          f"to sqrt(2(1-a))/Ts = {c['correlated_ratio_theory_per_s']:.1f} 1/s, near the paper's 46 1/s: "
          "both of the paper's figures then hold at once. The peak of one 1000-sample test scatters from seed to "
          "seed, so the ratio of peaks is near, not at, the expected value; the ratio of RMS errors is steadier.", ""]
    s = results["settings"]
    L += ["## Settings", "", f"- seed: {seed}",
          f"- scenarios: static {SCENARIOS['static'].duration_s:g} s, dynamic {SCENARIOS['dynamic'].duration_s:g} s",
          f"- settling time before the fused errors are judged: {SETTLE_S:g} s", ""]
    for part in ("gyro", "inclinometer", "adc"):
        L.append(f"Sensor preset `{s['sensors']['name']}`, {part}: " +
                 ", ".join(f"`{k}` = {v}" for k, v in s["sensors"][part].items()))
        L.append("")
    L += ["Estimators:", ""]
    for key, e in s["estimators"].items():
        L.append(f"- `{key}`: {e['label']}" + "".join(f"{'; ' if i == 0 else ', '}`{k}` = {v}"
                                                     for i, (k, v) in enumerate(e["params"].items())))
    L += ["", "## Files", ""] + [f"- `{Path(f).name}`" for f in results["files"]] + [""]
    return "\n".join(L)


def _params(est) -> dict:
    if isinstance(est, TiltKalman):
        return est.params.to_dict()
    if isinstance(est, Complementary):
        return {"tau_s": est.tau_s}
    if isinstance(est, GyroIntegration):
        return {"angle0_deg": est.angle0_deg, "drift_dps": est.drift_dps}
    return {}


def run_reproduce(out_dir="tiltfusion-results", seed: int = 0, progress: Callable[[str], None] = print) -> dict:
    """Reproduce Figs. 6-8 of the paper into ``out_dir`` (created if missing).

    Writes fig6a_static_angle.png, fig6b_static_rate.png, fig7a_dynamic_angle.png,
    fig7b_dynamic_rate.png, fig8_drift.png, results.md and results.json; returns the
    results dict written to results.json (its "files" lists the paths written).
    """
    from . import plots

    check_seed(seed)  # before the folder is made: a refused run leaves nothing behind
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    profile = PRESETS["paper"]

    progress(f"simulating the static and dynamic tests (sensor preset 'paper', seed {seed})")
    logs = {sc: simulate(sc, profile=profile, seed=seed) for sc in ("static", "dynamic")}

    runs: dict[str, dict] = {}
    labels: dict[str, str] = {}
    settings_est: dict[str, dict] = {}
    for sc, log in logs.items():
        progress(f"running 5 estimators on the {sc} test ({len(log)} samples)")
        runs[sc] = {}
        for key, label, est in _estimators(profile):
            runs[sc][key] = est.run(log.t, log.gyro, log.incl)
            labels[key] = label
            settings_est[key] = {"label": label, "params": _params(est)}

    progress("measuring the paper's quantities")
    rows = paper_comparison(logs["static"], runs["static"])
    progress(f"repeating the static test over {SPREAD_SEEDS} seeds ({seed}..{seed + SPREAD_SEEDS - 1}) "
             f"to see how much each figure scatters")
    _add_seed_spread(rows, profile, seed)
    tables = {sc: estimator_table(logs[sc], runs[sc], labels) for sc in logs}

    progress("re-simulating the static test with white inclinometer noise (consistency note)")
    consistency = white_noise_check(profile, seed, logs["static"], runs["static"]["inclinometer"])

    files = [out / name for name in FIGURES] + [out / "results.md", out / "results.json"]
    results = {
        "paper_comparison": rows,
        "estimators": tables,
        "consistency": consistency,
        "seed": seed,
        "settings": {
            "sensors": {"name": profile.name, "gyro": dataclasses.asdict(profile.gyro),
                        "inclinometer": dataclasses.asdict(profile.inclinometer),
                        "adc": dataclasses.asdict(profile.adc)},
            "estimators": settings_est,
            "settle_s": SETTLE_S,
        },
        "files": [str(f) for f in files],
    }
    results = _jsonable(results)

    progress("drawing Figs. 6-8")
    s, d = logs["static"], logs["dynamic"]
    rs, rd = runs["static"], runs["dynamic"]
    K = PAPER_KALMAN
    plots.fig6a_static_angle(files[0], s.t, s.true_angle, rs["inclinometer"].angle, rs["gyro"].angle, rs[K].angle,
                             ok_deg=ANGLE_OK_DEG)
    plots.fig6b_static_rate(files[1], s.t, s.true_rate, rs["gyro"].rate, rs["inclinometer"].rate, rs[K].rate,
                            ok_dps=RATE_OK_DPS)
    plots.fig7a_dynamic_angle(files[2], d.t, d.true_angle, rd["inclinometer"].angle, rd["gyro"].angle, rd[K].angle,
                              rd["complementary"].angle)
    plots.fig7b_dynamic_rate(files[3], d.t, d.true_rate, rd["gyro"].rate, rd["inclinometer"].rate, rd[K].rate,
                             rd["complementary"].rate)
    plots.fig8_drift(files[4], s.t, rs[K].drift, s.true_drift, d.t, rd[K].drift, d.true_drift,
                     rs[K].drift_std, rd[K].drift_std)

    with atomic_write(files[5], "w") as f:
        f.write(_markdown(results))
    text = json.dumps(results, indent=2, allow_nan=False) + "\n"
    with atomic_write(files[6], "w") as f:
        f.write(text)
    progress(f"wrote {len(files)} files into {out}")
    return results
