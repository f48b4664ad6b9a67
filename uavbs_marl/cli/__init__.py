"""The command-line programs, and `uavbs`, the one command that runs each as a subcommand.

    uavbs --help                          # the subcommands, one line each
    uavbs train --config configs/paper_n2.toml --agent mappo
    uavbs reference configs/fleet_n8.toml

`uavbs NAME ARGS` is `python -m uavbs_marl.NAME ARGS`: the same `main` of `uavbs_marl/cli/NAME.py`. A subcommand's
module is imported only when it runs, so `uavbs --help` starts without torch, numba's compiled code or Ray.

A new subcommand NAME is its module `cli/NAME.py`, with `parser()` (an argparse parser whose prog is
`uavbs NAME`) and `main(argv=None) -> int`, and one line in SUBCOMMANDS; `uavbs_marl/NAME.py`, an alias like
`uavbs_marl/train.py`, keeps `python -m uavbs_marl.NAME`. `uavbs --help` and docs/cli.md (`reference_markdown`)
read the table; tests/test_cli.py checks every entry.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import sys
from collections.abc import Iterator

from .._version import __version__

PROG = "uavbs"

# name -> what it does, in one line (the order of `uavbs --help` and of docs/cli.md)
SUBCOMMANDS = {
    "train": "train learners on a config into a run directory (the paper's reproduction by default)",
    "evaluate": "Monte Carlo evaluation of a run directory's policies, with fading",
    "reference": "the certified bracket of a config's optimum (exact for N = 1, 2)",
    "sweep": "the multi-UAV sweep and goal studies of configs/sweep.toml",
    "tune": "hyperparameter search on Ray Tune, with a fresh-seed check",
    "report": "tables and figures of finished run directories",
    "plots": "redraw run directories' figures (Fig. 2 and Fig. 3 style)",
    "maps": "a family's maps: draw them, their references and the circling baseline",
    "generalise": "score a family policy on the family's training and held-out maps",
    "archive": "keep finished runs' result files in results/",
    "dataset": "a Minari dataset of flights (optimal, circling, random or trained) for offline RL",
}


def usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = [f"  {name:<{width}}  {line}" for name, line in SUBCOMMANDS.items()]
    return (f"usage: {PROG} SUBCOMMAND [ARGS ...]   ({PROG} SUBCOMMAND --help: its arguments)\n\n"
            "Trajectory learning for flying base stations.\n\nsubcommands:\n" + "\n".join(lines) + "\n")


def program(name: str):
    """Subcommand `name`'s module (imported now: the table names it, nothing else has to)."""
    return importlib.import_module(f"{__name__}.{name}")


def parser(name: str) -> argparse.ArgumentParser:
    return program(name).parser()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), end="")
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"{PROG} {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"{PROG}: unknown subcommand {name!r}; choose one of: {', '.join(SUBCOMMANDS)} ({PROG} --help)",
              file=sys.stderr)
        return 2
    return program(name).main(rest)


@contextlib.contextmanager
def help_width(columns: int) -> Iterator[None]:
    """argparse wraps its help to the terminal's width (COLUMNS): fixed for text that must not depend on it."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(columns)
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def reference_markdown(columns: int = 100) -> str:
    """docs/cli.md's reference: `uavbs --help`, then each subcommand's help as its parser prints it."""
    blocks = [f"```text\n$ {PROG} --help\n{usage().strip()}\n```"]
    with help_width(columns):
        for name in SUBCOMMANDS:
            text = parser(name).format_help().strip()
            text = re.sub(r"\n\n+", "\n\n", "\n".join(line.rstrip() for line in text.splitlines()))
            blocks.append(f"```text\n$ {PROG} {name} --help\n{text}\n```")
    return "\n\n".join(blocks) + "\n"
