"""The ``tiltfusion`` command: a thin layer over the Python API.

Every user mistake (bad option, bad file, bad value) ends as one line on stderr,
``tiltfusion <command>: error: <what, where>``, and exit code 2; no traceback.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import click

from . import __version__
from .errors import InputError, ParameterError, TiltfusionError

EXIT_USAGE = 2


def _fail(msg: str) -> None:
    raise click.UsageError(msg)


def _echo_err(msg: str) -> None:
    click.echo(msg, err=True)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="tiltfusion")
def cli():
    """Tilt angle, tilt rate and gyro drift by Kalman fusion of an inclinometer with a rate
    gyro (Gao et al. 2010). Run `tiltfusion COMMAND --help` for each command."""


# ---------------------------------------------------------------------------- reproduce

@cli.command()
@click.option("--out", "out_dir", default="tiltfusion-results", show_default=True,
              type=click.Path(file_okay=False), help="Folder for the figures and results.md/json.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the simulated sensors.")
def reproduce(out_dir, seed):
    """Reproduce the paper's static and dynamic experiments (Figs. 6-8) on simulated
    WQ90 + CRS03 sensors and compare every estimator with the paper's figures."""
    from .reproduce import run_reproduce

    res = run_reproduce(out_dir, seed=seed, progress=_echo_err)
    for f in res.get("files", []):
        click.echo(f"wrote {f}")


# ---------------------------------------------------------------------------- simulate

@cli.command()
@click.argument("scenario")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Log file to write (CSV).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--sensors", "sensors", default="paper", show_default=True, metavar="PRESET|PROFILE.toml")
@click.option("--duration", type=float, default=None, help="Length in s (default: the scenario's).")
def simulate(scenario, out, seed, sensors, duration):
    """Simulate SCENARIO (static, dynamic, balance) and write it as a log, with the
    truth in the extra columns true_angle, true_rate, true_drift."""
    from .logio import write_csv
    from .scenarios import simulate as sim
    from .sensors import get_profile

    log = sim(scenario, get_profile(sensors), seed=seed, duration_s=duration)
    write_csv(out, log.as_columns())
    _echo_err(f"simulated '{log.scenario}' ({len(log)} samples, {log.t[-1] + log.profile.adc.ts_s:g} s, "
              f"seed {seed}, sensors '{log.profile.name}')")
    click.echo(f"wrote {out}")


# ---------------------------------------------------------------------------- filter

def _filter_params(profile_path: str | None, overrides: dict):
    """Filter parameters: defaults, then the profile's [filter] section, then options."""
    from .estimators import KalmanParams

    values = {}
    if profile_path is not None and Path(profile_path).suffix.lower() == ".toml":
        values.update(load_filter_section(profile_path))
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return KalmanParams(**values)
    except ParameterError as e:
        _fail(str(e))


def load_filter_section(path: str) -> dict:
    """The [filter] table of a profile: KalmanParams field names and values."""
    import tomllib

    from .estimators import KalmanParams

    with open(path, "rb") as f:
        data = tomllib.load(f)
    section = data.get("filter", {})
    known = {f.name for f in dataclasses.fields(KalmanParams)}
    for key, value in section.items():
        if key not in known:
            raise InputError(path, f"unknown key '{key}' in [filter] (known: {', '.join(sorted(known))})")
        if key != "gyro_timing" and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise InputError(path, f"[filter] {key} = {value!r} is not a number")
    return dict(section)


def _positive(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise click.BadParameter(f"must be a finite number >= 0, got {value}")
    return value


@cli.command("filter")
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="Estimates to write (CSV: t,angle,rate,drift,angle_std,drift_std).")
@click.option("--sensors", "--profile", "sensors", default="paper", show_default=True,
              metavar="PRESET|PROFILE.toml",
              help="Sensor profile: converts gyro_v/incl_v columns, sets the range checks; a TOML "
                   "profile's [filter] table sets the filter parameters.")
@click.option("--q-angle", type=float, callback=_positive, help="Angle process noise density [deg^2/s].")
@click.option("--q-drift", type=float, callback=_positive, help="Drift process noise density [(deg/s)^2/s].")
@click.option("--r", "r", type=float, callback=_positive, help="Inclinometer noise variance [deg^2].")
@click.option("--drift-T", "drift_T_s", type=float, help="Time constant T of the eq. (7) drift model [s] "
              "(default: random-walk drift, eq. (5)).")
