"""Build the kit's FMUs (:data:`FMU_NAMES`: plant, controller, reference, sensors) from ``fmu_src/``: pythonfmu, then the finished modelDescription.

For each FMU: a clean copy of the installed core (``uavarm.core``, the folder
``fmu_src/uavarm_core`` of the clone; no ``__pycache__``), bundled as ``uavarm_core``, and
``uavarm_boot.py`` are bundled with the slave script by pythonfmu (state handling and
serialization on). All of them come from the installed package (``uavarm.fmu_src``,
``uavarm.core``), so a wheel install builds as the clone does. The modelDescription is rewritten from the FMU's variable table in
``uavarm.core.fmi_support`` (units, descriptions, exact start values and dependencies); the
archive gets ``resources/requirements.txt`` (for ``pythonfmu deploy``), the build stamp (build id
and the kit's version, which ``version`` and ``generationTool`` carry as well), and the
slave module renamed to ``<script>__<build id>``, so that FMUs of different builds loaded in one
process each run their own bundled code, and hash-checked bytecode of every bundled source (a
first instance would otherwise compile the core from source).

Generated kernels. Each FMU lists the core functions that give the kernel libraries it ships
(``shipped_kernels()`` of a core module, returning ``{bundle name: kernel sources}``). The build
traces them, compiles each library with the system C compiler
(:func:`uavarm.core.codegen.write_bundle`) and puts it in ``resources/kernels/``: the shared
object (for the build machine's platform, linux64 here), the C, the generated Python (the
fallback where the object cannot be loaded) and a manifest. Without a C compiler (or with
``UAVARM_KERNELS=python``) only the Python kernels are shipped, :attr:`BuiltFmu.kernels` says
so and a :class:`PythonKernelsWarning` is issued.

Native FMUs. :func:`build_all` also writes ``<out>/native/<name>.fmu`` for each
(:func:`build_native`): C from end to end, no Python at run time. Their ``sources/`` come from
:func:`uavarm.build.cgen.model_sources` (the FMI layer and the models' C, the kernels traced
from the core), :mod:`uavarm.build.platforms` compiles them for linux64, win64 and
aarch64-linux, and their modelDescription is written from the same variable table as the
pythonfmu twin's, through the same :func:`finalize_model_description`
(:func:`native_model_description`). ``UAVARM_NATIVE=0`` skips them.
"""
from __future__ import annotations

import ast
import contextlib
import hashlib
import importlib
import importlib.resources
import os
import shutil
import sys
import tempfile
import time
import uuid
import warnings
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Optional, Union

from .modeldesc import VarMeta, finalize_model_description
from .native import native_step  # Linux loader for non-Python hosts (build_fmu/native.py)
from .packaging import (build_slave_fmu, build_stamp, bytecode_resources, generation_tool, patch_fmu,
                        runtime_pythonfmu,
                        read_model_description_text, source_build_id)

__all__ = [
    "BuildError",
    "BuiltFmu",
    "FMI3_FOLDER",
    "NATIVE_FOLDER",
    "NativeBuilt",
    "NativeSkippedWarning",
    "PythonKernelsWarning",
    "CORE_DIR",
    "DEFAULT_OUT",
    "FMU_NAMES",
    "FMU_SRC",
    "build_all",
    "build_native",
    "build_one",
    "fmi3_model_description",
    "kit_version",
    "native_model_description",
    "requirements_for",
]

PathLike = Union[str, os.PathLike]

def _package_folder(package: str) -> Path:
    """The folder of one of the kit's installed packages (``uavarm.core``, ``uavarm.fmu_src``).

    Found through the import system, so it is the installed wheel's folder in site-packages, or
    the clone's folder for an editable install: the build never looks for a source tree.
    """
    folder = importlib.resources.files(package)
    if not isinstance(folder, Path):  # a zipped install: the build copies folders, it needs files
        raise ImportError(f"{package} is not installed as a folder ({folder}); install the kit unzipped")
    return folder


