"""IPPO and MAPPO speed: env steps per minute, training included, and how close that is to the machine's limit.

    python -m benchmarks.bench_ppo [--quick] [--out benchmarks/results_ppo.json]

For each learner: paper_n2 (N = 2, the issue's 2 million env steps per minute), fleet_n8's map flown by
N = 1, 2, 4 and 8 UAVs, and the map-reading setting over a family of maps (family_uniform_n1, family_city_n2:
the conv encoder on the UAV-centred map, a pool of maps; `--quick` flies the first only, for IPPO, with a pool of 8). One "env step" is one t of one environment with all its UAVs (the budget unit of
summary.json's env_steps). Each figure is the median of `repeats` training calls of `rollouts` rollouts
each (one rollout = n_envs whole episodes and their update), after one warm-up call.

The limit: the world's own step rate at the same batch (random moves, no network), and the networks' forward
and backward at the update's minibatch size; and one update split into its rollout (acting) and its
update (the minibatch epochs), so that the profile says where the time goes; within the update, torch's profiler
gives each kind of operator's share (`OP_KINDS`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from uavbs_marl import experiment
from uavbs_marl.agents import registry
from uavbs_marl.envs.world import World
from uavbs_marl.machine import machine

ROOT = Path(__file__).resolve().parent.parent
LEARNERS = ("ippo", "mappo")


def steps_per_minute(kind: str, cfg, rollouts: int, repeats: int) -> dict:
    learner = registry.make_learner(kind, cfg)
    B, T = learner.cfg.n_envs, cfg.scenario.flight_time
    learner.train(B)  # warm-up: compiled world, allocator
    rates, collect, update = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        learner.train(rollouts * B)
        rates.append(rollouts * B * T / (time.perf_counter() - t0) * 60)
    for _ in range(repeats):  # the split of one rollout and its update
        t0 = time.perf_counter()
        buf, _ = learner._collect(None)
        t1 = time.perf_counter()
        learner._update(buf, 0.0, None)
        collect.append(t1 - t0)
        update.append(time.perf_counter() - t1)
    return {"env_steps_per_minute": float(np.median(rates)), "spread": [float(min(rates)), float(max(rates))],
            "rollout_s": float(np.median(collect)), "update_s": float(np.median(update)), "n_envs": B, "T": T,
            "update_profile": update_profile(learner)}


# where an update's time goes: torch's operators by kind (self time, so that no operator is counted twice)
OP_KINDS = {"matrix products": ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm", "aten::matmul",
                                "aten::convolution_backward", "aten::mkldnn_convolution", "aten::_convolution"),
            "activations": ("aten::tanh", "aten::tanh_backward", "aten::sigmoid", "aten::relu",
                            "aten::threshold_backward"),
            "row gathers": ("aten::index", "aten::gather", "aten::index_select", "aten::scatter_add_"),
            "copies": ("aten::copy_", "aten::cat", "aten::clone", "aten::contiguous")}


def update_profile(learner) -> dict:
    """One update under torch's profiler: the share of its operator time of each of `OP_KINDS`, the rest as
    "other" (softmax, losses, Adam, gradient clipping: many small operators)."""
    from torch.profiler import ProfilerActivity, profile

    buf, _ = learner._collect(None)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        learner._update(buf, 0.0, None)
    times = {e.key: e.self_cpu_time_total for e in prof.key_averages()}
    total = sum(times.values())
    shares = {kind: sum(times.get(op, 0.0) for op in ops) / total for kind, ops in OP_KINDS.items()}
    shares["other"] = 1.0 - sum(shares.values())
    return shares


def world_limit(cfg, n_envs: int, repeats: int) -> float:
    """Env steps per minute of the world alone at this batch (random moves drawn in advance)."""
    world = World(cfg.scenario, n_envs, cfg.env.association, cfg.env.reward_sharing)
    T, N = cfg.scenario.flight_time, cfg.scenario.n_uavs
    acts = np.random.default_rng(0).integers(0, 4, size=(T, n_envs, N))
    world.reset(seed=0)
    for t in range(T):
        world.step(acts[t])
    best = []
    for _ in range(repeats):
        world.reset()
        t0 = time.perf_counter()
        for t in range(T):
            world.step(acts[t])
            world.observations()
            world.action_masks()
        best.append(n_envs * T / (time.perf_counter() - t0) * 60)
    return float(np.median(best))


def network_limit(kind: str, cfg, repeats: int) -> dict:
    """Seconds of one forward and one forward + backward of actor and critic over a minibatch, in the update's
    chunks (`update_chunk` rows over all networks; 0: the whole minibatch at once)."""
    learner = registry.make_learner(kind, cfg)
    c = learner.cfg
    rows = c.n_envs * cfg.scenario.flight_time * cfg.scenario.n_uavs // learner.n_nets // c.minibatches
    step = min(rows, max(1, c.update_chunk // learner.n_nets)) if c.update_chunk else rows
    xa = torch.rand(learner.n_nets, rows, learner.actor_in)
    xc = torch.rand(learner.n_nets, rows, learner.critic_in)
    chunks = [slice(lo, lo + step) for lo in range(0, rows, step)]
    fwd, both = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with torch.no_grad():
            for s in chunks:
                learner.actor(xa[:, s]), learner.critic(xc[:, s])
        fwd.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for s in chunks:
            (learner.actor(xa[:, s]).sum() + learner.critic(xc[:, s]).sum()).backward()
        both.append(time.perf_counter() - t0)
    epochs_s = float(np.median(both)) * c.minibatches * c.epochs
    return {"minibatch_rows": rows, "forward_s": float(np.median(fwd)), "forward_backward_s": float(np.median(both)),
            "update_lower_bound_s": epochs_s}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_ppo", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny budgets: seconds (keeps the benchmark working)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_ppo.json")
    args = p.parse_args(argv)
    rollouts, repeats = (1, 1) if args.quick else (4, 3)
    n_envs = 64 if args.quick else None
    results = {"machine": machine(), "quick": args.quick, "runs": []}
    cases = [("paper_n2", None)] + [("fleet_n8", n) for n in (1, 2, 4, 8)]
    families = ["family_uniform_n1"] + ([] if args.quick else ["family_city_n2"])
    for kind in LEARNERS:
        for config, n in cases + [(f, None) for f in families if kind == "ippo" or not args.quick]:
            over = {"n_envs": n_envs} if n_envs else {}
            data = experiment.resolve(ROOT / "configs" / f"{config}.toml", agent=kind).to_dict()
            data[kind].update(over)
            if args.quick and "family" in data["scenario"]:
                data["env"]["map_pool"] = data["env"]["map_refresh"] = 8
            cfg = experiment.resolve(data, agent=kind, n_uavs=n)
            row = {"learner": kind, "config": config, "n_uavs": cfg.scenario.n_uavs,
                   **steps_per_minute(kind, cfg, rollouts, repeats),
                   "world_env_steps_per_minute": world_limit(cfg, getattr(cfg, kind).n_envs, repeats),
                   **network_limit(kind, cfg, repeats)}
            results["runs"].append(row)
            print(f"{kind:5s} {config:8s} N={row['n_uavs']}: {row['env_steps_per_minute'] / 1e6:6.2f} M env steps/min "
                  f"(world alone {row['world_env_steps_per_minute'] / 1e6:6.1f} M; rollout {row['rollout_s']:.2f} s, "
                  f"update {row['update_s']:.2f} s, its forward+backward floor {row['update_lower_bound_s']:.2f} s)",
                  flush=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
