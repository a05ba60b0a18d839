"""Compile a native FMU's C sources for each platform the kit ships, and pack the FMU.

A native FMU is C from end to end: its ``sources/`` folder holds the C, with an
``all.c`` that includes the rest, and :func:`build_native_fmu` compiles that one file for
every platform of :data:`PLATFORMS` whose compiler is installed:

- ``linux64`` with the system compiler (``$CC``, else ``cc``);
- ``win64`` with mingw-w64 (``x86_64-w64-mingw32-gcc``, Debian ``gcc-mingw-w64-x86-64``),
  libgcc linked statically, so that the DLL needs nothing beyond Windows' own DLLs;
- ``aarch64-linux`` with ``aarch64-linux-gnu-gcc`` (Debian ``gcc-aarch64-linux-gnu``).

A missing cross compiler skips its platform with a :class:`PlatformSkippedWarning`; the
system compiler is required. Every build uses the same flags: ``-O2 -ffp-contract=off
-fno-fast-math`` (no fused multiply-add, no reassociation: the C computes in the order the
traced Python does, which is what makes linux64 bit for bit with the Python core), the C
standard the build description names, hidden visibility with only the FMI functions exported
(the vendored ``fmi2Functions.h`` marks them), all warnings as errors, ``-lm``. After each
build the binary's dependencies are read back (``readelf -d``, ``objdump -p``) and a library
beyond :attr:`Platform.allowed_libraries` fails the build: a native FMU needs libc and libm
and nothing else, no Python.

The archive is written as Reference-FMUs writes its FMUs: ``modelDescription.xml``,
``binaries/<platform>/<id>.so|.dll``, ``sources/`` with ``buildDescription.xml`` (FMI 3's
build description, which FMI 2.0.4 tools read too: :func:`build_description_xml`), and
``resources/`` when the model reads files. The same sources and description give the same
bytes: entries in a fixed order with a fixed date.

:func:`sanitizer_fmu` rebuilds an FMU's linux64 binary from its own ``sources/`` with
AddressSanitizer and UndefinedBehaviorSanitizer for the fuzzer (``tests/test_fuzz_fmi.py``);
:func:`sanitizer_environment` says what a Python host then needs (``LD_PRELOAD`` of libasan).
"""
from __future__ import annotations

import functools
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
import xml.etree.ElementTree as ET
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Optional, Sequence, Union

__all__ = [
    "BuildDescription",
    "NativeCompileError",
    "NativeFmu",
    "PLATFORMS",
    "Platform",
    "PlatformSkippedWarning",
    "FMI3_PLATFORM_NAMES",
    "SANITIZER_EXIT_CODES",
    "SANITIZER_FLAGS",
    "build_description_xml",
    "build_native_fmu",
    "cached_sanitizer_fmu",
    "compile_binary",
    "compiler_of",
    "dependencies",
    "platform",
    "read_build_description",
    "sanitizer_environment",
    "sanitizer_fmu",
    "sanitizer_options",
    "write_fmu",
]

PathLike = Union[str, os.PathLike]

# The flags of every shipped build (module docstring: why each).
COMMON_FLAGS = ("-O2", "-ffp-contract=off", "-fno-fast-math", "-fvisibility=hidden",
                "-Wall", "-Wextra", "-Werror")
# -O1 (after -O2 on the command line, so it wins): ASan's advice, and half the compile time.
SANITIZER_FLAGS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g",
                   "-O1")
# The exit code of a process that got a sanitizer report (sanitizer_environment).
SANITIZER_EXIT_CODES = {"asan": 86, "ubsan": 87}
BUILD_DESCRIPTION = "sources/buildDescription.xml"
# zip entries get a fixed date, so that the same inputs give the same archive bytes
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
# FMI 2.0.4, section 2.1.9 (C) of the build description's languages -> gcc's -std
_STD_FLAG = {"C89": "c89", "C90": "c90", "C99": "c99", "C11": "c11", "C17": "c17"}


class NativeCompileError(RuntimeError):
    """A native binary could not be built, or depends on more than it may; the message has the
    command and the compiler's output."""


class PlatformSkippedWarning(UserWarning):
    """A platform's cross compiler is not installed: the FMU ships without that binary."""


