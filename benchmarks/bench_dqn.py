"""Benchmark of the Q-net learner (DQN) on the paper scenario: wall time of the paper's 27,000 episodes,
the fraction of the exact optimum the greedy policy reaches, and how soon it first reaches 97 %.

    python -m benchmarks.bench_dqn [--quick] [--repeats R] [--episodes E] [--eval-every K] [--out FILE]

Each repeat trains a fresh learner (seed = repeat index, default DQNConfig, CPU) in chunks of K
episodes (default 500); after each chunk the greedy policy is flown with expected rates (`rollout`,
expected=True) and compared with `optimal_single(...).value`. Reported per repeat: training wall time
(the evaluations are timed apart and left out), the final fraction of the optimum, the first episode
(and training time) at which the greedy policy reached 97 % of it, the learning curve (training sum
rate averaged over windows of K episodes, and at the points Fig. 3 gives), the greedy flight and its
Q-values at the start, and the process's peak resident memory (ru_maxrss).

--quick: one repeat of 5,400 episodes (the schedules then decay over 5,400 episodes: a shorter
schedule than the paper's, for a check that runs in about 20 s).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from uavbs_marl import Scenario
from uavbs_marl.agents.dqn import DQNConfig, DQNLearner
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.references.optimal import optimal_single

from .bench_tabular import behaviours

# Fig. 3's Q-net curve (episode: sum rate), read off the figure (/work/shared/paper/figures.md).
FIG3_QNET = {0: 1.00, 1_500: 0.75, 5_000: 1.30, 10_000: 1.36, 20_000: 1.36, 27_000: 1.36}


def run(seed: int, episodes: int, eval_every: int, opt: float) -> dict:
    sc = Scenario.paper()
    cfg = DQNConfig(episodes=episodes)
    learner = DQNLearner(sc, cfg, seed=seed)
    logs = {}
    evals = []
    train_s = 0.0
    first97 = None
    while learner.episode < episodes:
        t0 = time.perf_counter()
        m = learner.train(min(eval_every, episodes - learner.episode))
        train_s += time.perf_counter() - t0
        for k, v in m.items():
            logs.setdefault(k, []).append(v)
        frac = float(rollout(sc, learner.policy, expected=True).mean_sum_rate[0]) / opt
        evals.append({"episode": learner.episode, "train_s": round(train_s, 2), "fraction": round(frac, 5),
                      "training_sum_rate": round(float(m["mean_sum_rate"].mean()), 4)})
        if first97 is None and frac >= 0.97:
            first97 = {"episode": learner.episode, "train_s": train_s}
        print(f"  seed {seed} episode {learner.episode:6d}  {train_s:6.1f} s  greedy {100 * frac:6.2f} %  "
              f"training sum rate {m['mean_sum_rate'].mean():.3f}  eps {m['epsilon'][-1]:.4f}  "
              f"lr {m['step_size'][-1]:.2e}  loss {np.nanmean(m['loss']):.4f}", flush=True)
    logs = {k: np.concatenate(v) for k, v in logs.items()}
    r = rollout(sc, learner.policy, expected=True)
    rate = logs["mean_sum_rate"]
    fig3 = {str(e): float(rate[max(0, e - 250):e + 250].mean()) for e in FIG3_QNET if e < episodes}
    fig3[str(min(episodes, 27_000))] = float(rate[-500:].mean())
    return {
        "seed": seed,
        "train_wall_s": train_s,
        "episodes_per_s": episodes / train_s,
        "gradient_steps": learner.grad_steps,
        "greedy_expected_mean_sum_rate": float(r.mean_sum_rate[0]),
        "fraction_of_optimum": float(r.mean_sum_rate[0] / opt),
        "first_97pct": first97,
        "landed": bool(r.landed[0]),
        "greedy_safety_activations": int(r.safety.sum()),
        "greedy_bumps": int(r.bumps.sum()),
        "cells": r.cells[0, :, 0].tolist(),
        "q_start": learner.q_values(np.zeros(3, dtype=np.float32)).tolist(),
        "behaviours": behaviours(sc, r.cells[0, :, 0], int(r.safety.sum())),
        "training_curve_at_fig3_points": fig3,
        "training_curve_windows": {str(e["episode"]): e["training_sum_rate"] for e in evals},
        "greedy_fraction_during_training": {str(e["episode"]): e["fraction"] for e in evals},
        "training_safety_last_500": float(logs["safety"][-500:].mean()),
        "training_bumps_last_500": float(logs["bumps"][-500:].mean()),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one repeat of 5,400 episodes")
    ap.add_argument("--repeats", type=int, default=None, help="fresh learners (seeds 0..R-1); default 2, quick 1")
    ap.add_argument("--episodes", type=int, default=None, help="episodes per learner; default 27,000, quick 5,400")
    ap.add_argument("--eval-every", type=int, default=500, help="episodes between greedy evaluations")
    ap.add_argument("--out", default="benchmarks/results_dqn.json")
    args = ap.parse_args(argv)
    episodes = args.episodes or (5_400 if args.quick else 27_000)
    repeats = args.repeats or (1 if args.quick else 2)

    sc = Scenario.paper()
    opt = optimal_single(sc).value
    t0 = time.perf_counter()
    DQNLearner(sc, DQNConfig(episodes=20)).train(20)  # compile or load the world's kernels, warm torch
    warmup = time.perf_counter() - t0

    runs = []
    for seed in range(repeats):
        res = run(seed, episodes, args.eval_every, opt)
        runs.append(res)
        f97 = res["first_97pct"]
        print(f"seed {seed}: {res['train_wall_s']:.1f} s for {episodes} episodes, greedy "
              f"{100 * res['fraction_of_optimum']:.2f} % of the optimum {opt:.5f}; first >= 97 % at "
              + (f"episode {f97['episode']} ({f97['train_s']:.1f} s)" if f97 else "never"), flush=True)

    walls = [r["train_wall_s"] for r in runs]
    fracs = [r["fraction_of_optimum"] for r in runs]
    result = {
        "benchmark": "DQN (Q-net), paper scenario (15 x 15, T = 50, fading), CPU",
        "episodes": episodes,
        "repeats": repeats,
        "config": asdict(DQNConfig(episodes=episodes)),
        "optimum": opt,
        "warmup_s": warmup,
        "median_train_wall_s": statistics.median(walls),
        "train_wall_s": walls,
        "median_fraction_of_optimum": statistics.median(fracs),
        "min_fraction_of_optimum": min(fracs),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "fig3_qnet_curve": {str(k): v for k, v in FIG3_QNET.items()},
        "runs": runs,
        "machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
                    "python": platform.python_version(), "processor": platform.processor() or platform.machine()},
    }
    out = Path(args.out)
    out.write_text(json.dumps(result, indent=1))
    print(f"median {result['median_train_wall_s']:.1f} s, median fraction {100 * result['median_fraction_of_optimum']:.2f} %, "
          f"peak RSS {result['peak_rss_mib']:.0f} MiB -> {out}")
    return result


if __name__ == "__main__":
    main()
