"""The FMUs of a URDF arm (``uavarm build --arm``, docs/arms.md).

* ``paper_arm.urdf``, the kit's default arm written as a URDF, gives the default FMUs' results
  bit for bit: the plant and the controller run the same arithmetic on the same numbers.
* The plant FMU of a 4-joint arm, integrated for 1 s under excitation, agrees with an RK4
  integration of Pinocchio's ``aba`` on the model Pinocchio reads from the same URDF.
* Bad URDFs give one clear line from ``uavarm build``.
"""
from __future__ import annotations

import dataclasses
import math
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uavarm.core import params as P
from uavarm.core import plant as PL
from uavarm.core.urdf import example, load_arm

from fmu_helpers import external_tool  # noqa: E402

pin = pytest.importorskip("pinocchio")


def _bits(values):
    return [float(v).hex() for v in values]


# ---------------------------------------------------------------------------------------------
# paper_arm.urdf is the default arm
# ---------------------------------------------------------------------------------------------

def test_the_plant_of_paper_arm_urdf_steps_as_the_default_plant_bit_for_bit():
    arm = load_arm(example("paper_arm"))
    default = PL.PlantModel(P.PlantParams())
    urdf = PL.PlantModel(P.model_classes(arm).PlantParams())
    assert urdf.output_names == default.output_names
    assert _bits(urdf.constants.vector(9.81)) == _bits(default.constants.vector(9.81))
    rng = np.random.default_rng(17)
    for k in range(300):
        u = [14.0 + rng.normal(), *rng.normal(0.0, 0.05, 3), *rng.normal(0.0, 0.2, 2)]
        wind = list(rng.normal(0.0, 2.0, 3))
        for m in (default, urdf):
            m.step(1e-3, u, wind)
        assert _bits(urdf.output_vector()) == _bits(default.output_vector())


def test_a_urdf_arms_parameters_are_per_joint_and_name_the_urdf_joints():
    arm = load_arm(example("arm3"))
    names = [i.name for i in P.iter_params(P.model_classes(arm).PlantParams())]
    for k in (1, 2, 3):
        assert f"arm.friction.q{k}" in names and f"arm.tau_max.q{k}" in names
        assert f"init.q{k}" in names and f"init.dq{k}" in names
    assert not any(n.startswith(("arm.l1", "arm.d0")) for n in names)
    from uavarm.core.fmi_support import plant_spec

    spec = {v.name: v for v in plant_spec(arm).variables}
    for k, joint in enumerate(arm.joints, 1):
        assert f"({joint.name})" in spec[f"q{k}"].description
        assert f"({joint.name})" in spec[f"u.tau_q{k}"].description
        assert spec[f"arm.tau_max.q{k}"].start == joint.effort