@dataclass(frozen=True)
class Platform:
    """One platform the native FMUs ship a binary for.

    Attributes
    ----------
    name : str
        The folder under ``binaries/`` (FMI 2.0: ``linux64``, ``win64``; ``aarch64-linux`` as
        FMPy and Reference-FMUs name it, FMI 2.0 having no name for it).
    compiler : str
        The C compiler's command; ``linux64`` takes ``$CC`` first.
    suffix : str
        ``.so`` or ``.dll``.
    flags : tuple of str
        Flags of this platform on top of :data:`COMMON_FLAGS`.
    link_flags : tuple of str
        Flags of the link (``{id}`` is replaced by the model identifier).
    allowed_libraries : frozenset of str
        What the binary may depend on (``readelf -d`` NEEDED, ``objdump -p`` DLL Name),
        compared case-insensitively: libc and libm, Windows' kernel32 and its C runtime.
    apt_package : str
        The Debian package of the compiler, for the skip warning.
    """

    name: str
    compiler: str
    suffix: str
    flags: tuple[str, ...]
    link_flags: tuple[str, ...]
    allowed_libraries: frozenset
    apt_package: str

    @property
    def is_elf(self) -> bool:
        return self.suffix == ".so"

    @property
    def fmi3_name(self) -> str:
        """The folder under ``binaries/`` in an FMI 3.0 FMU (``<arch>-<os>``, FMI 3.0 2.5.1.1)."""
        return FMI3_PLATFORM_NAMES[self.name]

    def binary_name(self, model_identifier: str, fmi_version: int = 2) -> str:
        """``binaries/<platform>/<id><suffix>``, the binary's place in the FMU (FMI 3.0: the
        platform's FMI 3 name, :attr:`fmi3_name`)."""
        folder = self.fmi3_name if fmi_version == 3 else self.name
        return f"binaries/{folder}/{model_identifier}{self.suffix}"


_ELF_LIBRARIES = frozenset({"libc.so.6", "libm.so.6"})
PLATFORMS: tuple[Platform, ...] = (
    # --no-undefined: a symbol that no library provides fails here, not in a host.
    # -s: no symbol table (the exports stay in the dynamic one); a third of the DLL's size.
    Platform("linux64", "cc", ".so", ("-fPIC",),
             ("-shared", "-s", "-Wl,--no-undefined", "-Wl,-soname,{id}.so"), _ELF_LIBRARIES, "gcc"),
    # -static-libgcc: no libgcc_s_seh-1.dll beside the DLL. (all.c itself asks for mingw's C99
    # printf and strtod, build_fmu/cgen.MINGW_STDIO.) --no-insert-timestamp: the PE header's
    # link time would make every build's DLL differ.
    Platform("win64", "x86_64-w64-mingw32-gcc", ".dll", (),
             ("-shared", "-s", "-static-libgcc", "-Wl,--no-undefined", "-Wl,--no-insert-timestamp"),
             frozenset({"kernel32.dll", "msvcrt.dll"}), "gcc-mingw-w64-x86-64"),
    Platform("aarch64-linux", "aarch64-linux-gnu-gcc", ".so", ("-fPIC",),
             ("-shared", "-s", "-Wl,--no-undefined", "-Wl,-soname,{id}.so"), _ELF_LIBRARIES, "gcc-aarch64-linux-gnu"),
)
_BY_NAME = {p.name: p for p in PLATFORMS}
# FMI 3.0's platform tuples of the same binaries.
FMI3_PLATFORM_NAMES = {"linux64": "x86_64-linux", "win64": "x86_64-windows", "aarch64-linux": "aarch64-linux"}


