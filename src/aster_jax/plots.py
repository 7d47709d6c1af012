"""Figures of evaluated flights and training runs (matplotlib, Agg-safe).

Owns the drawings of the paper's figures: a flight in 3D like Fig. 4 (``draw_flight_3d``,
``plot_flight_3d``, ``plot_flights_3d``), its animation (``animation_figure``,
``animate_flight``), training curves with and without HDSS like Fig. 5
(``plot_training_curves``) and the robustness sweep of Table III (``plot_robustness``). It reads ``evaluate.Flight`` / ``tracks.Track`` and plain
arrays; it must not simulate or evaluate anything itself.

Fig. 4 conventions (one styling for the still figures and the animation):

- the quadrotor path is coloured by its speed |v_q| with a perceptually uniform colour map
  (``SPEED_CMAP``, viridis; colour bar in m/s, placed right of the axis labels);
- the payload path is a dashed pink line (``PAYLOAD_COLOR``);
- keyframes every ``keyframe_dt`` s show the body axes (x red, y green, z blue) and the
  cable to the payload (grey line, pink dot);
- inverted waypoints (z_T pointing down) are orange circles in the gate plane (spanned by
  y_T and z_T) with an arrow inside along z_T;
- upright waypoints are drawn faint (grey, alpha ``UPRIGHT_ALPHA``) so that the track can be
  read while the inverted ones stand out; ``show_upright=False`` hides them as the paper does;
- every drawn element has a legend entry; axes in metres with equal aspect (1 m is the
  same length along x, y and z).

Artists carry a ``gid`` naming what they are (``GID_*``; ``LEGEND_OF_GID`` gives each its
legend entry), so that tests and notebooks can find them again. The figures are cut to their
content (``content_bbox``) and saved as they are: ``bbox_inches="tight"`` would add back the
empty square of matplotlib's 3D axes around a long, flat track.
"""

from __future__ import annotations

import itertools
import os
import warnings
from typing import Mapping, Optional, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colormaps, colors
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.legend_handler import HandlerBase, HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch
from matplotlib.ticker import MaxNLocator
from matplotlib.transforms import Bbox
from mpl_toolkits.mplot3d import proj3d
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

SPEED_CMAP = "viridis"
PAYLOAD_COLOR = "#e377c2"
AXIS_COLORS = ("#d62728", "#2ca02c", "#1f77b4")  # body x, y, z
CABLE_COLOR = "0.35"
INVERTED_COLOR = "#e66100"
UPRIGHT_COLOR = "0.4"
UPRIGHT_ALPHA = 0.4
SPEED_LABEL = "quadrotor speed $|v_q|$ [m/s]"

GID_PATH = "quadrotor-path"
GID_PAYLOAD = "payload-path"
GID_PAYLOAD_KEYFRAME = "keyframe-payload"
GID_BODY_AXIS = "keyframe-body-axis"
GID_CABLE = "keyframe-cable"
GID_START = "start"
GID_UPRIGHT = "upright-gate"
GID_INVERTED = "inverted-gate"
GID_ARROW = "inverted-gate-arrow"  # the arrow's shaft: a line from its tail towards its tip, along z_T
GID_ARROW_HEAD = "inverted-gate-arrow-head"

LABEL_PATH = "quadrotor path (colour: speed)"
LABEL_PAYLOAD = "payload path"
LABEL_BODY = "keyframe: body axes x, y, z"
LABEL_CABLE = "keyframe: cable"
LABEL_START = "start"
LABEL_UPRIGHT = "upright waypoint"
LABEL_INVERTED = "inverted waypoint, arrow: target $z_T$"
LEGEND_ORDER = (LABEL_PATH, LABEL_PAYLOAD, LABEL_BODY, LABEL_CABLE, LABEL_START, LABEL_UPRIGHT, LABEL_INVERTED)
LEGEND_OF_GID = {  # every artist drawn on a flight's 3D axis -> its legend entry
    GID_PATH: LABEL_PATH, GID_PAYLOAD: LABEL_PAYLOAD, GID_PAYLOAD_KEYFRAME: LABEL_PAYLOAD,
    GID_BODY_AXIS: LABEL_BODY, GID_CABLE: LABEL_CABLE, GID_START: LABEL_START, GID_UPRIGHT: LABEL_UPRIGHT,
    GID_INVERTED: LABEL_INVERTED, GID_ARROW: LABEL_INVERTED, GID_ARROW_HEAD: LABEL_INVERTED,
}


