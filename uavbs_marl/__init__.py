"""uavbs-marl: trajectory learning for flying base stations (Bayerlein et al., SPAWC 2018), N UAVs."""

from .scenario import Scenario
from .validation import ConfigError

__version__ = "0.1.0"
__all__ = ["Scenario", "ConfigError", "__version__"]
