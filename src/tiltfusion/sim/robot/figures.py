"""PNG figures of balance runs: one figure per scenario, every estimator in it.

Panels, sharing the time axis: the true tilt; the estimator's tilt error (estimate less
truth: what the controller was wrong about); the motor voltage (mean of the two motors,
the battery limits dashed); the wheel travel from its reference. A fall is marked with
a cross where the run ends. Drawn with matplotlib's Agg canvas directly (no pyplot), like
:mod:`tiltfusion.plots`, and written whole or not at all.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from .closedloop import BalanceRun

__all__ = ["plot_scenario", "ESTIMATOR_STYLE"]

#: one colour per estimator, the same in every figure and in the animation
ESTIMATOR_STYLE = {
    "kalman": dict(color="tab:blue", label="Kalman fusion", zorder=5),
    "complementary": dict(color="tab:green", label="complementary filter"),
    "inclinometer": dict(color="tab:orange", label="inclinometer alone"),
    "gyro": dict(color="tab:red", label="gyro integration alone"),
}
_FALLBACK = ("tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def style(name: str, i: int = 0) -> dict:
    return ESTIMATOR_STYLE.get(name, dict(color=_FALLBACK[i % len(_FALLBACK)], label=name))


def _outcome(run: BalanceRun) -> str:
    m = run.metrics
    if not m["survived"]:
        return f"fell at {m['fell_at_s']:.1f} s"
    if m.get("drifted_away"):
        return f"up, ran off {m['max_wheel_travel_m']:.1f} m"
    return "stayed up"


def plot_scenario(path: str | Path, runs: Sequence[BalanceRun]) -> None:
    """Tilt, estimate error, voltage and wheel travel of every run of one scenario."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tiltfusion.io.logs import atomic_write

    sc = runs[0].scenario
    fig = Figure(figsize=(10, 10), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    ax_tilt, ax_err, ax_v, ax_x = axes
    for i, run in enumerate(runs):
        st = style(run.estimator, i)
        lab = f"{st['label']} ({_outcome(run)})"
        kw = dict(color=st["color"], lw=1.1, zorder=st.get("zorder", 2))
        ax_tilt.plot(run.t, run.tilt_deg, label=lab, **kw)
        ax_err.plot(run.t, run.est_angle_deg - run.tilt_deg, **kw)
        ax_v.plot(run.t, 0.5 * (run.v_left + run.v_right), **kw)
        ax_x.plot(run.t, run.travel_m - run.travel_ref_m, **kw)
    vmax = runs[0].robot.battery_voltage_v
    for p in sc.pushes:
        for ax in axes:
            ax.axvline(p.t_s, color="0.6", lw=0.8, ls=":", zorder=0)
        ax_tilt.annotate(f"{p.impulse_ns:+g}", (p.t_s, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(2, -10), textcoords="offset points", fontsize=7, color="0.35")
    for a, b in sc.incl_dropouts:
        for ax in axes:
            ax.axvspan(a, b, color="tab:orange", alpha=0.12, lw=0, zorder=0)
        ax_tilt.annotate("no inclinometer", ((a + b) / 2, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(0, -10), textcoords="offset points", fontsize=7, ha="center", color="tab:orange")
    # the tilt axis shows balancing detail; a fall runs off it, marked by its cross at the edge
    lim = _robust_limit([r.tilt_deg for r in runs if r.survived] or [r.tilt_deg for r in runs], 2.0)
    ax_tilt.set_ylim(-lim, lim)
    # scales follow the runs that stayed up and stayed put; the others run off them, marked
    steady = [r for r in runs if r.survived and not r.metrics.get("drifted_away")] or list(runs)
    elim = _robust_limit([r.est_angle_deg - r.tilt_deg for r in steady], 1.0)
    ax_err.set_ylim(-elim, elim)
    ax_v.axhline(vmax, color="0.4", lw=0.8, ls="--")
    ax_v.axhline(-vmax, color="0.4", lw=0.8, ls="--")
    ax_v.set_ylim(-1.1 * vmax, 1.1 * vmax)
    xlim = _robust_limit([r.travel_m - r.travel_ref_m for r in steady], 0.05)
    ax_x.set_ylim(-xlim, xlim)
    for i, run in enumerate(runs):
        if run.survived:
            continue
        # the fall: a cross where the run ends, held on the panel's edge if off its scale
        for ax, y in ((ax_tilt, run.tilt_deg[-1]), (ax_err, run.est_angle_deg[-1] - run.tilt_deg[-1]),
                      (ax_v, 0.5 * (run.v_left[-1] + run.v_right[-1])),
                      (ax_x, run.travel_m[-1] - run.travel_ref_m[-1])):
            lo, hi = ax.get_ylim()
            ax.plot(run.t[-1], min(max(y, lo), hi), marker="x", ms=9, mew=2, color=style(run.estimator, i)["color"],
                    clip_on=False, zorder=6)
    ax_tilt.set_ylabel("true tilt [deg]")
    ax_err.set_ylabel("estimate - truth [deg]")
    ax_v.set_ylabel("motor voltage [V]")
    ax_x.set_ylabel("wheel travel\nfrom reference [m]")
    ax_x.set_xlabel("time [s]")
    ax_x.set_xlim(0, sc.duration_s)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    notes = [f"controller {runs[0].controller}"]
    if sc.pushes:
        notes.append("dotted: pushes [N s]")
    off = [style(r.estimator, i)["label"] for i, r in enumerate(runs) if r not in steady]
    if off:
        notes.append(f"scales fit the runs that stayed up in place; {', '.join(off)} run off them (x: fall)")
    fig.suptitle(f"balance, scenario '{sc.name}': {sc.description}\n" + "; ".join(notes), fontsize=10)
    handles, labels = ax_tilt.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    with atomic_write(path, "wb") as f:
        f.write(buf.getvalue())


def _robust_limit(series, floor: float) -> float:
    """A symmetric axis limit that shows the largest of the series, with a margin."""
    peak = max((float(np.nanmax(np.abs(s))) for s in series if len(s)), default=floor)
    return max(floor, 1.15 * peak)
