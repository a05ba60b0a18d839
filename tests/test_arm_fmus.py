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
import subprocess
import sys

import numpy as np
import pytest

from uavarm.core import params as P
from uavarm.core import plant as PL
from uavarm.core.urdf import example, load_arm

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
    r = subprocess.run([sys.executable, "-m", "uavarm.cosim", "--dist", str(tmp_path / "dist"), "build", "--arm", str(path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uavarm build: ") and str(path) in lines[0] and what in lines[0], r.stderr
    assert not (tmp_path / "dist").exists()
