"""The exact optimum for one UAV: dynamic programming over (x, y, t) on the expected rates.

The value of a flight is the expected mean sum rate over its T moves, the rate of each step being
earned in the cell the move arrives in (as in the environment). A flight ends on the landing cell at
t = T. Among the flights with the best value, ties go to the first action in the order up, right,
down, left, then staying, so the trajectory is reproducible.

**What a flight may do: every flight the env allows.** The score counts the sum rate, not the
penalties, so the DP must allow what the env lets a UAV do at a penalty. A move off the grid or into
an obstacle leaves the UAV in place (a boundary hit): a UAV on a cell with a blocked neighbour can
stay (`stay_mask`). On its landing cell with one move left a UAV is held there (early landing),
whatever it chooses. A safety override is a move along a shortest path home, which the DP has
anyway. With `scenario.hover` the stay action makes a stay possible on every free cell, and the DP
allows it there (`stay_mask`). So no flight of the env, scored by its sum rate, can beat this optimum.
The paper's UAV never hovers: on the shipped maps a stay never pays (ties go to moving), and the optimal flights have no
boundary hit (`tests/test_optimal.py` checks both).

With moving users (deterministic routes) the rates depend on t and the same recursion is exact.

`plan_flight` is the recursion with a per-cell, per-step reward that may depend on time (used by the
multi-UAV references, where the other UAVs' flights or the multipliers of the Lagrangian bound
change what a cell is worth at each step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .._numba_cache import readonly
from ..envs.world import DX, DY, N_ACTIONS, STAY, flight_actions

NEG = -np.inf


@dataclass
class Plan:
    value: float  # expected mean sum rate of the flight (bit/s/Hz)
    actions: np.ndarray  # int [T]: the env's action of each step (a stay is a move into the blocked side)
    cells: np.ndarray  # int [T + 1, 2], from t = 0 to t = T
    q_start: np.ndarray  # [n_actions]: optimal expected mean sum rate after each first action (-inf: infeasible)


def stay_mask(free: np.ndarray, hover: bool = False) -> np.ndarray:
    """bool [W, H]: the free cells where some move is blocked (grid edge or obstacle), so that the env
    leaves a UAV choosing it in place; with `hover` (scenario.hover, the stay action) every free cell."""
    if hover:
        return np.array(free, dtype=np.bool_)
    W, H = free.shape
    blocked = np.zeros((W, H), dtype=np.bool_)
    for a in range(N_ACTIONS):
        dx, dy = int(DX[a]), int(DY[a])
        nxt = np.zeros((W, H), dtype=np.bool_)  # free neighbour in direction a
        xs, ys = slice(max(0, -dx), min(W, W - dx)), slice(max(0, -dy), min(H, H - dy))
        xt, yt = slice(max(0, dx), min(W, W + dx)), slice(max(0, dy), min(H, H + dy))
        nxt[xs, ys] = free[xt, yt]
        blocked |= ~nxt
    return blocked & free


@njit(cache=True)
def single_dp(reward, free, dist, stay):
    """V [T + 1, W, H] (best sum of rewards from step t on, in (x, y) at time t; -inf: cannot get home)
    and choice int8 [T, W, H] (0..3 a move, 4 stay) for rewards reward [T, W, H] earned on arrival."""
    T, W, H = reward.shape
    V = np.full((T + 1, W, H), -np.inf)
    choice = np.zeros((T, W, H), dtype=np.int8)
    for x in range(W):
        for y in range(H):
            if dist[x, y] == 0:
                V[T, x, y] = 0.0
    for t in range(T - 1, -1, -1):
        rem = T - t - 1  # moves left after this one
        for x in range(W):
            for y in range(H):
                if not free[x, y] or dist[x, y] > rem + 1:
                    continue
                best = -np.inf
                arg = 0
                for a in range(4):
                    nx = x + DX[a]
                    ny = y + DY[a]
                    if 0 <= nx < W and 0 <= ny < H and free[nx, ny] and dist[nx, ny] <= rem:
                        c = reward[t, nx, ny] + V[t + 1, nx, ny]
                        if c > best:
                            best = c
                            arg = a
                # a boundary hit leaves the UAV in place; on the landing cell with no move left it is held
                if (stay[x, y] or (dist[x, y] == 0 and rem == 0)) and dist[x, y] <= rem:
                    c = reward[t, x, y] + V[t + 1, x, y]
                    if c > best:
                        best = c
                        arg = 4
                V[t, x, y] = best
                choice[t, x, y] = arg
    return V, choice


@njit(cache=True)
def single_path(choice, start_x, start_y):
    """The cells [T + 1, 2] of the flight that follows `choice` from (start_x, start_y)."""
    T = choice.shape[0]
    cells = np.empty((T + 1, 2), dtype=np.int64)
    x, y = start_x, start_y
    cells[0, 0], cells[0, 1] = x, y
    for t in range(T):
        a = choice[t, x, y]
        if a < 4:
            x += DX[a]
            y += DY[a]
        cells[t + 1, 0], cells[t + 1, 1] = x, y
    return cells


def plan_flight(free: np.ndarray, dist_home: np.ndarray, start, cell_reward: np.ndarray,
                stays: bool = True, hover: bool = False) -> Plan:
    """Best flight of T = cell_reward.shape[0] moves from `start` back home.

    free: bool [W, H]; dist_home: int [W, H] moves to the landing cell; cell_reward: [T, W, H] the
    reward earned at step t (0-based) for arriving in a cell (-inf: never arrive there). stays: allow
    staying in place where the env allows it (module docstring); False: every step a move (the paper).
    hover: the stay action exists (scenario.hover): a stay is possible on every free cell, flown as STAY, and
    q_start has a fifth entry, the value after a first hover.
    """
    T = cell_reward.shape[0]
    stay = stay_mask(free, hover) if stays else np.zeros(free.shape, dtype=np.bool_)
    V, choice = single_dp(readonly(cell_reward, np.float64), readonly(free, np.bool_),
                          readonly(dist_home, np.int64), readonly(stay, np.bool_))
    x, y = int(start[0]), int(start[1])
    if not np.isfinite(V[0, x, y]):
        raise ValueError(f"no flight of {T} moves leads from {tuple(start)} back to the landing cell")
    cells = single_path(choice, x, y)
    q = np.array([_q_start(V, free, dist_home, cell_reward, start, a) for a in range(N_ACTIONS + bool(hover))])
    return Plan(value=float(V[0, x, y]) / T, actions=flight_actions(free, cells, hover), cells=cells, q_start=q / T)


def _q_start(V, free, dist_home, cell_reward, start, a) -> float:
    T = cell_reward.shape[0]
    x, y = int(start[0]) + int(DX[a]), int(start[1]) + int(DY[a])
    W, H = free.shape
    if not (0 <= x < W and 0 <= y < H and free[x, y] and dist_home[x, y] <= T - 1):
        return NEG
    return float(cell_reward[0, x, y] + V[1, x, y])


@njit(cache=True)
def battery_dp(reward, free, dist, stay, e_move, e_hover, budget, lam=0.0):
    """The single DP with a battery: V [T + 1, W, H, T + 1] over (t, x, y, s), s the steps in place so far (hovers
    and boundary hits), and choice int8 [T, W, H, T + 1] (0..3 a move, 4 a step in place, 5 held landed on the
    landing cell at the last step). A flight of T steps with s steps in place spends (T - s) e_move + s e_hover,
    or one e_move less when it ends held (which costs nothing): its energy is a function of s and of that last
    step, so s is the state the budget needs. Ties go to the moves in action order, then the stay, then the hold.
    lam: each step's reward less lam times its energy (Dinkelbach's parametric problem, `references.efficiency`;
    0: the sum rate)."""
    T, W, H = reward.shape
    S = T + 1
    V = np.full((T + 1, W, H, S), -np.inf)
    choice = np.zeros((T, W, H, S), dtype=np.int8)
    for x in range(W):
        for y in range(H):
            if dist[x, y] == 0:
                for s in range(S):
                    if (T - s) * e_move + s * e_hover <= budget:
                        V[T, x, y, s] = 0.0
    for t in range(T - 1, -1, -1):
        rem = T - t - 1
        for x in range(W):
            for y in range(H):
                if not free[x, y] or dist[x, y] > rem + 1:
                    continue
                for s in range(t + 1):
                    best = -np.inf
                    arg = 0
                    for a in range(4):
                        nx = x + DX[a]
                        ny = y + DY[a]
                        if 0 <= nx < W and 0 <= ny < H and free[nx, ny] and dist[nx, ny] <= rem:
                            c = reward[t, nx, ny] - lam * e_move + V[t + 1, nx, ny, s]
                            if c > best:
                                best = c
                                arg = a
                    if stay[x, y] and dist[x, y] <= rem and s + 1 < S:
                        c = reward[t, x, y] - lam * e_hover + V[t + 1, x, y, s + 1]
                        if c > best:
                            best = c
                            arg = 4
                    if dist[x, y] == 0 and rem == 0 and (T - 1 - s) * e_move + s * e_hover <= budget:
                        c = reward[t, x, y]
                        if c > best:
                            best = c
                            arg = 5
                    V[t, x, y, s] = best
                    choice[t, x, y, s] = arg
    return V, choice


def plan_battery(scenario, reward: np.ndarray, uav: int = 0, lam: float = 0.0) -> Plan:
    """The best flight of UAV `uav` alone under the battery ([energy] budget_j; `battery_dp`; none where it is 0),
    for rewards [T, W, H] earned on arrival, less lam times each step's energy (value: the mean of that)."""
    energy = scenario.energy
    free = np.ascontiguousarray(scenario.free_mask, dtype=np.bool_)
    dist = np.ascontiguousarray(scenario.distance_home[uav], dtype=np.int64)
    e_move, e_hover = energy.step_energies(scenario.cell_size)
    stay = stay_mask(free, scenario.hover)
    budget = energy.budget_with_slack if scenario.battery else np.inf
    V, choice = battery_dp(readonly(reward, np.float64), free, dist, stay, e_move, e_hover, budget, float(lam))
    T = reward.shape[0]
    x, y = (int(v) for v in scenario.landing[uav])
    if not np.isfinite(V[0, x, y, 0]):
        raise ValueError(f"no flight of {T} steps within the battery leads from {(x, y)} back to the landing cell")
    cells = [(x, y)]
    actions = []
    s = 0
    W, H = free.shape
    for t in range(T):
        a = int(choice[t, x, y, s])
        if a < 4:
            x, y = x + int(DX[a]), y + int(DY[a])
        elif a == 4:
            s += 1
            if scenario.hover:
                a = STAY
            else:  # a boundary hit: the first blocked move
                a = next(k for k in range(N_ACTIONS) if not (0 <= x + DX[k] < W and 0 <= y + DY[k] < H
                                                           and free[x + DX[k], y + DY[k]]))
        else:  # held landed: any move to a free neighbour holds it
            a = next(k for k in range(N_ACTIONS) if 0 <= x + DX[k] < W and 0 <= y + DY[k] < H
                     and free[x + DX[k], y + DY[k]])
        actions.append(a)
        cells.append((x, y))
    sx, sy = (int(v) for v in scenario.landing[uav])
    q = np.full(N_ACTIONS + bool(scenario.hover), NEG)
    for a in range(len(q)):
        nx, ny = sx + int(DX[a]), sy + int(DY[a])
        if 0 <= nx < W and 0 <= ny < H and free[nx, ny] and dist[nx, ny] <= T - 1:
            q[a] = reward[0, nx, ny] - lam * (e_hover if a == STAY else e_move) + V[1, nx, ny, 1 if a == STAY else 0]
    return Plan(value=float(V[0, sx, sy, 0]) / T, actions=np.array(actions, dtype=np.int64),
                cells=np.array(cells, dtype=np.int64), q_start=q / T)


def step_rates(scenario) -> np.ndarray:
    """float [T, K, W, H]: each user's expected rate from each cell at each step (users where they are)."""
    if scenario.moving:
        return scenario.step_expected_rate_map()
    rates = scenario.expected_rate_map()
    return np.broadcast_to(rates, (scenario.flight_time,) + rates.shape)


def optimal_single(scenario, uav: int = 0, stays: bool = True) -> Plan:
    """The exact optimum of UAV `uav` flying alone: the best expected mean sum rate and its flight."""
    reward = np.ascontiguousarray(step_rates(scenario).sum(axis=1))  # [T, W, H], all users served by the one UAV
    if scenario.battery:
        return plan_battery(scenario, reward, uav)
    return plan_flight(scenario.free_mask, scenario.distance_home[uav], scenario.landing[uav], reward, stays,
                       scenario.hover)
