"""What `filter`, `stream`, `export-c`, `tune` and `calibrate` decide before they filter:
which tuning applies, whether the log must tune itself first, the model-matched or the
2-state filter, and the profile a calibration or a tuning writes.

The order of the tuning, one rule everywhere (:func:`tuning_source`): the settings
``q_angle``, ``q_drift``, ``r`` given, else the profile's [filter] table, else nothing
(``"defaults"``): then `filter` tunes itself on the first :data:`AUTO_TUNE_WINDOW_S` of
the log (:func:`tune_before_filter`), `stream` and `export-c` use the plain defaults. A
profile's [matched] table is used instead unless a 2-state tuning is given or
``two_state`` (:func:`matched_params`).

Messages name settings as `` `name` `` (tiltfusion.errors.setting); the command line
shows them as its flags.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tiltfusion.errors import ParameterError, setting
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.io.logs import LogChunk, LogFormat, LogReport, read_window

__all__ = ["AUTO_TUNE_WINDOW_S", "TUNE_STAGES", "TWO_STATE_SETTINGS", "kalman_params", "tuning_source", "matched_params",
           "matched_filter", "matched_summary", "choose_matched", "tune_before_filter", "ranges_seen",
           "tune_summary", "TuneOutcome", "tune_profile", "CalibrationOutcome", "calibrate_profile"]

#: `filter` tunes itself on at most this much of the start of a log [s]
AUTO_TUNE_WINDOW_S = 300.0
#: what :func:`tune_profile` does, in order (its ``stage`` callback hears each name)
TUNE_STAGES = ("reading the log", "identifying the sensors' errors", "choosing the filter")
#: the settings that are a 2-state tuning (given, they rule out self-tuning and [matched])
TWO_STATE_SETTINGS = ("q_angle", "q_drift", "r")

Echo = Callable[[str], None]


def _is_file_profile(sensors: str | None) -> bool:
    return sensors is not None and Path(sensors).suffix.lower() == ".toml"


def kalman_params(sensors: str | None, overrides: dict):
    """Filter parameters: defaults, then the profile's [filter] section, then ``overrides``."""
    from tiltfusion.estimators import KalmanParams
    from tiltfusion.io.robot_profile import load_filter_section

    values = load_filter_section(sensors) if _is_file_profile(sensors) else {}
    values.update({k: v for k, v in overrides.items() if v is not None})
    return KalmanParams(**values)


def tuning_source(sensors: str | None, overrides: dict) -> str:
    """Where the 2-state tuning comes from: "profile [filter]", "options" (a setting of
    :data:`TWO_STATE_SETTINGS` given) or "defaults" (nothing says how to filter)."""
    from tiltfusion.io.robot_profile import load_filter_section

    if _is_file_profile(sensors) and load_filter_section(sensors):
        return "profile [filter]"
    if any(overrides.get(k) is not None for k in TWO_STATE_SETTINGS):
        return "options"
    return "defaults"


def matched_params(sensors: str, options: dict, two_state: bool):
    """The profile's model-matched filter ([matched] table), unless ``two_state`` or a 2-state
    tuning (q_angle, q_drift, r in ``options``) is given."""
    from tiltfusion.estimators.matched import MatchedParams
    from tiltfusion.io.robot_profile import load_matched_section

    if two_state or any(options.get(k) is not None for k in TWO_STATE_SETTINGS) or not _is_file_profile(sensors):
        return None
    table = load_matched_section(sensors)
    if not table:
        return None
    try:
        return MatchedParams(**table)
    except ParameterError as e:
        raise ParameterError(f"{sensors}: [matched]: {e}") from None


def matched_filter(p):
    from tiltfusion.estimators.matched import MatchedFilter

    return MatchedFilter(p)


