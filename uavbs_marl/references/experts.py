"""Closed-loop experts: the planner's best action from every state of the world, not only along the optimum's flight.

An expert is a policy of the world (`envs.rollout.Policy`): ``expert(world)`` gives the actions [B, N] for the
current state of every environment of a batched `World`, each environment on its own map of the world's pool
(`world.maps[world.state.map[b]]`), at its own time and cells. `labels(world)` gives them with, per UAV, the set of
its optimal actions (bool [B, N, 4]), which a learner fits (`agents.bc`, `agents.dagger`).

The actions are the ones the env's action mask allows (`World.action_masks`): no boundary hit and no move the
safety controller would override, so never a stay in place, except where the env holds a UAV on its landing cell
for the last step (early landing, when the mask allows every action, all being equal). The value of a flight is
the team's expected sum rate summed over the steps to come (expected rates: fading does not matter), the figure
every score is measured by; the env's penalties do not arise under the mask (collisions: see N = 2).

* **N = 1, exact** (`SingleExpert`). Q(t, x, y, a) = r(t, c') + V(t + 1, c'), c' the cell move a leads to, V the
  single-UAV DP (`optimal.single_dp`) with no stays but the early landing (`stays = False`: the masked moves'
  DP). Every state with d(x, y) <= T - t (a UAV that can still get home) has a finite Q for every allowed action:
  the grid is bipartite, so a move changes the flight distance home by exactly one and, with the early landing
  to fix the parity, every allowed move still leads home. Moving users: the DP is indexed by time. The tied
  optimal actions are every action within `joint.TIE_TOLERANCE` of the best; the greedy action is the first of
  them in action order (up, right, down, left), `single_dp`'s order, so the greedy flight from the start is
  `plan_flight(..., stays=False)`'s.
* **N = 2, exact** (`JointExpert`). The joint DP (`joint.joint_dp_2` with ties, no stays, no collision), kept
  whole: from every joint state (t, c0, c1) the set of optimal joint moves, a uint16 bitmask of the 16 pairs of
  moves (bit 4 a0 + a1). The greedy joint action is its lowest bit (UAV 0's move first, as the DP breaks ties);
  UAV n's optimal set is its moves that are optimal with the other UAV on its greedy move. A joint state from
  which no collision-free flight pair gets home (the table's 0; the DP forbids meeting, the env only penalises
  it) is labelled with each UAV's single-UAV expert, alone on the map.
* **N >= 3, approximate** (`ResponseExpert`). Each UAV's best response while the others fly the bracket's lower
  flights (`bracket.certify`: iterated best response and the Lagrangian iterates, polished): UAV n's single DP
  with the team's reward given the others' flights (`joint.cell_reward_given_others`, their cells of step t
  forbidden), read from every (t, x, y). Ties go to the UAV's own lower flight where it is on it, so the greedy
  flight from the start is the lower flights; off them, a UAV answers where the others would be, not where they
  are. A state from which that response cannot get home (the others' cells in its way) gets the UAV's
  single-UAV expert.

**Regrets** (`labels(world, regrets=True)`, for a cost-sensitive learner: AggreVaTe, Ross and Bagnell 2014): per
UAV and action, Q's shortfall from the best allowed action, max_a Q - Q(a), over the optimum's mean reward a step
(V(0, start) / T: so a regret of 1 is one step of the optimum's average reward lost, whatever the map's rates),
inf for a masked action. N = 1 and N >= 3 read them from Q (N >= 3: the best response's); the joint expert of
N = 2 keeps no per-UAV Q, so its regrets are 0 on the optimal set and 1 off it (unit costs).

Tables are computed per map the first time a world flies it and kept (the least recently used dropped beyond
`max_bytes`), keyed by the map's `Scenario` object. Their size and time per map: `table_bytes` and docs/experts.md.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .._numba_cache import readonly
from ..envs.world import DX, DY, N_ACTIONS
from .bracket import certify
from .joint import JOINT_MOVES, TIE_TOLERANCE, cell_reward_given_others, joint_dp_2
from .optimal import single_dp, step_rates

MAX_BYTES = 1 << 30  # the tables kept at most (1 GiB: 80 joint tables of a 20 x 20 grid and T = 40, 4,000 single ones)

# The 25 joint moves of the DP (5 a0 + a1, index 4 a stay) as the 16 pairs of env actions (bit 4 a0 + a1): a stay
# of the DP without stays is the early landing, where every action holds the UAV, so it stands for all four.
_ACTIONS_OF_MOVE = [[a] if a < N_ACTIONS else list(range(N_ACTIONS)) for a in range(len(JOINT_MOVES))]
PAIR_BITS = np.array([sum(1 << (4 * a0 + a1) for a0 in _ACTIONS_OF_MOVE[j // 5] for a1 in _ACTIONS_OF_MOVE[j % 5])
                      for j in range(len(JOINT_MOVES) ** 2)], dtype=np.uint16)
LOWEST_BIT = np.array([(v & -v).bit_length() - 1 if v else -1 for v in range(1 << 16)], dtype=np.int8)


def tied(q: np.ndarray) -> np.ndarray:
    """bool [..., 4]: the actions within `TIE_TOLERANCE` of the best of q [..., 4] (none where all are -inf)."""
    best = q.max(axis=-1, keepdims=True)
    return np.isfinite(best) & (q >= best - TIE_TOLERANCE * np.maximum(1.0, np.abs(best)))


def single_q(V: np.ndarray, reward: np.ndarray, free: np.ndarray, dist: np.ndarray, t, x, y) -> np.ndarray:
    """Q [M, 4] of M states (t, x, y) of one UAV: the reward of the cell each allowed action leads to plus V there
    (-inf for a masked action). V [T + 1, W, H], reward [T, W, H], free [W, H], dist [W, H] (to its landing cell).
    On the landing cell at the last step every action holds the UAV there: all four are worth staying."""
    T = reward.shape[0]
    W, H = free.shape
    rem = T - t - 1
    q = np.full((len(t), N_ACTIONS), -np.inf)
    for a in range(N_ACTIONS):
        nx, ny = x + DX[a], y + DY[a]
        inside = (nx >= 0) & (nx < W) & (ny >= 0) & (ny < H)
        cx, cy = np.clip(nx, 0, W - 1), np.clip(ny, 0, H - 1)
        ok = inside & free[cx, cy] & (dist[cx, cy] <= rem)
        q[:, a] = np.where(ok, reward[t, cx, cy] + V[t + 1, cx, cy], -np.inf)
    held = (dist[x, y] == 0) & (rem == 0)
    if held.any():
        q[held] = (reward[t[held], x[held], y[held]])[:, None]
    return q


def pooled_q(V, reward, free, dist, m, t, x, y) -> np.ndarray:
    """`single_q` of M states on a pool of maps: V [P, T + 1, W, H], reward [P, T, W, H], free [P, W, H],
    dist [P, W, H] stacked over the maps, m [M] each state's map."""
    T = reward.shape[1]
    W, H = free.shape[1:]
    rem = T - t - 1
    q = np.full((len(t), N_ACTIONS), -np.inf)
    for a in range(N_ACTIONS):
        nx, ny = x + DX[a], y + DY[a]
        inside = (nx >= 0) & (nx < W) & (ny >= 0) & (ny < H)
        cx, cy = np.clip(nx, 0, W - 1), np.clip(ny, 0, H - 1)
        ok = inside & free[m, cx, cy] & (dist[m, cx, cy] <= rem)
        q[:, a] = np.where(ok, reward[m, t, cx, cy] + V[m, t + 1, cx, cy], -np.inf)
    held = (dist[m, x, y] == 0) & (rem == 0)
    if held.any():
        q[held] = (reward[m[held], t[held], x[held], y[held]])[:, None]
    return q


