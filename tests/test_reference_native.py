"""The native Reference FMU's model (fmu_src/native/reference.c over the kernels of
reference.kernel_sources()) against the Python reference, bit for bit.

- The kernels, compiled C, against the float code the Python generator runs
  (reference_setup, param_checks, segment_data, segment_sample, circular_sample,
  disturbances_sample): every scenario, many times, the edges of every segment, before the first
  knot and after the last, random parameters.
- The structure written twice (kept_knots, the lookup, the holds): the native FMU, built and
  driven through FMPy, against the pythonfmu slave driven in this process with the same calls:
  the same outputs (bits) at every step of every scenario, with steps on a grid and steps that
  land on the knots; the same messages for refused parameters and waypoint files; FMU states.
"""
from __future__ import annotations

import math
import random
import struct
import sys
from pathlib import Path

import pytest

from uavarm.core import codegen, reference
from uavarm.core.paramtools import iter_params, set_param
from uavarm.core.reference import (CIRCULAR_SCENARIOS, KNOT, KNOT_TABLES, REF_OUTPUTS, SCENARIOS, SETUP_SLICES,
                                   ReferenceGenerator, ReferenceParams, kept_knots, real_param_values)

HAVE_CC = codegen.find_compiler() is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler on this machine")


def bits(values):
    return [struct.pack("<d", float(v)) for v in values]


def random_params(rng: random.Random, sid: int) -> ReferenceParams:
    """Valid parameters near the defaults: some zeroed (zero holds, a zero yaw...), some scaled."""
    p = ReferenceParams()
    p.scenario = sid
    for info in iter_params(p):
        if info.type is not float or rng.random() < 0.4:
            continue
        v = info.value
        r = rng.random()
        if r < 0.2:
            nv = 0.0
        elif r < 0.25:
            nv = -0.0
        else:
            nv = v * rng.uniform(0.3, 1.7) + rng.uniform(-0.3, 0.3) * (abs(v) or 1.0)
        if info.name in ("wrist.pitch", "tower.tilt"):
            nv = max(-1.4, min(1.4, nv))
        set_param(p, info.name, nv)
    try:
        ReferenceGenerator(p)
    except ValueError:
        return random_params(rng, sid)
    return p


# ---------------------------------------------------------------------------------------------
# The kernels against the float code
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def kernels():
    lib = codegen.KernelLibrary(reference.kernel_sources(), tag="reference_test", backend="c")
    return {name: lib.bind(name) for name in lib.sources}


def sample_times(knot_times, rng, t_end=35.0):
    ts = [-1.0, -1e-300, -0.0, 0.0, 5e-324, 1e-9, t_end, 1e6, 1e300]
    for t in knot_times:
        ts += [t, math.nextafter(t, -math.inf), math.nextafter(t, math.inf), t + 1e-12, t - 1e-12]
    ts += [rng.uniform(-1.0, t_end) for _ in range(400)]
    return ts


@needs_cc
@pytest.mark.parametrize("trial", range(24))
def test_the_c_kernels_equal_the_float_code_bit_for_bit(kernels, trial):
    rng = random.Random(trial)
    sid = trial % 6 if trial % 7 != 6 else 5  # the waypoint scenario's rows are a file's
    params = random_params(rng, sid) if trial >= 6 else ReferenceParams()
    params.scenario = sid
    p = real_param_values(params)
    setup = reference.reference_setup(p)
    assert bits(kernels["ref_setup"](p)) == bits(setup)
    assert bits(kernels["ref_checks"](p)) == bits(reference.param_checks(p))
    n_samples = 0
    for name, n in KNOT_TABLES.values():
        knots = kept_knots(setup[SETUP_SLICES[name]])
        segs = []
        for a, b in zip(knots, knots[1:]):
            seg = reference.segment_data([*a, *b])
            assert bits(kernels["ref_segment_data"]([*a, *b])) == bits(seg)
            segs.append(seg)
        for seg, a, b in zip(segs, knots, knots[1:]):
            for t in sample_times([a[0], b[0]], rng):
                assert bits(kernels["ref_segment"]([t], seg)) == bits(reference.segment_sample(t, seg)), (name, t)
                n_samples += 1
    for name in CIRCULAR_SCENARIOS.values():
        c = setup[SETUP_SLICES[name]]
        for t in sample_times([0.0, c[reference._CI["ramp"]]], rng):
            assert bits(kernels["ref_circular"]([t], c)) == bits(reference.circular_sample(t, c)), (name, t)
            n_samples += 1
    d = setup[SETUP_SLICES["disturbances"]]
    edges = [d[reference._DI[f]] for f in ("gust_t0", "force_t0")]
    edges += [edges[0] + d[reference._DI["gust_rise"]], edges[1] + d[reference._DI["force_rise"]]]
    for t in sample_times(edges, rng):
        assert bits(kernels["ref_disturbances"]([t], d)) == bits(reference.disturbances_sample(t, d)), t
        n_samples += 1
    assert n_samples > 4000


