"""The FMU sources, shipped in the kit as ``uavarm.fmu_src``: the slave scripts and ``uavarm_boot.py``.

They are files for ``uavarm.build`` to bundle into FMUs, not modules of the kit: inside an FMU
each is imported by its plain name from the FMU's ``resources/``.
"""
