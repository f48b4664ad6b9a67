"""The yardstick of a family's maps: each map's certified bracket, random moves and the circling baseline.

A policy that flies many maps is scored map by map against that map's own optimum (N = 1: the single-UAV DP;
N = 2: the joint DP; N >= 3: the certified bracket, `bracket.certify`, cached by content), normalised between
random moves on that map (0) and the optimum's upper bound (1). The baseline every learned policy must beat is
`baselines.circle_policy`: each UAV flies to the cell of its best reachable sum rate, circles there and flies home
in time, planned on the map itself.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..envs.rollout import random_policy, rollout
from ..rundir import atomic_write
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


REFERENCE_VERSION = 1  # bump when a reference's computation changes: the cache's entries of older ones are not read


def reference_cache_dir() -> Path:
    """Where `family_references` keeps each map's yardstick: $UAVBS_REFERENCE_CACHE, else the user's cache."""
    given = os.environ.get("UAVBS_REFERENCE_CACHE")
    if given:
        return Path(given)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "uavbs_marl" / "references"


def family_references(family, template, seeds, association: str = "max_snr", progress: str | None = None,
                      cache: Path | None = None) -> list[MapReference]:
    """`map_reference` of each map seed of a family, computed once per machine: kept in one JSON file per family
    (its parameters, the template, the association), keyed by map seed, written atomically. A map is a pure
    function of the family, the template and its seed (`envs.families`), so an entry never goes stale; a file
    that does not parse is set aside, never trusted, and computed again."""
    key = json.dumps([REFERENCE_VERSION, family.to_dict(), template.to_dict(), association], sort_keys=True)
    path = (cache or reference_cache_dir()) / f"{hashlib.sha256(key.encode()).hexdigest()[:20]}.json"
    try:
        known = {int(k): MapReference(**v) for k, v in json.loads(path.read_text())["maps"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        known = {}
    missing = [int(s) for s in seeds if int(s) not in known]
    for s in tqdm(missing, desc=progress or "map references", unit="map", disable=progress is None or not missing):
        known[s] = map_reference(family.draw(template, s), s, association)
    if missing:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, json.dumps({"key": json.loads(key), "maps": {str(k): asdict(v) for k, v in
                                                                     sorted(known.items())}}))
    return [known[int(s)] for s in seeds]