def test_kept_knots_drop_a_zero_hold_and_keep_the_later_knot():
    table = [0.0, 1, 1, 1, 0, 0, 0,  1.0, 2, 2, 2, 0, 0, 0,  1.0, 3, 3, 3, 0, 0, 0,  2.0, 4, 4, 4, 0, 0, 0]
    assert kept_knots(table) == [[0.0, 1, 1, 1, 0, 0, 0], [1.0, 3, 3, 3, 0, 0, 0], [2.0, 4, 4, 4, 0, 0, 0]]
    params = ReferenceParams()
    params.tower.hold = 0.0
    params.wrist.hold = 0.0
    setup = reference.reference_setup(real_param_values(params))
    tower = kept_knots(setup[SETUP_SLICES["tower"]])
    wrist = kept_knots(setup[SETUP_SLICES["wrist"]])
    # the tower's timeline without its hold: 1, 11, 14, 17, 25; the wrist's moves back to back
    assert [k[0] for k in tower] == [1.0, 11.0, 14.0, 17.0, 25.0]
    assert [k[0] for k in wrist] == [1.0 + 2.0 * k for k in range(7)]
    assert len(setup[SETUP_SLICES["wrist"]]) == 12 * KNOT and len(setup[SETUP_SLICES["tower"]]) == 6 * KNOT


# ---------------------------------------------------------------------------------------------
# The native FMU against the pythonfmu slave
# ---------------------------------------------------------------------------------------------

pythonfmu = pytest.importorskip("pythonfmu")
fmpy = pytest.importorskip("fmpy")

from fmu_helpers import FMU_SRC, InProcess, import_slave, open_fmu  # noqa: E402

RefSlave = import_slave("uavarm_reference_slave").UAVARMReference


@pytest.fixture(scope="module")
def native_fmu(tmp_path_factory):
    from uavarm.build.build import build_native
    from uavarm.build.platforms import compiler_of, platform

    if compiler_of(platform("linux64")) is None:
        pytest.skip("no C compiler for the native FMUs")
    out = tmp_path_factory.mktemp("native_reference")
    build_native("UAVARMReference", out, platforms=["linux64"])
    return out / "UAVARMReference.fmu"


def values_of(params: ReferenceParams) -> dict:
    return {p.name: p.value for p in iter_params(params)}


def pair(native_fmu, values, t0=0.0):
    """(native instance, in-process slave), both initialized with ``values``."""
    nat = open_fmu(native_fmu)
    slave = InProcess(RefSlave, resources=FMU_SRC)
    for inst in (nat, slave):
        inst.initialize(values, t0=t0)
    return nat, slave


def step_both(nat, slave, t, h):
    nat.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    assert slave.slave.do_step(t, h) is True
    a, b = nat.get(REF_OUTPUTS), slave.get(REF_OUTPUTS)
    assert bits(a) == bits(b), (t, h, [(n, x, y) for n, x, y in zip(REF_OUTPUTS, a, b) if x != y][:3])


