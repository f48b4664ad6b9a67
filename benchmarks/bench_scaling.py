"""How the world's costs grow with the grid, the users, the obstacles and the UAVs.

    python -m benchmarks.bench_scaling [--quick] [--out benchmarks/results_scaling.json] [--plot FILE]

For each factor, from a base of a 30 x 30 grid, 4 users, 4 obstacles and 1 UAV, one factor varies:
grid side 15, 30, 60, 120; users 2..64; obstacles 1..32; UAVs 1..8. Measured: the batched step
(ns per UAV-step at B = 1024, fading on), the shadow-map computation (ms) and the memory the world
needs (bytes of its precomputed arrays plus the shadow map). Each time is the median of several
repeats, with the min and max.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from uavbs_marl import Scenario
from uavbs_marl.envs.shadow import shadow_map
from uavbs_marl.envs.world import World, step_batch

BASE = {"side": 30, "users": 4, "obstacles": 4, "uavs": 1}
FACTORS = {
    "side": [15, 30, 60, 120],
    "users": [2, 4, 8, 16, 32, 64],
    "obstacles": [1, 2, 4, 8, 16, 32],
    "uavs": [1, 2, 4, 8],
}


def scenario_for(side, users, obstacles, uavs) -> Scenario:
    return Scenario.random(side, side, n_users=users, n_obstacles=obstacles, seed=7, n_uavs=uavs,
                           max_obstacle_side=max(2, side // 10), flight_time=2 * side)


def stats(samples) -> dict:
    a = np.asarray(samples)
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()), "repeats": len(a)}


def measure(sc: Scenario, repeats: int, n_envs: int, steps: int) -> dict:
    shadow = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        shadow_map(sc.width, sc.height, sc.cell_size, sc.altitude, sc.users, sc.obstacles)
        shadow.append((time.perf_counter() - t0) * 1e3)
    world = World(sc, n_envs)
    world.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 4, size=(steps, n_envs, sc.n_uavs))
    step_batch(actions[0], world.state, world.static, world.out)  # compile outside the timing
    step_ns = []
    for _ in range(repeats):
        world.reset(seed=0)
        t0 = time.perf_counter()
        for t in range(steps):
            step_batch(actions[t], world.state, world.static, world.out)
        step_ns.append((time.perf_counter() - t0) * 1e9 / (steps * n_envs * sc.n_uavs))
    memory = sum(np.asarray(a).nbytes for a in world.static if isinstance(a, np.ndarray)) + sc.shadow_map().nbytes
    return {"shadow_map_ms": stats(shadow), "step_ns_per_uav_step": stats(step_ns), "world_bytes": int(memory)}


def run(quick: bool) -> dict:
    repeats, n_envs, steps = (3, 256, 10) if quick else (7, 1024, 50)
    factors = {k: v[:2] for k, v in FACTORS.items()} if quick else FACTORS
    out = {}
    for factor, values in factors.items():
        rows = []
        for v in values:
            p = dict(BASE, **{factor: v})
            m = measure(scenario_for(p["side"], p["users"], p["obstacles"], p["uavs"]), repeats, n_envs, steps)
            rows.append({"value": v, **m})
            print(f"{factor:9s} {v:4d}: step {m['step_ns_per_uav_step']['median']:7.1f} ns/UAV-step, "
                  f"shadow map {m['shadow_map_ms']['median']:8.3f} ms, world {m['world_bytes'] / 1e6:7.2f} MB",
                  flush=True)
        out[factor] = rows
    return {"base": BASE, "n_envs": n_envs, "steps": steps, "factors": out}


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {"side": "grid side [cells]", "users": "users K", "obstacles": "obstacles M", "uavs": "UAVs N"}
    fig, axes = plt.subplots(3, 4, figsize=(14, 8.5), sharex="col")
    for j, (factor, rows) in enumerate(result["factors"].items()):
        x = [r["value"] for r in rows]
        for i, (key, name) in enumerate([("step_ns_per_uav_step", "step [ns / UAV-step]"),
                                         ("shadow_map_ms", "shadow map [ms]")]):
            med = np.array([r[key]["median"] for r in rows])
            lo = np.array([r[key]["min"] for r in rows])
            hi = np.array([r[key]["max"] for r in rows])
            axes[i, j].errorbar(x, med, yerr=[med - lo, hi - med], marker="o", capsize=3)
            axes[i, j].set_ylabel(name)
        axes[2, j].plot(x, [r["world_bytes"] / 1e6 for r in rows], marker="o")
        axes[2, j].set_ylabel("world memory [MB]")
        axes[2, j].set_xlabel(labels[factor])
        for i in range(3):
            axes[i, j].set_xscale("log", base=2)
            axes[i, j].grid(alpha=0.3)
    fig.suptitle("Scaling of the world (median of repeats, bars: min to max)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_scaling", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results_scaling.json"))
    p.add_argument("--plot", type=Path, help="write the scaling plot (PNG) here")
    args = p.parse_args(argv)
    result = run(args.quick)
    args.out.write_text(json.dumps(result, indent=1))
    if args.plot:
        plot(result, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
