"""What ``tiltfusion export-c`` exports, chosen from a profile: :class:`ExportRequest` names the
filters and where their values come from; :func:`export_firmware` picks each filter's
parameters (the profile's [filter], [matched] and [tilt3d] tables, the settings given, the
model-aided file), refuses settings that do not apply (before anything is written) and writes
the C with :func:`tiltfusion.export.c.export_c`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tiltfusion.errors import ParameterError, setting

__all__ = ["ExportRequest", "ExportResult", "export_firmware", "FILTER_CHOICES"]

#: what a request may name: one filter, or "all" (tilt, tilt3d, and matched where the profile has it)
FILTER_CHOICES = ("all", "tilt", "tilt3d", "matched", "model-aided")


@dataclass(frozen=True)
class ExportRequest:
    """A C export.

    out_dir:      the folder for the C files, headers and Arduino examples
    sensors:      a preset name or a profile (TOML): the sketch's sensors and the filters' tables
    filter:       one of :data:`FILTER_CHOICES`
    tuning:       the single-axis filter's settings given (q_angle, q_drift, r, drift_T_s, ...),
                  over the profile's [filter] table
    two_state:    the [angle, drift] filter even where the profile has a [matched] table
    model_aided:  the model-aided filter's parameters (TOML written by ``tune`` on a robot log;
                  None: the small robot's)
    axis, up:     the MPU-6050 sketch's tilt axis and the axis up at zero tilt (None: the
                  profile's, from ``tune --axis``, else y and z)
    """

    out_dir: str | Path = "tiltfusion-firmware"
    sensors: str = "paper"
    filter: str = "all"
    tuning: dict = field(default_factory=dict)
    two_state: bool = False
    model_aided: str | None = None
    axis: str | None = None
    up: str | None = None


@dataclass
class ExportResult:
    """The files written, and what to tell the user about where values came from."""

    files: list[str]
    notes: list[str]


def _filters(req: ExportRequest, matched) -> tuple[str, ...]:
    """The filters to export; refuse settings that the chosen filters do not take."""
    which = req.filter
    if which not in FILTER_CHOICES:
        raise ParameterError(f"unknown filter {which!r} to export (known: {', '.join(FILTER_CHOICES)})")
    given = [k for k, v in req.tuning.items() if v is not None]
    if which in ("tilt3d", "model-aided") and given:
        raise ParameterError(f"{setting(given[0])} sets the single-axis filter, which {setting('filter', which)} "
                             f"does not export (it takes its own parameters)")
    if which == "matched" and matched is None:
        raise ParameterError(f"{setting('filter', which)}: '{req.sensors}' has no [matched] table (tune a log with "
                             f"`tiltfusion tune`, or drop {setting('two_state')})")
    if req.model_aided is not None and which != "model-aided":
        raise ParameterError(f"{setting('model_aided')} goes with {setting('filter', 'model-aided')}")
    if which != "all":
        return (which,)
    return ("tilt", "tilt3d") + (("matched",) if matched is not None else ())


def export_firmware(req: ExportRequest) -> ExportResult:
    """Write the C export ``req`` asks for (each file whole or not at all; nothing when a
    setting does not apply or an output path is refused)."""
    from tiltfusion.io.outputs import OutputFolder, check_outputs
    from tiltfusion.io.robot_profile import described_tilt3d_params, imu_axes, sensors_of
    from tiltfusion.tuning.policy import kalman_params, matched_params

    from .c import export_c, planned_files

    matched = matched_params(req.sensors, req.tuning, req.two_state)
    filters = _filters(req, matched)
    check_outputs([OutputFolder(req.out_dir, setting("out"), planned_files(filters))],
                  {"the profile": req.sensors, "the model-aided file": req.model_aided})
    ma = None
    if "model-aided" in filters:
        from tiltfusion.sim.robot.robot_log import model_aided_params

        ma = model_aided_params(params_file=req.model_aided)
    axis, up = req.axis, req.up
    if axis is None or up is None:  # the axes `tune --axis` tuned for
        axis, up = (a or b for a, b in zip((axis, up), imu_axes(req.sensors)))
    p3, what3 = described_tilt3d_params(req.sensors) if "tilt3d" in filters else (None, "")
    files = export_c(req.out_dir, kalman_params(req.sensors, req.tuning), sensors_of(req.sensors), filters=filters,
                     tilt3d_params=p3, axis=axis, up=up,
                     source_3d=f"the [tilt3d] table of '{req.sensors}'" if p3 is not None else None,
                     matched_params=matched, model_aided_params=ma)
    return ExportResult(files, [f"3-D tilt filter: {what3}"] if "tilt3d" in filters else [])