def matched_summary(p) -> str:
    parts = [f"model-matched filter: q_angle={p.q_angle:.4g}, q_drift={p.q_drift:.4g}, incl_var={p.incl_var:.4g}, "
             f"corr {p.incl_corr_s:.3g} s, lag {p.incl_lag_s:.3g} s"] + p.features()
    return ", ".join(parts)


def choose_matched(data, res, prof, two_state: bool):
    """After tuning: the model-matched filter where it wins (tiltfusion.tuning.matched_fit.choose),
    with the ratio of expected angle MSEs, the reason and the fit's notes."""
    from tiltfusion.tuning.matched_fit import choose

    fit, ratio, why = choose(res, data.t, data.gyro, data.incl, prof.sensors.gyro.range_dps)
    if fit is None:
        return None, ratio, "", []
    return (fit.params if why and not two_state else None), ratio, why, fit.notes


def tune_summary(res) -> str:
    p = res.params
    drift = "random-walk drift" if math.isinf(p.drift_T_s) else \
        f"drift T={p.drift_T_s:.4g} s, C1={p.drift_c1_dps:.4g}, C2={p.drift_c2_dps:.4g} deg/s"
    expected = "" if res.expected is None else (
        f"expected angle RMSE {math.sqrt(res.expected_mse_deg2):.3g} deg under the identified model "
        f"({res.cost_ratio:.3g}x the model-matched filter's MSE), NEES {res.expected.nees:.3g}; ")
    return (f"q_angle={p.q_angle:.4g} deg^2/s, q_drift={p.q_drift:.4g} (deg/s)^2/s, r={p.r:.4g} deg^2, {drift}; "
            f"{expected}NIS mean {res.filter_consistency.mean:.3g}, {100 * res.filter_consistency.inside_95:.0f} % "
            f"inside the 95 % bounds; {res.seconds:.2f} s")


def ranges_seen(profile, gyro, incl, echo: Echo) -> None:
    """With the generic profile nothing is refused for range: say what the log holds."""
    if profile.name != "generic" or not len(gyro):
        return
    ok = np.isfinite(incl)
    inc = f"{np.min(incl[ok]):.4g} .. {np.max(incl[ok]):.4g} deg" if ok.any() else "no readings"
    echo(f"note: sensors 'generic' (no {setting('sensors')}): the log's gyro spans {np.min(gyro):.4g} .. "
         f"{np.max(gyro):.4g} deg/s, its inclinometer {inc}; name the sensors for range checks")


def tune_before_filter(log: str, sensors: str, overrides: dict, fmt: LogFormat | None, echo: Echo,
                       two_state: bool = False):
    """`filter` with nothing to say how to filter: tune on (the start of) the log first;
    returns the 2-state parameters, the model-matched filter's (None: not used) and a word
    on the tuning."""
    from tiltfusion.io.robot_profile import read_profile, tuning_inputs
    from tiltfusion.tuning.selftune import TuningError, tune

    prof = read_profile(sensors)
    data, _, cut = read_window(log, prof.sensors, AUTO_TUNE_WINDOW_S, fmt=fmt)
    span = f"the first {AUTO_TUNE_WINDOW_S:g} s of the log" if cut else "the log"
    qa, qd, r = (setting(k) for k in TWO_STATE_SETTINGS)
    try:
        res = tune(data.t, data.gyro, data.incl, **tuning_inputs(prof))
    except TuningError as e:
        echo(f"warning: cannot tune on {span} ({e}); filtered with the defaults (give {qa}, "
             f"{qd}, {r} or a tuned profile)")
        return kalman_params(None, overrides), None, "defaults (tuning failed)"
    echo(f"no filter tuning given (no [filter] table, {qa}, {qd} or {r}): "
         f"tuned on {span}: {tune_summary(res)} ({setting('no_tune')} uses the defaults)")
    fixed = {k: v for k, v in overrides.items() if v is not None and k not in TWO_STATE_SETTINGS}
    params = res.params.replace(**fixed)
    matched, ratio, why, notes = (None, math.nan, "", []) if fixed else choose_matched(data, res, prof, two_state)
    for w in res.warnings:  # the 2-state filter's NIS does not matter where it is not used
        if matched is None or not w.startswith("filter NIS mean"):
            echo(f"warning: {w}")
    for n in notes:
        echo(f"note: {n}")
    if matched is not None:
        echo(f"using the model-matched filter: {why} ({setting('two_state')} forces the 2-state filter)")
    elif why:
        echo(f"note: the model-matched filter would be better: {why} ({setting('two_state')} given)")
    return params, matched, "tuned on the log" + (", model-matched" if matched is not None else "")