# ============================================================================ inputs
def _speed_cmap(cmap):
    if isinstance(cmap, colors.Colormap):
        return cmap
    try:
        return colormaps[cmap]
    except KeyError:
        raise ValueError(f"unknown colour map {cmap!r} (perceptually uniform ones: viridis, plasma, inferno, "
                         f"magma, cividis)") from None


def _flight_arrays(flight):
    """(t, x_q, x_l, rot, speed) of ``flight`` as numpy arrays, shapes checked."""
    t, x_q, x_l = (np.asarray(getattr(flight, k), float) for k in ("t", "x_q", "x_l"))
    rot, speed = np.asarray(flight.rot, float), np.asarray(flight.speed, float)
    n = len(t)
    if n == 0:
        raise ValueError("the flight has no recorded states to draw")
    for name, a, shape in (("x_q", x_q, (n, 3)), ("x_l", x_l, (n, 3)), ("rot", rot, (n, 3, 3)), ("speed", speed, (n,))):
        if a.shape != shape:
            raise ValueError(f"flight.{name} has shape {a.shape}, expected {shape} for its {n} states")
    return t, x_q, x_l, rot, speed


def _track_arrays(track):
    pos, rot = np.asarray(track.pos, float), np.asarray(track.rot, float)
    if pos.ndim != 2 or pos.shape[1:] != (3,) or rot.shape != (len(pos), 3, 3):
        raise ValueError(f"track {getattr(track, 'name', '?')!r}: pos {pos.shape} / rot {rot.shape}, expected "
                         f"(N, 3) / (N, 3, 3)")
    return pos, rot


def keyframe_indices(t: np.ndarray, keyframe_dt: float) -> list:
    """Indices of the keyframes: every ``keyframe_dt`` s from the start, and the last state."""
    if not keyframe_dt > 0:
        raise ValueError(f"keyframe_dt must be positive, got {keyframe_dt}")
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.01
    idx = list(range(0, len(t), max(1, int(round(keyframe_dt / dt)))))
    if len(t) - 1 not in idx:
        idx.append(len(t) - 1)
    return idx


# ============================================================================ pieces of a 3D flight
def _gate_circle(pos, rot, radius, n=48):
    """Points of a circle of ``radius`` in the gate plane (spanned by y_T and z_T)."""
    a = np.linspace(0, 2 * np.pi, n)
    return pos[None] + radius * (np.cos(a)[:, None] * rot[:, 1][None] + np.sin(a)[:, None] * rot[:, 2][None])


def _draw_gates(ax, track, gate_radius: float, show_upright: bool) -> np.ndarray:
    """Gate circles (faint upright, bold inverted with an arrow along z_T); returns the drawn points."""
    pos, rot = _track_arrays(track)
    pts = [pos, pos + np.array([0.0, 0.0, gate_radius + 0.12])]  # and the gate numbers
    for i in range(len(pos)):
        inverted = rot[i, 2, 2] < 0
        if not (inverted or show_upright):
            continue
        c = _gate_circle(pos[i], rot[i], gate_radius)
        pts.append(c)
        if inverted:
            ax.plot(*c.T, color=INVERTED_COLOR, lw=2.2, alpha=1.0, gid=GID_INVERTED)
            z, y = rot[i][:, 2], rot[i][:, 1]
            tail, tip = pos[i] - 0.6 * gate_radius * z, pos[i] + 0.8 * gate_radius * z
            head = 0.4 * gate_radius
            ax.plot(*np.stack([tail, tip - 0.5 * head * z]).T, color=INVERTED_COLOR, lw=2.0, gid=GID_ARROW)
            tri = np.stack([tip, tip - head * z + 0.6 * head * y, tip - head * z - 0.6 * head * y])
            ax.add_collection3d(Poly3DCollection([tri], facecolors=INVERTED_COLOR, edgecolors=INVERTED_COLOR,
                                                 gid=GID_ARROW_HEAD))
        else:
            ax.plot(*c.T, color=UPRIGHT_COLOR, lw=1.0, alpha=UPRIGHT_ALPHA, gid=GID_UPRIGHT)
        ax.text(*(pos[i] + np.array([0.0, 0.0, gate_radius + 0.08])), str(i), fontsize=7, ha="center",
                color=INVERTED_COLOR if inverted else UPRIGHT_COLOR)
    return np.concatenate(pts)