def platform(name: str) -> Platform:
    """The :class:`Platform` named ``name`` (``linux64``, ``win64``, ``aarch64-linux``)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown platform {name!r}; known: {', '.join(_BY_NAME)}") from None


def compiler_of(p: Platform) -> Optional[list[str]]:
    """The compiler command of platform ``p`` if it is installed, else None."""
    command = shlex.split(os.environ.get("CC", "").strip()) if p.name == "linux64" else []
    command = command or [p.compiler]
    return command if shutil.which(command[0]) else None


# ---------------------------------------------------------------------------------------------
# The build description (sources/buildDescription.xml)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BuildDescription:
    """How to compile an FMU's ``sources/``: FMI 3's ``fmiBuildDescription`` of one model.

    Attributes
    ----------
    model_identifier : str
    source_files : tuple of str
        Relative to ``sources/``: ``("all.c",)``.
    include_directories : tuple of str
        Relative to ``sources/``, besides ``sources/`` itself.
    definitions : tuple of (str, str)
        Preprocessor definitions ``(name, value)``.
    language : str
        ``"C99"`` etc. (gcc's ``-std``).
    """

    model_identifier: str
    source_files: tuple[str, ...] = ("all.c",)
    include_directories: tuple[str, ...] = ()
    definitions: tuple[tuple[str, str], ...] = ()
    language: str = "C99"

    def __post_init__(self) -> None:
        if self.language not in _STD_FLAG:
            raise ValueError(f"language {self.language!r}: one of {sorted(_STD_FLAG)}")


def build_description_xml(desc: BuildDescription) -> str:
    """``sources/buildDescription.xml`` for ``desc`` (FMI 3.0 ``fmi3BuildDescription.xsd``)."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": desc.model_identifier})
    files = ET.SubElement(config, "SourceFileSet", {"language": desc.language})
    for name in desc.source_files:
        ET.SubElement(files, "SourceFile", {"name": name})
    for name, value in desc.definitions:
        ET.SubElement(files, "PreprocessorDefinition", {"name": name, "value": value})
    for name in desc.include_directories:
        ET.SubElement(files, "IncludeDirectory", {"name": name})
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def read_build_description(xml_text: str) -> BuildDescription:
    """The :class:`BuildDescription` of a ``buildDescription.xml`` (its first configuration)."""
    root = ET.fromstring(xml_text)
    config = root.find("BuildConfiguration")
    if root.tag != "fmiBuildDescription" or config is None:
        raise ValueError("not an fmiBuildDescription with a BuildConfiguration")
    files = config.find("SourceFileSet")
    if files is None:
        raise ValueError("the BuildConfiguration has no SourceFileSet")
    return BuildDescription(
        model_identifier=config.get("modelIdentifier", ""),
        source_files=tuple(f.get("name") for f in files.findall("SourceFile")),
        include_directories=tuple(d.get("name") for d in files.findall("IncludeDirectory")),
        definitions=tuple((d.get("name"), d.get("value", "")) for d in files.findall("PreprocessorDefinition")),
        language=files.get("language") or "C99")


# ---------------------------------------------------------------------------------------------
# Compiling
# ---------------------------------------------------------------------------------------------

def compile_binary(source_dir: PathLike, desc: BuildDescription, p: Platform, output: PathLike, *,
                   sanitize: bool = False, warnings_as_errors: bool = True, timeout: float = 600) -> list[str]:
    """Compile ``source_dir`` (an FMU's ``sources/``) as ``desc`` says, for platform ``p``.

    Parameters
    ----------
    source_dir : path
        The folder holding ``desc.source_files``.
    desc : BuildDescription
    p : Platform
    output : path
        The shared library to write.
    sanitize : bool
        Add :data:`SANITIZER_FLAGS` (linux64 only; its dependencies are not checked then).
    warnings_as_errors : bool
        ``-Werror`` (off only for third-party sources, e.g. Reference-FMUs').

    Returns
    -------
    list of str
        The command that ran.

    Raises
    ------
    NativeCompileError
        No compiler, the compiler failed, or the binary depends on a library outside
        ``p.allowed_libraries``.
    """
    command = compiler_of(p)
    if command is None:
        raise NativeCompileError(f"{p.name}: compiler {p.compiler!r} not found "
                                 f"(Debian: apt-get install {p.apt_package})")
    if sanitize and p.name != "linux64":
        raise NativeCompileError(f"the sanitizer build is for linux64, not {p.name}")
    # Absolute sources, and the output named relative to the folder the compiler runs in: the
    # binary then does not depend on where the build ran (mingw's linker derives a DLL's image
    # base from its output path), so the same sources give the same bytes.
    source_dir, output = Path(source_dir).resolve(), Path(output).resolve()
    flags = [f for f in COMMON_FLAGS if warnings_as_errors or f != "-Werror"]
    args = [*command, *flags, f"-std={_STD_FLAG[desc.language]}", *p.flags,
            *(SANITIZER_FLAGS if sanitize else ()),
            f"-I{source_dir}", *(f"-I{source_dir / d}" for d in desc.include_directories),
            *(f"-D{n}={v}" if v else f"-D{n}" for n, v in desc.definitions),
            *(str(source_dir / f) for f in desc.source_files),
            "-o", output.name,
            *(f.replace("{id}", desc.model_identifier) for f in p.link_flags), "-lm"]
    try:
        proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout, cwd=output.parent)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NativeCompileError(f"{p.name}: cannot run {command[0]}: {exc}") from exc
    if proc.returncode != 0:
        raise NativeCompileError(f"{desc.model_identifier} for {p.name} did not compile "
                                 f"({shlex.join(args)}):\n{proc.stderr.strip()}")
    if not sanitize:
        extra = sorted(lib for lib in dependencies(output, p) if lib.lower() not in p.allowed_libraries)
        if extra:
            raise NativeCompileError(f"{desc.model_identifier} for {p.name} depends on {extra}; a native FMU may "
                                     f"depend on {sorted(p.allowed_libraries)} only")
    return args


