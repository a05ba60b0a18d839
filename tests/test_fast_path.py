"""Tier 2: the loader's fast path for the three FMUs against their own Python.

With the kit's loader, the controller and plant FMUs hand the loader their C kernels and
buffers (``uavarm_boot.LawBlock``, ``PlantBlock``), the reference the outputs of its next
steps (``RefBlock``), and the loader serves the plain fmi2SetReal / fmi2GetReal / fmi2DoStep
itself; anything else reaches Python, which takes the inputs, state and time back first. ``UAVARM_FAST_PATH=0`` switches the fast path off. The same call sequence, with the
plain calls and every kind of refusal mixed, must then give the same statuses, the same
values (bits), the same messages and the same FMU state with the fast path and without it.
"""
from __future__ import annotations

import math
import os
import shutil
import struct
import subprocess
import sys

import pytest

from fmu_helpers import ERROR, OK, WARNING, open_fmu  # noqa: E402

fmpy = pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import fmi2Real, fmi2ValueReference  # noqa: E402

from uavarm.core.params import PlantParams  # noqa: E402
from uavarm.core.plant import PlantModel  # noqa: E402
from uavarm.core.signals import CONTROLLER_INPUTS, PLANT_INPUTS, STATE_NAMES, U_NAMES  # noqa: E402

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the loader is built for linux64 only")

H = 1e-3
_Y0 = PlantModel(PlantParams()).outputs()


def _inputs(k: int) -> list[float]:
    """Controller inputs (CONTROLLER_INPUTS order) at step k: the plant's default state, moving
    a little, and a reference nearby."""
    v = {n: float(_Y0[n]) for n in STATE_NAMES}
    v.update({n: 0.0 for n in CONTROLLER_INPUTS if n.startswith("ref.")})
    v["p.x"] += 1e-3 * k
    v["q1"] = 0.02 * math.sin(0.3 * k)
    v["dq2"] = 0.01 * math.cos(0.2 * k)
    v["ref.p.x"], v["ref.p.z"], v["ref.euler.psi"] = 0.1, 0.5, 0.05 * k
    return [v[n] for n in CONTROLLER_INPUTS]


def _bits(values) -> bytes:
    return struct.pack(f"{len(values)}d", *values)


class _Driver:
    """One FMU instance driven through the loader's functions, recording what it saw."""

    def __init__(self, path, fast: bool, inputs=CONTROLLER_INPUTS, params=None):
        os.environ["UAVARM_FAST_PATH"] = "1" if fast else "0"
        try:
            self.inst = open_fmu(path, "fast" if fast else "slow")
            self.inst.initialize(params)
        finally:
            os.environ.pop("UAVARM_FAST_PATH", None)
        self.fmu, self.c = self.inst.fmu, self.inst.fmu.component
        self.seen: list = []
        self.outputs = self.inst.names("output")
        self.inputs = inputs
        self.in_vr = self._vr(inputs)

    def _vr(self, names):
        return (fmi2ValueReference * len(names))(*[self.inst.vr[n] for n in names])

    def set(self, values, names=None):
        names = names or self.inputs
        vr = self.in_vr if names is self.inputs else self._vr(names)
        st = self.fmu.dll.fmi2SetReal(self.c, vr, len(names), (fmi2Real * len(names))(*values))
        self.seen.append(("set", int(st)))

    def get(self, names):
        values = (fmi2Real * len(names))()
        st = self.fmu.dll.fmi2GetReal(self.c, self._vr(names), len(names), values)
        self.seen.append(("get", int(st), _bits(list(values))))

    def step(self, t, h=H):
        self.seen.append(("step", int(self.fmu.dll.fmi2DoStep(self.c, t, h, 1))))

    def state_bytes(self) -> bytes:
        state = self.fmu.getFMUstate()
        data = bytes(self.fmu.serializeFMUstate(state))
        self.fmu.freeFMUstate(state)
        return data

    def messages(self):
        return [(s, m) for s, m in self.inst.messages if s >= WARNING]

    def close(self):
        self.inst.fmu.freeInstance()
        shutil.rmtree(self.inst.unzip_dir, ignore_errors=True)


def _both_ways(path, scenario, **driver):
    """``scenario(driver)`` on an instance without the fast path and on one with it: the same
    calls, statuses, values, states and messages. Returns the first run's (calls, messages)."""
    runs = {}
    for fast in (False, True):
        d = _Driver(path, fast, **driver)
        try:
            scenario(d)
            runs[fast] = (d.seen, d.messages())
        finally:
            d.close()
    slow, fast = runs[False], runs[True]
    assert len(slow[0]) == len(fast[0])
    for k, (a, b) in enumerate(zip(slow[0], fast[0])):
        assert a == b, f"call {k}: {a[:2]} without the fast path, {b[:2]} with it"
    assert slow[1] == fast[1]
    return slow


