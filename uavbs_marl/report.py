"""`python -m uavbs_marl.report`: the same program as `uavbs report`, which lives in uavbs_marl/cli/report.py.

This path is kept for the command line and for code that imports `uavbs_marl.report`: imported, it is that module.
"""

import sys

from .cli import report as _program

if __name__ == "__main__":
    sys.exit(_program.main())
sys.modules[__name__] = _program
