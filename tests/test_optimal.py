"""The exact optimum (optimal.plan_flight / optimal_single) against brute-force enumeration of every
action sequence on tiny grids, and against the world's own accounting of the flight it returns."""

import itertools

import numpy as np
import pytest

from uavbs_marl import Scenario
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.envs.world import DX, DY
from uavbs_marl.references.baselines import optimal_policy
from uavbs_marl.references.optimal import optimal_single, plan_flight


def brute_force(free, home, start, cell_reward, stays=False):
    """Every sequence of T moves that ends on `home`, in lexicographic order: returns (best value, first best
    sequence, best value per first action) with value = total reward / T. stays=False: every move must land
    on a free cell (the paper's flights); True: the env's rules, where a blocked move leaves the UAV in place
    (a boundary hit) and a UAV on its landing cell with one move left is held there."""
    T, W, H = cell_reward.shape
    best, best_seq = -np.inf, None
    per_first = np.full(4, -np.inf)
    for seq in itertools.product(range(4), repeat=T):
        x, y = start
        total = 0.0
        ok = True
        for t, a in enumerate(seq):
            nx, ny = x + int(DX[a]), y + int(DY[a])
            if not (0 <= nx < W and 0 <= ny < H and free[nx, ny]):
                if not stays:
                    ok = False
                    break
                nx, ny = x, y
            if stays and t == T - 1 and (x, y) == tuple(home):
                nx, ny = x, y
            x, y = nx, ny
            total += cell_reward[t, x, y]
        if not ok or (x, y) != tuple(home):
            continue
        if total > best:
            best, best_seq = total, seq
        per_first[seq[0]] = max(per_first[seq[0]], total)
    return best / T, best_seq, per_first / T


def tiny(**kw):
    base = dict(width=3, height=3, flight_time=6, users=[[2.6, 2.4], [0.3, 2.9]], obstacles=np.zeros((0, 5)),
                altitude=2.0, snr_db=10.0, name="tiny")
    base.update(kw)
    return Scenario(**base)


@pytest.mark.parametrize("obstacles", [np.zeros((0, 5)), [[1.0, 1.0, 2.0, 2.0, 20.0]], [[0.0, 1.0, 2.0, 2.0, 20.0]]],
                         ids=["open", "centre-blocked", "wall"])
def test_optimal_single_matches_brute_force(obstacles):
    sc = tiny(obstacles=obstacles)
    plan = optimal_single(sc, stays=False)
    R = sc.expected_rate_map().sum(axis=0)
    reward = np.broadcast_to(R, (sc.flight_time,) + R.shape)
    value, _, per_first = brute_force(sc.free_mask, sc.landing[0], tuple(sc.landing[0]), reward)
    assert plan.value == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(plan.q_start, per_first, rtol=1e-12)  # -inf where a first move is impossible
    # the returned flight is a real flight and is worth the value
    cells = plan.cells
    assert tuple(cells[0]) == tuple(cells[-1]) == tuple(sc.landing[0])
    for t, a in enumerate(plan.actions):
        assert tuple(cells[t + 1]) == (cells[t][0] + DX[a], cells[t][1] + DY[a])
        assert sc.free_mask[tuple(cells[t + 1])]
    assert np.mean([R[tuple(c)] for c in cells[1:]]) == pytest.approx(plan.value, rel=1e-12)


def test_plan_flight_time_varying_rewards_and_tie_breaking():
    """Random integer rewards per step and cell (so sums tie exactly): the plan has the brute-force
    value and is the lexicographically first best sequence (ties to up, right, down, left)."""
    rng = np.random.default_rng(5)
    free = np.ones((3, 3), dtype=bool)
    free[2, 0] = False
    home = (1, 2)
    # moves to home on this map, by hand (dist[x, y]; the blocked cell (2, 0) is never entered)
    dist = np.array([[3, 2, 1], [2, 1, 0], [99, 2, 1]])
    for trial in range(4):
        T = 6
        reward = rng.integers(0, 3, size=(T, 3, 3)).astype(float)
        start = home if trial % 2 == 0 else (0, 1)
        value, seq, _ = brute_force(free, home, start, reward)
        plan = plan_flight(free, dist, start, reward, stays=False)
        assert plan.value == pytest.approx(value, rel=1e-12)
        assert tuple(plan.actions) == seq