CORE_PACKAGE = "uavarm.core"       # the kit's name of the core ...
CORE_BUNDLED_NAME = "uavarm_core"  # ... and its name inside an FMU (loaded as uavarm_core__<build id>)
FMU_SRC = _package_folder("uavarm.fmu_src")  # the slave scripts and uavarm_boot.py
CORE_DIR = _package_folder(CORE_PACKAGE)
BOOT = FMU_SRC / "uavarm_boot.py"
DEFAULT_OUT = Path("dist")  # of the current folder
# Files of the core folder that are not bundled: caches, and a stamp left by an older layout.
_CORE_IGNORE = ("__pycache__", "*.pyc", "*.pyo", "_build_id.py")


def kit_version() -> str:
    """The installed kit's version (``pyproject.toml``, read with importlib.metadata).

    The build stamps it into every FMU (``version``, ``generationTool``, ``uavarm_build.json``):
    an FMU cannot read the metadata of a kit that need not be installed where it runs.
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("uavarm")
    except PackageNotFoundError as exc:
        raise BuildError("the uavarm distribution is not installed (no version to stamp into the FMUs); "
                         "install the kit: pip install -e . from the clone, or pip install uavarm-*.whl") from exc


# modelName -> (slave script in fmu_src, function of uavarm_core.fmi_support giving its table)
_FMUS = {
    "UAVARMPlant": ("uavarm_plant_slave.py", "plant_spec"),
    "UAVARMController": ("uavarm_controller_slave.py", "controller_spec"),
    "UAVARMReference": ("uavarm_reference_slave.py", "reference_spec"),
    "UAVARMSensors": ("uavarm_sensors_slave.py", "sensors_spec"),
    "UAVARMEstimator": ("uavarm_estimator_slave.py", "estimator_spec"),
}
# modelName -> the uavarm_core modules whose shipped_kernels() gives the kernels it ships
# (resources/kernels/<bundle>.*; the slave loads them with uavarm_core.codegen.load_bundle).
KERNEL_PROVIDERS: dict[str, tuple[str, ...]] = {
    "UAVARMPlant": ("plant",),
    "UAVARMController": ("controller",),
    "UAVARMReference": (),
    "UAVARMSensors": ("sensors",),
    "UAVARMEstimator": ("estimator",),
}
KERNEL_FOLDER = "kernels"
FMU_NAMES: tuple[str, ...] = tuple(_FMUS)

# Pins for the third-party packages the bundled code imports; the build refuses an import that
# is not listed, so requirements.txt cannot silently fall behind the code.
REQUIREMENT_PINS = {
    "numpy": "numpy>=1.24",
    "scipy": "scipy>=1.10",
}
# Imported by the bundled code but shipped inside the FMU.
_BUNDLED = {"uavarm_core", "uavarm_boot", "pythonfmu"}


class BuildError(RuntimeError):
    """An FMU could not be built; the message names the FMU and the reason."""


@contextlib.contextmanager
def _building(what: str):
    """Any exception of the block as a :class:`BuildError` ``"<what>: <type>: <message>"``
    (a BuildError passes as it is)."""
    try:
        yield
    except BuildError:
        raise
    except Exception as exc:
        raise BuildError(f"{what}: {type(exc).__name__}: {exc}") from exc


class PythonKernelsWarning(UserWarning):
    """An FMU was built with its generated Python kernels only (no C compiler, or
    ``UAVARM_KERNELS=python``): it works the same, its steps are slower."""


@dataclass(frozen=True)
class BuiltFmu:
    """One built FMU.

    Attributes
    ----------
    name : str
        modelName / modelIdentifier.
    path : Path
        The ``.fmu`` file.
    build_id : str
        Content hash of the bundled sources; the core loads as ``uavarm_core__<build_id>``.
    version : str
        The kit's version stamped into the FMU (``version`` and ``generationTool``).
    n_variables : int
    seconds : float
        Wall time of the build.
    kernels : tuple of (str, bool)
        The kernel bundles shipped in ``resources/kernels/`` and whether each was compiled
        (False: only its Python kernels are shipped).
    kernel_note : str
        Why a bundle was not compiled (empty when all were).
    """

    name: str
    path: Path
    build_id: str
    n_variables: int
    seconds: float
    kernels: tuple = ()
    kernel_note: str = ""
    version: str = ""

    @property
    def core_module(self) -> str:
        """The name under which the FMU loads its bundled core."""
        return f"uavarm_core__{self.build_id}"


def _core_module(name: str = "fmi_support"):
    """``uavarm.core.<name>``, the installed kit's core (the one the build bundles)."""
    return importlib.import_module(f"{CORE_PACKAGE}.{name}")



