"""The Fig. 4 flight figure and its animation (aster_jax.plots), read back from the artists
and the written files, on a hand-built flight and track (no simulation):

- the speed colours are a perceptually uniform map's colours of each segment's mean speed;
- the legend has one entry per kind of element drawn, and every drawn artist has one;
- one arrow per inverted waypoint, along its z_T; upright waypoints fainter (or hidden);
- equal aspect, axis labels in metres, keyframes every ``keyframe_dt`` s and at the end;
- the saved PNG holds every label whole, the z label beside (not under) the colour bar;
- the animation has the still figure's styling and writes one GIF frame per stride.
"""

import dataclasses
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib import colormaps  # noqa: E402
from PIL import Image  # noqa: E402

from aster_jax import plots  # noqa: E402
from aster_jax import tracks as tr  # noqa: E402
from aster_jax.evaluate import Flight  # noqa: E402

UNIFORM_MAPS = {"viridis", "plasma", "inferno", "magma", "cividis"}
DT = 0.01


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], float)


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], float)


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)


# Gates 0 and 2 upright, 1 and 3 inverted (3 tilted, so that its z_T is not straight down).
GATE_ROT = np.stack([np.eye(3), rot_x(math.pi), rot_z(0.4), rot_y(0.3) @ rot_x(math.pi)])
Z_T = {1: np.array([0.0, 0.0, -1.0]), 3: np.array([-math.sin(0.3), 0.0, -math.cos(0.3)])}  # by hand


def make_track(rot=GATE_ROT, name="synthetic"):
    pos = np.array([[1.0, 0.0, 1.5], [2.0, 0.3, 2.0], [3.0, 0.0, 1.5], [4.0, -0.3, 1.8]])[:len(rot)]
    return tr.Track(name=name, pos=pos, rot=np.asarray(rot, float), start_pos=np.array([0.0, 0.0, 1.5]),
                    start_yaw=0.0)


def make_flight(n=101, top_speed=4.0, dt=DT):
    """A flight along x with a bump, rolling about x; speed rising linearly 0 .. top_speed."""
    t = np.arange(n) * dt
    s = np.linspace(0.0, 1.0, n)
    x_q = np.stack([4.0 * s, 0.2 * np.sin(2 * np.pi * s), 1.5 + 0.4 * np.sin(np.pi * s)], axis=1)
    rot = np.stack([rot_x(2 * np.pi * si) for si in s])
    x_l = x_q - 0.4 * rot[:, :, 2]
    return Flight(t=t, x_q=x_q, x_l=x_l, rot=rot, speed=np.linspace(0.0, top_speed, n), taut=np.ones(n, bool))


def artists(ax, gid):
    return [a for a in (*ax.lines, *ax.collections) if a.get_gid() == gid]


def legend_labels(fig):
    (legend,) = fig.legends
    return [t.get_text() for t in legend.get_texts()]


@pytest.fixture
def figure():
    fig = plots.plot_flight_3d(make_flight(), make_track(), title="synthetic: completed")
    yield fig
    plt.close(fig)


def test_speed_colours_are_a_perceptually_uniform_maps_colours_of_each_segments_mean_speed(figure):
    ax = figure.axes[0]
    (path,) = artists(ax, plots.GID_PATH)
    # speed 0 .. 4 m/s over 101 states: segment k's mean speed is 0.04 (k + 0.5), normalised by 4
    expected = colormaps["viridis"]((np.arange(100) + 0.5) / 100)
    np.testing.assert_allclose(path.get_colors(), expected, atol=1e-12)
    assert not np.allclose(path.get_colors(), colormaps["jet"]((np.arange(100) + 0.5) / 100), atol=0.05)
    # the colour bar shows the same map, 0 .. the top speed, in m/s
    (cax,) = [a for a in figure.axes if a.name != "3d"]
    assert cax.get_ylabel() == plots.SPEED_LABEL and "[m/s]" in cax.get_ylabel()
    assert cax.get_ylim() == pytest.approx((0.0, 4.0))
    m = plots.draw_flight_3d(plt.figure().add_subplot(projection="3d"), make_flight(), make_track())
    assert m.get_cmap().name in UNIFORM_MAPS and m.norm.vmin == 0.0 and m.norm.vmax == pytest.approx(4.0)
    plt.close("all")


def test_legend_has_one_entry_per_kind_of_drawn_element_and_every_artist_has_one(figure):
    assert legend_labels(figure) == [plots.LABEL_PATH, plots.LABEL_PAYLOAD, plots.LABEL_BODY, plots.LABEL_CABLE,
                                     plots.LABEL_START, plots.LABEL_UPRIGHT, plots.LABEL_INVERTED]
    ax = figure.axes[0]
    drawn = [a.get_gid() for a in (*ax.lines, *ax.collections)]
    assert all(plots.LEGEND_OF_GID.get(g) in legend_labels(figure) for g in drawn), set(drawn)
    # hidden upright waypoints, a track without inverted ones: no entries for what is not drawn
    fig = plots.plot_flight_3d(make_flight(), make_track(), show_upright=False)
    assert plots.LABEL_UPRIGHT not in legend_labels(fig) and plots.LABEL_INVERTED in legend_labels(fig)
    fig2 = plots.plot_flight_3d(make_flight(), make_track(rot=GATE_ROT[[0, 2]]))
    assert plots.LABEL_INVERTED not in legend_labels(fig2) and plots.LABEL_UPRIGHT in legend_labels(fig2)
    plt.close("all")


