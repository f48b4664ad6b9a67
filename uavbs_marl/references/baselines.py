"""Reference policies for `rollout`: random moves, a hand-made circling flight, and the exact optimum.

* `random_policy(seed)` (from `rollout`, re-exported): uniformly random moves; the safety controller
  brings the UAVs home.
* `circle_policy(scenario)`: the behaviour the paper's learned trajectory shows (Section VI), by hand:
  fly to the best cell (highest expected sum rate among cells from which the UAV can still get home
  in time) on the best of the shortest paths, circle there by alternating with its best free
  neighbour, and fly home on the best shortest path so as to land exactly at t = T.
* `optimal_policy(scenario)`: replays `optimal.optimal_single`'s flight (the exact optimum for N = 1).

Both are open-loop flights: the action at time t is the t-th move of a precomputed plan, the same in
every environment of the batch. In the world a feasible plan is never altered (no boundary hits, the
safety controller never fires, collisions do not move a UAV), so the UAVs are where the plan says.

For N > 1 UAVs every UAV plans alone, on the rates it would get serving every user by itself:
`optimal_policy` gives each its single-UAV optimum (not the joint optimum: with nearby landing cells
they fly much the same path and collide), and `circle_policy` gives each UAV its own circling pair,
UAV n taking the best cell not used by UAVs 0..n-1 (and the best free neighbour not used either), so
the circles are disjoint. Neither coordinates the association; they are baselines, not solutions.
"""

from __future__ import annotations

import numpy as np

from ..envs.rollout import Policy, random_policy
from ..envs.world import DX, DY, N_ACTIONS, World
from .optimal import optimal_single, plan_flight

__all__ = ["random_policy", "circle_policy", "optimal_policy", "circle_flights", "replay"]


def replay(plans: np.ndarray) -> Policy:
    """The open-loop policy that plays plans[n, t] (int [N, T]) for UAV n at time t."""
    plans = np.asarray(plans, dtype=np.int64)

    def act(world: World) -> np.ndarray:
        if world.n_uavs != plans.shape[0]:
            raise ValueError(f"the plans are for {plans.shape[0]} UAVs, the world has {world.n_uavs}")
        t = world.state.t
        if (t >= plans.shape[1]).any():
            raise ValueError("the episode has ended (t = flight time): there is no action to choose")
        return plans[:, t].T.copy()  # [B, N]

    return act


def optimal_policy(scenario) -> Policy:
    """Every UAV flies its exact single-UAV optimum (`optimal_single`)."""
    return replay(np.stack([optimal_single(scenario, uav=n).actions for n in range(scenario.n_uavs)]))


def circle_policy(scenario) -> Policy:
    """Shortest path to the best cell, circle there with its best neighbour, return to land at T."""
    return replay(circle_flights(scenario)[0])


def circle_flights(scenario) -> tuple[np.ndarray, np.ndarray]:
    """The flights of `circle_policy`: (actions int [N, T], cells int [N, T + 1, 2])."""
    T = scenario.flight_time
    free = scenario.free_mask
    rates = scenario.expected_rate_map().sum(axis=0)  # [W, H]: one UAV serving every user
    W, H = rates.shape
    taken: set[tuple[int, int]] = set()
    all_actions, all_cells = [], []
    for n in range(scenario.n_uavs):
        home = tuple(int(v) for v in scenario.landing[n])
        dist = scenario.distance_home[n]
        # the best cell the UAV can reach and leave again to circle (a round trip of 2d + 2 <= T moves)
        # or at least reach and return from (2d <= T)
        order = np.argsort(-rates, axis=None, kind="stable")
        best = None
        for need in (2, 0):
            for idx in order:
                c = (int(idx // H), int(idx % H))
                if free[c] and 2 * int(dist[c]) + need <= T and c not in taken:
                    best = c
                    break
            if best is not None:
                break
        if best is None:  # only the landing cell itself is left: circle from there
            best = home
        nbrs = [(best[0] + int(DX[a]), best[1] + int(DY[a])) for a in range(N_ACTIONS)]
        nbrs = [c for c in nbrs if 0 <= c[0] < W and 0 <= c[1] < H and free[c]]
        if not nbrs:
            raise ValueError(f"cell {best} has no free neighbour to circle with")
        unused = [c for c in nbrs if c not in taken] or nbrs
        partner = max(unused, key=lambda c: (rates[c], -nbrs.index(c)))
        taken.update((best, partner))

        d = int(dist[best])
        reward = np.broadcast_to(rates, (T,) + rates.shape)
        # out: the best shortest path home -> best (plan_flight towards `best` as the "landing cell")
        to_best = scenario.distances_from(best).astype(np.int64)
        actions: list[int] = []
        cells = [home]
        if d > 0:
            leg = plan_flight(free, to_best, home, np.ascontiguousarray(reward[:d]))
            actions += leg.actions.tolist()
            cells += [tuple(c) for c in leg.cells[1:].tolist()]
        # circle best <-> partner for the T - 2d moves that are not needed for the two legs
        a_there = _move(best, partner)
        a_back = _move(partner, best)
        for i in range(T - 2 * d):
            actions.append(a_there if i % 2 == 0 else a_back)
            cells.append(partner if i % 2 == 0 else best)
        if d > 0:
            leg = plan_flight(free, dist, best, np.ascontiguousarray(reward[:d]))
            actions += leg.actions.tolist()
            cells += [tuple(c) for c in leg.cells[1:].tolist()]
        all_actions.append(actions)
        all_cells.append(cells)
    return np.array(all_actions, dtype=np.int64), np.array(all_cells, dtype=np.int64)


def _move(a, b) -> int:
    for k in range(N_ACTIONS):
        if (a[0] + int(DX[k]), a[1] + int(DY[k])) == tuple(b):
            return k
    raise AssertionError(f"{a} and {b} are not neighbours")
