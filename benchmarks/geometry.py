"""Cost of the scenario's geometry check on load (issue 42): seconds to validate a large route config.

    python -m benchmarks.geometry

The issue's case: a 20 x 20 map, 10 users walking routes of 4,096 waypoints each along the streets between 4,096
buildings (64 x 64 squares of 0.1 cells at a pitch of 0.3). `Scenario.from_dict` checks that every user and
waypoint lies on the map and outside every building and that no walk crosses one: 170 million segment-box pairs,
compiled (`envs.shadow.ground_segments_cross_boxes`). The Python loop it replaced took 72 s on the issue's machine
(more than 80 s of CPU here before it was stopped). The first call may include numba loading its cache.
"""

from __future__ import annotations

import time

import numpy as np

from uavbs_marl import Scenario


def large_route_table(n_users: int = 10, waypoints: int = 4096, side: int = 64) -> dict:
    rng = np.random.default_rng(0)
    g = np.arange(side) * 0.3 + 0.1
    X, Y = np.meshgrid(g, g)
    obstacles = np.stack([X.ravel(), Y.ravel(), X.ravel() + 0.1, Y.ravel() + 0.1, np.full(X.size, 10.0)], 1)
    streets = (np.arange(side) + 1) * 0.3
    users, routes = [], []
    for _ in range(n_users):
        a, b = rng.integers(0, side, 2)
        users.append([float(streets[a]), float(streets[b])])
        route = []
        for i in range(waypoints):  # along the streets: x and y change in turn
            a, b = (rng.integers(0, side), b) if i % 2 == 0 else (a, rng.integers(0, side))
            route.append([float(streets[a]), float(streets[b])])
        routes.append(route)
    return {"width": 20, "height": 20, "flight_time": 40, "users": users, "obstacles": obstacles.tolist(),
            "routes": routes, "user_speed": 1.0, "route_end": "bounce", "landing": [[19, 19]]}


def main() -> int:
    table = large_route_table()
    for i in range(3):
        t0 = time.perf_counter()
        c0 = time.process_time()
        Scenario.from_dict(table)
        print(f"load {i + 1}: {time.perf_counter() - t0:.2f} s wall, {time.process_time() - c0:.2f} s CPU "
              f"(10 users x 4,096 waypoints, 4,096 obstacles)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
