"""The reference of every score: a bracket [lower, upper] around the joint optimum, cached per scenario.

`lower` is the value of the best flight set found (flights that the world flies as planned: every UAV
home at T, no collision), `upper` a proven upper bound on the value of every flight set the env allows
(stays by a boundary hit and collisions included: the score counts the sum rate, not the penalties).
Which methods give them:

| case | lower | upper |
|---|---|---|
| N = 1 | single-UAV DP | the same (exact) |
| association `all` | the single optima, if they never meet; else best response from them | the sum of the single optima |
| N = 2 | joint DP | the same; the DP allowing collisions where the optimum's flights would collide |
| N >= 3, `max_snr` | best of: iterated best response, and the Lagrangian iterates' flights made collision-free and polished by best response | Lagrangian relaxation of the association (`bound`) |

With shared links (interference) the N >= 3 bound is the orthogonal links' bound: interference only
lowers a rate. The certified gap is (upper - lower) / upper.

`certify` caches each bracket in a JSON file named by a hash of what it depends on (the scenario's
content, the association, the solver settings and `SOLVER_VERSION`), in `$UAVBS_REFERENCE_CACHE` or
`~/.cache/uavbs_marl/references`, so a sweep computes each reference once.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..envs.rollout import flight_policy, rollout
from ..envs.world import check_links
from ..validation import dump_toml
from .bound import lagrangian_bound
from .joint import best_response, collides, flight_value, joint_optimum_2
from .optimal import optimal_single, step_rates

# Bumped whenever a solver's result can change: older cache entries are then never read.
SOLVER_VERSION = 1
# The bound runs until the bracket closes: on every shipped config its iterates' flights, polished, reach it (the
# lower flights are then proven within 1e-6 of the optimum; fleet_n8 takes about 180 iterations,
# benchmarks/bench_reference.py), or until
TARGET_GAP = 1e-6  # the certified gap is this small,
MAX_ITERATIONS = 1000  # or after this many iterations: a stop by count, so the bound is the same on every machine,
TIME_LIMIT = 120.0  # or, a guard for scenarios far larger than the shipped ones, this many seconds (named in the method)


def closed(lower: float, upper: float) -> bool:
    """Whether a bracket is closed (exact): upper - lower within floating-point noise of upper."""
    return upper - lower <= 1e-12 * max(1.0, abs(upper))


@dataclass
class Bracket:
    lower: float  # value of the best flight set found (expected mean sum rate, bit/s/Hz)
    upper: float  # proven upper bound on every flight set's value
    lower_method: str
    upper_method: str
    cells: np.ndarray  # int [T + 1, N, 2]: the lower flights
    seconds: float  # what computing it took (not reading it from the cache)
    iterations: int = 0  # the Lagrangian bound's, where it ran

    @property
    def gap(self) -> float:
        """(upper - lower) / upper: how far below the optimum the lower flights may lie, at most."""
        return (self.upper - self.lower) / self.upper if self.upper > 0 else 0.0

    @property
    def exact(self) -> bool:
        return closed(self.lower, self.upper)

    def to_dict(self) -> dict:
        return {"lower": self.lower, "upper": self.upper, "gap": self.gap, "lower_method": self.lower_method,
                "upper_method": self.upper_method, "seconds": round(self.seconds, 3), "iterations": self.iterations,
                "trajectory": {f"uav_{n}": self.cells[:, n].tolist() for n in range(self.cells.shape[1])}}

    @classmethod
    def from_dict(cls, d: dict) -> Bracket:
        cells = np.stack([np.asarray(d["trajectory"][f"uav_{n}"], dtype=np.int64)
                          for n in range(len(d["trajectory"]))], axis=1)
        return cls(float(d["lower"]), float(d["upper"]), str(d["lower_method"]), str(d["upper_method"]), cells,
                   float(d["seconds"]), int(d.get("iterations", 0)))


def certify(scenario, association: str = "max_snr", target_gap: float = TARGET_GAP,
            max_iterations: int = MAX_ITERATIONS, cache: bool = True) -> Bracket:
    """The bracket of `scenario`'s joint optimum (module docstring), from the cache where it is there."""
    check_links(scenario, association)
    sc = scenario.expected  # expected rates: fading is irrelevant
    key = cache_key(sc, association, target_gap, max_iterations)
    path = cache_dir() / f"{key}.json"
    if cache:
        hit = _read(path)
        if hit is not None:
            return hit
    bracket = _solve(sc, association, target_gap, max_iterations)
    verify(sc, association, bracket)
    if cache:
        _write(path, bracket)
    return bracket


def _solve(sc, association, target_gap, max_iterations) -> Bracket:
    t0 = time.perf_counter()
    N = sc.n_uavs
    if N == 1:
        plan = optimal_single(sc)
        return Bracket(plan.value, plan.value, "single optimum", "single optimum",
                       plan.cells[:, None, :], time.perf_counter() - t0)
    if association == "all":  # separable: each UAV's own optimum
        singles = np.stack([optimal_single(sc, n).cells for n in range(N)], axis=1)
        upper = sum(optimal_single(sc, n).value for n in range(N))
        if not collides(sc, singles):
            return Bracket(flight_value(sc, singles, association), upper, "single optima (they never meet)",
                           "sum of the single optima", singles, time.perf_counter() - t0)
        br = best_response(sc, association)
        return Bracket(br.value, upper, "iterated best response", "sum of the single optima", br.cells,
                       time.perf_counter() - t0)
    if N == 2:
        free_for_all = joint_optimum_2(sc, association, collisions=True)
        if not collides(sc, free_for_all.cells):
            return Bracket(free_for_all.value, free_for_all.value, "joint dynamic programming",
                           "joint dynamic programming", free_for_all.cells, time.perf_counter() - t0)
        plan = joint_optimum_2(sc, association)
        return Bracket(plan.value, free_for_all.value, "joint dynamic programming (collision-free)",
                       "joint dynamic programming (collisions allowed)", plan.cells, time.perf_counter() - t0)
    return lagrangian_bracket(sc, association, target_gap, max_iterations)


