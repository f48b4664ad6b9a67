"""The old path of `uavbs_marl.plans`, kept so that code importing it (and checkpoints that name it) still work."""

import sys

from . import plans as _module

sys.modules[__name__] = _module
