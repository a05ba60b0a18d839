"""The URDF reader (uavarm_core.urdf): the examples and random chains written out as URDF against
Pinocchio's own URDF loader, the default arm's URDF against chain.arm_chain bit for bit, and
the refusals of what the kit cannot read.

Pinocchio's free flyer sits at the root link's origin O with ``v = [v_O, omega]`` in root axes;
the kit's B is at the root's CoM ``c`` (Pinocchio's ``inertias[1].lever``), so
``v_pin = T xi`` with ``T = [[I, [c]x, 0], [0, I, 0], [0, 0, I]]``: ``M = T^T M_pin T``,
``C = T^T C_pin T``, ``G = T^T G_pin`` and ``dxi/dt = T^-1 aba(T xi, T^-T tau)``.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from uavarm.core import dynamics as dyn
from uavarm.core.arm import DEFAULT_FRICTION, DEFAULT_JOINT_RATE, DEFAULT_TAU_MAX, Arm
from uavarm.core.chain import arm_chain
from uavarm.core.fastdyn import FastDynamics
from uavarm.core.params import PlantParams
from uavarm.core.urdf import UrdfError, example, load_arm

G = 9.81
N_STATES = 4
TOL = dict(rtol=1e-10, atol=1e-10)
EXAMPLES = ("paper_arm", "arm3", "arm4")
# Seeds whose chains have n = 1, 2, .., 6 joints, with and without a body-fixed battery, a fixed
# spacer carrying the next joint and a tool link on a fixed joint.
RANDOM_SEEDS = (11, 38, 36, 25, 10, 2)


def _body_diag(arm: Arm):
    return [arm.body_inertia[0], arm.body_inertia[4], arm.body_inertia[8]]


def _chain(arm: Arm):
    return arm.chain(arm.body_mass, _body_diag(arm), 0.0)


# ---------------------------------------------------------------------------------------------
# Random chains written out as URDF

def _f(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(v))


def _inertial(rng, scale=1.0) -> str:
    m = rng.uniform(0.05, 0.3) * scale
    a, b, c = rng.uniform(0.02, 0.15, 3)
    I = m / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    Q = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    I = Q @ I @ Q.T
    rpy = rng.uniform(-math.pi, math.pi, 3) if rng.random() < 0.5 else np.zeros(3)
    return (f'<inertial><origin xyz="{_f(rng.uniform(-0.05, 0.05, 3))}" rpy="{_f(rpy)}"/>'
            f'<mass value="{_f(m)}"/><inertia ixx="{_f(I[0, 0])}" ixy="{_f(I[0, 1])}" ixz="{_f(I[0, 2])}" '
            f'iyy="{_f(I[1, 1])}" iyz="{_f(I[1, 2])}" izz="{_f(I[2, 2])}"/></inertial>')


def _origin(rng) -> str:
    rpy = rng.uniform(-math.pi, math.pi, 3) if rng.random() < 0.6 else np.zeros(3)
    return f'<origin xyz="{_f(rng.uniform(-0.12, 0.12, 3))}" rpy="{_f(rpy)}"/>'


def random_urdf(seed: int) -> str:
    """A random serial arm: n in 1..6, random axes (some aligned, some not unit), rpy,
    offsets and full inertias, a root CoM off the root origin, and links fixed to the body, between
    moving links and at the tool."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    links = [f'<link name="base">{_inertial(rng, 8.0)}</link>']
    joints = []
    parent = "base"
    if rng.random() < 0.7:  # a battery fixed to the body
        links.append(f'<link name="battery">{_inertial(rng)}</link>')
        joints.append(f'<joint name="battery_mount" type="fixed"><parent link="base"/><child link="battery"/>'
                      f'{_origin(rng)}</joint>')
    for i in range(n):
        if rng.random() < 0.3:  # a fixed link between two moving ones, carrying the next joint
            links.append(f'<link name="spacer{i}">{_inertial(rng) if rng.random() < 0.7 else ""}</link>')
            joints.append(f'<joint name="spacer{i}_mount" type="fixed"><parent link="{parent}"/>'
                          f'<child link="spacer{i}"/>{_origin(rng)}</joint>')
            parent = f"spacer{i}"
        k = rng.integers(4)
        axis = np.eye(3)[k] if k < 3 else rng.normal(0.0, 1.0, 3) * rng.uniform(0.5, 2.0)
        kind = "continuous" if rng.random() < 0.3 else "revolute"
        limit = '<limit lower="-2.0" upper="2.5" effort="3.0" velocity="10.0"/>' if kind == "revolute" else ""
        links.append(f'<link name="link{i}">{_inertial(rng)}</link>')
        joints.append(f'<joint name="j{i}" type="{kind}"><parent link="{parent}"/><child link="link{i}"/>'
                      f'{_origin(rng)}<axis xyz="{_f(axis)}"/>{limit}</joint>')
        parent = f"link{i}"
    if rng.random() < 0.7:
        links.append(f'<link name="tool">{_inertial(rng) if rng.random() < 0.5 else ""}</link>')
        joints.append(f'<joint name="tool_mount" type="fixed"><parent link="{parent}"/><child link="tool"/>'
                      f'{_origin(rng)}</joint>')
    return f'<?xml version="1.0"?>\n<robot name="random{seed}">\n' + "\n".join(links + joints) + "\n</robot>\n"


