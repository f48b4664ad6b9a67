"""Speed of the environment: the PettingZoo faces, the batched compiled core and the shadow map.

    python -m benchmarks.bench_env            # full (about a minute)
    python -m benchmarks.bench_env --quick    # a few seconds
    python -m benchmarks.bench_env --out path.json

Each figure is the median over several repeats of a timed block, with the spread (min and max
over the repeats). Random actions are drawn before the clock starts, so only the env is timed.
Targets (from the issue): ParallelEnv N = 1 >= 20,000 steps/s; batched core >= 5M UAV-steps/s at
B = 1024; shadow map of a 30 x 30 scenario with 4 users and 4 obstacles < 50 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

TARGETS = {"parallel_env_n1_steps_per_s": 20_000, "batched_b1024_uav_steps_per_s": 5e6, "shadow_map_30x30_ms": 50.0}


def summarize(values):
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "repeats": len(values)}


def repeat(block, repeats):
    """Run `block()` (returns (work units, seconds)) `repeats` times; rates in units per second."""
    rates = []
    for _ in range(repeats):
        work, sec = block()
        rates.append(work / sec)
    return summarize(rates)


def bench_parallel(n_uavs, episodes, repeats):
    """ParallelEnv.step calls per second (one call moves all N UAVs), resets included."""
    from uavbs_marl.envs import uavbs_v0

    env = uavbs_v0.parallel_env(n_uavs=n_uavs)
    T = env.scenario.flight_time
    rng = np.random.default_rng(0)
    plan = [[dict(zip(env.possible_agents, map(int, row))) for row in rng.integers(0, 4, (T, n_uavs))]
            for _ in range(8)]
    env.reset(seed=0)
    for acts in plan[0]:  # warm up (compiled kernels loaded)
        env.step(acts)

    def block():
        t0 = time.perf_counter()
        for e in range(episodes):
            env.reset()
            for acts in plan[e % 8]:
                env.step(acts)
        return episodes * T, time.perf_counter() - t0

    return repeat(block, repeats)


def bench_aec(n_uavs, episodes, repeats):
    """AEC env.step calls per second (one call is one agent's move; N calls make one world step)."""
    from uavbs_marl.envs import uavbs_v0

    env = uavbs_v0.env(n_uavs=n_uavs)
    T = env.unwrapped.scenario.flight_time
    moves = np.random.default_rng(0).integers(0, 4, 8 * T * n_uavs).tolist()

    def block():
        t0 = time.perf_counter()
        calls = 0
        for _ in range(episodes):
            env.reset()
            for agent in env.agent_iter():
                term, trunc = env.terminations[agent], env.truncations[agent]
                env.step(None if term or trunc else moves[calls % len(moves)])
                calls += 1
        return calls, time.perf_counter() - t0

    block()  # warm up
    return repeat(block, repeats)


def bench_batched(n_envs, n_uavs, min_steps, repeats):
    """UAV-steps per second of the compiled `step_batch` over B envs (the learners' fast path)."""
    from uavbs_marl import Scenario
    from uavbs_marl.envs.world import World, step_batch

    sc = Scenario.paper().with_n_uavs(n_uavs)
    world = World(sc, n_envs)
    world.reset(seed=0)
    T = sc.flight_time
    actions = np.random.default_rng(0).integers(0, 4, (T, n_envs, n_uavs)).astype(np.int64)
    steps = max(T, -(-min_steps // n_envs // T) * T)  # whole episodes, at least min_steps env-steps
    state, static, out = world.state, world.static, world.out
    step_batch(actions[0], state, static, out)  # warm up

    def block():
        world.reset()
        t0 = time.perf_counter()
        for s in range(steps):
            if s % T == 0 and s:
                state.t[:] = 0  # new episode (positions are home again at t = T)
            step_batch(actions[s % T], state, static, out)
        return steps * n_envs * n_uavs, time.perf_counter() - t0

    return repeat(block, repeats)


def bench_shadow(repeats):
    """Milliseconds for the exact shadow map of fresh 30 x 30 scenarios (4 users, 4 obstacles)."""
    from uavbs_marl import Scenario
    from uavbs_marl.envs.shadow import shadow_map

    scs = [Scenario.random(30, 30, 4, 4, seed=s) for s in range(repeats)]
    args = [(s.width, s.height, s.cell_size, s.altitude, s.users, s.obstacles) for s in scs]
    shadow_map(*args[0])  # warm up
    ms = []
    for a in args:
        t0 = time.perf_counter()
        shadow_map(*a)
        ms.append((time.perf_counter() - t0) * 1e3)
    return summarize(ms)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="short runs (seconds), for a smoke check")
    p.add_argument("--out", default="benchmarks/results_env.json", help="where to write the JSON results")
    args = p.parse_args(argv)
    q = args.quick
    reps = 3 if q else 7
    res = {}

    def show(name, r, unit):
        res[name] = r
        print(f"{name:40s} {r['median']:14,.1f} {unit}  (min {r['min']:,.1f}, max {r['max']:,.1f}, "
              f"{r['repeats']} repeats)", flush=True)

    for n in (1, 2, 4, 8):
        show(f"parallel_env_n{n}_steps_per_s", bench_parallel(n, 20 if q else 100, reps), "steps/s")
    for n in (1, 2, 4, 8):
        show(f"aec_n{n}_agent_steps_per_s", bench_aec(n, 10 if q else 50, reps), "agent-steps/s")
    for b in (1, 64, 1024, 8192):
        show(f"batched_b{b}_uav_steps_per_s", bench_batched(b, 1, 20_000 if q else 200_000, reps), "UAV-steps/s")
    show("batched_b1024_n4_uav_steps_per_s", bench_batched(1024, 4, 20_000 if q else 200_000, reps), "UAV-steps/s")
    show("shadow_map_30x30_ms", bench_shadow(5 if q else 20), "ms")
    # The batched fast path against the PettingZoo path, both measured in this run (UAV-steps/s, N = 1).
    res["ratio_batched_b1024_to_parallel_env_n1"] = (res["batched_b1024_uav_steps_per_s"]["median"]
                                                     / res["parallel_env_n1_steps_per_s"]["median"])
    print(f"batched (B = 1024) / ParallelEnv (N = 1): {res['ratio_batched_b1024_to_parallel_env_n1']:,.0f} x")

    checks = {
        "parallel_env_n1_steps_per_s": res["parallel_env_n1_steps_per_s"]["median"] >= TARGETS["parallel_env_n1_steps_per_s"],
        "batched_b1024_uav_steps_per_s": res["batched_b1024_uav_steps_per_s"]["median"] >= TARGETS["batched_b1024_uav_steps_per_s"],
        "shadow_map_30x30_ms": res["shadow_map_30x30_ms"]["median"] < TARGETS["shadow_map_30x30_ms"],
    }
    for k, ok in checks.items():
        print(f"target {k}: {'met' if ok else 'MISSED'} ({TARGETS[k]:,})")
    import numba

    doc = {
        "quick": q,
        "results": res,
        "targets": TARGETS,
        "targets_met": checks,
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "numpy": np.__version__, "numba": numba.__version__, "cpu_count": os.cpu_count(),
                    "processor": platform.processor()},
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {out}")
    return doc


if __name__ == "__main__":
    main()