def _binutil(p: Platform, tool: str) -> str:
    """``readelf``/``objdump`` for ``p``: the cross compiler's own, else the system's."""
    prefix = p.compiler[: -len("gcc")] if p.compiler.endswith("gcc") else ""
    for name in (f"{prefix}{tool}", tool):
        if shutil.which(name):
            return name
    raise NativeCompileError(f"{tool} not found (Debian: apt-get install binutils)")


def dependencies(binary: PathLike, p: Platform) -> list[str]:
    """The libraries ``binary`` needs at load time, as the loader reads them.

    ELF: the ``NEEDED`` entries of ``readelf -d``; PE: the ``DLL Name`` lines of
    ``objdump -p`` (the import table).
    """
    if p.is_elf:
        out = subprocess.run([_binutil(p, "readelf"), "-d", str(binary)], capture_output=True, text=True,
                             check=True).stdout
        return [line.split("[", 1)[1].rstrip("]").strip() for line in out.splitlines() if "(NEEDED)" in line]
    out = subprocess.run([_binutil(p, "objdump"), "-p", str(binary)], capture_output=True, text=True,
                         check=True).stdout
    return [line.split(":", 1)[1].strip() for line in out.splitlines() if line.strip().startswith("DLL Name:")]


# ---------------------------------------------------------------------------------------------
# The archive
# ---------------------------------------------------------------------------------------------

def _entry(name: str, executable: bool = False) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (0o755 if executable else 0o644) << 16
    return info


def write_fmu(out_path: PathLike, model_description: str, files: Mapping[str, bytes]) -> Path:
    """Write an FMU archive: ``modelDescription.xml`` first, then ``files`` by name.

    ``files`` maps archive names (``binaries/...``, ``sources/...``, ``resources/...``) to
    bytes. Written to a temporary file beside ``out_path`` and moved over it, so a failure
    leaves an older FMU as it was.
    """
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out_path.stem}.", suffix=".fmu.tmp", dir=out_path.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w") as zf:
            zf.writestr(_entry("modelDescription.xml"), model_description.encode("utf-8"))
            for name in sorted(files):
                if name == "modelDescription.xml" or name.startswith("/") or ".." in name.split("/"):
                    raise ValueError(f"archive name {name!r} is not a relative path inside the FMU")
                zf.writestr(_entry(name, executable=name.startswith("binaries/")), files[name])
        os.replace(tmp, out_path)
        out_path.chmod(0o644)  # mkstemp's 0600 would keep other users out
    finally:
        Path(tmp).unlink(missing_ok=True)
    return out_path


@dataclass(frozen=True)
class NativeFmu:
    """One native FMU as :func:`build_native_fmu` wrote it.

    Attributes
    ----------
    path : Path
    platforms : tuple of str
        The platforms it has a binary for.
    skipped : dict of str to str
        Platforms left out, and why (no cross compiler).
    sizes : dict of str to int
        Bytes of each platform's binary.
    seconds : dict of str to float
        Compile time per platform.
    """

    path: Path
    platforms: tuple[str, ...]
    skipped: dict = field(default_factory=dict)
    sizes: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)


def _write_tree(folder: Path, files: Mapping[str, Union[str, bytes]]) -> None:
    for name, content in files.items():
        target = folder / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, str):
            target.write_text(content, encoding="utf-8", newline="\n")
        else:
            target.write_bytes(content)


