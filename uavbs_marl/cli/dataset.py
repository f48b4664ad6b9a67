"""Write a dataset of flights in Minari's format, for offline RL (the `offline` extra: minari, d3rlpy).

    python -m uavbs_marl.dataset configs/paper_n1.toml --policy optimal --episodes 1000 --out data/paper_n1_optimal
    python -m uavbs_marl.dataset CONFIG --policy optimal|circle|random|RUN_DIR --episodes N --out DIR

Flies N episodes of the policy through the Gymnasium env (one UAV) or its joint view (several: a MultiDiscrete
joint action, the UAVs' observations side by side), on the config's map or a family's training maps, and writes
them as a new Minari dataset under DIR (Minari's storage root: load it with MINARI_DATASETS_PATH=DIR and the id
printed, or `uavbs_marl.offline.load_dataset(DIR)`). ref_min_score and ref_max_score make
`minari.get_normalized_score` the certified score (docs/datasets.md). An existing DIR is refused; nothing is
written until every episode is flown.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from .. import checkpoint, experiment, offline
from ..validation import ConfigError
from .stops import stoppable


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs dataset", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", type=Path, help="experiment TOML file (a single map or a [scenario.family])")
    p.add_argument("--policy", required=True,
                   help=f"{', '.join(offline.POLICIES)}, or a run directory (its trained learner's greedy policy)")
    p.add_argument("--episodes", type=int, required=True, help="episodes to fly (at least 1)")
    p.add_argument("--out", type=Path, required=True, help="a new directory: Minari's storage root of the dataset")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed SEED + i (default 0)")
    p.add_argument("--n-uavs", type=int, help="number of UAVs (replaces the config's; landing cells by rule)")
    p.add_argument("--learner", help="with a run directory of several learners: which one flies")
    p.add_argument("--reference-episodes", type=int, default=offline.REFERENCE_EPISODES,
                   help=f"random flights behind ref_min_score (default {offline.REFERENCE_EPISODES}; at least N)")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return parser().parse_args(argv)


@stoppable("dataset")
def main(argv=None) -> int:
    args = parse_args(argv)
    command = "uavbs dataset " + shlex.join(sys.argv[1:] if argv is None else list(argv))
    try:
        cfg = experiment.resolve(args.config, n_uavs=args.n_uavs, names={"n_uavs": "--n-uavs"})
        summary = offline.write_dataset(cfg, args.policy, args.episodes, args.out, args.seed,
                                        args.reference_episodes, args.learner, command)
    except (ConfigError, offline.DatasetError, checkpoint.CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except ImportError as err:
        print(f"error: {err.name or err}: install the offline extra (pip install -e '.[offline]')", file=sys.stderr)
        return 2
    print(f"{summary['dataset_id']}: {summary['episodes']:,} episodes, {summary['steps']:,} steps, "
          f"{summary['bytes'] / 2**20:.1f} MiB in {args.out}, {summary['seconds']:.1f} s")
    print(f"ref_min_score {summary['ref_min_score']:.4f}, ref_max_score {summary['ref_max_score']:.4f}; "
          f"mean return {summary['mean_return']:.4f}, normalized score {summary['normalized_score']:.4f} (of the "
          f"returns; of the sum rates, without the penalties: {summary['certified_score']:.4f})")
    print(f"load it: MINARI_DATASETS_PATH={args.out} python -c \"import minari; "
          f"minari.load_dataset('{summary['dataset_id']}')\"")
    return 0


if __name__ == "__main__":
    sys.exit(main())