def knot_times(values) -> list:
    p = ReferenceParams()
    for k, v in values.items():
        set_param(p, k, v)
    gen = ReferenceGenerator(p, str(FMU_SRC))
    return list(getattr(gen._pose, "times", [])) + [gen._dist[reference._DI["gust_t0"]],
                                                     gen._dist[reference._DI["force_t0"]]]


CASES = [{"scenario": s.id} for s in SCENARIOS]
CASES[6]["waypoints.file"] = reference.EXAMPLE_WAYPOINTS_RELATIVE
CASES += [{"scenario": 5, "tower.hold": 0.0, "wind.steady.x": -0.5, "force.magnitude": 2.0, "force.t0": 14.5},
          {"scenario": 4, "wrist.hold": 0.0, "wrist.t0": 0.0, "force.magnitude": 1.0, "force.dir.z": -1.0},
          {"scenario": 3, "helix.rate": -0.0, "wind.steady.z": 1.0},
          {"scenario": 3, "helix.rate": -0.7, "helix.ramp": 0.25},
          {"scenario": 1, "step.t0": 0.0, "step.T": 1e-3}]


@pytest.mark.parametrize("values", CASES, ids=lambda v: "-".join(f"{k}={v[k]}" for k in v))
def test_the_native_outputs_equal_the_slave_at_every_step(native_fmu, values):
    nat, slave = pair(native_fmu, values)
    try:
        assert bits(nat.get(REF_OUTPUTS)) == bits(slave.get(REF_OUTPUTS))
        t, h = 0.0, 1e-3
        for k in range(2000):  # 2 s on the grid
            step_both(nat, slave, k * h, h)
        t = 2000 * h
        # then steps that land on every knot and pulse start, and just after it
        for target in sorted(x for x in knot_times(values) if x > t):
            for nxt in (math.nextafter(target, -math.inf), target, target + 1e-3):
                if nxt > t:
                    step_both(nat, slave, t, nxt - t)
                    t = nxt
        step_both(nat, slave, t, 1e3)  # long after the end
    finally:
        nat.close()


@pytest.mark.parametrize("trial", range(12))
def test_random_parameters_give_the_same_outputs(native_fmu, trial):
    rng = random.Random(100 + trial)
    sid = trial % 6
    values = values_of(random_params(rng, sid))
    nat, slave = pair(native_fmu, values)
    try:
        t = 0.0
        times = sorted({*knot_times(values), *(rng.uniform(0.0, 40.0) for _ in range(60))})
        for target in times:
            if target > t:
                step_both(nat, slave, t, target - t)
                t = target
    finally:
        nat.close()


def _errors(messages):
    return [m for s, m in messages if s >= 3]


def init_messages(native_fmu, values):
    """(native error messages, slave error messages) of an initialization with ``values``."""
    from fmpy.fmi1 import FMICallException

    nat = open_fmu(native_fmu)
    try:
        nat.fmu.setupExperiment(startTime=0.0)
        nat.set(values)
        nat.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            nat.fmu.exitInitializationMode()
        got = _errors(nat.messages)
        resources = str(nat.unzip_dir / "resources")
    finally:
        nat.close()
    slave = InProcess(RefSlave, resources=FMU_SRC)
    slave.slave.setup_experiment(0.0, None, None)
    slave.set(values)
    slave.slave.enter_initialization_mode()
    slave.slave.exit_initialization_mode()
    want = _errors(slave.messages())
    return [m.replace(resources, "<resources>") for m in got], [m.replace(str(FMU_SRC), "<resources>") for m in want]


BAD = [
    {"step.T": 0.0}, {"step.T": -1.0}, {"circle.radius": float("nan")}, {"force.hold": -1e-300},
    {"wrist.pitch": 1.5}, {"tower.tilt": -2.0}, {"scenario": 9}, {"scenario": -1},
    {"tower.gust.dir.x": 0.0, "tower.gust.dir.y": 0.0, "tower.gust.dir.z": 0.0},
    {"force.magnitude": 1.0, "force.dir.x": 0.0}, {"helix.climb": float("inf")},
    {"scenario": 6}, {"scenario": 6, "waypoints.file": "no/such.csv"},
    {"scenario": 6, "waypoints.file": "/no/such/file.csv"},
]