@pytest.mark.parametrize("obstacles", [np.zeros((0, 5)), [[1.0, 1.0, 2.0, 2.0, 20.0]], [[0.0, 1.0, 2.0, 2.0, 20.0]]],
                         ids=["open", "centre-blocked", "wall"])
def test_the_optimum_bounds_every_flight_the_env_allows(obstacles):
    """With stays (a boundary hit keeps the UAV in place, a UAV is held on its landing cell at the last
    step) the DP's optimum equals brute force over every action sequence under the env's rules, and
    its flight, flown in the world, earns it."""
    rng = np.random.default_rng(7)
    sc = tiny(obstacles=obstacles)
    for trial in range(3):
        T = 5 + trial % 2  # odd T (plan_flight takes any T): only a stay makes the parity work
        reward = rng.integers(0, 4, size=(T, 3, 3)).astype(float)
        plan = plan_flight(sc.free_mask, sc.distance_home[0], sc.landing[0], reward)
        value, _, _ = brute_force(sc.free_mask, sc.landing[0], tuple(sc.landing[0]), reward, stays=True)
        assert plan.value == pytest.approx(value, rel=1e-12)
        assert np.mean([reward[t, x, y] for t, (x, y) in enumerate(plan.cells[1:])]) == pytest.approx(plan.value)
    # on the scenario's own rates the flight, replayed with its actions, is where the world puts the UAV
    sc = tiny(obstacles=obstacles, flight_time=6)
    plan = optimal_single(sc)
    r = rollout(sc, optimal_policy(sc), n_envs=1, expected=True)
    np.testing.assert_array_equal(r.cells[0, :, 0], plan.cells)
    np.testing.assert_allclose(r.mean_sum_rate, plan.value, rtol=1e-12)


def test_hovering_on_a_boundary_cell_beside_a_user_stays_below_the_bound():
    """A policy that hovers (boundary hits) on the edge cell next to a user: the env allows it, and the
    score counts its sum rate; the reference's upper bound is at least as high, on one UAV and on three."""
    from uavbs_marl.envs.world import UP
    from uavbs_marl.references.bracket import certify

    for n_uavs in (1, 3):
        sc = Scenario(width=6, height=6, flight_time=12, users=[[0.5, 5.5], [5.5, 0.5]], obstacles=np.zeros((0, 5)),
                      altitude=2.0, snr_db=20.0, landing=[[0, 3], [1, 3], [2, 3]][:n_uavs], name="hover")
        T = sc.flight_time

        def hover(world):  # up to the top edge, bump there until it is time to fly home
            acts = np.zeros((world.n_envs, world.n_uavs), dtype=np.int64)
            t = world.t
            acts[:, :] = UP if t < T - 2 else 2  # the safety controller brings each UAV home in time
            return acts

        r = rollout(sc, hover, n_envs=1, expected=True)
        assert r.bumps.sum() > 0 and r.landed.all()
        ref = certify(sc, cache=False)
        assert r.mean_sum_rate[0] <= ref.upper + 1e-12
        assert ref.lower <= ref.upper + 1e-12


def test_plan_flight_refuses_infeasible_start():
    free = np.ones((3, 3), dtype=bool)
    dist = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    with pytest.raises(ValueError, match="no flight"):
        plan_flight(free, dist, (2, 2), np.zeros((2, 3, 3)))  # 4 moves from home, 2 moves of time


def test_world_earns_the_planned_value_on_the_paper_scenario():
    sc = Scenario.paper()
    plan = optimal_single(sc)
    assert plan.value == pytest.approx(1.39998, abs=1e-5)
    r = rollout(sc, optimal_policy(sc), n_envs=2, expected=True)
    np.testing.assert_allclose(r.mean_sum_rate, plan.value, rtol=1e-12)
    assert r.landed.all() and r.safety.sum() == 0 and r.bumps.sum() == 0
    np.testing.assert_array_equal(r.cells[0, :, 0], plan.cells)
    # no first move does better than the chosen one (q_start is the optimum after each first move)
    assert plan.q_start.max() == pytest.approx(plan.value, rel=1e-12)
    assert plan.q_start[plan.actions[0]] == pytest.approx(plan.value, rel=1e-12)
