"""`python -m uavbs_marl.dataset`: the same program as `uavbs dataset`, which lives in uavbs_marl/cli/dataset.py.

This path is kept for the command line and for code that imports `uavbs_marl.dataset`: imported, it is that module.
"""

import sys

from .cli import dataset as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
