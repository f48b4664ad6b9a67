"""Cost of the per-step line of sight for moving users (issue 13): seconds per scenario.

    python -m benchmarks.los

For each scenario with routes: the time to build the step maps [T, K, W, H] (the exact segment-box
test once per distinct user position, then gains and expected rates), and the number of positions.
"""

from __future__ import annotations

import time
from pathlib import Path

from uavbs_marl import Scenario
from uavbs_marl.config import load_config

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def cases():
    yield "street_n2", load_config(CONFIGS / "street_n2.toml").resolved_scenario()
    yield "paper map, 2 walking users", Scenario.paper().replace(routes=[[[5.0, 2.0]], [[14.0, 8.0], [14.0, 14.0]]],
                                                                 user_speed=0.5, route_end="bounce")


def main() -> int:
    print("| scenario | W x H | K | T | obstacles | distinct positions | step maps (s) |")
    print("|---|---|---|---|---|---|---|")
    for name, sc in cases():
        sc = sc.replace(name=sc.name)  # a fresh object: nothing cached
        start = time.perf_counter()
        sc.step_gain_map()
        secs = time.perf_counter() - start
        n_pos = len({tuple(p) for p in sc.user_positions()[1:].reshape(-1, 2).round(12).tolist()})
        print(f"| {name} | {sc.width} x {sc.height} | {sc.n_users} | {sc.flight_time} | {len(sc.obstacles)} | "
              f"{n_pos} | {secs:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
