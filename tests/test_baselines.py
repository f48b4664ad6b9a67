"""Baseline policies: they land in time, the circling flight does what it says and beats random."""

import numpy as np
import pytest
from helpers import small_scenario as small

from uavbs_marl import Scenario
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.references.baselines import circle_flights, circle_policy, optimal_policy, random_policy
from uavbs_marl.references.optimal import optimal_single


@pytest.mark.parametrize("sc", [Scenario.paper(), small(), small(flight_time=6)], ids=["paper", "small", "short"])
def test_circle_policy_lands_in_time_and_beats_random(sc):
    r = rollout(sc, circle_policy(sc), n_envs=2, expected=True)
    assert r.landed.all() and r.safety.sum() == 0 and r.bumps.sum() == 0
    rand = rollout(sc, random_policy(1), n_envs=128, expected=True)
    assert rand.landed.all()  # the safety controller brings random flights home
    assert r.mean_sum_rate[0] > rand.mean_sum_rate.mean() + 0.1
    assert r.mean_sum_rate[0] <= optimal_single(sc).value + 1e-12


def test_circle_flight_goes_to_the_best_cell_and_circles():
    sc = small()
    _, cells = circle_flights(sc)
    cells = cells[0]
    R = sc.expected_rate_map().sum(axis=0)
    best = np.unravel_index(np.argmax(np.where(sc.free_mask, R, -np.inf)), R.shape)
    d = int(sc.distance_home[0][best])
    assert 2 * d + 2 <= sc.flight_time  # reachable with time to circle on this map
    assert tuple(cells[d]) == best  # reached on a shortest path
    middle = [tuple(c) for c in cells[d:sc.flight_time - d + 1]]
    assert set(middle[0::2]) == {best} and len(set(middle[1::2])) == 1  # alternates with one neighbour
    partner = middle[1]
    nbrs = [(best[0] + dx, best[1] + dy) for dx, dy in ((0, 1), (1, 0), (0, -1), (-1, 0))]
    nbrs = [c for c in nbrs if 0 <= c[0] < 8 and 0 <= c[1] < 8 and sc.free_mask[c]]
    assert R[partner] == max(R[c] for c in nbrs)  # the best neighbour
    assert tuple(cells[-1]) == tuple(sc.landing[0])


def test_circle_policy_on_paper_scenario_is_the_optimum():
    # The paper's optimum is itself a circle between the best cell and its best neighbour, reached
    # and left on the best shortest paths: the hand-made flight reproduces it exactly.
    sc = Scenario.paper()
    r = rollout(sc, circle_policy(sc), expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(optimal_single(sc).value, rel=1e-12)


def test_baselines_for_several_uavs():
    sc = small().with_n_uavs(3)
    for policy in (circle_policy(sc), optimal_policy(sc)):
        r = rollout(sc, policy, n_envs=2, expected=True)
        assert r.landed.all() and r.safety.sum() == 0 and r.bumps.sum() == 0
        assert r.cells.shape == (2, sc.flight_time + 1, 3, 2)
    _, cells = circle_flights(sc)
    T = sc.flight_time
    circles = [set(map(tuple, cells[n, T // 2 - 1:T // 2 + 1])) for n in range(3)]  # mid-flight pairs
    assert all(len(c) == 2 for c in circles)
    assert not (circles[0] & circles[1]) and not (circles[0] & circles[2]) and not (circles[1] & circles[2])


def test_optimal_policy_replays_the_plan_and_refuses_wrong_world():
    sc = small()
    r = rollout(sc, optimal_policy(sc), n_envs=3, expected=True)
    np.testing.assert_allclose(r.mean_sum_rate, optimal_single(sc).value, rtol=1e-12)
    with pytest.raises(ValueError, match="UAVs"):
        rollout(sc.with_n_uavs(2), optimal_policy(sc))