def _core_fmi_support():
    return _core_module("fmi_support")


def _arm(arm):
    """The arm a build is for (None: the default arm)."""
    return _core_module("arm").PAPER_ARM if arm is None else arm


def _spec_of(name: str, arm):
    """The variable table of FMU ``name`` for ``arm`` (``fmi_support.<model>_spec``)."""
    function = getattr(_core_fmi_support(), _FMUS[name][1])
    return function() if name == "UAVARMReference" else function(_arm(arm))


def _arm_resources(name: str, arm) -> dict[str, bytes]:
    """``resources/arm.json`` of the plant and the controller of a URDF arm (none for the default)."""
    arm = _arm(arm)
    if arm.is_paper or name == "UAVARMReference":
        return {}
    return {_core_fmi_support().ARM_RESOURCE: arm.to_json().encode("utf-8")}


def _kernel_resources(name: str, folder: Path, arm=None) -> tuple[dict[str, bytes], tuple, str]:
    """Trace and compile the kernels that FMU ``name`` ships, as extra resources.

    Returns ``(resources, kernels, note)`` for :func:`patch_fmu` and :class:`BuiltFmu`.
    """
    codegen = _core_module("codegen")
    compile_ = codegen.backend_choice() != "python" and codegen.find_compiler() is not None
    resources, kernels, notes = {}, [], []
    for module in KERNEL_PROVIDERS.get(name, ()):
        for bundle, sources in _core_module(module).shipped_kernels(_arm(arm)).items():
            info = codegen.write_bundle(folder, bundle, sources, compile=compile_)
            for f in info["files"]:
                resources[f"{KERNEL_FOLDER}/{f}"] = (folder / f).read_bytes()
            kernels.append((bundle, info["compiled"]))
            if not info["compiled"]:
                why = info["reason"] if compile_ else ("UAVARM_KERNELS=python" if codegen.backend_choice() == "python"
                                                       else "no C compiler found")
                notes.append(f"{bundle}: Python kernels only ({why})")
    return resources, tuple(kernels), "; ".join(notes)


def _stage_sources(dest: Path, script: Path) -> tuple[Path, Path, Path]:
    """The FMU's sources side by side in ``dest``, as they will sit in its ``resources/``.

    ``(script, core, boot)``: a copy of the slave script, of the core without caches, named
    ``uavarm_core``, and of ``uavarm_boot.py``. pythonfmu imports the script from its folder to
    read its variables, so the script finds its boot and core beside it, whatever the layout of
    the installed kit (in a wheel the core is ``uavarm/core``, the scripts ``uavarm/fmu_src``).
    """
    dest.mkdir(parents=True, exist_ok=True)
    staged_core = dest / CORE_BUNDLED_NAME
    shutil.copytree(CORE_DIR, staged_core, ignore=shutil.ignore_patterns(*_CORE_IGNORE))
    staged_script = Path(shutil.copy2(script, dest / script.name))
    staged_boot = Path(shutil.copy2(BOOT, dest / BOOT.name))
    return staged_script, staged_core, staged_boot


def _top_level_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def requirements_for(paths: Iterable[PathLike]) -> list[str]:
    """``requirements.txt`` lines for the third-party imports of the given sources.

    Raises
    ------
    BuildError
        If a source imports a package that has no entry in :data:`REQUIREMENT_PINS`.
    """
    found: dict[str, Path] = {}
    for top in map(Path, paths):
        for f in ([top] if top.is_file() else sorted(top.rglob("*.py"))):
            for name in _top_level_imports(f):
                found.setdefault(name, f)
    third_party = {n: f for n, f in found.items()
                   if n not in sys.stdlib_module_names and n not in _BUNDLED and n != "__future__"}
    unknown = sorted(set(third_party) - set(REQUIREMENT_PINS))
    if unknown:
        where = ", ".join(f"{n} (in {third_party[n].name})" for n in unknown)
        raise BuildError(f"the bundled code imports {where}: add a pin to uavarm.build.build.REQUIREMENT_PINS")
    return [REQUIREMENT_PINS[n] for n in sorted(third_party)]


