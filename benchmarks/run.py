"""All benchmarks in one command; results in benchmarks/results.json, the scaling plot in docs/.

    python -m benchmarks.run            # full mode, for the README (15 min when last run whole; bench_ppo adds 4.5)
    python -m benchmarks.run --quick    # seconds to a minute: keeps the benchmarks working (CI)

Runs, in order: the environment (ParallelEnv, AEC, batched core, shadow map), the scaling of the
world with grid, users, obstacles and UAVs, the tabular learner's 800,000 paper episodes, the
DQN's 27,000 (wall time, time to 97 % of the optimum, peak memory), and every learner's training time
on fleet_n8's map flown by 1, 2, 4 and 8 UAVs (`bench_fleet`), and IPPO's and MAPPO's env steps per minute
beside the world's and the networks' own limits (`bench_ppo`). Each number is a median of repeats
with its spread, and the file records the machine it was measured on.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from uavbs_marl.machine import machine

HERE = Path(__file__).resolve().parent


def run(quick: bool, out_dir: Path, only: list[str] | None = None) -> dict:
    from . import bench_dqn, bench_env, bench_fleet, bench_ppo, bench_scaling, bench_tabular

    out_dir.mkdir(parents=True, exist_ok=True)
    flag = ["--quick"] if quick else []
    parts = {
        "env": (bench_env, out_dir / "results_env.json", []),
        "scaling": (bench_scaling, out_dir / "results_scaling.json",
                    [] if quick else ["--plot", str(HERE.parent / "docs" / "scaling.png")]),
        "tabular": (bench_tabular, out_dir / "results_tabular.json", []),
        "dqn": (bench_dqn, out_dir / "results_dqn.json", []),
        "fleet": (bench_fleet, out_dir / "results_fleet.json", []),
        "ppo": (bench_ppo, out_dir / "results_ppo.json", []),
    }
    result = {"quick": quick, "machine": machine()}
    earlier = out_dir / "results.json"
    if only and earlier.exists():
        # the tables' header says where the benchmarks read from earlier results were measured; the parts run now
        # record their own machine (bench_ppo's table names it)
        result.update({k: json.loads(earlier.read_text())[k] for k in ("quick", "machine")})
    for name, (mod, path, extra) in parts.items():
        if only and name not in only:
            if path.exists():
                result[name] = json.loads(path.read_text())
            continue
        print(f"== {name}", flush=True)
        if "--plot" in extra:
            Path(extra[1]).parent.mkdir(exist_ok=True)
        # One process per benchmark, so that each one's peak memory is its own.
        subprocess.run([sys.executable, "-m", mod.__name__] + flag + ["--out", str(path)] + extra,
                       check=True, cwd=HERE.parent)
        result[name] = json.loads(path.read_text())
    return result


def _m(d: dict, key: str, scale: float = 1.0, fmt: str = "{:,.0f}") -> str:
    r = d[key]
    return f"{fmt.format(r['median'] * scale)} ({fmt.format(r['min'] * scale)} - {fmt.format(r['max'] * scale)})"


def _learner_rows(name, episodes, median_wall, walls, median_frac, min_frac) -> list[str]:
    return [f"| {name}, {episodes:,} episodes: wall time | {median_wall:.2f} s "
            f"({min(walls):.2f} - {max(walls):.2f}, {len(walls)} seeds) |",
            f"| {name}: fraction of the optimum | {100 * median_frac:.2f} % (min {100 * min_frac:.2f} %) |"]


def table(res: dict) -> str:
    """The README's speed tables, from a results.json."""
    m = res["machine"]
    lines = [f"Measured on {m['cpu']} ({m['cores']} cores), {m['date']}, "
             f"{'quick' if res['quick'] else 'full'} mode; median (min - max) of repeats. "
             "Regenerate: `python -m benchmarks.run`, then `python -m uavbs_marl.docs --bench benchmarks/results.json`.", ""]
    env = res.get("env", {}).get("results")
    if env:
        lines += ["| environment | per second |", "|---|---|"]
        for n in (1, 2, 4, 8):
            if f"parallel_env_n{n}_steps_per_s" in env:
                lines.append(f"| ParallelEnv, N = {n} (env steps) | {_m(env, f'parallel_env_n{n}_steps_per_s')} |")
        for n in (1, 2, 4, 8):
            if f"aec_n{n}_agent_steps_per_s" in env:
                lines.append(f"| AEC env, N = {n} (agent steps) | {_m(env, f'aec_n{n}_agent_steps_per_s')} |")
        for b in (1, 64, 1024, 8192):
            lines.append(f"| batched core, B = {b} (UAV-steps) | {_m(env, f'batched_b{b}_uav_steps_per_s')} |")
        if "ratio_batched_b1024_to_parallel_env_n1" in env:
            lines.append(f"| batched (B = 1024) / ParallelEnv (N = 1), same run | "
                         f"{env['ratio_batched_b1024_to_parallel_env_n1']:,.0f} x |")
        lines.append(f"| shadow map, 30 x 30, 4 users, 4 obstacles | {_m(env, 'shadow_map_30x30_ms', fmt='{:.2f}')} ms |")
        lines.append("")
    tab = res.get("tabular")
    dqn = res.get("dqn")
    if tab or dqn:
        lines += ["| learning (paper scenario) | value |", "|---|---|"]
    if tab:
        lines += _learner_rows("tabular", tab["episodes"], tab["median_wall_s"], tab["wall_s"],
                               tab["median_fraction_of_optimum"], tab["min_fraction_of_optimum"])
        if "peak_rss_mb" in tab:
            lines.append(f"| tabular: peak memory (process) | {tab['peak_rss_mb']:.0f} MB |")
    if dqn:
        lines += _learner_rows("DQN", dqn["episodes"], dqn["median_train_wall_s"], dqn["train_wall_s"],
                               dqn["median_fraction_of_optimum"], dqn["min_fraction_of_optimum"])
        for r in dqn["runs"]:
            f = r.get("first_97pct") or {}
            if f:
                lines.append(f"| DQN seed {r['seed']}: first at 97 % of the optimum | episode {f.get('episode', '?'):,}, "
                             f"{f.get('train_s', float('nan')):.1f} s |")
        lines.append(f"| DQN: peak memory (process) | {dqn['peak_rss_mib']:.0f} MiB |")
    lines.append("")
    sc = res.get("scaling")
    if sc:
        lines += ["Scaling (base: 30 x 30 cells, 4 users, 4 obstacles, 1 UAV; one factor varied; batched step at "
                  f"B = {sc['n_envs']}):", "",
                  "| factor | value | step [ns / UAV-step] | shadow map [ms] | world memory [MB] |", "|---|---|---|---|---|"]
        for factor, rows in sc["factors"].items():
            for r in rows:
                lines.append(f"| {factor} | {r['value']} | {r['step_ns_per_uav_step']['median']:.1f} | "
                             f"{r['shadow_map_ms']['median']:.2f} | {r['world_bytes'] / 1e6:.2f} |")
        if (HERE.parent / "docs" / "scaling.png").exists():
            lines += ["", "![scaling](scaling.png)"]  # (the table lives in docs/benchmarks.md)
    if res.get("fleet"):
        lines += [""] + fleet_table(res["fleet"])
    if res.get("ppo"):
        lines += [""] + ppo_table(res["ppo"])
    return "\n".join(lines) + "\n"