def _scenario(d: _Driver) -> None:
    """Plain steps, with every way out of the fast path in between."""
    t = 0.0
    for k in range(40):
        d.set(_inputs(k))
        d.get(U_NAMES)
        if k == 5:
            d.get(d.outputs)                       # all outputs, the diagnostics included
        if k == 8:
            bad = _inputs(k)
            bad[CONTROLLER_INPUTS.index("v.x")] = 1e9   # outside the envelope: held, refused
            d.set(bad)
            d.get(U_NAMES)
            d.step(t)
            d.set(_inputs(k))
        if k == 12:
            nan = _inputs(k)
            nan[CONTROLLER_INPUTS.index("omega.y")] = float("nan")
            d.set(nan)
            d.step(t)                              # refused without a get first
            d.set(_inputs(k))
        if k == 15:
            d.step(t + 0.5)                        # not the end of the last step
        if k == 18:
            d.get(["coord.pos_kp", "u.f"])         # a parameter: the slave answers
        if k == 21:
            q = _inputs(k)
            q[CONTROLLER_INPUTS.index("quat.w")] = 2.0   # not a unit quaternion
            d.set(q)
            d.get(U_NAMES)
            d.set(_inputs(k))
        if k == 24:
            zero = _inputs(k)
            for c in "wxyz":
                zero[CONTROLLER_INPUTS.index(f"quat.{c}")] = 0.0   # unconnected: hover command
            d.set(zero)
            d.get(U_NAMES)
            d.set(_inputs(k))
        if k == 27:
            d.step(t, 2 * H)                       # another step size
            t += 2 * H
            continue
        if k == 30:
            d.seen.append(("state", d.state_bytes()))
        d.step(t)
        t += H
    d.get(d.outputs)
    d.seen.append(("state", d.state_bytes()))


def test_the_fast_path_gives_what_the_slave_gives(built_fmus):
    slow = _both_ways(built_fmus["UAVARMController"].path, _scenario)
    # The sequence did meet the refusals it was written for: a held output and a refused step
    # outside the envelope, a refused step on a NaN and on a wrong time, a held output on a
    # quaternion that is not one; every other call fmi2OK.
    refused = [(entry[0], entry[1]) for entry in slow[0] if entry[0] != "state" and entry[1] != OK]
    assert refused == [("get", WARNING), ("step", ERROR), ("step", ERROR), ("step", ERROR), ("get", WARNING)]
    texts = [m for _, m in slow[1]]
    assert [t.split(" ")[1] for t in texts[:3]] == ["v.x", "v.x", "omega.y"]
    assert "currentCommunicationPoint" in texts[3] and "unit quaternion" in texts[4]


HOVER = PlantModel(PlantParams()).chain.total_mass * PlantParams().g


def _plant_inputs(k: int, force=(0.0, 0.0, 0.0)) -> list[float]:
    v = {"u.f": HOVER * (1.0 + 0.01 * math.sin(0.2 * k)), "u.tau_x": 1e-3, "u.tau_y": -5e-4 * k,
         "u.tau_z": 0.0, "u.tau_q1": 0.02, "u.tau_q2": -0.01 * math.cos(k),
         "wind.x": 0.5, "wind.y": -0.2, "wind.z": 0.0}
    v.update(zip(("F_ext.x", "F_ext.y", "F_ext.z"), force))
    return [v[n] for n in PLANT_INPUTS]


def _plant_scenario(d: _Driver) -> None:
    """The plant's plain steps with the force kernel, the sub-steps of a longer step, and every
    way out of the fast path in between, up to a state that leaves the validity envelope."""
    t = 0.0
    for k in range(60):
        force = (0.3, 0.0, -0.1) if 10 <= k < 20 else (0.0, -0.0, 0.0)
        d.set(_plant_inputs(k, force))
        if k == 5:
            bad = _plant_inputs(k)
            bad[PLANT_INPUTS.index("u.f")] = 1e7        # outside the envelope
            d.set(bad)
            d.step(t)
            d.set(_plant_inputs(k))
        if k == 7:
            d.set([float("inf")], ["wind.y"])         # not finite
            d.step(t)
            d.set(_plant_inputs(k))
        if k == 9:
            d.step(t - 0.25)                          # not the end of the last step
        if k == 25:
            d.step(t, 2.5 * H)                        # three sub-steps of h_max = 1 ms
            t += 2.5 * H
            d.get(d.outputs)
            continue
        if k == 30:
            d.get(["solver.h_max", "p.z"])             # a parameter: the slave answers
            d.seen.append(("state", d.state_bytes()))
        if k >= 50:                                   # a push that leaves the speed envelope
            d.set(_plant_inputs(k, (1e4, 0.0, 0.0)))
        d.step(t)
        t += H
        d.get(d.outputs if k % 10 == 0 else STATE_NAMES)
    d.seen.append(("state", d.state_bytes()))


