"""`python -m uavbs_marl.generalise`: the same program as `uavbs generalise`, which lives in uavbs_marl/cli/generalise.py.

This path is kept for the command line and for code that imports `uavbs_marl.generalise`: imported, it is that module.
"""

import sys

from .cli import generalise as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