def _speed_segments(x_q, speed, mappable):
    """Segments of the quadrotor path and their colours (the mean speed of each segment's ends)."""
    seg = np.stack([x_q[:-1], x_q[1:]], axis=1)
    return seg, mappable.to_rgba(0.5 * (speed[:-1] + speed[1:]))


def _equal_aspect(ax, pts):
    """Limits around ``pts`` and a box aspect equal to the limits' spans: 1 m is the same
    length on every axis (a span under 1 m, or under 30 % of the largest, is widened)."""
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
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def draw_flight_3d(ax, flight, track, keyframe_dt: float = 0.25, show_upright: bool = True,
                   gate_radius: float = 0.25, axis_length: float = 0.2, cmap=SPEED_CMAP,
                   vmax: Optional[float] = None) -> ScalarMappable:
    """Draw one flight (``evaluate.Flight``) and its track (``tracks.Track``) on a 3D axis in
    the module's Fig. 4 styling; returns the speed ``ScalarMappable`` (0..``vmax`` m/s, default
    the flight's top speed) for a colour bar. Upright waypoints are faint rings by default
    (``show_upright=False`` hides them, as the paper does). ``add_flight_legend`` adds the legend."""
    t, x_q, x_l, rot, speed = _flight_arrays(flight)
    top = vmax if vmax is not None else float(speed.max(initial=0.0))
    mappable = ScalarMappable(norm=colors.Normalize(0.0, max(top, 1e-3)), cmap=_speed_cmap(cmap))
    if len(x_q) > 1:
        seg, cols = _speed_segments(x_q, speed, mappable)
        ax.add_collection3d(Line3DCollection(seg, colors=cols, linewidths=2.6, gid=GID_PATH))
    ax.plot(*x_l.T, "--", color=PAYLOAD_COLOR, lw=1.3, gid=GID_PAYLOAD)
    for i in keyframe_indices(t, keyframe_dt):
        for k in range(3):
            ax.plot(*np.stack([x_q[i], x_q[i] + axis_length * rot[i][:, k]]).T, color=AXIS_COLORS[k], lw=1.4,
                    gid=GID_BODY_AXIS)
        ax.plot(*np.stack([x_q[i], x_l[i]]).T, color=CABLE_COLOR, lw=0.8, gid=GID_CABLE)
        ax.plot(*x_l[i], "o", color=PAYLOAD_COLOR, ms=3, gid=GID_PAYLOAD_KEYFRAME)
    ax.plot(*x_q[0], "o", color="k", ms=5, gid=GID_START)
    gate_pts = _draw_gates(ax, track, gate_radius, show_upright)
    _equal_aspect(ax, np.concatenate([x_q, x_l, gate_pts], axis=0))
    return mappable


# ============================================================================ legend and layout
class _GradientLine(HandlerBase):
    """Legend key of the speed-coloured path: a line through the colour map."""

    def __init__(self, cmap):
        super().__init__()
        self.cmap = cmap

    def create_artists(self, legend, orig_handle, xdescent, ydescent, width, height, fontsize, trans):
        x = np.linspace(-xdescent, width - xdescent, 9)
        y = np.full_like(x, height / 2 - ydescent)
        pts = np.stack([x, y], axis=1)
        lc = LineCollection(np.stack([pts[:-1], pts[1:]], axis=1), colors=self.cmap(np.linspace(0, 1, 8)),
                            linewidths=2.6, transform=trans)
        return [lc]


