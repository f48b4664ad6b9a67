"""What the reference cache's check costs per read, beside what computing the entry costs.

    python -m benchmarks.bench_cache_check [--quick] [--out benchmarks/results_cache_check.json]

Every entry `certify` reads back from its cache is checked before it is used (`references.bracket.check`): the
lower flights flown by the world's rules (`flight_problems`), and the upper end derived again (`upper_problems`:
the exact DP for N <= 2, the Lagrangian bound of the entry's own multipliers for N >= 3). Per config: the
bracket computed from scratch (certify, no cache), a first read in a process (the JSON parsed and both checks:
what every new process pays once per entry), each of the two checks alone, and a repeated read in the same
process (the entry's bytes unchanged: not checked again). Medians of `--repeats` (the spread beside them), one
process, one core, after a warm-up that compiles the solvers.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from uavbs_marl.config import load_config
from uavbs_marl.machine import machine
from uavbs_marl.references import bracket as br

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
FULL = ("paper_n1", "paper_n2", "clusters_n2", "paper_n3", "fleet_n4", "fleet_n8")
QUICK = ("paper_n1", "paper_n2", "paper_n3")


def timed(fn, repeats: int) -> dict:
    seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        seconds.append(time.perf_counter() - t0)
    return {"median_s": round(statistics.median(seconds), 4), "min_s": round(min(seconds), 4),
            "max_s": round(max(seconds), 4)}


def measure(name: str, repeats: int) -> dict:
    cfg = load_config(CONFIGS / f"{name}.toml")
    sc, assoc = cfg.scenario, cfg.env.association
    compute = timed(lambda: br.certify(sc, assoc, cache=False), repeats)
    b = br.certify(sc, assoc)  # into the cache (a temporary folder: see main)
    ex = sc.expected  # what certify keys and checks (expected rates)
    path = br.cache_dir() / f"{br.cache_key(ex, assoc, br.TARGET_GAP, br.MAX_ITERATIONS)}.json"
    assert path.exists() and not br.check(ex, assoc, b)

    def first_read():
        br._CHECKED.clear()  # as in a new process: the entry has not been checked yet
        assert br.certify(sc, assoc).upper == b.upper

    first = timed(first_read, repeats)
    lower = timed(lambda: br.flight_problems(ex, assoc, b), repeats)
    upper = timed(lambda: br.upper_problems(ex, assoc, b, br.TARGET_GAP, br.MAX_ITERATIONS), repeats)
    again = timed(lambda: br.certify(sc, assoc), repeats)
    return {"config": name, "n_uavs": sc.n_uavs, "association": assoc, "upper_method": b.upper_method,
            "entry_bytes": path.stat().st_size, "compute": compute, "first_read": first, "check_lower": lower,
            "check_upper": upper, "read_again": again,
            "first_read_over_compute": round(first["median_s"] / compute["median_s"], 3)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_cache_check", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results_cache_check.json")
    args = p.parse_args(argv)
    names = QUICK if args.quick else FULL

    with tempfile.TemporaryDirectory() as cache:
        os.environ["UAVBS_REFERENCE_CACHE"] = cache  # the user's cache neither read nor written
        for warm in ("paper_n1", "paper_n2", "paper_n3"):  # the solvers' first calls compile them: not timed
            c = load_config(CONFIGS / f"{warm}.toml")
            br.check(c.scenario.expected, c.env.association, br.certify(c.scenario, c.env.association, cache=False))
        rows = []
        for name in names:
            rows.append(r := measure(name, args.repeats))
            print(f"{name} (N = {r['n_uavs']}): computed in {r['compute']['median_s']:.3f} s; a first read "
                  f"{r['first_read']['median_s']:.3f} s (lower flights {r['check_lower']['median_s']:.4f} s, upper "
                  f"{r['check_upper']['median_s']:.4f} s), read again {r['read_again']['median_s']:.5f} s", flush=True)
    args.out.write_text(json.dumps({"quick": args.quick, "repeats": args.repeats, "machine": machine(),
                                    "configs": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
