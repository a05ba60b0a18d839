"""The built FMUs through FMU Manipulation Toolbox (PyPI ``fmu-manipulation-toolbox``).

``fmutool -check`` validates each modelDescription against the FMI 2.0 XSD and the rules the
schema cannot express. ``fmucontainer`` assembles the three FMUs into one container FMU, the
links name to name, from a JSON description; the container's runtime is C code (the FMUs run
behind the loader of build_fmu/native.py even when the container itself sits in FMPy).

How the container steps (its documentation, ``container.txt`` it writes, and its runtime's
source ``container/container.c``; checked here by a call trace of the FMUs): a fixed internal
step, by default the "parallel, mono-thread" mode, i.e. Jacobi: at ``t = t0 + n*h`` every FMU
gets its inputs from the container's buffer (the outputs read after the previous step), then
every FMU steps, then every FMU's outputs are read into the buffer. The initialization walks
the FMUs in the topological order of the links (a loop cut before its first FMU in the
description; here: reference, then plant, then controller), each one getting its inputs, leaving
initialization mode and giving its outputs; then all outputs are read once more and each FMU,
in the description's order, gets its inputs and gives its outputs again. The buffer starts at
0.0. :class:`ContainerLoop` repeats exactly that with three FMPy instances, so that the two
must agree to rounding (they agree bit for bit).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest


fmpy = pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")
pytest.importorskip("fmu_manipulation_toolbox")
from fmu_manipulation_toolbox.version import __version__ as TOOLBOX_VERSION  # noqa: E402
from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE  # noqa: E402
from fmpy.logging import addLoggerProxy  # noqa: E402

from uavarm.build import FMU_NAMES  # noqa: E402
from fmu_helpers import open_fmu  # noqa: E402
from test_native_host import build_with_loader, compile_host, run_host, unzip  # noqa: E402

STEP = 1e-3
STOP = 0.5
# The description's order: also the container's stepping order and its tie-break in the
# initialization order.
ORDER = ("UAVARMPlant", "UAVARMReference", "UAVARMController")
SHORT = {"UAVARMPlant": "plant", "UAVARMReference": "reference", "UAVARMController": "controller"}
HOVER = {"UAVARMReference": {"scenario": 0}}
# Hover with the UAV 5 cm off and the arm swung 0.1 rad: the controller has work to do, so a
# master that orders the FMUs differently visibly disagrees.
DISPLACED = {"UAVARMReference": {"scenario": 0}, "UAVARMPlant": {"init.p.x": 0.05, "init.q1": 0.1}}


def _container_log(component, instance, status, category, message):
    print(f"container log [{status}] {message.decode('utf-8', 'replace')}")


# FMPy routes every FMU's logger through ONE process-wide proxy (fmpy.logging.addLoggerProxy);
# a test that installs its own callback there and then drops it leaves the proxy pointing at a
# freed ctypes thunk, and the next FMU that logs with FMPy's default callbacks crashes the
# process. The container logs at every instantiation, so point the proxy at this callback,
# which lives as long as the module.
_LIVE_LOGGER = fmi2CallbackLoggerTYPE(_container_log)


@pytest.fixture(autouse=True)
def live_fmpy_logger_proxy():
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LIVE_LOGGER
    addLoggerProxy(byref(callbacks))
    yield


def _tool(name: str) -> str:
    exe = Path(sys.executable).parent / name
    found = str(exe) if exe.exists() else shutil.which(name)
    if found is None:
        pytest.skip(f"{name} (fmu-manipulation-toolbox) is not installed")
    return found


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    # With the loader: the container test in the C host needs it (FMPy does not).
    return build_with_loader(tmp_path_factory.mktemp("fmutool_fmus"))


@pytest.fixture(scope="session")
def descriptions(fmus):
    return {name: read_model_description(str(path)) for name, path in fmus.items()}


def name_to_name_links(descriptions) -> list[tuple[str, str, str, str]]:
    """``(from FMU, output, to FMU, input)``: every input from the one output of that name."""
    outputs: dict[str, list[str]] = {}
    for name in ORDER:
        for v in descriptions[name].modelVariables:
            if v.causality == "output":
                outputs.setdefault(v.name, []).append(name)
    links = []
    for name in ORDER:
        for v in descriptions[name].modelVariables:
            if v.causality == "input":
                sources = [s for s in outputs.get(v.name, []) if s != name]
                assert len(sources) == 1, f"{name}.{v.name} is fed by {sources}"
                links.append((sources[0], v.name, name, v.name))
    return links


def output_names(descriptions) -> list[tuple[str, str]]:
    return [(name, v.name) for name in ORDER for v in descriptions[name].modelVariables if v.causality == "output"]


def make_container(fmus, descriptions, folder: Path, start: dict) -> Path:
    """Write the JSON description, run ``fmucontainer`` on it; return the container FMU."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in ORDER:
        shutil.copy(fmus[name], folder / f"{name}.fmu")
    description = {
        "name": "UAVARMLoop.fmu", "step_size": STEP, "mt": False, "sequential": False,
        # Everything explicit: the links, the outputs exposed (each FMU's, prefixed).
        "auto_link": False, "auto_input": False, "auto_output": False, "auto_parameter": False,
        "fmu": [f"{name}.fmu" for name in ORDER],
        "link": [[f"{a}.fmu", out, f"{b}.fmu", inp] for a, out, b, inp in name_to_name_links(descriptions)],
        "output": [[f"{name}.fmu", var, f"{SHORT[name]}.{var}"] for name, var in output_names(descriptions)],
        "start": [[f"{name}.fmu", var, repr(value)] for name, values in start.items() for var, value in values.items()],
    }
    (folder / "loop.json").write_text(json.dumps(description, indent=1), encoding="utf-8")
    proc = subprocess.run([_tool("fmucontainer"), "-fmu-directory", str(folder), "-container", "loop.json"],
                          capture_output=True, text=True, timeout=300)
    container = folder / "UAVARMLoop.fmu"
    assert proc.returncode == 0 and container.is_file(), proc.stdout + proc.stderr
    return container


