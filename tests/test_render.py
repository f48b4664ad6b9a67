"""Rendering: draw_map's layers match the scenario, and the envs' render() gives RGB frames."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from uavbs_marl import Scenario  # noqa: E402
from uavbs_marl.envs import uavbs_v0  # noqa: E402
from uavbs_marl.envs.gym_env import UAVBSEnv  # noqa: E402
from uavbs_marl.envs.render import SHADOW_ALL, SHADOW_ONE, draw_map, shadow_gray  # noqa: E402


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