def test_one_arrow_per_inverted_waypoint_along_its_z_T_inside_its_circle(figure):
    ax = figure.axes[0]
    track = make_track()
    arrows = artists(ax, plots.GID_ARROW)
    assert len(arrows) == int(track.inverted.sum()) == 2
    assert len(artists(ax, plots.GID_ARROW_HEAD)) == 2 and len(artists(ax, plots.GID_INVERTED)) == 2
    for arrow, i in zip(arrows, (1, 3)):
        tail, end = np.asarray(arrow.get_data_3d()).T
        d = (end - tail) / np.linalg.norm(end - tail)
        np.testing.assert_allclose(d, Z_T[i], atol=1e-12)
        assert d[2] < -0.9  # pointing down
        for p in (tail, end):  # embedded in the gate circle (radius 0.25 m)
            assert np.linalg.norm(p - track.pos[i]) < 0.25
    # each circle lies in its gate plane: orthogonal to x_T, 0.25 m from the gate's centre
    for circle, i in zip(artists(ax, plots.GID_INVERTED), (1, 3)):
        pts = np.asarray(circle.get_data_3d()).T - track.pos[i]
        np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 0.25, atol=1e-12)
        np.testing.assert_allclose(pts @ GATE_ROT[i][:, 0], 0.0, atol=1e-12)


def test_upright_waypoints_are_fainter_than_inverted_ones_or_hidden(figure):
    ax = figure.axes[0]
    upright, inverted = artists(ax, plots.GID_UPRIGHT), artists(ax, plots.GID_INVERTED)
    assert len(upright) == 2 and len(inverted) == 2
    assert max(a.get_alpha() for a in upright) < min(a.get_alpha() for a in inverted)
    assert max(a.get_linewidth() for a in upright) < min(a.get_linewidth() for a in inverted)
    fig = plots.plot_flight_3d(make_flight(), make_track(), show_upright=False)
    assert artists(fig.axes[0], plots.GID_UPRIGHT) == [] and len(artists(fig.axes[0], plots.GID_INVERTED)) == 2
    plt.close(fig)


def test_axes_in_metres_with_equal_aspect(figure):
    ax = figure.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [m]", "y [m]", "z [m]")
    spans = np.array([np.ptp(ax.get_xlim3d()), np.ptp(ax.get_ylim3d()), np.ptp(ax.get_zlim3d())])
    box = np.asarray(ax.get_box_aspect())
    np.testing.assert_allclose(box / box[0], spans / spans[0], rtol=1e-9)  # 1 m the same length on each axis
    # x from 0 m (start) to 4 m (end) + 0.25 m sin 0.3 (the tilted last gate's circle): nothing cut
    assert spans[0] == pytest.approx(4.0 + 0.25 * math.sin(0.3), abs=1e-3) and ax.get_xlim3d()[0] == pytest.approx(0.0)


@pytest.mark.parametrize("n, expected", [(101, [0, 25, 50, 75, 100]), (103, [0, 25, 50, 75, 100, 102])])
def test_keyframes_every_keyframe_dt_and_at_the_last_state(n, expected):
    flight = make_flight(n)
    assert plots.keyframe_indices(flight.t, 0.25) == expected
    fig = plots.plot_flight_3d(flight, make_track(), keyframe_dt=0.25)
    ax = fig.axes[0]
    cables = artists(ax, plots.GID_CABLE)
    assert len(cables) == len(expected) and len(artists(ax, plots.GID_BODY_AXIS)) == 3 * len(expected)
    for line, i in zip(cables, expected):  # the cable from the quadrotor to the payload at that instant
        np.testing.assert_allclose(np.asarray(line.get_data_3d()).T, [flight.x_q[i], flight.x_l[i]], atol=1e-12)
    body = artists(ax, plots.GID_BODY_AXIS)[3:6]  # second keyframe: x_B, y_B, z_B, 0.2 m long
    for k, line in enumerate(body):
        a, b = np.asarray(line.get_data_3d()).T
        np.testing.assert_allclose(b - a, 0.2 * flight.rot[25][:, k], atol=1e-12)
    plt.close(fig)


