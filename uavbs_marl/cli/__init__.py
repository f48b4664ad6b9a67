"""The command-line programs, and `uavbs`, the one command that runs each as a subcommand.

    uavbs --help                          # the subcommands, one line each
    uavbs train --config configs/paper_n2.toml --agent mappo
    uavbs reference configs/fleet_n8.toml

`uavbs NAME ARGS` is `python -m uavbs_marl.NAME ARGS`: the same `main` of `uavbs_marl/cli/NAME.py`. A subcommand's
module is imported only when it runs, so `uavbs --help` starts without torch, numba's compiled code or Ray.
"""

from __future__ import annotations

import importlib
import sys

from .._version import __version__

# name -> what it does, in one line (the order of `uavbs --help`)
SUBCOMMANDS = {
    "train": "train learners on a config into a run directory (the paper's reproduction by default)",
    "evaluate": "Monte Carlo evaluation of a run directory's policies, with fading",
    "reference": "the certified bracket of a config's optimum (exact for N = 1, 2)",
    "sweep": "the multi-UAV sweep and goal studies of configs/sweep.toml",
    "tune": "hyperparameter search on Ray Tune, with a fresh-seed check",
    "report": "tables and figures of finished run directories",
    "maps": "a family's maps: draw them, their references and the circling baseline",
    "generalise": "score a family policy on the family's training and held-out maps",
    "archive": "keep finished runs' result files in results/",
    "dataset": "a Minari dataset of flights (optimal, circling, random or trained) for offline RL",
}


def usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = [f"  {name:<{width}}  {line}" for name, line in SUBCOMMANDS.items()]
    return ("usage: uavbs SUBCOMMAND [ARGS ...]   (uavbs SUBCOMMAND --help: its arguments)\n\n"
            "Trajectory learning for flying base stations.\n\nsubcommands:\n" + "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), end="")
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"uavbs {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"uavbs: unknown subcommand {name!r}; choose one of: {', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2
    program = importlib.import_module(f"{__name__}.{name}")
    return program.main(rest)
