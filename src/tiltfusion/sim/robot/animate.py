"""A GIF of balance runs: the robot seen from the side, one panel per estimator.

Each panel follows its robot: the robot stays in the middle and the floor moves under it
(tick marks every 0.1 m, labelled every 0.5 m, show how far it went; the dashed flag marks
where it should be). The wheel has a spoke that turns as it rolls, the body is tilted by
the true tilt, an arrow shows a push while it acts, and a robot that has fallen is drawn
lying on the floor.

Speed: the frames are drawn by matplotlib on an Agg canvas (no pyplot): the still parts
once, then per frame only the moving artists over a saved background (blitting), which
is many times faster than redrawing the figure. Pillow makes the GIF, which is written
whole or not at all.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from .closedloop import BalanceRun
from .figures import style

__all__ = ["animate_runs"]

_TICK_M = 0.1
_LABEL_M = 0.5


def _pose(run: BalanceRun, t: float):
    """(travel, wheel angle, tilt [rad], fallen, reference travel) at time t."""
    i = min(int(round(t / run.ts_s)), len(run.t) - 1)
    fallen = run.fell_at_s is not None and t >= run.fell_at_s
    return (float(run.travel_m[i]), float(run.wheel_rad[i]), math.radians(run.tilt_deg[i]), fallen,
            float(run.travel_ref_m[i]))


def _lying_tilt(r: float, h: float, w: float) -> float:
    """Tilt [rad] at which a fallen body's leading top corner rests on the floor:
    r - (w/2) sin(t) + h cos(t) = 0, found by bisection between upright and upside down."""
    lo, hi = 0.0, math.pi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if r - 0.5 * w * math.sin(mid) + h * math.cos(mid) > 0:
            lo = mid
        else:
            hi = mid
    return lo


def animate_runs(path: str | Path, runs: Sequence[BalanceRun], t_start_s: float = 0.0, t_end_s: float | None = None,
                 speed: float = 3.0, fps: float = 10.0, view_m: float = 0.9) -> int:
    """Write a GIF of ``runs`` (one scenario, several estimators) from ``t_start_s`` to
    ``t_end_s`` (default: the end), played ``speed`` times faster than real time, ``fps``
    frames a second; returns the number of frames."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, FancyArrow, Polygon
    from PIL import Image

    from tiltfusion.io.logs import atomic_write

    sc = runs[0].scenario
    rp = runs[0].robot
    t_end = sc.duration_s if t_end_s is None else min(t_end_s, sc.duration_s)
    step = speed / fps
    times = np.arange(t_start_s, t_end + 1e-9, step)
    r = rp.wheel_radius_m
    h_body = 2.0 * rp.body_com_height_m  # drawn from the axle up, the centre of mass half way
    w_body = 0.75 * rp.body_com_height_m
    lying = _lying_tilt(r, h_body, w_body)
    n = len(runs)
    cols = min(n, 2)
    rows = -(-n // cols)
    fig = Figure(figsize=(4.0 * cols, 1.55 * rows + 0.3), dpi=80, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(f"tiltfusion balance: scenario '{sc.name}', controller {runs[0].controller}, "
                 f"{speed:g}x real time", fontsize=9, x=0.02, ha="left")
    clock = fig.text(0.98, 0.985, "", fontsize=9, ha="right", va="top", animated=True)
    half = view_m / 2
    panels = []
    for i, (ax, run) in enumerate(zip(axes, runs)):
        st = style(run.estimator, i)
        ax.set_xlim(-half, half)
        ax.set_ylim(-0.05, h_body + 0.07)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.axhline(0.0, color="0.3", lw=1.5)
        ax.set_title(st["label"], fontsize=9, color=st["color"])
        a = dict(animated=True)
        p = dict(ax=ax, run=run,
                 ticks=ax.add_collection(LineCollection([], colors="0.3", lw=1.0, **a)),
                 labels=[ax.text(0, -0.045, "", fontsize=6, ha="center", va="bottom", color="0.3", **a)
                         for _ in range(int(view_m / _LABEL_M) + 2)],
                 flag=ax.plot([], [], color="0.4", lw=1.0, ls="--", **a)[0],
                 body=ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc=st["color"], ec="black", alpha=0.9, **a)),
                 wheel=ax.add_patch(Circle((0, r), r, fc="0.85", ec="black", lw=1.2, **a)),
                 spoke=ax.plot([], [], color="black", lw=1.2, **a)[0],
                 com=ax.plot([], [], "o", color="white", mec="black", ms=4, **a)[0],
                 note=ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=7, va="top", **a))
        panels.append(p)
    canvas.draw()
    fig.set_layout_engine("none")
    background = canvas.copy_from_bbox(fig.bbox)

    def push_shown(t: float) -> float:
        """The push acting at t or begun since the last frame: a 0.1 s push must not fall between frames."""
        for p in sc.pushes:
            if t - step < p.t_s + p.duration_s and p.t_s <= t:
                return p.impulse_ns
        return 0.0

    def draw(t: float) -> None:
        clock.set_text(f"t = {t:4.1f} s")
        fig.draw_artist(clock)
        for p in panels:
            x, wheel_rad, th, fallen, x_ref = _pose(p["run"], t)
            push = push_shown(t)
            if fallen:
                th = math.copysign(lying, th)
            ax = p["ax"]
            # the floor, in the robot's frame: ticks at multiples of 0.1 m of travel
            k0 = math.ceil((x - half) / _TICK_M)
            marks = [k * _TICK_M for k in range(k0, k0 + int(view_m / _TICK_M) + 1) if k * _TICK_M <= x + half]
            p["ticks"].set_segments([[(m - x, 0.0), (m - x, -0.012 if abs(m / _LABEL_M - round(m / _LABEL_M)) > 1e-6
                                                      else -0.02)] for m in marks])
            big = [m for m in marks if abs(m / _LABEL_M - round(m / _LABEL_M)) < 1e-6 and abs(m - x) < half - 0.07]
            for lab, m in zip(p["labels"], big + [None] * len(p["labels"])):
                lab.set_visible(m is not None)
                if m is not None:
                    lab.set_position((m - x, -0.045))
                    lab.set_text(f"{m:+.1f} m" if m else "0")
            xf = x_ref - x
            p["flag"].set_data([xf, xf], [0.0, h_body + 0.04])
            c, s = math.cos(th), math.sin(th)
            # body corners in the body frame (forward, up), turned by the tilt about the axle
            local = ((-w_body / 2, 0.0), (w_body / 2, 0.0), (w_body / 2, h_body), (-w_body / 2, h_body))
            p["body"].set_xy([(u * c + v * s, r - u * s + v * c) for u, v in local])
            # wheel angle is positive rolling forward: the spoke turns clockwise in this view
            p["spoke"].set_data([0.0, r * math.sin(wheel_rad)], [r, r + r * math.cos(wheel_rad)])
            cx, cy = 0.5 * h_body * s, r + 0.5 * h_body * c
            p["com"].set_data([cx], [cy])
            run = p["run"]
            if fallen:
                p["note"].set_text(f"fell at {run.fell_at_s:.1f} s")
                p["note"].set_color("tab:red")
            else:
                p["note"].set_text(f"tilt {math.degrees(th):+5.1f} deg, {x - x_ref:+.2f} m from flag")
                p["note"].set_color("black")
            artists = [p["ticks"], *p["labels"], p["flag"], p["body"], p["wheel"], p["spoke"], p["com"], p["note"]]
            if push != 0.0 and not fallen:
                length = 0.12 * math.copysign(1.0, push)
                start = cx - length - math.copysign(w_body, push)
                artists.append(FancyArrow(start, cy, length, 0.0, width=0.012, head_length=0.03, color="black",
                                          transform=ax.transData, figure=fig))
            for art in artists:
                if art.get_visible():
                    ax.draw_artist(art)

    frames = []
    palette = None
    for t in times:
        canvas.restore_region(background)
        draw(float(t))
        img = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3])
        if palette is None:
            palette = img.quantize(colors=96, method=Image.Quantize.MEDIANCUT)
        frames.append(img.quantize(palette=palette, dither=Image.Dither.NONE))
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=int(round(1000 / fps)),
                   loop=0)
    with atomic_write(path, "wb") as f:
        f.write(buf.getvalue())
    return len(frames)