def test_saved_png_holds_every_label_whole_and_the_z_label_beside_the_colour_bar(figure, tmp_path):
    figure.draw_without_rendering()
    r = figure.canvas.get_renderer()
    ax = figure.axes[0]
    (cax,) = [a for a in figure.axes if a.name != "3d"]
    frame = figure.bbox  # display pixels, (0, 0) .. (W, H)
    labels = {"x": ax.xaxis.label, "y": ax.yaxis.label, "z": ax.zaxis.label, "title": ax.title,
              "colour bar": cax.yaxis.label}
    for name, text in labels.items():
        box = text.get_window_extent(r)
        assert box.width > 0 and text.get_text(), name
        assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1, name
    legend = figure.legends[0].get_window_extent(r)
    assert frame.x0 <= legend.x0 and legend.x1 <= frame.x1 and frame.y0 <= legend.y0
    z, bar = ax.zaxis.label.get_window_extent(r), cax.get_tightbbox(r)
    assert z.x1 < bar.x0 and not z.overlaps(bar)  # the z label left of the colour bar and its ticks
    # the PNG written is that figure: its size in pixels is the figure's at 130 dpi
    path = tmp_path / "f.png"
    plots.plot_flight_3d(make_flight(), make_track(), path=path, title="synthetic: completed")
    w, h = figure.get_size_inches() * 130
    size = Image.open(path).size
    assert abs(size[0] - w) <= 1 and abs(size[1] - h) <= 1, (size, w, h)


def test_side_by_side_flights_share_one_speed_scale_legend_and_colour_bar(tmp_path):
    fast, slow = make_flight(top_speed=6.0), make_flight(top_speed=3.0)
    fig = plots.plot_flights_3d([fast, slow], [make_track(), make_track(rot=GATE_ROT[[0, 2]])], ["a", "b"])
    axes3d = [a for a in fig.axes if a.name == "3d"]
    assert len(axes3d) == 2 and len(fig.axes) == 3 and len(fig.legends) == 1
    (slow_path,) = artists(axes3d[1], plots.GID_PATH)
    # the slow flight's last segment (mean 2.985 m/s) on the 0 .. 6 m/s scale
    np.testing.assert_allclose(slow_path.get_colors()[-1], colormaps["viridis"](2.985 / 6.0), atol=1e-12)
    assert plots.LABEL_INVERTED in legend_labels(fig)  # drawn on the first panel only
    with pytest.raises(ValueError, match="as many flights, tracks and titles"):
        plots.plot_flights_3d([fast], [make_track()], ["a", "b"])
    plt.close("all")


def test_animation_has_the_still_figures_styling_and_stays_inside_its_frames(figure):
    flight = make_flight()
    fig, update, frames = plots.animation_figure(flight, make_track(), fps=25, speedup=1.0, trail_s=0.2)
    assert frames == list(range(0, 101, 4))  # 1 / (25 fps * 0.01 s) = a frame every 4 states
    assert legend_labels(fig) == legend_labels(figure)
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [m]", "y [m]", "z [m]")
    assert len(artists(ax, plots.GID_ARROW)) == 2
    update(60)
    (trail,) = artists(ax, plots.GID_PATH)
    # the last 0.2 s: segments 40 .. 59, in the still figure's colours
    np.testing.assert_allclose(trail.get_colors(), colormaps["viridis"]((np.arange(40, 60) + 0.5) / 100), atol=1e-12)
    (cable,) = artists(ax, plots.GID_CABLE)
    np.testing.assert_allclose(np.asarray(cable.get_data_3d()).T, [flight.x_q[60], flight.x_l[60]], atol=1e-12)
    content, (w, h) = plots.content_bbox(fig), fig.get_size_inches()  # inches
    assert 0 <= content.x0 and content.x1 <= w and 0 <= content.y0 and content.y1 <= h
    plt.close(fig)


def test_animation_writes_a_gif_with_one_frame_per_stride(tmp_path):
    path = tmp_path / "f.gif"
    flight = make_flight(n=9, dt=0.04)  # 9 states 0.04 s apart
    assert plots.animate_flight(flight, make_track(), path, fps=25, speedup=2.0) is None
    with Image.open(path) as im:  # a frame every 2 / (25 * 0.04) = 2 states: states 0, 2, 4, 6, 8
        assert im.n_frames == 5
        assert im.info["duration"] == 40  # ms, 25 fps


@pytest.mark.parametrize("call, match", [
    (lambda: plots.plot_flight_3d(make_flight(), make_track(), cmap="no-such-map"), "unknown colour map"),
    (lambda: plots.plot_flight_3d(make_flight(), make_track(), keyframe_dt=0.0), "keyframe_dt must be positive"),
    (lambda: plots.plot_flight_3d(dataclasses.replace(make_flight(5), speed=np.zeros(4)), make_track()),
     "flight.speed has shape"),
    (lambda: plots.animate_flight(make_flight(), make_track(), "f.mp4"), "writes GIF files"),
    (lambda: plots.animation_figure(make_flight(), make_track(), fps=0), "must be positive"),
])
def test_bad_input_gives_a_one_line_error(call, match):
    with pytest.raises(ValueError, match=match) as e:
        call()
    assert "\n" not in str(e.value)
    plt.close("all")
