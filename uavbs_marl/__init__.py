"""uavbs-marl: trajectory learning for flying base stations (Bayerlein et al., SPAWC 2018), N UAVs."""

from ._numba_cache import configure as _configure_numba_cache
from ._version import __version__

_configure_numba_cache()  # before any compiled function is defined: see _numba_cache

from .envs import register_gymnasium as _register_gymnasium  # noqa: E402
from .envs.scenario import Scenario  # noqa: E402
from .validation import ConfigError  # noqa: E402

__all__ = ["Scenario", "ConfigError", "__version__"]

_register_gymnasium()  # gymnasium.make("uavbs_marl/UAVBS-v0") works after `import uavbs_marl`
