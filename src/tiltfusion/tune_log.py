"""`tiltfusion tune` on one log, one call (:func:`run_tune`): a robot log's model-aided
filter, a 6-axis log's 3-D or single-axis filter, or a single-axis log's filter, each
written as a profile; the lines a user reads as the work goes.

The tuning itself lives in tiltfusion.tuning (policy.tune_profile, tune3d.tune_imu_profile)
and tiltfusion.sim.robot.robot_log; this module chooses among them, checks what goes
together, and says what was found."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from tiltfusion.errors import OptionError, setting
from tiltfusion.io.logs import LogFormat

__all__ = ["TuneRequest", "run_tune"]

Echo = Callable[[str], None]


@dataclass(frozen=True)
class TuneRequest:
    """What `tiltfusion tune` was asked (None: not given).

    log, out, plot: the log to tune on, the profile (TOML) to write, the NIS figure (PNG)
    sensors:        preset or profile to start from
    truth:          a column of reference angles [deg]: tune for minimum RMSE against it
    drift:          "auto", "fit", "random-walk" or "profile"
    window_s:       tune on the first window_s [s] only
    tilt3d, axis, up: a 6-axis log: the 3-D filter, or the single-axis one about ``axis``
    robot, model_aided, imu_height_m [m], wheel_radius_m [m]: a robot log's (docs/robot.md)
    gyro_scale_std: a robot log's: how well the gyro's sensitivity is known, a fraction
                    (identify_geometry's; default 0.005, a calibrated MPU-6050; 0.03 uncalibrated)
    """

    log: str
    out: str
    sensors: str = "generic"
    truth: str | None = None
    drift: str | None = None
    window_s: float | None = None
    plot: str | None = None
    fmt: LogFormat = field(default_factory=LogFormat)
    tilt3d: bool = False
    axis: str | None = None
    up: str = "z"
    robot: str | None = None
    model_aided: str | None = None
    imu_height_m: float | None = None
    wheel_radius_m: float | None = None
    gyro_scale_std: float | None = None


def run_tune(req: TuneRequest, say: Echo, echo: Echo) -> None:
    """Tune on ``req.log`` and write ``req.out``; ``say`` hears the results (stdout), ``echo``
    the notes and warnings (stderr). Settings that do not go together raise
    :class:`OptionError` before any work."""
    from tiltfusion.io.imu_logs import is_imu_header
    from tiltfusion.io.outputs import Output, check_outputs
    from tiltfusion.sim.robot.robot_log import is_robot_log_header

    check_outputs([Output(req.out, setting("out"), may_update="the profile"), Output(req.plot, setting("plot"))],
                  {"the input log": req.log, "the profile": req.sensors, "the robot file": req.robot,
                   "the model-aided file": req.model_aided})
    if is_robot_log_header(req.log):
        return _tune_robot(req, say)
    if req.gyro_scale_std is not None:
        raise OptionError(f"{setting('gyro_scale_std')} is for a robot log (an encoder column); {req.log} has none")
    if req.tilt3d or req.axis or is_imu_header(req.log, req.fmt):
        return _tune_imu(req, say, echo)
    return _tune_single_axis(req, say, echo)


def _tune_robot(req: TuneRequest, say: Echo) -> None:
    from tiltfusion.sim.robot.robot_log import params_for_log, save_model_aided, tune_robot_log

    robot = req.robot or (None if req.model_aided else "small")
    params = params_for_log(req.log, req.robot, req.imu_height_m, req.wheel_radius_m, req.model_aided)
    fit, params = tune_robot_log(req.log, params, robot=robot, gyro_scale_std=req.gyro_scale_std)
    save_model_aided(params, req.out, fit, source=Path(req.log).name)
    say(f"identified h = {fit.height_m:.4g} m (+- {fit.height_std_m:.2g}), encoder scale "
        f"{fit.encoder_scale:.4g} (+- {fit.encoder_scale_std:.2g}) on {fit.samples} rows; "
        f"residual {fit.residual_deg:.3g} deg")
    say(f"wrote {req.out}")


def _tune_imu(req: TuneRequest, say: Echo, echo: Echo) -> None:
    from tiltfusion.io import progress as bars
    from tiltfusion.tuning.tune3d import tune_imu_profile

    if req.tilt3d == (req.axis is not None):
        raise OptionError(f"a 6-axis log: give {setting('tilt3d')} (the 3-D filter) or {setting('axis')} x|y|z "
                          f"(the single-axis filter)")
    bars.compile_note(echo, "tilt3d")
    with bars.bar(2, Path(req.log).name, unit="step", echo=echo) as show:
        if req.axis is not None:
            from tiltfusion.filtering import axis_premise_warning

            show.stage("checking the single-axis premise")
            warning = axis_premise_warning(req.log, req.axis, acc_unit=req.fmt.acc_unit, gyro_unit=req.fmt.gyro_unit)
            if warning:
                show.write(f"warning: {warning}")
        show.stage("tuning the 3-D filter" if req.axis is None else f"tuning the filter about {req.axis}")
        lines = tune_imu_profile(req.log, req.out, req.sensors, axis=req.axis, up=req.up,
                                 read_kwargs={"fmt": req.fmt, "axis": req.axis})
    for line in lines:
        (echo if line.startswith("note:") else say)(line)


def _tune_single_axis(req: TuneRequest, say: Echo, echo: Echo) -> None:
    from tiltfusion.io import progress as bars
    from tiltfusion.tuning.policy import TUNE_STAGES, matched_summary, tune_profile, tune_summary

    truth = req.truth
    if truth is None and any(n == "truth" for n, _ in req.fmt.columns):
        truth = "truth"
    bars.compile_note(echo, "tune")
    with bars.bar(len(TUNE_STAGES), Path(req.log).name, unit="step", echo=echo) as show:
        done = tune_profile(req.log, req.out, req.sensors, truth=truth, drift=req.drift, window_s=req.window_s,
                            fmt=req.fmt, echo=show.write, stage=show.stage)
    res = done.res
    for w in done.report.warnings() + res.notes:
        echo(f"note: {w}")
    for w in res.warnings:
        echo(f"warning: {w}")
    rows = len(done.data.t)
    say(f"tuned on {done.data.t[-1] - done.data.t[0]:.4g} s ({rows} rows"
        f"{', the first ' + format(req.window_s, 'g') + ' s' if done.cut else ''}) by "
        f"{'minimum RMSE against ' + repr(truth) if truth else 'the identified model: likelihood, then expected error'}")
    say(f"filter: {tune_summary(res)}")
    for n in done.notes:
        say(f"  {n}")
    if done.matched is not None:
        say(f"model-matched filter ([matched], used by filter, stream and export-c; {setting('two_state')}: the "
            f"above): {matched_summary(done.matched)}; {done.why}")
    if res.identified is not None:
        for k, e in res.identified.estimates.items():
            say(f"  identified {k} = {e.value:.4g} {e.unit} ({e.interval_text()})")
        c = res.identified.consistency
        say(f"  sensor-error model NIS: mean {c.mean:.3g}, {100 * c.inside_95:.1f} % inside the 95 % bounds")
    say(f"wrote {req.out}")
    if req.plot:
        from tiltfusion.plots.tuning import plot_nis

        plot_nis(req.plot, res, title=Path(req.log).name)
        say(f"wrote {req.plot}")