def build_native_fmu(out_path: PathLike, model_description: str, sources: Mapping[str, str],
                     desc: BuildDescription, resources: Optional[Mapping[str, bytes]] = None,
                     platforms: Optional[Iterable[str]] = None, warnings_as_errors: bool = True,
                     fmi_version: int = 2) -> NativeFmu:
    """Compile ``sources`` for each platform and write the FMU.

    Parameters
    ----------
    out_path : path
        The ``.fmu`` to write.
    model_description : str
        The modelDescription.xml text (lists ``all.c`` in ``<SourceFiles>``).
    sources : mapping of str to str
        Every file of ``sources/`` by its path there (``all.c``, ``include/fmi2Functions.h``,
        ...); ``buildDescription.xml`` is added from ``desc``.
    desc : BuildDescription
    resources : mapping of str to bytes, optional
        Files of ``resources/`` by their path there.
    platforms : iterable of str, optional
        Default: every platform of :data:`PLATFORMS`. A cross compiler that is not installed
        skips its platform with a :class:`PlatformSkippedWarning`; linux64 is required.
    fmi_version : {2, 3}
        The FMU's FMI version: where the binaries go (:meth:`Platform.binary_name`).

    Raises
    ------
    NativeCompileError
        linux64's compiler is missing, a build failed, or a binary depends on too much.
    """
    if "buildDescription.xml" in sources:
        raise ValueError("sources carry their own buildDescription.xml; it is written from desc")
    files: dict[str, bytes] = {f"sources/{k}": v.encode("utf-8") for k, v in sources.items()}
    files[BUILD_DESCRIPTION] = build_description_xml(desc).encode("utf-8")
    files.update({f"resources/{k}": v for k, v in (resources or {}).items()})
    skipped, sizes, seconds = {}, {}, {}
    wanted = []
    for name in (tuple(platforms) if platforms is not None else tuple(_BY_NAME)):
        p = platform(name)
        if compiler_of(p) is None and p.name != "linux64":
            skipped[p.name] = f"{p.compiler} not found (Debian: apt-get install {p.apt_package})"
            warnings.warn(f"{desc.model_identifier}: no {p.name} binary: {skipped[p.name]}",
                          PlatformSkippedWarning, stacklevel=2)
        else:
            wanted.append(p)
    with tempfile.TemporaryDirectory(prefix=f"uavarm_native_{desc.model_identifier}_") as tmp:
        src = Path(tmp) / "sources"
        _write_tree(src, sources)

        def compile_one(p: Platform) -> tuple[Platform, float]:
            start = time.perf_counter()
            compile_binary(src, desc, p, Path(tmp) / f"{p.name}{p.suffix}", warnings_as_errors=warnings_as_errors)
            return p, time.perf_counter() - start

        # The compilers are separate processes: one per core at a time.
        with ThreadPoolExecutor(max_workers=max(1, min(len(wanted), os.cpu_count() or 1))) as pool:
            for p, wall in pool.map(compile_one, wanted):
                seconds[p.name] = wall
                binary = p.binary_name(desc.model_identifier, fmi_version)
                files[binary] = (Path(tmp) / f"{p.name}{p.suffix}").read_bytes()
                sizes[p.name] = len(files[binary])
    built = [p.name for p in wanted]
    path = write_fmu(out_path, model_description, files)
    return NativeFmu(path.resolve(), tuple(built), skipped, sizes, seconds)


# ---------------------------------------------------------------------------------------------
# The sanitizer build, for the fuzzer
# ---------------------------------------------------------------------------------------------

def _fmu_build_description(zf: zipfile.ZipFile) -> BuildDescription:
    if BUILD_DESCRIPTION in zf.namelist():
        return read_build_description(zf.read(BUILD_DESCRIPTION).decode("utf-8"))
    # An FMI 2.0 FMU without one (Reference-FMUs' FMI 2 builds): <SourceFiles> of CoSimulation.
    cs = ET.fromstring(zf.read("modelDescription.xml")).find("CoSimulation")
    if cs is None:
        raise NativeCompileError("the FMU has no CoSimulation interface")
    files = tuple(f.get("name") for f in cs.findall("SourceFiles/File"))
    if not files:
        raise NativeCompileError("the FMU carries no sources (no buildDescription.xml, no <SourceFiles>)")
    return BuildDescription(cs.get("modelIdentifier"), files)


def sanitizer_fmu(fmu_path: PathLike, out_path: PathLike, *, include_dirs: Sequence[PathLike] = (),
                  warnings_as_errors: bool = True) -> Path:
    """A copy of a native FMU whose linux64 binary is rebuilt from its own ``sources/`` with
    :data:`SANITIZER_FLAGS` (AddressSanitizer, UndefinedBehaviorSanitizer; a report aborts).

    A host loads it with :func:`sanitizer_environment`. The other platforms' binaries are left
    out. ``include_dirs`` are extra folders for headers the sources do not carry (FMI 2 FMUs
    of other tools).
    """
    p = platform("linux64")
    with zipfile.ZipFile(fmu_path) as zf, tempfile.TemporaryDirectory(prefix="uavarm_asan_") as tmp:
        desc = _fmu_build_description(zf)
        if include_dirs:
            desc = BuildDescription(desc.model_identifier, desc.source_files,
                                    desc.include_directories + tuple(str(Path(d).resolve()) for d in include_dirs),
                                    desc.definitions, desc.language)
        files = {i.filename: zf.read(i) for i in zf.infolist()
                 if not i.is_dir() and not i.filename.startswith("binaries/") and i.filename != "modelDescription.xml"}
        _write_tree(Path(tmp), {k: v for k, v in files.items() if k.startswith("sources/")})
        output = Path(tmp) / f"asan{p.suffix}"
        compile_binary(Path(tmp) / "sources", desc, p, output, sanitize=True, warnings_as_errors=warnings_as_errors)
        fmi_version = 3 if ET.fromstring(zf.read("modelDescription.xml")).get("fmiVersion", "").startswith("3") else 2
        files[p.binary_name(desc.model_identifier, fmi_version)] = output.read_bytes()
        return write_fmu(out_path, zf.read("modelDescription.xml").decode("utf-8"), files)


