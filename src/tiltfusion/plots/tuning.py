"""Figures of calibration and tuning: the Allan deviations with their fitted slopes, the
drift fit, and the normalised innovations over time. Same conventions as
:mod:`tiltfusion.plots` (Agg canvas, no pyplot, written whole or not at all)."""

from __future__ import annotations


import numpy as np

from tiltfusion.plots.figures import _figure, _finish, _save

__all__ = ["plot_calibration", "plot_nis"]


def _allan_panel(ax, fit, unit: str, name: str, labels: tuple[str, str, str]) -> None:
    tau = fit.tau_s
    ax.errorbar(tau, fit.adev, yerr=fit.adev_err, fmt="o-", ms=3, lw=1.0, color="tab:blue",
                label=f"{name}: overlapping Allan deviation")
    span = np.geomspace(tau[0], tau[-1], 50)
    ax.plot(span, fit.white_density / np.sqrt(span), "--", color="tab:orange",
            label=f"{labels[0]} N = {fit.white_density:.3g} {unit}·√s (slope −1/2)")
    floor = "≤" if fit.tau_min_s >= tau[-1] else "="  # still falling at the end: an upper bound
    ax.axhline(0.664 * fit.bias_instability, ls=":", color="tab:green",
               label=f"{labels[1]} B {floor} {fit.bias_instability:.3g} {unit} (floor/0.664, τ = {fit.tau_min_s:.3g} s)")
    k_label = f"{labels[2]} K {'=' if fit.resolved_random_walk else '≤'} {fit.random_walk:.3g} {unit}/√s (slope +1/2)"
    ax.plot(span, fit.random_walk * np.sqrt(span / 3), "-.", color="tab:red", label=k_label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    lo = min(np.min(fit.adev), 0.664 * fit.bias_instability) / 3
    ax.set_ylim(lo, np.max(fit.adev) * 3)
    _finish(ax, f"Allan deviation [{unit}]", xlabel="cluster time τ [s]", title=name, legend_loc="lower left")


def plot_calibration(path, cal, title: str | None = None) -> None:
    """Allan deviation of the gyro and of the inclinometer with the fitted slopes, and
    the gyro's drift curve with the fitted drift model."""
    fig, axes = _figure(3, height=3.2, sharex=False)
    _allan_panel(axes[0], cal.allan_gyro, "deg/s", "gyro (less the fitted drift curve)",
                 ("angle random walk", "bias instability", "rate random walk"))
    _allan_panel(axes[1], cal.allan_incl, "deg", "inclinometer (less its linear trend)",
                 ("white noise", "floor", "random walk"))
    d = cal.drift
    ax = axes[2]
    ax.plot(d.t_s, d.drift_dps, "o", ms=3, color="tab:blue", label="gyro at rest, 1-s means")
    tt = np.linspace(d.t_s[0], d.t_s[-1], 400)
    if d.constant:
        lab = f"constant drift {d.c2_dps.value:.4g} deg/s (no transient visible)"
    else:
        lab = (f"fit: C1 + C2 − C1·exp(−t/T), T = {d.T_s.value:.3g} s, C1 = {d.c1_dps.value:.3g}, "
               f"C2 = {d.c2_dps.value:.3g} deg/s")
    ax.plot(tt, d(tt), "-", color="tab:red", lw=1.5, label=lab)
    _finish(ax, "drift [deg/s]", xlabel="time since power-on [s]",
            title=f"gyro drift (residual {d.rms_residual_dps:.3g} deg/s RMS)", legend_loc="lower right")
    if title:
        fig.suptitle(f"calibration: {title}", fontsize=11)
    _save(fig, path)


def plot_imu_calibration(path, cal, title: str | None = None) -> None:
    """Allan deviation of each gyro and accelerometer axis of a 6-axis calibration
    (:class:`~tiltfusion.tuning.calibrate.ImuCalibration`) with the fitted slopes."""
    panels = [(f, "deg/s", f"gyro {a}", ("angle random walk", "bias instability", "rate random walk"))
              for a, f in zip("xyz", cal.allan_gyro)]
    panels += [(f, "m/s^2", f"accelerometer {a}", ("velocity random walk", "bias instability", "random walk"))
               for a, f in zip("xyz", cal.allan_acc)]
    panels = [q for q in panels if len(q[0].tau_s)]  # a partial log's absent axes have none
    fig, axes = _figure(len(panels), height=2.6, sharex=False)
    for ax, q in zip(axes, panels):
        _allan_panel(ax, *q)
    if title:
        fig.suptitle(f"calibration: {title}", fontsize=11)
    _save(fig, path)


def plot_nis(path, res, title: str | None = None) -> None:
    """Mean normalised innovation squared (NIS) in windows over time, for the identified
    sensor-error model's filter and for the tuned filter, with the 95 % band of a window
    mean of a consistent filter."""
    from scipy.stats import chi2

    fig, axes = _figure(1, height=3.6)
    ax = axes[0]
    curves = [("tuned [angle, drift] filter", res.filter_consistency, "tab:blue")]
    if res.identified is not None:
        curves.insert(0, ("identified sensor-error model", res.identified.consistency, "tab:orange"))
    for name, c, color in curves:
        if len(c.t_windows):
            ax.plot(c.t_windows, np.maximum(c.mean_windows, 1e-6), "o-", ms=3, color=color,
                    label=f"{name}: mean {c.mean:.3g}, {100 * c.inside_95:.0f} % inside χ²(1) 95 %")
    c = curves[0][1]
    if len(c.count_windows):
        n = float(np.median(c.count_windows))
        ax.axhspan(chi2.ppf(0.025, n) / n, chi2.ppf(0.975, n) / n, color="tab:green", alpha=0.15,
                   label=f"95 % band of a consistent window mean ({n:.0f} samples)")
    ax.axhline(1.0, color="black", lw=0.8)
    ax.set_yscale("log")
    _finish(ax, "mean NIS (y²/s) per window", xlabel="time [s]",
            title=f"normalised innovations{': ' + title if title else ''}", legend_loc="center right")
    _save(fig, path)
