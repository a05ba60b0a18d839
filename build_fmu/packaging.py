"""Build a slave script into an FMU with pythonfmu, then rewrite the FMU archive.

pythonfmu's ``FmuBuilder.build_FMU`` leaves the building process changed: it puts the
script's folder on ``sys.path`` and the script (and whatever it imports from its folder, e.g.
``uavarm_core``) in ``sys.modules``. An FMU later loaded in the same process would then
silently run those cached modules instead of the copies bundled in its ``resources/``,
because the pythonfmu wrapper imports by module name. :func:`build_slave_fmu` undoes that.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import marshal
import os
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path, PurePosixPath
from typing import Any, Iterable, Mapping, Optional, Union

__all__ = [
    "PackagingError",
    "build_slave_fmu",
    "build_stamp",
    "bytecode_resources",
    "generation_tool",
    "patch_fmu",
    "read_model_description_text",
    "runtime_pythonfmu",
    "source_build_id",
]

PathLike = Union[str, os.PathLike]

# Capabilities every FMU of the kit declares: the master saves and restores slave state.
_REQUIRED_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}


class PackagingError(RuntimeError):
    """Building or rewriting an FMU archive failed; the message names the file and the reason."""


def _fmi2_option_names() -> set[str]:
    from pythonfmu.fmi2slave import FMI2_MODEL_OPTIONS

    return {opt.name for opt in FMI2_MODEL_OPTIONS}


def _is_under(path: Optional[str], roots: Iterable[Path]) -> bool:
    if not path:
        return False
    try:
        resolved = Path(path).resolve()
    except OSError:
        return False
    return any(resolved == root or root in resolved.parents for root in roots)


def _in_pythonfmu_tempdir(path: Optional[str]) -> bool:
    """True for files in the ``pythonfmu_*`` folder that build_FMU copies the sources to."""
    if not path:
        return False
    tmp = Path(tempfile.gettempdir()).resolve()
    resolved = Path(path).resolve()
    return any(parent.parent == tmp and parent.name.startswith("pythonfmu_") for parent in resolved.parents)


def build_slave_fmu(script: PathLike, project_files: Iterable[PathLike], dest_dir: PathLike,
                    options: Optional[Mapping[str, Any]] = None) -> Path:
    """Build ``script`` into an FMU with state handling enabled.

    Parameters
    ----------
    script : path
        The slave script (one ``Fmi2Slave`` subclass).
    project_files : iterable of path
        Files and folders copied into ``resources/`` next to the script (e.g. the
        ``uavarm_core`` package folder).
    dest_dir : path
        Folder that receives ``<modelIdentifier>.fmu``; created if missing.
    options : mapping, optional
        FMI 2.0 CoSimulation capability flags by their modelDescription names
        (``canHandleVariableCommunicationStepSize``, ``needsExecutionTool``, ...).
        ``canGetAndSetFMUstate`` and ``canSerializeFMUstate`` are always true.

    Returns
    -------
    Path
        The FMU file.

    Raises
    ------
    PackagingError
        If an option name is unknown (pythonfmu would ignore it silently), a required
        capability is switched off, or pythonfmu fails.
    """
    from pythonfmu.builder import FmuBuilder

    script = Path(script).resolve()
    if not script.is_file():
        raise PackagingError(f"slave script {script} does not exist")
    project_paths = [Path(p).resolve() for p in project_files]
    for p in project_paths:
        if not p.exists():
            raise PackagingError(f"project file {p} (for {script.name}) does not exist")

    merged = dict(options or {})
    unknown = set(merged) - _fmi2_option_names()
    if unknown:
        raise PackagingError(
            f"unknown FMU options {sorted(unknown)}; pythonfmu knows {sorted(_fmi2_option_names())}")
    for name, value in _REQUIRED_OPTIONS.items():
        if name in merged and bool(merged[name]) != value:
            raise PackagingError(f"{name} must stay {value} for the kit's FMUs (the master saves and restores state)")
        merged[name] = value

    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)

    saved_path = list(sys.path)
    saved_modules = set(sys.modules)
    roots = [script.parent, *project_paths]
    # pythonfmu imports the script from its own folder (which it puts on sys.path): the
    # caller stages the project files beside the script (uavarm.build.build._stage_sources), so
    # the script's imports resolve at build time as they will inside resources/.
    try:
        fmu_path = FmuBuilder.build_FMU(script, dest=dest, project_files=project_paths, **merged)
    except Exception as exc:  # pythonfmu raises bare Exception/AssertionError/ValueError
        raise PackagingError(f"pythonfmu could not build {script.name}: {exc}") from exc
    finally:
        sys.path[:] = saved_path  # what pythonfmu added
        for name in set(sys.modules) - saved_modules:
            module = sys.modules.get(name)
            # Only modules loaded from the script's folder, the project files or pythonfmu's
            # temp copy: numpy & co. cannot be imported twice in one process.
            # A namespace package (no __init__.py, like uavarm_core) has only __path__.
            origin = getattr(module, "__file__", None) or next(iter(getattr(module, "__path__", None) or []), None)
            if name == script.stem or _is_under(origin, roots) or _in_pythonfmu_tempdir(origin):
                del sys.modules[name]
    return Path(fmu_path)


def generation_tool(fmu_path: PathLike) -> str:
    """The ``generationTool`` attribute of an FMU's modelDescription (pythonfmu's, for a raw build)."""
    where = str(fmu_path)
    try:
        root = ET.fromstring(read_model_description_text(fmu_path))
    except ET.ParseError as exc:
        raise PackagingError(f"{where}: modelDescription.xml is not well-formed ({exc})") from exc
    return root.get("generationTool", "")


def read_model_description_text(fmu_path: PathLike) -> str:
    """Return ``modelDescription.xml`` of an FMU as text."""
    try:
        with zipfile.ZipFile(fmu_path) as zf:
            return zf.read("modelDescription.xml").decode("utf-8")
    except (KeyError, zipfile.BadZipFile, FileNotFoundError) as exc:
        raise PackagingError(f"{fmu_path}: cannot read modelDescription.xml ({exc})") from exc


def _model_identity(xml_text: str, where: str) -> tuple[str, str]:
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise PackagingError(f"{where}: modelDescription.xml is not well-formed ({exc})") from exc
    cs = root.find("CoSimulation")
    if cs is None or not cs.get("modelIdentifier"):
        raise PackagingError(f"{where}: modelDescription.xml has no CoSimulation/@modelIdentifier")
    return root.get("guid", ""), cs.get("modelIdentifier")


def _resource_arcname(name: str) -> str:
    posix = PurePosixPath(name.replace("\\", "/"))
    if posix.is_absolute() or ".." in posix.parts or not posix.parts:
        raise PackagingError(f"extra resource {name!r}: must be a relative path inside resources/")
    return str(PurePosixPath("resources") / posix)


def patch_fmu(fmu_path: PathLike, new_model_description: str,
              extra_resources: Optional[Mapping[str, bytes]] = None, *,
              slave_module: Optional[str] = None, overwrite: bool = False) -> Path:
    """Replace modelDescription.xml and add files under ``resources/``, in place.

    Every other entry keeps its bytes, timestamp, permissions and compression. The archive is
    written to a temporary file next to ``fmu_path`` and moved over it, so a failure leaves the
    original FMU intact.

    Parameters
    ----------
    fmu_path : path
        The FMU to rewrite.
    new_model_description : str
        The new modelDescription.xml. Its guid and modelIdentifier must equal the old ones:
        the binary is named after the modelIdentifier and importers pass the guid.
    extra_resources : mapping of str to bytes, optional
        Paths relative to ``resources/`` (``"requirements.txt"``, ``"uavarm_build.json"``).
    slave_module : str, optional
        Rename the bundled slave script to ``resources/<slave_module>.py`` and point
        ``resources/slavemodule.txt`` at it. The wrapper imports the slave by this name, so a
        name unique to the build keeps two builds of one script apart in one process.
    overwrite : bool
        Allow ``extra_resources`` to replace files that already exist in the FMU.

    Returns
    -------
    Path
        ``fmu_path``.

    Raises
    ------
    PackagingError
        If the FMU cannot be read, the identity of the model would change, or a resource
        name is illegal or already taken.
    """
    fmu_path = Path(fmu_path)
    old_xml = read_model_description_text(fmu_path)
    old_guid, old_id = _model_identity(old_xml, str(fmu_path))
    new_guid, new_id = _model_identity(new_model_description, "new model description")
    if (old_guid, old_id) != (new_guid, new_id):
        raise PackagingError(
            f"{fmu_path}: the new model description is for guid={new_guid!r}, modelIdentifier={new_id!r}, "
            f"the FMU is guid={old_guid!r}, modelIdentifier={old_id!r}")

    extra = {_resource_arcname(k): bytes(v) for k, v in (extra_resources or {}).items()}

    with zipfile.ZipFile(fmu_path) as src:
        infos = src.infolist()
        names = {i.filename for i in infos}
        renames: dict[str, str] = {}
        replaced: dict[str, bytes] = {}
        if slave_module is not None:
            if not slave_module.isidentifier():
                raise PackagingError(f"slave_module {slave_module!r} is not a Python module name")
            old_module = src.read("resources/slavemodule.txt").decode("utf-8").strip()
            old_arc, new_arc = f"resources/{old_module}.py", f"resources/{slave_module}.py"
            if old_arc not in names:
                raise PackagingError(f"{fmu_path}: slavemodule.txt names {old_module!r} but {old_arc} is missing")
            if new_arc in names and new_arc != old_arc:
                raise PackagingError(f"{fmu_path}: {new_arc} already exists")
            renames[old_arc] = new_arc
            replaced["resources/slavemodule.txt"] = slave_module.encode("utf-8")
        clashes = sorted(set(extra) & (names | set(renames.values())))
        if clashes and not overwrite:
            raise PackagingError(f"{fmu_path}: resources already present {clashes}; pass overwrite=True to replace them")

        fd, tmp_name = tempfile.mkstemp(prefix=fmu_path.stem + ".", suffix=".fmu.tmp", dir=fmu_path.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp_name, "w", compression=zipfile.ZIP_DEFLATED) as dst:
                for info in infos:
                    name = info.filename
                    if name == "modelDescription.xml":
                        data = new_model_description.encode("utf-8")
                    elif name in extra:
                        continue  # written below with the new content
                    elif name in replaced:
                        data = replaced[name]
                    else:
                        data = src.read(info)
                    out = zipfile.ZipInfo(renames.get(name, name), date_time=info.date_time)
                    out.compress_type = info.compress_type
                    out.external_attr = info.external_attr
                    out.create_system = info.create_system
                    dst.writestr(out, data)
                now = time.localtime()[:6]
                for name, data in extra.items():
                    out = zipfile.ZipInfo(name, date_time=now)
                    out.compress_type = zipfile.ZIP_DEFLATED
                    out.external_attr = 0o644 << 16
                    dst.writestr(out, data)
            os.replace(tmp_name, fmu_path)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise
    return fmu_path


def source_build_id(paths: Iterable[PathLike], length: int = 16) -> str:
    """Content hash of source files and folders, to stamp into an FMU.

    Only ``*.py`` and data files count, ``__pycache__`` does not; paths enter relative to
    their top folder so the id does not depend on where the checkout lives.

    Parameters
    ----------
    paths : iterable of path
        Files or folders (e.g. the slave script and ``fmu_src/uavarm_core``).
    length : int
        Number of hex digits kept of the SHA-256.

    Returns
    -------
    str
    """
    digest = hashlib.sha256()
    for top in sorted(Path(p).resolve() for p in paths):
        files = [top] if top.is_file() else sorted(f for f in top.rglob("*") if f.is_file())
        for f in files:
            if "__pycache__" in f.parts or f.suffix in (".pyc", ".pyo"):
                continue
            rel = f.relative_to(top.parent).as_posix()
            digest.update(rel.encode("utf-8") + b"\0" + f.read_bytes() + b"\0")
    return digest.hexdigest()[:length]


def build_stamp(build_id: str, core_package: str = "uavarm_core", **extra: Any) -> dict[str, bytes]:
    """Resources that let a slave check at load time which core it was built with.

    Returns ``{"uavarm_build.json": ..., "<core_package>/_build_id.py": ...}`` for
    :func:`patch_fmu`'s ``extra_resources``. The JSON sits next to the slave script; the
    ``_build_id.py`` inside the bundled core lets the slave verify that the module it got is
    the one it was built with (see the report on loading FMUs side by side).
    """
    meta = {"build_id": build_id, "core_package": core_package, **extra}
    return {
        "uavarm_build.json": (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode("utf-8"),
        f"{core_package}/_build_id.py": f'"""Written by uavarm.build.packaging."""\nBUILD_ID = {build_id!r}\n'.encode("utf-8"),
    }


# What an FMU's slave imports of the pythonfmu bundled beside it but never uses: the FMU
# builder (argparse, logging, xml.dom and the writer) and xml.etree (the modelDescription
# writer). Together about half of a first instantiation. Each is an exact line of pythonfmu's
# sources and what replaces it; the names stay, imported on first use.
_LAZY_BUILDER = '''

def __getattr__(name):
    # Written by uavarm.build.packaging: an FMU's slave never builds FMUs, so the builder is
    # imported only when it is asked for (PEP 562).
    if name == "FmuBuilder":
        from .builder import FmuBuilder
        return FmuBuilder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
'''
_LAZY_XML = '''
# Written by uavarm.build.packaging: xml.etree is imported when XML is first written (at
# build time); an FMU's slave never writes any.
def Element(*args, **kwargs):
    from xml.etree.ElementTree import Element as _Element
    return _Element(*args, **kwargs)


def SubElement(*args, **kwargs):
    from xml.etree.ElementTree import SubElement as _SubElement
    return _SubElement(*args, **kwargs)

'''
_XML_IMPORT = "from xml.etree.ElementTree import Element, SubElement"
_RUNTIME_REWRITES = {
    "pythonfmu/__init__.py": ("from .builder import FmuBuilder", None, _LAZY_BUILDER),
    "pythonfmu/fmi2slave.py": (_XML_IMPORT, _LAZY_XML, None),
    "pythonfmu/variables.py": (_XML_IMPORT, _LAZY_XML, None),
}


def runtime_pythonfmu(fmu_path: PathLike) -> dict[str, bytes]:
    """The files of the pythonfmu bundled in ``fmu_path`` that import, at run time, what only
    building needs, rewritten to import it on first use.

    pythonfmu bundles its whole package in every FMU: its ``__init__`` imports the FMU builder,
    and its slave and variable classes import ``xml.etree`` to write a modelDescription. The
    rewrite replaces exactly those import lines and keeps every other line and every name
    (``pythonfmu.FmuBuilder`` and ``fmi2slave.Element`` still work). A file whose import line
    is not found exactly once (another pythonfmu version) is left as it is.

    Returns
    -------
    dict of str to bytes
        ``{path relative to resources/: new text}`` for :func:`patch_fmu` (with
        ``overwrite=True``); empty when nothing was rewritten.
    """
    out = {}
    with zipfile.ZipFile(fmu_path) as zf:
        names = set(zf.namelist())
        for rel, (line, in_place, appended) in _RUNTIME_REWRITES.items():
            if f"resources/{rel}" not in names:
                continue
            lines = zf.read(f"resources/{rel}").decode("utf-8").splitlines()
            at = [k for k, text in enumerate(lines) if text.strip() == line]
            if len(at) != 1:
                continue
            lines[at[0]:at[0] + 1] = [] if in_place is None else in_place.strip("\n").splitlines()
            text = "\n".join(lines).rstrip("\n") + "\n" + (appended or "")
            out[rel] = text.encode("utf-8")
    return out


def bytecode_resources(fmu_path: PathLike, renames: Optional[Mapping[str, str]] = None,
                       extra_sources: Optional[Mapping[str, bytes]] = None) -> dict[str, bytes]:
    """Byte-compiled ``__pycache__`` files for the Python sources under ``resources/``.

    An FMU is unpacked into a fresh folder by its host, and the pythonfmu wrapper writes no
    bytecode: without these files every first instance in a process compiles the whole bundled
    core from source (most of the time of instantiation). The files are hash-checked pycs
    (PEP 552): the interpreter uses one only if it was compiled from exactly the source beside
    it, whatever the unpacked files' times, and only if it is the same Python version as the
    build's (``cpython-XY`` in the name); any other interpreter compiles the source as before.

    Parameters
    ----------
    fmu_path : path
        The FMU whose ``resources/**/*.py`` are compiled.
    renames : mapping of str to str, optional
        Source paths relative to ``resources/`` that :func:`patch_fmu` renames
        (``{"uavarm_plant_slave.py": "uavarm_plant_slave__<build id>.py"}``): their bytecode is named after the new name.
    extra_sources : mapping of str to bytes, optional
        Sources that :func:`patch_fmu` will add (paths relative to ``resources/``).

    Returns
    -------
    dict of str to bytes
        For :func:`patch_fmu`'s ``extra_resources``.

    Raises
    ------
    PackagingError
        A bundled source does not compile (the message names it).
    """
    flags = (0b11).to_bytes(4, "little")  # hash-based, checked against the source
    sources = {}
    with zipfile.ZipFile(fmu_path) as zf:
        for info in zf.infolist():
            name = PurePosixPath(info.filename)
            if name.parts[:1] != ("resources",) or name.suffix != ".py" or "__pycache__" in name.parts:
                continue
            rel = str(name.relative_to("resources"))
            sources[(renames or {}).get(rel, rel)] = zf.read(info)
    sources.update(extra_sources or {})
    out = {}
    for rel, data in sources.items():
        try:
            code = compile(data, rel, "exec", dont_inherit=True, optimize=0)
        except SyntaxError as exc:
            raise PackagingError(f"{fmu_path}: {rel} does not compile: {exc}") from exc
        pyc = importlib.util.cache_from_source(rel, optimization="")
        out[pyc] = importlib.util.MAGIC_NUMBER + flags + importlib.util.source_hash(data) + marshal.dumps(code)
    return out
