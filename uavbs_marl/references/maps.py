"""The old path of `uavbs_marl.references.per_map`, kept so that code importing it (and checkpoints that name it) still work."""

import sys

from . import per_map as _module

sys.modules[__name__] = _module
