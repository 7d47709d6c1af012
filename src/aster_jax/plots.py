"""Figures of evaluated flights and training runs (matplotlib, Agg-safe).

Owns the drawings of the paper's figures: a flight in 3D like Fig. 4 (``plot_flight_3d``,
``plot_flights_3d``), its animation (``animate_flight``), training curves with and without
HDSS like Fig. 5 (``plot_training_curves``) and the robustness sweep of Table III
(``plot_robustness``). It reads ``evaluate.Flight`` / ``tracks.Track`` and plain arrays; it
must not simulate or evaluate anything itself.

Fig. 4 conventions: the quadrotor path is coloured by its speed (colour bar, m/s), the
payload path is a dashed pink line, keyframes show the body axes (x red, y green, z blue)
and the cable to the payload, inverted waypoints are circles in the gate plane with an
arrow along their thrust axis z_T (pointing down); upright waypoints are small grey rings
(``show_upright=False`` hides them, as the paper does).
"""

from __future__ import annotations

import os
import warnings
from typing import Mapping, Optional, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import cm, colors
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d.art3d import Line3DCollection

PAYLOAD_COLOR = "#e377c2"
AXIS_COLORS = ("#d62728", "#2ca02c", "#1f77b4")


def _gate_circle(pos, rot, radius, n=40):
    """Points of a circle of ``radius`` in the gate plane (spanned by y_T and z_T)."""
    a = np.linspace(0, 2 * np.pi, n)
    return pos[None] + radius * (np.cos(a)[:, None] * rot[:, 1][None] + np.sin(a)[:, None] * rot[:, 2][None])


def _equal_aspect(ax, pts):
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = hi - lo
    span = np.maximum(span, max(1.0, 0.3 * float(span.max())))
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
    ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))


def draw_flight_3d(ax, flight, track, keyframe_dt: float = 0.25, show_upright: bool = True,
                   gate_radius: float = 0.25, axis_length: float = 0.2, cmap: str = "jet",
                   vmax: Optional[float] = None):
    """Draw one flight on a 3D axis; returns the speed ``ScalarMappable`` (for a colour bar)."""
    x_q, x_l = np.asarray(flight.x_q), np.asarray(flight.x_l)
    speed = np.asarray(flight.speed)
    norm = colors.Normalize(0.0, vmax if vmax is not None else max(float(speed.max(initial=0.0)), 1e-3))
    mappable = cm.ScalarMappable(norm=norm, cmap=cmap)
    if len(x_q) > 1:
        seg = np.stack([x_q[:-1], x_q[1:]], axis=1)
        lc = Line3DCollection(seg, colors=mappable.to_rgba(0.5 * (speed[:-1] + speed[1:])), linewidths=2.2)
        ax.add_collection3d(lc)
    ax.plot(x_l[:, 0], x_l[:, 1], x_l[:, 2], "--", color=PAYLOAD_COLOR, lw=1.3, label="payload")
    ax.scatter(*x_q[0], color="k", s=18, marker="o", label="start")
    # keyframes: body axes and cable
    dt = float(flight.t[1] - flight.t[0]) if len(flight.t) > 1 else 0.01
    every = max(1, int(round(keyframe_dt / dt)))
    idx = list(range(0, len(x_q), every))
    if len(x_q) - 1 not in idx:
        idx.append(len(x_q) - 1)
    for i in idx:
        R = np.asarray(flight.rot[i])
        for k in range(3):
            e = x_q[i] + axis_length * R[:, k]
            ax.plot(*np.stack([x_q[i], e]).T, color=AXIS_COLORS[k], lw=1.4)
        ax.plot(*np.stack([x_q[i], x_l[i]]).T, color="0.35", lw=0.8)
        ax.scatter(*x_l[i], color=PAYLOAD_COLOR, s=10)
    # gates
    pos, rot = np.asarray(track.pos), np.asarray(track.rot)
    inverted = rot[:, 2, 2] < 0
    for i in range(len(pos)):
        if inverted[i]:
            c = _gate_circle(pos[i], rot[i], gate_radius)
            ax.plot(c[:, 0], c[:, 1], c[:, 2], color="#9467bd", lw=1.8)
            ax.quiver(*pos[i], *(0.45 * rot[i][:, 2]), color="#9467bd", arrow_length_ratio=0.3, lw=1.8)
        elif show_upright:
            c = _gate_circle(pos[i], rot[i], gate_radius)
            ax.plot(c[:, 0], c[:, 1], c[:, 2], color="0.6", lw=0.9)
        ax.text(*(pos[i] + np.array([0, 0, gate_radius + 0.05])), str(i), fontsize=7, color="0.3")
    pts = np.concatenate([x_q, x_l, pos], axis=0)
    _equal_aspect(ax, pts)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    return mappable


