"""Figures: the paper's Figs. 6-8 as reproduced by :mod:`tiltfusion.experiments.reproduce`, and a general
three-panel view of one estimator's output for ``tiltfusion filter --plot``.

Every function takes arrays and an output path and writes a PNG, whole or not at all.
matplotlib is imported inside the functions and drawn with its Agg canvas directly (no
pyplot, no global backend switch), so importing tiltfusion stays light and a user's own
pyplot session is left alone.

Units: time [s], angles [deg], rates and drift [deg/s].
"""

from __future__ import annotations

import io
import os

import numpy as np

__all__ = ["fig6a_static_angle", "fig6b_static_rate", "fig7a_dynamic_angle", "fig7b_dynamic_rate",
           "fig8_drift", "plot_estimates", "plot_tilt"]

DPI = 120
#: at most this many points per line; longer series are thinned by a fixed stride
MAX_POINTS = 50_000

# one look per source, the same in every figure
_STYLE = {
    "truth": dict(color="black", lw=1.2, ls="--", label="truth", zorder=5),
    "incl": dict(color="tab:orange", lw=0.8, alpha=0.8, label="inclinometer alone"),
    "incl_rate": dict(color="tab:orange", lw=0.8, alpha=0.8, label="differentiated inclinometer"),
    "gyro": dict(color="tab:red", lw=1.0, label="gyro integration alone"),
    "gyro_rate": dict(color="tab:red", lw=1.0, label="gyro alone"),
    "comp": dict(color="tab:green", lw=1.0, label="complementary filter"),
    "kalman": dict(color="tab:blue", lw=1.4, label="Kalman fusion", zorder=4),
}


def _figure(nrows: int, height: float = 3.0, width: float = 9.0, sharex: bool = True):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(axes)


