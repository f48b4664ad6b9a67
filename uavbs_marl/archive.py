"""`python -m uavbs_marl.archive`: the same program as `uavbs archive`, which lives in uavbs_marl/cli/archive.py.

This path is kept for the command line and for code that imports `uavbs_marl.archive`: imported, it is that module.
"""

import sys

from .cli import archive as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
