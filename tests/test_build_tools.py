"""Tests of uavarm.build.modeldesc and uavarm.build.packaging on the toy slave (tests/data/toy_slave.py).

The toy is built once per module with pythonfmu, its modelDescription finalized and the
archive patched; the result is then checked the way an importer sees it: FMPy's validator,
the FMI 2.0 XML schema, FMPy's parsed model description, a simulation compared with the
closed-form solution, and FMU state save/restore/serialize.
"""
from __future__ import annotations

import json
import math
import shutil
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose


from uavarm.build.modeldesc import (  # noqa: E402
    BaseUnit,
    ModelDescriptionError,
    UnitError,
    VarMeta,
    finalize_model_description,
    parse_unit,
)
from uavarm.build.packaging import (  # noqa: E402
    PackagingError,
    build_slave_fmu,
    build_stamp,
    patch_fmu,
    read_model_description_text,
    source_build_id,
)

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

TOY = Path(__file__).resolve().parent / "data" / "toy_slave.py"

TOY_META = {
    "mass": VarMeta("kg", "cart mass", variability="tunable"),
    "x0": VarMeta("m", "initial cart position"),
    "n_sub": VarMeta("1", "Euler substeps per communication step"),
    "label": VarMeta("", "free-text label of the run"),
    "u.acc": VarMeta("m/s2", "commanded acceleration"),
    "u.vel": VarMeta("m/s", "cart velocity"),
    "y.force": VarMeta("N", "force needed for u.acc", depends_on=("u.acc",),
                       initial_depends_on=("mass", "u.acc")),
    "x": VarMeta("m", "cart position", depends_on=(), initial_depends_on=("x0",)),
    "mean.x": VarMeta("m", "mean of the positions at the communication points so far",
                      depends_on=(), initial_depends_on=("x0",)),
    "n_steps": VarMeta("1", "number of completed communication steps", depends_on=(),
                       initial_depends_on=()),
}
TOY_DEFAULTS = {"mass": 2.0, "x0": 0.5, "n_sub": 4, "label": "toy"}
DEFAULT_EXPERIMENT = {"start_time": 0.0, "stop_time": 1.0, "step_size": 0.01}


