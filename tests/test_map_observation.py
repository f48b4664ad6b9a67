"""The map observation (`World.map_observations`, `World.time_left`) on a hand-made map: every channel's cells
written out by hand, the UAV-centred window, walking users, and a batch of different positions."""

import numpy as np
import pytest
from helpers import run_checked

from uavbs_marl import Scenario
from uavbs_marl.envs.world import GLOBAL_MAP_CHANNELS, MAP_CHANNELS, World, map_shape

# 5 x 4 cells; the box x in [2, 3), y in [1, 3) blocks cells (2, 1) and (2, 2); users in cells (1, 3), (3, 0) and
# (3, 0) again; UAV 0 lands on (0, 0), UAV 1 on (4, 3)
HAND = Scenario(width=5, height=4, flight_time=8, users=np.array([[1.5, 3.2], [3.9, 0.1], [3.2, 0.7]]),
                obstacles=np.array([[2.0, 1.0, 3.0, 3.0, 20.0]]), landing=np.array([[0, 0], [4, 3]]),
                cell_size=10.0, name="hand")
UP, RIGHT, DOWN, LEFT = range(4)


def cells(*xy, value=1.0, shape=(5, 4)):
    grid = np.zeros(shape, dtype=np.float32)
    for x, y in xy:
        grid[x, y] += value
    return grid


def test_every_channel_of_a_hand_made_map():
    world = World(HAND, 1)
    world.reset(seed=0)
    world.step(np.array([[UP, LEFT]]))  # UAV 0 (0, 0) -> (0, 1); UAV 1 (4, 3) -> (3, 3)
    assert world.state.pos[0].tolist() == [[0, 1], [3, 3]]
    m = world.map_observations()
    assert m.shape == (1, 2) + map_shape(5, 4) == (1, 2, len(MAP_CHANNELS), 5, 4) and m.dtype == np.float32
    for n in range(2):
        np.testing.assert_array_equal(m[0, n, 0], cells((2, 1), (2, 2)))
        np.testing.assert_array_equal(m[0, n, 1], cells((1, 3)) + cells((3, 0), value=2.0))
    # the rates: a lone UAV's expected sum rate in each cell, over the best cell's, the same for every UAV
    lone = HAND.expected_rate_map().sum(axis=0)
    np.testing.assert_allclose(m[0, 0, 2], lone / lone.max(), rtol=1e-6)
    np.testing.assert_array_equal(m[0, 1, 2], m[0, 0, 2])
    assert m[0, 0, 2].max() == 1.0 and m[0, 0, 2].argmax() == lone.argmax()
    np.testing.assert_array_equal(m[0, 0, 3], cells((0, 1)))
    np.testing.assert_array_equal(m[0, 1, 3], cells((3, 3)))
    np.testing.assert_array_equal(m[0, 0, 4], cells((3, 3)))
    np.testing.assert_array_equal(m[0, 1, 4], cells((0, 1)))
    np.testing.assert_array_equal(m[0, 0, 5], cells((0, 0)))
    np.testing.assert_array_equal(m[0, 1, 5], cells((4, 3)))
    np.testing.assert_allclose(world.time_left(), [7 / 8])


def test_the_centred_window_puts_the_uav_in_the_middle_and_walls_beyond_the_grid():
    world = World(HAND, 1)
    world.reset(seed=0)
    world.step(np.array([[UP, LEFT]]))
    grid, view = world.map_observations()[0], world.map_observations(centred=True)[0]
    assert view.shape == (2,) + map_shape(5, 4, centred=True) == (2, len(MAP_CHANNELS), 9, 7)
    for n, (x, y) in enumerate(world.state.pos[0].tolist()):
        assert view[n, 3, 4, 3] == 1.0 and view[n, 3].sum() == 1.0  # the centre (W - 1, H - 1) is the UAV
        window = view[n, :, 4 - x:4 - x + 5, 3 - y:3 - y + 4]  # where the grid lies in the window
        np.testing.assert_array_equal(window, grid[n])
        outside = np.ones((9, 7), dtype=bool)
        outside[4 - x:4 - x + 5, 3 - y:3 - y + 4] = False
        assert (view[n, 0][outside] == 1.0).all() and (view[n, 1:][:, outside] == 0.0).all()


def test_a_batch_of_different_positions_and_two_uavs_on_one_cell():
    world = World(HAND, 3)
    world.reset(seed=0)
    world.step(np.array([[UP, LEFT], [RIGHT, DOWN], [UP, LEFT]]))
    world.state.pos[2] = [[1, 1], [1, 1]]  # env 2: both UAVs on one cell
    m = world.map_observations()
    for b in range(3):
        for n in range(2):
            x, y = world.state.pos[b, n]
            ox, oy = world.state.pos[b, 1 - n]
            np.testing.assert_array_equal(m[b, n, 3], cells((x, y)))
            np.testing.assert_array_equal(m[b, n, 4], cells((ox, oy)))
    assert m[2, 0, 4, 1, 1] == m[2, 0, 3, 1, 1] == 1.0


