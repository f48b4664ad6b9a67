"""DAgger's env steps a minute (uavbs_marl/agents/imitation.py), and where its time goes: the expert's labels, the
rollout (the world and the learner's own moves), the gradient steps.

    python -m benchmarks.bench_dagger [--quick] [--out benchmarks/results_dagger.json]

Measured: `family_uniform_n1` with the map-centred view (configs/imitation/family_uniform_n1_dagger.toml's rounds:
256 episodes, 150 gradient steps of 256 rows; family_uniform_n1_dagger_regret.toml's, the cost-sensitive loss;
family_uniform_n1_dagger_fast.toml's, the same with 512 episodes and 36 gradient steps a round)
and `paper_n2` with the position view (the learner's defaults), two rounds each after one round of warm-up
(numba's compilation, the first map's tables), on one torch thread. Besides the wall time, the process's CPU time
(`cpu_seconds`, `env_steps_per_cpu_minute`): on a shared machine the wall time counts the other jobs' share too.
--quick: one round of 16 episodes and 5 gradient steps each, for a check that the benchmark runs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from uavbs_marl.experiment import make_learner, resolve
from uavbs_marl.machine import machine

HERE = Path(__file__).resolve().parent
CONFIGS = HERE.parent / "configs"
CASES = {"family_uniform_n1": CONFIGS / "imitation" / "family_uniform_n1_dagger.toml",
         "family_uniform_n1 (regret loss)": CONFIGS / "imitation" / "family_uniform_n1_dagger_regret.toml",
         "family_uniform_n1 (regret loss, 512 a round, 36 gradient steps)":
             CONFIGS / "imitation" / "family_uniform_n1_dagger_fast.toml",
         "paper_n2": CONFIGS / "paper_n2.toml"}


def measure(name: str, quick: bool) -> dict:
    cfg = resolve(CASES[name], agent="dagger")
    if quick:
        data = cfg.to_dict()
        cfg = resolve({**data, "dagger": {**data["dagger"], "n_envs": 16, "gradient_steps": 5}})
    learner = make_learner("dagger", cfg)
    B, T = learner.cfg.n_envs, cfg.resolved_scenario().flight_time
    learner.train(B)  # warm-up
    learner.seconds = dict.fromkeys(learner.seconds, 0.0)
    rounds = 1 if quick else 2
    t0, c0 = time.perf_counter(), time.process_time()
    learner.train(rounds * B)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = rounds * B * T
    return {"config": name, "observation": cfg.env.observation, "n_envs": B,
            "gradient_steps": learner.cfg.gradient_steps, "env_steps": steps, "seconds": round(wall, 3),
            "env_steps_per_minute": round(steps / wall * 60), "cpu_seconds": round(cpu, 3),
            "env_steps_per_cpu_minute": round(steps / cpu * 60),
            "without_gradient_steps_per_minute": round(steps / (learner.seconds["expert"] + learner.seconds["rollout"]) * 60),
            "share": {k: round(v / wall, 3) for k, v in learner.seconds.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results_dagger.json"))
    args = ap.parse_args(argv)
    result = {"machine": machine(), "runs": [measure(name, args.quick) for name in CASES]}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["runs"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
