"""``tiltfusion export-c``: the tuned filters as dependency-free C99 for a microcontroller.

The C sources are templates shipped as package data (``tiltfusion/export/templates``); the
tuned values and the sensor profile are filled in with :class:`string.Template`
(``${name}``; C itself never uses ``$``). The output folder is an Arduino library
(flat layout) that also builds with any C99 compiler:

    OUT/tf_tilt.h, tf_tilt.c        the single-axis filter, tuned values in tf_tilt.h
    OUT/tf_tilt3d.h, tf_tilt3d.c    the 3-D tilt filter (6-axis IMU), its values in tf_tilt3d.h
    OUT/tf_frame.h, tf_frame.c      the binary frame encoder of `tiltfusion stream`
    OUT/tf_csv_io.h                 the CSV reading (log filters) and printing (sketches) they share
    OUT/tf_mpu6050.h                the MPU-6050 read (I2C) of the two MPU-6050 sketches
    OUT/library.properties          makes OUT an Arduino library
    OUT/examples/tiltfusion_tilt/tiltfusion_tilt.ino       the Arduino example (analog sensors)
    OUT/examples/tiltfusion_tilt3d/tiltfusion_tilt3d.ino   the Arduino example (MPU-6050)
    OUT/examples/tiltfusion_tilt_mpu6050/tiltfusion_tilt_mpu6050.ino
                                    the single-axis filter on an MPU-6050 over I2C: fits an
                                    8-bit Uno (2 kB RAM)
    OUT/tf_matched.h, tf_matched.c  the model-matched filter (a profile's [matched] table)
    OUT/extras/tf_log_filter.c, tf_log_filter3d.c, tf_log_matched.c   run a filter on a log on the PC

Each exportable filter is a :class:`CFilter` in ``FILTERS``: its templates and the
function turning its parameters into C. The 3-D filter's step is not a port: it is
translated (``tiltfusion.export.codegen``) from the functions of
``estimators/tilt3d_step.py`` as flattened for numba (``estimators/flatten.py``), with the
state that collects rounding errors kept as two floats. Decisions
(float32 numerics, compensated sums): ``docs/export-c.md``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from string import Template
from typing import Any, Callable

from tiltfusion.errors import ParameterError
from tiltfusion.export.codegen import FLT_MAX, FLT_MIN, c_doc_comment, c_float, c_value  # noqa: F401  (re-exported)
from tiltfusion.estimators import KalmanParams, Tilt3DParams
from tiltfusion.estimators.matched import MatchedParams
from tiltfusion.geometry import GRAVITY_MPS2
from tiltfusion.io.logs import atomic_write
from tiltfusion.sensors.models import SensorProfile

__all__ = ["CFilter", "FILTERS", "export_c", "c_float", "planned_files"]


# c_float (the one float32 literal writer) lives in the translator; imported here for the templates


@dataclass(frozen=True)
class CFilter:
    """One exportable filter.

    name:       what the user asks for
    files:      (template, output path relative to the export folder) pairs
    values:     parameters, profile -> the ``${name}`` values of its templates
    params:     the type of its parameters
    """

    name: str
    files: tuple[tuple[str, str], ...]
    values: Callable[[Any, SensorProfile], dict[str, str]]
    params: type


# kalman_step's names in tf_tilt.c: the parameters (the struct tf_tilt_params *p), and the flags as
# the run-time tests of those (the gate: AdaptiveTiltKalman's, on with a chi2_gate > 0); r is a local
# (the gate raises it for one reading)
_TILT_NAMES = {"inv_T": "p->drift_inv_T", "drift_target": "p->drift_target", "q_angle": "p->q_angle",
               "q_drift": "p->q_drift", "use_prev": "p->gyro_previous", "first_order": "(p->drift_inv_T != 0.0f)",
               "gated": "(p->chi2_gate > 0.0f)", "chi2_gate": "p->chi2_gate"}
_TILT_STATE = ("angle", "drift", "p00", "p01", "p11", "gyro_prev", "r")
# kept as two floats (hi + lo): the sums that take a small increment every step
_TILT_WIDE = frozenset({"angle", "drift", "y"})


def tilt_step_c():
    """The C of the single-axis step: :func:`~tiltfusion.estimators.kalman_equations.kalman_step`'s
    source translated (its flags become the parameters' run-time tests)."""
    import inspect

    from tiltfusion.estimators.kalman_equations import kalman_step
    from tiltfusion.export.codegen import to_c

    return to_c(inspect.getsource(kalman_step), names=_TILT_NAMES, functions={},
                bool_names={"use_prev", "first_order", "gated"}, external=set(_TILT_STATE) | {"gyro", "incl", "dt"},
                wide=_TILT_WIDE, wide_type="tf_tilt_f2", wide_prefix="tf_tilt_f2_", float_type="tf_tilt_real")


def _tilt_values(p: KalmanParams, profile: SensorProfile) -> dict[str, str]:
    step = tilt_step_c()
    if math.isinf(p.drift_T_s):
        inv_T, model = 0.0, "Drift model: random walk (eq. (5))."
    else:
        inv_T = 1.0 / p.drift_T_s
        model = (f"Drift model: first order, eq. (7), T = {p.drift_T_s:g} s, C1 + C2 = "
                 f"{p.drift_c1_dps + p.drift_c2_dps:g} deg/s.")
    g, inc, adc = profile.gyro, profile.inclinometer, profile.adc
    return {
        "q_angle": c_float(p.q_angle), "q_drift": c_float(p.q_drift), "r": c_float(p.r),
        "drift_inv_T": c_float(inv_T), "drift_target": c_float(p.drift_c1_dps + p.drift_c2_dps),
        "gyro_previous": "1" if p.gyro_timing == "previous" else "0",
        "angle0": c_float(p.angle0_deg), "drift0": c_float(p.drift0_dps),
        "p0_angle": c_float(p.p0_angle), "p0_drift": c_float(p.p0_drift), "model": model,
        # the sketch's sensors: the profile's linear scales (sensors.*.to_units)
        "profile": profile.name, "adc_v_per_count": c_float(adc.lsb_v), "adc_vref": f"{adc.vref_v:g}",
        "adc_bits": str(adc.bits), "gyro_zero_v": c_float(g.zero_v), "gyro_v_per_dps": c_float(g.sensitivity_v_per_dps),
        "incl_zero_v": c_float(inc.zero_v), "incl_v_per_deg": c_float(inc.sensitivity_v_per_deg),
        "incl_range_deg": c_float(inc.range_deg), "period_us": str(round(adc.ts_s * 1e6)),
        "period_ms": f"{adc.ts_s * 1e3:g}",
        "locals": step.declarations(), "step": step.body, "innovation": "y.hi" if "y" in _TILT_WIDE else "y",
    }


# Tilt3DParams.constants() in C: the step's constants (tilt3d_state.CONSTS) from the parameters
# p (tf_tilt3d_params) with d2 = (pi/180)^2, in the same operations
_TILT3D_CONSTS = {
    "q_gyro": "p->gyro_noise_dps_per_sqrt_hz * p->gyro_noise_dps_per_sqrt_hz * d2",
    "q_bias": "p->bias_rw_dps_per_sqrt_s * p->bias_rw_dps_per_sqrt_s * d2",
    "q_vel": "p->acc_noise_mps2_per_sqrt_hz * p->acc_noise_mps2_per_sqrt_hz",
    "r_acc": "p->acc_tilt_noise_deg_per_sqrt_hz * p->acc_tilt_noise_deg_per_sqrt_hz * d2",
    "k_mag": "p->acc_mag_weight",
    "gate_acc": "p->acc_gate",
    "r_vel": "p->vel_noise_mps_per_sqrt_hz < INFINITY ? p->vel_noise_mps_per_sqrt_hz * p->vel_noise_mps_per_sqrt_hz "
             ": 0.0f",
    "use_vel": "p->vel_noise_mps_per_sqrt_hz < INFINITY",
    "inv_tau_v": "1.0f / p->vel_tau_s",
    "gate_vel": "p->vel_gate",
    "g0": "p->gravity_mps2",
    "use_rest": "p->rest != 0",
    "rest_g2": "(p->rest_gyro_dps * TF3_D2R) * (p->rest_gyro_dps * TF3_D2R)",
    "rest_a2": "p->rest_acc_mps2 * p->rest_acc_mps2",
    "rest_time": "p->rest_time_s",
    "rest_tau": "p->rest_tau_s",
    "p0_tilt": "(p->tilt0_std_deg * TF3_D2R) * (p->tilt0_std_deg * TF3_D2R)",
    "p0_bias": "(p->bias0_std_dps * TF3_D2R) * (p->bias0_std_dps * TF3_D2R)",
    "rest_rate": "p->rest_rate_dps * TF3_D2R",
    "bias_max": "p->bias_max_dps * TF3_D2R",
    "rest_tilt2": "(p->gravity_mps2 * 2.0f * tf3_sinf(0.5f * p->rest_tilt_deg * TF3_D2R)) * "
                  "(p->gravity_mps2 * 2.0f * tf3_sinf(0.5f * p->rest_tilt_deg * TF3_D2R))",
    "q_scale": "p->gyro_scale_std * p->gyro_scale_std",
    "tilt_floor": "(p->acc_bias_mps2 / p->gravity_mps2) * (p->acc_bias_mps2 / p->gravity_mps2)",
    "shock": "p->shock_mps2",
}
_TILT3D_INT_CONSTS = ("use_vel", "use_rest")
_TILT3D_INPUTS = ("gx", "gy", "gz", "ax", "ay", "az", "dt")
_TILT3D_OUTPUTS = ("pitch", "roll", "upx", "upy", "upz", "nis", "rest_now")
# kept as two floats (hi + lo) in C: the state that takes a small increment every sample
# and would collect its float32 rounding (the quaternion and its products, the gyro bias,
# the bias block of the covariance), with the locals that carry them: F P's and F P F''s
# bias blocks (docs/export-c.md)
_TILT3D_WIDE = frozenset({"qw", "qx", "qy", "qz", "nw", "nx", "ny", "nz", "c", "s", "bx", "by", "bz",
                          "upx", "upy", "upz", "p22", "p23", "p24", "p33", "p34", "p44",
                          "a22", "a23", "a24", "a32", "a33", "a34", "a42", "a43", "a44", "y2", "y3", "y4"})


def tilt3d_step_source() -> str:
    """The 3-D step as C sees it: ``tilt3d_step.c_step`` flattened (calls inlined, loops
    unrolled, the buffer's slots as names), before the translation to C."""
    from tiltfusion.estimators import tilt3d_state as ts
    from tiltfusion.estimators import tilt3d_step
    from tiltfusion.estimators.flatten import flatten

    return flatten(tilt3d_step, "c_step", {"x": ts.BUF_NAMES, "k": ts.BUF_NAMES, "w": ts.BUF_NAMES})


def _tilt3d_step_c():
    """The C of Tilt3D's step: the functions of estimators/tilt3d_step.py, flattened, translated."""
    from tiltfusion.export.codegen import to_c
    from tiltfusion.estimators import tilt3d_state as ts

    if tuple(_TILT3D_CONSTS) != ts.CONSTS:
        raise AssertionError(f"Tilt3D's constants changed: {ts.CONSTS}; update export.c._TILT3D_CONSTS")
    state = tuple(dict.fromkeys(ts.STATE_NAMES))
    return to_c(tilt3d_step_source(), names={"NAN": "NAN", "INF": "INFINITY", "D2R": "TF3_D2R", "R2D": "TF3_R2D",
                                             "P0_VEL": "TF3_P0_VEL"},
                functions={"sqrt": "sqrtf", "atan2": "atan2f", "sin": "tf3_sinf", "cos": "tf3_cosf",
                           "exp": "tf3_expf"},
                keep=set(state) | set(_TILT3D_OUTPUTS), bool_names=set(_TILT3D_INT_CONSTS),
                external=set(state) | set(ts.CONSTS) | set(_TILT3D_INPUTS), wide=_TILT3D_WIDE,
                wide_type="tf3_f2", wide_prefix="tf3_")


def _tilt3d_values(p, profile: SensorProfile) -> dict[str, str]:
    from tiltfusion.estimators import tilt3d_state as ts

    fields = [f.name for f in dataclasses.fields(p)]
    width = max(len(n) for n in fields)
    step = _tilt3d_step_c()
    state = tuple(dict.fromkeys(ts.STATE_NAMES))
    consts = ts.CONSTS
    wide = [n for n in state if n in _TILT3D_WIDE]
    flat = [n for n in state if n not in _TILT3D_WIDE]

    def rows(names, fmt, per, sep=" "):
        return ["    " + sep.join(fmt(n) for n in names[k:k + per]) for k in range(0, len(names), per)]

    load = [f"    tf3_f2 {line.strip()};" for line in rows(wide, lambda n: f"{n} = f->x.{n}", 6, ", ")]
    load += [f"    float {line.strip()};" for line in rows(flat, lambda n: f"{n} = f->x.{n}", 6, ", ")]
    load += [f"    const {'int' if n in _TILT3D_INT_CONSTS else 'float'} {n} = f->k.{n};" for n in consts]
    store = rows(state, lambda n: f"f->x.{n} = {n};", 6)
    init_state = rows(state, lambda n: f"f->x.{n} = tf3_of({'1.0f' if n == 'qw' else '0.0f'});" if n in wide
                      else f"f->x.{n} = 0.0f;", 4)
    hi = {n: f"{n}.hi" if n in _TILT3D_WIDE else n for n in state + _TILT3D_OUTPUTS}
    outputs = [f"    f->{n} = {hi[n]};" for n in ("pitch", "roll", "nis")]
    outputs += [f"    f->up[{k}] = {hi[n]};" for k, n in enumerate(("upx", "upy", "upz"))]
    outputs.append(f"    f->at_rest = {hi['rest_now']};")
    outputs += [f"    f->q[{k}] = {hi[n]};" for k, n in enumerate(("qw", "qx", "qy", "qz"))]
    outputs += [f"    f->bias[{k}] = {hi[n]} * TF3_R2D;" for k, n in enumerate(("bx", "by", "bz"))]
    outputs.append(f"    f->tilt_var = ({hi['p00']} + {hi['p11']} + vs + 2.0f * tilt_floor) * (TF3_R2D * TF3_R2D);")
    state_lines = ["        tf_tilt3d_f2 " + ", ".join(wide[k:k + 10]) + ";" for k in range(0, len(wide), 10)]
    state_lines += ["        float " + ", ".join(flat[k:k + 10]) + ";" for k in range(0, len(flat), 10)]
    return {
        "param_macros": "\n".join([c_doc_comment(type(p), "Change them here, or start the filter with a "
                                                            "tf_tilt3d_params of your own.")]
                                   + [f"#define TF_TILT3D_{n.upper():<{width}} {c_value(getattr(p, n))}" for n in fields]),
        "param_fields": "\n".join(f"    {'int' if n == 'rest' else 'float'} {n};" for n in fields),
        "param_list": ", ".join(f"TF_TILT3D_{n.upper()}" for n in fields),
        "const_fields": "\n".join(f"        {'int' if n in _TILT3D_INT_CONSTS else 'float'} {n};" for n in consts),
        "state_fields": "\n".join(state_lines), "outputs": "\n".join(outputs),
        "p22": "f->x." + hi["p22"], "p33": "f->x." + hi["p33"], "p44": "f->x." + hi["p44"],
        "init_consts": "\n".join(f"    f->k.{n} = {e};" for n, e in _TILT3D_CONSTS.items()),
        "init_state": "\n".join(init_state),
        "update": step.update_body("\n".join(load), "\n".join(store), "estimators/tilt3d_step.py", dt_check=True),
        "d2r": c_float(math.pi / 180.0), "r2d": c_float(180.0 / math.pi), "p0_vel": c_float(ts.P0_VEL),
    }


def _matched_step_c():
    """The C of MatchedFilter's step: the bodies of ``matched_step.matched_predict`` and
    ``matched_update`` translated, one after the other (the names they share are one state)."""
    from tiltfusion.estimators import matched_step as m
    from tiltfusion.estimators.rewrite import inline_body
    from tiltfusion.export.codegen import to_c

    src = inline_body(m.matched_predict) + inline_body(m.matched_update)
    return to_c(src, names={"NAN": "NAN", "D2R": "TFM_D2R", "R2D": "TFM_R2D", "HNM": "TFM_HNM",
                            "ADAPT_MIN": c_float(m.ADAPT_MIN), "ADAPT_MAX": c_float(m.ADAPT_MAX)},
                functions={"sqrt": "sqrtf", "sin": "sinf", "cos": "cosf", "exp": "expf", "atan2": "atan2f"},
                keep=set(m.STATE) | {"y", "s"}, external=set(m.STATE) | set(m.CONSTS) | {"gyro", "incl", "dt"})


def _matched_values(p, profile: SensorProfile) -> dict[str, str]:
    from tiltfusion.estimators import matched as m

    consts = p.constants()
    step = _matched_step_c()
    init = p.initial_state()
    extras = [f"q_angle {p.q_angle:.4g} deg^2/s, q_drift {p.q_drift:.4g} (deg/s)^2/s, incl_var {p.incl_var:.4g} deg^2, "
              f"corr {p.incl_corr_s:.3g} s, lag {p.incl_lag_s:.3g} s"] + p.features()
    return {
        "model": "Model: " + "; ".join(extras) + ".",
        "const_macros": "\n".join(f"#define TF_MATCHED_{n.upper():<8} {c_value(v) if math.isfinite(v) else 'INFINITY'}"
                                   for n, v in zip(m._CONSTS, consts)),
        "state_fields": "\n".join(f"    float {n};" for n in m._STATE),
        "init_state": "\n".join(f"    f->{n} = {'NAN' if v != v else c_value(float(v))};" for n, v in zip(m._STATE, init)),
        "update": step.update_body("\n".join([f"    float {n} = f->{n};" for n in m._STATE]
                                             + [f"    const float {n} = TF_MATCHED_{n.upper()};" for n in m._CONSTS]),
                                   "\n".join(f"    f->{n} = {n};" for n in m._STATE), "estimators/matched_step.py",
                                   dt_check=False),
        "d2r": c_float(math.pi / 180.0), "r2d": c_float(180.0 / math.pi), "hnm": c_float(m.HALF_NORMAL_MEAN),
    }


# the MPU-6050 over I2C, for the sketches of the filters that have one on it (written once when both do)
_MPU6050 = ("tf_mpu6050.h", "tf_mpu6050.h")
FILTERS: dict[str, CFilter] = {
    "tilt": CFilter("tilt", (("tf_tilt.h", "tf_tilt.h"), ("tf_tilt.c", "tf_tilt.c"),
                             ("tf_log_single.c", "extras/tf_log_filter.c"),
                             ("tiltfusion_tilt.ino", "examples/tiltfusion_tilt/tiltfusion_tilt.ino"), _MPU6050,
                             ("tiltfusion_tilt_mpu6050.ino",
                              "examples/tiltfusion_tilt_mpu6050/tiltfusion_tilt_mpu6050.ino")),
                    _tilt_values, KalmanParams),
    "tilt3d": CFilter("tilt3d", (("tf_tilt3d.h", "tf_tilt3d.h"), ("tf_tilt3d.c", "tf_tilt3d.c"),
                                 ("tf_log_filter3d.c", "extras/tf_log_filter3d.c"),
                                 ("tiltfusion_tilt3d.ino", "examples/tiltfusion_tilt3d/tiltfusion_tilt3d.ino"),
                                 _MPU6050),
                      _tilt3d_values, Tilt3DParams),
    "matched": CFilter("matched", (("tf_matched.h", "tf_matched.h"), ("tf_matched.c", "tf_matched.c"),
                                   ("tf_log_single.c", "extras/tf_log_matched.c")),
                       _matched_values, MatchedParams),
}


def _model_aided_values(p, profile):
    from tiltfusion.export.model_aided import model_aided_c_values

    return model_aided_c_values(p, profile)


def _model_aided_entry() -> CFilter:
    from tiltfusion.estimators.model_aided import ModelAidedParams
    from tiltfusion.export.model_aided import MODEL_AIDED_C_FILES

    return CFilter("model-aided", MODEL_AIDED_C_FILES, _model_aided_values, ModelAidedParams)


FILTERS["model-aided"] = _model_aided_entry()  # the balancing robot's model-aided tilt (issue 14)
#: the single-axis log program's template (tf_log_single.c) for each filter that has one
_LOG_SINGLE = {
    "tilt": {"log_program": "tf_log_filter", "log_what": "filter", "log_name": "tilt", "log_includes": "",
             "log_init_args": ", 0", "log_angle_std": "tf_tilt_angle_std(&f)", "log_drift_std": "tf_tilt_drift_std(&f)"},
    "matched": {"log_program": "tf_log_matched", "log_what": "model-matched filter", "log_name": "matched",
                "log_includes": "#include <math.h>\n\n", "log_init_args": "", "log_angle_std": "sqrtf(f.angle_var)",
                "log_drift_std": "sqrtf(f.drift_var)"},
}
COMMON_FILES = (("tf_frame.h", "tf_frame.h"), ("tf_frame.c", "tf_frame.c"),
                ("tf_csv_io.h", "tf_csv_io.h"),  # the CSV reading and printing of the programs and sketches
                ("library.properties", "library.properties"))


def planned_files(filters: tuple[str, ...]) -> tuple[str, ...]:
    """The paths (relative to the export folder) :func:`export_c` writes for ``filters``
    (unknown names are ignored here; export_c refuses them)."""
    rels = [rel for _, rel in COMMON_FILES]
    for name in dict.fromkeys(filters):
        if name in FILTERS:
            rels += [rel for _, rel in FILTERS[name].files]
    return tuple(dict.fromkeys(rels))


def _template(name: str) -> Template:
    return Template(resources.files("tiltfusion.export").joinpath("templates", name).read_text(encoding="utf-8"))


def export_c(out_dir: str | os.PathLike, params: KalmanParams, profile: SensorProfile,
             source: str | None = None, date: str | None = None, filters: tuple[str, ...] = ("tilt",),
             tilt3d_params: Tilt3DParams | None = None, axis: str = "y", up: str = "z",
             source_3d: str | None = None, matched_params: MatchedParams | None = None,
             model_aided_params=None) -> list[str]:
    """Write the C export of the ``filters`` (names in :data:`FILTERS`) into ``out_dir``:
    the single-axis filter with ``params`` (its sketch with ``profile``'s sensors), the 3-D
    tilt filter with ``tilt3d_params`` (default: ``Tilt3DParams()``), the model-matched
    filter with ``matched_params`` (``"matched"``: required); returns the files
    written. Only these files are touched, each written whole or not at all. ``source``
    names where the values came from (default: the profile), for the files' headers.
    ``axis`` and ``up``: the MPU-6050 sketch's tilt axis and the axis up at zero tilt;
    ``source_3d`` names where the 3-D values came from."""
    from tiltfusion import __version__

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{out}: exists and is not a folder")
    unknown = [f for f in filters if f not in FILTERS]
    if unknown or not filters:
        raise ParameterError(f"unknown filter {unknown[0] if unknown else '(none)'!r} to export "
                             f"(known: {', '.join(FILTERS)})")
    common = {"version": __version__, "date": date or _dt.date.today().isoformat(),
              "source": source or f"profile '{profile.name}'", "gravity": c_float(GRAVITY_MPS2)}
    common["source_3d"] = source_3d or ("the Tilt3DParams defaults" if tilt3d_params is None else
                                        source or "Tilt3DParams given to export_c")
    common["source_ma"] = source or "ModelAidedParams given to export_c"
    if model_aided_params is None:
        from tiltfusion.estimators.model_aided import ModelAidedParams

        model_aided_params = ModelAidedParams()
    given = {"tilt": params, "tilt3d": tilt3d_params or Tilt3DParams(), "model-aided": model_aided_params,
             "matched": matched_params}
    jobs = [(tpl, rel, common) for tpl, rel in COMMON_FILES]
    for name in dict.fromkeys(filters):
        flt = FILTERS[name]
        p = given[name]
        if not isinstance(p, flt.params):
            raise ParameterError(f"the {name} filter takes {flt.params.__name__}, got {type(p).__name__}")
        values = dict(common, **flt.values(p, profile), **_LOG_SINGLE.get(name, {}))
        if name == "tilt":
            from tiltfusion.io.imu_logs import AXES, accel_tilt_deg

            accel_tilt_deg([[0.0, 0.0, 1.0]], axis, up)  # refuses axis == up, or not x, y, z
            values.update(tilt_axis=str(AXES.index(axis)), up_axis=str(AXES.index(up)))
        jobs += [(tpl, rel, values) for tpl, rel in flt.files]
    jobs = {rel: (tpl, vals) for tpl, rel, vals in jobs}  # a file two filters share: once
    texts = [(_template(tpl).substitute(vals), out / rel) for rel, (tpl, vals) in jobs.items()]  # all, before any is written
    written = []
    for text, path in texts:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path) as f:
            f.write(text)
        written.append(str(path))
    return written
