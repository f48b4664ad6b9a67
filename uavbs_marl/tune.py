"""`python -m uavbs_marl.tune`: the same program as `uavbs tune`, which lives in uavbs_marl/cli/tune.py.

This path is kept for the command line and for code that imports `uavbs_marl.tune`: imported, it is that module.
"""

import sys

from .cli import tune as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