@pytest.mark.parametrize("values", BAD, ids=lambda v: "-".join(f"{k}={v[k]}" for k in v))
def test_refused_parameters_give_the_slave_messages(native_fmu, values):
    got, want = init_messages(native_fmu, values)
    assert got and got == want


HUGE_DIRECTIONS = [
    {"tower.gust.dir.x": 5.99e307},  # the fuzzer's case
    {"tower.gust.dir.x": 5.99e307, "tower.gust.dir.y": 0.0, "tower.gust.speed": 4.0},
    {"tower.gust.dir.y": 1e-200, "tower.gust.speed": 4.0},
    {"force.magnitude": 2.0, "force.dir.x": -1e308, "force.dir.y": 1e308, "force.t0": 0.0},
]


@pytest.mark.parametrize("values", HUGE_DIRECTIONS, ids=lambda v: "-".join(f"{k}={v[k]}" for k in v))
def test_a_huge_or_tiny_direction_gives_finite_outputs_in_both_kinds(native_fmu, values):
    nat, slave = pair(native_fmu, values)
    try:
        assert not _errors(nat.messages) and not _errors(slave.messages())
        assert bits(nat.get(REF_OUTPUTS)) == bits(slave.get(REF_OUTPUTS))
        for k in range(40):  # 0-20 s: the force pulse, the gust's rise, peak and fall
            step_both(nat, slave, k * 0.5, 0.5)
            out = nat.get_dict(REF_OUTPUTS)
            assert all(math.isfinite(v) for v in out.values()), (k, out)
            if k * 0.5 + 0.5 == 17.0:  # at the gust's peak
                speed = values.get("tower.gust.speed", 3.0)
                dx, dy = values.get("tower.gust.dir.x", 0.0), values.get("tower.gust.dir.y", 1.0)
                want = [speed, 0.0] if dy == 0.0 or abs(dx) > 1e300 else [0.0, speed]
                assert [out["wind.x"], out["wind.y"]] == pytest.approx(want, rel=1e-15, abs=1e-300)
            if k * 0.5 + 0.5 == 1.0 and "force.dir.x" in values:  # at the force's peak
                assert [out["F_ext.x"], out["F_ext.y"]] == pytest.approx([-math.sqrt(2.0), math.sqrt(2.0)], rel=1e-15)
    finally:
        nat.close()


# Parameters that pass every rule but whose reference at t0 is not finite (p.x = cx + r = inf)
NOT_FINITE_AT_T0 = {"scenario": 2, "circle.center.x": 1.7e308, "circle.radius": 1.7e308}


def test_a_reference_not_finite_at_t0_is_refused_with_the_slave_message(native_fmu):
    got, want = init_messages(native_fmu, NOT_FINITE_AT_T0)
    assert got and got == want
    assert "the reference is not defined at t = 0 s (ref.p.x = inf)" in got[-1], got


def test_the_outputs_at_t0_are_refused_when_not_finite(native_fmu):
    from fmpy.fmi1 import FMICallException

    nat = open_fmu(native_fmu)
    slave = InProcess(RefSlave, resources=FMU_SRC)
    try:
        nat.fmu.setupExperiment(startTime=0.0)
        nat.set(NOT_FINITE_AT_T0)
        nat.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            nat.get(["ref.p.x"])
        got = _errors(nat.messages)
    finally:
        nat.close()
    slave.slave.setup_experiment(0.0, None, None)
    slave.set(NOT_FINITE_AT_T0)
    slave.slave.enter_initialization_mode()
    assert math.isnan(slave.get(["ref.p.x"])[0])
    want = _errors(slave.messages())
    assert got and got == want
    assert want[-1] == "UAVARMReference: the outputs are undefined: the reference is not defined at t = 0 s " \
                       "(ref.p.x = inf)"


