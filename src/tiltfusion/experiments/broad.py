"""The BROAD benchmark: its trial files, its inclination error, and tiltfusion against
the best-known open orientation filters, all in one run.

BROAD: D. Laidig, M. Caruso, A. Cereatti, T. Seel, *BROAD - A Benchmark for Robust
Inertial Orientation Estimation*, Data 6(7):72, 2021, https://doi.org/10.3390/data6070072,
licensed CC BY 4.0. Every table, JSON file and figure made here names it (``ATTRIBUTION``).

A trial is an HDF5 file with ``imu_gyr`` (n, 3) [rad/s], ``imu_acc`` (n, 3) [m/s^2],
``opt_quat`` (n, 4) w x y z, the optical reference orientation (sensor to an ENU earth
frame; nan where the markers were not seen), ``movement`` (n,) bool, the samples that
count, and the attribute ``sampling_rate`` [Hz]. The benchmark's inclination error is
the angle between the estimated and the true vertical: with q_err = q_est (x) q_ref^-1,
2 arccos(sqrt(w^2 + z^2)) of q_err, and the score is its RMS over the movement samples
(those with a reference), in degrees. Heading plays no part, so 6-D filters (no
magnetometer) are scored fairly.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from tiltfusion.errors import InputError, ParameterError, setting
from tiltfusion.registry import Registry
from tiltfusion.geometry import GRAVITY_MPS2, inclination_error_deg  # noqa: F401  (re-exported)
from tiltfusion.experiments.broad_latency import LATENCY_GRID_S, fit_latency, latency_table, tilt3d_run

__all__ = ["ATTRIBUTION", "BroadTrial", "load_trial", "find_trials", "inclination_error_deg", "ESTIMATORS",
           "BenchResult", "run_benchmark", "format_table", "plot_bars", "LATENCY_GRID_S", "latency_table",
           "fit_latency"]

ATTRIBUTION = ("BROAD data: D. Laidig, M. Caruso, A. Cereatti, T. Seel, BROAD - A Benchmark for Robust "
               "Inertial Orientation Estimation, Data 6(7):72, 2021, doi:10.3390/data6070072, CC BY 4.0")


@dataclass
class BroadTrial:
    """One trial: t [s] (from the sampling rate), gyro [deg/s] (n, 3), acc [m/s^2] (n, 3),
    quat_ref (n, 4) w x y z (nan where none), movement (n,) bool, rate_hz."""

    name: str
    rate_hz: float
    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    quat_ref: np.ndarray
    movement: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @property
    def gyro_rad(self) -> np.ndarray:
        return np.ascontiguousarray(np.radians(self.gyro))

    @property
    def scored(self) -> np.ndarray:
        """The samples the score is computed over: movement, and a reference."""
        return self.movement & np.all(np.isfinite(self.quat_ref), axis=1)


def _require_h5py():
    try:
        import h5py
    except ImportError:  # pragma: no cover - h5py is a dependency
        raise ParameterError("reading BROAD's HDF5 files needs h5py: pip install h5py") from None
    return h5py


def load_trial(path: str | Path, all_samples: bool = False) -> BroadTrial:
    """Read a BROAD trial file, checking what the benchmark needs. ``all_samples``: a file
    without a movement mask is scored over every sample with a reference."""
    h5py = _require_h5py()
    path = Path(path)
    file = str(path)
    try:
        h = h5py.File(path, "r")
    except FileNotFoundError:
        raise InputError(file, "no such file") from None
    except OSError as e:
        raise InputError(file, f"not an HDF5 file ({e})") from None
    with h:
        for key in ("imu_gyr", "imu_acc", "opt_quat"):
            if key not in h:
                raise InputError(file, f"no '{key}' dataset: not a BROAD trial (needs imu_gyr [rad/s], "
                                 f"imu_acc [m/s^2], opt_quat, movement and the attribute sampling_rate)")
        if "sampling_rate" not in h.attrs:
            raise InputError(file, "no 'sampling_rate' attribute [Hz]")
        rate = float(h.attrs["sampling_rate"])
        gyr = np.asarray(h["imu_gyr"][:], dtype=float)
        acc = np.asarray(h["imu_acc"][:], dtype=float)
        quat = np.asarray(h["opt_quat"][:], dtype=float)
        if "movement" in h:
            movement = np.asarray(h["movement"][:], dtype=bool)
        elif all_samples:
            movement = np.ones(len(gyr), dtype=bool)
        else:
            raise InputError(file, "no 'movement' mask: the benchmark scores only the samples it marks as "
                             f"movement; use {setting('all_samples')} to score every sample that has a reference")
    n = len(gyr)
    if not (rate > 0 and math.isfinite(rate)):
        raise InputError(file, f"sampling_rate must be > 0, got {rate!r}")
    if not (gyr.shape == (n, 3) and acc.shape == (n, 3) and quat.shape == (n, 4) and movement.shape == (n,)):
        raise InputError(file, f"inconsistent shapes: imu_gyr {gyr.shape}, imu_acc {acc.shape}, "
                         f"opt_quat {quat.shape}, movement {movement.shape}")
    if not (np.all(np.isfinite(gyr)) and np.all(np.isfinite(acc))):
        raise InputError(file, "imu_gyr or imu_acc holds nan or inf")
    return BroadTrial(name=path.stem, rate_hz=rate, t=np.arange(n) / rate,
                      gyro=np.ascontiguousarray(np.degrees(gyr)), acc=np.ascontiguousarray(acc),
                      quat_ref=quat, movement=movement)


def find_trials(paths) -> list[Path]:
    """The trial files named, or found (``*.hdf5``, sorted) in the folders named."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.hdf5"))
            if not found:
                raise InputError(str(p), "no BROAD trial (*.hdf5) in this folder")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise InputError(str(p), "no such file or folder")
    return out


