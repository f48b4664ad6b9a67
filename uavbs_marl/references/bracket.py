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
`~/.cache/uavbs_marl/references`, so a sweep computes each reference once. A file on disk is nothing to trust:
every entry read is checked before it is used (`check`, docs/guarantees.md), and one that fails is said in one
line on stderr and computed again. The lower flights are flown by the world's rules and must be worth `lower`; the
upper end is derived again: for N <= 2 by the exact DP itself (the check costs what computing costs), with
association `all` by the single optima, for N >= 3 as the Lagrangian bound of the entry's own multipliers, one
pass of single DPs. Within one process an entry checked once is not checked again while its bytes are the same.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..envs.rollout import flight_policy, rollout
from ..envs.world import check_links
from ..validation import ConfigError, dump_toml
from .bound import Relaxation, lagrangian_bound
from .joint import best_response, collides, flight_value, joint_optimum_2
from .optimal import optimal_single, step_rates

# Bumped whenever a solver's result, or what an entry holds, can change: older cache entries are then never read.
SOLVER_VERSION = 2  # 2: an entry of the Lagrangian bound holds its multipliers, the certificate of its upper end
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
    multipliers: np.ndarray | None = None  # float [T, K]: the Lagrangian bound's, whose L(multipliers) is `upper`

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
        lam = d.get("multipliers")
        return cls(_real(d["lower"]), _real(d["upper"]), str(d["lower_method"]), str(d["upper_method"]), cells,
                   _real(d["seconds"]), int(d.get("iterations", 0)),
                   None if lam is None else np.asarray(lam, dtype=np.float64))

    def to_cache(self) -> dict:
        """The cache's entry: `to_dict` (what summary.json records) and the certificate of the upper end."""
        out = self.to_dict()
        if self.multipliers is not None:
            out["multipliers"] = self.multipliers.tolist()
        return out


def _real(v) -> float:
    """A JSON number as a float (a bool, a string or null is no number: TypeError)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"{v!r} is not a number")
    return float(v)


def certify(scenario, association: str = "max_snr", target_gap: float = TARGET_GAP,
            max_iterations: int = MAX_ITERATIONS, cache: bool = True) -> Bracket:
    """The bracket of `scenario`'s joint optimum (module docstring), from the cache where it is there."""
    check_links(scenario, association)
    if scenario.battery and scenario.n_uavs > 1:
        raise ConfigError("energy.budget_j", scenario.energy.budget_j, "must be 0 (no battery) with N > 1: the "
                          "references of several UAVs do not take a battery yet (N = 1: the battery DP)")
    sc = scenario.expected  # expected rates: fading is irrelevant
    key = cache_key(sc, association, target_gap, max_iterations)
    path = cache_dir() / f"{key}.json"
    if cache:
        hit = _read(path, sc, association, target_gap, max_iterations)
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
                   bound.iterations, bound.lam)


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
    problems = flight_problems(sc, association, bracket)
    if problems:
        raise AssertionError(f"reference of {sc.name} ({bracket.lower_method}): " + "; ".join(problems))


def flight_problems(sc, association: str, bracket: Bracket) -> list[str]:
    """What is wrong with a bracket's lower end (`verify`): its flights flown by the world's rules must be where
    they say, land, never collide nor need the safety controller, and be worth `lower`; lower <= upper, both finite."""
    lower, upper = bracket.lower, bracket.upper
    if not (np.isfinite(lower) and np.isfinite(upper)):
        return [f"lower {lower!r} and upper {upper!r} must be finite numbers"]
    cells = np.asarray(bracket.cells)
    T, N = sc.flight_time, sc.n_uavs
    if cells.shape != (T + 1, N, 2):
        return [f"its flights have the shape {list(cells.shape)}, not [{T + 1}, {N}, 2]"]
    inside = (cells[..., 0] >= 0) & (cells[..., 0] < sc.width) & (cells[..., 1] >= 0) & (cells[..., 1] < sc.height)
    if not inside.all() or not np.array_equal(cells[0], np.asarray(sc.landing)):
        return ["its flights leave the grid or do not start on the landing cells"]
    if (np.abs(np.diff(cells, axis=0)).sum(axis=2) > 1).any():
        return ["its flights jump: a step is more than one move"]
    r = rollout(sc, flight_policy(cells), 1, 0, association, "team", expected=True)
    problems = []
    if not np.array_equal(r.cells[0], cells):
        problems.append("the world flies other cells")
    if r.collisions.sum() or r.safety.sum() or not r.landed.all():
        problems.append(f"{int(r.collisions.sum())} collisions, {int(r.safety.sum())} safety overrides, "
                        f"landed {bool(r.landed.all())}")
    if not abs(float(r.mean_sum_rate[0]) - lower) <= 1e-9 * max(1.0, abs(lower)):
        problems.append(f"its flights are worth {float(r.mean_sum_rate[0])!r}, not lower = {lower!r}")
    if lower > upper + 1e-9 * max(1.0, abs(upper)):
        problems.append(f"lower {lower!r} above upper {upper!r}")
    return problems


