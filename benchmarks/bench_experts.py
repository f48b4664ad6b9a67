"""The closed-loop experts (uavbs_marl/references/experts.py): each one's tables per map (memory, time to compute),
its labelling speed on a batched world, and for the approximate N >= 3 expert its greedy flight's value against the
bracket.

    python -m benchmarks.bench_experts [--quick] [--out benchmarks/results_experts.json]

Measured:
- N = 1 on a map of family_uniform_n1 (15 x 15, T = 50) and N = 2 on a map of family_city_n2 (20 x 20, T = 40) and on
  paper_n2 (15 x 15, T = 50): the tables' bytes and the seconds to compute them (the DP, and for N = 2 its ties);
  the labels a second, the world of B = 512 environments flying the expert over the map (one episode);
- N >= 3 on paper_n3 and fleet_n4: the expert flown greedily from the start (ties to the lower flights, and in action
  order), its value against the bracket's lower and upper ends.
--quick: N = 1 and paper_n2 only, for a check that the benchmark runs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from uavbs_marl.envs.rollout import rollout
from uavbs_marl.envs.world import World
from uavbs_marl.experiment import resolve
from uavbs_marl.machine import machine
from uavbs_marl.references.bracket import certify
from uavbs_marl.references.experts import ResponseExpert, make_expert, table_bytes

HERE = Path(__file__).resolve().parent
CONFIGS = HERE.parent / "configs"


def scenario_of(config: str, map_seed: int = 0):
    cfg = resolve(CONFIGS / config)
    return cfg.family.draw(cfg.template, map_seed) if cfg.family is not None else cfg.resolved_scenario(), cfg


def tables(config: str, n_envs: int = 512) -> dict:
    """The tables of a second map (a family's map seed 1; a fixed config's map again, uncached), once the first
    map's have loaded the compiled DP."""
    first, cfg = scenario_of(config)
    sc = scenario_of(config, 1)[0].expected
    make_expert(sc.n_uavs, cfg.env.association).tables(first)
    expert = make_expert(sc.n_uavs, cfg.env.association)
    t0 = time.perf_counter()
    tb = expert.tables(sc)
    seconds = time.perf_counter() - t0
    world = World(sc, n_envs, cfg.env.association)
    world.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(sc.flight_time):
        world.step(expert(world))
    label_seconds = time.perf_counter() - t0
    return {"config": config, "grid": [sc.width, sc.height], "flight_time": sc.flight_time, "n_uavs": sc.n_uavs,
            "table_bytes": table_bytes(tb), "table_seconds": round(seconds, 3),
            "labels_per_second": round(n_envs * sc.flight_time / label_seconds)}


GREEDY_CONFIGS = ("paper_n3.toml", "fleet_n4.toml", "fleet_n8.toml", "city30_n3.toml")  # the N >= 3 configs


def greedy(config: str) -> dict:
    sc, cfg = scenario_of(config)
    t0 = time.perf_counter()
    bracket = certify(sc, cfg.env.association)
    bracket_seconds = time.perf_counter() - t0
    row = {"config": config, "n_uavs": sc.n_uavs, "lower": bracket.lower, "upper": bracket.upper,
           "lower_method": bracket.lower_method, "bracket_seconds": round(bracket_seconds, 3)}
    for name, follow in (("follow_lower", True), ("action_order", False)):
        expert = ResponseExpert(sc.n_uavs, cfg.env.association, follow_lower=follow)
        t0 = time.perf_counter()
        r = rollout(sc, expert, expected=True, association=cfg.env.association)
        row[name] = {"value": float(r.mean_sum_rate[0]), "of_lower": float(r.mean_sum_rate[0] / bracket.lower),
                     "of_upper": float(r.mean_sum_rate[0] / bracket.upper), "collisions": int(r.collisions.sum()),
                     "landed": bool(r.landed.all()), "seconds": round(time.perf_counter() - t0, 3)}
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results_experts.json"))
    args = ap.parse_args(argv)
    result = {"machine": machine(),
              "tables": [tables(c) for c in (("family_uniform_n1.toml", "paper_n2.toml") if args.quick else
                                             ("family_uniform_n1.toml", "paper_n2.toml", "family_city_n2.toml"))],
              "greedy": [] if args.quick else [greedy(c) for c in GREEDY_CONFIGS]}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "machine"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
