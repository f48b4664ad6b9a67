"""Reference points for several UAVs: the exact joint optimum for N = 2 and iterated best response.

Both work on expected rates, so a flight's value is its expected mean sum rate, the figure learners
are scored by. The team's sum rate at a step depends on where all UAVs are:

* association "max_snr": user k gets the expected rate of the UAV with the largest large-scale gain
  (ties to the lower index), as in the world's step;
* association "all": every UAV serves every user, so the sum splits into one term per UAV and the
  joint optimum is each UAV's own optimum.

* links "shared" (association max_snr): the interference of the other transmitting UAVs makes a
  user's rate depend on every UAV's cell; the team's expected sum rate is evaluated by the world's
  own compiled rules (`envs.world.score_cells` and `pair_sum_rates`, from the exact expected-rate
  tables of `envs.channel.interference_tables`), so a flight's value here is what a rollout with
  expected rates scores.

The flights found avoid collisions (two UAVs in one cell that is nobody's landing cell), which the
world penalises. The env allows them all the same (and stays in place, by a boundary hit), so the
upper bounds (`joint_optimum_2(collisions=True)`, `bound`) include every flight the env allows; see
`bracket` for how lower and upper are put together.

`joint_optimum_2`: dynamic programming over (cell of UAV 0, cell of UAV 1, t): with W x H = 225 and
T = 50 about 2.5 million states, 25 joint moves each (4 moves or a stay), vectorised over all cell
pairs at once. `joint_dp_2` is that DP with its tables: the best joint move (or every tied one) from
every joint state, which `experts.JointExpert` flies closed-loop.
`best_response`: starting from each UAV's single optimum, each UAV in turn replans its exact best
flight given the others' flights (`optimal.plan_flight` with a time-dependent cell reward), until no
UAV improves: a strong centralised baseline, a lower bound of the joint optimum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..envs.world import (
    DX,
    DY,
    N_ACTIONS,
    State,
    check_links,
    landing_mask,
    make_out,
    make_static,
    pair_sum_rates,
    score_cells,
)
from ..validation import ConfigError
from .optimal import NEG, optimal_single, plan_flight, stay_mask, step_rates


@dataclass
class JointPlan:
    value: float  # expected mean sum rate of the team's flights
    cells: np.ndarray  # int [T + 1, N, 2]
    method: str  # "single optimum", "joint dynamic programming", "iterated best response"


def _expected_world(scenario, association: str, n_uavs: int | None = None):
    """Static (expected rates) and a one-environment scratch State and Out for `n_uavs` UAVs."""
    sc = scenario.expected
    static = make_static(sc, association, "team")
    n = sc.n_uavs if n_uavs is None else n_uavs
    state = State(pos=np.zeros((1, n, 2), dtype=np.int64), t=np.zeros(1, dtype=np.int64),
                  rng=np.zeros(1, dtype=np.uint64), map=np.zeros(1, dtype=np.int64), used=np.zeros((1, n)))
    return static, state, make_out(sc, 1, n_uavs=n)


def _scored(scenario, cells: np.ndarray, association: str) -> np.ndarray:
    """The world's expected sum rate for each row of UAV cells [S, N', 2] (N' <= N UAVs flying)."""
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    static, state, out = _expected_world(scenario, association, cells.shape[1])
    sum_rate = np.empty(cells.shape[0])
    score_cells(cells, state, static, out, sum_rate)
    return sum_rate


def pair_rate_map(scenario, association: str = "max_snr", step: int | None = None) -> np.ndarray:
    """[W, H, W, H]: the team's expected sum rate with UAV 0 in (x0, y0) and UAV 1 in (x1, y1) (at
    step `step`, 0-based, when users move)."""
    if scenario.links == "shared":
        static, state, out = _expected_world(scenario, association, 2)
        pair = np.empty((scenario.width, scenario.height) * 2)
        pair_sum_rates(state, static, out, pair)
        return pair
    erate, gain = _maps(scenario, step)
    r0 = erate[:, :, :, None, None]
    r1 = erate[:, None, None, :, :]
    if association == "all":
        return (r0 + r1).sum(axis=0)
    first = gain[:, :, :, None, None] >= gain[:, None, None, :, :]
    return np.where(first, r0, r1).sum(axis=0)


def _maps(scenario, step: int | None):
    """(expected rate, gain), each [K, W, H]: of step `step` with moving users, else the static maps."""
    if scenario.moving:
        if step is None:
            raise ValueError("with moving users the rates depend on the step: give it")
        return scenario.step_expected_rate_map()[step], scenario.step_gain_map()[step]
    return scenario.expected_rate_map(), scenario.gain_map


def team_rate(scenario, cells: np.ndarray, association: str = "max_snr") -> np.ndarray:
    """Expected sum rate at each step for UAV cells [S, N, 2] (S steps; with moving users row s is
    step s, so S = T for a flight's cells[1:]): float [S]."""
    if scenario.links == "shared":
        return _scored(scenario, cells, association)
    if scenario.moving:
        return np.concatenate([_team_rate(*_maps(scenario, s), cells[s:s + 1], association) for s in range(len(cells))])
    return _team_rate(scenario.expected_rate_map(), scenario.gain_map, cells, association)


def _team_rate(erate, gain, cells, association):
    xs, ys = cells[..., 0], cells[..., 1]  # [S, N]
    r = erate[:, xs, ys]  # [K, S, N]
    if association == "all":
        return r.sum(axis=(0, 2))
    best = np.argmax(gain[:, xs, ys], axis=2)  # first maximum: ties to the lower index
    return np.take_along_axis(r, best[..., None], axis=2)[..., 0].sum(axis=0)


def flight_value(scenario, cells: np.ndarray, association: str = "max_snr") -> float:
    """Expected mean sum rate of a team flight [T + 1, N, 2] (rates earned on arrival, t = 1..T)."""
    return float(team_rate(scenario, cells[1:], association).mean())


# The joint DP's moves of one UAV, by index: the env's four moves, then index N_ACTIONS, staying in place.
JOINT_MOVES = [(int(DX[a]), int(DY[a])) for a in range(N_ACTIONS)] + [(0, 0)]
# Two joint moves tie when their values differ by at most this share of the best (sums of T rates in
# another order differ in their last bits).
TIE_TOLERANCE = 1e-9


def joint_optimum_2(scenario, association: str = "max_snr", collisions: bool = False, stays: bool = True) -> JointPlan:
    """Exact best pair of flights for two UAVs (dynamic programming over both cells and time, `joint_dp_2`).

    collisions: allow the two UAVs in one cell (off the landing cells), as the env does at a penalty:
    the value is then the best of every flight pair the env allows (an upper bound of the collision-free
    optimum). stays: allow staying in place where the env does (`optimal.stay_mask`: with scenario.hover
    everywhere)."""
    V, choices = joint_dp_2(scenario, association, collisions, stays)
    (x0, y0), (x1, y1) = scenario.landing.tolist()
    if not np.isfinite(V[x0, y0, x1, y1]):
        raise ValueError("no pair of collision-free flights returns both UAVs in time")
    moves = JOINT_MOVES
    cells = [[(x0, y0), (x1, y1)]]
    for t in range(scenario.flight_time):
        a0, a1 = divmod(int(choices[t, x0, y0, x1, y1]), len(moves))
        x0, y0, x1, y1 = x0 + moves[a0][0], y0 + moves[a0][1], x1 + moves[a1][0], y1 + moves[a1][1]
        cells.append([(int(x0), int(y0)), (int(x1), int(y1))])
    cells = np.array(cells)
    return JointPlan(float(V[tuple(scenario.landing.ravel())]) / scenario.flight_time, cells,
                     "joint dynamic programming")


def joint_dp_2(scenario, association: str = "max_snr", collisions: bool = False, stays: bool = True,
               ties: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The joint DP of two UAVs over (cell of UAV 0, cell of UAV 1, t): (V, table).

    V [W, H, W, H]: the best sum of the team's expected sum rates from t = 0 on, both UAVs home at T, from
    every joint cell (-inf: no such flight pair). table [T, W, H, W, H]: from every joint state at step t,
    int8 5 a0 + a1, the best joint move (a move 0..3 of `JOINT_MOVES`, or 4 a stay), the first best in
    that order; with `ties`, uint32 bitmasks of every joint move within `TIE_TOLERANCE` of the best (bit
    5 a0 + a1; 0 where no flight pair gets home). collisions and stays as in `joint_optimum_2`."""
    if scenario.n_uavs != 2:
        raise ValueError(f"joint_optimum_2 needs a scenario with 2 UAVs, got {scenario.n_uavs}")
    if scenario.battery:
        raise ConfigError("energy.budget_j", scenario.energy.budget_j, "must be 0 (no battery) for the joint DP of "
                          "two UAVs (not taken yet; N = 1: the battery DP)")
    W, H, T = scenario.width, scenario.height, scenario.flight_time
    free = scenario.free_mask
    dist = scenario.distance_home
    check_links(scenario, association)
    # team reward of the cell pair (c0, c1): [W, H, W, H] (per step, below, when users move)
    pair = None if scenario.moving else pair_rate_map(scenario, association)
    home = landing_mask(scenario)
    same = np.zeros((W, H, W, H), dtype=bool)
    idx = np.arange(W)[:, None], np.arange(H)[None, :]
    if not collisions:
        same[idx[0], idx[1], idx[0], idx[1]] = ~home
    allowed_cell = free[:, :, None, None] & free[None, None, :, :] & ~same
    stay = stay_mask(free, scenario.hover) if stays else np.zeros((W, H), dtype=bool)
    V = np.where((dist[0][:, :, None, None] == 0) & (dist[1][None, None, :, :] == 0), 0.0, NEG)
    table = np.zeros((T, W, H, W, H), dtype=np.uint32 if ties else np.int8)
    moves = JOINT_MOVES
    for t in range(T - 1, -1, -1):
        rem = T - t - 1
        if scenario.moving:  # the users where they are at the end of step t
            pair = pair_rate_map(scenario, association, t)
        ok = allowed_cell & (dist[0][:, :, None, None] <= rem) & (dist[1][None, None, :, :] <= rem)
        nxt = np.where(ok, pair + V, NEG)  # value of arriving in (c0, c1) at t + 1
        # where each UAV may stay at this step: a blocked neighbour, or held on its landing cell at the end
        can_stay = [stay | ((dist[n] == 0) & (rem == 0)) for n in range(2)]
        best = np.full((W, H, W, H), NEG)
        arg = np.zeros((W, H, W, H), dtype=np.int8)
        candidates = []
        for a0, (dx0, dy0) in enumerate(moves):
            s0 = _shift(nxt, dx0, dy0, axes=(0, 1))
            if a0 == N_ACTIONS:
                s0 = np.where(can_stay[0][:, :, None, None], s0, NEG)
            for a1, (dx1, dy1) in enumerate(moves):
                cand = _shift(s0, dx1, dy1, axes=(2, 3))
                if a1 == N_ACTIONS:
                    cand = np.where(can_stay[1][None, None, :, :], cand, NEG)
                better = cand > best
                best = np.where(better, cand, best)
                arg = np.where(better, len(moves) * a0 + a1, arg)
                if ties:
                    candidates.append(cand)
        V = best
        if ties:
            near = best - TIE_TOLERANCE * np.maximum(1.0, np.abs(best))
            for j, cand in enumerate(candidates):
                table[t] |= ((cand >= near) & np.isfinite(best)).astype(np.uint32) << np.uint32(j)
        else:
            table[t] = arg
    return V, table


def _shift(arr: np.ndarray, dx: int, dy: int, axes: tuple[int, int]) -> np.ndarray:
    """out[..x.., ..y..] = arr[..x + dx.., ..y + dy..] along the two axes, -inf outside."""
    out = np.full_like(arr, NEG)
    src = [slice(None)] * arr.ndim
    dst = [slice(None)] * arr.ndim
    for ax, d in zip(axes, (dx, dy)):
        n = arr.shape[ax]
        dst[ax] = slice(max(0, -d), min(n, n - d))
        src[ax] = slice(max(0, d), min(n, n + d))
    out[tuple(dst)] = arr[tuple(src)]
    return out


def best_response(scenario, association: str = "max_snr", max_rounds: int = 50, start: np.ndarray | None = None,
                  ) -> JointPlan:
    """Iterated best response, until no UAV improves the team's value: from `start` (flights [T + 1, N, 2],
    which may collide) or from the UAVs' single optima. Each UAV in turn replans its exact best flight
    given the others' (`optimal.plan_flight` with a time-dependent cell reward); a lower bound of the
    joint optimum, its flights collision-free."""
    check_links(scenario, association)
    N = scenario.n_uavs
    if start is None:
        cells = _separate(scenario, np.stack([optimal_single(scenario, n).cells for n in range(N)], axis=1), association)
    else:  # flights of the Lagrangian bound's iterates: the UAVs that collide replan, the others keep theirs
        cells = _separate(scenario, np.asarray(start, dtype=np.int64), association, only_colliding=True)
    value = flight_value(scenario, cells, association)
    for _ in range(max_rounds):
        improved = False
        for n in range(N):
            reward = cell_reward_given_others(scenario, cells, n, association)  # [T, W, H]
            plan = plan_flight(scenario.free_mask, scenario.distance_home[n], scenario.landing[n], reward,
                               hover=scenario.hover)
            trial = cells.copy()
            trial[:, n] = plan.cells
            v = flight_value(scenario, trial, association)
            if v > value + 1e-12:
                cells, value, improved = trial, v, True
        if not improved:
            break
    return JointPlan(value, cells, "iterated best response")


def collides(scenario, cells: np.ndarray) -> bool:
    """Whether two UAVs of flights [T + 1, N, 2] share a cell that is nobody's landing cell."""
    home = landing_mask(scenario)
    N = cells.shape[1]
    for n in range(N):
        for m in range(n + 1, N):
            same = (cells[:, n] == cells[:, m]).all(axis=1)
            if (same & ~home[cells[:, n, 0], cells[:, n, 1]]).any():
                return True
    return False


def _separate(scenario, cells, association, only_colliding=False):
    """Flights that may share cells: replan UAVs one after another around the earlier ones (only those
    whose flight meets an earlier one's, with only_colliding)."""
    N = scenario.n_uavs
    for n in range(1, N):
        if only_colliding and not collides(scenario, cells[:, : n + 1]):
            continue
        reward = cell_reward_given_others(scenario, cells, n, association, others=range(n))
        plan = plan_flight(scenario.free_mask, scenario.distance_home[n], scenario.landing[n], reward,
                           hover=scenario.hover)
        cells = cells.copy()
        cells[:, n] = plan.cells
    return cells


@njit(cache=True)
def _orthogonal_reward(rates, others, home, serve_all, out):
    """out[t, x, y] = the team's expected sum rate at step t with one UAV in (x, y) and the others in
    others[t + 1] ([T + 1, M, 2]), orthogonal links (max_snr: each user takes its best rate, which is
    its best gain's; all: every link counts); -inf on the others' cells off the landing cells."""
    T, K, W, H = rates.shape
    M = others.shape[1]
    for t in range(T):
        for x in range(W):
            for y in range(H):
                out[t, x, y] = 0.0
        for k in range(K):
            best_o = 0.0
            sum_o = 0.0
            for m in range(M):
                r = rates[t, k, others[t + 1, m, 0], others[t + 1, m, 1]]
                sum_o += r
                if r > best_o:
                    best_o = r
            for x in range(W):
                for y in range(H):
                    r = rates[t, k, x, y]
                    if serve_all:
                        out[t, x, y] += r + sum_o
                    else:
                        out[t, x, y] += r if r > best_o else best_o
        for m in range(M):
            ox, oy = others[t + 1, m, 0], others[t + 1, m, 1]
            if not home[ox, oy]:
                out[t, ox, oy] = -np.inf  # never share a cell in flight


def cell_reward_given_others(scenario, cells, n, association, others=None) -> np.ndarray:
    """Team sum rate at each step t = 1..T for UAV n in each cell, the others on their flights."""
    N, T = scenario.n_uavs, scenario.flight_time
    W, H = scenario.width, scenario.height
    others = [m for m in (range(N) if others is None else others) if m != n]
    home = landing_mask(scenario)
    reward = np.empty((T, W, H))
    if scenario.links != "shared":
        rates = np.ascontiguousarray(step_rates(scenario), dtype=np.float64)
        oc = np.ascontiguousarray(cells[:, others], dtype=np.int64).reshape(T + 1, len(others), 2)
        _orthogonal_reward(rates, oc, home, association == "all", reward)
        return reward
    # every cell of UAV n with the others where they are, in index order, by the world's rules
    grid = np.stack(np.meshgrid(np.arange(W), np.arange(H), indexing="ij"), axis=-1).reshape(-1, 2)
    flying = sorted(others + [n])
    for t in range(T):
        rows = np.empty((W * H, len(flying), 2), dtype=np.int64)
        for i, m in enumerate(flying):
            rows[:, i] = grid if m == n else cells[t + 1, m]
        reward[t] = _scored(scenario, rows, association).reshape(W, H)
        for x, y in cells[t + 1, others]:
            if not home[x, y]:
                reward[t, x, y] = NEG  # never share a cell in flight
    return reward
