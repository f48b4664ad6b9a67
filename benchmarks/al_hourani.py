"""The deterministic shadow of a city's drawn buildings against Al-Hourani et al.'s statistical line of sight of the
same ITU-R setting (issue 43 §3): do the optimal flights change?

    python -m benchmarks.al_hourani [--maps 20] [--figure docs/los_city_al_hourani_n2.png] [--json FILE]

For maps 0 .. maps-1 of configs/family_city_n2.toml (two UAVs, ITU-R P.1410 "urban") the exact joint optimum (the
N = 2 joint DP) under each channel, on the same map: `buildings` (the default, the drawn buildings' shadow) and
`statistical` (`[scenario.family] line_of_sight = "statistical"`: P_LoS of the "urban" preset, the buildings still in
the way of the flight). For each map: both optima; each optimum's flights scored under the other channel (what
planning with the wrong model costs); the share of UAV-steps whose cells differ (the UAVs' labels matched for the
fewest differences); and the mean elevation angle of the served links along each optimum (the statistical model's
P_LoS grows with it). The figure draws map 0 (configs/city_al_hourani_n2.toml) with each channel's optimal flights.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from uavbs_marl.config import load_config
from uavbs_marl.envs.channel import elevation_deg
from uavbs_marl.references.joint import flight_value, joint_optimum_2

ROOT = Path(__file__).resolve().parent.parent


def served_elevation(sc, cells: np.ndarray) -> float:
    """Mean over the steps and users of the elevation angle (degrees) from the user to the UAV that serves it
    (association max_snr: the best large-scale gain of `sc`)."""
    gain = sc.gain_map  # [K, W, H]
    users = sc.users
    angles = []
    for step in cells[1:]:  # [N, 2]
        g = gain[:, step[:, 0], step[:, 1]]  # [K, N]
        best = np.argmax(g, axis=1)
        c = step[best]  # [K, 2]
        horizontal = np.hypot((c[:, 0] + 0.5 - users[:, 0]), (c[:, 1] + 0.5 - users[:, 1])) * sc.cell_size
        angles.append(elevation_deg(sc.altitude, horizontal))
    return float(np.mean(angles))


def differing(a: np.ndarray, b: np.ndarray) -> float:
    """Share of UAV-steps whose cells differ between two team flights [T + 1, N, 2], the labels matched best."""
    same = np.mean(np.any(a != b, axis=2))
    swapped = np.mean(np.any(a != b[:, ::-1], axis=2)) if a.shape[1] == 2 else 1.0
    return float(min(same, swapped))


def compare(sc_buildings) -> dict:
    sc_stat = sc_buildings.replace(channel="al_hourani", los_preset="urban")
    t0 = time.perf_counter()
    b = joint_optimum_2(sc_buildings)
    s = joint_optimum_2(sc_stat)
    return {
        "map": sc_buildings.name, "users": sc_buildings.n_users,
        "buildings": b.value, "statistical": s.value,
        "buildings_flights_under_statistical": flight_value(sc_stat, b.cells),
        "statistical_flights_under_buildings": flight_value(sc_buildings, s.cells),
        "differing": differing(b.cells, s.cells),
        "elevation_buildings": served_elevation(sc_buildings, b.cells),
        "elevation_statistical": served_elevation(sc_stat, s.cells),
        "seconds": time.perf_counter() - t0,
        "cells_buildings": b.cells.tolist(), "cells_statistical": s.cells.tolist(),
    }


def figure(row: dict, sc_buildings, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavbs_marl.envs.render import draw_map

    sc_stat = sc_buildings.replace(channel="al_hourani", los_preset="urban")
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    draw_map(axes[0], sc_buildings, np.array(row["cells_buildings"]), legend=False,
             title=f"buildings' shadow: optimum {row['buildings']:.3f} bit/s/Hz")
    p = sc_stat.los_maps[0].max(axis=0)  # the best user's P_LoS from each cell
    im = axes[1].imshow(p.T, origin="lower", extent=(0, sc_stat.width, 0, sc_stat.height), cmap="Greens",
                        vmin=0, vmax=1, alpha=0.6)
    draw_map(axes[1], sc_stat, np.array(row["cells_statistical"]), show_shadow=False, legend=False,
             title=f"Al-Hourani 'urban': optimum {row['statistical']:.3f} bit/s/Hz")
    fig.colorbar(im, ax=axes[1], fraction=0.046, label="largest P_LoS over the users")
    fig.suptitle("city_al_hourani_n2 (family_city_n2's map 0): the exact joint optima under each channel")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--maps", type=int, default=20, help="family_city_n2's training maps 0 .. N-1 (default 20)")
    ap.add_argument("--figure", type=Path, help="draw map 0's two optima into this PNG")
    ap.add_argument("--json", type=Path, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    cfg = load_config(ROOT / "configs" / "family_city_n2.toml")
    rows = []
    print("| map | K | optimum, buildings | optimum, statistical | buildings' flights under statistical | "
          "statistical flights under buildings | UAV-steps differing | elevation of served links, buildings / "
          "statistical (deg) |")
    print("|---|---|---|---|---|---|---|---|")
    for seed in range(args.maps):
        sc = cfg.family.draw(cfg.template, seed)
        r = compare(sc)
        rows.append(r)
        print(f"| {r['map']} | {r['users']} | {r['buildings']:.4f} | {r['statistical']:.4f} | "
              f"{r['buildings_flights_under_statistical']:.4f} ({r['buildings_flights_under_statistical'] / r['statistical'] - 1:+.1%}) | "
              f"{r['statistical_flights_under_buildings']:.4f} ({r['statistical_flights_under_buildings'] / r['buildings'] - 1:+.1%}) | "
              f"{r['differing']:.0%} | {r['elevation_buildings']:.1f} / {r['elevation_statistical']:.1f} |", flush=True)
        if seed == 0 and args.figure:
            figure(r, sc, args.figure)
    loss_s = np.mean([1 - r["buildings_flights_under_statistical"] / r["statistical"] for r in rows])
    loss_b = np.mean([1 - r["statistical_flights_under_buildings"] / r["buildings"] for r in rows])
    print(f"\nmean over {len(rows)} maps: buildings' optimum flown under the statistical channel loses {loss_s:.1%} of "
          f"its optimum; the statistical optimum under the buildings' shadow {loss_b:.1%}; UAV-steps differing "
          f"{np.mean([r['differing'] for r in rows]):.0%}; served elevation "
          f"{np.mean([r['elevation_buildings'] for r in rows]):.1f} / {np.mean([r['elevation_statistical'] for r in rows]):.1f} deg; "
          f"{np.mean([r['seconds'] for r in rows]):.1f} s a map for both DPs")
    if args.json:
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps(rows, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
