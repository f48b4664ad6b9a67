"""The yardstick of a family's maps: each map's certified bracket, random moves and the circling baseline.

A policy that flies many maps is scored map by map against that map's own optimum (N = 1: the single-UAV DP;
N = 2: the joint DP; N >= 3: the certified bracket, `bracket.certify`, cached by content and checked on every read), normalised between
random moves on that map (0) and the optimum's upper bound (1). The baseline every learned policy must beat is
`baselines.circle_policy`: each UAV flies to the cell of its best reachable sum rate, circles there and flies home
in time, planned on the map itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from ..envs.rollout import random_policy, rollout
from .baselines import circle_policy
from .bracket import certify

RANDOM_EPISODES = 200  # random flights per map: the normalisation's zero, to about 1 % of its range


@dataclass(frozen=True)
class MapReference:
    seed: int
    name: str
    lower: float  # the best flights found (bit/s/Hz, expected mean sum rate)
    upper: float  # the proven upper bound: the 1 of the normalised score
    random: float  # random moves' mean: its 0
    baseline: float  # the circling baseline's expected mean sum rate
    baseline_landed: bool

    def normalised(self, value: float) -> float:
        span = self.upper - self.random
        return (value - self.random) / span if span > 0 else float("nan")


def map_reference(scenario, seed: int, association: str = "max_snr") -> MapReference:
    """The yardstick of one map (`scenario`, drawn from map seed `seed`)."""
    b = certify(scenario, association)
    rand = rollout(scenario, random_policy(seed), RANDOM_EPISODES, seed, association, "team", expected=True)
    base = rollout(scenario, circle_policy(scenario), 1, seed, association, "team", expected=True)
    return MapReference(int(seed), scenario.name, float(b.lower), float(b.upper), float(rand.mean_sum_rate.mean()),
                        float(base.mean_sum_rate[0]), bool(base.landed[0]))


def summary(values: np.ndarray) -> dict:
    """Mean, 5th percentile and worst of per-map normalised scores."""
    v = np.asarray(values, dtype=np.float64)
    return {"maps": int(len(v)), "mean": float(v.mean()), "p5": float(np.percentile(v, 5)), "worst": float(v.min())}


def family_references(family, template, seeds, association: str = "max_snr",
                      progress: str | None = None) -> list[MapReference]:
    """`map_reference` of each map seed of a family. Each map's bracket comes from `certify`'s cache, where every
    entry read is checked (for N <= 2 by the exact DP itself, for N >= 3 by its multipliers' bound); the random
    moves and the circling baseline are flown again, tens of milliseconds a map. There is no second cache of
    these numbers: one that kept them would have to be checked by computing them again."""
    seeds = [int(s) for s in seeds]
    return [map_reference(family.draw(template, s), s, association)
            for s in tqdm(seeds, desc=progress or "map references", unit="map", disable=progress is None)]
