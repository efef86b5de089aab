"""``tiltfusion export-c``: the tuned filter as dependency-free C99 for a microcontroller.

The C sources are templates shipped as package data (``tiltfusion/c_templates``); the
tuned values and the sensor profile are filled in with :class:`string.Template`
(``${name}``; C itself never uses ``$``). The output folder is an Arduino library
(flat layout) that also builds with any C99 compiler:

    OUT/tf_tilt.h, tf_tilt.c        the single-axis filter, tuned values in tf_tilt.h
    OUT/tf_frame.h, tf_frame.c      the binary frame encoder of `tiltfusion stream`
    OUT/library.properties          makes OUT an Arduino library
    OUT/examples/tiltfusion_tilt/tiltfusion_tilt.ino   the Arduino example
    OUT/extras/tf_log_filter.c      runs the filter on a log on the PC, to check an export

Each exportable filter is a :class:`CFilter` in ``FILTERS``: its templates and the
function turning its parameters into C. The 3-D tilt filter
(``tiltfusion.estimators.tilt3d``) is pending; it will be one more entry. Decisions
(float32 numerics, the compensated angle): ``docs/export-c.md``.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from string import Template
from typing import Any, Callable

from .errors import ParameterError
from .estimators import KalmanParams
from .logio import atomic_write
from .sensors import SensorProfile

__all__ = ["CFilter", "FILTERS", "export_c", "c_float"]


def c_float(x: float) -> str:
    """A float32 C literal of ``x`` (the compiler rounds the shortest exact decimal of the double)."""
    x = float(x)
    if not math.isfinite(x):
        raise ParameterError(f"cannot export the non-finite value {x!r} to C")
    text = repr(x)
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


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


def _tilt_values(p: KalmanParams, profile: SensorProfile) -> dict[str, str]:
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
    }


FILTERS: dict[str, CFilter] = {
    "tilt": CFilter("tilt", (("tf_tilt.h", "tf_tilt.h"), ("tf_tilt.c", "tf_tilt.c"),
                             ("tf_log_filter.c", "extras/tf_log_filter.c"),
                             ("tiltfusion_tilt.ino", "examples/tiltfusion_tilt/tiltfusion_tilt.ino")),
                    _tilt_values, KalmanParams),
    # "tilt3d": pending, with the 3-D filter (estimators/tilt3d.py): its templates and values here
}
COMMON_FILES = (("tf_frame.h", "tf_frame.h"), ("tf_frame.c", "tf_frame.c"),
                ("library.properties", "library.properties"))


def _template(name: str) -> Template:
    return Template(resources.files("tiltfusion").joinpath("c_templates", name).read_text(encoding="utf-8"))


def export_c(out_dir: str | os.PathLike, params: KalmanParams, profile: SensorProfile,
             source: str | None = None, date: str | None = None) -> list[str]:
    """Write the C export of the single-axis filter with ``params`` (and the sketch with
    ``profile``'s sensors) into ``out_dir``; returns the files written. Only these files
    are touched, each written whole or not at all. ``source`` names where the values came
    from (default: the profile), for the files' headers."""
    from . import __version__

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{out}: exists and is not a folder")
    common = {"version": __version__, "date": date or _dt.date.today().isoformat(),
              "source": source or f"profile '{profile.name}'"}
    jobs = [(tpl, rel, common) for tpl, rel in COMMON_FILES]
    flt = FILTERS["tilt"]
    values = dict(common, **flt.values(params, profile))
    jobs += [(tpl, rel, values) for tpl, rel in flt.files]
    written = []
    for tpl, rel, vals in jobs:
        text = _template(tpl).substitute(vals)
        path = out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path) as f:
            f.write(text)
        written.append(str(path))
    return written
