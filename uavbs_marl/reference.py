"""`python -m uavbs_marl.reference`: the same program as `uavbs reference`, which lives in uavbs_marl/cli/reference.py.

This path is kept for the command line and for code that imports `uavbs_marl.reference`: imported, it is that module.
"""

import sys

from .cli import reference as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
