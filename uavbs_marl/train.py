"""`python -m uavbs_marl.train`: the same program as `uavbs train`, which lives in uavbs_marl/cli/train.py.

This path is kept for the command line and for code that imports `uavbs_marl.train`: imported, it is that module.
"""

import sys

from .cli import train as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