def _var_meta(spec) -> dict[str, VarMeta]:
    return {
        v.name: VarMeta(unit=v.unit, description=v.description, depends_on=v.depends_on,
                        initial_depends_on=v.initial_depends_on, start=v.start)
        for v in spec.variables
    }


def build_one(name: str, out_dir: PathLike = DEFAULT_OUT, arm=None) -> BuiltFmu:
    """Build one FMU into ``out_dir/<name>.fmu`` (replacing an older one only on success).

    Parameters
    ----------
    name : str
        One of :data:`FMU_NAMES`.
    out_dir : path
        Created if missing.
    arm : uavarm.core.arm.Arm, optional
        The arm of the plant and the controller (``uavarm build --arm``); default the kit's.

    Raises
    ------
    BuildError
        Unknown name, or any step failed (the message says which).
    """
    if name not in _FMUS:
        raise BuildError(f"unknown FMU {name!r}; known: {', '.join(FMU_NAMES)}")
    start = time.perf_counter()
    script_name, spec_function = _FMUS[name]
    script = FMU_SRC / script_name
    spec = _spec_of(name, arm)
    version = kit_version()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with _building(name):
        with tempfile.TemporaryDirectory(prefix=f"uavarm_build_{name}_") as tmp:
            tmp = Path(tmp)
            staged_script, staged_core, staged_boot = _stage_sources(tmp / "src", script)
            staged = [staged_core, staged_boot]
            for rel, data in _arm_resources(name, arm).items():  # beside the script: read at build and run time
                (tmp / "src" / rel).write_bytes(data)
                staged.append(tmp / "src" / rel)
            # The id hashes the staged sources (the core under its bundled name), so it depends
            # neither on the temp folder nor on where the kit is installed.
            build_id = source_build_id([staged_script, *staged])
            requirements = requirements_for([staged_script, staged_core, staged_boot])
            raw = build_slave_fmu(staged_script, staged, tmp / "out", {})
            xml = finalize_model_description(
                read_model_description_text(raw), _var_meta(spec), description=spec.description,
                default_experiment=spec.default_experiment, version=version,
                generation_tool=f"UAVARM {version} ({generation_tool(raw)})")
            kernel_files, kernels, kernel_note = _kernel_resources(name, tmp / KERNEL_FOLDER, arm)
            extra = {"requirements.txt": ("\n".join(requirements) + "\n").encode("utf-8"),
                     **build_stamp(build_id, core_package=CORE_BUNDLED_NAME, fmu=name, script=script.name,
                                   kit_version=version),
                     **kernel_files}
            # The bundled pythonfmu, without the imports only building needs (replaces its files).
            runtime = runtime_pythonfmu(raw)
            slave_module = f"{script.stem}__{build_id}"
            # Bytecode, so that a first instance does not compile the bundled core from source.
            # (The kernels' Python is executed from its text, never imported: no bytecode.)
            modules = {k: v for k, v in extra.items() if k.endswith(".py") and not k.startswith(f"{KERNEL_FOLDER}/")}
            extra.update(bytecode_resources(raw, renames={script.name: f"{slave_module}.py"},
                                            extra_sources={**modules, **runtime}))
            patch_fmu(raw, xml, extra, slave_module=slave_module)
            if runtime:
                patch_fmu(raw, xml, runtime, overwrite=True)
            native_step(raw)  # binaries/linux64: libpython loader (build_fmu/native.py)
            target = out_dir / f"{name}.fmu"
            shutil.move(str(raw), str(target))
            target.chmod(0o644)  # the temporary file's 0600 would keep other users out
    if kernel_note:
        warnings.warn(f"{name}: {kernel_note}", PythonKernelsWarning, stacklevel=2)
    return BuiltFmu(name, target.resolve(), build_id, len(spec.variables), time.perf_counter() - start,
                    kernels, kernel_note, version)


