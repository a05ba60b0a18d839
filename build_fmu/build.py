"""Build the kit's three FMUs from ``fmu_src/``: pythonfmu, then the finished modelDescription.

For each FMU: a clean copy of ``fmu_src/uavarm_core`` (no ``__pycache__``) and
``fmu_src/uavarm_boot.py`` are bundled with the slave script by pythonfmu (state handling and
serialization on); the modelDescription is rewritten from the FMU's variable table in
``uavarm_core.fmi_support`` (units, descriptions, exact start values and dependencies); the
archive gets ``resources/requirements.txt`` (for ``pythonfmu deploy``), the build stamp, and the
slave module renamed to ``<script>__<build id>``, so that FMUs of different builds loaded in one
process each run their own bundled code, and hash-checked bytecode of every bundled source (a
first instance would otherwise compile the core from source).

Generated kernels. Each FMU lists the core functions that give the kernel libraries it ships
(``shipped_kernels()`` of a core module, returning ``{bundle name: kernel sources}``). The build
traces them, compiles each library with the system C compiler
(:func:`uavarm_core.codegen.write_bundle`) and puts it in ``resources/kernels/``: the shared
object (for the build machine's platform, linux64 here), the C, the generated Python (the
fallback where the object cannot be loaded) and a manifest. Without a C compiler (or with
``UAVARM_KERNELS=python``) only the Python kernels are shipped, :attr:`BuiltFmu.kernels` says
so and a :class:`PythonKernelsWarning` is issued.
"""
from __future__ import annotations

import ast
import importlib
import os
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Optional, Union

from .modeldesc import VarMeta, finalize_model_description
from .native import native_step  # Linux loader for non-Python hosts (build_fmu/native.py)
from .packaging import (build_slave_fmu, build_stamp, bytecode_resources, patch_fmu, read_model_description_text,
                        source_build_id)

__all__ = [
    "BuildError",
    "BuiltFmu",
    "PythonKernelsWarning",
    "CORE_DIR",
    "DEFAULT_OUT",
    "FMU_NAMES",
    "FMU_SRC",
    "REPO",
    "build_all",
    "build_one",
    "requirements_for",
]

PathLike = Union[str, os.PathLike]

REPO = Path(__file__).resolve().parents[1]
FMU_SRC = REPO / "fmu_src"
CORE_DIR = FMU_SRC / "uavarm_core"
BOOT = FMU_SRC / "uavarm_boot.py"
DEFAULT_OUT = REPO / "dist"