@pytest.mark.parametrize("view", ["map", "map_centred"])
def test_the_global_map_state_of_a_hand_made_map(view):
    """What a centralised critic sees (`World.global_state` with a map view): the map with no UAV's own channel,
    the UAVs counted per cell and every landing cell marked, then the time left; the same whichever view the
    UAVs have."""
    world = World(HAND, 2)
    world.reset(seed=0)
    world.step(np.array([[UP, LEFT], [RIGHT, DOWN]]))
    world.state.pos[1] = [[1, 1], [1, 1]]  # env 1: both UAVs on one cell
    g = world.global_state(view)
    assert g.shape == (2, len(GLOBAL_MAP_CHANNELS) * 5 * 4 + 1) and g.dtype == np.float32
    lone = HAND.expected_rate_map().sum(axis=0)
    for b, uavs in enumerate([cells((0, 1), (3, 3)), cells((1, 1), value=2.0)]):
        grid = g[b, :-1].reshape(len(GLOBAL_MAP_CHANNELS), 5, 4)
        np.testing.assert_array_equal(grid[0], cells((2, 1), (2, 2)))
        np.testing.assert_array_equal(grid[1], cells((1, 3)) + cells((3, 0), value=2.0))
        np.testing.assert_allclose(grid[2], lone / lone.max(), rtol=1e-6)
        np.testing.assert_array_equal(grid[3], uavs)
        np.testing.assert_array_equal(grid[4], cells((0, 0), (4, 3)))
        assert g[b, -1] == pytest.approx(7 / 8)


def test_walking_users_are_drawn_where_they_are_now():
    sc = HAND.replace(routes=[[[1.5, 0.2]], [], []], user_speed=1.0)  # user 0 walks down from (1.5, 3.2)
    world = World(sc, 1)
    world.reset(seed=0)
    positions = sc.user_positions()
    for t in range(sc.flight_time):
        users = world.map_observations()[0, 0, 1]
        x, y = np.floor(positions[t, 0]).astype(int)
        assert users[x, y] >= 1.0 and users.sum() == 3.0
        assert world.time_left()[0] == pytest.approx((sc.flight_time - t) / sc.flight_time)
        world.step(np.array([[RIGHT, LEFT]]) if t < 4 else np.array([[LEFT, RIGHT]]))
    assert world.time_left()[0] == 0.0


@pytest.mark.parametrize("view", ["map", "map_centred"])
def test_the_pettingzoo_env_with_a_map_view_passes_pettingzoos_tests(view):
    from pettingzoo.test import parallel_api_test

    from uavbs_marl.envs import uavbs_v0

    env = uavbs_v0.parallel_env(scenario=HAND, observation=view)
    C, W, H = map_shape(5, 4, view == "map_centred")
    space = env.observation_space("uav_0")
    assert space.shape == (C * W * H + 1,) and space.high.max() == 3.0  # three users, the most in a cell: 2
    run_checked(parallel_api_test, env, num_cycles=20)
    obs, _ = env.reset(seed=0)
    world = World(HAND, 1)
    world.reset(seed=0)
    for n, agent in enumerate(env.possible_agents):
        flat = obs[agent]
        np.testing.assert_array_equal(flat[:-1].reshape(C, W, H), world.map_observations(view == "map_centred")[0, n])
        assert flat[-1] == 1.0 and space.contains(flat)


def test_a_map_view_refuses_observe_others_and_unknown_views():
    from uavbs_marl import ConfigError
    from uavbs_marl.envs import uavbs_v0

    with pytest.raises(ConfigError) as err:
        uavbs_v0.parallel_env(scenario=HAND, observation="map", observe_others=True)
    assert err.value.field == "observe_others" and "other_uavs" in str(err.value)
    with pytest.raises(ConfigError) as err:
        uavbs_v0.parallel_env(scenario=HAND, observation="pixels")
    assert err.value.field == "observation" and "map_centred" in str(err.value)
    with pytest.raises(ConfigError):
        World(HAND, 1).observations(view="pixels")


def test_the_gymnasium_env_offers_the_map_view_too():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    one = HAND.with_n_uavs(1)
    env = gymnasium.make("uavbs_marl/UAVBS-v0", scenario=one, observation="map_centred").unwrapped
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    world = World(one, 1)
    world.reset(seed=0)
    np.testing.assert_array_equal(obs, world.observations(view="map_centred")[0, 0])
    assert env.observation_space.shape == (np.prod(map_shape(5, 4, centred=True)) + 1,)