def lagrangian_bracket(sc, association: str = "max_snr", target_gap: float = TARGET_GAP,
                       max_iterations: int = MAX_ITERATIONS, trace: list | None = None) -> Bracket:
    """N >= 3 (any N >= 2 works): best response, then the Lagrangian bound whose iterates' flights are
    polished for a better lower end. trace: gets (iteration, seconds, lower, upper) after every iteration (the
    seconds include best response's, before the first)."""
    t0 = time.perf_counter()
    br = best_response(sc, association)
    best = {"value": br.value, "cells": br.cells, "method": "iterated best response"}
    seen: set[bytes] = set()

    def polish(cells, iteration):
        """The iterate's flights, made collision-free and polished by best response (new flights only)."""
        fingerprint = cells.tobytes()
        if fingerprint in seen or iteration % 5:
            return
        seen.add(fingerprint)
        plan = best_response(sc, association, start=np.ascontiguousarray(cells.transpose(1, 0, 2)))
        if plan.value > best["value"] + 1e-12:
            best.update(value=plan.value, cells=plan.cells, method="Lagrangian iterate polished by best response")

    def step(cells, iteration, upper):
        polish(cells, iteration)
        if trace is not None:
            trace.append((iteration, time.perf_counter() - t0, best["value"], upper))

    # multipliers from the best flights: each user priced at the rate it gets there (a good start)
    bound = lagrangian_bound(sc, br.value, lam0=_served_rates(sc, br.cells), time_limit=TIME_LIMIT,
                             max_iterations=max_iterations, target_gap=target_gap, on_flights=step,
                             lower_fn=lambda: best["value"])
    upper = bound.value
    method = "Lagrangian relaxation of the association"
    if bound.seconds >= TIME_LIMIT:
        method += f" (stopped by the time limit of {TIME_LIMIT:.0f} s)"
    if sc.links == "shared":
        method += " (orthogonal links: interference only lowers a rate)"
    return Bracket(best["value"], upper, best["method"], method, best["cells"], time.perf_counter() - t0,
                   bound.iterations)


def _served_rates(sc, cells) -> np.ndarray:
    """[T, K]: the rate each user gets at each step from the best of the UAVs at cells [T + 1, N, 2]."""
    rates = step_rates(sc)  # [T, K, W, H]
    T = rates.shape[0]
    r = rates[np.arange(T)[:, None, None], np.arange(rates.shape[1])[None, :, None],
              cells[1:, None, :, 0], cells[1:, None, :, 1]]  # [T, K, N]
    return r.max(axis=2)


def cache_dir() -> Path:
    env = os.environ.get("UAVBS_REFERENCE_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "uavbs_marl" / "references"


def verify(sc, association: str, bracket: Bracket) -> None:
    """The lower flights, flown by the world (expected rates): where they say, every UAV home at T, no
    collision, no safety override, and worth their value; and lower <= upper. A failure is a solver's bug."""
    r = rollout(sc, flight_policy(bracket.cells), 1, 0, association, "team", expected=True)
    problems = []
    if not np.array_equal(r.cells[0], bracket.cells):
        problems.append("the world flies other cells")
    if r.collisions.sum() or r.safety.sum() or not r.landed.all():
        problems.append(f"{int(r.collisions.sum())} collisions, {int(r.safety.sum())} safety overrides, "
                        f"landed {bool(r.landed.all())}")
    if abs(float(r.mean_sum_rate[0]) - bracket.lower) > 1e-9 * max(1.0, abs(bracket.lower)):
        problems.append(f"worth {float(r.mean_sum_rate[0])!r}, not {bracket.lower!r}")
    if bracket.lower > bracket.upper + 1e-9 * max(1.0, abs(bracket.upper)):
        problems.append(f"lower {bracket.lower!r} above upper {bracket.upper!r}")
    if problems:
        raise AssertionError(f"reference of {sc.name} ({bracket.lower_method}): " + "; ".join(problems))


def cache_key(sc, association: str, target_gap: float, max_iterations: int) -> str:
    text = dump_toml({"scenario": sc.to_dict()}) + json.dumps(
        {"association": association, "target_gap": target_gap, "max_iterations": max_iterations,
         "solver": SOLVER_VERSION})
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _read(path: Path) -> Bracket | None:
    """A cached bracket, or None where there is none or it does not read back whole (it is then recomputed)."""
    try:
        return Bracket.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write(path: Path, bracket: Bracket) -> None:
    """Atomically (a temporary file, then a rename); a cache that cannot be written is only a slower next run."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(bracket.to_dict()))
        os.replace(tmp, path)
    except OSError:
        pass