# ---------------------------------------------------------------------------------------------
# The kit against Pinocchio

class Case:
    def __init__(self, path):
        self.arm = load_arm(path)
        self.chain = _chain(self.arm)
        self.fast = FastDynamics(self.chain, G, backend="python")
        self.model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        n = self.chain.n
        assert self.model.nv == 6 + n
        c = np.array(self.model.inertias[1].lever)
        self.c = c
        self.T = np.eye(6 + n)
        self.T[:3, 3:6] = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        self.Tinv = np.linalg.inv(self.T)
        rng = np.random.default_rng(7)
        self.states = []
        for R in Rotation.random(N_STATES, random_state=8).as_matrix():
            self.states.append((rng.uniform(-2.0, 2.0, 3), R, rng.uniform(-math.pi, math.pi, n),
                                rng.normal(0.0, 1.0, 6 + n), rng.normal(0.0, 1.0, 6 + n)))

    def config(self, p, R, q):
        parts = [p - R @ self.c, Rotation.from_matrix(R).as_quat()]
        for k, j in enumerate(self.model.joints[2:]):
            parts.append([q[k]] if j.nq == 1 else [math.cos(q[k]), math.sin(q[k])])
        return np.concatenate(parts)


def _cases():
    return [pytest.param(("example", name), id=name) for name in EXAMPLES] + \
        [pytest.param(("random", s), id=f"random{s}") for s in RANDOM_SEEDS]


@pytest.fixture(scope="module", params=_cases())
def case(request, tmp_path_factory):
    kind, what = request.param
    if kind == "example":
        return Case(example(what))
    path = tmp_path_factory.mktemp("urdf") / f"random{what}.urdf"
    path.write_text(random_urdf(what))
    return Case(path)


def test_mass_matrix_vs_pinocchio(case):
    T = case.T
    for p, R, q, xi, tau in case.states:
        M_pin = pin.crba(case.model, case.data, case.config(p, R, q))
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        M = T.T @ M_pin @ T
        assert_allclose(dyn.mass_matrix(case.chain, q), M, **TOL)
        assert_allclose(case.fast.mass_matrix(q), M, **TOL)


def test_coriolis_and_gravity_vs_pinocchio(case):
    T = case.T
    for p, R, q, xi, tau in case.states:
        qp, v = case.config(p, R, q), T @ xi
        C = T.T @ pin.computeCoriolisMatrix(case.model, case.data, qp, v) @ T
        Gv = T.T @ pin.computeGeneralizedGravity(case.model, case.data, qp)
        h = T.T @ pin.nonLinearEffects(case.model, case.data, qp, v)
        assert_allclose(dyn.coriolis_matrix(case.chain, q, xi), C, **TOL)
        assert_allclose(dyn.gravity_vector(case.chain, R, q, G), Gv, **TOL)
        assert_allclose(case.fast.gravity(R.ravel(), q), Gv, **TOL)
        assert_allclose(dyn.nonlinear_effects(case.chain, R, q, xi, G), h, **TOL)
        assert_allclose(case.fast.nonlinear_effects(R.ravel(), q, xi), h, **TOL)