def ppo_table(ppo: dict) -> list[str]:
    """IPPO's and MAPPO's env steps per minute, training included, beside the machine's limits at the same batch:
    the world alone (random moves) and the update's forward and backward passes alone."""
    m = ppo["machine"]
    profiled = any("update_profile" in r for r in ppo["runs"])  # (results of before 2026-12-23 have no profile)
    lines = [f"IPPO and MAPPO (`bench_ppo`, measured on {m['cpu']} ({m['cores']} cores), {m['date']}): env steps per "
             "minute, training included (rollout and update), one core, median (min - max) of "
             f"{'1 call of 1 rollout (quick)' if ppo['quick'] else '3 calls of 4 rollouts'}; "
             "beside it the world's own rate at the same batch and one rollout's split into acting and its update, "
             "with the update's floor (its minibatches' forward and backward passes alone)"
             + (", and where the update's time goes (torch's profiler, one update: each kind of operator's share of "
                "its operator time)" if profiled else "") + ":", "",
             "| learner | config | N | n_envs | env steps / min | world alone | rollout [s] | update [s] | update floor [s] |"
             + (" update: matrix products / activations / row gathers / copies / other |" if profiled else ""),
             "|---|---|---|---|---|---|---|---|---|" + ("---|" if profiled else "")]
    for r in ppo["runs"]:
        lo, hi = r["spread"]
        shares = r.get("update_profile")
        profile = (" / ".join(f"{100 * v:.0f} %" for v in shares.values()) if shares else "-") + " |"
        lines.append(f"| {r['learner']} | {r['config']} | {r['n_uavs']} | {r['n_envs']} | "
                     f"{r['env_steps_per_minute'] / 1e6:.2f} M ({lo / 1e6:.2f} - {hi / 1e6:.2f}) | "
                     f"{r['world_env_steps_per_minute'] / 1e6:.1f} M | {r['rollout_s']:.2f} | {r['update_s']:.2f} | "
                     f"{r['update_lower_bound_s']:.2f} |" + (f" {profile}" if profiled else ""))
    return lines