# modelName -> (slave script in fmu_src, function of uavarm_core.fmi_support giving its table)
_FMUS = {
    "UAVARMPlant": ("uavarm_plant_slave.py", "plant_spec"),
    "UAVARMController": ("uavarm_controller_slave.py", "controller_spec"),
    "UAVARMReference": ("uavarm_reference_slave.py", "reference_spec"),
}
# modelName -> the uavarm_core modules whose shipped_kernels() gives the kernels it ships
# (resources/kernels/<bundle>.*; the slave loads them with uavarm_core.codegen.load_bundle).
KERNEL_PROVIDERS: dict[str, tuple[str, ...]] = {
    "UAVARMPlant": ("plant",),
    "UAVARMController": ("controller",),
    "UAVARMReference": (),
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

    @property
    def core_module(self) -> str:
        """The name under which the FMU loads its bundled core."""
        return f"uavarm_core__{self.build_id}"


def _core_module(name: str = "fmi_support"):
    """``uavarm_core.<name>`` from this repository's ``fmu_src`` (imported once)."""
    loaded = sys.modules.get("uavarm_core")
    if loaded is None:
        sys.path.insert(0, str(FMU_SRC))
        try:
            _import_whole_core()
        finally:
            sys.path.remove(str(FMU_SRC))
    else:
        where = [Path(p).resolve() for p in getattr(loaded, "__path__", [])]
        if CORE_DIR.resolve() not in where:
            raise BuildError(f"this process already imported another uavarm_core (from {where}); "
                             f"build from a process that has not, or from {CORE_DIR}")
        _import_whole_core()
    return importlib.import_module(f"uavarm_core.{name}")


def _import_whole_core() -> None:
    """Every module of the core, before any FMU is staged.

    The package has no ``__init__.py``: a submodule imported later would be looked up on the
    namespace path of that moment, which a build's staged copies may have joined, and two
    copies of one module (scalar's ``Traced``, say) do not mix in one trace.
    """
    for path in sorted(CORE_DIR.glob("*.py")):
        importlib.import_module(f"uavarm_core.{path.stem}")


def _core_fmi_support():
    return _core_module("fmi_support")


def _kernel_resources(name: str, folder: Path) -> tuple[dict[str, bytes], tuple, str]:
    """Trace and compile the kernels that FMU ``name`` ships, as extra resources.

    Returns ``(resources, kernels, note)`` for :func:`patch_fmu` and :class:`BuiltFmu`.
    """
    codegen = _core_module("codegen")
    compile_ = codegen.backend_choice() != "python" and codegen.find_compiler() is not None
    resources, kernels, notes = {}, [], []
    for module in KERNEL_PROVIDERS.get(name, ()):
        for bundle, sources in _core_module(module).shipped_kernels().items():
            info = codegen.write_bundle(folder, bundle, sources, compile=compile_)
            for f in info["files"]:
                resources[f"{KERNEL_FOLDER}/{f}"] = (folder / f).read_bytes()
            kernels.append((bundle, info["compiled"]))
            if not info["compiled"]:
                why = info["reason"] if compile_ else ("UAVARM_KERNELS=python" if codegen.backend_choice() == "python"
                                                       else "no C compiler found")
                notes.append(f"{bundle}: Python kernels only ({why})")
    return resources, tuple(kernels), "; ".join(notes)


def _stage_core(dest: Path) -> Path:
    """A copy of the core without caches (and without a stale stamp) to bundle."""
    staged = dest / CORE_DIR.name
    shutil.copytree(CORE_DIR, staged, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo", "_build_id.py"))
    return staged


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
        raise BuildError(f"the bundled code imports {where}: add a pin to build_fmu.build.REQUIREMENT_PINS")
    return [REQUIREMENT_PINS[n] for n in sorted(third_party)]


def _var_meta(spec) -> dict[str, VarMeta]:
    return {
        v.name: VarMeta(unit=v.unit, description=v.description, depends_on=v.depends_on,
                        initial_depends_on=v.initial_depends_on, start=v.start)
        for v in spec.variables
    }


def build_one(name: str, out_dir: PathLike = DEFAULT_OUT) -> BuiltFmu:
    """Build one FMU into ``out_dir/<name>.fmu`` (replacing an older one only on success).

    Parameters
    ----------
    name : str
        One of :data:`FMU_NAMES`.
    out_dir : path
        Created if missing.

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
    spec = getattr(_core_fmi_support(), spec_function)()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with tempfile.TemporaryDirectory(prefix=f"uavarm_build_{name}_") as tmp:
            tmp = Path(tmp)
            staged_core = _stage_core(tmp / "src")
            # The id hashes the sources themselves, so it does not depend on the temp folder.
            build_id = source_build_id([script, CORE_DIR, BOOT])
            requirements = requirements_for([script, staged_core, BOOT])
            raw = build_slave_fmu(script, [staged_core, BOOT], tmp / "out", {})
            xml = finalize_model_description(
                read_model_description_text(raw), _var_meta(spec), description=spec.description,
                default_experiment=spec.default_experiment)
            kernel_files, kernels, kernel_note = _kernel_resources(name, tmp / KERNEL_FOLDER)
            extra = {"requirements.txt": ("\n".join(requirements) + "\n").encode("utf-8"),
                     **build_stamp(build_id, core_package=CORE_DIR.name, fmu=name, script=script.name),
                     **kernel_files}
            slave_module = f"{script.stem}__{build_id}"
            # Bytecode, so that a first instance does not compile the bundled core from source.
            # (The kernels' Python is executed from its text, never imported: no bytecode.)
            modules = {k: v for k, v in extra.items() if k.endswith(".py") and not k.startswith(f"{KERNEL_FOLDER}/")}
            extra.update(bytecode_resources(raw, renames={script.name: f"{slave_module}.py"},
                                            extra_sources=modules))
            patch_fmu(raw, xml, extra, slave_module=slave_module)
            native_step(raw)  # binaries/linux64: libpython loader (build_fmu/native.py)
            target = out_dir / f"{name}.fmu"
            shutil.move(str(raw), str(target))
            target.chmod(0o644)  # the temporary file's 0600 would keep other users out
    except BuildError:
        raise
    except Exception as exc:
        raise BuildError(f"{name}: {type(exc).__name__}: {exc}") from exc
    if kernel_note:
        warnings.warn(f"{name}: {kernel_note}", PythonKernelsWarning, stacklevel=2)
    return BuiltFmu(name, target.resolve(), build_id, len(spec.variables), time.perf_counter() - start,
                    kernels, kernel_note)


def build_all(out_dir: PathLike = DEFAULT_OUT, names: Optional[Iterable[str]] = None,
              report: Optional[Callable[[BuiltFmu], None]] = None) -> list[BuiltFmu]:
    """Build the FMUs ``names`` (default: all three) into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Folder for the ``.fmu`` files; created if missing.
    names : iterable of str, optional
        A subset of :data:`FMU_NAMES`.
    report : callable, optional
        Called with each :class:`BuiltFmu` as soon as it is built.

    Returns
    -------
    list of BuiltFmu
    """
    built = []
    for name in (FMU_NAMES if names is None else tuple(names)):
        fmu = build_one(name, out_dir)
        if report is not None:
            report(fmu)
        built.append(fmu)
    return built
