"""The whole TOML profile of one robot: sensors, filter tuning and where each came from.

    [profile]       name, source (preset, calibrated, tuned, file), created (date)
    [gyro], [inclinometer], [adc]   the sensor models (tiltfusion.sensors)
    [filter]        KalmanParams fields, read by every command that filters
    [matched]       MatchedParams fields: the model-matched filter (estimators/matched.py),
                    used instead of [filter] where present (unless --two-state)
    [calibration]   provenance of the calibrated values: log, date, still part, and one
                    table per value: value, unit, std (1 sigma), source = "calibrated"
    [tuning]        provenance of [filter]: log, date, method, window, NIS, and one table
                    per value: value, unit, ci95 = [low, high] (or "not determined"),
                    source = "tuned"
    [tilt3d]        Tilt3DParams fields (units in their names, docs/imu.md), read by
                    `filter --tilt3d`, `stream` and `export-c`; absent fields keep the defaults
    [tilt3d_tuning] provenance of [tilt3d]: log, date, method, window, log-likelihood, and
                    one table per tuned value: value, unit, ci95 (or "not determined")

Every command that takes ``--sensors``/``--profile`` reads it with :func:`read_profile`
(a preset name gives the preset with no [filter]); ``calibrate`` and ``tune`` write it
with :func:`write_profile`, keeping the tables they do not own.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltfusion.errors import InputError
from tiltfusion.files import read_toml, toml_table
from tiltfusion.sensors.models import PRESETS, SensorProfile, get_profile, save_profile

__all__ = ["Profile", "read_profile", "write_profile", "load_filter_section", "load_matched_section", "calibration_table",
           "tuning_table", "filter_table", "tuning_inputs", "load_tilt3d_section", "tilt3d_params", "described_tilt3d_params", "tilt3d_table",
           "tilt3d_tuning_table", "imu_calibration_table", "imu_axes", "sensors_of"]


@dataclass
class Profile:
    """A sensor profile with its optional [filter], [calibration] and [tuning] tables."""

    sensors: SensorProfile
    filter: dict[str, Any] = field(default_factory=dict)
    calibration: dict[str, Any] = field(default_factory=dict)
    tuning: dict[str, Any] = field(default_factory=dict)
    matched: dict[str, Any] = field(default_factory=dict)
    tilt3d: dict[str, Any] = field(default_factory=dict)
    tilt3d_tuning: dict[str, Any] = field(default_factory=dict)


def load_filter_section(path: str) -> dict:
    """The [filter] table of a profile: KalmanParams field names and values."""
    from tiltfusion.estimators import KalmanParams

    return toml_table(read_toml(path), "filter", KalmanParams, path)


def load_matched_section(path: str) -> dict:
    """The [matched] table of a profile (MatchedParams field names and values), {} if none."""
    from tiltfusion.estimators.matched import MatchedParams

    return toml_table(read_toml(path), "matched", MatchedParams, path)


def matched_table(params) -> dict[str, Any]:
    """MatchedParams as a [matched] table (inf is valid TOML)."""
    return {k: (v if isinstance(v, bool) else float(v)) for k, v in params.to_dict().items()}


def read_profile(name_or_path: str | Path) -> Profile:
    """A preset by name, or a profile file with its tables, each checked (the one reader of
    a whole profile file: sensors.models reads only the sensor tables)."""
    key = str(name_or_path)
    sensors = get_profile(key)
    if key in PRESETS:
        return Profile(sensors)
    data = read_toml(key)
    tables = {}
    for name in ("calibration", "tuning"):
        tables[name] = data.get(name, {})
        if not isinstance(tables[name], dict):
            raise InputError(key, f"[{name}] must be a table, got {name} = {tables[name]!r}")
    t3 = data.get("tilt3d_tuning", {})
    if not isinstance(t3, dict):
        raise InputError(key, "[tilt3d_tuning] must be a table")
    return Profile(sensors, load_filter_section(key), tables["calibration"], tables["tuning"],
                   matched=load_matched_section(key), tilt3d=_tilt3d_section(data, key), tilt3d_tuning=t3)


def sensors_of(name_or_path: str | Path) -> SensorProfile:
    """The sensors of a preset or a profile file, the whole file checked first
    (:func:`read_profile`): what every command that takes ``--sensors`` reads."""
    return read_profile(name_or_path).sensors


def write_profile(profile: Profile, path: str | Path) -> None:
    """Write the profile as TOML, whole or not at all."""
    extra = {k: v for k, v in (("filter", profile.filter), ("calibration", profile.calibration),
                                ("tuning", profile.tuning), ("matched", profile.matched), ("tilt3d", profile.tilt3d),
                                ("tilt3d_tuning", profile.tilt3d_tuning)) if v}
    save_profile(profile.sensors, path, extra=extra)


def _today() -> str:
    return _dt.date.today().isoformat()


def _num(x: float) -> float:
    return float(x)


def calibration_table(cal, log_file: str, date: str | None = None) -> dict[str, Any]:
    """The [calibration] provenance of a :class:`~tiltfusion.tuning.calibrate.Calibration`."""
    date = date or _today()

    def entry(m, key_in_profile: str) -> dict[str, Any]:
        d = {"value": _num(m.value), "unit": m.unit, "source": "calibrated", "sets": key_in_profile}
        if math.isfinite(m.std):
            d["std"] = _num(m.std)
        return d

    ag, ai = cal.allan_gyro, cal.allan_incl
    return {
        "log": str(log_file), "date": date, "samples": cal.samples,
        "still_from_s": cal.still_from_s, "still_to_s": cal.still_to_s, "notes": list(cal.notes),
        "incl_zero_v": entry(cal.incl_zero_v, "inclinometer.zero_v"),
        "incl_offset_deg": entry(cal.incl_offset_deg, ""),
        "gyro_mean_v": entry(cal.gyro_mean_v, ""),
        "gyro_offset_dps": entry(cal.gyro_offset_dps, ""),
        "gyro_noise_std_dps": entry(cal.gyro_noise_std_dps, "gyro.noise_std_dps"),
        "incl_noise_std_deg": entry(cal.incl_noise_std_deg, "inclinometer.noise_std_deg"),
        "incl_corr_s": entry(cal.incl_corr_s, "inclinometer.noise_corr_s"),
        "drift_T_s": entry(cal.drift.T_s, "gyro.drift_T_s"),
        "drift_c1_dps": entry(cal.drift.c1_dps, "gyro.drift_c1_dps"),
        "drift_c2_dps": entry(cal.drift.c2_dps, "gyro.drift_c2_dps"),
        "drift_fit": {"rms_residual_dps": _num(cal.drift.rms_residual_dps), "constant": cal.drift.constant},
        "allan_gyro": {"angle_random_walk_deg_per_sqrt_s": ag.white_density,
                       "bias_instability_dps": ag.bias_instability, "bias_instability_tau_s": ag.tau_min_s,
                       "rate_random_walk_dps_per_sqrt_s": ag.random_walk,
                       "rate_random_walk_resolved": ag.resolved_random_walk},
        "allan_incl": {"white_density_deg_sqrt_s": ai.white_density, "bias_instability_deg": ai.bias_instability,
                       "bias_instability_tau_s": ai.tau_min_s, "random_walk_deg_per_sqrt_s": ai.random_walk,
                       "random_walk_resolved": ai.resolved_random_walk},
    }


def imu_calibration_table(cal, log_file: str, date: str | None = None) -> dict[str, Any]:
    """The [calibration] table of a 6-axis :class:`~tiltfusion.tuning.calibrate.ImuCalibration`:
    per axis x, y, z, values with their 1-sigma (nan where not determined is left out)."""

    def axes(ms, sets: str = "") -> dict[str, Any]:
        d: dict[str, Any] = {"unit": ms[0].unit, "source": "calibrated"}
        for a, m in zip("xyz", ms):
            if math.isfinite(m.value):
                d[a] = _num(m.value)
                d[f"{a}_std"] = _num(m.std)
        if sets:
            d["sets"] = sets
        return d

    def allan(fits, unit: str) -> dict[str, Any]:
        return {a: {"white_density": f.white_density, "bias_instability": f.bias_instability,
                    "bias_instability_tau_s": f.tau_min_s, "random_walk": f.random_walk,
                    "random_walk_resolved": f.resolved_random_walk} for a, f in zip("xyz", fits)
                if math.isfinite(f.white_density)} | {"unit": unit}  # an absent axis: left out

    return {
        "log": str(log_file), "date": date or _today(), "kind": "imu", "samples": cal.samples,
        "still_s": cal.still_s, "ts_s": cal.ts_s, "poses": len(cal.poses), "notes": list(cal.notes),
        "gyro_bias_dps": axes(cal.gyro_bias_dps),
        "gyro_noise_dps_per_sqrt_hz": axes(cal.gyro_noise_dps_per_sqrt_hz, "tilt3d.gyro_noise_dps_per_sqrt_hz"),
        "acc_noise_mps2_per_sqrt_hz": axes(cal.acc_noise_mps2_per_sqrt_hz, "tilt3d.acc_noise_mps2_per_sqrt_hz"),
        "acc_bias_mps2": axes(cal.acc_bias_mps2),
        "gravity_mps2": {"value": cal.gravity_mps2.value, "std": cal.gravity_mps2.std, "unit": "m/s^2"},
        "allan_gyro": allan(cal.allan_gyro, "deg/s"), "allan_acc": allan(cal.allan_acc, "m/s^2"),
    }


def filter_table(params) -> dict[str, Any]:
    """KalmanParams as a [filter] table (inf is valid TOML)."""
    return {k: (float(v) if isinstance(v, (int, float)) else v) for k, v in params.to_dict().items()}


def tuning_table(res, log_file: str, date: str | None = None) -> dict[str, Any]:
    """The [tuning] provenance of a :class:`~tiltfusion.tuning.selftune.TuneResult`."""
    p = res.params
    units = {"q_angle": "deg^2/s", "q_drift": "(deg/s)^2/s", "r": "deg^2", "drift_T_s": "s",
             "drift_c1_dps": "deg/s", "drift_c2_dps": "deg/s"}
    out: dict[str, Any] = {
        "log": str(log_file), "date": date or _today(), "method": res.method,
        "window_s": [res.window[0], res.window[1]], "seconds": round(res.seconds, 3),
        "angle_rmse_vs_reference_deg": res.reference_rmse_deg,
        "filter_nis_mean": res.filter_consistency.mean, "filter_nis_inside_95": res.filter_consistency.inside_95,
        "notes": list(res.notes),
    }
    # the expected-error choice (added fields; older profiles simply lack them)
    for key, value in (("choice", getattr(res, "choice", "")),
                       ("expected_mse_deg2", getattr(res, "expected_mse_deg2", math.nan)),
                       ("matched_mse_deg2", getattr(res, "matched_mse_deg2", math.nan)),
                       ("two_state_cost_ratio", getattr(res, "cost_ratio", math.nan)),
                       ("scale", getattr(res, "scale", math.nan))):
        if value == value and value != "":
            out[key] = value if isinstance(value, str) else float(value)
    expected = getattr(res, "expected", None)
    if expected is not None:
        out["expected_nees"] = float(expected.nees)
        out["expected_nis"] = float(expected.nis)
    if getattr(res, "warnings", None):
        out["warnings"] = list(res.warnings)
    for k, u in units.items():
        out[k] = {"value": float(getattr(p, k)), "unit": u, "source": "tuned"}
    if res.identified is not None:
        ident = res.identified
        out["model_nis_mean"] = ident.consistency.mean
        out["model_nis_inside_95"] = ident.consistency.inside_95
        out["loglik"] = ident.loglik
        model = {}
        for k, e in ident.estimates.items():
            model[k] = {"value": float(e.value), "unit": e.unit, "source": "tuned (maximum likelihood)",
                        "ci95": e.ci95()}
        out["identified"] = model
    return out


def tuning_inputs(profile: Profile) -> dict[str, Any]:
    """What the tuner takes from a profile: the calibrated drift model where there is one
    (a preset's drift constants are not this robot's), the sensitivity law (``"auto"``,
    decided by the log, for the generic profile), and the
    quantisation variance of the inclinometer reading [deg^2]."""
    s = profile.sensors
    inc, g = s.inclinometer, s.gyro
    drift: Any = "auto"
    cal = profile.calibration
    fit = cal.get("drift_fit", {}) if cal else {}
    if isinstance(fit, dict) and not fit.get("constant", True) and math.isfinite(g.drift_T_s):
        drift = (g.drift_T_s, g.drift_c1_dps + g.drift_c2_dps)
    lsb_deg = s.adc.lsb_v / inc.sensitivity_v_per_deg
    # the generic profile names no sensitivity law: the log decides it by likelihood
    law: Any = "auto" if s.name == "generic" else inc.sensitivity_law == "sine"
    return {"drift": drift, "sine_law": law,
            "quant_var": (inc.resolution_deg ** 2 + lsb_deg ** 2) / 12 + 1e-8}


def imu_axes(name_or_path: str | Path) -> tuple[str, str]:
    """The sensor axes a profile's single-axis filter was tuned for on a 6-axis log (the
    tilt axis and the one up at zero tilt: `tune --axis` writes them into [tuning]);
    ("y", "z"), a balancing robot's, when it says nothing."""
    tuned = read_profile(name_or_path).tuning
    return tuned.get("imu_axis", "y"), tuned.get("imu_up", "z")