def test_a_bad_waypoint_file_gives_the_slave_message(native_fmu, tmp_path):
    longest = "t,x,y,z,phi,theta,psi\n0," + "\U000e0001" * (reference.WAYPOINT_MAX_LINE - 14) + ",0,0,0,0,0\n"
    for text in ("t,x,y,z,phi,theta,psi\n0,0,0,0,0,0,0\n0,1,0,0,0,0,0\n", "t,x\n", b"\xff\xfe",
                 "t,x,y,z,phi,theta,psi\n0,0,0,0,0,2,0\n", longest):  # the longest message a line can give
        f = tmp_path / "bad.csv"
        f.write_bytes(text if isinstance(text, bytes) else text.encode())
        got, want = init_messages(native_fmu, {"scenario": 6, "waypoints.file": str(f)})
        assert got and got == want, text


def test_a_serialized_state_restores_the_outputs(native_fmu):
    values = {"scenario": 5, "force.magnitude": 3.0}
    nat, slave = pair(native_fmu, values)
    try:
        for k in range(500):
            step_both(nat, slave, k * 0.03, 0.03)
        state = nat.fmu.getFMUstate()
        blob = nat.fmu.serializeFMUstate(state)
        before = nat.get(REF_OUTPUTS)
        for k in range(500, 600):
            nat.fmu.doStep(currentCommunicationPoint=k * 0.03, communicationStepSize=0.03)
        restored = nat.fmu.deSerializeFMUstate(blob)
        nat.fmu.setFMUstate(restored)
        assert bits(nat.get(REF_OUTPUTS)) == bits(before)
        nat.fmu.doStep(currentCommunicationPoint=500 * 0.03, communicationStepSize=0.03)
        slave.slave.do_step(500 * 0.03, 0.03)
        assert bits(nat.get(REF_OUTPUTS)) == bits(slave.get(REF_OUTPUTS))
        nat.fmu.freeFMUstate(state)
        nat.fmu.freeFMUstate(restored)
    finally:
        nat.close()


def test_a_waypoint_file_written_into_the_model_description_holds(native_fmu, tmp_path):
    # An SSP writes the waypoint file as the start value of the FMU it embeds and packs the file
    # (cosim/ssp.py); SSP tools set no String, so the FMU must read its own modelDescription.
    from uavarm.cosim.ssp import _with_string_starts

    csv = tmp_path / "my path & more.csv"
    csv.write_text("# a copy\n" + Path(reference.EXAMPLE_WAYPOINTS_FILE).read_text())
    fmu = tmp_path / "UAVARMReference.fmu"
    fmu.write_bytes(_with_string_starts(native_fmu.read_bytes(), {"waypoints.file": str(csv)}))
    nat = open_fmu(fmu)
    slave = InProcess(RefSlave, resources=FMU_SRC)
    try:
        nat.initialize({"scenario": 6})
        slave.initialize({"scenario": 6, "waypoints.file": str(csv)})
        assert nat.fmu.getString([nat.vr["waypoints.file"]]) == [f"uavarm_ssp/{csv.name}".encode()]
        for k in range(300):
            step_both(nat, slave, k * 0.05, 0.05)
        nat.fmu.reset()  # the start values again: this one too
        assert nat.fmu.getString([nat.vr["waypoints.file"]]) == [f"uavarm_ssp/{csv.name}".encode()]
        nat.initialize({"scenario": 6})
        fresh = InProcess(RefSlave, resources=FMU_SRC)
        fresh.initialize({"scenario": 6, "waypoints.file": str(csv)})
        step_both(nat, fresh, 0.0, 7.5)
    finally:
        nat.close()