class _GateWithArrow(HandlerBase):
    """Legend key of an inverted waypoint: a circle with a downward arrow inside."""

    def create_artists(self, legend, orig_handle, xdescent, ydescent, width, height, fontsize, trans):
        cx, cy, r = width / 2 - xdescent, height / 2 - ydescent, 0.62 * height
        ring = Circle((cx, cy), r, fill=False, ec=INVERTED_COLOR, lw=1.8, transform=trans)
        arrow = FancyArrowPatch((cx, cy + 0.7 * r), (cx, cy - 0.9 * r), arrowstyle="-|>", mutation_scale=7,
                                color=INVERTED_COLOR, lw=1.5, transform=trans)
        return [ring, arrow]


def _legend_entries(axes, cmap) -> tuple[list, list, dict]:
    """(handles, labels, handler_map): one entry per kind of element drawn on ``axes``
    (the labels ``LEGEND_OF_GID`` gives their gids), in the order of ``LEGEND_ORDER``."""
    drawn = {LEGEND_OF_GID.get(a.get_gid()) for ax in axes for a in (*ax.lines, *ax.collections)}
    path, gate = Line2D([], []), Line2D([], [])
    body = tuple(Line2D([], [], color=c, lw=1.6) for c in AXIS_COLORS)
    handle = {
        LABEL_PATH: path,
        LABEL_PAYLOAD: Line2D([], [], ls="--", color=PAYLOAD_COLOR, lw=1.3, marker="o", ms=3),
        LABEL_BODY: body,
        LABEL_CABLE: Line2D([], [], color=CABLE_COLOR, lw=0.9),
        LABEL_START: Line2D([], [], ls="", marker="o", color="k", ms=5),
        LABEL_UPRIGHT: Line2D([], [], ls="", marker="o", ms=10, mfc="none", mec=UPRIGHT_COLOR, mew=1.0,
                              alpha=UPRIGHT_ALPHA),
        LABEL_INVERTED: gate,
    }
    labels = [label for label in LEGEND_ORDER if label in drawn]
    handler_map = {path: _GradientLine(_speed_cmap(cmap)), gate: _GateWithArrow(),
                   body: HandlerTuple(ndivide=None, pad=0.0)}
    return [handle[label] for label in labels], labels, handler_map


def _content_bbox_3d(ax, renderer) -> Bbox:
    """Display box of what a 3D axis shows: its projected box corners and the three axes
    (ticks and labels); unlike ``ax.get_tightbbox`` not the whole square axes patch,
    which is mostly empty around a long, flat track."""
    corners = np.array(list(itertools.product(ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d())))
    xs, ys, _ = proj3d.proj_transform(*corners.T, ax.get_proj())
    xy = ax.transData.transform(np.column_stack([xs, ys]))
    boxes = [Bbox([xy.min(axis=0), xy.max(axis=0)])]
    boxes += [axis.get_tightbbox(renderer) for axis in (ax.xaxis, ax.yaxis, ax.zaxis)]
    return Bbox.union([b for b in boxes if b is not None and b.width > 0])


def content_bbox(fig) -> Bbox:
    """Box (inches) of everything drawn on ``fig``: 3D axes by ``_content_bbox_3d`` and their
    titles, other axes (the colour bar) by their tight box, figure legends and texts."""
    fig.draw_without_rendering()
    r = fig.canvas.get_renderer()
    boxes = []
    for ax in fig.axes:
        if ax.name == "3d":
            boxes.append(_content_bbox_3d(ax, r))
            if ax.get_title():
                boxes.append(ax.title.get_window_extent(r))
        else:
            boxes.append(ax.get_tightbbox(r))
    boxes += [a.get_window_extent(r) for a in (*fig.legends, *fig.texts)]
    return Bbox.union(boxes).transformed(fig.dpi_scale_trans.inverted())


