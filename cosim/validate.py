"""``uavarm validate``: every check we have, on every FMU (and the SSP) in a dist folder.

For each FMU: FMPy's ``validate_fmu``; the modelDescription against the FMI 2.0 schema that
FMPy ships (needs lxml); a unit on every Real (``"1"`` for a dimensionless one), each defined
in the UnitDefinitions, and a description on every variable; a short ``simulate_fmu`` on its
own; ``fmutool -check`` (needs the fmu-manipulation-toolbox). A check that cannot run is
reported as skipped, with what to install. For the SSP: FMPy's ``simulate_ssp`` for a few
steps.
"""
from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

from .scenarios import FMU_FILES

# A short standalone run per FMU: long enough to take real steps, short enough for CI.
SMOKE_TIME = 0.05
SMOKE_STEP = 1e-3


class Skipped(Exception):
    """A check that could not run; the message says why and what to install."""


def _schema_problems(fmu: Path) -> list[str]:
    try:
        from lxml import etree
    except ImportError:
        raise Skipped("FMI 2.0 schema check skipped: lxml is not installed (pip install lxml)") from None
    import fmpy

    xsd = Path(fmpy.__file__).parent / "schema" / "fmi2" / "fmi2ModelDescription.xsd"
    if not xsd.is_file():
        raise Skipped(f"FMI 2.0 schema check skipped: FMPy has no {xsd.name}")
    schema = etree.XMLSchema(etree.parse(str(xsd)))
    with zipfile.ZipFile(fmu) as z:
        doc = etree.fromstring(z.read("modelDescription.xml"))
    if schema.validate(doc):
        return []
    return [f"schema: {e.message} (line {e.line})" for e in schema.error_log]


def _metadata_problems(fmu: Path) -> list[str]:
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    defined = {u.name for u in md.unitDefinitions or ()}
    expected = _expected_units(md)
    out = []
    if not defined:
        out.append("no UnitDefinitions")
    for v in md.modelVariables:
        if not v.description:
            out.append(f"{v.name}: no description")
        if v.type != "Real":
            continue
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
        want = expected.get(v.name)
        if want is not None and want.strip() not in _DIMENSIONLESS and unit != want:
            out.append(f"{v.name}: unit {unit!r}, the model says {want!r}")
        elif unit and unit not in defined:
            out.append(f"{v.name}: unit {unit!r} is not in the UnitDefinitions")
    if md.modelName in _specs() and not expected:
        out.append("no variable of the model found")
    return out


# Written without a unit attribute (FMI 2.0 reads no unit as dimensionless).
_DIMENSIONLESS = ("", "1")


def _specs() -> dict:
    """The kit's own FMUs: model name -> the variable specification they are built from."""
    from uavarm.core import fmi_support

    return {spec.model_name: spec for spec in (fmi_support.plant_spec(), fmi_support.controller_spec(),
                                               fmi_support.reference_spec())}


def _expected_units(md) -> dict:
    """``{name: unit}`` of the Reals the kit's specification gives this FMU (empty for others)."""
    spec = _specs().get(md.modelName)
    if spec is None:
        return {}
    names = {v.name for v in md.modelVariables}
    return {v.name: v.unit for v in spec.variables if v.kind == "Real" and v.name in names}


def _smoke(fmu: Path) -> list[str]:
    from fmpy import simulate_fmu

    try:
        res = simulate_fmu(str(fmu), stop_time=SMOKE_TIME, step_size=SMOKE_STEP, output_interval=SMOKE_STEP)
    except Exception as exc:  # FMPy raises plain exceptions for failed runs
        return [f"simulate_fmu failed: {exc}"]
    if res["time"][-1] < SMOKE_TIME - 1e-9:
        return [f"simulate_fmu stopped early at t = {res['time'][-1]:g} s"]
    return []


def _fmutool(fmu: Path) -> list[str]:
    import sys

    exe = shutil.which("fmutool") or shutil.which("fmutool", path=str(Path(sys.executable).parent))
    if exe is None:
        raise Skipped("fmutool -check skipped: fmutool is not installed "
                      "(pip install fmu-manipulation-toolbox)")
    proc = subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        return [f"fmutool -check: {line}" for line in (proc.stdout + proc.stderr).splitlines()
                if line.strip()][-10:]
    return []


def validate_dist(dist: Path, report=print) -> list[str]:
    """Run every check; return the problems found (empty when all is well)."""
    from fmpy.validation import validate_fmu

    problems = []
    for name, file in FMU_FILES.items():
        fmu = dist / file
        if not fmu.is_file():
            problems.append(f"{fmu}: missing (run 'uavarm build')")
            report(problems[-1])
            continue
        found = [f"validate_fmu: {p}" for p in validate_fmu(str(fmu))]
        skipped = []
        for check in (_schema_problems, _metadata_problems, _smoke, _fmutool):
            try:
                found += check(fmu)
            except Skipped as exc:
                skipped.append(str(exc))
        report(f"{fmu.name}: " + ("ok" if not found else f"{len(found)} problem(s)")
               + (f" ({len(skipped)} check(s) skipped)" if skipped else ""))
        for p in found:
            report(f"  {p}")
        for note in skipped:
            report(f"  {note}")
        problems += [f"{fmu.name}: {p}" for p in found]
    ssp = dist / "UAVARM.ssp"
    if ssp.is_file():
        from fmpy.ssp.simulation import simulate_ssp

        try:
            simulate_ssp(str(ssp), stop_time=10 * SMOKE_STEP, step_size=SMOKE_STEP)
            report(f"{ssp.name}: ok (simulate_ssp)")
        except Exception as exc:
            problems.append(f"{ssp.name}: simulate_ssp failed: {exc}")
            report(problems[-1])
    return problems