def build_all(out_dir: PathLike = DEFAULT_OUT, names: Optional[Iterable[str]] = None,
              report: Optional[Callable[[BuiltFmu], None]] = None, native: Optional[bool] = None,
              arm=None) -> list[BuiltFmu]:
    """Build the FMUs ``names`` (default: all of :data:`FMU_NAMES`) into ``out_dir``, and their native twins
    into ``out_dir/native`` (:func:`build_native`) and their FMI 3.0 twins into
    ``out_dir/fmi3``.

    Parameters
    ----------
    out_dir : path
        Folder for the ``.fmu`` files; created if missing.
    names : iterable of str, optional
        A subset of :data:`FMU_NAMES`.
    report : callable, optional
        Called with each :class:`BuiltFmu` (and :class:`NativeBuilt`) as soon as it is built.
    native : bool, optional
        Build the native FMUs (FMI 2.0 and FMI 3.0) too. None (the default) reads ``UAVARM_NATIVE``: ``0`` skips
        them, ``1`` makes a machine without a C compiler an error; unset, such a machine gets
        a :class:`NativeSkippedWarning` and the pythonfmu FMUs only. A native build that fails
        with a compiler present raises :class:`BuildError` in every case: it is a bug, not a
        missing tool.
    arm : uavarm.core.arm.Arm, optional
        The arm of the plant and the controller (``uavarm build --arm``, docs/arms.md); default
        the kit's roll-tilt wrist.

    Returns
    -------
    list of BuiltFmu
        The pythonfmu FMUs (the native ones are ``out_dir/native/<name>.fmu``).
    """
    built = []
    names = FMU_NAMES if names is None else tuple(names)
    for name in names:
        fmu = build_one(name, out_dir, arm)
        if report is not None:
            report(fmu)
        built.append(fmu)
    switch = os.environ.get(NATIVE_SWITCH, "").strip().lower()
    if native is False or (native is None and switch in _OFF):
        return built
    from . import platforms as native_platforms

    if native_platforms.compiler_of(native_platforms.platform("linux64")) is None:
        reason = "no C compiler found (set CC, or install gcc)"
        if native is True or switch in _ON:
            raise BuildError(f"native FMUs: {reason}")
        warnings.warn(f"native FMUs not built: {reason}; {NATIVE_SWITCH}=1 makes this an error",
                      NativeSkippedWarning, stacklevel=2)
        return built
    # The sources are generated here, one FMU after the other; their compilers then run for all
    # ten FMUs at once (the FMI 3.0 FMUs are of the same C), so that every core has one to run
    # while another FMU's last platform compiles. Reported in order, each when it is written.
    jobs = [_native_job(name, Path(out_dir) / folder, None, version, arm)
            for folder, version in ((NATIVE_FOLDER, 2), (FMI3_FOLDER, 3)) for name in names]
    with ThreadPoolExecutor(max_workers=max(1, os.cpu_count() or 1)) as pool:
        for future in [pool.submit(job) for job in jobs]:
            fmu = future.result()
            if report is not None:
                report(fmu)
    return built


# ---------------------------------------------------------------------------------------------
# The native FMUs
# ---------------------------------------------------------------------------------------------

NATIVE_FOLDER = "native"  # of the build's out_dir
NATIVE_SWITCH = "UAVARM_NATIVE"
_OFF = {"0", "off", "no", "false", "skip"}
_ON = {"1", "on", "yes", "true"}
# The categories the native layer logs with (fmu_src/native/util.c: one per status, and logAll).
NATIVE_LOG_CATEGORIES = (
    ("logStatusOk", "Log messages with fmi2OK status (with loggingOn only)."),
    ("logStatusWarning", "Log messages with fmi2Warning status."),
    ("logStatusDiscard", "Log messages with fmi2Discard status."),
    ("logStatusError", "Log messages with fmi2Error status."),
    ("logStatusFatal", "Log messages with fmi2Fatal status."),
    ("logAll", "Log all messages."),
)
# What the generator is given before the GUID and the build id are known: both hash what it
# writes with these in their place (:func:`build_native`).
_PLACEHOLDER_GUID = "00000000-0000-0000-0000-000000000000"
_PLACEHOLDER_BUILD_ID = "0" * 16
# Names the GUIDs of the kit's native FMUs (uuid5 of the content hash in this namespace).
_GUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "urn:uavarm:native-fmu")