def _decorate(fig, axes, mappable, ncol: int, cmap) -> tuple:
    """Title just above each 3D axis' content, colour bar right of the axes' labels, a
    legend of every drawn element below them; then the figure is cut to its content
    (``_fit_to_content``: no label clipped, no empty square around a flat track, and the
    same for an animation's frames). Returns (colorbar, legend)."""
    fig.draw_without_rendering()
    r = fig.canvas.get_renderer()
    boxes = []
    for ax in axes:
        box = _content_bbox_3d(ax, r)
        frame = ax.get_window_extent(r)
        y = (box.y1 - frame.y0) / frame.height + 0.01
        ax.set_title(ax.get_title(), y=y / 0.92, fontsize=ax.title.get_fontsize())  # Axes3D.set_title scales y by 0.92
        boxes.append(box)
    box = Bbox.union(boxes).transformed(fig.transFigure.inverted())
    w, h = fig.get_size_inches()
    cax = fig.add_axes([box.x1 + 0.25 / w, box.y0 + 0.15 * box.height, 0.15 / w, 0.7 * box.height])
    cb = fig.colorbar(mappable, cax=cax, label=SPEED_LABEL)
    handles, labels, hmap = _legend_entries(axes, cmap)
    legend = fig.legend(handles, labels, handler_map=hmap, loc="upper center", ncol=ncol, fontsize=8,
                        frameon=False, bbox_to_anchor=(0.5 * (box.x0 + box.x1), box.y0 - 0.05 / h),
                        handlelength=2.4, columnspacing=1.4)
    _fit_to_content(fig, legend)
    return cb, legend


def _fit_to_content(fig, legend, pad: float = 0.08) -> None:
    """Resize ``fig`` to ``content_bbox`` plus ``pad`` inches, moving every axes and the
    legend's anchor so that each keeps its size and place relative to the others."""
    box = content_bbox(fig)
    w_old, h_old = fig.get_size_inches()
    w_new, h_new = box.width + 2 * pad, box.height + 2 * pad
    dx, dy = pad - box.x0, pad - box.y0
    anchor = legend.get_bbox_to_anchor().transformed(fig.dpi_scale_trans.inverted())  # inches
    for ax in fig.axes:
        p = ax.get_position(original=True)
        ax.set_position([(p.x0 * w_old + dx) / w_new, (p.y0 * h_old + dy) / h_new, p.width * w_old / w_new,
                         p.height * h_old / h_new])
    fig.set_size_inches(w_new, h_new)
    legend.set_bbox_to_anchor(((anchor.x0 + dx) / w_new, (anchor.y0 + dy) / h_new), transform=fig.transFigure)


def add_flight_legend(fig, axes, mappable, ncol: int = 3, cmap=SPEED_CMAP):
    """The Fig. 4 colour bar and legend for flights drawn by ``draw_flight_3d`` on ``axes``."""
    return _decorate(fig, list(axes), mappable, ncol, cmap)


def plot_flight_3d(flight, track, path: Optional[str | os.PathLike] = None, title: Optional[str] = None,
                   keyframe_dt: float = 0.25, show_upright: bool = True, **kw):
    """Fig. 4-style figure of one flight (``draw_flight_3d``; ``kw`` go to it), with the
    speed colour bar and a legend of every drawn element; saved to ``path`` (PNG) when
    given. Returns the figure."""
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    m = draw_flight_3d(ax, flight, track, keyframe_dt=keyframe_dt, show_upright=show_upright, **kw)
    ax.set_title(title or track.name)
    _decorate(fig, [ax], m, ncol=3, cmap=kw.get("cmap", SPEED_CMAP))
    if path is not None:
        fig.savefig(path, dpi=130)
        plt.close(fig)
    return fig


def plot_flights_3d(flights: Sequence, tracks: Sequence, titles: Sequence[str], path=None, keyframe_dt=0.25,
                    show_upright: bool = True, cmap=SPEED_CMAP):
    """Several flights side by side (the paper's Fig. 4 a-c), one speed scale, one legend."""
    if not (len(flights) == len(tracks) == len(titles) > 0):
        raise ValueError(f"plot_flights_3d needs as many flights, tracks and titles (>= 1), got "
                         f"{len(flights)}, {len(tracks)}, {len(titles)}")
    n = len(flights)
    vmax = max(max(float(np.max(f.speed, initial=0.0)) for f in flights), 1e-3)
    fig = plt.figure(figsize=(6 * n, 5.5))
    axes, m = [], None
    for i, (f, t, title) in enumerate(zip(flights, tracks, titles)):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        m = draw_flight_3d(ax, f, t, keyframe_dt=keyframe_dt, show_upright=show_upright, vmax=vmax, cmap=cmap)
        ax.set_title(title, fontsize=10)
        axes.append(ax)
    _decorate(fig, axes, m, ncol=7 if n > 1 else 3, cmap=cmap)
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