# ---------------------------------------------------------------------------- tune, calibrate


@dataclass
class TuneOutcome:
    """What :func:`tune_profile` did: the tuning, the model-matched filter chosen (None: the
    2-state one), why, the notes and warnings to show, the rows tuned on."""

    res: Any
    data: LogChunk
    report: LogReport
    cut: bool
    truth: str | None
    matched: Any = None
    why: str = ""
    notes: list[str] = field(default_factory=list)


def tune_profile(log: str, out: str, sensors: str, *, truth: str | None = None, drift: str | None = None,
                 window_s: float | None = None, fmt: LogFormat | None = None, echo: Echo | None = None,
                 stage: Echo | None = None) -> TuneOutcome:
    """`tune` on a single-axis log: tune on (the first ``window_s`` of) ``log``, pick the
    model-matched filter where it wins (not with ``truth``), and write the profile ``out``:
    ``sensors``' tables with [filter], [tuning] and [matched] set. ``drift``: "auto", "fit",
    "random-walk", or "profile" (the calibrated drift model of ``sensors``, which must have one);
    None: the profile's if calibrated. ``echo`` hears the notes on the ranges seen, ``stage``
    the name of each of the :data:`TUNE_STAGES` as it starts (a progress bar)."""
    from tiltfusion.io.robot_profile import filter_table, matched_table, read_profile, tuning_inputs, tuning_table, write_profile
    from tiltfusion.tuning.selftune import tune

    stage = stage or (lambda what: None)
    stage(TUNE_STAGES[0])
    base = read_profile(sensors)
    data, report, cut = read_window(log, base.sensors, window_s, (truth,) if truth else (), fmt=fmt)
    inputs = tuning_inputs(base)
    if drift == "profile":
        if inputs["drift"] == "auto":
            raise ParameterError(f"{setting('drift', 'profile')}: '{sensors}' has no calibrated drift model "
                                 f"(run `tiltfusion calibrate` first)")
    elif drift is not None:
        inputs["drift"] = drift
    stage(TUNE_STAGES[1])
    res = tune(data.t, data.gyro, data.incl, truth=data.extra[truth] if truth else None, **inputs)
    stage(TUNE_STAGES[2])
    matched, _, why, notes = (None, math.nan, "", []) if truth else choose_matched(data, res, base, False)
    base.matched = matched_table(matched) if matched is not None else {}
    base.filter = filter_table(res.params)
    base.tuning = tuning_table(res, log)
    base.sensors = dataclasses.replace(base.sensors, source="tuned" if base.sensors.source == "preset"
                                       else base.sensors.source)
    write_profile(base, out)
    ranges_seen(base.sensors, data.gyro, data.incl, echo or (lambda m: None))
    return TuneOutcome(res, data, report, cut, truth, matched, why, notes)


@dataclass
class CalibrationOutcome:
    """What :func:`calibrate_profile` did: the calibration (``kind`` "single-axis": a
    :class:`~tiltfusion.tuning.calibrate.Calibration`; "imu": an ImuCalibration) and the
    notes to show (the log's, the calibration's, what was not carried over)."""

    kind: str
    cal: Any
    notes: list[str] = field(default_factory=list)


