"""How much co-channel interference changes the exact reference (issue 13): a markdown table.

    python -m benchmarks.interference            # paper_n2 and clusters_n2 (about a minute)
    python -m benchmarks.interference --quick    # paper_n2 only

For each config: the exact joint optimum (expected mean sum rate over the flight, joint dynamic
programming) with orthogonal links (the paper), with a shared band and silent idle UAVs (the default
of links = "shared"), and with a shared band where idle UAVs transmit; and the mean and smallest
distance in cells between the two optimal UAVs over the flight (t = 1..T).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from uavbs_marl.config import load_config
from uavbs_marl.references.bracket import certify

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
VARIANTS = (("orthogonal", dict(links="orthogonal")), ("shared", dict(links="shared")),
            ("shared, idle UAVs transmit", dict(links="shared", idle_transmit=True)))


def study(name: str) -> list[str]:
    sc = load_config(CONFIGS / f"{name}.toml").resolved_scenario()
    rows = []
    for label, changes in VARIANTS:
        ref = certify(sc.replace(**changes))  # N = 2: exact
        gap = np.linalg.norm((ref.cells[1:, 0] - ref.cells[1:, 1]).astype(float), axis=1)
        rows.append(f"| {name} | {label} | {ref.lower:.4f} | {gap.mean():.2f} | {gap.min():.2f} |")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="paper_n2 only")
    args = parser.parse_args(argv)
    print("| config | links | exact reference (bit/s/Hz) | mean UAV distance (cells) | smallest |")
    print("|---|---|---|---|---|")
    for name in ("paper_n2",) if args.quick else ("paper_n2", "clusters_n2"):
        print("\n".join(study(name)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
