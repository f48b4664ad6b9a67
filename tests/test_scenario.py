"""The Scenario: the paper's values, TOML round trips, random scenarios, derived maps."""

from collections import deque

import numpy as np
import pytest

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.envs.scenario import UNREACHABLE


def test_paper_values():
    sc = Scenario.paper()
    assert (sc.width, sc.height) == (15, 15)  # "a 15 by 15 grid world"
    np.testing.assert_array_equal(sc.users, [[5, 12], [12, 8]])  # Fig. 2
    np.testing.assert_array_equal(sc.obstacles, [[9, 3, 11, 7, 20]])  # 2 x 4 footprint, as tall as H
    np.testing.assert_array_equal(sc.landing, [[0, 0]])  # "(x0, y0) = (xf, yf) = (0, 0)"
    assert sc.altitude == 20.0  # "constant altitude H = 20"
    assert sc.flight_time == 50  # "maximum flying time T = 50"
    assert sc.pathloss_exponent == 2.0  # "alpha = 2 for vacuum"
    assert sc.shadow_attenuation == 0.01  # "beta_shadow = 0.01 in the obstacle's shadow"
    assert sc.rayleigh_scale == 1.0  # "scaling factor sigma = 1"
    assert sc.fading is True
    assert sc.cell_size == 1.0 and sc.snr_db == 23.52  # not in the paper: the calibration
    assert (sc.n_uavs, sc.n_users) == (1, 2)
    assert sc.users.dtype == np.float64 and sc.landing.dtype == np.int64
    with pytest.raises(ValueError):
        sc.users[0, 0] = 1.0  # the arrays are read-only: a Scenario cannot change after validation


def test_save_load_round_trip_paper(tmp_path):
    sc = Scenario.paper()
    path = tmp_path / "sc.toml"
    sc.save(path)
    back = Scenario.load(path)
    assert back == sc
    assert back.to_dict() == sc.to_dict()
    np.testing.assert_array_equal(back.gain_map, sc.gain_map)


def test_save_load_round_trip_random_exact(tmp_path):
    sc = Scenario.random(width=12, height=9, n_users=5, n_obstacles=3, seed=4, n_uavs=2, snr_db=17.123456789)
    path = tmp_path / "r.toml"
    sc.save(path)
    back = Scenario.load(path)
    assert back == sc
    # floats with all 17 digits survive (users are drawn uniformly, so they are not short decimals)
    assert back.users.tobytes() == sc.users.tobytes()
    assert back.snr_db == 17.123456789
    np.testing.assert_array_equal(back.expected_rate_map(), sc.expected_rate_map())


def test_random_determinism():
    a = Scenario.random(seed=3)
    assert Scenario.random(seed=3) == a
    assert Scenario.random(seed=4) != a
    assert a.users.shape == (4, 2) and a.obstacles.shape == (4, 5)


def _flood(free, start):
    """Connected free cells from `start` (independent of scenario.flight_distances: a set-based flood fill)."""
    seen, todo = {start}, deque([start])
    while todo:
        x, y = todo.pop()
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if 0 <= nx < free.shape[0] and 0 <= ny < free.shape[1] and free[nx, ny] and (nx, ny) not in seen:
                seen.add((nx, ny))
                todo.append((nx, ny))
    return seen


@pytest.mark.parametrize("seed", range(8))
def test_random_scenarios_are_sound(seed):
    sc = Scenario.random(width=20, height=16, n_users=4, n_obstacles=6, seed=seed, n_uavs=3)
    free = sc.free_mask
    # all free cells connected
    reach = _flood(free, tuple(sc.landing[0]))
    assert len(reach) == free.sum()
    # users on the ground of the map, outside every obstacle footprint
    for ux, uy in sc.users:
        assert 0 <= ux <= sc.width and 0 <= uy <= sc.height
        for x0, y0, x1, y1, _ in sc.obstacles:
            assert not (x0 < ux < x1 and y0 < uy < y1)
    # obstacles as tall as the altitude, whole cells, 1..5 a side
    ob = sc.obstacles
    assert (ob[:, 4] == sc.altitude).all()
    assert (ob[:, :4] == np.round(ob[:, :4])).all()
    assert ((ob[:, 2] - ob[:, 0] >= 1) & (ob[:, 2] - ob[:, 0] <= 5)).all()
    # three distinct free landing cells
    assert len({tuple(c) for c in sc.landing.tolist()}) == 3
    assert all(free[x, y] for x, y in sc.landing)
    # the flight time lets a UAV reach every free cell and come back (and is even)
    for n in range(sc.n_uavs):
        far = sc.distance_home[n][free].max()
        assert sc.flight_time >= 2 * far
    assert sc.flight_time % 2 == 0


