"""The old path of `uavbs_marl.agents.hyperparams`, kept so that code importing it (and checkpoints that name it) still work."""

import sys

from . import hyperparams as _module

sys.modules[__name__] = _module
