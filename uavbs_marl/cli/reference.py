"""Certify the reference of an experiment: the best flights found and a proven upper bound on the optimum.

    python -m uavbs_marl.reference configs/fleet_n8.toml
    python -m uavbs_marl.reference configs/paper_n1.toml --n-uavs 3 --association all --json

Prints lower (the value of the best flight set found, flown by the world's rules), upper (a proven upper
bound on every flight set the env allows), the certified gap (upper - lower) / upper, the methods and the
time; `--json` writes one JSON object with those keys (and the lower flights) to stdout. Brackets are
cached per scenario (`references.bracket`): `--no-cache` recomputes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..config import load_config
from ..envs.world import ASSOCIATIONS
from ..references.bracket import certify
from ..resources import check_reference
from ..validation import ConfigError, check_int
from .stops import stoppable


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs reference", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", type=Path, help="experiment TOML file")
    p.add_argument("--n-uavs", type=int, help="number of UAVs (replaces the scenario's; landing cells by rule)")
    p.add_argument("--association", choices=ASSOCIATIONS, help="default: the config's env.association")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--no-cache", action="store_true", help="recompute, and do not read or write the cache")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return parser().parse_args(argv)


@stoppable("reference")
def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = load_config(args.config)
        scenario = cfg.resolved_scenario()
        if args.n_uavs is not None:
            scenario = scenario.with_n_uavs(check_int("--n-uavs", args.n_uavs, 1, 64))
        association = args.association or cfg.env.association
        check_reference(scenario, association)  # memory and time, as train checks them, before computing any
        if not args.json:  # what is being certified, before what may take minutes (N >= 3 from scratch)
            print(f"{args.config}: N = {scenario.n_uavs}, association {association}, links {scenario.links}", flush=True)
            if cfg.family is not None:
                print(cfg.map_used(), flush=True)
        t0 = time.perf_counter()
        bracket = certify(scenario, association, cache=not args.no_cache)
        wall = time.perf_counter() - t0
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except ValueError as err:  # a scenario with no feasible flight set
        print(f"error: {args.config}: {err}", file=sys.stderr)
        return 2
    out = {"config": str(args.config), **({"map": scenario.name} if cfg.family is not None else {}),
           "n_uavs": scenario.n_uavs, "association": association, **bracket.to_dict(),
           "wall_time_s": round(wall, 3)}
    if args.json:
        print(json.dumps(out))
        return 0
    exact = " (exact)" if bracket.exact else ""
    print(f"lower {bracket.lower:.6f} bit/s/Hz  ({bracket.lower_method})")
    print(f"upper {bracket.upper:.6f} bit/s/Hz  ({bracket.upper_method})")
    print(f"gap   {100 * bracket.gap:.3f} %{exact}; computed in {bracket.seconds:.1f} s"
          + (f" ({bracket.iterations} iterations of the bound)" if bracket.iterations else "")
          + (f"; read from the cache in {wall:.2f} s" if wall < bracket.seconds / 2 else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
