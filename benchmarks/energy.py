"""Hovering and propulsion energy on configs/energy_n1.toml (issue 43 §2): what the optimum does, and its cost.

    python -m benchmarks.energy [--figure docs/energy_tradeoff.png]

Prints, for batteries from the least that flies the flight time home to none: the sum rate's exact optimum under
the battery (the DP over (t, x, y, steps in place)), its hovers and where, its energy and bits per joule; then the
most bits per joule (Dinkelbach's method) and the DP's time and table size. With --figure: bits per joule against
the sum rate, for those battery-constrained optima and for the flights of max sum R - lam E over lam (the
efficient frontier's supported points), with the two optima marked.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from uavbs_marl.config import load_config
from uavbs_marl.envs.energy import Energy, bits_per_joule, energy_needs
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.envs.world import STAY
from uavbs_marl.references.efficiency import max_bits_per_joule
from uavbs_marl.references.optimal import optimal_single, plan_battery, step_rates

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "energy_n1.toml"


def flown(sc, plan):
    r = rollout(sc, lambda w: np.broadcast_to(plan.actions[w.t], (w.n_envs, 1)))
    return float(r.mean_sum_rate[0]), float(r.energy[0, 0])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--figure", type=Path, default=None)
    args = p.parse_args(argv)
    base = load_config(CONFIG).scenario.expected
    e = base.energy
    T = base.flight_time
    free = base.replace(energy=Energy(**{**e.to_dict(), "budget_j": 0.0}))
    least = float(energy_needs(free)[0, T, 0, 0])
    full = T * e.step_energies(base.cell_size)[0]
    print(f"move {e.step_energies(base.cell_size)[0]:.3f} J, hover {e.step_energies(base.cell_size)[1]:.3f} J; "
          f"least energy home {least:.2f} J, the paper's flight (50 moves) {full:.2f} J")
    print("| battery (J) | sum rate (bit/s/Hz) | steps in place | where | energy (J) | bits per joule |")
    print("|---|---|---|---|---|---|")
    budgets = np.linspace(least, full, 25)
    points = []
    for budget in [*budgets, 0.0]:
        sc = free if budget == 0 else base.replace(energy=Energy(**{**e.to_dict(), "budget_j": float(budget)}))
        t0 = time.perf_counter()
        plan = optimal_single(sc)
        seconds = time.perf_counter() - t0
        rate, joules = flown(sc, plan)
        assert abs(rate - plan.value) <= 1e-9 * plan.value
        bpj = bits_per_joule(e, rate, T, joules)
        stays = plan.cells[1:][plan.actions == STAY]
        where = ", ".join(f"({x}, {y}) x {n}" for (x, y), n in zip(*np.unique(stays, axis=0, return_counts=True)))
        points.append((rate, bpj))
        if budget == 0 or budget in (budgets[0], budgets[6], budgets[12], budgets[18], budgets[-1]) or \
                abs(budget - e.budget_j) < 1e-9:
            print(f"| {'none' if budget == 0 else f'{budget:.1f}'} | {rate:.4f} | {len(stays)} | {where or '-'} | "
                  f"{joules:.1f} | {bpj:.1f} |")
    plan = optimal_single(base)
    rate, joules = flown(base, plan)
    stays = plan.cells[1:][plan.actions == STAY]
    where = ", ".join(f"({x}, {y}) x {n}" for (x, y), n in zip(*np.unique(stays, axis=0, return_counts=True)))
    print(f"| {e.budget_j:.1f} (energy_n1) | {rate:.4f} | {len(stays)} | {where} | {joules:.1f} | "
          f"{bits_per_joule(e, rate, T, joules):.1f} |")
    t0 = time.perf_counter()
    best = max_bits_per_joule(free)
    seconds = time.perf_counter() - t0
    stays = best.plan.cells[1:][best.plan.actions == STAY]
    cells = sorted({tuple(c) for c in stays.tolist()})
    print(f"most bits per joule, no battery: {best.bits_per_joule:.1f} bit/J at sum rate {best.mean_sum_rate:.4f}, "
          f"{best.energy_j:.1f} J, {len(stays)} steps in place at {cells}, {len(best.lambdas)} DPs, {seconds:.2f} s")
    best_b = max_bits_per_joule(base)
    print(f"most bits per joule, battery {e.budget_j:.0f} J: {best_b.bits_per_joule:.1f} bit/J at sum rate "
          f"{best_b.mean_sum_rate:.4f}, {best_b.energy_j:.1f} J")
    W, H = base.width, base.height
    print(f"the battery DP's table: (T + 1) x W x H x (T + 1) = {(T + 1) * W * H * (T + 1):,} values, "
          f"{(T + 1) * W * H * (T + 1) * 9 / 2**20:.1f} MiB (values and choices); one DP {seconds / len(best.lambdas):.3f} s")
    if args.figure is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        reward = np.ascontiguousarray(step_rates(free).sum(axis=1))
        front = []
        for lam in np.linspace(0.0, 1.3 * best.lambdas[-1], 40):
            pl = plan_battery(free, reward, 0, float(lam))
            front.append((lambda r, j: (r, bits_per_joule(e, r, T, j)))(*flown(free, pl)))
        fig, ax = plt.subplots(figsize=(6.0, 4.0))
        pts = np.array(points[:-1])
        ax.plot(pts[:, 0], pts[:, 1], "o-", ms=3, label="sum-rate optimum under a battery (least .. 498 J)")
        fr = np.array(sorted(set(front)))
        ax.plot(fr[:, 0], fr[:, 1], "s", ms=4, mfc="none", label="max sum R - lam E, lam from 0 to 1.3 lam*")
        ax.plot([points[-1][0]], [points[-1][1]], "k^", ms=8, label="sum-rate optimum, no battery (no hover)")
        ax.plot([best.mean_sum_rate], [best.bits_per_joule], "r*", ms=12, label="most bits per joule (Dinkelbach)")
        ax.set_xlabel("mean sum rate (bit/s/Hz)")
        ax.set_ylabel("bits per joule (B = 1 MHz)")
        ax.set_title("energy_n1: the paper's map, moves at 25 m/s, hover allowed")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        tmp = args.figure.with_suffix(".tmp.png")
        fig.savefig(tmp, dpi=110)
        tmp.replace(args.figure)
        print(f"written: {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
