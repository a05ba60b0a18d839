"""Turn the slaves of ``uavarm.fmu_src`` into the kit's FMUs: ``python -m uavarm.build [--out DIR]``.

:func:`build_all` / :func:`build_one` build ``UAVARMPlant.fmu``, ``UAVARMController.fmu`` and
``UAVARMReference.fmu``; :mod:`uavarm.build.modeldesc` writes the modelDescription a careful FMI
2.0 exporter would, :mod:`uavarm.build.packaging` drives pythonfmu and rewrites the archive.
"""
from .build import (BuildError, BuiltFmu, CORE_DIR, DEFAULT_OUT, FMU_NAMES, FMU_SRC, build_all, build_one,
                    kit_version, requirements_for)

__all__ = ["BuildError", "BuiltFmu", "CORE_DIR", "DEFAULT_OUT", "FMU_NAMES", "FMU_SRC",
           "build_all", "build_one", "kit_version", "requirements_for"]