def _tilt3d_section(data: dict, path: str) -> dict:
    from tiltfusion.estimators.tilt3d import Tilt3DParams

    section = toml_table(data, "tilt3d", Tilt3DParams, path)
    try:
        Tilt3DParams(**section)
    except Exception as e:  # a value out of range: name the file
        raise InputError(path, f"[tilt3d]: {e}") from None
    return dict(section)


def load_tilt3d_section(path: str | Path) -> dict:
    """The [tilt3d] table of a profile file: Tilt3DParams field names and values ({} if none)."""
    return _tilt3d_section(read_toml(path), str(path))


def tilt3d_params(name_or_path: str | Path | None, **changes):
    """The 3-D filter's parameters of a profile: its [tilt3d] table over the defaults, or
    None when there is no such table (a preset, no profile, a profile without one)."""
    from tiltfusion.estimators.tilt3d import Tilt3DParams

    if name_or_path is None or str(name_or_path) in PRESETS:
        return None
    section = load_tilt3d_section(name_or_path)
    if not section:
        return None
    return Tilt3DParams(**{**section, **changes})


def described_tilt3d_params(sensors: str):
    """:func:`tilt3d_params` (None without a [tilt3d] table: the defaults) and where they came
    from, in words (the stream's message, the C export's header)."""
    p = tilt3d_params(sensors)
    if p is None:
        return None, (f"the Tilt3DParams defaults (no [tilt3d] table in '{sensors}': `tiltfusion tune LOG "
                      f"--tilt3d --out P.toml` makes one)")
    return p, f"the [tilt3d] table of '{sensors}'"


def tilt3d_table(params) -> dict[str, Any]:
    """Tilt3DParams as a [tilt3d] table (every field; inf is valid TOML)."""
    return {k: (v if isinstance(v, bool) else float(v)) for k, v in params.to_dict().items()}


def tilt3d_tuning_table(res, log_file: str, date: str | None = None) -> dict[str, Any]:
    """The [tilt3d_tuning] provenance of a :class:`~tiltfusion.tuning.tune3d.Tilt3DTuning`."""
    out: dict[str, Any] = {
        "log": str(log_file), "date": date or _today(), "method": "innovation likelihood (no truth)",
        "window_s": [res.window[0], res.window[1]], "samples": res.n, "seconds": round(res.seconds, 3),
        "loglik": res.loglik, "loglik_defaults": res.loglik_defaults, "nis_mean": res.nis_mean,
        "notes": list(res.notes),
    }
    for k, e in res.estimates.items():
        out[k] = {"value": float(e.value), "unit": e.unit, "ci95": e.ci95(),
                  "source": "tuned" if k.startswith("rest_") and not e.identified else "tuned (maximum likelihood)"}
    return out