def test_forward_dynamics_vs_aba(case):
    T = case.T
    for p, R, q, xi, tau in case.states:
        a_pin = pin.aba(case.model, case.data, case.config(p, R, q), T @ xi, np.linalg.solve(T.T, tau))
        a = case.Tinv @ a_pin
        assert_allclose(dyn.forward_dynamics(case.chain, R, q, xi, tau, G), a, **TOL)
        assert_allclose(case.fast.accel(tuple(R.ravel()), list(q), list(xi), list(tau)), a, **TOL)


def test_tool_point_vs_pinocchio(case):
    tool_id = case.model.getFrameId(case.arm.tool_link)
    for p, R, q, xi, tau in case.states:
        pin.framesForwardKinematics(case.model, case.data, case.config(p, R, q))
        p_E, R_WE, _ = dyn.ee_pose(case.chain, p, R, q)
        assert_allclose(p_E, case.data.oMf[tool_id].translation, rtol=0, atol=1e-12)


def test_arm_round_trips_through_json(case):
    again = Arm.from_json(case.arm.to_json())
    assert again == case.arm
    assert all(np.array_equal(a.inertia, b.inertia) and np.array_equal(a.axis, b.axis)
               for a, b in zip(again.links, case.arm.links))


# ---------------------------------------------------------------------------------------------
# The examples

def test_paper_arm_is_the_default_arm_bit_for_bit():
    p = PlantParams()
    arm = load_arm(example("paper_arm"))
    mine = arm.chain(p.body.m, (p.body.I.xx, p.body.I.yy, p.body.I.zz), p.payload.m)
    ref = arm_chain(p)
    assert mine.body_mass == ref.body_mass and mine.payload_mass == ref.payload_mass
    assert np.array_equal(mine.body_inertia, ref.body_inertia) and np.array_equal(mine.tool, ref.tool)
    assert len(mine.links) == len(ref.links) == 2
    for a, b in zip(mine.links, ref.links):
        assert a.name == b.name and a.mass == b.mass
        for x, y in ((a.offset, b.offset), (a.axis, b.axis), (a.com, b.com), (a.inertia, b.inertia)):
            assert np.array_equal(x, y)
    assert arm.body_mass == p.body.m and arm.body_inertia == (0.015, 0.0, 0.0, 0.0, 0.015, 0.0, 0.0, 0.0, 0.028)
    fm, fr = FastDynamics(mine, G, backend="python"), FastDynamics(ref, G, backend="python")
    assert fm.constants.vector(G) == fr.constants.vector(G)
    rng = np.random.default_rng(3)
    R = tuple(Rotation.random(random_state=4).as_matrix().ravel())
    for _ in range(5):
        q, xi, tau = list(rng.normal(size=2)), list(rng.normal(size=8)), list(rng.normal(size=8))
        assert fm.accel(R, q, xi, tau) == fr.accel(R, q, xi, tau)
    for j in arm.joints:
        assert j.continuous and j.lower == -math.inf and j.upper == math.inf
        assert (j.velocity, j.effort, j.damping) == (DEFAULT_JOINT_RATE, p.arm.tau_max, p.arm.friction)
    assert arm.notes == ()


def _total_length(arm):
    return sum(float(np.linalg.norm(l.offset)) for l in arm.links[1:]) + float(np.linalg.norm(arm.tool))


def test_arm3_and_arm4_are_as_documented():
    a3, a4 = load_arm(example("arm3")), load_arm(example("arm4"))
    assert a3.joint_names() == ("roll", "shoulder", "elbow") and a3.tool_link == "tip"
    assert_allclose([l.axis for l in a3.links], [[1, 0, 0], [0, 1, 0], [0, 1, 0]])
    assert_allclose(sum(l.mass for l in a3.links), 0.30, rtol=1e-12)
    assert_allclose(_total_length(a3), 0.42, rtol=1e-12)
    assert a3.notes == ("link gripper folded into forearm (fixed joint gripper_mount)",)
    assert a4.joint_names() == ("yaw", "shoulder", "elbow", "wrist")
    assert_allclose([l.axis for l in a4.links],
                    [[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 1 / math.sqrt(2), 1 / math.sqrt(2)]], atol=1e-15)
    assert_allclose(sum(l.mass for l in a4.links), 0.29, rtol=1e-12)
    assert_allclose(_total_length(a4), 0.39, rtol=1e-12)
    for arm in (a3, a4):
        for j in arm.joints:
            assert not j.continuous and j.lower < 0.0 < j.upper and j.velocity == 8.0 and j.damping == 0.01
        # Hanging at q = 0: every CoM and the tool below the joint.
        assert all(l.offset[2] < 0.0 and l.com[2] < 0.0 for l in arm.links) and arm.tool[2] < 0.0