# ------------------------------------------------------------------ the estimators

def _tiltfusion(tr: BroadTrial) -> np.ndarray:
    from tiltfusion.estimators.tilt3d import Tilt3D

    return Tilt3D().run(tr.t, tr.gyro, tr.acc).quat


def _tiltfusion_tuned(tr: BroadTrial) -> np.ndarray:
    from tiltfusion.estimators.tilt3d import Tilt3D
    from tiltfusion.tuning.tune3d import tune_tilt3d

    return Tilt3D(tune_tilt3d(tr.t, tr.gyro, tr.acc).params).run(tr.t, tr.gyro, tr.acc).quat


def _tiltfusion_offline(tr: BroadTrial) -> np.ndarray:
    from tiltfusion.estimators.tilt3d import Tilt3D

    return Tilt3D().smooth(tr.t, tr.gyro, tr.acc).quat


def _vqf(tr: BroadTrial) -> np.ndarray:
    from vqf import VQF

    return VQF(1.0 / tr.rate_hz).updateBatch(tr.gyro_rad, tr.acc)["quat6D"]


def _offline_vqf(tr: BroadTrial) -> np.ndarray:
    from vqf import offlineVQF

    return offlineVQF(tr.gyro_rad, tr.acc, None, 1.0 / tr.rate_hz)["quat6D"]


def _imufusion(tr: BroadTrial) -> np.ndarray:
    import imufusion

    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(sample_rate=tr.rate_hz))  # the library's defaults otherwise
    acc_g = tr.acc / GRAVITY_MPS2
    out = np.empty((len(tr), 4))
    for i in range(len(tr)):
        ahrs.update_no_magnetometer(tr.gyro[i], acc_g[i])
        out[i] = ahrs.get_quaternion()
    return out


def _madgwick(tr: BroadTrial) -> np.ndarray:
    from ahrs.filters import Madgwick

    return Madgwick(gyr=tr.gyro_rad, acc=tr.acc, frequency=tr.rate_hz).Q  # gain 0.033, its IMU default


@dataclass(frozen=True)
class Entrant:
    """An estimator in the benchmark: ``run`` gives sensor-to-earth quaternions (n, 4);
    ``latency`` (None, "online", "offline"): Tilt3D with the sensor's latency compensated,
    the latency fitted on the other trials' reference (leave-one-out, :func:`fit_latency`)."""

    label: str
    run: Callable[[BroadTrial], np.ndarray] | None
    module: str | None  # the optional package it needs (None: tiltfusion itself)
    what: str
    latency: str | None = None


ESTIMATORS: Registry = Registry("estimator", {e.label: e for e in (
    Entrant("tiltfusion", _tiltfusion, None, "Tilt3D online filter, defaults (Tilt3D().run)"),
    Entrant("tiltfusion-tuned", _tiltfusion_tuned, None, "Tilt3D online filter tuned on the trial's own log, "
            "no truth (tune3d.tune_tilt3d)"),
    Entrant("tiltfusion-offline", _tiltfusion_offline, None, "Tilt3D offline smoother, defaults (Tilt3D().smooth)"),
    Entrant("tiltfusion+latency", None, None, "Tilt3D online, defaults, predicted ahead by the IMU's latency "
            "fitted leave-one-out on the other trials' reference", latency="online"),
    Entrant("tiltfusion-offline+latency", None, None, "Tilt3D smoother, defaults, at t + the IMU's latency "
            "fitted leave-one-out on the other trials' reference", latency="offline"),
    Entrant("vqf", _vqf, "vqf", "VQF online 6D, defaults (VQF(Ts).updateBatch, quat6D)"),
    Entrant("offlineVQF", _offline_vqf, "vqf", "vqf.offlineVQF 6D, defaults"),
    Entrant("imufusion", _imufusion, "imufusion", "x-io Fusion AHRS, defaults, no magnetometer"),
    Entrant("madgwick", _madgwick, "ahrs", "ahrs.filters.Madgwick, IMU gain 0.033"),
)})


def _installed(module: str | None) -> bool:
    if module is None:
        return True
    import importlib.util

    return importlib.util.find_spec(module) is not None