def single_tables(scenario, reward: np.ndarray, uav: int) -> np.ndarray:
    """V [T + 1, W, H] of UAV `uav` for the rewards [T, W, H]: the DP of the masked moves (no stays)."""
    no_stay = np.zeros(scenario.free_mask.shape, dtype=np.bool_)
    V, _ = single_dp(readonly(reward, np.float64), readonly(scenario.free_mask, np.bool_),
                     readonly(scenario.distance_home[uav], np.int64), readonly(no_stay, np.bool_))
    return V


class Expert:
    """What every expert shares: per-map tables, cached, and the batch split by map (module docstring)."""

    exact = True
    n_uavs = 0

    def __init__(self, association: str = "max_snr", max_bytes: int = MAX_BYTES):
        self.association = association
        self.max_bytes = int(max_bytes)
        self._tables: OrderedDict[int, tuple] = OrderedDict()  # id(map) -> (map, tables, bytes)
        self._bytes = 0

    def tables(self, scenario):
        """The tables of one map (`scenario`), computed once while they stay in the cache."""
        key = id(scenario)
        hit = self._tables.get(key)
        if hit is not None and hit[0] is scenario:
            self._tables.move_to_end(key)
            return hit[1]
        tables = self.compute(scenario.expected)
        size = table_bytes(tables)
        self._tables[key] = (scenario, tables, size)  # the map is held: its id cannot be reused while cached
        self._bytes += size
        while self._bytes > self.max_bytes and len(self._tables) > 1:
            _, (_, _, dropped) = self._tables.popitem(last=False)
            self._bytes -= dropped
        return tables

    def compute(self, scenario):
        raise NotImplementedError

    def __call__(self, world) -> np.ndarray:
        """The greedy actions int64 [B, N] of `world`'s current state."""
        return self.labels(world)[0]

    def labels(self, world, regrets: bool = False) -> tuple[np.ndarray, ...]:
        """(greedy actions int64 [B, N], each UAV's optimal actions bool [B, N, 4]) of `world`'s current state;
        with `regrets`, a third entry: float32 [B, N, 4], each action's regret (module docstring; inf: masked)."""
        if world.n_uavs != self.n_uavs:
            raise ValueError(f"this expert is for {self.n_uavs} UAVs, the world has {world.n_uavs}")
        if world.done:
            raise ValueError("the episode has ended (t = flight time): there is no action to choose")
        B, N = world.n_envs, world.n_uavs
        actions = np.zeros((B, N), dtype=np.int64)
        sets = np.zeros((B, N, N_ACTIONS), dtype=bool)
        cost = np.zeros((B, N, N_ACTIONS), dtype=np.float32) if regrets else None
        st = world.state
        for m in np.unique(st.map):
            rows = np.flatnonzero(st.map == m)
            scenario = world.maps[int(m)]
            a, s = self.label_rows(scenario, st.t[rows], st.pos[rows])
            actions[rows], sets[rows] = a, s
            if regrets:
                cost[rows] = self.regret_rows(scenario, st.t[rows], st.pos[rows], s)
        # a state no flight home is left from (never reached under the mask): every action is the safety
        # controller's, as the mask says
        return finish_labels(world, actions, sets, cost)

    def regret_rows(self, scenario, t: np.ndarray, pos: np.ndarray, sets: np.ndarray) -> np.ndarray:
        """float32 [M, N, 4]: the regrets of M states (module docstring); here the unit costs of the sets."""
        return np.where(sets, 0.0, 1.0).astype(np.float32)

    def label_rows(self, scenario, t: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(actions [M, N], optimal sets [M, N, 4]) of M states of one map: times t [M], cells pos [M, N, 2]."""
        raise NotImplementedError


def finish_labels(world, actions, sets, cost):
    """`Expert.labels`'s last step: a state no flight home is left from (never reached under the mask) gets every
    action the mask allows, each at regret 0; masked actions cost inf."""
    masks = world.action_masks().astype(bool)
    none = ~sets.any(axis=-1)
    sets[none] = masks[none]
    if cost is None:
        return actions, sets
    cost[none] = 0.0
    cost[~masks] = np.inf
    return actions, sets, cost


def greedy(sets: np.ndarray) -> np.ndarray:
    """The first optimal action of each row of sets [..., 4] (0 where there is none)."""
    return np.argmax(sets, axis=-1).astype(np.int64)


class SingleExpert(Expert):
    """N = 1, exact: Q of every (t, x, y) from the single-UAV DP (module docstring). Also each UAV's fallback."""

    n_uavs = 1

    def compute(self, scenario):
        reward = np.ascontiguousarray(step_rates(scenario).sum(axis=1))  # [T, W, H]: one UAV serving every user
        return {"V": np.stack([single_tables(scenario, reward, n) for n in range(scenario.n_uavs)]),
                "reward": reward, "free": scenario.free_mask, "dist": np.asarray(scenario.distance_home)}

    def q_rows(self, scenario, t, pos, uav: int = 0) -> np.ndarray:
        """Q [M, 4] (expected sum rate from step t to T) of UAV `uav` alone on the map, at times t and cells pos."""
        tb = self.tables(scenario)
        return single_q(tb["V"][uav], tb["reward"], tb["free"], tb["dist"][uav], t, pos[:, uav, 0], pos[:, uav, 1])

    def q_values(self, world) -> np.ndarray:
        """Q float [B, 1, 4] of `world`'s current state (the sum of the expected sum rates to come; -inf: masked)."""
        st = world.state
        q = np.empty((world.n_envs, 1, N_ACTIONS))
        for m in np.unique(st.map):
            rows = np.flatnonzero(st.map == m)
            q[rows, 0] = self.q_rows(world.maps[int(m)], st.t[rows], st.pos[rows])
        return q

    def label_rows(self, scenario, t, pos):
        sets = np.stack([tied(self.q_rows(scenario, t, pos, n)) for n in range(pos.shape[1])], axis=1)
        return greedy(sets), sets

    def regret_rows(self, scenario, t, pos, sets):
        return q_regrets(self, scenario, t, pos)

    def labels(self, world, regrets: bool = False):
        """`Expert.labels`, for a pool of maps in one pass over the batch: the maps' tables stacked (once per
        pool; the same values as map by map, tests/test_imitation.py), so no Python loop over the maps a step."""
        if len(world.maps) == 1:
            return super().labels(world, regrets)
        if world.n_uavs != self.n_uavs:
            raise ValueError(f"this expert is for {self.n_uavs} UAVs, the world has {world.n_uavs}")
        if world.done:
            raise ValueError("the episode has ended (t = flight time): there is no action to choose")
        tb = self._stacked(world.maps)
        st = world.state
        m, t = st.map, st.t
        B, N = world.n_envs, world.n_uavs
        sets = np.zeros((B, N, N_ACTIONS), dtype=bool)
        cost = np.zeros((B, N, N_ACTIONS), dtype=np.float32) if regrets else None
        for n in range(N):
            q = pooled_q(tb["V"][:, n], tb["reward"], tb["free"], tb["dist"][:, n], m, t, st.pos[:, n, 0],
                         st.pos[:, n, 1])
            sets[:, n] = tied(q)
            if regrets:
                best = q.max(axis=-1, keepdims=True)
                with np.errstate(invalid="ignore"):
                    r = np.where(np.isfinite(q), (best - q) / tb["scale"][m, n][:, None], np.inf)
                cost[:, n] = np.where(np.isfinite(best), r, 0.0)
        return finish_labels(world, greedy(sets), sets, cost)

    def _stacked(self, maps: list) -> dict:
        """The tables of every map of the pool `maps`, stacked on a leading map axis (kept while the world
        flies this list: `World.set_maps` gives it a new one)."""
        held = getattr(self, "_stack", None)
        if held is not None and held[0] is maps and all(a is b for a, b in zip(held[1], maps)):
            return held[2]
        per_map = [self.tables(sc) for sc in maps]
        T = maps[0].flight_time
        starts = np.asarray(maps[0].landing, dtype=np.int64).reshape(-1, 2)
        V = np.stack([tb["V"] for tb in per_map])  # [P, N, T + 1, W, H]
        stacked = {"V": V, "reward": np.stack([tb["reward"] for tb in per_map]),
                   "free": np.stack([tb["free"] for tb in per_map]), "dist": np.stack([tb["dist"] for tb in per_map]),
                   "scale": np.maximum(np.stack([V[:, n, 0, x, y] for n, (x, y) in enumerate(starts)], axis=1) / T,
                                       1e-12)}
        self._stack = (maps, list(maps), stacked)
        return stacked


class JointExpert(Expert):
    """N = 2, exact: the joint DP's optimal joint moves from every joint state (module docstring)."""

    n_uavs = 2

    def __init__(self, association: str = "max_snr", max_bytes: int = MAX_BYTES):
        super().__init__(association, max_bytes)
        self.alone = SingleExpert(association, max_bytes)  # each UAV alone: where no collision-free flight is left
        self.alone.n_uavs = 2

    def compute(self, scenario):
        _, bits = joint_dp_2(scenario, self.association, collisions=False, stays=False, ties=True)
        pairs = np.zeros(bits.shape, dtype=np.uint16)
        for j, code in enumerate(PAIR_BITS):
            pairs |= np.where((bits >> np.uint32(j)) & np.uint32(1), code, np.uint16(0)).astype(np.uint16)
        return {"pairs": pairs}

    def joint_optimal(self, world) -> np.ndarray:
        """bool [B, 16]: the optimal joint actions (4 a0 + a1) of `world`'s current state (none: no
        collision-free flight pair gets home from it)."""
        st = world.state
        bits = np.zeros(world.n_envs, dtype=np.uint16)
        for m in np.unique(st.map):
            rows = np.flatnonzero(st.map == m)
            bits[rows] = self.pair_bits(world.maps[int(m)], st.t[rows], st.pos[rows])
        return ((bits[:, None] >> np.arange(16, dtype=np.uint16)) & 1).astype(bool)

    def pair_bits(self, scenario, t, pos) -> np.ndarray:
        p = pos
        return self.tables(scenario)["pairs"][t, p[:, 0, 0], p[:, 0, 1], p[:, 1, 0], p[:, 1, 1]]

    def label_rows(self, scenario, t, pos):
        bits = self.pair_bits(scenario, t, pos)
        low = LOWEST_BIT[bits].astype(np.int64)
        g0, g1 = np.divmod(np.maximum(low, 0), N_ACTIONS)
        acts = np.arange(N_ACTIONS)
        sets = np.stack([(bits[:, None] >> (4 * acts[None, :] + g1[:, None]).astype(np.uint16)) & 1,
                         (bits[:, None] >> (4 * g0[:, None] + acts[None, :]).astype(np.uint16)) & 1],
                        axis=1).astype(bool)
        actions = np.stack([g0, g1], axis=1)
        lost = low < 0
        if lost.any():
            a, s = self.alone.label_rows(scenario, t[lost], pos[lost])
            actions[lost], sets[lost] = a, s
        return actions, sets


class ResponseExpert(Expert):
    """N >= 3, approximate: each UAV's best response to the others' lower flights of the bracket (module
    docstring)."""

    exact = False

    def __init__(self, n_uavs: int, association: str = "max_snr", max_bytes: int = MAX_BYTES,
                 follow_lower: bool = True):
        super().__init__(association, max_bytes)
        self.n_uavs = int(n_uavs)
        self.follow_lower = bool(follow_lower)  # ties to the UAV's lower flight where it is on it (else: action order)
        self.alone = SingleExpert(association, max_bytes)
        self.alone.n_uavs = self.n_uavs

    def compute(self, scenario):
        cells = certify(scenario, self.association).cells  # [T + 1, N, 2]: the lower flights
        rewards = np.stack([cell_reward_given_others(scenario, cells, n, self.association)
                            for n in range(scenario.n_uavs)])  # [N, T, W, H], -inf on the others' cells
        V = np.stack([single_tables(scenario, np.ascontiguousarray(rewards[n]), n) for n in range(scenario.n_uavs)])
        return {"V": V, "reward": rewards, "cells": np.asarray(cells), "free": scenario.free_mask,
                "dist": np.asarray(scenario.distance_home)}

    def q_rows(self, scenario, t, pos, uav: int) -> np.ndarray:
        """Q [M, 4] of UAV `uav`'s best response (the others on their lower flights) at times t and cells pos."""
        tb = self.tables(scenario)
        return single_q(tb["V"][uav], tb["reward"][uav], tb["free"], tb["dist"][uav], t, pos[:, uav, 0],
                        pos[:, uav, 1])

    def label_rows(self, scenario, t, pos):
        tb = self.tables(scenario)
        N = pos.shape[1]
        sets = np.stack([tied(self.q_rows(scenario, t, pos, n)) for n in range(N)], axis=1)
        actions = greedy(sets)
        # where a UAV is on its lower flight, the flight's next move if it is among the best
        for n in range(N if self.follow_lower else 0):
            here = (tb["cells"][t, n] == pos[:, n]).all(axis=1)
            step = tb["cells"][np.minimum(t + 1, len(tb["cells"]) - 1), n] - tb["cells"][t, n]
            move = np.full(len(t), -1)
            for a in range(N_ACTIONS):
                move[(step[:, 0] == DX[a]) & (step[:, 1] == DY[a])] = a
            follow = here & (move >= 0) & sets[np.arange(len(t)), n, np.maximum(move, 0)]
            actions[follow, n] = move[follow]
        lost = ~sets.any(axis=-1)  # [M, N]
        if lost.any():
            a, s = self.alone.label_rows(scenario, t, pos)
            actions[lost], sets[lost] = a[lost], s[lost]
        return actions, sets

    def regret_rows(self, scenario, t, pos, sets):
        return q_regrets(self, scenario, t, pos)


def q_regrets(expert, scenario, t, pos) -> np.ndarray:
    """float32 [M, N, 4]: (max_a Q - Q) / (V(0, start) / T) of each UAV from `expert.q_rows` (inf: masked)."""
    tb = expert.tables(scenario)
    T = scenario.flight_time
    out = np.empty(pos.shape[:2] + (N_ACTIONS,), dtype=np.float32)
    for n in range(pos.shape[1]):
        q = expert.q_rows(scenario, t, pos, n)
        start = np.asarray(scenario.landing, dtype=np.int64).reshape(-1, 2)[n]
        scale = max(float(tb["V"][n][0, start[0], start[1]]) / T, 1e-12)
        best = q.max(axis=-1, keepdims=True)
        with np.errstate(invalid="ignore"):
            r = np.where(np.isfinite(q), (best - q) / scale, np.inf)
        out[:, n] = np.where(np.isfinite(best), r, 0.0)
    return out


def make_expert(n_uavs: int, association: str = "max_snr", max_bytes: int = MAX_BYTES) -> Expert:
    """The expert of a world of `n_uavs` UAVs: exact for one or two, best response (approximate) from three."""
    if n_uavs == 1:
        return SingleExpert(association, max_bytes)
    if n_uavs == 2:
        return JointExpert(association, max_bytes)
    return ResponseExpert(n_uavs, association, max_bytes)


def table_bytes(tables: dict) -> int:
    """The memory of one map's tables."""
    return int(sum(v.nbytes for v in tables.values() if isinstance(v, np.ndarray)))
