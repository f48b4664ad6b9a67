"""`uavbs plots RUN_DIR ...`: redraw run directories' figures. The program is `plots.main`, beside the figures it
draws (`python -m uavbs_marl.plots` has always run it there); this module is its place among the subcommands."""

from ..plots import main, parser

__all__ = ["main", "parser"]
