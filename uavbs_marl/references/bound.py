"""A proven upper bound on the joint optimum of N UAVs: Lagrangian relaxation of the association.

Under association `max_snr` with orthogonal links the team's expected sum rate at step t is
sum_k max_n e_k(t, p_n), where e_k(t, c) is user k's expected rate from cell c (it rises with the
large-scale gain, so the UAV of the best gain is the UAV of the best rate). For any multipliers
lam[t, k] >= 0,

    max_n x_n <= lam + sum_n max(0, x_n - lam),

so the team's value J of any flights is at most

    L(lam) = sum_{t,k} lam[t, k] + sum_n V_n(lam),

where V_n(lam) is UAV n's single-UAV optimum (`optimal.single_dp`, every flight the env allows) with
the cell reward sum_k max(0, e_k(t, c) - lam[t, k]). The UAVs plan independently, so the rule that two
UAVs never share a cell is relaxed too, which keeps L an upper bound of every flight set, colliding
ones included. L is convex in lam and every iterate's value is a valid bound: the best is kept.

The dual is minimised by projected subgradient steps with Polyak's step length towards the best flight
set found so far (`joint.polish` of the iterates' flights, see `bracket`), the step scale halved when
the bound stalls. With shared links interference only lowers a rate, so the orthogonal bound bounds
them too. With moving users lam depends on (t, k) as it does anyway.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .._numba_cache import readonly
from .optimal import single_dp, single_path, stay_mask, step_rates


@dataclass
class Bound:
    value: float  # the best (lowest) upper bound found, mean per step (bit/s/Hz)
    lam: np.ndarray  # float [T, K]: its multipliers
    iterations: int
    seconds: float
    history: list[tuple[int, float, float]] = field(default_factory=list)  # (iteration, seconds, best bound)


@njit(cache=True)
def priced_reward(rates, lam, out):
    """out[t, x, y] = sum_k max(0, rates[t, k, x, y] - lam[t, k])."""
    T, K, W, H = rates.shape
    for t in range(T):
        for x in range(W):
            for y in range(H):
                s = 0.0
                for k in range(K):
                    v = rates[t, k, x, y] - lam[t, k]
                    if v > 0.0:
                        s += v
                out[t, x, y] = s


@njit(cache=True)
def takers(rates, lam, cells, count):
    """count[t, k] = how many UAVs' cells at t + 1 (cells [N, T + 1, 2]) rate user k above lam[t, k]."""
    N = cells.shape[0]
    T, K = lam.shape
    for t in range(T):
        for k in range(K):
            c = 0
            for n in range(N):
                if rates[t, k, cells[n, t + 1, 0], cells[n, t + 1, 1]] > lam[t, k]:
                    c += 1
            count[t, k] = c


class Relaxation:
    """The dual function L(lam) of one scenario: its value, its subgradient and the UAVs' flights."""

    def __init__(self, scenario):
        self.rates = np.ascontiguousarray(step_rates(scenario), dtype=np.float64)  # [T, K, W, H]
        self.T, self.K = self.rates.shape[:2]
        self.free = readonly(scenario.free_mask, np.bool_)
        self.stay = readonly(stay_mask(self.free, scenario.hover), np.bool_)
        self.starts = np.asarray(scenario.landing, dtype=np.int64)
        dist = np.asarray(scenario.distance_home, dtype=np.int64)
        # UAVs that share a landing cell have one DP: solve each distinct landing cell once
        keys = [tuple(c) for c in self.starts.tolist()]
        self.distinct = sorted(set(keys), key=keys.index)
        self.which = [self.distinct.index(k) for k in keys]
        self.dists = [readonly(dist[keys.index(k)], np.int64) for k in self.distinct]
        self._reward = np.empty((self.T,) + self.free.shape)
        self._count = np.empty((self.T, self.K), dtype=np.int64)

    def evaluate(self, lam: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(L(lam) summed over the T steps, a subgradient [T, K], the UAVs' flights [N, T + 1, 2])."""
        priced_reward(self.rates, lam, self._reward)
        total = float(lam.sum())
        paths = []
        for start, dist in zip(self.distinct, self.dists):
            V, choice = single_dp(readonly(self._reward, np.float64), self.free, dist, self.stay)
            paths.append((float(V[0, start[0], start[1]]), single_path(choice, start[0], start[1])))
        cells = np.stack([paths[i][1] for i in self.which])
        total += sum(paths[i][0] for i in self.which)
        takers(self.rates, lam, cells, self._count)
        return total, 1.0 - self._count, cells


def lagrangian_bound(scenario, lower: float, lam0: np.ndarray | None = None, time_limit: float = 60.0,
                     max_iterations: int = 20_000, target_gap: float = 0.0, on_flights=None,
                     lower_fn=None) -> Bound:
    """Minimise L over lam >= 0 from lam0 (default: 0, the sum of the single optima).

    lower: the value (mean per step) of the best flight set known, the Polyak target; lower_fn(): the best
    value now (it may rise as `on_flights(cells, iteration, best bound)` polishes iterates' flights). Stops at
    `max_iterations`, after `time_limit` seconds, or once (bound - lower) / bound <= target_gap.
    """
    relax = Relaxation(scenario)
    T = relax.T
    lam = np.zeros((T, relax.K)) if lam0 is None else np.array(lam0, dtype=np.float64)
    best, best_lam = np.inf, lam.copy()
    theta, stall = 1.0, 0
    t0 = time.perf_counter()
    history = []
    it = 0
    for it in range(1, max_iterations + 1):
        value, g, cells = relax.evaluate(lam)
        if value < best - 1e-12 * max(1.0, abs(best) if np.isfinite(best) else 1.0):
            best, best_lam, stall = value, lam.copy(), 0
        else:
            stall += 1
            if stall >= 20:  # the bound stalls: shorter steps
                theta, stall = theta / 2, 0
        if on_flights is not None:
            on_flights(cells, it, best / T)
        low = T * (lower_fn() if lower_fn is not None else lower)
        elapsed = time.perf_counter() - t0
        if it == 1 or it % 25 == 0:
            history.append((it, elapsed, best / T))
        if (best - low) <= target_gap * best or elapsed >= time_limit or theta < 1e-6:
            break
        norm = float((g * g).sum())
        if norm == 0.0:  # every user taken exactly once at every step: L(lam) is the flights' value
            break
        step = theta * max(value - low, 1e-9 * abs(value)) / norm
        lam = np.maximum(lam - step * g, 0.0)
    history.append((it, time.perf_counter() - t0, best / T))
    return Bound(best / T, best_lam, it, time.perf_counter() - t0, history)