# ---------------------------------------------------------------------------------------------
# Frames, body and defaults

BODY = '<link name="body"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0 0 0.5"/><mass value="2.0"/>' \
       '<inertia ixx="0.02" iyy="0.03" izz="0.04" ixy="0" ixz="0" iyz="0"/></inertial></link>'
LINK = '<link name="{0}"><inertial><mass value="0.1"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-5"/></inertial></link>'
JOINT = '<joint name="{0}" type="{1}"><parent link="{2}"/><child link="{3}"/>' \
        '<origin xyz="0 0 -0.1"/><axis xyz="{4}"/>{5}</joint>'
LIMIT = '<limit lower="-1" upper="1" effort="2" velocity="3"/>'


def _robot(*parts) -> str:
    return '<?xml version="1.0"?>\n<robot name="t">\n' + "\n".join(parts) + "\n</robot>\n"


def _write(tmp_path, text, name="arm.urdf"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_body_origin_is_the_root_com(tmp_path):
    arm = load_arm(_write(tmp_path, _robot(BODY, LINK.format("l1"), JOINT.format("j1", "revolute", "body", "l1", "1 0 0", LIMIT))))
    assert arm.body_mass == 2.0
    assert_allclose(arm.links[0].offset, [-0.01, 0.02, -0.13], atol=1e-15)
    Rz = Rotation.from_rotvec([0, 0, 0.5]).as_matrix()
    assert_allclose(np.reshape(arm.body_inertia, (3, 3)), Rz @ np.diag([0.02, 0.03, 0.04]) @ Rz.T, atol=1e-15)
    assert arm.joints[0].lower == -1.0 and arm.joints[0].upper == 1.0
    assert (arm.joints[0].effort, arm.joints[0].velocity) == (2.0, 3.0)
    assert arm.notes == (f"joint j1 has no <dynamics damping>: friction {DEFAULT_FRICTION} N.m.s/rad",)


def test_root_without_inertial_and_defaults_are_noted(tmp_path):
    arm = load_arm(_write(tmp_path, _robot('<link name="body"/>', LINK.format("l1"),
                                           JOINT.format("j1", "continuous", "body", "l1", "0 0 2", ""))))
    assert arm.body_mass is None and arm.body_inertia is None
    assert_allclose(arm.links[0].offset, [0.0, 0.0, -0.1])
    assert_allclose(arm.links[0].axis, [0.0, 0.0, 1.0])
    assert arm.tool_link == "l1" and arm.tool == (0.0, 0.0, 0.0)
    j = arm.joints[0]
    assert (j.velocity, j.effort, j.damping) == (DEFAULT_JOINT_RATE, DEFAULT_TAU_MAX, DEFAULT_FRICTION)
    assert "root link body has no <inertial>: the kit's body.m and body.I defaults apply" in arm.notes
    assert len(arm.notes) == 4


def test_tool_argument_picks_one_of_several_leaves(tmp_path):
    text = _robot(BODY, LINK.format("l1"), '<link name="a"/>', '<link name="b"/>',
                  JOINT.format("j1", "revolute", "body", "l1", "1 0 0", LIMIT),
                  '<joint name="fa" type="fixed"><parent link="l1"/><child link="a"/><origin xyz="0 0 -0.2"/></joint>',
                  '<joint name="fb" type="fixed"><parent link="l1"/><child link="b"/><origin xyz="0 0.1 0"/></joint>')
    path = _write(tmp_path, text)
    assert load_arm(path, tool="a").tool == (0.0, 0.0, -0.2)
    assert load_arm(path, tool="b").tool == (0.0, 0.1, 0.0)
    with pytest.raises(UrdfError, match=r"several leaves \(a, b\): choose the tool link with --tool LINK"):
        load_arm(path)


def test_leaves_fixed_to_the_body_are_not_tools(tmp_path):
    arm = load_arm(_write(tmp_path, _robot(
        BODY, '<link name="camera"/>', LINK.format("l1"),
        '<joint name="cam" type="fixed"><parent link="body"/><child link="camera"/></joint>',
        JOINT.format("j1", "revolute", "body", "l1", "1 0 0", LIMIT))))
    assert arm.tool_link == "l1"


# ---------------------------------------------------------------------------------------------
# Refusals: one line, the file, what is wrong

J1 = JOINT.format("j1", "revolute", "body", "l1", "1 0 0", LIMIT)
BAD = {
    "missing_inertia": (_robot(BODY, '<link name="l1"/>', J1),
                        "link 'l1', moved by joint 'j1', has no <inertial> with a mass > 0"),
    "prismatic": (_robot(BODY, LINK.format("l1"), JOINT.format("j1", "prismatic", "body", "l1", "0 0 1", LIMIT)),
                  "joint 'j1' is prismatic: prismatic joints are not supported (revolute and continuous only)"),
    "floating": (_robot(BODY, LINK.format("l1"), JOINT.format("j1", "floating", "body", "l1", "0 0 1", "")),
                 "joint 'j1' is floating: floating joints are not supported: the UAV body is the only floating base"),
    "mimic": (_robot(BODY, LINK.format("l1"), LINK.format("l2"), J1,
                     JOINT.format("j2", "revolute", "l1", "l2", "0 1 0", LIMIT + '<mimic joint="j1"/>')),
              "joint 'j2' has a <mimic>: mimic joints are not supported (every joint is actuated)"),
    "two_roots": (_robot(BODY, LINK.format("l1"), '<link name="other"/>', J1),
                  "2 root links (body, other): the URDF must be one tree with the UAV body at its root"),
    "loop": (_robot(BODY, LINK.format("l1"), LINK.format("l2"), J1,
                    JOINT.format("j2", "revolute", "l1", "l2", "0 1 0", LIMIT),
                    JOINT.format("j3", "revolute", "body", "l2", "0 1 0", LIMIT)),
             "link 'l2' has two parents (joints 'j2' and 'j3'): a closed chain, not a serial arm"),
    "malformed": (_robot(BODY, '<link name="l1">', J1),
                  "malformed XML at line 6, column 3: mismatched tag"),
    "zero_axis": (_robot(BODY, LINK.format("l1"), JOINT.format("j1", "revolute", "body", "l1", "0 0 0", LIMIT)),
                  "joint 'j1' has a zero axis '0 0 0'"),
    "lower_above_upper": (_robot(BODY, LINK.format("l1"), JOINT.format(
        "j1", "revolute", "body", "l1", "1 0 0", '<limit lower="1" upper="-1" effort="1" velocity="1"/>')),
        "joint 'j1' has <limit lower=1.0> above upper=-1.0"),
    "several_leaves": (_robot(BODY, LINK.format("l1"), LINK.format("l2"), J1,
                              JOINT.format("j2", "revolute", "body", "l2", "0 1 0", LIMIT)),
                       "several leaves (l1, l2): choose the tool link with --tool LINK"),
    "bad_inertia": (_robot(BODY, '<link name="l1"><inertial><mass value="0.1"/>'
                           '<inertia ixx="1e-4" iyy="1e-4" izz="3e-4"/></inertial></link>', J1),
                    "link 'l1': its <inertia> breaks the triangle inequality (principal moments 0.0001, 0.0001, "
                    "0.0003: the two smaller must sum to at least the largest)"),
    "no_limit": (_robot(BODY, LINK.format("l1"), JOINT.format("j1", "revolute", "body", "l1", "1 0 0", "")),
                 "joint 'j1' is revolute without a <limit>: give lower and upper, or make it continuous"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_urdf_gives_one_clear_line(tmp_path, name):
    text, what = BAD[name]
    path = _write(tmp_path, text, f"{name}.urdf")
    with pytest.raises(UrdfError) as e:
        load_arm(path)
    assert str(e.value) == f"{path}: {what}"


def test_movable_joint_off_the_tool_path_is_refused(tmp_path):
    path = _write(tmp_path, _robot(BODY, LINK.format("l1"), LINK.format("l2"), J1,
                                   JOINT.format("j2", "revolute", "body", "l2", "0 1 0", LIMIT)))
    with pytest.raises(UrdfError) as e:
        load_arm(path, tool="l1")
    assert str(e.value) == (f"{path}: joint 'j2' (revolute) moves link 'l2', which is off the path from the "
                            "root link 'body' to the tool link 'l1': the arm must be serial")