def test_the_plant_fast_path_gives_what_the_slave_gives(built_fmus):
    slow = _both_ways(built_fmus["UAVARMPlant"].path, _plant_scenario, inputs=PLANT_INPUTS)
    texts = [m for _, m in slow[1]]
    assert [t.split(" ")[1] for t in texts[:2]] == ["u.f", "wind.y"]
    assert "currentCommunicationPoint" in texts[2]
    assert any("exceeds the model's validity limit" in t for t in texts[3:]), texts
    refused = [entry[0] for entry in slow[0] if entry[0] != "state" and entry[1] != OK]
    assert refused.count("step") >= 4 and set(refused) == {"step"}


def _reference_scenario(d: _Driver) -> None:
    """Steps over several refills of the rows sampled ahead, with every way out in between."""
    t, h = 0.0, H
    for k in range(700):
        if k == 40:
            d.step(t + 0.01)                          # not the end of the last step: refused
        if k == 50:
            d.step(t, 2 * h)                          # another step size: the slave steps
            t += 2 * h
            d.get(d.outputs)
            continue
        if k == 120:
            d.get(["circle.radius", "ref.p.x"])       # a parameter: the slave answers
        if k == 300:
            d.seen.append(("state", d.state_bytes()))
        if k == 400:                                  # an instant off the grid, within the
            t += 1e-12                                # tolerance: sampled at t + h itself
        d.step(t, h)
        t += h
        if k % 7 == 0 or k > 690:
            d.get(d.outputs)
    d.seen.append(("state", d.state_bytes()))


def test_the_reference_fast_path_gives_what_the_slave_gives(built_fmus):
    slow = _both_ways(built_fmus["UAVARMReference"].path, _reference_scenario, inputs=[],
                      params={"scenario": 3})  # circle
    assert len(slow[1]) == 1 and "currentCommunicationPoint" in slow[1][0][1]


def _restore_scenario(d: _Driver) -> None:
    for k in range(10):
        d.set(_inputs(k))
        d.step(k * H)
    saved = d.fmu.getFMUstate()
    for k in range(10, 20):
        d.set(_inputs(k))
        d.step(k * H)
    d.fmu.setFMUstate(saved)
    d.fmu.freeFMUstate(saved)
    for k in range(10, 25):
        d.set(_inputs(k))
        d.get(U_NAMES)
        d.step(k * H)
    d.seen.append(("state", d.state_bytes()))


def test_a_restored_state_continues_on_the_fast_path(built_fmus):
    """setFMUstate in the middle of fast steps: both paths continue from the restored state."""
    _both_ways(built_fmus["UAVARMController"].path, _restore_scenario)


_TRACE = """
import sys
sys.path.insert(0, sys.argv[2])
from fmu_helpers import open_fmu
inst = open_fmu(sys.argv[1], "traced")
inst.initialize()
for k in range(4):
    inst.fmu.doStep(k * 1e-3, 1e-3)
    inst.get([inst.names("output")[0]])
inst.fmu.freeInstance()
"""


