"""The multi-UAV references: joint DP for N = 2 against brute force and the world; best response."""

import itertools

import numpy as np
import pytest
from helpers import tiny_3x3 as tiny

from uavbs_marl import Scenario
from uavbs_marl.envs.rollout import flight_policy, rollout
from uavbs_marl.envs.world import DX, DY
from uavbs_marl.references.bracket import certify
from uavbs_marl.references.joint import best_response, flight_value, joint_optimum_2, team_rate
from uavbs_marl.references.optimal import optimal_single


def env_flights(sc, n):
    """Every distinct flight of UAV n under the env's rules: each of the 4^T action sequences, a blocked
    move leaving the UAV in place, held on its landing cell at the last step; those that end at home."""
    T, home = sc.flight_time, tuple(sc.landing[n])
    out = {}
    for seq in itertools.product(range(4), repeat=T):
        x, y = home
        cells = [(x, y)]
        for t, a in enumerate(seq):
            nx, ny = x + DX[a], y + DY[a]
            if not (0 <= nx < sc.width and 0 <= ny < sc.height and sc.free_mask[nx, ny]) or (
                    t == T - 1 and (x, y) == home):
                nx, ny = x, y
            x, y = int(nx), int(ny)
            cells.append((x, y))
        if (x, y) == home:
            out[tuple(cells)] = np.array(cells)
    return list(out.values())


def brute_force_pair(sc, association, collisions=False):
    """Best pair of closed flights by enumerating every pair of the env's flights (collision-free ones only,
    unless collisions)."""
    flights = [env_flights(sc, n) for n in range(2)]
    home = {tuple(c) for c in sc.landing.tolist()}
    best = -np.inf
    for f0 in flights[0]:
        for f1 in flights[1]:
            if not collisions and any(tuple(a) == tuple(b) and tuple(a) not in home for a, b in zip(f0, f1)):
                continue
            best = max(best, flight_value(sc, np.stack([f0, f1], axis=1), association))
    return best


@pytest.mark.parametrize("association", ["max_snr", "all"])
def test_joint_optimum_equals_brute_force(association):
    sc = tiny(T=4)
    plan = joint_optimum_2(sc, association)
    assert plan.value == pytest.approx(brute_force_pair(sc, association), abs=1e-12)
    assert plan.value == pytest.approx(flight_value(sc, plan.cells, association), abs=1e-12)
    free_for_all = joint_optimum_2(sc, association, collisions=True)
    assert free_for_all.value == pytest.approx(brute_force_pair(sc, association, collisions=True), abs=1e-12)


@pytest.mark.parametrize("association", ["max_snr", "all"])
def test_joint_flight_replayed_in_the_world_earns_its_value(association):
    sc = Scenario.paper().with_n_uavs(2)
    plan = joint_optimum_2(sc, association)
    r = rollout(sc, flight_policy(plan.cells), association=association, expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(plan.value, rel=1e-12)
    assert r.collisions.sum() == 0 and r.safety.sum() == 0 and r.bumps.sum() == 0 and r.landed.all()


def test_team_rate_max_snr_takes_the_better_uav_per_user():
    sc = tiny()
    cells = np.array([[[0, 2], [2, 0]]])  # each UAV next to one user
    erate = sc.expected_rate_map()
    expected = erate[0, 0, 2] + erate[1, 2, 0]
    assert team_rate(sc, cells, "max_snr")[0] == pytest.approx(expected)
    assert team_rate(sc, cells, "all")[0] == pytest.approx(erate[:, 0, 2].sum() + erate[:, 2, 0].sum())


def test_best_response_is_a_lower_bound_of_the_joint_optimum_and_beats_one_uav():
    sc = Scenario.paper().with_n_uavs(2)
    joint = joint_optimum_2(sc)
    br = best_response(sc)
    single = optimal_single(sc).value
    assert single - 1e-12 <= br.value <= joint.value + 1e-12
    assert flight_value(sc, br.cells) == pytest.approx(br.value)


def test_reference_dispatch():
    assert certify(Scenario.paper(), cache=False).lower_method == "single optimum"
    assert certify(Scenario.paper().with_n_uavs(2), cache=False).lower_method == "joint dynamic programming"
    three = certify(Scenario.paper().with_n_uavs(3), cache=False)
    assert three.upper_method == "Lagrangian relaxation of the association"
    assert three.lower_method in ("iterated best response", "Lagrangian iterate polished by best response")


def test_coordination_config_needs_two_uavs():
    """clusters_n2: the joint optimum is well above the best a single UAV can do (issue 4)."""
    from pathlib import Path

    from uavbs_marl.config import load_config

    sc = load_config(Path(__file__).parent.parent / "configs" / "clusters_n2.toml").scenario
    assert certify(sc, cache=False).lower > 1.5 * optimal_single(sc).value