def _thin(*arrays):
    n = len(arrays[0])
    k = max(1, -(-n // MAX_POINTS))
    return [np.asarray(a)[::k] for a in arrays]


def _line(ax, t, y, key, **overrides):
    t, y = _thin(t, y)
    ax.plot(t, y, **{**_STYLE[key], **overrides})


def _band(ax, t, center, half, color, label):
    t, c, h = _thin(t, center, half)
    if np.any(np.isfinite(h)):
        ax.fill_between(t, c - h, c + h, color=color, alpha=0.2, lw=0, label=label)


def _finish(ax, ylabel, title=None, xlabel=None, ylim=None, legend_loc="best", ncol=1, legend=True):
    ax.set_ylabel(ylabel)
    if xlabel:
        ax.set_xlabel(xlabel)
    if title:
        ax.set_title(title, fontsize=10)
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.grid(True, alpha=0.3)
    if legend:
        ax.legend(loc=legend_loc, fontsize=8, ncol=ncol, framealpha=0.85)


def _figure_legend(fig, axes, title, ncol=4):
    """The figure's name on top and one legend for all panels at the bottom, outside the axes."""
    seen = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    fig.suptitle(title, fontsize=12)
    fig.legend(list(seen.values()), list(seen), loc="outside lower center", ncol=ncol, fontsize=8.5,
               frameon=False)


def _save(fig, path: str | os.PathLike) -> None:
    from tiltfusion.io.logs import atomic_write

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    with atomic_write(path, "wb") as f:
        f.write(buf.getvalue())


_T = "time [s]"


def fig6a_static_angle(path, t, true_angle, incl_angle, gyro_angle, kalman_angle, zoom_deg: float = 1.0,
                       ok_deg: float = 0.1) -> None:
    """Fig. 6(a), robot at rest: angle by the inclinometer alone, gyro integration alone and
    Kalman fusion. Top: full scale (the integrated gyro runs away); bottom: zoomed to
    ±``zoom_deg`` with the ±``ok_deg`` band the paper's fused error stays within."""
    fig, (a1, a2) = _figure(2)
    for ax in (a1, a2):
        _line(ax, t, incl_angle, "incl")
        _line(ax, t, gyro_angle, "gyro")
        _line(ax, t, kalman_angle, "kalman")
        _line(ax, t, true_angle, "truth")
    a1.axhline(57.3, color="tab:red", lw=0.6, ls=":", label="57.3 deg (1 rad)")
    _finish(a1, "angle [deg]", "full scale", legend=False)
    a2.axhspan(-ok_deg, ok_deg, color="tab:blue", alpha=0.08, label=f"±{ok_deg:g} deg")
    _finish(a2, "angle [deg]", f"zoomed to ±{zoom_deg:g} deg", xlabel=_T, ylim=(-zoom_deg, zoom_deg), legend=False)
    _figure_legend(fig, (a1, a2), "Fig. 6(a) static test: tilt angle", ncol=6)
    _save(fig, path)


def fig6b_static_rate(path, t, true_rate, gyro_rate, incl_rate, kalman_rate, zoom_dps: float = 8.0,
                      ok_dps: float = 3.0) -> None:
    """Fig. 6(b), robot at rest: rate by the gyro alone (with its zero drift), the
    differentiated inclinometer and the Kalman filter (gyro less estimated drift). Bottom
    panel zoomed to ±``zoom_dps`` with the ±``ok_dps`` band."""
    fig, (a1, a2) = _figure(2)
    for ax in (a1, a2):
        _line(ax, t, incl_rate, "incl_rate", lw=0.6, alpha=0.6)
        _line(ax, t, gyro_rate, "gyro_rate")
        _line(ax, t, kalman_rate, "kalman")
        _line(ax, t, true_rate, "truth")
    _finish(a1, "rate [deg/s]", "full scale", legend=False)
    a2.axhspan(-ok_dps, ok_dps, color="tab:blue", alpha=0.08, label=f"±{ok_dps:g} deg/s")
    _finish(a2, "rate [deg/s]", f"zoomed to ±{zoom_dps:g} deg/s", xlabel=_T, ylim=(-zoom_dps, zoom_dps),
            legend=False)
    _figure_legend(fig, (a1, a2), "Fig. 6(b) static test: tilt rate", ncol=5)
    _save(fig, path)


def fig7a_dynamic_angle(path, t, true_angle, incl_angle, gyro_angle, kalman_angle, comp_angle=None,
                        err_zoom_deg: float = 6.0) -> None:
    """Fig. 7(a), a large tilt given by hand: angle estimates (top) and their errors
    against the truth (bottom, zoomed to ±``err_zoom_deg``)."""
    fig, (a1, a2) = _figure(2)
    series = [("incl", incl_angle), ("gyro", gyro_angle), ("comp", comp_angle), ("kalman", kalman_angle)]
    for key, y in series:
        if y is not None:
            _line(a1, t, y, key)
            _line(a2, t, np.asarray(y) - true_angle, key)
    _line(a1, t, true_angle, "truth")
    a2.axhline(0.0, color="black", lw=0.6)
    lo = min(np.min(true_angle), np.min(incl_angle)) - 5
    hi = max(np.max(true_angle), np.max(incl_angle)) + 5
    _finish(a1, "angle [deg]", "angle (the integrated gyro leaves the top)", ylim=(lo, hi), legend=False)
    _finish(a2, "angle error [deg]", f"error: estimate - truth, zoomed to ±{err_zoom_deg:g} deg", xlabel=_T,
            ylim=(-err_zoom_deg, err_zoom_deg), legend=False)
    _figure_legend(fig, (a1, a2), "Fig. 7(a) dynamic test: tilt angle", ncol=5)
    _save(fig, path)


def fig7b_dynamic_rate(path, t, true_rate, gyro_rate, incl_rate, kalman_rate, comp_rate=None,
                       err_zoom_dps: float = 30.0) -> None:
    """Fig. 7(b), a large tilt given by hand: rate estimates (top) and their errors (bottom,
    zoomed to ±``err_zoom_dps``). The complementary filter's rate is the raw gyro, so where
    it equals ``gyro_rate`` it shares that line."""
    same = comp_rate is not None and np.array_equal(np.asarray(comp_rate), np.asarray(gyro_rate))
    glabel = "gyro alone (= complementary filter's rate)" if same else _STYLE["gyro_rate"]["label"]
    fig, (a1, a2) = _figure(2)
    series = [("incl_rate", incl_rate, {"lw": 0.6, "alpha": 0.6}), ("gyro_rate", gyro_rate, {"label": glabel}),
              ("comp", None if same else comp_rate, {}), ("kalman", kalman_rate, {})]
    for key, y, kw in series:
        if y is not None:
            _line(a1, t, y, key, **kw)
            _line(a2, t, np.asarray(y) - true_rate, key, **kw)
    _line(a1, t, true_rate, "truth")
    a2.axhline(0.0, color="black", lw=0.6)
    _finish(a1, "rate [deg/s]", "rate", legend=False)
    _finish(a2, "rate error [deg/s]", f"error: estimate - truth, zoomed to ±{err_zoom_dps:g} deg/s", xlabel=_T,
            ylim=(-err_zoom_dps, err_zoom_dps), legend=False)
    _figure_legend(fig, (a1, a2), "Fig. 7(b) dynamic test: tilt rate", ncol=4)
    _save(fig, path)


def fig8_drift(path, t_static, drift_static, true_drift_static, t_dynamic, drift_dynamic, true_drift_dynamic,
               drift_std_static=None, drift_std_dynamic=None) -> None:
    """Fig. 8: the Kalman filter's gyro-drift estimate against the true drift, static test
    (top) and dynamic test (bottom), with a ±2 sigma band where the std is given."""
    fig, axes = _figure(2)
    panels = (("static", t_static, drift_static, true_drift_static, drift_std_static),
              ("dynamic", t_dynamic, drift_dynamic, true_drift_dynamic, drift_std_dynamic))
    for ax, (name, t, d, td, sd) in zip(axes, panels):
        if sd is not None:
            _band(ax, t, np.asarray(d), 2 * np.asarray(sd), "tab:blue", "±2 sigma")
        _line(ax, t, d, "kalman", label="Kalman drift estimate")
        _line(ax, t, td, "truth", label="true drift")
        lo = min(np.nanmin(td), np.nanmin(d)) - 0.5
        hi = max(np.nanmax(td), np.nanmax(d)) + 0.5
        _finish(ax, "drift [deg/s]", f"{name} test", ylim=(lo, hi), xlabel=_T if name == "dynamic" else None,
                legend=False)
    _figure_legend(fig, axes, "Fig. 8: gyro drift estimated by the Kalman filter", ncol=3)
    _save(fig, path)


def plot_estimates(path, t, gyro, incl, est, truth_angle=None, title=None) -> None:
    """Three panels for one estimator's run on a log: angle with a ±2 sigma band (where the
    estimator has a variance) over the raw inclinometer, rate over the raw gyro, and drift.

    t [s], gyro [deg/s], incl [deg] (nan where missing), est: an :class:`~tiltfusion.Estimates`;
    truth_angle [deg] is drawn when given (simulated logs)."""
    t = np.asarray(t, dtype=float)
    fig, (a1, a2, a3) = _figure(3, height=2.6, width=10.0)
    _line(a1, t, incl, "incl", label="inclinometer reading")
    _band(a1, t, est.angle, 2 * est.angle_std, "tab:blue", "±2 sigma")
    _line(a1, t, est.angle, "kalman", label="angle estimate")
    if truth_angle is not None:
        _line(a1, t, truth_angle, "truth")
    _line(a2, t, gyro, "gyro_rate", label="gyro reading", alpha=0.6)
    _line(a2, t, est.rate, "kalman", label="rate estimate\n(gyro - drift)")
    _band(a3, t, est.drift, 2 * est.drift_std, "tab:blue", "±2 sigma")
    _line(a3, t, est.drift, "kalman", label="drift estimate")
    # the start-up variances (p0) would set the scale: limit each axis to the lines plus the
    # band's typical width
    for ax, y, half in ((a1, [est.angle, incl], 2 * est.angle_std), (a3, [est.drift], 2 * est.drift_std)):
        lo = min(np.nanmin(v) for v in y) if len(t) else 0.0
        hi = max(np.nanmax(v) for v in y) if len(t) else 1.0
        h = float(np.nanmedian(half)) if np.any(np.isfinite(half)) else 0.0
        pad = max(h, 0.05 * (hi - lo), 0.1)
        ax.set_ylim(lo - pad, hi + pad)
    if not np.any(np.isfinite(est.drift_var)):
        a3.text(0.5, 0.75, "this estimator has no drift model", transform=a3.transAxes, ha="center",
                va="center", color="gray")
    for ax, ylabel in ((a1, "angle [deg]"), (a2, "rate [deg/s]"), (a3, "drift [deg/s]")):
        _finish(ax, ylabel, xlabel=_T if ax is a3 else None, legend=False)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.suptitle(title or "tilt estimate", fontsize=12)
    _save(fig, path)


def plot_tilt(path: str, est, title: str = "") -> None:
    """Pitch and roll with their 2-sigma band, and the gyro bias, of a 6-axis log's
    ``TiltEstimates`` (``filter --plot`` on an IMU log), to a PNG (atomically)."""
    from tiltfusion.files import atomic_write
    from tiltfusion.io.imu_logs import AXES
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True, constrained_layout=True)
    band = 2 * est.tilt_std
    for name, y, color in (("pitch", est.pitch, "C0"), ("roll", est.roll, "C1")):
        ax1.plot(est.t, y, color=color, lw=1, label=name)
        ax1.fill_between(est.t, y - band, y + band, color=color, alpha=0.25, lw=0)
    ax1.set_ylabel("angle [deg]")
    ax1.legend(loc="upper right", title="band: 2 sigma of the tilt")
    ax1.grid(alpha=0.3)
    for k, axis in enumerate(AXES):
        ax2.plot(est.t, est.bias[:, k], lw=1, label=f"bias {axis}")
    rest = est.at_rest
    if rest.any():
        lo, hi = ax2.get_ylim()
        ax2.fill_between(est.t, lo, hi, where=rest, color="0.85", lw=0, label="at rest", zorder=0)
        ax2.set_ylim(lo, hi)
    ax2.set_ylabel("gyro bias [deg/s]")
    ax2.set_xlabel("t [s]")
    ax2.legend(loc="upper right", ncol=4)
    ax2.grid(alpha=0.3)
    ax1.set_title(title or "tilt")
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