def upper_problems(sc, association: str, bracket: Bracket, target_gap: float, max_iterations: int) -> list[str]:
    """What is wrong with a bracket's upper end, derived again: for N <= 2 the exact DP is run again (the whole
    bracket must come out the same), with association `all` the single optima are summed again, and for N >= 3
    the Lagrangian bound of the bracket's own multipliers is computed (one pass of single DPs): a proof that
    `upper` bounds every flight set, whatever wrote the entry."""
    N = sc.n_uavs
    if N <= 2:
        fresh = _solve(sc, association, target_gap, max_iterations)
        same = (fresh.lower == bracket.lower and fresh.upper == bracket.upper and np.array_equal(fresh.cells, bracket.cells)
                and (fresh.lower_method, fresh.upper_method) == (bracket.lower_method, bracket.upper_method))
        return [] if same else [f"the exact DP gives [{fresh.lower!r}, {fresh.upper!r}], not "
                                f"[{bracket.lower!r}, {bracket.upper!r}]"]
    if association == "all":
        upper = sum(optimal_single(sc, n).value for n in range(N))
    else:
        lam = bracket.multipliers
        relax = Relaxation(sc)
        if lam is None or lam.shape != (relax.T, relax.K) or not (np.isfinite(lam).all() and (lam >= 0).all()):
            return [f"it holds no multipliers [{relax.T}, {relax.K}] >= 0 that certify its upper end"]
        upper = relax.evaluate(np.ascontiguousarray(lam))[0] / relax.T
    if not abs(upper - bracket.upper) <= 1e-9 * max(1.0, abs(upper)):
        return [f"its upper end is {upper!r} derived again, not {bracket.upper!r}"]
    return []


def check(sc, association: str, bracket: Bracket, target_gap: float = TARGET_GAP,
          max_iterations: int = MAX_ITERATIONS) -> list[str]:
    """Everything wrong with a bracket read back from the cache (`flight_problems`, `upper_problems`); [] if it holds."""
    return flight_problems(sc, association, bracket) or upper_problems(sc, association, bracket, target_gap,
                                                                        max_iterations)


# scenario keys added after entries were cached: at their default left out of the key, so those entries stay found
LATER_KEYS = {"channel": "deterministic", "los_preset": "urban"}


def cache_key(sc, association: str, target_gap: float, max_iterations: int) -> str:
    table = {k: v for k, v in sc.to_dict().items() if k not in LATER_KEYS or v != LATER_KEYS[k]}
    text = dump_toml({"scenario": table}) + json.dumps(
        {"association": association, "target_gap": target_gap, "max_iterations": max_iterations,
         "solver": SOLVER_VERSION})
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# path -> (digest of the bytes checked or written, the bracket): an entry is checked once per process while its
# bytes stay the same
_CHECKED: dict[str, tuple[str, Bracket]] = {}


def _read(path: Path, sc, association: str, target_gap: float, max_iterations: int) -> Bracket | None:
    """The cached bracket, checked (`check`); None where there is none, or where it cannot be read or fails its
    check: that is said in one line, and the caller computes it again."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as err:
        return _refused(path, f"cannot be read ({err.strerror or err})")
    digest = hashlib.sha256(data).hexdigest()
    known = _CHECKED.get(str(path))
    if known is not None and known[0] == digest:
        return replace(known[1], cells=known[1].cells.copy())
    try:
        d = json.loads(data)
        bracket = Bracket.from_dict(d)
        problems = check(sc, association, bracket, target_gap, max_iterations)
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as err:
        problems = [f"does not read back as a bracket ({type(err).__name__}: {str(err).splitlines()[0][:80] if str(err) else ''})"]
    if problems:
        return _refused(path, "; ".join(problems))
    _CHECKED[str(path)] = (digest, bracket)
    return replace(bracket, cells=bracket.cells.copy())


def _refused(path: Path, why: str) -> None:
    print(f"reference cache: {path} failed its check ({why}): computing it again", file=sys.stderr, flush=True)
    return None


def _write(path: Path, bracket: Bracket) -> None:
    """Atomically (a temporary file of this process, then a rename); a cache that cannot be written is only a
    slower next run, and a write that fails, or is interrupted, leaves no temporary file behind."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        data = json.dumps(bracket.to_cache()).encode()
        tmp.write_bytes(data)
        os.replace(tmp, path)
        _CHECKED[str(path)] = (hashlib.sha256(data).hexdigest(), replace(bracket, cells=bracket.cells.copy()))  # computed here
    except OSError:
        pass
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass
