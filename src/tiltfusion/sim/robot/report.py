"""``tiltfusion balance``: every scenario with every estimator, and the files that show it.

:func:`run_balance` runs the closed loop for each (scenario, estimator) pair with one
controller, and writes into one folder, each file whole or not at all:

* ``metrics.json``: ``{scenario: {estimator: {metric: value}}}``;
* ``settings.json``: what was run (controller, robot, sensors, seed, Kalman tuning, speed)
  and the metric definitions (:data:`~.closedloop.METRIC_DEFINITIONS`);
* ``table.md``: the table :func:`format_table` prints, and the definitions;
* ``robot.toml``: the robot parameters used, to edit and pass back (``--robot``);
* ``balance_<scenario>.png``: tilt, estimate error, voltage and wheel travel (:mod:`.figures`);
* ``balance_<scenario>.gif``: the robots side by side (:mod:`.animate`), for the
  scenario chosen by ``animate`` (default: ``push`` if run, else the first).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from tiltfusion.errors import InputError, ParameterError, setting
from tiltfusion.estimators import KalmanParams, TiltKalman
from tiltfusion.files import jsonable as _jsonable
from tiltfusion.io.logs import atomic_write
from ..scenarios import check_seed
from tiltfusion.io.robot_profile import sensors_of
from tiltfusion.sensors.models import SensorProfile
from .closedloop import (BALANCE_ESTIMATORS, DEFAULT_IMU_SCENARIOS, DEFAULT_SCENARIOS, METRIC_DEFINITIONS, BalanceRun,
                         SimConfig, describe,
                         get_balance_scenario, kalman_for_balance, simulate_balance)
from .control import CONTROLLERS, TUNINGS, make_controller, tunings_from_dict
from .imu import IMU_PRESETS, get_imu, is_imu_name
from .imu_loop import IMU_ESTIMATORS, mems_kalman, model_aided_for
from .model import ROBOT_PRESETS, RobotParams, get_robot, read_robot_file, save_robot

__all__ = ["run_balance", "format_table", "DEFAULT_ESTIMATORS"]

DEFAULT_ESTIMATORS = ("kalman", "complementary", "inclinometer", "gyro")
#: with a MEMS IMU (``sensors="mpu6050"``)
DEFAULT_IMU_ESTIMATORS = ("kalman", "adaptive", "tilt3d", "model-aided", "perfect")
#: the GIF shows at most this much of its scenario [s] (at 3x, a 12 s GIF)
ANIMATION_MAX_S = 36.0

_COLUMNS = ("scenario", "estimator", "stayed up", "time up [s]", "RMS tilt [deg]", "RMS tilt error [deg]",
            "RMS wheel travel [m]", "peak voltage [V]", "largest push survived [N s]")


def _row(scenario: str, estimator: str, m: dict[str, Any]) -> list[str]:
    push = m.get("largest_push_survived_ns")
    return [scenario, estimator, "yes" if m["survived"] else "no", f"{m['time_up_s']:.2f}",
            f"{m['rms_tilt_deg']:.2f}", f"{m['rms_tilt_error_deg']:.2f}",
            f"{m['rms_wheel_travel_m']:.3f}" + (" (ran off)" if m["survived"] and m["drifted_away"] else ""),
            f"{m['peak_voltage_v']:.1f}", "-" if push is None else f"{push:g}"]


def format_table(metrics: dict[str, dict[str, dict[str, Any]]]) -> str:
    """An aligned Markdown table, one row per (scenario, estimator), and a line per
    estimator saying in how many scenarios it kept the robot up."""
    rows = [_row(sc, est, m) for sc, per in metrics.items() for est, m in per.items()]
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(_COLUMNS)]
    right = {i for i in range(3, len(_COLUMNS))}

    def line(cells):
        return "| " + " | ".join(c.rjust(w) if i in right else c.ljust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths))) + " |"

    out = [line(_COLUMNS), "|" + "|".join(("-" * (w + 1) + ":") if i in right else "-" * (w + 2)
                                          for i, w in enumerate(widths)) + "|"]
    out += [line(r) for r in rows]
    estimators = list(dict.fromkeys(est for per in metrics.values() for est in per))
    out.append("")
    for est in estimators:
        ms = [(sc, per[est]) for sc, per in metrics.items() if est in per]
        up = [sc for sc, m in ms if m["survived"]]
        ran = [sc for sc, m in ms if m["survived"] and m["drifted_away"]]
        fell = [f"{sc} at {m['fell_at_s']:.2f} s" for sc, m in ms if not m["survived"]]
        text = f"{est}: kept the robot up in {len(up)} of {len(ms)} scenarios"
        if ran:
            text += f" (ran off in {', '.join(ran)})"
        if fell:
            text += f"; fell in {', '.join(fell)}"
        out.append(f"* {text}")
    return "\n".join(out) + "\n"


def _animated(sc_names: list[str], animate: str | bool | None) -> str | None:
    if animate is True:
        return "push" if "push" in sc_names else sc_names[0]
    return str(animate) if animate else None


def _scenario_names(scenarios: Sequence[str] | None, on_imu: bool) -> list[str]:
    return list(scenarios) if scenarios else list(DEFAULT_IMU_SCENARIOS if on_imu else DEFAULT_SCENARIOS)


def planned_files(scenarios: Sequence[str] | None = None, animate: str | bool | None = True,
                  sensors: str | SensorProfile = "paper") -> tuple[str, ...]:
    """The names :func:`run_balance` writes into its folder for these scenarios."""
    sc_names = _scenario_names(scenarios, is_imu_name(sensors))
    anim = _animated(sc_names, animate)
    return ("metrics.json", "settings.json", "table.md", "robot.toml") + tuple(
        f"balance_{s}.png" for s in sc_names) + ((f"balance_{anim}.gif",) if anim else ())


def run_balance(out_dir: str | Path = "tiltfusion-balance", scenarios: Sequence[str] | None = None,
                estimators: Sequence[str] | None = None, controller: str = "lqr",
                robot: str | RobotParams = "small", sensors: str | SensorProfile = "paper", seed: int = 0,
                config: SimConfig | None = None, animate: str | bool | None = True,
                progress: Callable[[str], None] | None = None, imu_height_m: float | None = None,
                imu_rate_hz: float | None = None, step: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run every scenario with every estimator and write the results into ``out_dir``;
    ``progress`` hears each run's summary, ``step(done, total)`` the runs done (a progress bar).

    animate: a scenario name, True (``push`` if run, else the first scenario) or False.
    sensors: a sensor profile, or a MEMS IMU preset (``"mpu6050"``, :mod:`.imu`) mounted
    ``imu_height_m`` above the axle and sampled at ``imu_rate_hz`` (the control rate then).
    Returns ``{"metrics": ..., "table": str, "files": [paths], "runs": {scenario: [BalanceRun]}}``.
    Names are checked before anything runs, so a typo costs nothing.
    """
    from .animate import animate_runs
    from .figures import plot_scenario

    say = progress or (lambda s: None)
    on_imu = is_imu_name(sensors)
    sc_names = _scenario_names(scenarios, on_imu)
    if not on_imu and (imu_height_m is not None or imu_rate_hz is not None):
        raise ParameterError(f"an IMU height or rate needs a MEMS IMU as the sensors (presets: {', '.join(IMU_PRESETS)})")
    est_names = list(estimators) if estimators else list(DEFAULT_IMU_ESTIMATORS if on_imu else DEFAULT_ESTIMATORS)
    scs = [get_balance_scenario(s) for s in sc_names]
    # model-aided on the paper's sensors: the inclinometer feels the specific force too (paper_aided)
    known = tuple(IMU_ESTIMATORS) if on_imu else (*BALANCE_ESTIMATORS, "model-aided")
    for e in est_names:
        if e not in known:
            raise ParameterError(f"unknown estimator '{e}' (known{' on an IMU' if on_imu else ''}: {', '.join(known)}"
                                 f"{'' if on_imu else '; adaptive, tilt3d, perfect need ' + setting('sensors', 'mpu6050')})")
    if controller not in CONTROLLERS:
        raise ParameterError(f"unknown controller '{controller}' (known: {', '.join(CONTROLLERS)})")
    if len(set(sc_names)) != len(sc_names) or len(set(est_names)) != len(est_names):
        raise ParameterError("each scenario and each estimator may be named once")
    rp = get_robot(robot)
    if on_imu:
        prof = get_imu(sensors, height_m=imu_height_m, rate_hz=imu_rate_hz)
        ts = prof.ts_s
    else:
        prof = sensors if isinstance(sensors, SensorProfile) else sensors_of(sensors)  # the whole file checked
        ts = prof.adc.ts_s
    cfg = config if config is not None else SimConfig()
    # a robot file may carry the controllers' tunings, a sensor profile the Kalman filter's
    robot_file = isinstance(robot, (str, Path)) and str(robot) not in ROBOT_PRESETS
    tunings = tunings_from_dict(read_robot_file(robot), str(robot)) if robot_file else {}
    try:
        ctrl = make_controller(controller, rp, ts, tunings.get(controller))  # bad gains fail here
    except ParameterError as e:
        if controller in tunings:
            raise InputError(str(robot), f"[{controller}]: {e}") from None
        raise
    kalman = mems_kalman(prof) if on_imu else kalman_for_balance(prof)
    if isinstance(sensors, (str, Path)) and Path(sensors).suffix.lower() == ".toml":
        kalman = _with_filter_table(kalman, Path(sensors))
    factories = {e: (lambda: TiltKalman(kalman)) if e == "kalman" and not on_imu else e for e in est_names}
    anim = _animated(sc_names, animate)
    if anim is not None and anim not in sc_names:
        raise ParameterError(f"cannot animate scenario '{anim}': it is not among those run ({', '.join(sc_names)})")
    check_seed(seed)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(str(out), "exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)

    metrics: dict[str, dict[str, dict[str, Any]]] = {}
    runs: dict[str, list[BalanceRun]] = {}
    files: list[str] = []
    sim_s = wall_s = 0.0
    total = len(scs) * len(est_names) + (anim is not None)
    for sc in scs:
        runs[sc.name] = []
        metrics[sc.name] = {}
        for est in est_names:
            if step:
                step(sum(map(len, runs.values())), total)
            run = simulate_balance(sc, factories[est], ctrl, rp, prof, seed=seed, config=cfg)
            runs[sc.name].append(run)
            metrics[sc.name][est] = run.metrics
            sim_s += float(run.t[-1])
            wall_s += run.wall_s
            say(describe(run))
        png = out / f"balance_{sc.name}.png"
        plot_scenario(png, runs[sc.name])
        files.append(str(png))
    if step:
        step(total - (anim is not None), total)
    if anim is not None:
        gif = out / f"balance_{anim}.gif"
        t0 = time.perf_counter()
        frames = animate_runs(gif, runs[anim], t_end_s=ANIMATION_MAX_S)
        say(f"animated '{anim}': {frames} frames in {time.perf_counter() - t0:.1f} s")
        files.append(str(gif))
        if step:
            step(total, total)

    table = format_table(metrics)
    settings = {
        "controller": controller, "robot": rp.to_dict(), "sensors": prof.name, "seed": seed,
        "control_period_s": ts, "substeps": cfg.substeps, "fall_tilt_deg": cfg.fall_tilt_deg,
        "incl_senses_acceleration": cfg.incl_senses_acceleration,
        "kalman": kalman.to_dict(),
        **({"imu": prof.to_dict(), "model_aided": model_aided_for(prof, rp).to_dict()} if on_imu else {}),
        "controller_tuning": _tuning_of(ctrl),
        "scenarios": {sc.name: sc.description for sc in scs},
        "simulated_s": sim_s, "wall_s": wall_s, "realtime_factor": sim_s / wall_s if wall_s > 0 else math.inf,
    }
    jpath = out / "metrics.json"
    with atomic_write(jpath, "w") as f:
        json.dump(_jsonable(metrics), f, indent=2)
        f.write("\n")
    spath = out / "settings.json"
    with atomic_write(spath, "w") as f:
        json.dump(_jsonable({"settings": settings, "definitions": METRIC_DEFINITIONS}), f, indent=2)
        f.write("\n")
    tpath = out / "table.md"
    with atomic_write(tpath, "w") as f:
        f.write(f"# tiltfusion balance\n\ncontroller `{controller}`, robot `{rp.name}`, sensors `{prof.name}`, "
                f"seed {seed}, control period {ts:g} s\n\n")
        f.write(table)
        f.write("\nMetrics:\n\n" + "".join(f"* `{k}`: {v}\n" for k, v in METRIC_DEFINITIONS.items()))
    rpath = out / "robot.toml"
    save_robot(rp, rpath, {name: (tunings.get(name) or cls()) for name, cls in TUNINGS.items()})
    files = [str(jpath), str(spath), str(tpath), str(rpath)] + files
    return {"metrics": metrics, "table": table, "files": files, "runs": runs, "settings": settings}


def _tuning_of(ctrl) -> dict[str, Any] | None:
    t = getattr(ctrl, "weights", None) or getattr(ctrl, "gains", None)
    return dataclasses.asdict(t) if dataclasses.is_dataclass(t) else None


def _with_filter_table(params: KalmanParams, path: Path) -> KalmanParams:
    """The Kalman tuning with a sensor profile's [filter] table applied, read as every
    filtering command reads it (:func:`tiltfusion.io.robot_profile.load_filter_section`)."""
    from tiltfusion.io.robot_profile import load_filter_section

    table = load_filter_section(str(path))
    try:
        return params.replace(**table)
    except ParameterError as e:
        raise InputError(str(path), f"[filter]: {e}") from None