def plot_flight_3d(flight, track, path: Optional[str | os.PathLike] = None, title: Optional[str] = None,
                   keyframe_dt: float = 0.25, show_upright: bool = True, **kw):
    """Fig. 4-style figure of one flight; saved to ``path`` (PNG) when given. Returns the figure."""
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    m = draw_flight_3d(ax, flight, track, keyframe_dt=keyframe_dt, show_upright=show_upright, **kw)
    fig.colorbar(m, ax=ax, shrink=0.6, pad=0.1, label="quadrotor speed [m/s]")
    ax.set_title(title or track.name)
    ax.legend(loc="upper left", fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=130, bbox_inches="tight")
        plt.close(fig)
    return fig


def plot_flights_3d(flights: Sequence, tracks: Sequence, titles: Sequence[str], path=None, keyframe_dt=0.25,
                    show_upright: bool = True):
    """Several flights side by side (the paper's Fig. 4 a-c), one speed scale."""
    n = len(flights)
    vmax = max(max(float(np.max(f.speed, initial=0.0)) for f in flights), 1e-3)
    fig = plt.figure(figsize=(6 * n, 5.5))
    m = None
    for i, (f, t, title) in enumerate(zip(flights, tracks, titles)):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        m = draw_flight_3d(ax, f, t, keyframe_dt=keyframe_dt, show_upright=show_upright, vmax=vmax)
        ax.set_title(title, fontsize=10)
    fig.colorbar(m, ax=fig.axes, shrink=0.5, pad=0.04, label="quadrotor speed [m/s]")
    if path is not None:
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return fig