def test_a_joint_beyond_its_urdf_limit_ends_the_step_with_an_error_naming_it():
    arm = load_arm(example("arm3"))
    p = P.model_classes(arm).PlantParams()
    j = arm.joints[2]
    p.init.q3 = j.upper - 1e-3
    p.init.dq3 = 2.0
    m = PL.PlantModel(p)
    u = [m.chain.total_mass * 9.81, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(PL.PlantError, match=rf"angle of joint 3 \({j.name}\) .* leaves its limits "
                                            rf"\[{j.lower:g}, {j.upper:g}\] rad"):
        for _ in range(100):
            m.step(1e-3, u)


# ---------------------------------------------------------------------------------------------
# The plant of a URDF arm against Pinocchio
# ---------------------------------------------------------------------------------------------

def _pinocchio_rk4(path, x0, tau_of, h, steps):
    # tau_of(k): the generalised force over step k.
    """RK4 of Pinocchio's aba with the free flyer at the root link (B: the root's inertial is at
    its origin in the examples); state as the plant's: p, quat (w, x, y, z), q, v_B, omega_B, dq."""
    model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    data = model.createData()
    n = model.nv - 6
    cont = [model.joints[i].nq == 2 for i in range(2, model.njoints)]

    def config(x):
        qw, qx, qy, qz = x[3:7]
        cfg = list(x[0:3]) + [qx, qy, qz, qw]
        for k in range(n):
            cfg += [math.cos(x[7 + k]), math.sin(x[7 + k])] if cont[k] else [x[7 + k]]
        return np.array(cfg)

    def deriv(x, tau):
        xi = np.array(x[7 + n:])
        a = pin.aba(model, data, config(x), xi, tau)
        R = pin.Quaternion(x[3], x[4], x[5], x[6]).toRotationMatrix()
        v, w = xi[0:3], xi[3:6]
        qw, qx, qy, qz = x[3:7]
        dquat = [-0.5 * (qx * w[0] + qy * w[1] + qz * w[2]), 0.5 * (qw * w[0] + qy * w[2] - qz * w[1]),
                 0.5 * (qw * w[1] + qz * w[0] - qx * w[2]), 0.5 * (qw * w[2] + qx * w[1] - qy * w[0])]
        return np.concatenate([R @ v, dquat, xi[6:], a])

    x = np.array(x0, dtype=float)
    for k in range(steps):
        tau = tau_of(k)  # held over the step, as the plant holds its inputs
        k1 = deriv(x, tau)
        k2 = deriv(x + 0.5 * h * k1, tau)
        k3 = deriv(x + 0.5 * h * k2, tau)
        k4 = deriv(x + h * k3, tau)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[3:7] /= np.linalg.norm(x[3:7])
    return x


@pytest.mark.long  # arm4's kernels traced and compiled (15 s); the FMU of arm3 is held against aba in the default run
def test_the_plant_of_a_four_joint_urdf_arm_integrates_as_pinocchios_aba_for_one_second():
    path = example("arm4")
    arm = load_arm(path)
    # Unactuated, the arm whips faster than its 8 rad/s servos and beyond its limits: the
    # envelope opened up (the dynamics do not read it).
    arm = dataclasses.replace(arm, joints=tuple(dataclasses.replace(j, velocity=500.0, lower=-math.inf, upper=math.inf)
                                                for j in arm.joints))
    n = arm.n
    p = P.model_classes(arm).PlantParams()
    for k in ("x", "y", "z"):  # Pinocchio's aba has no drag and no friction
        setattr(p.drag.lin, k, 0.0)
        setattr(p.drag.rot, k, 0.0)
    for k in range(1, n + 1):
        setattr(p.arm.friction, f"q{k}", 0.0)
    p.init.q2, p.init.q4, p.init.dq1 = 0.3, -0.2, 0.5
    m = PL.PlantModel(p)
    weight = m.chain.total_mass * p.g
    h, steps = 1e-3, 1000

    def u_of(t):  # thrust, body torques and joint torques within every limit (rates too), held over a step
        return [weight * (1.0 + 0.05 * math.sin(7 * t)), 0.004 * math.sin(5 * t), -0.003 * math.cos(3 * t),
                0.002 * math.sin(2 * t)] + [2e-3 * math.sin((k + 2) * t) for k in range(n)]

    x0 = list(m.x)
    for k in range(steps):
        m.step(h, u_of(k * h))
    # The same generalised forces: the rotors' wrench (ideal motors, within f_max) and the joints'.
    def tau_of(k):
        u = u_of(k * h)
        return np.array([0.0, 0.0, u[0], u[1], u[2], u[3], *u[4:]])

    x_pin = _pinocchio_rk4(path, x0, tau_of, h, steps)
    err = np.abs(np.array(m.x) - x_pin)
    assert np.max(np.abs(np.array(m.x[7:7 + n]) - x0[7:7 + n])) > 0.02  # the arm moved
    assert err[0:3].max() < 1e-9 and err[7:].max() < 1e-8, err


# ---------------------------------------------------------------------------------------------
# uavarm build --arm: what a bad URDF says
# ---------------------------------------------------------------------------------------------

BAD = {
    "prismatic": ('<robot name="r"><link name="b"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" '
                  'izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link><link name="l"><inertial><mass value="0.1"/>'
                  '<inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial></link>'
                  '<joint name="slide" type="prismatic"><parent link="b"/><child link="l"/><axis xyz="0 0 1"/>'
                  '<limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>', "joint 'slide' is prismatic"),
    "malformed": ('<robot name="r"><link name="b"></robot>', "malformed XML at line 1"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_uavarm_build_refuses_a_bad_urdf_in_one_line_naming_the_file(case, tmp_path):
    text, what = BAD[case]
    path = tmp_path / f"{case}.urdf"
    path.write_text(text)
    # --dist after the command, as the issue writes it (before it works as for every command)
    r = subprocess.run([sys.executable, "-m", "uavarm.cosim", "build", "--arm", str(path), "--dist", str(tmp_path / "dist")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uavarm build: ") and str(path) in lines[0] and what in lines[0], r.stderr
    assert not (tmp_path / "dist").exists()


# ---------------------------------------------------------------------------------------------
# The native FMUs of a URDF arm in the kit's master (linux64 only: fast C compiles)
# ---------------------------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ROOT.parent / "shared" / "tools"
ARM_MODELS = ("UAVARMPlant", "UAVARMController")
# The FMUs of the loop with sensing that depend on the arm (one encoder per joint), built for arm3.
SENSING_MODELS = ("UAVARMSensors", "UAVARMEstimator")


@pytest.fixture(scope="module")
def native_arms(tmp_path_factory, dist):
    """``{name: (arm, folder)}``: for ``paper_arm`` and ``arm3``, the native FMI 2 plant and
    controller for linux64 (``build_native``, as ``uavarm build --arm`` builds them, one
    platform), and for arm3 the sensors and the estimator too, beside the session's default
    native Reference FMU (the reference does not depend on the arm). The builds run two at a
    time: one traces its kernels while another's compiler runs."""
    import shutil
    from concurrent.futures import ThreadPoolExecutor

    from uavarm.build.build import build_native
    from uavarm.build.platforms import compiler_of, platform

    if compiler_of(platform("linux64")) is None:  # pragma: no cover - every CI machine has cc
        pytest.skip("no C compiler for the native FMUs")
    reference = dist / "native" / "UAVARMReference.fmu"
    if not reference.is_file():
        pytest.skip("no native FMUs in the session's build (uavarm build warned why)")
    out = {}
    for name in ("paper_arm", "arm3"):
        out[name] = (load_arm(example(name)), tmp_path_factory.mktemp(f"native_{name}"))
        shutil.copy(reference, out[name][1] / reference.name)
    with ThreadPoolExecutor(max_workers=2) as pool:
        jobs = [pool.submit(build_native, model, folder, platforms=["linux64"], arm=arm)
                for name, (arm, folder) in out.items()
                for model in ARM_MODELS + (SENSING_MODELS if name == "arm3" else ())]
        for job in jobs:
            job.result()
    return out


@pytest.fixture(scope="module")
def paper_arm_native(native_arms):
    return native_arms["paper_arm"]


@pytest.fixture(scope="module")
def arm3_native(native_arms):
    return native_arms["arm3"]


def _master_run(folder, scenario, t_end, overrides=None):
    from uavarm.cosim.master import Master
    from uavarm.cosim.scenarios import scenario_run

    result = Master(scenario_run(scenario, folder, t_end=t_end, overrides=overrides).config).run()
    assert result.error is None, result.error
    return result.data


def _column_bits(a) -> bytes:
    return np.ascontiguousarray(a).view(np.uint8).tobytes()


def test_the_native_fmus_of_paper_arm_urdf_close_the_tower_loop_as_the_default_ones_bit_for_bit(
        paper_arm_native, dist):
    _, folder = paper_arm_native
    urdf = _master_run(folder, "tower", 1.0)
    default = _master_run(dist / "native", "tower", 1.0)
    assert urdf.dtype.names == default.dtype.names
    assert len(urdf) == len(default) > 500
    assert float(np.ptp(default["plant.ee.p.x"])) + float(np.ptp(default["plant.q1"])) > 0.0  # it moved
    for column in default.dtype.names:
        assert _column_bits(urdf[column]) == _column_bits(default[column]), f"tower: {column} differs"


def test_the_native_fmus_of_arm3_pass_fmpys_validation(arm3_native):
    from fmpy.validation import validate_fmu

    _, folder = arm3_native
    problems = {model: validate_fmu(str(folder / f"{model}.fmu")) for model in ARM_MODELS}
    assert problems == {model: [] for model in ARM_MODELS}


def test_the_native_fmus_of_arm3_name_the_urdf_joints_in_their_variables(arm3_native):
    from fmpy import read_model_description

    arm, folder = arm3_native
    plant = {v.name: v for v in read_model_description(str(folder / "UAVARMPlant.fmu")).modelVariables}
    ctrl = {v.name: v for v in read_model_description(str(folder / "UAVARMController.fmu")).modelVariables}
    assert arm.n == 3
    for k, joint in enumerate(arm.joints, 1):
        for name in (f"q{k}", f"dq{k}", f"u.tau_q{k}", f"init.q{k}"):
            assert name in plant, name
            assert joint.name in (plant[name].description or ""), (name, plant[name].description)
        for name in (f"q{k}", f"dq{k}", f"u.tau_q{k}"):
            assert name in ctrl, name
            assert joint.name in (ctrl[name].description or ""), (name, ctrl[name].description)
    assert "q4" not in plant and "u.tau_q4" not in ctrl


def test_the_native_fmus_of_arm3_hover_in_the_master_with_the_ee_on_the_reference(arm3_native):
    arm, folder = arm3_native
    data = _master_run(folder, "hover", 0.5)
    assert data["time"][-1] == pytest.approx(0.5)
    ee = np.column_stack([data[f"plant.ee.p.{k}"] for k in "xyz"])
    ref = np.column_stack([data[f"reference.ref.p.{k}"] for k in "xyz"])
    err = np.linalg.norm(ee - ref, axis=1)
    print(f"arm3 hover, native FMUs: EE position error at most {err.max():.2e} m over 0.5 s")
    assert err.max() < 1e-3, err.max()
    for k, joint in enumerate(arm.joints, 1):
        q = data[f"plant.q{k}"]
        assert np.all(np.isfinite(q)) and q.min() >= joint.lower and q.max() <= joint.upper, joint.name


def test_the_native_fmus_of_arm3_fly_circle_on_the_estimate_with_lab_sensing(arm3_native):
    """The loop of five FMUs for a URDF arm: its encoders and joint filters have the arm's three
    joints, and the coordinated law tracks on the estimate (0.71 mm RMSE over the whole 5-20 s
    window with `uavarm run circle --sensors lab`)."""
    from uavarm.cosim.master import Master
    from uavarm.cosim.metrics import ee_metrics, estimate_metrics
    from uavarm.cosim.scenarios import scenario_run

    arm, folder = arm3_native
    sr = scenario_run("circle", folder, sensors="lab", t_end=8.0)
    result = Master(sr.config).run()
    assert result.error is None, result.error
    data, window = result.data, (5.0, 8.0)
    m = ee_metrics(data, window)
    assert m["pos_rmse"] < 2e-3 and m["pos_max"] < 5e-3, m
    assert estimate_metrics(data, window)["p_rmse"] < 1e-3
    for k, joint in enumerate(arm.joints, 1):
        err = data[f"estimator.q{k}"] - data[f"plant.q{k}"]
        assert 0.0 < np.max(np.abs(err)) < 5e-3, joint.name  # a 4096-count encoder's step is 1.5 mrad


_tool = external_tool  # fmu_helpers: $ENV, else the prebuilt tool beside the repository


def test_fmusim_runs_the_native_plant_of_arm3(arm3_native, tmp_path):
    fmusim = _tool("FMUSIM", TOOLS / "fmusim" / "fmusim")
    arm, folder = arm3_native
    fmu = folder / "UAVARMPlant.fmu"
    out = tmp_path / "out.csv"
    r = subprocess.run([str(fmusim), "simulate", "--interface-type", "cs", "--stop-time", "0.1",
                        "--output-interval", "0.001", "--output-file", str(out), str(fmu)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    data = np.genfromtxt(out, delimiter=",", names=True, deletechars="")
    assert data["time"][-1] == pytest.approx(0.1)
    for k in range(1, arm.n + 1):
        assert np.all(np.isfinite(data[f"q{k}"]))


# ---------------------------------------------------------------------------------------------
# Scenarios a URDF arm cannot reach are refused, naming the limit
# ---------------------------------------------------------------------------------------------

def _tight_arm3(tmp_path):
    """arm3 with its roll joint narrowed to +-0.3 rad: the wrist scenario rolls the EE 30 deg."""
    text = example("arm3").read_text()
    old = '<limit lower="-1.5708" upper="1.5708" effort="4.0"'
    assert old in text
    path = tmp_path / "arm3_tight.urdf"
    path.write_text(text.replace(old, '<limit lower="-0.3" upper="0.3" effort="4.0"'))
    return path


def test_the_example_arms_reach_every_scenarios_attitudes():
    from uavarm.cosim.scenarios import check_reachable, reference_attitudes

    arms = [load_arm(example(name)) for name in ("paper_arm", "arm3", "arm4")]
    for scenario in ("hover", "step", "circle", "helix", "wrist", "tower"):
        times, euler = reference_attitudes(scenario)
        for arm in arms:
            check_reachable(arm, scenario, euler, times)  # raises if not


def test_a_wrist_roll_beyond_a_urdf_limit_is_refused_naming_the_scenario_and_the_limit(tmp_path):
    from uavarm.cosim.scenarios import ScenarioError, check_reachable, reference_attitudes

    arm = load_arm(_tight_arm3(tmp_path))
    times, euler = reference_attitudes("tower")
    check_reachable(arm, "tower", euler, times)  # the tower tilts the tool in pitch only
    times, euler = reference_attitudes("wrist")
    with pytest.raises(ScenarioError, match=r"scenario 'wrist': the EE attitude phi = 30\.0 deg, theta = 0\.0 deg, "
                                            r"psi = 0\.0 deg at t = \S+ s is out of reach .*"
                                            r"joint 1 \(roll\) limit \[-0\.3, 0\.3\] rad binds \(it needs q1 = 0\.524 rad\)"):
        check_reachable(arm, "wrist", euler, times)
    # A narrower roll amplitude (--set reference.wrist.roll=...) is within reach.
    times, euler = reference_attitudes("wrist", {"wrist.roll": 0.25})
    check_reachable(arm, "wrist", euler, times)


def test_scenario_run_refuses_a_wrist_the_plants_arm_cannot_reach(arm3_native, tmp_path):
    """The plant FMU's arm (its resources/arm.json) is what scenario_run checks: arm3's native
    FMUs with the tight arm written into the plant's arm.json."""
    import shutil
    import zipfile

    from uavarm.core.fmi_support import ARM_RESOURCE
    from uavarm.cosim.scenarios import ScenarioError, scenario_run

    _, folder = arm3_native
    tight = load_arm(_tight_arm3(tmp_path))
    out = tmp_path / "tight"
    out.mkdir()
    for f in folder.glob("*.fmu"):
        if f.name != "UAVARMPlant.fmu":
            shutil.copy(f, out / f.name)
    with zipfile.ZipFile(folder / "UAVARMPlant.fmu") as src, \
            zipfile.ZipFile(out / "UAVARMPlant.fmu", "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == f"resources/{ARM_RESOURCE}":
                data = tight.to_json().encode("utf-8")
            dst.writestr(item, data)
    with pytest.raises(ScenarioError, match=r"scenario 'wrist'.*joint 1 \(roll\) limit \[-0\.3, 0\.3\] rad binds"):
        scenario_run("wrist", out)
    scenario_run("tower", out)  # within reach: configured
    scenario_run("wrist", folder)  # arm3 as shipped reaches the wrist


# ---------------------------------------------------------------------------------------------
# uavarm build --arm, then uavarm run: the whole build and whole scenarios (long profile)
# ---------------------------------------------------------------------------------------------

TRACKING = {"circle": 0.5e-3, "wrist": 3e-3}  # [m] EE position RMSE in the measurement window
# Open (docs/controller.md, "Arms other than the roll-tilt wrist"; tests/test_arm_law.py has it open
# on the core too): only the RMSE bound is waived, the limits and native = pythonfmu still hold.
OPEN_TRACKING: dict = {}  # (arm, scenario): why (none open: arm4's wrist tracks to 2.7 mm since 3fe1e89)


def _uavarm(*args, timeout=3600):
    r = subprocess.run([sys.executable, "-m", "uavarm.cosim", *map(str, args)], capture_output=True, text=True,
                       cwd=ROOT, timeout=timeout)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


@pytest.fixture(scope="module")
def cli_build(tmp_path_factory):
    """``uavarm --dist DIR build --arm ARM.urdf`` of an example arm, once per arm: the whole build
    (pythonfmu, native, FMI 3, the SSPs). ``cli_build(name)`` gives DIR."""
    built = {}

    def get(name):
        if name not in built:
            dist = tmp_path_factory.mktemp(f"cli_{name}") / "dist"
            out = _uavarm("--dist", dist, "build", "--arm", example(name))
            for f in ("UAVARMPlant.fmu", "UAVARMController.fmu", "UAVARMReference.fmu", "UAVARM.ssp",
                      "native/UAVARMPlant.fmu", "native/UAVARMController.fmu", "native/UAVARM.ssp",
                      "fmi3/UAVARMPlant.fmu", "fmi3/UAVARMController.fmu"):
                assert (dist / f).is_file(), (f, out)
            built[name] = dist
        return built[name]

    return get


@pytest.mark.long
@pytest.mark.parametrize("name, scenario", [("arm3", "circle"), ("arm3", "wrist"), ("arm4", "circle"),
                                            ("arm4", "wrist")])
def test_uavarm_run_of_a_urdf_arm_tracks_within_the_joint_limits_native_as_pythonfmu(cli_build, name, scenario,
                                                                                      tmp_path):
    """The arm's requirements: circle <= 0.5 mm and wrist <= 3 mm EE position RMSE in the measurement window,
    the joints within their URDF limits throughout; the native FMUs give the pythonfmu ones'
    results bit for bit."""
    from uavarm.core.reference import get_scenario
    from uavarm.cosim.scenarios import measurement_window

    arm = load_arm(example(name))
    dist = cli_build(name)
    results = {}
    for kind, extra in (("pythonfmu", []), ("native", ["--fmus", "native"])):
        _uavarm("--dist", dist, "run", scenario, "--no-plots", *extra, "--out", tmp_path / kind)
        results[kind] = tmp_path / kind / f"{scenario}_coordinated" / "results.csv"
    data = np.genfromtxt(results["pythonfmu"], delimiter=",", names=True, deletechars="")
    t = data["time"]
    assert t[-1] == pytest.approx(get_scenario(scenario).t_end)
    w0, w1 = measurement_window(scenario, float(t[-1]))
    mask = (t >= w0 - 1e-9) & (t <= w1 + 1e-9)
    ee = np.column_stack([data[f"plant.ee.p.{k}"] for k in "xyz"])
    ref = np.column_stack([data[f"reference.ref.p.{k}"] for k in "xyz"])
    rmse = float(np.sqrt(np.mean(np.sum((ee - ref)[mask] ** 2, axis=1))))
    print(f"{name} {scenario}: EE position RMSE {rmse * 1e3:.3f} mm over [{w0:g}, {w1:g}] s")
    assert results["native"].read_bytes() == results["pythonfmu"].read_bytes(), f"{name}/{scenario}"
    for k, joint in enumerate(arm.joints, 1):
        q = data[f"plant.q{k}"]
        assert joint.lower <= q.min() and q.max() <= joint.upper, (name, scenario, joint.name, q.min(), q.max())
    if (name, scenario) in OPEN_TRACKING:
        assert rmse > TRACKING[scenario], f"{name}/{scenario} now tracks within the bound: close it in OPEN_TRACKING"
        pytest.xfail(f"{OPEN_TRACKING[name, scenario]} ({rmse * 1e3:.2f} mm)")
    assert rmse <= TRACKING[scenario], (name, scenario, rmse)


def test_the_native_plant_fmu_of_arm3_integrates_as_pinocchios_aba_for_one_second(arm3_native):
    """The issue's check on the FMU itself: the native plant FMU built from arm3.urdf, stepped
    for 1 s at 1 ms under thrust, body and joint torques, against an RK4 of Pinocchio's aba on
    the model Pinocchio reads from the same URDF (no drag, no friction, ideal motors)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    arm, folder = arm3_native
    path = folder / "UAVARMPlant.fmu"
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    n = arm.n
    start = {f"drag.{g}.{k}": 0.0 for g in ("lin", "rot") for k in "xyz"}
    start.update({f"arm.friction.q{k}": 0.0 for k in range(1, n + 1)})
    start.update({"init.q2": 0.3, "init.q3": -0.2, "init.dq1": 0.5})
    unzip = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="arm3")
    fmu.instantiate()
    fmu.setReal([vr[k] for k in start], list(start.values()))
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    states = [f"p.{k}" for k in "xyz"] + [f"quat.{k}" for k in "wxyz"] + [f"q{k}" for k in range(1, n + 1)] \
        + [f"v.{k}" for k in "xyz"] + [f"omega.{k}" for k in "xyz"] + [f"dq{k}" for k in range(1, n + 1)]
    x0 = fmu.getReal([vr[s] for s in states])
    chain = arm.chain(1.5, (0.015, 0.015, 0.028), 0.0)
    weight = chain.total_mass * 9.81
    h, steps = 1e-3, 1000

    def u_of(k):
        t = k * h
        return [weight * (1.0 + 0.05 * math.sin(7 * t)), 0.02 * math.sin(5 * t), -0.015 * math.cos(3 * t),
                0.01 * math.sin(2 * t)] + [0.05 * math.sin((j + 2) * t) for j in range(n)]

    u_vr = [vr[k] for k in ("u.f", "u.tau_x", "u.tau_y", "u.tau_z")] + [vr[f"u.tau_q{k}"] for k in range(1, n + 1)]
    for k in range(steps):
        fmu.setReal(u_vr, u_of(k))
        fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)  # raises on an error status
    x_fmu = np.array(fmu.getReal([vr[s] for s in states]))
    fmu.terminate()
    fmu.freeInstance()
    shutil.rmtree(unzip, ignore_errors=True)

    def tau_of(k):
        u = u_of(k)
        return np.array([0.0, 0.0, u[0], u[1], u[2], u[3], *u[4:]])

    x_pin = _pinocchio_rk4(example("arm3"), x0, tau_of, h, steps)
    assert np.max(np.abs(x_fmu[7:7 + n] - np.array(x0[7:7 + n]))) > 0.05  # the arm moved
    err = np.abs(x_fmu - x_pin)
    print(f"arm3 native plant FMU vs Pinocchio aba, 1 s: position {err[0:3].max():.1e} m, "
          f"joints {err[7:7 + n].max():.1e} rad, rates {err[7 + n:].max():.1e}")
    assert err[0:3].max() < 1e-11 and err[7:].max() < 1e-10, err  # measured: 1e-14


def test_uavarm_build_writes_the_ssp_for_hover_when_the_arm_cannot_take_the_towers_tilt(capsys):
    from uavarm.cosim.cli import _ssp_scenario_for

    arm = load_arm(example("arm3"))
    assert _ssp_scenario_for(arm, "arm3.urdf") == {}
    stiff = dataclasses.replace(arm, joints=tuple(
        dataclasses.replace(j, lower=-0.02, upper=0.02) for j in arm.joints))
    assert _ssp_scenario_for(stiff, "stiff.urdf") == {"scenario": "hover"}
    out = capsys.readouterr().out
    assert out.startswith("stiff.urdf: the SSP flies hover: scenario 'tower'") and "binds" in out, out


def test_a_sweep_takes_a_urdf_arms_parameters_and_runs_its_fmus(arm3_native, tmp_path):
    """``uavarm sweep --dist`` of a URDF arm's FMUs: its per-joint parameters can be varied, the
    default arm's cannot, the core engine (the default arm) is refused, and a sample runs."""
    from uavarm.cosim.scenarios import fmu_arm
    from uavarm.cosim.sweep.study import Sample, Study, SweepError
    from uavarm.cosim.sweep.worker import evaluate_sample

    arm, folder = arm3_native
    assert fmu_arm(folder / "UAVARMPlant.fmu") == arm
    study = Study("hover", {"plant.arm.friction.q2": "uniform:0.005:0.02"}, samples=1, t_end=5.05,
                  out=str(tmp_path))
    study.validate(arm)
    with pytest.raises(SweepError, match=r"no parameter 'arm.l1'; plant has arm\.friction\.q1"):
        Study("hover", {"plant.arm.l1": "uniform:0.1:0.2"}, samples=1).validate(arm)
    with pytest.raises(SweepError, match="--engine core flies the kit's default arm"):
        Study("hover", {"plant.arm.friction.q2": "uniform:0.005:0.02"}, samples=1, engine="core").validate(arm)
    row = evaluate_sample(study, Sample(0, 1, {"plant.arm.friction.q2": 0.015}), dist=folder)
    assert row["status"] == "ok", row
    assert row["pos_rmse"] < 1e-3


def test_a_urdf_arms_parameter_trees_pickle_into_another_process():
    """The arm's parameter classes have the same names in every process that reads the arm (a
    sweep's workers): a tree pickled here loads there."""
    from uavarm.core.controller import controller_params_class

    arm = load_arm(example("arm3"))
    tree = controller_params_class(arm)()
    tree.posture.kp = 31.0
    code = ("import pickle, sys\nfrom uavarm.core.controller import controller_params_class\n"
            "from uavarm.core.urdf import example, load_arm\n"
            "controller_params_class(load_arm(example('arm3')))\n"
            "t = pickle.loads(sys.stdin.buffer.read())\nprint(type(t).__name__, t.posture.kp)")
    r = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(tree), capture_output=True, timeout=120)
    assert r.returncode == 0, r.stderr.decode()
    assert r.stdout.decode().split() == [type(tree).__name__, "31.0"]