# ============================================================================ animation
def animation_figure(flight, track, fps: int = 25, speedup: float = 1.0, trail_s: float = 1.0,
                     show_upright: bool = True, gate_radius: float = 0.25, axis_length: float = 0.25,
                     cmap=SPEED_CMAP):
    """(figure, update(i), frame indices) of the animation: the still figure's styling, with a
    speed-coloured trail of the last ``trail_s`` s, the body axes, cable and payload now."""
    if not (fps > 0 and speedup > 0 and trail_s > 0):
        raise ValueError(f"fps, speedup and trail_s must be positive, got {fps}, {speedup}, {trail_s}")
    t, x_q, x_l, rot, speed = _flight_arrays(flight)
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.01
    stride = max(1, int(round(speedup / (fps * dt))))
    frames = list(range(0, len(t), stride))
    fig = plt.figure(figsize=(6.5, 5.2))
    ax = fig.add_subplot(projection="3d")
    mappable = ScalarMappable(norm=colors.Normalize(0.0, max(float(speed.max(initial=0.0)), 1e-3)),
                              cmap=_speed_cmap(cmap))
    seg, cols = _speed_segments(x_q, speed, mappable) if len(t) > 1 else (np.zeros((0, 2, 3)), np.zeros((0, 4)))
    trail = Line3DCollection([], linewidths=2.6, gid=GID_PATH)
    ax.add_collection3d(trail, autolim=False)
    ptrail, = ax.plot([], [], [], "--", color=PAYLOAD_COLOR, lw=1.3, gid=GID_PAYLOAD)
    body = [ax.plot([], [], [], color=c, lw=2, gid=GID_BODY_AXIS)[0] for c in AXIS_COLORS]
    cable, = ax.plot([], [], [], color=CABLE_COLOR, lw=1, gid=GID_CABLE)
    load, = ax.plot([], [], [], "o", color=PAYLOAD_COLOR, ms=4, gid=GID_PAYLOAD_KEYFRAME)
    ax.plot(*x_q[0], "o", color="k", ms=5, gid=GID_START)
    gate_pts = _draw_gates(ax, track, gate_radius, show_upright)
    _equal_aspect(ax, np.concatenate([x_q, x_l, gate_pts]))
    title = ax.set_title(f"{track.name}  t = {t[-1]:.2f} s  |v| = {speed.max():.2f} m/s")  # widest, for the layout
    _decorate(fig, [ax], mappable, ncol=3, cmap=cmap)
    n_trail = max(1, int(round(trail_s / dt)))

    def update(i):
        j0 = max(0, i - n_trail)
        trail.set_segments(seg[j0:i])
        trail.set_color(cols[j0:i])
        ptrail.set_data_3d(*x_l[j0:i + 1].T)
        for k in range(3):
            body[k].set_data_3d(*np.stack([x_q[i], x_q[i] + axis_length * rot[i][:, k]]).T)
        cable.set_data_3d(*np.stack([x_q[i], x_l[i]]).T)
        load.set_data_3d([x_l[i, 0]], [x_l[i, 1]], [x_l[i, 2]])
        title.set_text(f"{track.name}  t = {t[i]:.2f} s  |v| = {speed[i]:.2f} m/s")
        return [trail, ptrail, cable, load, *body, title]

    return fig, update, frames


def animate_flight(flight, track, path: str | os.PathLike, fps: int = 25, speedup: float = 1.0,
                   trail_s: float = 1.0, show_upright: bool = True) -> Optional[str]:
    """Write a GIF of the flight (matplotlib's PillowWriter; one frame per ``speedup / fps``
    s of flight, see ``animation_figure``). Returns None when written, else a one-line
    message saying why not (pillow missing)."""
    if os.path.splitext(str(path))[1].lower() != ".gif":
        raise ValueError(f"animate_flight writes GIF files (Pillow), got {os.fspath(path)!r}")
    try:
        import PIL  # noqa: F401
    except ImportError:
        return f"animation skipped: pillow is not installed (pip install pillow) - {path} not written"
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, update, frames = animation_figure(flight, track, fps, speedup, trail_s, show_upright)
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
