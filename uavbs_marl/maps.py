"""`python -m uavbs_marl.maps`: the same program as `uavbs maps`, which lives in uavbs_marl/cli/maps.py.

This path is kept for the command line and for code that imports `uavbs_marl.maps`: imported, it is that module.
"""

import sys

from .cli import maps as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
