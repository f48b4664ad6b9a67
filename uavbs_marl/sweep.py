"""`python -m uavbs_marl.sweep`: the same program as `uavbs sweep`, which lives in uavbs_marl/cli/sweep.py.

This path is kept for the command line and for code that imports `uavbs_marl.sweep`: imported, it is that module.
"""

import sys

from .cli import sweep as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