class NativeSkippedWarning(UserWarning):
    """The native FMUs were not built: the machine has no C compiler."""


@dataclass(frozen=True)
class NativeBuilt:
    """One native FMU as :func:`build_native` wrote it.

    Attributes
    ----------
    name : str
    path : Path
    guid : str
        Its own, from the hash of its sources and modelDescription.
    build_id : str
        The same hash, shorter: the build id of its serialized FMU states.
    n_variables : int
    platforms : tuple of str
        The platforms it has a binary for (the others: ``skipped``, with the reason).
    skipped : dict of str to str
    sizes : dict of str to int
        Bytes of each binary.
    seconds : float
        Wall time of the build.
    """

    name: str
    path: Path
    guid: str
    build_id: str
    n_variables: int
    platforms: tuple
    skipped: dict
    sizes: dict
    seconds: float

    @property
    def core_module(self) -> str:
        """What :attr:`BuiltFmu.core_module` names: no Python core is loaded."""
        return "none (native C)"


def native_model_description(name: str, guid: str, version: Optional[str] = None, arm=None) -> str:
    """The native FMU's modelDescription.xml, from the same table as its pythonfmu twin's.

    The variables come from ``uavarm.core.fmi_support.<model>_spec()`` in spec order (value
    reference = position, as pythonfmu numbers them) and go through
    :func:`finalize_model_description` with :func:`_var_meta`, as the twin's do: names, value
    references, units, causalities, variabilities, descriptions, start values, output
    dependencies and the DefaultExperiment are the twin's. What differs says what the FMU is:
    its own GUID, ``generationTool`` naming the native build, ``needsExecutionTool="false"``,
    the log categories of the C layer, and ``<SourceFiles>`` listing ``all.c``.
    """
    if name not in _FMUS:
        raise BuildError(f"unknown FMU {name!r}; known: {', '.join(FMU_NAMES)}")
    spec = _spec_of(name, arm)
    version = kit_version() if version is None else version
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": name, "guid": guid,
        "generationTool": f"UAVARM {version} (native C: uavarm.build.cgen, uavarm.build.platforms)",
        "variableNamingConvention": "structured", "author": "UAVARM developers"})
    cs = ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": name, "needsExecutionTool": "false", "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false", "canBeInstantiatedOnlyOncePerProcess": "false",
        "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true"})
    ET.SubElement(ET.SubElement(cs, "SourceFiles"), "File", {"name": "all.c"})
    categories = ET.SubElement(root, "LogCategories")
    for category, description in NATIVE_LOG_CATEGORIES:
        ET.SubElement(categories, "Category", {"name": category, "description": description})
    variables = ET.SubElement(root, "ModelVariables")
    for vr, v in enumerate(spec.variables):
        sv = ET.SubElement(variables, "ScalarVariable", {"name": v.name, "valueReference": str(vr),
                                                          "causality": v.causality})
        ET.SubElement(sv, v.kind)  # the start (parameters, inputs) comes from the table's VarMeta
    return finalize_model_description(
        ET.tostring(root, encoding="unicode"), _var_meta(spec), description=spec.description,
        default_experiment=spec.default_experiment, version=version)


FMI3_FOLDER = "fmi3"  # of the build's out_dir: the FMI 3.0 native FMUs
# FMI 3.0 types of the FMI 2.0 elements (every variable is a scalar).
_FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "String": "String", "Boolean": "Boolean"}


