"""The native FMUs as archives, on every platform, and without Python.

``uavarm.build`` writes them into ``<dist>/native`` (build_fmu/platforms.py compiles their
``sources/all.c`` for linux64, win64 and aarch64-linux). This file checks:

- the modelDescription: every variable attribute equal to the pythonfmu twin's, a GUID of its
  own, ``<SourceFiles>``; FMPy's ``validate_fmu`` and fmusim's ``validate`` report nothing;
- the archive: a binary per platform, ``sources/`` with ``all.c`` and a ``buildDescription.xml``
  that validates against FMI 3's schema, the example waypoints in the Reference FMU;
- the binaries: libc and libm only (``readelf -d``; ``objdump -p`` for the DLL), and exactly
  the FMI 2.0 co-simulation functions exported;
- no Python at run time: fmuCheck and the C hosts in a mount namespace whose Python folders
  are empty tmpfs mounts (the pythonfmu twin fails there, which shows Python is really gone);
- the same closed loop (reference, controller, plant, connected name to name, in
  tests/data/c_host/loop.c) on linux64, on win64 under wine and on aarch64 under qemu, which
  must agree with linux64 to 1e-9 m;
- the sources alone: a copy without binaries compiled with ``fmpy compile`` (CMake) runs the
  loop bit for bit as the shipped binary;
- the sanitizer build (ASan + UBSan) runs the loop with leak detection and no report.

External programs are found as tests/test_external_tools.py finds them (``FMUSIM``,
``FMUCHECK`` in the environment, else the tools folder beside the clone); wine
(``WINE``, else ``/usr/lib/wine/wine64``) and qemu (``QEMU_AARCH64``, else ``qemu-aarch64``) on
the path. Each test skips, saying why, without what it needs.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from uavarm.build import FMU_NAMES  # noqa: E402
from uavarm.build.build import NATIVE_FOLDER, native_model_description  # noqa: E402
from uavarm.build.native import FMI2_CS_FUNCTIONS  # noqa: E402
from uavarm.build import platforms as P  # noqa: E402
from fmu_helpers import external_tool  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ROOT.parent / "shared" / "tools"
C_HOST = Path(__file__).resolve().parent / "data" / "c_host"
AARCH64_SYSROOT = Path("/usr/aarch64-linux-gnu")
# The closed loop: scenario, run time and step [s]; the platforms must agree to AGREE [m].
LOOP_SCENARIO, LOOP_SECONDS, LOOP_STEP, AGREE = "circle", 3.0, 1e-3, 1e-9
LOOP_ORDER = ("reference", "controller", "plant")  # Gauss-Seidel: each reads its sources' now
RECORDED = {"plant": ("p.x", "p.y", "p.z", "ee.p.x", "ee.p.y", "ee.p.z", "q1", "q2"),
            "controller": ("u.f", "u.tau_x", "err.pos"), "reference": ("ref.p.x", "ref.p.z")}
POSITIONS = ("plant.p.x", "plant.p.y", "plant.p.z", "plant.ee.p.x", "plant.ee.p.y", "plant.ee.p.z")


# =============================================================================================
# Fixtures and helpers
# =============================================================================================

_tool = external_tool  # fmu_helpers: $ENV, else the prebuilt tool beside the repository


def _on_path(env: str, default: str) -> str:
    exe = os.environ.get(env) or shutil.which(default) or (default if Path(default).is_file() else None)
    if not exe:
        pytest.skip(f"{default} not found (set ${env}); Debian: wine64 / qemu-user")
    return exe


@pytest.fixture(scope="session")
def native_dir(dist) -> Path:
    folder = dist / NATIVE_FOLDER
    if os.environ.get("UAVARM_NATIVE", "").strip().lower() in ("0", "off", "no", "false", "skip"):
        pytest.skip("UAVARM_NATIVE=0: the build skips the native FMUs")
    missing = [n for n in FMU_NAMES if not (folder / f"{n}.fmu").is_file()]
    if missing:  # the build warned why (NativeSkippedWarning); build one here to fail with the reason
        from uavarm.build.build import build_native

        build_native(missing[0], folder)
    return folder


@pytest.fixture(scope="session")
def native(native_dir) -> dict[str, Path]:
    return {n: native_dir / f"{n}.fmu" for n in FMU_NAMES}


def _unzip(fmu: Path, dest: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    return dest


@pytest.fixture(scope="session")
def unzipped(native, tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("native_unzipped")
    return {n: _unzip(p, base / n) for n, p in native.items()}


def _platform_built(native, name: str) -> None:
    with zipfile.ZipFile(native["UAVARMPlant"]) as zf:
        if P.platform(name).binary_name("UAVARMPlant") not in zf.namelist():
            pytest.skip(f"the build has no {name} binaries (its cross compiler was missing: see the build's warning)")


_HOST_FLAGS = ("-O2", "-std=c99", "-Wall", "-Wextra", "-Werror")


def compile_host(source: Path, platform: str, out_dir: Path, sanitize: bool = False) -> Path:
    """``source`` (a C host of tests/data/c_host) compiled for ``platform`` (with the sanitizers:
    the host then has ASan's runtime first, as ASan wants, and its leak check covers the FMUs)."""
    p = P.platform(platform)
    cc = P.compiler_of(p)
    if cc is None:
        pytest.skip(f"{p.compiler} not installed (Debian: {p.apt_package})")
    exe = out_dir / f"{source.stem}_{platform}{'_asan' if sanitize else ''}{'.exe' if platform == 'win64' else ''}"
    if not exe.exists():
        libs = [] if platform == "win64" else ["-ldl"]
        extra = ["-static-libgcc"] if platform == "win64" else ["-D_POSIX_C_SOURCE=200809L"]
        subprocess.run([*cc, *_HOST_FLAGS, *extra, *(P.SANITIZER_FLAGS if sanitize else ()), "-o", str(exe),
                        str(source), *libs], check=True, capture_output=True, text=True)
    return exe


@pytest.fixture(scope="session")
def hosts(tmp_path_factory):
    """Compile-on-demand: ``hosts("loop", "win64")`` is the path of the built host."""
    out = tmp_path_factory.mktemp("c_hosts")
    return lambda stem, platform, sanitize=False: compile_host(C_HOST / f"{stem}.c", platform, out, sanitize)


@pytest.fixture(scope="session")
def wine_env(tmp_path_factory) -> dict[str, str]:
    """Environment of a wine run: a prefix of this session, and no wine debug chatter."""
    prefix = tmp_path_factory.mktemp("wineprefix")
    return {"PATH": "/usr/bin:/bin", "HOME": str(prefix), "WINEPREFIX": str(prefix), "WINEDEBUG": "-all",
            "LANG": "C.UTF-8"}


def _runner(platform: str, wine_env: dict) -> tuple[list[str], dict, callable]:
    """``(command prefix, environment, path converter)`` to run a host of ``platform`` here."""
    clean = {"PATH": "/usr/bin:/bin", "LANG": "C.UTF-8"}
    if platform == "linux64":
        return [], clean, str
    if platform == "win64":
        return [_on_path("WINE", "/usr/lib/wine/wine64")], wine_env, lambda p: f"Z:{p}"
    if not AARCH64_SYSROOT.is_dir():
        pytest.skip(f"{AARCH64_SYSROOT} (the aarch64 C library, Debian libc6-arm64-cross) is missing")
    return [_on_path("QEMU_AARCH64", "qemu-aarch64"), "-L", str(AARCH64_SYSROOT)], clean, str


def loop_arguments(native: dict[str, Path], unzipped: dict[str, Path], convert=str, seconds: float = LOOP_SECONDS,
                   scenario: str = LOOP_SCENARIO, overrides=None) -> tuple[list[str], list[str]]:
    """The arguments of loop.c for a scenario run, and the names of the printed columns.

    Parameters and connections are the kit's master's (``scenario_run`` on the native FMUs,
    with ``overrides`` as for ``uavarm run --set``).
    """
    from uavarm.cosim.scenarios import FMU_FILES, scenario_run

    run = scenario_run(scenario, native["UAVARMPlant"].parent, overrides=overrides)
    params = {f.name: f.parameters for f in run.config.fmus}
    index = {inst: LOOP_ORDER.index(inst) for inst in LOOP_ORDER}
    model = {inst: Path(FMU_FILES[inst]).stem for inst in LOOP_ORDER}
    mds = {inst: read_model_description(str(native[model[inst]])) for inst in LOOP_ORDER}
    vr = {inst: {v.name: v for v in md.modelVariables} for inst, md in mds.items()}
    n_steps = round(seconds / LOOP_STEP)
    args, columns = [str(n_steps), repr(LOOP_STEP)], []
    for inst in LOOP_ORDER:
        md = mds[inst]
        args += ["fmu", convert(unzipped[model[inst]]), md.coSimulation.modelIdentifier, md.guid]
        for name, value in params[inst].items():
            v = vr[inst][name]
            if v.type == "Real":
                args.append(f"par:{v.valueReference}={float(value)!r}")
            elif v.type == "Integer":
                args.append(f"int:{v.valueReference}={int(value)}")
            elif v.type == "String":
                args.append(f"str:{v.valueReference}={value}")
            else:
                raise AssertionError(f"loop.c sets no {v.type} parameter ({inst}.{name})")
        for src, dst in run.config.connections:
            s_inst, s_name = src.split(".", 1)
            d_inst, d_name = dst.split(".", 1)
            if d_inst == inst:
                args.append(f"in:{vr[inst][d_name].valueReference}={index[s_inst]}.{vr[s_inst][s_name].valueReference}")
        for name in RECORDED[inst]:
            args.append(f"out:{vr[inst][name].valueReference}")
            columns.append(f"{inst}.{name}")
    return args, columns


def parse_loop(stdout: str, columns: list[str]) -> dict[str, list[float]]:
    rows = [line.split()[1:] for line in stdout.splitlines() if line.startswith("t ")]
    out = {"time": [float(r[0]) for r in rows]}
    for i, c in enumerate(columns):
        out[c] = [float(r[i + 1]) for r in rows]
    return out


def run_loop(hosts, native, unzipped, platform: str, wine_env, exe: Path | None = None, **kw):
    prefix, env, convert = _runner(platform, wine_env)
    exe = exe or hosts("loop", platform)
    args, columns = loop_arguments(native, unzipped, convert, **kw)
    proc = subprocess.run([*prefix, str(exe), *args], capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0 and "done failures=0" in proc.stdout, \
        f"{platform}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return parse_loop(proc.stdout, columns)


@pytest.fixture(scope="session")
def linux_loop(hosts, native, unzipped, wine_env):
    return run_loop(hosts, native, unzipped, "linux64", wine_env)


# =============================================================================================
# The modelDescription
# =============================================================================================

def _variable_rows(xml: bytes | str) -> list[tuple]:
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    rows = []
    for sv in root.find("ModelVariables"):
        (typ,) = list(sv)
        rows.append((sorted(sv.attrib.items()), typ.tag, sorted(typ.attrib.items())))
    return rows


def _part(xml: bytes | str, tag: str) -> str:
    import xml.etree.ElementTree as ET

    el = ET.fromstring(xml).find(tag)
    return "" if el is None else ET.tostring(el, encoding="unicode")


@pytest.mark.parametrize("name", FMU_NAMES)
def test_native_model_description_has_the_twins_variables_and_its_own_identity(built_fmus, native, name):
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(built_fmus[name].path) as zf:
        twin = zf.read("modelDescription.xml")
    with zipfile.ZipFile(native[name]) as zf:
        mine = zf.read("modelDescription.xml")
    # every attribute of every variable and of its type element (units, starts, causality, ...)
    assert _variable_rows(mine) == _variable_rows(twin)
    for tag in ("ModelStructure", "UnitDefinitions", "DefaultExperiment"):
        assert _part(mine, tag) == _part(twin, tag), tag
    a, b = ET.fromstring(twin), ET.fromstring(mine)
    assert b.get("guid") != a.get("guid") and re.fullmatch(r"[0-9a-f-]{36}", b.get("guid"))
    assert "native" in b.get("generationTool") and b.get("generationTool").startswith("UAVARM ")
    for key in ("modelName", "description", "version", "variableNamingConvention", "author"):
        assert b.get(key) == a.get(key), key
    cs = b.find("CoSimulation")
    assert cs.get("modelIdentifier") == name and cs.get("needsExecutionTool") == "false"
    assert cs.get("canGetAndSetFMUstate") == cs.get("canSerializeFMUstate") == "true"
    assert [f.get("name") for f in cs.findall("SourceFiles/File")] == ["all.c"]
    # and it is what the build function gives for that GUID (one generator, no edits after)
    assert native_model_description(name, b.get("guid")).encode() == mine


def test_the_guid_follows_the_content_and_a_missing_cross_compiler_skips_its_platform(native, tmp_path,
                                                                                       monkeypatch):
    """Building again gives the same GUID (it hashes the sources), another model another one;
    a cross compiler that is not installed leaves its platform out, with a warning."""
    from uavarm.build.build import build_native

    monkeypatch.setattr(P, "PLATFORMS", tuple(
        P.Platform(**{**p.__dict__, "compiler": str(tmp_path / "no-such-gcc")}) if p.name == "win64" else p
        for p in P.PLATFORMS))
    monkeypatch.setattr(P, "_BY_NAME", {p.name: p for p in P.PLATFORMS})
    with pytest.warns(P.PlatformSkippedWarning, match=r"no win64 binary: .*no-such-gcc not found "
                                                        r"\(Debian: apt-get install gcc-mingw-w64-x86-64\)"):
        again = build_native("UAVARMReference", tmp_path, platforms=["linux64", "win64"])
    assert again.platforms == ("linux64",) and set(again.skipped) == {"win64"}
    with zipfile.ZipFile(again.path) as zf:
        assert not any(n.startswith("binaries/win64/") for n in zf.namelist())
    assert again.guid == read_model_description(str(native["UAVARMReference"])).guid
    guids = {read_model_description(str(p)).guid for p in native.values()}
    assert len(guids) == len(native) == len(FMU_NAMES)


def test_a_native_build_is_reproducible_byte_for_byte(native, tmp_path, monkeypatch):
    """The same kit builds the same FMU, every platform's binary included, wherever the build
    runs: built again from another folder, the sensor FMU equals the session's to the byte (the
    archive's dates are fixed, and mingw's DLL has no link time and an image base that does
    not depend on the temporary folder)."""
    from uavarm.build.build import build_native

    monkeypatch.chdir(tmp_path)
    again = build_native("UAVARMSensors", tmp_path / "again")
    assert again.path.read_bytes() == native["UAVARMSensors"].read_bytes()


def test_the_native_ssp_holds_the_native_fmus_and_validates(native_dir, native, tmp_path):
    import io
    import xml.etree.ElementTree as ET

    from uavarm.cosim.ssp import validate_ssp, write_ssp

    ssp = write_ssp(native_dir, tmp_path / "UAVARM.ssp")  # what `uavarm build` writes to dist/native
    assert validate_ssp(ssp) == []
    from uavarm.cosim.scenarios import FMU_FILES

    with zipfile.ZipFile(ssp) as zf:
        # the FMUs of the loop the SSP connects (the three; the sensing SSP holds five)
        held = [n[len("resources/"):-len(".fmu")] for n in zf.namelist()
                if n.startswith("resources/") and n.endswith(".fmu")]
        assert {f"{n}.fmu" for n in held} == set(FMU_FILES.values())
        for name in held:
            fmu = native[name]
            inner = zf.read(f"resources/{name}.fmu")
            with zipfile.ZipFile(io.BytesIO(inner)) as f:
                assert {f"binaries/linux64/{name}.so", "sources/all.c"} <= set(f.namelist())
                guid = ET.fromstring(f.read("modelDescription.xml")).get("guid")
            assert guid == read_model_description(str(fmu)).guid


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmpy_validate_fmu_reports_nothing(native, name):
    assert validate_fmu(str(native[name])) == []


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmusim_validate_reports_nothing(native, name):
    exe = _tool("FMUSIM", TOOLS / "fmusim" / "fmusim")
    proc = subprocess.run([str(exe), "validate", str(native[name])], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not re.search(r"error|warning", proc.stdout + proc.stderr, re.I), proc.stdout + proc.stderr


# =============================================================================================
# The archive and its binaries
# =============================================================================================

@pytest.mark.parametrize("name", FMU_NAMES)
def test_the_archive_carries_binaries_sources_and_build_description(native, name):
    from fmpy.model_description import read_build_description

    with zipfile.ZipFile(native[name]) as zf:
        names = set(zf.namelist())
        sizes = {i.filename: i.file_size for i in zf.infolist()}
    binaries = {p.name: p.binary_name(name) for p in P.PLATFORMS if p.binary_name(name) in names}
    assert "linux64" in binaries
    assert {"sources/all.c", "sources/buildDescription.xml"} <= names
    # FMPy validates the build description against FMI 3's fmi3BuildDescription.xsd
    (config,) = read_build_description(str(native[name]), validate=True)
    assert config.modelIdentifier == name and config.sourceFileSets[0].sourceFiles == ["all.c"]
    if name == "UAVARMReference":
        from uavarm.core.reference import EXAMPLE_WAYPOINTS_FILE, EXAMPLE_WAYPOINTS_RELATIVE

        with zipfile.ZipFile(native[name]) as zf:
            assert zf.read(f"resources/{EXAMPLE_WAYPOINTS_RELATIVE}") == Path(EXAMPLE_WAYPOINTS_FILE).read_bytes()
    else:  # a note only: the folder is there because fmi2Instantiate wants one
        assert [n for n in names if n.startswith("resources/")] == ["resources/README.txt"]
    assert not any(n.endswith((".py", ".pyc")) for n in names)
    print(f"{name}: " + ", ".join(f"{p} {sizes[b] / 1024:.0f} KiB" for p, b in binaries.items())
          + f", sources {sum(v for k, v in sizes.items() if k.startswith('sources/')) / 1024:.0f} KiB")


def _exports(binary: Path, p: P.Platform) -> set[str]:
    if p.is_elf:
        nm = shutil.which("nm")
        if nm is None:
            pytest.skip("nm (binutils) not installed")
        out = subprocess.run([nm, "-D", "--defined-only", str(binary)], capture_output=True, text=True,
                             check=True).stdout
        return {line.split()[-1] for line in out.splitlines() if line.split()[1:2] == ["T"]}
    objdump = shutil.which("x86_64-w64-mingw32-objdump") or shutil.which("objdump")
    out = subprocess.run([objdump, "-p", str(binary)], capture_output=True, text=True, check=True).stdout
    table = out.split("[Ordinal/Name Pointer] Table", 1)[1].split("\n\n", 1)[0]
    return {line.split()[-1] for line in table.splitlines() if line.strip().startswith("[")}


@pytest.mark.parametrize("platform", [p.name for p in P.PLATFORMS])
def test_each_binary_needs_libc_and_libm_only_and_exports_the_fmi_functions(native, unzipped, platform):
    _platform_built(native, platform)
    p = P.platform(platform)
    for name in FMU_NAMES:
        binary = unzipped[name] / p.binary_name(name)
        if p.is_elf:
            # the loader's own view: readelf -d, NEEDED
            out = subprocess.run(["readelf", "-d", str(binary)], capture_output=True, text=True, check=True).stdout
            needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out)
            assert set(needed) <= {"libc.so.6", "libm.so.6"} and "libc.so.6" in needed, needed
            machine = subprocess.run(["readelf", "-h", str(binary)], capture_output=True, text=True,
                                     check=True).stdout
            assert ("AArch64" if platform == "aarch64-linux" else "X86-64") in machine
        else:
            needed = P.dependencies(binary, p)
            assert {n.lower() for n in needed} <= {"kernel32.dll", "msvcrt.dll"}, needed
        exports = _exports(binary, p)
        assert exports >= set(FMI2_CS_FUNCTIONS), sorted(set(FMI2_CS_FUNCTIONS) - exports)
        assert {e for e in exports if not e.startswith("fmi2")} == set(), "exports beyond the FMI functions"


# =============================================================================================
# No Python at run time
# =============================================================================================

def _python_paths() -> tuple[list[str], list[str]]:
    """``(folders, files)`` that make up the Python installations of this machine."""
    version = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    folders = {sys.prefix, sys.exec_prefix, sys.base_prefix, sys.base_prefix + f"/lib/{version}"}
    for base in ("/usr/lib", "/usr/local/lib", "/usr/share", sysconfig.get_config_var("LIBDIR") or "/usr/lib"):
        folders.update(str(p) for p in Path(base).glob("python3*") if p.is_dir())
    folders = {f for f in folders if Path(f).is_dir() and f not in ("/usr", "/usr/local", "/")}
    # a folder inside another is hidden with it (and could not be mounted on after it)
    folders = {f for f in folders if not any(f != g and f.startswith(g.rstrip("/") + "/") for g in folders)}
    files = set()
    for d in ("/usr/bin", "/usr/local/bin", "/bin"):
        files.update(str(p.resolve()) for p in Path(d).glob("python*") if p.exists())
    for d in ("/usr/lib/x86_64-linux-gnu", "/usr/lib", "/usr/local/lib", sysconfig.get_config_var("LIBDIR") or ""):
        if d and Path(d).is_dir():
            files.update(str(p.resolve()) for p in Path(d).glob("libpython3*") if p.exists())
    return sorted(folders), sorted(f for f in files if Path(f).is_file())


def _without_python(command: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """Run ``command`` in a mount namespace whose Python folders are empty tmpfs mounts and
    whose Python executables and libpython are /dev/null."""
    folders, files = _python_paths()
    # the files first: a folder's tmpfs would hide a file inside it from the bind mount
    script = ("set -e; mount --make-rprivate /; "
              + "".join(f'mount --bind /dev/null "{f}"; ' for f in files)
              + "".join(f'mount -t tmpfs -o size=64k,mode=755 none "{d}"; ' for d in folders)
              + 'exec "$@"')
    env = {"PATH": "/usr/bin:/bin", "LANG": "C.UTF-8"}
    return subprocess.run(["unshare", "-m", "--", "sh", "-c", script, "sh", *command], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=600)


@pytest.fixture(scope="session")
def namespaces():
    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) not installed")
    probe = subprocess.run(["unshare", "-m", "--", "sh", "-c", "mount -t tmpfs none /mnt"], capture_output=True,
                           text=True)
    if probe.returncode != 0:
        pytest.skip(f"mount namespaces are not allowed here (unshare -m: {probe.stderr.strip()})")


def test_without_python_fmucheck_and_the_c_hosts_run_the_native_fmus(namespaces, native, unzipped, hosts,
                                                                        built_fmus, tmp_path):
    folders, files = _python_paths()
    assert sys.prefix in folders
    # what a Python would need is gone: the interpreter cannot start, its folders are empty
    proc = _without_python(["sh", "-c", f'ls -A "{sys.prefix}" | wc -l; {sys.executable} -c pass; echo rc=$?'],
                           tmp_path)
    assert proc.stdout.split()[0] == "0" and "rc=0" not in proc.stdout, proc.stdout + proc.stderr

    check = _tool("FMUCHECK", TOOLS / "fmucheck" / "fmuCheck.linux64")
    for name, fmu in native.items():
        work = tmp_path / name
        work.mkdir()
        proc = _without_python([str(check), "-h", "1e-3", "-s", "0.5", "-o", str(work / "out.csv"), str(fmu)], work)
        log = proc.stdout + proc.stderr
        assert "Simulation finished successfully at time 0.5" in log, log
        assert re.search(r"FMU reported:\s+0 warning\(s\) and error\(s\)", log), log
        assert re.search(r"Checker reported:\s+0 Warning\(s\)\s+0 Error\(s\)", log), log

    host = hosts("host", "linux64")
    for name in FMU_NAMES:
        md = read_model_description(str(native[name]))
        out = [v.valueReference for v in md.modelVariables if v.causality == "output"][:3]
        proc = _without_python([str(host), str(unzipped[name]), name, md.guid, "20", "0.001",
                                *(f"get:{vr}" for vr in out)], tmp_path)
        assert proc.returncode == 0 and f"{name} done failures=0" in proc.stdout, proc.stdout + proc.stderr

    # the closed loop too, and it gives what it gives with Python around
    args, columns = loop_arguments(native, unzipped, seconds=0.2)
    proc = _without_python([str(hosts("loop", "linux64")), *args], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    hidden = parse_loop(proc.stdout, columns)
    visible = subprocess.run([str(hosts("loop", "linux64")), *args], capture_output=True, text=True, timeout=300)
    assert hidden == parse_loop(visible.stdout, columns)

    # the control: the pythonfmu twin cannot run there
    twin = tmp_path / "twin"
    _unzip(built_fmus["UAVARMReference"].path, twin)
    md = read_model_description(str(built_fmus["UAVARMReference"].path))
    proc = _without_python([str(host), str(twin), "UAVARMReference", md.guid, "2", "0.001"], tmp_path)
    assert proc.returncode != 0, proc.stdout


# =============================================================================================
# Platforms: the same loop on linux64, win64 (wine) and aarch64 (qemu)
# =============================================================================================

@pytest.mark.parametrize("platform", ["win64", "aarch64-linux"])
def test_the_closed_loop_agrees_with_linux64_on(platform, native, unzipped, hosts, wine_env, linux_loop):
    _platform_built(native, platform)
    got = run_loop(hosts, native, unzipped, platform, wine_env)
    assert got["time"] == linux_loop["time"] and len(got["time"]) == round(LOOP_SECONDS / LOOP_STEP) + 1
    diffs = {c: max(abs(a - b) for a, b in zip(got[c], linux_loop[c])) for c in linux_loop if c != "time"}
    worst = max(diffs[c] for c in POSITIONS)
    bitwise = sum(got[c] == linux_loop[c] for c in diffs)
    print(f"\n{platform} vs linux64, {LOOP_SCENARIO} for {LOOP_SECONDS:g} s: max |position difference| = "
          f"{worst:.3g} m; {bitwise} of {len(diffs)} signals bit for bit; "
          + ", ".join(f"{c} {d:.2g}" for c, d in diffs.items()))
    assert worst <= AGREE, diffs
    # the run went somewhere: the EE follows the circle, so the comparison is not of constants
    assert max(linux_loop["plant.ee.p.x"]) - min(linux_loop["plant.ee.p.x"]) > 0.05


@pytest.mark.parametrize("platform", ["win64", "aarch64-linux"])
def test_the_waypoint_file_is_read_from_the_resources_on(platform, native, unzipped, hosts, wine_env):
    """The C parser reads the example the Reference FMU carries, through the resources URI the
    host gives (file:///Z:/... under wine), and the loop agrees with linux64's."""
    from uavarm.core.reference import EXAMPLE_WAYPOINTS_RELATIVE, load_waypoints

    _platform_built(native, platform)
    kw = dict(seconds=2.0, scenario="waypoints", overrides=[f"reference.waypoints.file={EXAMPLE_WAYPOINTS_RELATIVE}"])
    got = run_loop(hosts, native, unzipped, platform, wine_env, **kw)
    linux = run_loop(hosts, native, unzipped, "linux64", wine_env, **kw)
    worst = max(max(abs(a - b) for a, b in zip(got[c], linux[c])) for c in POSITIONS)
    print(f"\n{platform} vs linux64, waypoints for 2 s: max |position difference| = {worst:.3g} m")
    assert worst <= AGREE
    # the reference is the file's: its first two rows (Python's parser reads the same file), and
    # at t = 2 s the rest-to-rest quintic 10 s^3 - 15 s^4 + 6 s^5 between them at s = t / t_1
    wp = load_waypoints(str(unzipped["UAVARMReference"] / "resources" / EXAMPLE_WAYPOINTS_RELATIVE))
    s = 2.0 / wp.t[1]
    z = wp.pose[0][2] + (wp.pose[1][2] - wp.pose[0][2]) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    assert got["time"][-1] == pytest.approx(2.0) and got["reference.ref.p.z"][-1] == pytest.approx(z, abs=1e-12)
    assert wp.pose[1][2] != wp.pose[0][2]  # the file moves the EE: z is not the hold's


# =============================================================================================
# The sources alone
# =============================================================================================

def test_a_copy_without_binaries_compiles_with_fmpy_and_runs_as_shipped(native, unzipped, hosts, wine_env,
                                                                        linux_loop, tmp_path):
    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed (pip install cmake: the test extra has it)")
    from fmpy.build import build_platform_binary

    copies = {}
    for name, folder in unzipped.items():
        copy = tmp_path / name
        shutil.copytree(folder, copy, ignore=shutil.ignore_patterns("binaries"))
        (tmp_path / f"build_{name}").mkdir()
        # FMPy's CMakeLists.txt links no libm: a Python host has it loaded already, a C host
        # does not (undefined symbol: sincos). CMake's own variable adds it to the link.
        build_platform_binary(copy, build_dir=tmp_path / f"build_{name}",
                              cmake_options={"CMAKE_C_STANDARD_LIBRARIES:STRING": "-lm"})
        assert (copy / "binaries" / "linux64" / f"{name}.so").is_file()
        copies[name] = copy
    got = run_loop(hosts, native, copies, "linux64", wine_env)
    assert got == linux_loop  # bit for bit (printed with %.17g)


# =============================================================================================
# The sanitizer build
# =============================================================================================

def test_the_sanitizer_build_runs_the_loop_without_a_report(native, hosts, tmp_path, tmp_path_factory):
    asan = {n: P.cached_sanitizer_fmu(p, tmp_path_factory.getbasetemp() / "asan") for n, p in native.items()}
    folders = {n: _unzip(p, tmp_path / f"u_{n}") for n, p in asan.items()}
    exe = hosts("loop", "linux64", sanitize=True)
    args, columns = loop_arguments(native, folders, seconds=0.5)
    # the host is sanitized itself: ASan's runtime comes first, no preload, and leaks count
    env = {"PATH": "/usr/bin:/bin", **P.sanitizer_options(detect_leaks=True)}
    proc = subprocess.run([str(exe), *args], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0 and "done failures=0" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-6000:]
    assert "Sanitizer" not in proc.stderr and "runtime error" not in proc.stderr, proc.stderr[-6000:]
    with zipfile.ZipFile(asan["UAVARMPlant"]) as zf:
        assert [n for n in zf.namelist() if n.startswith("binaries/")] == ["binaries/linux64/UAVARMPlant.so"]


@pytest.mark.parametrize("platform", ["win64", "aarch64-linux"])
def test_the_sensor_fmu_draws_the_same_samples_on(platform, native, unzipped, hosts, wine_env):
    """The native sensor FMU alone (inputs at their start values) for 2 s: the integer part of
    its generator (Philox, which samples, which mocap samples are lost) gives the same counts
    and stamps on every platform; the normals go through the platform's C library (log, sqrt,
    cos, sin), so they agree to the last bit only where it rounds as glibc does (measured:
    aarch64 all 42021 values, win64 (mingw-w64) all but 41, within 3e-17)."""
    _platform_built(native, platform)
    name = "UAVARMSensors"
    md = read_model_description(str(native[name]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [v.name for v in md.modelVariables if v.causality == "output"]

    def run(p):
        prefix, env, convert = _runner(p, wine_env)
        args = ["2000", repr(1e-3), "fmu", convert(unzipped[name]), name, md.guid, f"par:{vr['enc.sigma']}=0.001",
                f"par:{vr['mocap.dropout']}=0.3", *[f"out:{vr[n]}" for n in outs]]
        proc = subprocess.run([*prefix, str(hosts("loop", p)), *args], capture_output=True, text=True, env=env,
                              timeout=900)
        assert proc.returncode == 0 and "done failures=0" in proc.stdout, \
            f"{p}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        return parse_loop(proc.stdout, outs)

    linux, got = run("linux64"), run(platform)
    exact = [c for c in outs if c.endswith((".count", ".stamp"))]
    assert all(got[c] == linux[c] for c in exact + ["time"])
    assert 250 < linux["mocap.count"][-1] < 310  # 400 samples, 30 % lost
    same = sum(a == b for c in outs for a, b in zip(got[c], linux[c]))
    worst = max(abs(a - b) for c in outs for a, b in zip(got[c], linux[c]))
    print(f"\n{platform} vs linux64, UAVARMSensors for 2 s: {same} of {len(outs) * len(linux['time'])} values "
          f"bit for bit, max |difference| {worst:.3g}")
    assert worst <= 1e-15