def cached_sanitizer_fmu(fmu_path: PathLike, cache_dir: PathLike) -> Path:
    """:func:`sanitizer_fmu` of ``fmu_path`` into ``cache_dir``, built once per content of the
    FMU (``cache_dir/<sha256 prefix>/<name>.fmu``): the tests that need it share one build."""
    import hashlib

    fmu_path = Path(fmu_path)
    key = hashlib.sha256(fmu_path.read_bytes()).hexdigest()[:16]
    out = Path(cache_dir) / key / fmu_path.name
    if not out.is_file():
        sanitizer_fmu(fmu_path, out)
    return out


def sanitizer_environment(base: Optional[Mapping[str, str]] = None) -> dict[str, str]:
    """The environment of a host process that loads a :func:`sanitizer_fmu` binary.

    ASan's runtime must come first in a process; a Python host was not linked with it, so it is
    preloaded (``LD_PRELOAD`` of the compiler's ``libasan.so``). Leak detection is off: the
    interpreter itself keeps memory to its end. ``halt_on_error`` makes a report end the process
    with a non-zero exit, which the fuzzer's batch runner reports with stderr.
    """
    env = dict(os.environ if base is None else base)
    cc = compiler_of(platform("linux64"))
    if cc is None:
        raise NativeCompileError("no C compiler: cannot find libasan")
    libasan = subprocess.run([*cc, "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    if not Path(libasan).is_file():
        raise NativeCompileError(f"libasan.so not found ({cc[0]} -print-file-name=libasan.so gave {libasan!r})")
    env["LD_PRELOAD"] = " ".join(filter(None, [str(Path(libasan).resolve()), env.get("LD_PRELOAD", "")]))
    env.update(sanitizer_options())
    problem = _preloaded_runtime_problem(env["LD_PRELOAD"], env["ASAN_OPTIONS"])
    if problem:
        raise NativeCompileError(problem)
    return env


def sanitizer_options(detect_leaks: bool = False) -> dict[str, str]:
    """``ASAN_OPTIONS`` and ``UBSAN_OPTIONS`` of a sanitized process: a report ends it with
    :data:`SANITIZER_EXIT_CODES`. Leak detection is for a host linked with ASan itself; a Python
    host keeps memory to its end."""
    return {"ASAN_OPTIONS": (f"detect_leaks={int(detect_leaks)}:halt_on_error=1:abort_on_error=0:"
                             f"exitcode={SANITIZER_EXIT_CODES['asan']}"),
            "UBSAN_OPTIONS": f"print_stacktrace=1:halt_on_error=1:exitcode={SANITIZER_EXIT_CODES['ubsan']}"}


@functools.lru_cache(maxsize=None)
def _preloaded_runtime_problem(preload: str, options: str) -> str:
    """Why a Python started with ASan's runtime preloaded does not run here ("" when it does):
    on a kernel whose address-space layout the runtime does not know it can fail, or spin, at
    start. Checked once per process, so that a host's batches are not each left to time out."""
    env = {**os.environ, "LD_PRELOAD": preload, "ASAN_OPTIONS": options}
    try:
        proc = subprocess.run([sys.executable, "-c", "print('ok')"], capture_output=True, text=True, env=env,
                              timeout=60)
    except subprocess.TimeoutExpired:
        return "a Python with ASan's runtime preloaded did not start within 60 s on this machine"
    if proc.returncode != 0 or proc.stdout.strip() != "ok":
        return (f"a Python with ASan's runtime preloaded does not start here (exit {proc.returncode}): "
                f"{proc.stderr.strip()[-500:]}")
    return ""