@pytest.mark.parametrize("name", ["UAVARMController", "UAVARMPlant", "UAVARMReference"])
def test_the_loader_serves_plain_steps_without_python(built_fmus, name):
    """With the loader's trace on, the steps after the first are answered by the loader."""
    env = {**os.environ, "UAVARM_NATIVE_TRACE": "1"}
    env.pop("UAVARM_FAST_PATH", None)
    proc = subprocess.run([sys.executable, "-c", _TRACE, str(built_fmus[name].path),
                           os.path.dirname(__file__)], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "fast block attached" in proc.stderr
    # The plant and the reference engage after their first step (the step size they serve),
    # the controller at exitInitializationMode.
    assert proc.stderr.count("(fast)") >= 3, proc.stderr[-2000:]


def test_the_fast_path_can_be_switched_off(built_fmus):
    env = {**os.environ, "UAVARM_NATIVE_TRACE": "1", "UAVARM_FAST_PATH": "0"}
    proc = subprocess.run([sys.executable, "-c", _TRACE, str(built_fmus["UAVARMController"].path),
                           os.path.dirname(__file__)], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "fast block" not in proc.stderr and "(fast)" not in proc.stderr


def _fmpy_scenario(d: _Driver) -> None:
    """FMPy's own wrappers, which raise on a status worse than fmi2Warning."""
    for k in range(20):
        d.fmu.setReal(list(d.in_vr), _inputs(k))
        try:
            d.seen.append(("get", _bits(d.fmu.getReal([d.inst.vr[n] for n in U_NAMES]))))
            d.fmu.doStep(k * H, H)
        except FMICallException as exc:  # pragma: no cover - the failure says it
            pytest.fail(f"step {k}: {exc}")


def test_fmpy_raises_nothing_on_the_fast_path(built_fmus):
    """FMPy's own wrappers over a fast instance: statuses OK, values those of the slow one."""
    _both_ways(built_fmus["UAVARMController"].path, _fmpy_scenario)


def _slave_class(inst):
    """The slave class an opened FMU instance runs (its build-unique module in this process)."""
    with open(inst.unzip_dir / "resources" / "slavemodule.txt") as f:
        module = sys.modules[f.read().strip()]
    return next(v for v in vars(module).values() if isinstance(v, type) and v.__module__ == module.__name__
                and hasattr(v, "FAST_BLOCK") and v.__name__.startswith("UAVARM"))


def test_a_fast_path_that_cannot_engage_leaves_the_slave_answering(built_fmus, monkeypatch):
    inst = open_fmu(built_fmus["UAVARMController"].path, "no_engage")
    try:
        def broken(self, block):
            raise RuntimeError("no block today")

        monkeypatch.setattr(_slave_class(inst), "_fast_fill", broken)
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        code = inst.fmu.dll.fmi2ExitInitializationMode(inst.fmu.component)
        assert code == WARNING
        assert "fast path is off for this instance (RuntimeError: no block today)" in inst.log_text(WARNING)
        for k in range(5):  # the slave steps by itself
            inst.fmu.setReal([inst.vr[n] for n in CONTROLLER_INPUTS], _inputs(k))
            assert inst.fmu.dll.fmi2DoStep(inst.fmu.component, k * H, H, 1) == OK
    finally:
        inst.fmu.freeInstance()
        shutil.rmtree(inst.unzip_dir, ignore_errors=True)


def test_a_state_that_cannot_be_taken_back_fails_the_instance(built_fmus, monkeypatch):
    inst = open_fmu(built_fmus["UAVARMController"].path, "no_pull")
    try:
        inst.initialize()
        for k in range(3):  # served by the loader
            inst.fmu.setReal([inst.vr[n] for n in CONTROLLER_INPUTS], _inputs(k))
            inst.fmu.doStep(k * H, H)

        def broken(self, block):
            raise RuntimeError("lost")

        monkeypatch.setattr(_slave_class(inst), "_fast_pull", broken)
        vr = (fmi2ValueReference * 1)(inst.vr["coord.pos_kp"])
        value = (fmi2Real * 1)()
        assert inst.fmu.dll.fmi2GetReal(inst.fmu.component, vr, 1, value) == ERROR  # reaches Python
        assert "internal error in taking back the fast path: RuntimeError: lost" in inst.log_text(ERROR)
        assert inst.fmu.dll.fmi2DoStep(inst.fmu.component, 3 * H, H, 1) == ERROR
        assert "could not be taken back" in inst.messages[-1][1]
    finally:
        inst.fmu.freeInstance()
        shutil.rmtree(inst.unzip_dir, ignore_errors=True)


@pytest.mark.parametrize("name", ["UAVARMController", "UAVARMPlant", "UAVARMReference"])
def test_the_slave_keeps_no_hold_on_the_loader(built_fmus, name):
    """The host alone decides when the loader is unloaded: a slave that kept it loaded (and
    kept a pointer into it) would crash a host that unloads it and loads it again elsewhere."""
    for round_ in range(2):  # loaded again after it was unloaded: the fast path works again
        inst = open_fmu(built_fmus[name].path, f"hold{round_}")
        so = str(inst.unzip_dir / "binaries" / "linux64" / f"{name}.so")
        try:
            inst.initialize()
            for k in range(3):
                inst.fmu.doStep(k * H, H)
            assert any(so in line for line in open("/proc/self/maps"))
            inst.fmu.terminate()
        finally:
            inst.fmu.freeInstance()  # FMPy's: it also unloads the library
        assert not any(so in line for line in open("/proc/self/maps")), f"{so} is still loaded"
        shutil.rmtree(inst.unzip_dir, ignore_errors=True)