def test_random_respects_explicit_flight_time_and_radio():
    sc = Scenario.random(width=10, height=10, n_obstacles=2, seed=1, flight_time=40, snr_db=10.0, fading=False)
    assert sc.flight_time == 40 and sc.snr_db == 10.0 and sc.fading is False


def test_with_n_uavs_rule():
    sc = Scenario.paper()
    # the rule: free cells nearest to the first landing cell by flight distance, then x, then y
    assert sc.with_n_uavs(2).landing.tolist() == [[0, 0], [0, 1]]  # (0,1) and (1,0) at 1: x decides
    assert sc.with_n_uavs(3).landing.tolist() == [[0, 0], [0, 1], [1, 0]]
    assert sc.with_n_uavs(4).landing.tolist() == [[0, 0], [0, 1], [1, 0], [0, 2]]
    assert sc.with_n_uavs(6).landing.tolist() == [[0, 0], [0, 1], [1, 0], [0, 2], [1, 1], [2, 0]]
    assert sc.with_n_uavs(1) is sc
    # fewer: the first cells are kept
    four = sc.with_n_uavs(4)
    assert four.with_n_uavs(2).landing.tolist() == [[0, 0], [0, 1]]
    # everything else is unchanged
    d2 = sc.with_n_uavs(2).to_dict()
    d1 = sc.to_dict()
    assert {k: v for k, v in d2.items() if k != "landing"} == {k: v for k, v in d1.items() if k != "landing"}
    with pytest.raises(ConfigError, match="n_uavs"):
        sc.with_n_uavs(0)


def test_with_n_uavs_skips_obstacle_cells():
    # landing next to the obstacle: the cell (9, 3) of the obstacle at distance 1 is not free
    sc = Scenario.paper().replace(landing=np.array([[8, 3]]))
    five = sc.with_n_uavs(5).landing.tolist()
    # at distance 1 from (8, 3): (7, 3), (8, 2), (8, 4) ((9, 3) is inside the obstacle);
    # then distance 2 in x, y order: (6, 3), (7, 2), (7, 4), ...
    assert five == [[8, 3], [7, 3], [8, 2], [8, 4], [6, 3]]


def test_free_mask_and_distance_home():
    sc = Scenario.paper()
    free = sc.free_mask
    assert free.shape == (15, 15) and free.sum() == 225 - 8
    for x in (9, 10):
        for y in (3, 4, 5, 6):
            assert not free[x, y]
    assert free[8, 3] and free[11, 3] and free[9, 2] and free[9, 7]
    d = sc.distance_home
    assert d.shape == (1, 15, 15)
    # from (0, 0) every free cell has a monotone staircase path around the obstacle: Manhattan distance
    assert d[0, 0, 0] == 0 and d[0, 14, 14] == 28 and d[0, 10, 7] == 17 and d[0, 11, 5] == 16
    assert (d[0][~free] == UNREACHABLE).all()
    # a landing cell right of the obstacle: the cell (8, 5) just behind it is 4 apart in x but the
    # flight must go round: up 2 to y = 7, left 4, down 2 -> 8 (below: down 3, left 4, up 3 -> 10)
    right = sc.replace(landing=np.array([[12, 5]]))
    assert right.distance_home[0, 8, 5] == 8
    # (8, 4): over the top 2 + 4 + 3 = 9, underneath 3 + 4 + 2 = 9
    assert right.distance_home[0, 8, 4] == 9
    assert right.distance_home[0, 12, 5] == 0


def test_expected_rate_map_monotonic_in_distance():
    sc = Scenario.paper()
    er = sc.expected_rate_map()
    assert er.shape == (2, 15, 15) and np.isfinite(er).all() and (er > 0).all()
    dist = sc.distance_map()
    shadow = sc.shadow_map()
    for k in range(2):
        clear = ~shadow[k]
        d, r = dist[k][clear], er[k][clear]
        order = np.argsort(d, kind="stable")
        d, r = d[order], r[order]
        closer = d[1:] > d[:-1] + 1e-12
        assert (r[1:][closer] < r[:-1][closer]).all()  # farther -> strictly lower expected rate
        same = ~closer
        np.testing.assert_allclose(r[1:][same], r[:-1][same], rtol=1e-12)
        # a shadowed cell earns less than any clear cell at the same or a larger distance
        sh = shadow[k] & sc.free_mask
        assert er[k][sh].max() < r[d >= dist[k][sh].min()].min()
    # the map is a copy: changing it changes nothing in the scenario
    er[:] = 0
    assert (sc.expected_rate_map() > 0).all()
