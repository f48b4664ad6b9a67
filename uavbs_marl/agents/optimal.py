"""The exact optimum for one UAV: dynamic programming over (x, y, t) on the expected rates.

The value of a flight is the expected mean sum rate over its T moves, the rate of each step being
earned in the cell the move arrives in (as in the environment). A flight moves every step (no
hovering, as in the paper: a boundary hit only costs and is never optimal) and ends on the landing
cell at t = T. Among the flights with the best value, ties go to the first action in the order
up, right, down, left, so the trajectory is reproducible.

With moving users (deterministic routes) the rates depend on t and the same recursion is exact.

`best_response` is the same recursion with a per-cell, per-step reward that may depend on time
(used for the multi-UAV reference, where the other UAVs' fixed trajectories change what a cell is
worth at each step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..envs.world import DX, DY, N_ACTIONS

NEG = -np.inf


@dataclass
class Plan:
    value: float  # expected mean sum rate of the flight (bit/s/Hz)
    actions: np.ndarray  # int [T]
    cells: np.ndarray  # int [T + 1, 2], from t = 0 to t = T
    q_start: np.ndarray  # [4]: optimal expected mean sum rate after each first action (-inf: infeasible)


def plan_flight(free: np.ndarray, dist_home: np.ndarray, start, cell_reward: np.ndarray) -> Plan:
    """Best flight of T = cell_reward.shape[0] moves from `start` back home.

    free: bool [W, H]; dist_home: int [W, H] moves to the landing cell; cell_reward: [T, W, H] the
    reward earned at step t (0-based) for arriving in a cell.
    """
    T, W, H = cell_reward.shape
    # V[t, x, y]: best sum of rewards from step t to the end, being in (x, y) at time t.
    V = np.full((T + 1, W, H), NEG)
    V[T][dist_home == 0] = 0.0
    choice = np.zeros((T, W, H), dtype=np.int64)
    for t in range(T - 1, -1, -1):
        best = np.full((W, H), NEG)
        arg = np.zeros((W, H), dtype=np.int64)
        nxt = np.where(free & (dist_home <= T - t - 1), cell_reward[t] + V[t + 1], NEG)
        for a in range(N_ACTIONS):
            cand = _shifted(nxt, DX[a], DY[a])  # value of arriving at (x + dx, y + dy)
            better = cand > best
            best = np.where(better, cand, best)
            arg = np.where(better, a, arg)
        best[~free] = NEG
        V[t] = best
        choice[t] = arg
    x, y = int(start[0]), int(start[1])
    if not np.isfinite(V[0, x, y]):
        raise ValueError(f"no flight of {T} moves leads from {tuple(start)} back to the landing cell")
    cells = [(x, y)]
    actions = []
    for t in range(T):
        a = int(choice[t, x, y])
        actions.append(a)
        x, y = x + int(DX[a]), y + int(DY[a])
        cells.append((x, y))
    q = np.array([_q_start(V, free, dist_home, cell_reward, start, a) for a in range(N_ACTIONS)])
    return Plan(value=float(V[0, start[0], start[1]]) / T, actions=np.array(actions), cells=np.array(cells),
                q_start=q / T)


def _q_start(V, free, dist_home, cell_reward, start, a) -> float:
    T = cell_reward.shape[0]
    x, y = int(start[0]) + int(DX[a]), int(start[1]) + int(DY[a])
    W, H = free.shape
    if not (0 <= x < W and 0 <= y < H and free[x, y] and dist_home[x, y] <= T - 1):
        return NEG
    return float(cell_reward[0, x, y] + V[1, x, y])


def _shifted(arr: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """out[x, y] = arr[x + dx, y + dy], -inf outside the grid."""
    W, H = arr.shape
    out = np.full_like(arr, NEG)
    xs = slice(max(0, -dx), min(W, W - dx))
    ys = slice(max(0, -dy), min(H, H - dy))
    xt = slice(max(0, dx), min(W, W + dx))
    yt = slice(max(0, dy), min(H, H + dy))
    out[xs, ys] = arr[xt, yt]
    return out


def optimal_single(scenario, uav: int = 0) -> Plan:
    """The exact optimum of UAV `uav` flying alone: the best expected mean sum rate and its flight."""
    if scenario.moving:  # the rates of each step, the users where they are (Scenario.step_expected_rate_map)
        reward = scenario.step_expected_rate_map().sum(axis=1)  # [T, W, H]
    else:
        rates = scenario.expected_rate_map().sum(axis=0)  # [W, H], all users served by the one UAV
        reward = np.broadcast_to(rates, (scenario.flight_time,) + rates.shape)
    return plan_flight(scenario.free_mask, scenario.distance_home[uav], scenario.landing[uav], reward)
