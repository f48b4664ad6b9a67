"""uavbs-marl: trajectory learning for flying base stations (Bayerlein et al., SPAWC 2018), N UAVs."""

from .envs import register_gymnasium as _register_gymnasium
from .scenario import Scenario
from .validation import ConfigError

__version__ = "0.1.0"
__all__ = ["Scenario", "ConfigError", "__version__"]

_register_gymnasium()  # gymnasium.make("uavbs_marl/UAVBS-v0") works after `import uavbs_marl`