def fleet_table(fleet: dict) -> list[str]:
    """Each learner's seconds per 1,000 training episodes against N, and the growth over its smallest N,
    with the exponent a of growth = (N / N_0)^a from the smallest N to the largest."""
    ns = fleet["n_uavs"]
    reps = {r["s_per_1000_episodes"]["repeats"] for rows in fleet["learners"].values() for r in rows}
    lines = [f"Training time against the number of UAVs (`bench_fleet`: {fleet['config']}'s map flown by the first N "
             "of its UAVs, each learner with its goal setting; seconds per 1,000 episodes, median (min - max) of "
             f"{', '.join(map(str, sorted(reps)))} repeats, x: against the learner's smallest N):", "",
             "| learner | " + " | ".join(f"N = {n}" for n in ns) + " | a in (N / N_0)^a |",
             "|---|" + "---|" * len(ns) + "---|"]
    for learner, rows in fleet["learners"].items():
        by_n = {r["n_uavs"]: r for r in rows}
        cells = []
        for n in ns:
            r = by_n.get(n)
            cells.append("-" if r is None else f"{_m(r, 's_per_1000_episodes', fmt='{:.2f}')}, x {r['growth']:.1f}")
        first, last = rows[0], rows[-1]
        a = np.log(last["growth"]) / np.log(last["n_uavs"] / first["n_uavs"]) if len(rows) > 1 else float("nan")
        lines.append(f"| {learner} | " + " | ".join(cells) + f" | {a:.2f} |")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="seconds to a minute; results go to --out-dir")
    p.add_argument("--out-dir", type=Path, help="folder of the JSON files (default: benchmarks/, quick: a temp dir)")
    p.add_argument("--only", nargs="+", choices=("env", "scaling", "tabular", "dqn", "fleet", "ppo"),
                   help="run only these; the others are read from earlier results")
    args = p.parse_args(argv)
    if args.out_dir is None:
        import tempfile

        args.out_dir = Path(tempfile.mkdtemp(prefix="uavbs-bench-")) if args.quick else HERE
    result = run(args.quick, args.out_dir, args.only)
    path = args.out_dir / "results.json"
    path.write_text(json.dumps(result, indent=1))
    print(table(result))
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
