"""How fast the references are certified, and how the gap closes with the bound's iterations.

    python -m benchmarks.bench_reference [--quick] [--out benchmarks/results_reference.json]

Per multi-UAV config (association max_snr): the old reference (iterated best response, its value and
time), `certify`'s bracket computed from scratch (no cache; lower, upper, gap, methods, seconds), and for
the Lagrangian bound the gap after 1, 5, 10, 25, 50, 100, 200 and 400 iterations with the seconds it took
(target gap 0: the bound runs its 400 iterations). On the N = 2 configs the bound runs beside the exact
joint DP, to show how tight it is against a known optimum. One process, one core (the solvers are
single-threaded), after a warm-up that compiles the solvers. Quick mode: paper_n3 and paper_n2, 50 iterations.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from uavbs_marl import Scenario
from uavbs_marl.config import load_config
from uavbs_marl.machine import machine
from uavbs_marl.references.bracket import certify, lagrangian_bracket
from uavbs_marl.references.joint import best_response

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
FULL = ("paper_n2", "clusters_n2", "paper_n3", "city30_n3", "fleet_n4", "fleet_n8")
QUICK = ("paper_n2", "paper_n3")
CHECKPOINTS = (1, 5, 10, 25, 50, 100, 200, 400)


def measure(name: str, iterations: int) -> dict:
    cfg = load_config(CONFIGS / f"{name}.toml")
    sc, assoc = cfg.scenario, cfg.env.association
    t0 = time.perf_counter()
    ibr = best_response(sc, assoc)
    ibr_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    b = certify(sc, assoc, cache=False)
    certify_s = time.perf_counter() - t0
    trace: list = []
    lagrangian_bracket(sc, assoc, target_gap=0.0, max_iterations=iterations, trace=trace)
    # with an exact bracket (N = 2) the bound's distance to the known optimum: how tight the relaxation is
    curve = [{"iteration": it, "seconds": round(s, 3), "lower": lo, "upper": up, "gap": (up - lo) / up,
              "above_optimum": (up - b.upper) / b.upper if b.exact else None}
             for it, s, lo, up in trace if it in CHECKPOINTS or it == len(trace)]
    return {"config": name, "n_uavs": sc.n_uavs, "ibr": ibr.value, "ibr_s": round(ibr_s, 3),
            "lower": b.lower, "upper": b.upper, "gap": b.gap, "lower_method": b.lower_method,
            "upper_method": b.upper_method, "certify_s": round(certify_s, 3), "iterations": b.iterations,
            "curve": curve}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_reference", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results_reference.json")
    args = p.parse_args(argv)
    names, iterations = (QUICK, 50) if args.quick else (FULL, max(CHECKPOINTS))
    # the compiled solvers' first call compiles them (or loads them from numba's cache): not timed
    certify(Scenario.paper().with_n_uavs(3), cache=False)
    certify(Scenario.paper().with_n_uavs(2), cache=False)
    rows = []
    for name in names:
        rows.append(measure(name, iterations))
        r = rows[-1]
        print(f"{name}: IBR {r['ibr']:.4f}; lower {r['lower']:.4f} upper {r['upper']:.4f} gap {100 * r['gap']:.3f} % "
              f"in {r['certify_s']:.1f} s", flush=True)
    args.out.write_text(json.dumps({"quick": args.quick, "machine": machine(), "configs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