@click.option("--drift-c1", "drift_c1_dps", type=float, help="C1 of the drift model [deg/s].")
@click.option("--drift-c2", "drift_c2_dps", type=float, help="C2 of the drift model [deg/s].")
@click.option("--timing", "gyro_timing", type=click.Choice(["current", "previous"]), default=None,
              help="Integrate the gyro sample of this row (current, default) or of the previous row "
                   "(the paper's eq. (6) literally).")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None,
              help="Also draw angle (with 2-sigma band), rate and drift to this PNG.")
@click.option("--chunk-rows", type=click.IntRange(min=1), default=65536, show_default=True,
              help="Rows read and filtered at a time (memory stays constant).")
def filter_cmd(log, out, sensors, plot, chunk_rows, **options):
    """Run the paper's Kalman filter on LOG (CSV with t [s], gyro [deg/s] or gyro_v [V],
    incl [deg] or incl_v [V]) and write one estimate per row, in input order."""
    import numpy as np

    from .estimators import Estimates, TiltKalman
    from .logio import CsvWriter, LogReport, atomic_write, read_log_chunks
    from .sensors import get_profile

    if Path(out).resolve() == Path(log).resolve():
        _fail("--out must not be the input log")
    profile = get_profile(sensors)
    params = _filter_params(sensors, options)
    kf = TiltKalman(params)
    report = LogReport(file=log)
    keep = [] if plot else None
    cols = ("t", "angle", "rate", "drift", "angle_std", "drift_std")
    with atomic_write(out) as f:
        writer = CsvWriter(f, cols)
        for chunk in read_log_chunks(log, profile, chunk_rows=chunk_rows, report=report):
            est = kf.run(chunk.t, chunk.gyro, chunk.incl)
            writer.write({"t": est.t, "angle": est.angle, "rate": est.rate, "drift": est.drift,
                          "angle_std": est.angle_std, "drift_std": est.drift_std})
            if keep is not None:
                keep.append((chunk, est))
    for w in report.warnings():
        _echo_err(f"warning: {w}")
    p = params
    model = "random-walk drift" if math.isinf(p.drift_T_s) else f"first-order drift T={p.drift_T_s:g} s"
    _echo_err(f"filtered {report.rows} rows ({report.columns[1]}, {report.columns[2]}; sensors "
              f"'{profile.name}'; q_angle={p.q_angle:g}, q_drift={p.q_drift:g}, r={p.r:g}, {model}, "
              f"{p.gyro_timing} gyro timing)")
    click.echo(f"wrote {out}")
    if keep is not None:
        from .plots import plot_estimates

        est = Estimates.concatenate([e for _, e in keep])
        plot_estimates(plot, est.t, np.concatenate([c.gyro for c, _ in keep]),
                       np.concatenate([c.incl for c, _ in keep]), est, title=Path(log).name)
        click.echo(f"wrote {plot}")


# ---------------------------------------------------------------------------- sensors

@cli.command()
@click.argument("preset", default="paper")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the profile to this TOML file (default: print it).")
def sensors(preset, out):
    """Show a sensor preset (or profile) as TOML, or save it to edit: `tiltfusion sensors
    paper --out robot.toml`."""
    import tomli_w

    from .sensors import get_profile, save_profile

    profile = get_profile(preset)
    if out:
        save_profile(profile, out)
        click.echo(f"wrote {out}")
    else:
        click.echo(tomli_w.dumps(profile.to_dict()), nl=False)


# ---------------------------------------------------------------------------- entry point

def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code instead of raising."""
    args = sys.argv[1:] if argv is None else list(argv)
    prog = "tiltfusion"
    cmd = f"{prog} {args[0]}" if args and args[0] in cli.commands else prog
    try:
        cli.main(args=args, prog_name=prog, standalone_mode=False)
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.UsageError as e:
        where = e.ctx.command_path if e.ctx is not None else prog
        hint = f" (see '{where} --help')" if e.ctx is not None else ""
        _echo_err(f"{where}: error: {e.format_message()}{hint}")
        return EXIT_USAGE
    except click.ClickException as e:
        _echo_err(f"{cmd}: error: {e.format_message()}")
        return EXIT_USAGE
    except click.Abort:
        _echo_err(f"{prog}: interrupted")
        return 130
    except TiltfusionError as e:
        _echo_err(f"{cmd}: error: {e}")
        return EXIT_USAGE
    except OSError as e:
        name = f"{e.filename}: " if e.filename else ""
        _echo_err(f"{cmd}: error: {name}{e.strerror or e}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        _echo_err(f"{prog}: interrupted")
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
