"""The C export of the model-aided filter (``tiltfusion export-c --filter model-aided``).

The C step is translated (:func:`tiltfusion.export.codegen.to_c`) from the body of
:func:`tiltfusion.estimators.model_aided_step.model_aided_step` with ``kalman_step`` inlined
(:func:`tiltfusion.estimators.rewrite.inline_body`), the function numba compiles
for :class:`ModelAidedTilt` and its ``update`` calls; the
constants are :meth:`ModelAidedParams.constants`, computed here in float64 and written as
float32 literals. Plain float32 throughout (no two-float state): the test compares the C
with the Python filter on a closed-loop robot log (``tests/test_model_aided.py``).
"""

from __future__ import annotations

import math

from tiltfusion.estimators.model_aided import ModelAidedParams
from tiltfusion.estimators.model_aided_step import CONSTS as _CONSTS
from tiltfusion.estimators.model_aided_step import STATE as _STATE
from tiltfusion.estimators.model_aided_step import model_aided_step

__all__ = ["model_aided_c_values", "MODEL_AIDED_C_FILES"]

#: (template, output path) of the export
MODEL_AIDED_C_FILES = (("tf_model_aided.h", "tf_model_aided.h"), ("tf_model_aided.c", "tf_model_aided.c"),
                       ("tf_log_model_aided.c", "extras/tf_log_model_aided.c"))
_OUTPUTS = ("angle", "drift", "p00", "p11", "y", "s", "acc", "corr", "corr_var")
#: the ModelAidedParams fields the header shows as TF_MA_* macros (the others enter through the constants)
_MACROS = ("height_m", "offset_m", "wheel_radius_m", "encoder_scale", "dyn_gain_mps2", "dyn_k_m", "jerk_psd",
           "ang_jerk_psd", "chi2_gate")


def model_aided_c_values(p: ModelAidedParams, profile=None) -> dict[str, str]:
    from ..estimators.kalman_equations import kalman_step
    from ..estimators.rewrite import inline_body
    from ..export.codegen import c_doc_comment, c_value, to_c

    code = to_c(inline_body(model_aided_step, inline={"kalman_step": kalman_step}), names={"NAN": "NAN", "D2R": "TFM_D2R", "R2D": "TFM_R2D"},
                functions={"atan2": "atan2f", "cos": "cosf", "sin": "sinf"},
                keep=set(_STATE) | set(_OUTPUTS),
                external=set(_STATE) | set(_CONSTS) | {"gyro", "ax", "az", "enc", "dt"})
    k = p.kalman
    init = dict.fromkeys(_STATE, 0.0)
    init.update(angle=k.angle0_deg, drift=k.drift0_dps, p00=k.p0_angle, p11=k.p0_drift)
    width = max(len(n) for n in _MACROS)
    return {
        "param_macros": "\n".join([c_doc_comment(ModelAidedParams)]
                                   + [f"#define TF_MA_{n.upper():<{width}} {c_value(float(getattr(p, n)))}" for n in _MACROS]),
        "encoder": "wheel angle [rad]" if p.encoder == "wheel" else "axle travel [m]",
        "const_fields": "\n".join(f"        float {', '.join(_CONSTS[i:i + 8])};" for i in range(0, len(_CONSTS), 8)),
        "state_fields": "\n".join(f"        float {', '.join(_STATE[i:i + 8])};" for i in range(0, len(_STATE), 8)),
        "init_consts": "\n".join(f"    f->k.{n} = {c_value(v)};" for n, v in zip(_CONSTS, p.constants())),
        "init_state": "\n".join(f"    f->x.{n} = {c_value(v)};" for n, v in init.items()),
        "update": code.update_body("\n".join([f"    float {n} = f->x.{n};" for n in _STATE]
                                             + [f"    const float {n} = f->k.{n};" for n in _CONSTS]),
                                   "\n".join(f"    f->x.{n} = {n};" for n in _STATE),
                                   "estimators/model_aided_step.py", dt_check=True),
        "d2r": c_value(math.pi / 180.0), "r2d": c_value(180.0 / math.pi),
    }
