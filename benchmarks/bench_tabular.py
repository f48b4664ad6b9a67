"""Benchmark of the tabular Q-learner on the paper scenario: wall time of the paper's 800,000 episodes
and the fraction of the exact optimum the greedy policy reaches, plus the Section VI behaviours.

    python -m benchmarks.bench_tabular [--quick] [--repeats R] [--episodes E] [--out FILE]

Each repeat trains a fresh learner (seed = repeat index) for E episodes in one `train` call, after
one warm-up run that compiles the loop (numba caches it on disk, so later runs skip compilation).
Reported: median and all wall times, world steps per second, and per repeat the greedy policy's
expected mean sum rate (rollout with expected=True) over the optimum, the learned flight, and checks
of the four behaviours of Section VI. --quick: 100,000 episodes, 2 repeats (for CI; the fraction is
then that of a shorter schedule, not the paper's).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import time
from pathlib import Path

import numpy as np

from uavbs_marl import Scenario
from uavbs_marl.agents.tabular import TabularConfig, TabularLearner
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.references.optimal import optimal_single

# Fig. 3's Q-table curve (episode: sum rate), read off the figure (/work/shared/paper/figures.md).
FIG3_TABLE = {20_000: 0.92, 40_000: 1.05, 60_000: 1.14, 80_000: 1.19, 100_000: 1.22, 120_000: 1.25, 140_000: 1.27}


def behaviours(sc: Scenario, cells: np.ndarray, safety: int) -> dict:
    """The four things Section VI says the learned trajectory shows, measured on the greedy flight.

    The best region: cells within 2 % of the best expected sum rate. Shadow: the flight cannot avoid
    every shadowed cell (the landing cell and its neighbours are shadowed for one user), so its
    shadowed steps are compared with those of the exact optimum's flight.
    """
    T = sc.flight_time
    R = sc.expected_rate_map().sum(axis=0)
    shadow = sc.shadow_map()
    any_shadow, both_shadow = shadow.any(axis=0), shadow.all(axis=0)
    dist = sc.distance_home[0]
    region = R >= 0.98 * R[sc.free_mask].max()
    path = [tuple(int(v) for v in c) for c in cells]
    in_region = [t for t, c in enumerate(path) if region[c]]
    opt_path = [tuple(int(v) for v in c) for c in optimal_single(sc).cells]
    shadowed = int(sum(bool(any_shadow[c]) for c in path[1:]))
    opt_shadowed = int(sum(bool(any_shadow[c]) for c in opt_path[1:]))
    out = {"shadowed_steps": shadowed, "shadowed_steps_of_optimum": opt_shadowed,
           "steps_shadowed_for_both_users": int(sum(bool(both_shadow[c]) for c in path[1:])),
           "avoids_shadow": shadowed <= opt_shadowed and not any(both_shadow[c] for c in path),
           "returns_in_time": path[-1] == tuple(sc.landing[0]) and safety == 0, "safety_activations": int(safety)}
    if not in_region:
        return out | {"short_path_to_best_region": False, "circles_in_best_region": False}
    t_in, t_out = in_region[0], in_region[-1]
    stay = path[t_in:t_out + 1]
    return out | {
        "reaches_best_region_at": t_in,
        "short_path_to_best_region": t_in == int(dist[path[t_in]]),
        "leaves_best_region_at": t_out,
        "short_path_home": T - t_out == int(dist[path[t_out]]),
        "cells_while_circling": sorted(set(stay)),
        "circles_in_best_region": all(region[c] for c in stay),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="100,000 episodes, 2 repeats")
    ap.add_argument("--repeats", type=int, default=None, help="fresh learners (seeds 0..R-1); default 5, quick 2")
    ap.add_argument("--episodes", type=int, default=None, help="episodes per learner; default 800,000, quick 100,000")
    ap.add_argument("--out", default="benchmarks/results_tabular.json")
    args = ap.parse_args(argv)
    episodes = args.episodes or (100_000 if args.quick else 800_000)
    repeats = args.repeats or (2 if args.quick else 5)

    sc = Scenario.paper()
    cfg = TabularConfig(episodes=episodes)
    opt = optimal_single(sc).value
    t0 = time.perf_counter()
    TabularLearner(sc, TabularConfig(episodes=10)).train(10)  # compile (or load the cache)
    warmup = time.perf_counter() - t0

    runs = []
    for seed in range(repeats):
        lr = TabularLearner(sc, cfg, seed=seed)
        t0 = time.perf_counter()
        m = lr.train(episodes)
        wall = time.perf_counter() - t0
        r = rollout(sc, lr.policy, expected=True)
        curve = {str(e): float(m["mean_sum_rate"][max(0, e - 1000):e + 1000].mean())
                 for e in FIG3_TABLE if e < episodes}
        runs.append({
            "seed": seed,
            "wall_s": wall,
            "steps_per_s": episodes * sc.flight_time / wall,
            "greedy_expected_mean_sum_rate": float(r.mean_sum_rate[0]),
            "fraction_of_optimum": float(r.mean_sum_rate[0] / opt),
            "landed": bool(r.landed[0]),
            "cells": r.cells[0, :, 0].tolist(),
            "q_start": lr.q_values(0, 0, 0, 0).tolist(),
            "behaviours": behaviours(sc, r.cells[0, :, 0], int(r.safety.sum())),
            "training_sum_rate_last_1pct": float(m["mean_sum_rate"][-max(1, episodes // 100):].mean()),
            "training_curve_at_fig3_points": curve,
        })
        print(f"seed {seed}: {wall:.2f} s ({episodes * sc.flight_time / wall / 1e6:.1f} M steps/s), "
              f"greedy {r.mean_sum_rate[0]:.5f} = {100 * r.mean_sum_rate[0] / opt:.2f} % of the optimum {opt:.5f}")

    walls = [r["wall_s"] for r in runs]
    fracs = [r["fraction_of_optimum"] for r in runs]
    result = {
        "benchmark": "tabular Q-learning, paper scenario (15 x 15, T = 50, fading), single thread",
        "episodes": episodes,
        "steps": episodes * sc.flight_time,
        "repeats": repeats,
        "config": {k: getattr(cfg, k) for k in ("alpha", "gamma", "epsilon_decay", "q_init", "share_parameters")},
        "q_init_used": TabularLearner(sc, cfg).q_init,
        "optimum": opt,
        "compile_or_cache_load_s": warmup,
        "median_wall_s": statistics.median(walls),
        "wall_s": walls,
        "median_steps_per_s": statistics.median(r["steps_per_s"] for r in runs),
        "median_fraction_of_optimum": statistics.median(fracs),
        "min_fraction_of_optimum": min(fracs),
        "fig3_table_curve": {str(k): v for k, v in FIG3_TABLE.items()},
        "runs": runs,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count()},
        # peak resident memory of this process (Linux reports KiB): the tables, the world, numba
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    print(f"median {result['median_wall_s']:.2f} s for {episodes:,} episodes; fraction of optimum: median "
          f"{result['median_fraction_of_optimum']:.4f}, min {result['min_fraction_of_optimum']:.4f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
