"""UAVARM: co-simulation kit for a flying robotic arm (FMI 2.0 co-simulation FMUs and their master).

One import namespace over the repository's folders (the mapping is in ``pyproject.toml``):

- ``uavarm.core``: ``fmu_src/uavarm_core/``, the pure-numpy model, controller laws and references;
- ``uavarm.build``: ``build_fmu/``, which turns the slaves into FMUs;
- ``uavarm.cosim``: ``cosim/``, the master, the scenarios and the ``uavarm`` command line;
- ``uavarm.fmu_src``: ``fmu_src/``'s slave scripts and ``uavarm_boot.py``, shipped as files for
  the build to bundle (an FMU imports them by their plain names, never from here).

``__version__`` is the installed distribution's version, defined once in ``pyproject.toml``.
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("uavarm")
except PackageNotFoundError:  # the folder imported without being installed: there is no version
    __version__ = "unknown"

__all__ = ["__version__"]
