"""Train the learners on an experiment and write a run directory (the command line of `experiment`).

    python -m uavbs_marl.train --n-uavs 1                 # the paper: tabular and DQN, figures included
    python -m uavbs_marl.train --config configs/paper_n2.toml --agent dqn --seed 3
    python -m uavbs_marl.train --resume runs/paper_n1      # continue an interrupted run exactly
    python -m uavbs_marl.train --n-uavs 1 --tensorboard    # and TensorBoard's events: tensorboard --logdir runs/

The run directory holds config.toml (the resolved configuration: rerun it with --config),
metrics.csv (one row per episode and learner), the checkpoints (each learner's registered file:
tabular.npz, dqn.pt, ...), summary.json (what the run is; per learner: the greedy policy's expected
mean sum rate, the reference bracket, the scores against it, safety activations and the trajectory)
and the figures fig2_trajectory.png and fig3_learning_curves.png.

Ctrl-C or SIGTERM stops within seconds: at the end of the current chunk of episodes (chunks are kept
short), or, for a learner whose single rollout is slow, inside it (the run then goes back to its last
checkpoint). It writes a checkpoint and exits with status 130; --resume then ends where the
uninterrupted run would have ended. The run directory is locked while the trainer runs, and every
file in it is written atomically (see uavbs_marl/rundir.py); --force replaces only a run directory
this project wrote.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from .. import checkpoint, experiment, rundir
from ..agents import registry
from ..config import ExperimentConfig
from ..experiment import Experiment, MetricsError, SetupStopped, setup_stop
from ..validation import ConfigError

FLAGS = {name: f"--{name.replace('_', '-')}" for name in experiment.OVERRIDES}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-uavs", type=int, help="number of UAVs (replaces the scenario's; landing cells by rule)")
    p.add_argument("--config", type=Path, help="experiment TOML file (default: the paper's setup)")
    p.add_argument("--agent", choices=registry.agent_choices(),
                   help="learner to train (default: both, the paper's tabular and dqn)")
    p.add_argument("--episodes", type=int, help="episodes per learner (default: each learner's own; the paper's "
                                                "800,000 / 27,000 for tabular / dqn)")
    p.add_argument("--seed", type=int, help="seed of the environment and learners (default 0)")
    p.add_argument("--train-maps", type=int, metavar="N",
                   help="with a family of maps: train on its first N maps only (0: unlimited; the family's "
                        "train_maps), as the curve of docs/generalisation.md does")
    p.add_argument("--out", help="run directory (default: runs/<scenario>_n<N>_s<seed>)")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"),
                   help="torch device of the learners that use torch (default cpu)")
    p.add_argument("--tensorboard", action="store_true", default=None,
                   help="also write the metrics as TensorBoard event files in the run directory ([log] tensorboard; "
                        "docs/run_directory.md)")
    p.add_argument("--resume", type=Path, metavar="DIR", help="continue the interrupted run in DIR")
    p.add_argument("--force", action="store_true",
                   help="replace the run directory given by --out (only one this project wrote: it holds .uavbs-run)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return parser().parse_args(argv)


def resolve_config(args: argparse.Namespace) -> ExperimentConfig:
    """The experiment's config with the command line applied (`experiment.resolve`): a bad value given on the
    command line is named by its flag."""
    return experiment.resolve(args.config, names=FLAGS, **{n: getattr(args, n) for n in experiment.OVERRIDES})


def prepare(args: argparse.Namespace) -> Experiment:
    """Check every input, then lock the run directory, and only then touch anything in it."""
    if args.resume is not None:
        given = [FLAGS.get(n, f"--{n}") for n in ("n_uavs", "config", "agent", "episodes", "seed", "out", "tensorboard")
                 if getattr(args, n) is not None]
        if given or args.force:
            raise ConfigError("--resume", str(args.resume),
                              f"takes its configuration from the run directory; drop {', '.join(given or ['--force'])}")
        return Experiment.resume(args.resume, args.device)
    return Experiment.create(resolve_config(args), args.out, args.force)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        with setup_stop():
            exp = prepare(args)
    except SetupStopped as stop:
        print(f"{signal.Signals(stop.signum).name}: stopped while checking the inputs; nothing was trained",
              file=sys.stderr)
        return 130
    except (ConfigError, checkpoint.CheckpointError, MetricsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: {rundir.disk_error_text(err)}", file=sys.stderr)
        return 1
    with exp:  # the lock is held until the run is written
        try:
            finished = exp.run(args.quiet)
        except SetupStopped as stop:
            print(f"{signal.Signals(stop.signum).name}: stopped during the setup (maps and reference), before any "
                  f"training: nothing lost. Continue with: python -m uavbs_marl.train --resume {exp.path}",
                  file=sys.stderr)
            return 130
        except checkpoint.CheckpointError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except OSError as err:  # a full disk, a vanished directory: nothing written before is damaged
            print(f"error: writing {exp.path}: {rundir.disk_error_text(err)}", file=sys.stderr)
            return 1
    if not finished:
        print(f"interrupted; the checkpoints are written. Continue with: python -m uavbs_marl.train --resume {exp.path}",
              file=sys.stderr)
        return 130
    for path in exp.figures:
        print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