def _version(module: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    names = {"ahrs": "AHRS"}
    try:
        return version(names.get(module, module))
    except PackageNotFoundError:  # pragma: no cover
        return "?"


# ------------------------------------------------------------------ the benchmark

@dataclass
class BenchResult:
    """Inclination RMSE [deg] per trial and estimator (None: not installed), their means,
    the batch timing, and what ran."""

    trials: list[str]
    samples: dict[str, int]
    rmse: dict[str, dict[str, float | None]]   # estimator -> trial -> RMSE
    seconds: dict[str, float]                   # estimator -> total wall time
    timing: dict[str, float] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    honesty: dict[str, dict[str, float]] = field(default_factory=dict)  # trial -> nees, rest_rmse_deg
    latency_s: dict[str, dict[str, float]] = field(default_factory=dict)  # estimator -> trial -> latency used
    notes: list[str] = field(default_factory=list)

    def mean(self, label: str) -> float | None:
        vals = list(self.rmse[label].values())
        return None if any(v is None for v in vals) else float(np.mean(vals))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["mean_rmse_deg"] = {k: self.mean(k) for k in self.rmse}
        d["metric"] = "RMS of BROAD's inclination error over movement samples with a reference [deg]"
        d["data"] = ATTRIBUTION
        return d


def _best_ns(fns: dict, repeats: int, per: int) -> dict[str, float]:
    """The best of ``repeats`` rounds of each of ``fns``, in ns per one of ``per`` (samples,
    calls): the functions take turns within a round, so a burst of load hits them all."""
    best = dict.fromkeys(fns, math.inf)
    for _ in range(repeats):
        for key, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[key] = min(best[key], time.perf_counter() - t0)
    return {key: v / per * 1e9 for key, v in best.items()}


def _time_batch(trial: BroadTrial, repeats: int = 7) -> dict[str, float]:
    """Best ns per sample of tiltfusion's batch run and vqf's C++ updateBatch on one trial,
    the two taking turns in each round (a burst of load hits both)."""
    from tiltfusion.estimators.tilt3d import Tilt3D, TiltEstimates

    out = TiltEstimates.empty(len(trial))
    Tilt3D().run(trial.t, trial.gyro, trial.acc, out=out)  # compiled or loaded from the cache before timing
    fns = {"tiltfusion_run_ns": lambda: Tilt3D().run(trial.t, trial.gyro, trial.acc, out=out)}
    if _installed("vqf"):
        from vqf import VQF

        gyr = trial.gyro_rad
        fns["vqf_updateBatch_ns"] = lambda: VQF(1.0 / trial.rate_hz).updateBatch(gyr, trial.acc)
    res = _best_ns(fns, repeats, len(trial))
    if "vqf_updateBatch_ns" in res:
        res["ratio"] = res["tiltfusion_run_ns"] / res["vqf_updateBatch_ns"]
    res.update(_time_update(trial))
    return res


def _time_update(trial: BroadTrial, n: int = 20000, repeats: int = 5) -> dict[str, float]:
    """Best ns per call of one-sample updates from a Python loop: Tilt3D.update and
    TiltKalman.update beside vqf's C++ VQF.update, taking turns (same load for all)."""
    from tiltfusion.estimators import TiltKalman
    from tiltfusion.estimators.tilt3d import Tilt3D

    n = min(n, len(trial))
    g, a, dt = trial.gyro[:n].tolist(), trial.acc[:n].tolist(), 1.0 / trial.rate_hz
    f = Tilt3D()
    k = TiltKalman()
    f.update(*g[0], *a[0], dt)
    k.update(g[0][0], a[0][0], dt)

    def t3d():
        u = f.update
        for i in range(n):
            gi, ai = g[i], a[i]
            u(gi[0], gi[1], gi[2], ai[0], ai[1], ai[2], dt)

    def kal():
        u = k.update
        for i in range(n):
            u(g[i][0], a[i][0], dt)

    fns = {"tilt3d_update_ns": t3d, "kalman_update_ns": kal}
    if _installed("vqf"):
        from vqf import VQF

        v = VQF(dt)
        gr = [np.radians(np.array(x)) for x in g[:n]]
        ar = [np.array(x) for x in a[:n]]

        def vq():
            u = v.update
            for i in range(n):
                u(gr[i], ar[i])

        fns["vqf_update_ns"] = vq

    def empty():
        for i in range(n):
            gi, ai = g[i], a[i]

    fns["loop_ns"] = empty
    return _best_ns(fns, repeats, n)


def honesty(tr: BroadTrial, latency_s: float = 0.0) -> dict[str, float]:
    """Is the online filter's tilt_std honest on a trial? NEES = mean squared error over
    mean tilt_std^2 on the movement samples, and the error's RMS on the still samples with
    a reference (the filter then reads the accelerometer: what is left is mostly the
    reference's own error and the sensor's calibration), which bounds what NEES may exceed 1 by.
    ``latency_s``: the IMU's latency against the reference, compensated first."""
    from tiltfusion.estimators.latency import compensate_latency
    from tiltfusion.estimators.tilt3d import Tilt3D

    est = compensate_latency(Tilt3D().run(tr.t, tr.gyro, tr.acc), tr.gyro, latency_s, offline=False)
    e = inclination_error_deg(est.quat, tr.quat_ref)
    k = tr.scored
    still = ~tr.movement & np.all(np.isfinite(tr.quat_ref), axis=1)
    e2, s2 = float(np.mean(e[k] ** 2)), float(np.mean(est.tilt_std[k] ** 2))
    rest = float(np.sqrt(np.mean(e[still] ** 2))) if still.any() else math.nan
    return {"nees": e2 / s2, "rest_rmse_deg": rest, "nees_less_reference": max(e2 - rest ** 2, 0.0) / s2
            if math.isfinite(rest) else math.nan, "tilt_std_deg": math.sqrt(s2), "latency_s": latency_s}


def run_benchmark(paths, estimators: list[str] | None = None, all_samples: bool = False, timing: bool = True,
                  progress: Callable[[str], None] | None = None,
                  step: Callable[[int, int], None] | None = None) -> BenchResult:
    """Score every estimator on every trial (see the module doc); ``progress`` hears what
    runs, ``step(done, total)`` the runs done (a progress bar)."""
    labels = list(ESTIMATORS) if estimators is None else list(estimators)
    for lab in labels:
        ESTIMATORS[lab]  # an unknown name is refused before any work
    files = find_trials(paths)
    trials = [load_trial(f, all_samples=all_samples) for f in files]
    res = BenchResult(trials=[t.name for t in trials], samples={t.name: int(t.scored.sum()) for t in trials},
                      rmse={lab: {} for lab in labels}, seconds=dict.fromkeys(labels, 0.0))
    done, total = 0, len(labels) * len(trials)
    for lab in labels:
        e = ESTIMATORS[lab]
        ok = _installed(e.module)
        if e.module is not None:
            res.versions[e.module] = _version(e.module) if ok else "not installed"
        if e.latency is not None:
            _latency_entrant(res, lab, e.latency == "offline", trials, progress)
            continue
        for tr in trials:
            if not ok:
                res.rmse[lab][tr.name] = None
                continue
            if progress:
                progress(f"{lab} on {tr.name}")
            t0 = time.perf_counter()
            q = e.run(tr)
            res.seconds[lab] += time.perf_counter() - t0
            err = inclination_error_deg(q, tr.quat_ref)[tr.scored]
            res.rmse[lab][tr.name] = float(np.sqrt(np.mean(err ** 2)))
            done += 1
            if step:
                step(done, total)
    from tiltfusion import __version__

    res.versions.update(tiltfusion=__version__, python=platform.python_version(), numpy=np.__version__)
    if "tiltfusion" in labels:
        lat = res.latency_s.get("tiltfusion+latency", {})
        res.honesty = {tr.name: honesty(tr, lat.get(tr.name) or 0.0) for tr in trials}
        for tr in trials:  # and without it: what the latency did to the figure
            h = res.honesty[tr.name]
            h["nees_uncompensated"] = honesty(tr)["nees"] if h["latency_s"] else h["nees"]
    if timing and trials:
        res.timing = _time_batch(max(trials, key=len))
        res.timing["trial"] = max(trials, key=len).name
    res.notes.append(ATTRIBUTION)
    return res


def _latency_entrant(res: BenchResult, label: str, offline: bool, trials, progress) -> None:
    """Score a +latency entrant: each trial with the latency fitted on the others (none: 0)."""
    tables = []
    for tr in trials:
        if progress:
            progress(f"{label} on {tr.name}")
        t0 = time.perf_counter()
        tables.append(latency_table(tr, tilt3d_run(tr, offline), offline))
        res.seconds[label] += time.perf_counter() - t0
    res.latency_s[label] = {}
    for h, tr in enumerate(trials):
        others = [tb for j, tb in enumerate(tables) if j != h]
        lat = fit_latency(others) if others else 0.0
        res.latency_s[label][tr.name] = lat
        res.rmse[label][tr.name] = float(tables[h][LATENCY_GRID_S.index(lat)])


def format_table(res: BenchResult) -> str:
    """The result as a Markdown table: one row per estimator, one column per trial, the mean."""
    short = [t.split("_")[0] for t in res.trials]
    lines = ["| estimator | " + " | ".join(short) + " | mean |", "|---" * (len(short) + 2) + "|"]
    for lab, per in res.rmse.items():
        cells = ["not installed" if v is None else f"{v:.3f}" for v in per.values()]
        m = res.mean(lab)
        lines.append(f"| {lab} | " + " | ".join(cells) + f" | {'' if m is None else f'{m:.3f}'} |")
    lines.append("")
    lines.append("Inclination RMSE [deg] over movement samples; trials: " + ", ".join(res.trials) + ".")
    if res.timing:
        t = res.timing
        line = f"Batch cost on {t['trial']}: tiltfusion Tilt3D.run {t['tiltfusion_run_ns']:.0f} ns/sample"
        if "ratio" in t:
            line += (f", vqf VQF.updateBatch (C++) {t['vqf_updateBatch_ns']:.0f} ns/sample: "
                     f"ratio {t['ratio']:.2f} (<= 1: no more costly)")
        lines.append(line + ".")
        if "tilt3d_update_ns" in t:
            line = (f"One sample from a Python loop: Tilt3D.update {t['tilt3d_update_ns']:.0f} ns, TiltKalman.update "
                    f"{t['kalman_update_ns']:.0f} ns")
            if "vqf_update_ns" in t:
                line += f", vqf VQF.update (C++) {t['vqf_update_ns']:.0f} ns"
            lines.append(line + f" (the bare loop: {t['loop_ns']:.0f} ns).")
    if "vqf" in res.rmse and "tiltfusion" in res.rmse and res.mean("vqf") is not None:
        worst = max(res.trials, key=lambda tr: res.rmse["tiltfusion"][tr] / res.rmse["vqf"][tr])
        lines.append(f"Worst trial against vqf: {worst}, tiltfusion {res.rmse['tiltfusion'][worst]:.3f} vs "
                     f"{res.rmse['vqf'][worst]:.3f} ({100 * (res.rmse['tiltfusion'][worst] / res.rmse['vqf'][worst] - 1):+.1f} %).")
    for lab, lat in res.latency_s.items():
        lines.append(f"{lab}: the IMU's latency against the reference, each trial's fitted on the other trials "
                     f"(leave-one-out; one trial alone: 0): " + ", ".join(
                         f"{tr.split('_')[0]} {1000 * v:.1f} ms" for tr, v in lat.items()) + ".")
    if res.honesty:
        lat = "with the latency compensated, " if res.latency_s.get("tiltfusion+latency") else ""
        lines.append(f"Honest sigma (tiltfusion online, {lat}defaults): " + "; ".join(
            f"{tr.split('_')[0]}: NEES {h['nees']:.2f}, {h['nees_less_reference']:.2f} less the still-sample error "
            f"{h['rest_rmse_deg']:.2f} deg (tilt_std {h['tilt_std_deg']:.2f} deg; NEES {h['nees_uncompensated']:.2f} "
            f"without the latency)" for tr, h in res.honesty.items()) + ".")
    lines.append(ATTRIBUTION + ".")
    return "\n".join(lines)


def plot_bars(res: BenchResult, path: str | Path) -> None:
    """Grouped bars: RMSE per trial and the mean, one colour per estimator (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tiltfusion.io.logs import atomic_write

    labels = [lab for lab in res.rmse if res.mean(lab) is not None]
    groups = [t.split("_")[0] for t in res.trials] + ["mean"]
    x = np.arange(len(groups))
    w = 0.8 / max(1, len(labels))
    fig, ax = plt.subplots(figsize=(max(7.0, 1.3 * len(groups) + 3), 4.6), constrained_layout=True)
    every = [v for lab in labels for v in list(res.rmse[lab].values()) + [res.mean(lab)]]
    # a peer far off the others would flatten the rest: clip its bars, and say so on them
    clip = min(max(every), 3.0 * float(np.median(every)))
    for k, lab in enumerate(labels):
        vals = [res.rmse[lab][t] for t in res.trials] + [res.mean(lab)]
        bars = ax.bar(x - 0.4 + w * (k + 0.5), np.minimum(vals, clip), w, label=lab, color=f"C{k}",
                      edgecolor="black" if lab.startswith("tiltfusion") else "none", linewidth=0.8)
        ax.bar_label(bars, labels=[f"{v:.2f}" + ("\u2191" if v > clip else "") for v in vals],
                     fontsize=7, padding=1, rotation=90)
    ax.set_xticks(x, [f"trial {g}" if g != "mean" else "mean" for g in groups])
    ax.set_ylabel("inclination RMSE [deg] (\u2191: bar clipped)")
    ax.set_ylim(0, 1.3 * clip)
    ax.set_title("BROAD: inclination error over movement samples (lower is better)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(axis="y", alpha=0.3)
    fig.text(0.01, 0.005, ATTRIBUTION, fontsize=6, color="0.35", ha="left", va="bottom")
    fig.get_layout_engine().set(h_pad=0.25)
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    plt.close(fig)


def write_json(res: BenchResult, path: str | Path) -> None:
    from tiltfusion.io.logs import atomic_write

    with atomic_write(path) as f:
        json.dump(res.to_dict(), f, indent=2)
        f.write("\n")
