"""Moving users: the walk along a route, time-varying maps, exact references against brute force."""

import itertools

import numpy as np
import pytest

from uavbs_marl import Scenario
from uavbs_marl.envs.rollout import flight_policy, rollout
from uavbs_marl.envs.scenario import walk
from uavbs_marl.envs.world import DX, DY, make_static
from uavbs_marl.references.joint import joint_optimum_2
from uavbs_marl.references.optimal import optimal_single
from uavbs_marl.validation import ConfigError


def tiny(T=4, landing=((0, 0),), **kw):
    kw = {"routes": [[[2.9, 2.8]], [[0.1, 0.1], [2.9, 0.1]]], "user_speed": 1.3, "route_end": "bounce", **kw}
    return Scenario(width=3, height=3, flight_time=T, users=np.array([[0.2, 2.8], [2.9, 0.4]]),
                    obstacles=np.array([[1.2, 1.2, 1.8, 1.8, 5.0]]), landing=np.array(landing), cell_size=10.0,
                    snr_db=40.0, name="tiny", **kw)


def closed_flights(sc, n):
    T, out = sc.flight_time, []
    for seq in itertools.product(range(4), repeat=T):
        x, y = sc.landing[n]
        cells = [(x, y)]
        for a in seq:
            x, y = x + DX[a], y + DY[a]
            cells.append((int(x), int(y)))
        if all(0 <= cx < sc.width and 0 <= cy < sc.height and sc.free_mask[cx, cy] for cx, cy in cells) \
                and cells[-1] == tuple(sc.landing[n]):
            out.append(cells)
    return out


def standing_maps(sc):
    """Step t's (expected rate, gain) [K, W, H] from a scenario with the users standing where they are at
    t + 1: computed without the moving-user code."""
    pos = sc.user_positions()
    maps = [sc.replace(users=pos[t + 1], routes=[]) for t in range(sc.flight_time)]
    return [m.expected_rate_map() for m in maps], [m.gain_map for m in maps]


def test_walk_along_a_route_loops_or_bounces():
    line = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])
    d = np.array([0.0, 1.0, 2.5, 3.0, 3.5, 5.0])
    np.testing.assert_allclose(walk(line, d, "bounce"), [[0, 0], [1, 0], [2, 0.5], [2, 1], [2, 0.5], [1, 0]])
    # loop: the closing edge from (2, 1) back to (0, 0) has length sqrt(5)
    L = 3.0 + np.sqrt(5.0)
    np.testing.assert_allclose(walk(line, np.array([L, L + 1.0, 3.0 + np.sqrt(5.0) / 2]), "loop"),
                               [[0, 0], [1, 0], [1, 0.5]], atol=1e-12)
    sc = tiny()
    assert sc.moving and sc.user_positions().shape == (5, 2, 2)
    np.testing.assert_allclose(sc.user_positions()[:, 0, 1], 2.8)  # user 0 walks along y = 2.8 and back


def test_standing_users_keep_todays_arrays():
    sc = Scenario.paper()
    assert not sc.moving and not sc.replace(user_speed=2.0).moving and not sc.replace(routes=[[], []]).moving
    st = make_static(sc)
    assert st.step_gain.size == 0 and st.step_expected_rate.size == 0 and not st.moving


def test_single_optimum_with_moving_users_equals_brute_force():
    sc = tiny(T=6)
    erate, _ = standing_maps(sc)
    best = max(np.mean([erate[t][:, x, y].sum() for t, (x, y) in enumerate(f[1:])]) for f in closed_flights(sc, 0))
    plan = optimal_single(sc)
    assert plan.value == pytest.approx(best, abs=1e-12)
    assert plan.value != pytest.approx(optimal_single(sc.replace(routes=[])).value, abs=1e-6)  # motion matters
    r = rollout(sc, flight_policy(plan.cells[:, None]), expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(plan.value, rel=1e-12)


def test_joint_optimum_with_moving_users_equals_brute_force():
    sc = tiny(T=4, landing=((0, 0), (1, 0)))
    erate, gain = standing_maps(sc)

    def value(f0, f1):
        total = 0.0
        for t, (a, b) in enumerate(zip(f0[1:], f1[1:])):
            for k in range(sc.n_users):
                total += erate[t][k][a] if gain[t][k][a] >= gain[t][k][b] else erate[t][k][b]
        return total / sc.flight_time

    home = {tuple(c) for c in sc.landing.tolist()}
    best = max(value(f0, f1) for f0 in closed_flights(sc, 0) for f1 in closed_flights(sc, 1)
               if not any(a == b and a not in home for a, b in zip(f0, f1)))
    plan = joint_optimum_2(sc)
    assert plan.value == pytest.approx(best, abs=1e-12)
    r = rollout(sc, flight_policy(plan.cells), expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(plan.value, rel=1e-12) and r.collisions.sum() == 0


@pytest.mark.parametrize("changes, field", [
    (dict(routes=[[[5.0, 2.0]]]), "scenario.routes"),
    (dict(routes=[[[5.0, 2.0]], [[16.0, 5.0]]]), "scenario.routes[1][0]"),
    (dict(routes=[[[5.0, 2.0]], [[10.0, 5.0]]]), "scenario.routes[1][0]"),
    (dict(routes=[[[5.0, 2.0]], [[8.0, 5.0]]]), "scenario.routes[1]"),  # the walk crosses the obstacle
    (dict(routes=[[[5.0, 2.0]], "x"]), "scenario.routes[1]"),
    (dict(routes=5), "scenario.routes"),
    (dict(user_speed=-0.5), "scenario.user_speed"),
    (dict(route_end="wrap"), "scenario.route_end"),
    (dict(routes=[[[5.0, 2.0]], []], user_speed=1.0, links="shared"), "scenario.links"),
])
def test_route_options_are_validated(changes, field):
    with pytest.raises(ConfigError) as err:
        Scenario.paper().replace(**changes)
    assert err.value.field == field and err.value.allowed
