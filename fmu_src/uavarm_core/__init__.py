"""The UAVARM core: parameters, chain kinematics, dynamics, rotors, plant, controller laws, references.

Pure numpy, no FMI. The kit installs it as ``uavarm.core``; every FMU bundles its own copy and
loads it under a name unique to the build (``uavarm_core__<build id>``), which is why the
modules import each other relatively.
"""
