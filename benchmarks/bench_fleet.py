"""How each learner's training time grows with the number of UAVs on one map: seconds per 1,000 episodes.

    python -m benchmarks.bench_fleet [--quick] [--out benchmarks/results_fleet.json]

The map is fleet_n8's (40 x 40 cells, 16 users in eight clusters, four towers, T = 60), flown by N = 1, 2, 4
and 8 UAVs: the first N of its landing cells, as `train --n-uavs` takes them. Each learner trains with its
goal setting (configs/sweep.toml's [goal]: difference rewards for the table and the DQN, the team reward for
VDN and QMIX, which run from N = 2) and the schedules of a goal run (its episodes at the default budget), so
the timed episodes are the first ones of a goal run. A fresh learner per repeat (seed = repeat index) first
trains a warm-up (the table: the compile of its loop; the networks: one rollout, which fills the replay
memory to the first gradient step), then the timed episodes, on one core. Reported: the median of the
repeats with min and max, and the growth against the learner's smallest N.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from uavbs_marl.agents import registry
from uavbs_marl.config import config_from_dict, load_config
from uavbs_marl.plans import GOAL, PLAN_FILE, load_plan

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "fleet_n8.toml"
N_UAVS = (1, 2, 4, 8)
LEARNERS = ("tabular", "dqn", "vdn", "qmix")
# Timed episodes per repeat (the networks' are multiples of their 20 parallel episodes): full mode fits in
# about 4 minutes on one core, quick in seconds.
EPISODES = {"full": {"tabular": 10_000, "dqn": 200, "vdn": 200, "qmix": 200},
            "quick": {"tabular": 1_000, "dqn": 20, "vdn": 20, "qmix": 20}}
REPEATS = {"full": 3, "quick": 1}


def experiment(learner: str, n_uavs: int, seed: int):
    """fleet_n8's config flown by n_uavs UAVs, with the learner's goal setting and goal-run episodes."""
    plan = load_plan(PLAN_FILE)
    data = load_config(CONFIG).to_dict()
    for section, values in plan.changes(GOAL, learner).items():
        data[section].update(values)
    data["env"]["n_uavs"] = n_uavs
    data["train"].update({"agent": learner, "seed": seed, "device": "cpu"})
    data[learner]["episodes"] = plan.goal_episodes["default"][learner]
    return config_from_dict(data)


def time_learner(learner: str, n_uavs: int, episodes: int, repeats: int) -> dict:
    walls = []
    for seed in range(repeats):
        cfg = experiment(learner, n_uavs, seed)
        agent = registry.make_learner(learner, cfg)
        agent.train(getattr(agent.cfg, "n_envs", 1_000))  # warm-up: compile, or the first rollout
        t0 = time.perf_counter()
        agent.train(episodes)
        walls.append(time.perf_counter() - t0)
    per_1000 = np.asarray(walls) * 1_000 / episodes
    return {"n_uavs": n_uavs, "episodes": episodes, "wall_s": [round(w, 6) for w in walls],
            "s_per_1000_episodes": {"median": float(np.median(per_1000)), "min": float(per_1000.min()),
                                    "max": float(per_1000.max()), "repeats": repeats}}


def run(quick: bool) -> dict:
    mode = "quick" if quick else "full"
    torch.set_num_threads(1)
    out = {}
    for learner in LEARNERS:
        rows = []
        for n in N_UAVS:
            if n < 2 and learner in load_plan(PLAN_FILE).multi_uav_only:
                continue  # with one UAV the mix is the UAV's value: the DQN
            r = time_learner(learner, n, EPISODES[mode][learner], REPEATS[mode])
            rows.append(r)
            print(f"{learner:8s} N = {n}: {r['s_per_1000_episodes']['median']:8.3f} s per 1,000 episodes", flush=True)
        base = rows[0]["s_per_1000_episodes"]["median"]
        for r in rows:
            r["growth"] = r["s_per_1000_episodes"]["median"] / base
        out[learner] = rows
    return {"config": CONFIG.stem, "n_uavs": list(N_UAVS), "learners": out}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_fleet", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results_fleet.json"))
    args = p.parse_args(argv)
    result = run(args.quick)
    args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
