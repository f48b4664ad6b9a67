"""Rendering: draw_map's layers match the scenario, and the envs' render() gives RGB frames."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from uavbs_marl import Scenario  # noqa: E402
from uavbs_marl.envs import uavbs_v0  # noqa: E402
from uavbs_marl.envs.gym_env import UAVBSEnv  # noqa: E402
from uavbs_marl.envs.render import (  # noqa: E402
    SHADOW_ALL,
    SHADOW_ONE,
    default_marks,
    draw_map,
    route_polyline,
    shadow_gray,
    shadow_levels,
)
from uavbs_marl.validation import ConfigError  # noqa: E402

ROOT = Path(__file__).parent.parent


def new_ax():
    return Figure().add_subplot()


def test_shadow_layer_is_the_shadow_map():
    """The background image holds, per cell, the gray of how many users the cell is shadowed for."""
    sc = Scenario.paper()
    ax = draw_map(new_ax(), sc)
    img = np.asarray(ax.images[0].get_array())  # [H, W, 3], row = y
    count = sc.shadow_map().sum(axis=0)  # [W, H]
    assert img.shape == (sc.height, sc.width, 3)
    np.testing.assert_allclose(img[:, :, 0], shadow_gray(count, sc.n_users).T)
    assert img[2, 10, 0] == pytest.approx(SHADOW_ALL)  # just below the obstacle: shadowed for both users
    assert img[3, 2, 0] == pytest.approx(SHADOW_ONE)  # far left of the obstacle: for user 2 only
    assert img[14, 0, 0] == 1.0  # top left: clear
    assert ax.get_xlim() == (0, sc.width) and ax.get_ylim() == (0, sc.height)


def test_shadow_gray_grades():
    g = shadow_gray(np.array([0, 1, 2, 3, 4]), 4)
    assert g[0] == 1.0 and g[1] == SHADOW_ONE and g[4] == SHADOW_ALL
    assert np.all(np.diff(g[1:]) < 0)  # darker with each further user
    assert shadow_gray(np.array([0, 1]), 1).tolist() == [1.0, SHADOW_ONE]


@pytest.mark.parametrize("form", ["one", "time_major", "list"])
def test_trajectory_forms(form):
    sc = Scenario.paper().with_n_uavs(2)
    cells = np.array([[[0, 0], [1, 0]], [[0, 1], [1, 1]], [[1, 1], [1, 2]]])  # [L=3, N=2, 2]
    traj = {"one": cells[:, 0], "time_major": cells, "list": [cells[:, 0], cells[:2, 1]]}[form]
    ax = draw_map(new_ax(), sc, traj, legend=False)
    lines = [ln for ln in ax.lines if (ln.get_gid() or "").startswith("trajectory")]
    expected = {"one": [cells[:, 0]], "time_major": [cells[:, 0], cells[:, 1]], "list": [cells[:, 0], cells[:2, 1]]}
    assert len(lines) == len(expected[form])
    for ln, c in zip(lines, expected[form]):
        np.testing.assert_allclose(ln.get_xydata(), c + 0.5)  # through the cell centres


def test_map_elements():
    sc = Scenario.random(10, 8, 3, 2, seed=2).with_n_uavs(2)
    sc = sc.replace(obstacles=np.vstack([sc.obstacles, [[0, 6, 1, 7, 5.0]]]))  # a low one: shadows only
    ax = draw_map(new_ax(), sc, title="x")
    users = [ln for ln in ax.lines if ln.get_marker() == "^"]
    np.testing.assert_allclose(users[0].get_xydata(), sc.users)
    hatches = [p.get_hatch() for p in ax.patches if p.get_hatch()]
    assert hatches.count("///") == 2 and hatches.count("...") == 1  # blocking vs shadowing only
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "user" in labels and "obstacle" in labels and "start / landing" in labels
    assert ax.get_title() == "x"


def test_bad_trajectories():
    with pytest.raises(ValueError, match="shape"):
        draw_map(new_ax(), Scenario.paper(), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="shape"):
        draw_map(new_ax(), Scenario.paper(), [np.zeros(3), np.zeros((2, 2))][::-1])
    with pytest.raises(ValueError, match="colours"):
        draw_map(new_ax(), Scenario.paper().with_n_uavs(2), colors=["red"])


@pytest.mark.parametrize("n, others", [(1, False), (2, False), (4, False), (4, True)])
def test_parallel_env_rgb_array(n, others):
    env = uavbs_v0.parallel_env(n_uavs=n, observe_others=others, render_mode="rgb_array")
    before = env.render()  # before reset: the map with the UAVs on their landing cells
    obs, infos = env.reset(seed=0)
    first = env.render()
    for _ in range(6):
        env.step({a: 1 for a in env.agents})
    later = env.render()
    for img in (before, first, later):
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        assert img.shape == first.shape
    assert (later != first).any()  # the trajectory shows up
    while env.agents:
        env.step({a: 0 for a in env.agents})
    assert env.render().shape == first.shape
    assert env.trajectory().shape == (env.scenario.flight_time + 1, n, 2)
    env.close()
    env.close()  # twice is fine
    assert env.render().shape == first.shape  # and render after close reopens


def test_aec_and_gym_render():
    env = uavbs_v0.env(n_uavs=2, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.shape[2] == 3
    env.close()
    g = UAVBSEnv(render_mode="rgb_array")
    g.reset(seed=0)
    g.step(0)
    assert g.render().shape == img.shape
    g.close()


def test_human_mode_headless():
    env = uavbs_v0.parallel_env(render_mode="human")
    with pytest.warns(UserWarning, match="no interactive backend"):
        env.reset(seed=0)  # human mode renders at reset and every step
    assert env.render() is None
    env.step({"uav_0": 0})
    env.close()


def test_render_without_mode_warns():
    env = uavbs_v0.parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


# ---------------------------------------------------------------------- moving users
def walking(route_end="loop") -> Scenario:
    """The paper map with user 1 walking left, up and (loop) diagonally back; user 2 stands at (12, 8)."""
    return Scenario.paper().replace(routes=[[[2.0, 12.0], [2.0, 14.0]], []], user_speed=1.0, route_end=route_end)


def frame(sc, trajectories=None, **kw):
    """draw_map on a fixed, legend-free Agg figure: (RGB array [h, w, 3], the Axes)."""
    fig = Figure(figsize=(4, 4), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.1, 0.1, 0.85, 0.85))
    draw_map(ax, sc, trajectories, legend=False, **kw)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy(), ax


def pixel_xy(ax, img, points):
    """Data points [P, 2] -> pixel (column, row) of the image (row 0 at the top)."""
    xy = ax.transData.transform(np.asarray(points, dtype=float).reshape(-1, 2))
    return np.stack([xy[:, 0], img.shape[0] - xy[:, 1]], axis=1)


def near(img, centres, radius):
    """bool [h, w]: pixels within `radius` of any of the pixel centres [P, 2]."""
    rows, cols = np.indices(img.shape[:2])
    out = np.zeros(img.shape[:2], dtype=bool)
    for cx, cy in centres:
        out |= (cols - cx) ** 2 + (rows - cy) ** 2 <= radius**2
    return out


def test_paper_map_pixels_unchanged():
    """The paper's map, as env.render() draws it, is pixel for pixel the checked-in docs/paper_map.png
    (drawn before users could move) whenever this matplotlib drew that picture; and users who stand
    are drawn the same whatever t and with empty or motionless routes."""
    from PIL import Image

    png = ROOT / "docs" / "paper_map.png"
    env = uavbs_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    now = env.render()
    env.close()
    drawn_by = Image.open(png).info.get("Software", "")
    if f"version{matplotlib.__version__}," not in drawn_by:
        pytest.skip(f"{png.name} was drawn by {drawn_by!r}, this is matplotlib {matplotlib.__version__}")
    ref = np.asarray(Image.open(png).convert("RGB"))
    assert ref.shape == now.shape and (ref == now).all()

    sc = Scenario.paper()
    base, _ = frame(sc)
    for other, t in [(sc, 0), (sc, 25), (sc, sc.flight_time), (sc.replace(routes=[[], []]), 7),
                     (walking().replace(user_speed=0.0), 7)]:
        assert not other.moving
        assert (frame(other, t=t)[0] == base).all()


def test_moving_users_frames_differ_only_where_users_moved():
    sc = walking()
    pos = sc.user_positions()
    t = 3  # user 1 has walked from (5, 12) to (2, 12)
    (a, ax), (b, _) = frame(sc, show_shadow=False, t=0), frame(sc, show_shadow=False, t=t)
    diff = (a != b).any(axis=2)
    old, new, standing = pixel_xy(ax, a, [pos[0, 0], pos[t, 0], pos[t, 1]])
    moved = near(a, [old, new], 22)  # the marker and its number, written beside it
    assert diff.any() and not (diff & ~moved).any()
    assert (diff & near(a, [old], 6)).any() and (diff & near(a, [new], 6)).any()
    assert not (diff & near(a, [standing], 30)).any()  # the user who stands stays put
    # inside the triangles, just below the route through them: the user (black), then only the route
    # start's faint marker where the user was
    (oc, orow), (nc, nrow) = old.astype(int), new.astype(int)
    assert a[orow + 2, oc].max() < 60 and b[nrow + 2, nc].max() < 60
    assert b[orow + 2, oc].min() > 100

    # with the shadowing: what else changes are the cells whose shadow count changed, drawn at that step
    (a, ax), (b, _) = frame(sc, t=0), frame(sc, t=t)
    changed = np.argwhere(shadow_levels(sc, 0) != shadow_levels(sc, t))
    assert len(changed) and (shadow_levels(sc, None) == sc.shadow_map().sum(axis=0)).all()
    cells = np.zeros(a.shape[:2], dtype=bool)
    for x, y in changed:
        (c0, r1), (c1, r0) = pixel_xy(ax, a, [[x, y], [x + 1, y + 1]])
        cells[int(r0) - 1:int(np.ceil(r1)) + 1, int(c0) - 1:int(np.ceil(c1)) + 1] = True
    diff = (a != b).any(axis=2)
    assert (diff & cells).any() and not (diff & ~(cells | moved)).any()


def test_env_render_draws_users_at_the_current_step():
    sc = walking()
    env = uavbs_v0.parallel_env(scenario=sc, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(4):
        env.step({"uav_0": 0})  # up
    later = env.render()
    ax = env._renderer._frames.ax
    users = next(ln for ln in ax.lines if ln.get_gid() == "users")
    np.testing.assert_allclose(users.get_xydata(), sc.user_positions()[4])
    uav = next(ln for ln in ax.lines if ln.get_gid() == "trajectory 0")
    np.testing.assert_allclose(uav.get_xydata()[-1], env.trajectory()[4, 0] + 0.5)
    assert first.shape == later.shape and (first != later).any()
    env.close()


@pytest.mark.parametrize("end", ["loop", "bounce"])
def test_route_polyline_is_drawn(end):
    sc = walking(end)
    path = route_polyline(sc, 0)
    expected = [[5, 12], [2, 12], [2, 14]] + ([[5, 12]] if end == "loop" else [])  # loop: closed to the start
    np.testing.assert_allclose(path, expected)
    assert route_polyline(sc, 1).shape == (0, 2)  # user 2 stands
    with_routes, ax = frame(sc, show_shadow=False)
    without, _ = frame(sc, show_shadow=False, show_routes=False)
    gids = {ln.get_gid() for ln in ax.lines}
    assert {"route 0", "route 0 start"} <= gids and "route 1" not in gids
    assert ("route 0 turn" in gids) == (end == "bounce")  # where a bounce turns back
    diff = (with_routes != without).any(axis=2)
    segments = [np.linspace(path[i], path[i + 1], 40)[3:-3] for i in range(len(path) - 1)]
    for pts in segments:  # dashed: most points along every segment (the closing one too) are drawn
        drawn = [diff[int(r) - 1:int(r) + 2, int(c) - 1:int(c) + 2].any() for c, r in pixel_xy(ax, diff, pts)]
        assert np.mean(drawn) > 0.5
    assert not (diff & ~near(diff, pixel_xy(ax, diff, np.vstack(segments + [path])), 9)).any()  # nothing elsewhere


def test_marks_show_users_and_uavs_at_those_steps():
    sc = walking()
    cells = np.array([[0, 0]] + [[0, i] for i in range(1, 11)])  # [L=11, 2]: up the left edge
    _, ax = frame(sc, cells, marks=(4, 8))
    by_gid = {ln.get_gid(): ln for ln in ax.lines}
    for s in (4, 8):
        np.testing.assert_allclose(by_gid[f"users at {s}"].get_xydata(), sc.user_positions()[s])
        np.testing.assert_allclose(by_gid[f"trajectory 0 at {s}"].get_xydata(), [cells[s] + 0.5])
    _, ax = frame(Scenario.paper(), cells, marks=(4,))
    gids = {ln.get_gid() for ln in ax.lines}
    assert "trajectory 0 at 4" in gids and "users at 4" not in gids  # standing users are not repeated
    assert default_marks(sc) == (12, 25, 38) and default_marks(sc.replace(flight_time=60)) == (15, 30, 45)


@pytest.mark.parametrize("bad", [-1, 51, 2.5, "3", True])
def test_bad_step_is_refused(bad):
    sc = walking()
    with pytest.raises(ConfigError, match=r"^t = .*: must be an integer in \[0, 50\]"):
        draw_map(new_ax(), sc, t=bad)
    with pytest.raises(ConfigError, match=r"^marks\[1\] = .*: must be an integer in \[0, 50\]"):
        draw_map(new_ax(), sc, marks=[3, bad])
