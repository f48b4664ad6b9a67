"""`python -m uavbs_marl.evaluate`: the same program as `uavbs evaluate`, which lives in uavbs_marl/cli/evaluate.py.

This path is kept for the command line and for code that imports `uavbs_marl.evaluate`: imported, it is that module.
"""

import sys

from .cli import evaluate as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