def fmi3_model_description(fmi2_xml: str) -> str:
    """The FMI 3.0 modelDescription.xml of a native FMU, from its FMI 2.0 one.

    One table gives both (:func:`native_model_description` writes the FMI 2.0 text from the
    spec), so the names, value references, units, descriptions, causalities, variabilities,
    initials, start values, unit definitions, log categories, DefaultExperiment and output
    dependencies cannot differ. What FMI 3.0 changes: ``instantiationToken`` for the GUID;
    ``<Float64>``, ``<Int32>``, ``<String>`` (with ``<Start value=...>``) elements with the
    variability written out; the independent variable ``time`` at the value reference after the
    model's (the FMI 3 layer's ``VR_TIME``); ``<Output>`` and ``<InitialUnknown>`` with value
    references for FMI 2's indices; ``<CoSimulation>`` with FMI 3's attributes,
    ``hasEventMode="false"`` and no ``<SourceFiles>`` (``sources/buildDescription.xml`` says it).
    """
    src = ET.fromstring(fmi2_xml)
    attrs = {k: v for k, v in src.attrib.items() if k not in ("fmiVersion", "guid")}
    root = ET.Element("fmiModelDescription", {"fmiVersion": "3.0", "modelName": attrs.pop("modelName"),
                                              "instantiationToken": src.get("guid"), **attrs})
    cs2 = src.find("CoSimulation")
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": cs2.get("modelIdentifier"), "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false", "canGetAndSetFMUState": "true",
        "canSerializeFMUState": "true", "canHandleVariableCommunicationStepSize": "true",
        "hasEventMode": "false", "providesIntermediateUpdate": "false", "mightReturnEarlyFromDoStep": "false",
        "canReturnEarlyAfterIntermediateUpdate": "false"})
    for tag in ("UnitDefinitions", "LogCategories", "DefaultExperiment"):
        element = src.find(tag)
        if element is not None:
            root.append(element)
    for category in root.iter("Category"):
        category.set("description", category.get("description", "").replace("fmi2", "fmi3"))
    variables = ET.SubElement(root, "ModelVariables")
    scalars = src.findall("ModelVariables/ScalarVariable")
    time_vr = len(scalars)
    if any(int(sv.get("valueReference")) >= time_vr for sv in scalars):
        raise BuildError("the native FMUs number their value references 0 .. n-1 (time takes n)")
    ET.SubElement(variables, "Float64", {"name": "time", "valueReference": str(time_vr), "causality": "independent",
                                         "variability": "continuous", "description": "simulation time"})
    vr_of_index = {}
    for index, sv in enumerate(scalars, start=1):
        typed = sv[0]
        kind = _FMI3_TYPES[typed.tag]
        vr_of_index[str(index)] = sv.get("valueReference")
        a = {"name": sv.get("name"), "valueReference": sv.get("valueReference")}
        for key in ("description", "causality"):
            if sv.get(key) is not None:
                a[key] = sv.get(key)
        a["variability"] = sv.get("variability") or ("continuous" if kind == "Float64" else "discrete")
        if sv.get("initial") is not None:
            a["initial"] = sv.get("initial")
        for key, value in typed.attrib.items():
            if key != "start" or kind != "String":
                a[key] = value
        v3 = ET.SubElement(variables, kind, a)
        if kind == "String" and typed.get("start") is not None:
            ET.SubElement(v3, "Start", {"value": typed.get("start")})
    structure = ET.SubElement(root, "ModelStructure")
    for group, tag in (("Outputs", "Output"), ("InitialUnknowns", "InitialUnknown")):
        for unknown in src.findall(f"ModelStructure/{group}/Unknown"):
            a = {"valueReference": vr_of_index[unknown.get("index")]}
            if unknown.get("dependencies") is not None:
                a["dependencies"] = " ".join(vr_of_index[i] for i in unknown.get("dependencies").split())
                if unknown.get("dependenciesKind") is not None:
                    a["dependenciesKind"] = unknown.get("dependenciesKind")
            ET.SubElement(structure, tag, a)
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _native_resources(name: str, arm=None) -> dict[str, bytes]:
    """``resources/`` of a native FMU: the Reference FMU's example waypoints, where the
    pythonfmu twin has them (``reference.EXAMPLE_WAYPOINTS_RELATIVE``); a URDF arm's
    ``arm.json``, as the twin has it (the C has the arm built in: it reads no file)."""
    if name != "UAVARMReference":
        # Every FMU has its resources folder: the native layer, as the pythonfmu FMUs' loader,
        # refuses an fmi2Instantiate whose resources folder does not exist (error contract).
        return {"README.txt": f"The resources folder of the native {name}; it reads no file from here.\n".encode(),
                **_arm_resources(name, arm)}
    reference = _core_module("reference")
    return {reference.EXAMPLE_WAYPOINTS_RELATIVE: Path(reference.EXAMPLE_WAYPOINTS_FILE).read_bytes()}


