"""The package's version, in a module of its own: the run directory's marker records it, and rundir sits
below everything that `uavbs_marl/__init__` imports (numba set-up, the world), so it must not import the package."""

__version__ = "0.1.0"