def container_txt(container: Path) -> list[str]:
    with zipfile.ZipFile(container) as zf:
        return zf.read("resources/container.txt").decode().splitlines()


class ContainerLoop:
    """The container's algorithm (see the module docstring) over three FMPy instances.

    Parameters
    ----------
    fmus : dict of str to Path
    descriptions : dict of str to ModelDescription
    start : dict of str to dict
        Parameters per FMU, set before initialization (the container's START values).
    init_order : sequence of str
        The FMUs in the container's initialization order.
    sequential : bool
        Step the FMUs one after the other, each with the outputs just computed by the previous
        ones (the toolbox's ``-sequential`` mode): a different algorithm, as a control.
    """

    def __init__(self, fmus, descriptions, start, init_order, sequential=False):
        self.links = name_to_name_links(descriptions)
        self.outputs = output_names(descriptions)
        self.start = start
        self.init_order = list(init_order)
        self.sequential = sequential
        self.inst = {}
        try:
            for name in ORDER:
                self.inst[name] = open_fmu(fmus[name], SHORT[name], logging=False)
        except BaseException:
            self.close()
            raise
        self.buffer = {(a, out): 0.0 for a, out, _, _ in self.links}  # the container's locals start at 0

    def close(self):
        for inst in self.inst.values():
            inst.close()

    def set_inputs(self, name):
        values = {inp: self.buffer[(a, out)] for a, out, b, inp in self.links if b == name}
        if values:
            self.inst[name].set(values)

    def get_outputs(self, name):
        names = [out for a, out in self.buffer if a == name]
        if names:
            self.buffer.update({(name, n): v for n, v in self.inst[name].get_dict(names).items()})

    def record(self):
        return [v for name in ORDER for v in self.inst[name].get([var for n, var in self.outputs if n == name])]

    def run(self, n_steps):
        """Rows of all outputs at t = 0, h, ..., n_steps*h, in :func:`output_names` order."""
        for name in ORDER:
            self.inst[name].fmu.setupExperiment(startTime=0.0)
        for name in ORDER:
            self.inst[name].set(self.start.get(name, {}))
        for name in ORDER:
            self.inst[name].fmu.enterInitializationMode()
        for name in self.init_order:
            self.set_inputs(name)
            self.inst[name].fmu.exitInitializationMode()
            self.get_outputs(name)
        for name in ORDER:
            self.get_outputs(name)
        for name in ORDER:
            self.set_inputs(name)
            self.get_outputs(name)
        rows = [self.record()]
        for k in range(n_steps):
            t = k * STEP
            if self.sequential:
                for name in ORDER:
                    self.set_inputs(name)
                    self.inst[name].fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
                    self.get_outputs(name)
            else:
                for name in ORDER:
                    self.set_inputs(name)
                for name in ORDER:
                    self.inst[name].fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
                for name in ORDER:
                    self.get_outputs(name)
            rows.append(self.record())
        return np.array(rows)