def calibrate_profile(log: str, out: str, sensors: str, *, fmt: LogFormat | None = None,
                      gravity_mps2: float | None = None, echo: Echo | None = None) -> CalibrationOutcome:
    """`calibrate` on a still log into the profile ``out``: a single-axis log's offsets, noise
    and drift model into the sensors and [calibration] (a [filter] of ``sensors`` is not
    carried over: it was tuned for other values); a 6-axis log's values into [calibration]
    and its noise into a [tilt3d] starting point, keeping ``sensors``' other tables.
    ``gravity_mps2``: local gravity [m/s^2] (None: standard gravity, geometry.GRAVITY_MPS2)."""
    from tiltfusion.io.imu_logs import is_imu_header
    from tiltfusion.io.robot_profile import Profile, calibration_table, read_profile, write_profile
    from tiltfusion.tuning.calibrate import apply_calibration, calibrate

    gravity_mps2 = GRAVITY_MPS2 if gravity_mps2 is None else gravity_mps2

    base = read_profile(sensors)
    if is_imu_header(log, fmt):
        return _calibrate_imu(log, out, base, fmt, gravity_mps2)
    data, report, _ = read_window(log, base.sensors, None, fmt=fmt)
    cal = calibrate(data.t, data.gyro, data.incl, base.sensors)
    write_profile(Profile(apply_calibration(base.sensors, cal), calibration=calibration_table(cal, log)), out)
    ranges_seen(base.sensors, data.gyro, data.incl, echo or (lambda m: None))  # after the checks
    notes = report.warnings() + cal.notes
    if base.filter:
        notes.append(f"the [filter] table of '{sensors}' was not carried over: tune again on a run")
    return CalibrationOutcome("single-axis", cal, notes)


def _calibrate_imu(log, out, base, fmt, gravity_mps2) -> CalibrationOutcome:
    from tiltfusion.io.robot_profile import imu_calibration_table, write_profile
    from tiltfusion.tuning.calibrate import CalibrationError, calibrate_imu
    from tiltfusion.tuning.tune3d import read_imu_log

    if Path(out).resolve() == Path(log).resolve():
        raise ParameterError(f"the profile to write ({out}) must not be the log ({log})")
    from tiltfusion.io.imu_logs import ACC_COLUMNS, GYRO_COLUMNS, subset_axis
    from tiltfusion.io.logs import CsvLog

    with CsvLog(log, fmt) as f:
        header = f.header
    # a partial log (what `filter --axis` reads, e.g. t,gy,ax,az): the columns it has are
    # calibrated, the others are said to be skipped and not written
    axis = subset_axis(header)
    absent = tuple(c for c in GYRO_COLUMNS + ACC_COLUMNS if c not in header)
    t, gyro, acc, report = read_imu_log(log, fmt=fmt, bad_acc="predict", axis=axis)
    if absent:  # the reader's note speaks of the filter; calibrate says its own
        report.notes = [n for n in report.notes if not n.startswith(f"{log}: no column(s)")]
    try:
        cal = calibrate_imu(t, gyro, acc, gravity_mps2=gravity_mps2, absent=absent)
    except CalibrationError as e:
        raise CalibrationError(f"{log}: {e}") from None
    base.calibration = imu_calibration_table(cal, log)
    # the measured noise densities (the largest axis), and the rate random walk where
    # resolved, as the profile's 3-D filter values to tune from
    start = {"gyro_noise_dps_per_sqrt_hz": max(m.value for m in cal.gyro_noise_dps_per_sqrt_hz if m.value == m.value),
             "acc_noise_mps2_per_sqrt_hz": max(m.value for m in cal.acc_noise_mps2_per_sqrt_hz if m.value == m.value)}
    if cal.gyro_bias_rw_dps_per_sqrt_s > 0:
        start["bias_rw_dps_per_sqrt_s"] = cal.gyro_bias_rw_dps_per_sqrt_s
    base.calibration["tilt3d"] = start
    write_profile(base, out)
    return CalibrationOutcome("imu", cal, report.warnings() + cal.notes)