def _finalize(raw_xml: str, meta=TOY_META, **kwargs) -> str:
    kwargs.setdefault("description", "Toy cart for the build-tool tests")
    kwargs.setdefault("default_experiment", DEFAULT_EXPERIMENT)
    return finalize_model_description(raw_xml, meta, **kwargs)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The toy built by pythonfmu (raw) and the finalized, patched copy."""
    out = tmp_path_factory.mktemp("toy")
    path_before, modules_before = list(sys.path), set(sys.modules)
    raw_path = build_slave_fmu(TOY, [], out / "raw", {})
    interpreter = {"path_restored": sys.path == path_before,
                   "new_toy_modules": sorted(m for m in set(sys.modules) - modules_before if "toy" in m)}
    raw_xml = read_model_description_text(raw_path)
    final_path = out / "final" / raw_path.name
    final_path.parent.mkdir()
    shutil.copy2(raw_path, final_path)
    final_xml = _finalize(raw_xml, author="UAVARM tests", version="0.0.1", license="BSD-2-Clause")
    extra = {"requirements.txt": b"numpy\n", **build_stamp(source_build_id([TOY]), core_package="toy_core")}
    patch_fmu(final_path, final_xml, extra)
    return {"raw_path": raw_path, "raw_xml": raw_xml, "path": final_path, "xml": final_xml,
            "interpreter": interpreter}


def _open_slave(path: Path, tmp_path: Path, name: str = "toy", logger=None):
    md = read_model_description(str(path))
    unzip = tmp_path / f"unzip_{name}"
    with zipfile.ZipFile(path) as zf:
        zf.extractall(unzip)
    kwargs = {}
    if logger is not None:
        from fmu_helpers import logger_callbacks

        callbacks = logger_callbacks(logger)
        kwargs["callbacks"] = callbacks
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    # loggingOn: the pythonfmu wrapper forwards no message at all (not even errors) without it.
    fmu.instantiate(loggingOn=logger is not None, **kwargs)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vr


def _initialize(fmu, vr, u_acc=0.0, u_vel=0.0):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["u.acc"], vr["u.vel"]], [u_acc, u_vel])
    fmu.exitInitializationMode()


# ---------------------------------------------------------------------------------------------
# Building and packaging
# ---------------------------------------------------------------------------------------------

def test_build_leaves_interpreter_clean(built):
    # A cached toy_slave module would shadow the FMU's bundled copy when it is loaded later.
    assert built["interpreter"]["path_restored"]
    assert built["interpreter"]["new_toy_modules"] == []


def test_raw_pythonfmu_output_is_what_we_fix(built):
    # Documents why finalize exists: FMPy cannot even read pythonfmu's own XML, because a
    # parameter or an Integer output without variability defaults to "continuous".
    problems = validate_fmu(str(built["raw_path"]))
    assert problems and all('variability="continuous"' in p for p in problems), problems


def test_state_capabilities_enabled(built):
    cs = read_model_description(str(built["path"])).coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate


def test_patch_preserves_every_other_entry(built):
    with zipfile.ZipFile(built["raw_path"]) as raw, zipfile.ZipFile(built["path"]) as final:
        raw_names, final_names = set(raw.namelist()), set(final.namelist())
        added = final_names - raw_names
        assert raw_names <= final_names
        assert added == {"resources/requirements.txt", "resources/uavarm_build.json",
                         "resources/toy_core/_build_id.py"}
        for name in raw_names - {"modelDescription.xml"}:
            assert raw.read(name) == final.read(name), name
            assert raw.getinfo(name).date_time == final.getinfo(name).date_time, name
        assert final.read("resources/requirements.txt") == b"numpy\n"
        assert final.read("modelDescription.xml").decode("utf-8") == built["xml"]
        stamp = json.loads(final.read("resources/uavarm_build.json"))
        assert stamp["build_id"] == source_build_id([TOY])


def test_patch_refuses_foreign_model_description(built, tmp_path):
    fmu = tmp_path / "copy.fmu"
    shutil.copy2(built["path"], fmu)
    foreign = built["xml"].replace(read_model_description(str(fmu)).guid, "00000000-0000-0000-0000-000000000000")
    with pytest.raises(PackagingError, match="guid"):
        patch_fmu(fmu, foreign, {})
    with pytest.raises(PackagingError, match="already present"):
        patch_fmu(fmu, built["xml"], {"requirements.txt": b"scipy\n"})
    with pytest.raises(PackagingError, match="relative path"):
        patch_fmu(fmu, built["xml"], {"../evil.py": b""})
    # A failed patch leaves the archive untouched.
    assert zipfile.ZipFile(fmu).read("resources/requirements.txt") == b"numpy\n"


def test_build_rejects_bad_options(tmp_path):
    with pytest.raises(PackagingError, match="unknown FMU options"):
        build_slave_fmu(TOY, [], tmp_path, {"canGetAndSetFMUState": True})  # capital S: a typo
    with pytest.raises(PackagingError, match="must stay True"):
        build_slave_fmu(TOY, [], tmp_path, {"canSerializeFMUstate": False})
    assert not list(tmp_path.glob("*.fmu"))


def test_unique_slave_module_name_still_runs(built, tmp_path):
    fmu = tmp_path / built["path"].name
    shutil.copy2(built["path"], fmu)
    unique = f"toy_slave__{source_build_id([TOY])}"
    patch_fmu(fmu, built["xml"], {}, slave_module=unique)
    with zipfile.ZipFile(fmu) as zf:
        assert zf.read("resources/slavemodule.txt").decode() == unique
        assert f"resources/{unique}.py" in zf.namelist()
        assert "resources/toy_slave.py" not in zf.namelist()
    assert validate_fmu(str(fmu)) == []
    result = simulate_fmu(str(fmu), stop_time=0.1, output_interval=0.05, start_values={"x0": 3.0},
                          output=["x"])
    assert_allclose(result["x"], 3.0)


def test_source_build_id_tracks_content(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "a.py").write_text("A = 1\n")
    first = source_build_id([pkg])
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"junk")
    assert source_build_id([pkg]) == first
    (pkg / "a.py").write_text("A = 2\n")
    assert source_build_id([pkg]) != first


# ---------------------------------------------------------------------------------------------
# The finalized model description
# ---------------------------------------------------------------------------------------------

def test_validate_fmu_finds_nothing(built):
    assert validate_fmu(str(built["path"])) == []


def test_xml_schema(built):
    etree = pytest.importorskip("lxml.etree")
    xsd = Path(fmpy.__file__).parent / "schema" / "fmi2" / "fmi2ModelDescription.xsd"
    schema = etree.XMLSchema(file=str(xsd))
    doc = etree.fromstring(built["xml"].encode("utf-8"))
    assert schema.validate(doc), [str(e) for e in schema.error_log]


def test_keeps_identity_and_value_references(built):
    raw = ET.fromstring(built["raw_xml"])  # FMPy refuses to read the raw XML
    final = read_model_description(str(built["path"]))
    assert final.guid == raw.get("guid")
    assert final.coSimulation.modelIdentifier == raw.find("CoSimulation").get("modelIdentifier")
    assert [(v.name, v.valueReference) for v in final.modelVariables] == \
        [(sv.get("name"), int(sv.get("valueReference"))) for sv in raw.iter("ScalarVariable")]
    assert (final.description, final.author, final.version, final.license) == \
        ("Toy cart for the build-tool tests", "UAVARM tests", "0.0.1", "BSD-2-Clause")
    de = final.defaultExperiment
    assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, 1.0, 0.01)


def test_units_and_descriptions(built):
    md = read_model_description(str(built["path"]))
    for v in md.modelVariables:
        meta = TOY_META[v.name]
        assert v.description == meta.description
        assert v.unit == (None if meta.is_dimensionless else meta.unit), v.name
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert set(units) == {"kg", "m", "m/s", "m/s2", "N"}
    newton = units["N"]
    assert (newton.kg, newton.m, newton.s, newton.rad, newton.factor) == (1, 1, -2, 0, 1.0)
    acc = units["m/s2"]
    assert (acc.kg, acc.m, acc.s) == (0, 1, -2)


def test_causality_variability_initial(built):
    md = read_model_description(str(built["path"]))
    v = {x.name: x for x in md.modelVariables}
    assert (v["mass"].variability, v["mass"].initial) == ("tunable", "exact")
    assert (v["x0"].variability, v["n_sub"].variability) == ("fixed", "fixed")
    assert v["label"].variability == "fixed"  # pythonfmu wrote none
    assert (v["u.acc"].variability, v["u.vel"].variability) == ("continuous", "continuous")
    assert v["n_steps"].variability == "discrete"  # pythonfmu wrote an illegal continuous
    for name in ("y.force", "x", "mean.x", "n_steps"):
        assert v[name].initial == "calculated" and v[name].start is None, name
    for name, value in TOY_DEFAULTS.items():
        start = v[name].start
        assert (float(start) if isinstance(value, float) else int(start) if isinstance(value, int) else start) \
            == value, name


def test_dependencies(built):
    md = read_model_description(str(built["path"]))
    outputs = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    assert outputs == {"y.force": ["u.acc"], "x": [], "mean.x": [], "n_steps": []}
    initial = {u.variable.name: (None if u.dependencies is None else [d.name for d in u.dependencies])
               for u in md.initialUnknowns}
    assert initial == {"y.force": ["mass", "u.acc"], "x": ["x0"], "mean.x": ["x0"], "n_steps": []}
    # dependencies="" must be written, not left out: absent means "depends on all inputs".
    assert built["xml"].count('dependencies=""') == 4


def test_initial_dependencies_may_stay_undeclared(built):
    meta = dict(TOY_META, x=VarMeta("m", "cart position", depends_on=()))
    md_xml = _finalize(built["raw_xml"], meta)
    assert '<Unknown index="8" dependencies="" />' in md_xml  # Outputs
    assert '<Unknown index="8" />' in md_xml  # InitialUnknowns: depends on all knowns


def test_finalize_is_idempotent(built):
    assert _finalize(built["xml"], author="UAVARM tests", version="0.0.1", license="BSD-2-Clause") == built["xml"]


@pytest.mark.parametrize("change, error, match", [
    (lambda m: m.pop("x0"), ModelDescriptionError, r"without metadata: \['x0'\]"),
    (lambda m: m.update({"ghost": VarMeta("m", "not in the FMU")}), ModelDescriptionError, r"does not have: \['ghost'\]"),
    (lambda m: m.update(x=VarMeta("m", "cart position")), ModelDescriptionError, "output without depends_on"),
    (lambda m: m.update(x=VarMeta("m", "cart position", depends_on=("mass",))), ModelDescriptionError,
     "only inputs"),
    (lambda m: m.update(x=VarMeta("m", "cart position", depends_on=("u.vel", "u.vel"))), ModelDescriptionError,
     "twice"),
    (lambda m: m.update(x=VarMeta("m", "cart position", depends_on=(), initial_depends_on=("y.force",))),
     ModelDescriptionError, "initial='exact'"),
    (lambda m: m.update({"u.vel": VarMeta("m/s", "velocity", depends_on=())}), ModelDescriptionError,
     "are for outputs"),
    (lambda m: m.update(n_sub=VarMeta("s", "substeps")), ModelDescriptionError, "Real only"),
    (lambda m: m.update(mass=VarMeta("kg", "")), ModelDescriptionError, "empty description"),
    (lambda m: m.update(mass=VarMeta("slug", "cart mass")), UnitError, "unknown symbol 'slug'"),
    (lambda m: m.update(mass=VarMeta("kg", "cart mass", variability="continuous")), ModelDescriptionError,
     "fixed or tunable"),
    (lambda m: m.update(label=VarMeta("", "label", variability="tunable")), ModelDescriptionError,
     "String parameters are fixed"),
    (lambda m: m.update(n_steps=VarMeta("1", "steps", depends_on=(), variability="continuous")),
     ModelDescriptionError, "must be discrete"),
])
def test_finalize_rejects(built, change, error, match):
    meta = dict(TOY_META)
    change(meta)
    with pytest.raises(error, match=match):
        _finalize(built["raw_xml"], meta)


def test_finalize_rejects_bad_experiment(built):
    with pytest.raises(ModelDescriptionError, match="unknown keys"):
        _finalize(built["raw_xml"], default_experiment={"stopTime": 1.0})
    with pytest.raises(ModelDescriptionError, match="must exceed"):
        _finalize(built["raw_xml"], default_experiment={"start_time": 1.0, "stop_time": 1.0})


@pytest.mark.parametrize("unit, expected", [
    ("m", BaseUnit(m=1)),
    ("kg", BaseUnit(kg=1)),
    ("s", BaseUnit(s=1)),
    ("rad", BaseUnit(rad=1)),
    ("N", BaseUnit(kg=1, m=1, s=-2)),
    ("N.m", BaseUnit(kg=1, m=2, s=-2)),
    ("J", BaseUnit(kg=1, m=2, s=-2)),
    ("m/s", BaseUnit(m=1, s=-1)),
    ("m/s2", BaseUnit(m=1, s=-2)),
    ("rad/s", BaseUnit(rad=1, s=-1)),
    ("rad/s2", BaseUnit(rad=1, s=-2)),
    ("kg.m2", BaseUnit(kg=1, m=2)),
    ("N.s/m", BaseUnit(kg=1, s=-1)),
    ("N.m.s/rad", BaseUnit(kg=1, m=2, s=-1, rad=-1)),
    ("1/s", BaseUnit(s=-1)),
    ("kg/(m.s)", BaseUnit(kg=1, m=-1, s=-1)),
    ("m.s-2", BaseUnit(m=1, s=-2)),
])
def test_parse_unit(unit, expected):
    assert parse_unit(unit) == expected


def test_parse_unit_factors_and_errors():
    deg_s = parse_unit("deg/s")
    assert (deg_s.rad, deg_s.s) == (1, -1) and math.isclose(deg_s.factor, math.pi / 180)
    mm = parse_unit("mm")
    assert mm.m == 1 and math.isclose(mm.factor, 1e-3)
    for bad in ("kg/m.s", "m/s/s", "m^2", "(m", ""):
        with pytest.raises(UnitError):
            parse_unit(bad)


# ---------------------------------------------------------------------------------------------
# Running the finalized FMU
# ---------------------------------------------------------------------------------------------

def test_simulate_matches_closed_form(built):
    mass, x0, u_acc, u_vel = 3.0, 1.0, 0.7, -0.2
    signals = np.array([(0.0, u_acc, u_vel), (1.0, u_acc, u_vel)],
                       dtype=[("time", float), ("u.acc", float), ("u.vel", float)])
    result = simulate_fmu(str(built["path"]), start_values={"mass": mass, "x0": x0, "label": "run 1"},
                          input=signals, output=["y.force", "x", "mean.x", "n_steps"])
    t = result["time"]
    assert_allclose(t, np.linspace(0.0, 1.0, 101), atol=1e-12)  # the DefaultExperiment step
    # x at t0 equals the parameter x0, set after instantiation: initialization computed it.
    assert_allclose(result["x"], x0 + u_vel * t, rtol=0, atol=1e-12)
    assert_allclose(result["y.force"], mass * u_acc)
    assert_allclose(result["mean.x"], x0 + u_vel * t / 2, rtol=0, atol=1e-12)
    assert list(result["n_steps"]) == list(range(len(t)))


def _run(fmu, vr, k0, n, h=0.1):
    """Step ``n`` times from ``t = k0*h``; outputs after each step."""
    values = []
    for k in range(k0, k0 + n):
        fmu.doStep(k * h, h)
        values.append(fmu.getReal([vr["x"], vr["mean.x"]]) + fmu.getInteger([vr["n_steps"]]))
    return values


def test_state_get_set_serialize(built, tmp_path):
    fmu, vr = _open_slave(built["path"], tmp_path)
    try:
        _initialize(fmu, vr, u_vel=0.1 + 0.2)  # 0.30000000000000004: needs all 17 digits
        _run(fmu, vr, 0, 3)
        state = fmu.getFMUstate()
        blob = fmu.serializeFMUstate(state)
        reference = _run(fmu, vr, 3, 4)
        fmu.setFMUstate(state)
        assert _run(fmu, vr, 3, 4) == reference  # exact: every float restored bit for bit
        restored = fmu.deSerializeFMUstate(blob)
        fmu.setFMUstate(restored)
        assert _run(fmu, vr, 3, 4) == reference
        fmu.freeFMUstate(state)
        fmu.freeFMUstate(restored)
    finally:
        fmu.terminate()
        fmu.freeInstance()

    content = json.loads(blob)
    assert content["format"] == 1 and content["n_steps"] == 3 and len(content["history"]) == 4
    assert content["u"][1] == 0.1 + 0.2

    # A serialized state moves to a fresh instance (another process could do the same).
    other, vr2 = _open_slave(built["path"], tmp_path, name="other")
    try:
        _initialize(other, vr2)
        other.setFMUstate(other.deSerializeFMUstate(blob))
        assert _run(other, vr2, 3, 4) == reference
    finally:
        other.terminate()
        other.freeInstance()


def test_refused_step_is_discard_and_instance_survives(built, tmp_path):
    messages = []
    fmu, vr = _open_slave(built["path"], tmp_path, logger=lambda c, inst, status, cat, msg:
                          messages.append((status, cat, msg.decode())))
    try:
        fmu.setInteger([vr["n_sub"]], [0])
        _initialize(fmu, vr)
        with pytest.raises(FMICallException) as info:
            fmu.doStep(0.0, 0.1)
        assert info.value.status == 2  # fmi2Discard: do_step returned False
        assert messages == [(3, b"logStatusError", "n_sub=0: must be >= 1; step refused")]
        assert fmu.getReal([vr["x"]]) == [0.5]  # the state did not move
    finally:
        assert fmu.terminate() == 0
        fmu.freeInstance()


# ---------------------------------------------------------------------------------------------
# Bytecode shipped in an FMU
# ---------------------------------------------------------------------------------------------

def test_bytecode_resources_are_hash_checked_pycs_that_python_loads(tmp_path):
    import importlib.util
    import marshal

    from uavarm.build.packaging import bytecode_resources

    fmu = tmp_path / "toy.fmu"
    sources = {"resources/toy_slave.py": b"X = 6 * 7\n",
               "resources/pkg/mod.py": b"from __future__ import annotations\nY: int = 3\n"}
    with zipfile.ZipFile(fmu, "w") as zf:
        for name, data in sources.items():
            zf.writestr(name, data)
        zf.writestr("resources/data.csv", b"a,b\n")
    out = bytecode_resources(fmu, renames={"toy_slave.py": "toy_slave__id.py"},
                             extra_sources={"pkg/_build_id.py": b"BUILD_ID = 'id'\n"})
    tag = sys.implementation.cache_tag
    assert set(out) == {f"__pycache__/toy_slave__id.{tag}.pyc", f"pkg/__pycache__/mod.{tag}.pyc",
                        f"pkg/__pycache__/_build_id.{tag}.pyc"}
    pyc = out[f"pkg/__pycache__/mod.{tag}.pyc"]
    assert pyc[:4] == importlib.util.MAGIC_NUMBER and pyc[4:8] == (3).to_bytes(4, "little")
    assert pyc[8:16] == importlib.util.source_hash(sources["resources/pkg/mod.py"])
    ns = {}
    exec(marshal.loads(pyc[16:]), ns)
    assert ns["Y"] == 3
    # Python itself takes it: beside its source, the loader uses the pyc whatever the file times.
    (tmp_path / "u" / "pkg" / "__pycache__").mkdir(parents=True)
    (tmp_path / "u" / "pkg" / "mod.py").write_bytes(sources["resources/pkg/mod.py"])
    # (a probe: the header of the real pyc, the code of another source, to see which one runs)
    probe = pyc[:16] + marshal.dumps(compile("Y = 99\n", "mod.py", "exec"))
    (tmp_path / "u" / "pkg" / "__pycache__" / f"mod.{tag}.pyc").write_bytes(probe)
    loader = importlib.machinery.SourceFileLoader("mod_probe", str(tmp_path / "u" / "pkg" / "mod.py"))
    ns = {}
    exec(loader.get_code("mod_probe"), ns)
    assert ns["Y"] == 99
    # an edited source no longer matches its pyc: Python compiles the source instead
    (tmp_path / "u" / "pkg" / "mod.py").write_bytes(b"Y = 4\n")
    ns = {}
    exec(loader.get_code("mod_probe"), ns)
    assert ns["Y"] == 4


def test_bytecode_resources_name_a_source_that_does_not_compile(tmp_path):
    from uavarm.build.packaging import bytecode_resources

    fmu = tmp_path / "bad.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("resources/broken.py", b"def f(:\n")
    with pytest.raises(PackagingError, match="broken.py does not compile"):
        bytecode_resources(fmu)
