"""`python -m uavbs_marl.docs`: the same program as `uavbs docs`, which lives in uavbs_marl/cli/docs.py.

This path is kept for the command line and for code that imports `uavbs_marl.docs`: imported, it is that module.
"""

import sys

from .cli import docs as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