_ASAN_SCRIPT = r'''
import math, sys, zipfile, tempfile, struct
from pathlib import Path
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi1 import FMICallException

fmu, folder = sys.argv[1], Path(sys.argv[2])
md = read_model_description(fmu)
unzip = tempfile.mkdtemp()
zipfile.ZipFile(fmu).extractall(unzip)
vr = {v.name: v.valueReference for v in md.modelVariables}
outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
runs = refused = 0
cases = [{"scenario": s} for s in range(6)] + [{"scenario": 6, "waypoints.file": str(p)} for p in sorted(folder.iterdir())]
cases += [{"scenario": 6, "waypoints.file": "uavarm_core/data/waypoints_example.csv"}, {"scenario": 6},
          {"scenario": 6, "waypoints.file": "no/such.csv"}, {"scenario": 11}, {"step.T": -1.0},
          {"scenario": 5, "tower.hold": 0.0, "force.magnitude": 1.0}]
for values in cases:
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="a")
    f.instantiate(loggingOn=True)
    f.setupExperiment(startTime=0.0)
    for k, v in values.items():
        if isinstance(v, str): f.setString([vr[k]], [v])
        elif isinstance(v, int): f.setInteger([vr[k]], [v])
        else: f.setReal([vr[k]], [v])
    try:
        f.getReal(outs)  # the outputs before initialization (built for the purpose)
    except FMICallException:
        pass
    f.enterInitializationMode()
    try:
        f.exitInitializationMode()
    except FMICallException:
        refused += 1
        try:
            f.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
        except FMICallException:
            pass
        f.freeInstance()
        continue
    for k in range(200):
        f.doStep(currentCommunicationPoint=k * 0.1, communicationStepSize=0.1)
        f.getReal(outs)
    s = f.getFMUstate()
    blob = f.serializeFMUstate(s)
    r = f.deSerializeFMUstate(blob)
    f.setFMUstate(r)
    f.freeFMUstate(s)
    f.freeFMUstate(r)
    f.reset()
    f.freeInstance()
    runs += 1
print("RESULT", runs, refused)
'''


def test_the_native_reference_runs_clean_under_the_sanitizers(native_fmu, tmp_path):
    import subprocess

    from uavarm.build.platforms import NativeCompileError, sanitizer_environment, sanitizer_fmu

    try:
        asan = sanitizer_fmu(native_fmu, tmp_path / "asan" / "UAVARMReference.fmu")
        env = sanitizer_environment()
    except NativeCompileError as exc:
        pytest.skip(f"no sanitizer build: {exc}")
    # the waypoint files: the corpus of the parser's tests (good and bad ones)
    from test_waypoints_native import corpus, write_corpus

    files = tmp_path / "files"
    files.mkdir()
    write_corpus(files, [c for c in corpus() if len(c[1]) < 200000])
    res = subprocess.run([sys.executable, "-c", _ASAN_SCRIPT, str(asan), str(files)], capture_output=True,
                         text=True, env=env, timeout=900)
    assert res.returncode == 0, res.stderr[-4000:]
    assert "AddressSanitizer" not in res.stderr and "runtime error" not in res.stderr, res.stderr[-4000:]
    runs, refused = map(int, res.stdout.rsplit("RESULT", 1)[1].split())
    assert runs >= 25 and refused >= 60, (runs, refused)


def test_a_restored_state_keeps_the_waypoints_it_read(native_fmu, tmp_path):
    # Same parameters: the path is kept, as the slave keeps its generator (the file is gone).
    csv = tmp_path / "w.csv"
    csv.write_bytes(Path(reference.EXAMPLE_WAYPOINTS_FILE).read_bytes())
    values = {"scenario": 6, "waypoints.file": str(csv)}
    nat, slave = pair(native_fmu, values)
    try:
        for k in range(40):
            step_both(nat, slave, k * 0.25, 0.25)
        state = nat.fmu.getFMUstate()
        csv.unlink()
        for k in range(40, 50):
            step_both(nat, slave, k * 0.25, 0.25)
        nat.fmu.setFMUstate(state)
        assert not [m for s, m in nat.messages if s >= 3]
        nat.fmu.doStep(currentCommunicationPoint=10.0, communicationStepSize=0.25)
        fresh = InProcess(RefSlave, resources=FMU_SRC)
        csv.write_bytes(Path(reference.EXAMPLE_WAYPOINTS_FILE).read_bytes())
        fresh.initialize(values)
        fresh.slave.do_step(0.0, 10.25)
        assert bits(nat.get(REF_OUTPUTS)) == bits(fresh.get(REF_OUTPUTS))
        nat.fmu.freeFMUstate(state)
    finally:
        nat.close()