def animate_flight(flight, track, path: str | os.PathLike, fps: int = 25, speedup: float = 1.0,
                   trail_s: float = 1.0) -> Optional[str]:
    """Write a GIF of the flight (matplotlib's PillowWriter). Returns None when written,
    else a one-line message saying why not (pillow missing)."""
    try:
        import PIL  # noqa: F401
    except ImportError:
        return f"animation skipped: pillow is not installed (pip install pillow) - {path} not written"
    from matplotlib.animation import FuncAnimation, PillowWriter

    dt = float(flight.t[1] - flight.t[0]) if len(flight.t) > 1 else 0.01
    stride = max(1, int(round(speedup / (fps * dt))))
    frames = list(range(0, len(flight.t), stride))
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    x_q, x_l = np.asarray(flight.x_q), np.asarray(flight.x_l)
    pos, rot = np.asarray(track.pos), np.asarray(track.rot)
    for i in range(len(pos)):
        c = _gate_circle(pos[i], rot[i], 0.25)
        col = "#9467bd" if rot[i][2, 2] < 0 else "0.6"
        ax.plot(c[:, 0], c[:, 1], c[:, 2], color=col, lw=1.2)
    _equal_aspect(ax, np.concatenate([x_q, x_l, pos]))
    trail, = ax.plot([], [], [], color="tab:blue", lw=1.5)
    ptrail, = ax.plot([], [], [], "--", color=PAYLOAD_COLOR, lw=1.0)
    body = [ax.plot([], [], [], color=c, lw=2)[0] for c in AXIS_COLORS]
    cable, = ax.plot([], [], [], color="0.3", lw=1)
    text = ax.set_title("")
    n_trail = max(1, int(trail_s / dt))

    def update(i):
        j0 = max(0, i - n_trail)
        trail.set_data_3d(*x_q[j0:i + 1].T)
        ptrail.set_data_3d(*x_l[j0:i + 1].T)
        R = np.asarray(flight.rot[i])
        for k in range(3):
            body[k].set_data_3d(*np.stack([x_q[i], x_q[i] + 0.25 * R[:, k]]).T)
        cable.set_data_3d(*np.stack([x_q[i], x_l[i]]).T)
        text.set_text(f"{track.name}  t = {flight.t[i]:.2f} s  |v| = {flight.speed[i]:.2f} m/s")
        return [trail, ptrail, cable, *body]

    anim = FuncAnimation(fig, update, frames=frames, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return None


def plot_training_curves(steps: np.ndarray, curves: Mapping[str, Mapping[str, np.ndarray]],
                         metrics: Sequence[tuple[str, str]] = (("episode/return", "episode return"),
                                                               ("episode/length", "episode length [steps]"),
                                                               ("episode/traversals", "traversals per episode")),
                         path=None, title: Optional[str] = None):
    """Fig. 5: for each variant (``curves[label][metric]``: ``(seeds, iterations)``), the
    mean over seeds (line) and the min..max spread (band) against env steps per seed."""
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.6 * len(metrics), 3.6))
    axes = np.atleast_1d(axes)
    for ax, (key, label) in zip(axes, metrics):
        for name, data in curves.items():
            if key not in data:
                continue
            y = np.asarray(data[key], float)
            with warnings.catch_warnings():  # all-NaN columns: iterations in which no episode ended
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, lo, hi = np.nanmean(y, 0), np.nanmin(y, 0), np.nanmax(y, 0)
            line, = ax.plot(steps, mean, label=f"{name} (mean of {y.shape[0]})")
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        ax.set_xlabel("env steps per seed")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    return _finish(fig, axes, path, title)


def _finish(fig, axes, path, title):
    """Legend on the first panel, title, layout; saved (and closed) when ``path`` is given."""
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=130, bbox_inches="tight")
        plt.close(fig)
    return fig


def plot_robustness(variations: Sequence[float], ours: Mapping[str, Mapping[str, Sequence[float]]],
                    paper: Mapping[str, Mapping[str, Sequence[float]]], path=None, title: Optional[str] = None):
    """Table III as a figure: success rate and mean completion time against the variation
    (%) of each parameter (``ours[param]["sr"|"t"]``), beside the paper's."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    x = np.asarray(variations, float)
    for param, mk, col in zip(ours, ("o", "s", "^"), ("tab:blue", "tab:red", "tab:green")):
        axes[0].plot(x, 100 * np.asarray(ours[param]["sr"], float), "-" + mk, color=col, label=f"{param} (ours)")
        axes[1].plot(x, np.asarray(ours[param]["t"], float), "-" + mk, color=col, label=f"{param} (ours)")
        if param in paper:
            axes[0].plot(x, 100 * np.asarray(paper[param]["sr"], float), ":" + mk, color=col, mfc="none", alpha=0.7,
                         label=f"{param} (paper)")
            axes[1].plot(x, np.asarray(paper[param]["t"], float), ":" + mk, color=col, mfc="none", alpha=0.7,
                         label=f"{param} (paper)")
    axes[0].set_ylabel("success rate [%]")
    axes[1].set_ylabel("mean completion time [s]")
    for ax in axes:
        ax.set_xlabel("parameter variation [%]")
        ax.axvspan(-20, 20, color="0.9", zorder=0)
        ax.grid(alpha=0.3)
    return _finish(fig, axes, path, title)