def run_loop(fmus, descriptions, start, init_order, n_steps, sequential=False):
    loop = ContainerLoop(fmus, descriptions, start, init_order, sequential)
    try:
        return loop.run(n_steps)
    finally:
        loop.close()


# ---------------------------------------------------------------------------------------------

def test_toolbox_version():
    print(f"fmu-manipulation-toolbox {TOOLBOX_VERSION}")
    assert int(TOOLBOX_VERSION.split(".")[0]) >= 2  # the container.txt layout and checks read here


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmutool_check_passes(fmus, name):
    proc = subprocess.run([_tool("fmutool"), "-input", str(fmus[name]), "-check"],
                          capture_output=True, text=True, timeout=300)
    text = proc.stdout + proc.stderr
    print(text)
    assert proc.returncode == 0, text
    assert "This FMU seems to be compliant with FMI-2.0." in text
    assert "No semantic error against the FMI-2 standard." in text
    assert "ERROR" not in text


@pytest.mark.parametrize("case", ["hover", "displaced"])
def test_container_matches_the_direct_loop(fmus, descriptions, tmp_path, case):
    start = {"hover": HOVER, "displaced": DISPLACED}[case]
    container = make_container(fmus, descriptions, tmp_path / "container", start)
    lines = container_txt(container)
    assert lines[lines.index("# Container flags <MT> <Profiling> <Sequential>") + 1] == "0 0 0"  # Jacobi
    assert float(lines[lines.index("# Internal time step in seconds") + 1]) == STEP
    ranks = [int(i) for i in lines[lines.index("# Initialization order of the embedded FMU's") + 1].split()]
    init_order = [ORDER[i] for i in ranks]
    assert init_order == ["UAVARMReference", "UAVARMPlant", "UAVARMController"]  # topological, loop cut at the plant

    names = [f"{SHORT[n]}.{v}" for n, v in output_names(descriptions)]
    result = simulate_fmu(str(container), stop_time=STOP, step_size=STEP, output=names)
    got = np.column_stack([result[n] for n in names])
    n_steps = len(result) - 1
    assert n_steps == round(STOP / STEP)
    np.testing.assert_allclose(result["time"], np.arange(n_steps + 1) * STEP, rtol=0, atol=1e-12)

    expected = run_loop(fmus, descriptions, start, init_order, n_steps)
    deviation = float(np.max(np.abs(got - expected)))
    print(f"{case}: {got.shape[0]} rows x {got.shape[1]} outputs, max |container - loop| = {deviation:.3g}")
    assert np.all(np.isfinite(got))
    assert deviation <= 1e-9

    p_z = got[:, names.index("plant.p.z")]
    if case == "hover":
        assert np.max(np.abs(p_z - 1.0)) < 1e-9  # the hover placement is an equilibrium
    else:
        # The control: stepping in sequence gives other numbers, so the match above is not luck.
        other = run_loop(fmus, descriptions, start, init_order, n_steps, sequential=True)
        assert float(np.max(np.abs(other - got))) > 1e-6
        p_x = got[:, names.index("plant.p.x")]
        assert abs(p_x[0] - 0.05) < 1e-12 and np.ptp(p_x) > 1e-4  # it moves


def test_container_runs_in_the_c_host(fmus, descriptions, tmp_path):
    """The container's C runtime, the loaders and the Python slaves, all in a process that is
    not Python: the same numbers as in FMPy, and a clean exit (no crash at unload or exit)."""
    container = make_container(fmus, descriptions, tmp_path / "container", DISPLACED)
    md = read_model_description(str(container))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    names = ["plant.p.x", "plant.p.z", "controller.u.f", "reference.ref.p.z"]
    n_steps = 50
    host = compile_host(tmp_path)
    spec = [str(unzip(container, tmp_path / "unzipped")), md.coSimulation.modelIdentifier, md.guid,
            str(n_steps), repr(STEP)] + [f"get:{vr[n]}" for n in names]
    proc = run_host(host, [spec], {"PATH": "/usr/bin:/bin", "UAVARM_PYTHON_VENV": sys.prefix})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    by_vr = {vr[n]: n for n in names}
    got = {n: [] for n in names}
    for line in proc.stdout.splitlines():
        parts = line.split()
        if parts and parts[0] == "UAVARMLoop" and parts[1].startswith("t="):
            got[by_vr[int(parts[2][3:])]].append(float(parts[3][6:]))
    result = simulate_fmu(str(container), stop_time=n_steps * STEP, step_size=STEP, output=names)
    for n in names:
        assert got[n] == result[n][1:].tolist(), n