def _content_hash(model_description: str, sources: dict, resources: dict) -> str:
    digest = hashlib.sha256()
    for key, data in (("modelDescription.xml", model_description.encode("utf-8")),
                      *sorted((f"sources/{k}", v.encode("utf-8")) for k, v in sources.items()),
                      *sorted((f"resources/{k}", v) for k, v in resources.items())):
        digest.update(key.encode("utf-8") + b"\0" + data + b"\0")
    return digest.hexdigest()


def build_native(name: str, out_dir: PathLike, platforms: Optional[Iterable[str]] = None,
                 fmi_version: int = 2, arm=None) -> NativeBuilt:
    """Build the native FMU ``name`` into ``out_dir/<name>.fmu``.

    The generator writes the sources with placeholders for the GUID and the build id first;
    the SHA-256 of those sources, the modelDescription and the resources gives both (the GUID
    as a name-based UUID of the hash), and the sources are written again with them. The same
    kit therefore builds the same GUID, and any change of the C, a variable or a resource
    another one.

    Parameters
    ----------
    name : str
        One of :data:`FMU_NAMES`.
    out_dir : path
    platforms : iterable of str, optional
        Default: all of :data:`uavarm.build.platforms.PLATFORMS` (a missing cross compiler
        skips its platform with a warning).
    fmi_version : {2, 3}
        2: the FMI 2.0 FMU (``fmi2Functions.c``); 3: the FMI 3.0 co-simulation FMU of the same
        C with ``fmi3Functions.c`` (:func:`fmi3_model_description`, binaries under
        FMI 3's platform names). Each has its own GUID and build id.
    arm : uavarm.core.arm.Arm, optional
        The arm of the plant and the controller; default the kit's.

    Raises
    ------
    BuildError
        The sources cannot be generated or do not compile (the message has the compiler's).
    """
    return _native_job(name, out_dir, platforms, fmi_version, arm)()


def _native_job(name: str, out_dir: PathLike, platforms: Optional[Iterable[str]], fmi_version: int,
                arm) -> Callable[[], NativeBuilt]:
    """:func:`build_native` in two steps: this generates the sources and the modelDescription
    (Python, in the calling thread), and returns the step that compiles them and writes the FMU
    (compilers in their own processes, so several of these may run at once in threads)."""
    from . import cgen, platforms as native_platforms

    start = time.perf_counter()
    version = kit_version()
    with _building(f"native {name}"):
        resources = _native_resources(name, arm)
        if fmi_version not in (2, 3):
            raise BuildError(f"fmi_version {fmi_version!r}: 2 or 3")

        def description(guid: str) -> str:
            xml2 = native_model_description(name, guid, version, arm)
            return xml2 if fmi_version == 2 else fmi3_model_description(xml2)

        draft = cgen.model_sources(name, _PLACEHOLDER_GUID, _PLACEHOLDER_BUILD_ID, fmi_version, arm)
        digest = _content_hash(description(_PLACEHOLDER_GUID), draft, resources)
        guid, build_id = str(uuid.uuid5(_GUID_NAMESPACE, digest)), digest[:16]
        if fmi_version == 3:
            guid = "{" + guid + "}"  # FMI 3.0's instantiationToken, as Reference-FMUs write it
        xml = description(guid)
        sources = cgen.model_sources(name, guid, build_id, fmi_version, arm)
        desc = native_platforms.BuildDescription(
            name, ("all.c",), tuple(sorted({str(Path(k).parent) for k in sources if k.endswith(".h")} - {"."})))
        n_variables = len(_spec_of(name, arm).variables)
    generated = time.perf_counter() - start

    def compile_and_write() -> NativeBuilt:
        begin = time.perf_counter()
        with _building(f"native {name}"):
            fmu = native_platforms.build_native_fmu(Path(out_dir) / f"{name}.fmu", xml, sources, desc, resources,
                                                    platforms=platforms, fmi_version=fmi_version)
        return NativeBuilt(name, fmu.path, guid, build_id, n_variables, fmu.platforms, fmu.skipped, fmu.sizes,
                           generated + time.perf_counter() - begin)

    return compile_and_write
