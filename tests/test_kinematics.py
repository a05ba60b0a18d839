"""EE kinematics: the closed form of docs/model.md ("The arm"), the D-H table, eq. (20)'s D_E and its
time derivative, and the arm Jacobians, each against an independent computation."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

import oracle
from uavarm.core import dynamics as dyn
from uavarm.core.chain import arm_chain, dh_forward, dh_table
from uavarm.core.params import ModelParams

N_STATES = 20


def Rx(a):
    return Rotation.from_euler("x", a).as_matrix()


def Ry(a):
    return Rotation.from_euler("y", a).as_matrix()


def zyx_euler(R):
    """[phi, theta, psi] with R = Rz(psi) Ry(theta) Rx(phi), by SciPy (intrinsic ZYX)."""
    return Rotation.from_matrix(R).as_euler("ZYX")[::-1]


def closed_form(params: ModelParams, p, R, q):
    """docs/model.md, "The arm": p_E = p + R (b + Rx(q1)([0,0,-l1] + Ry(q2)[0,0,-l2])), R_WE."""
    a = params.arm
    b = np.array([0.0, 0.0, -a.d0])
    r_E = b + Rx(q[0]) @ (np.array([0.0, 0.0, -a.l1]) + Ry(q[1]) @ np.array([0.0, 0.0, -a.l2]))
    return p + R @ r_E, R @ Rx(q[0]) @ Ry(q[1])


def other_params() -> ModelParams:
    p = ModelParams()
    p.arm.d0, p.arm.l1, p.arm.c1, p.arm.l2, p.arm.c2 = 0.12, 0.31, 0.1, 0.47, 0.2
    return p


PARAMS = {"default": ModelParams, "other_lengths": other_params}


def _random_states(seed, n, count=N_STATES, max_tilt=None):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        p = rng.uniform(-3.0, 3.0, 3)
        if max_tilt is None:
            R = Rotation.random(random_state=rng).as_matrix()
            q = rng.uniform(-np.pi, np.pi, n)
        else:
            R = Rotation.from_euler("ZYX", [rng.uniform(-np.pi, np.pi), *rng.uniform(-max_tilt, max_tilt, 2)]
                                    ).as_matrix()
            q = rng.uniform(-max_tilt, max_tilt, n)
        xi = rng.normal(0.0, 1.0, 6 + n)
        out.append((p, R, q, xi))
    return out


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _vee(W):
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def _motion(p, R, q, xi, t):
    """Exact motion with constant xi over t: p with R v_B (to first order), R exp(t [omega]),
    q with dq."""
    return p + t * (R @ xi[:3]), R @ expm(t * _skew(xi[3:6])), q + t * xi[6:]


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("which", list(PARAMS))
def test_ee_pose_matches_closed_form(which):
    params = PARAMS[which]()
    chain = arm_chain(params)
    for k, (p, R, q, _) in enumerate(_random_states(1, 2)):
        p_ref, R_ref = closed_form(params, p, R, q)
        p_E, R_WE, euler = dyn.ee_pose(chain, p, R, q)
        assert_allclose(p_E, p_ref, rtol=1e-12, atol=1e-12, err_msg=f"state {k}")
        assert_allclose(R_WE, R_ref, rtol=1e-12, atol=1e-12, err_msg=f"state {k}")
        assert_allclose(dyn.tool_point(chain, q), R.T @ (p_ref - p), atol=1e-12, err_msg=f"state {k}")
        # The Euler angles reproduce R_WE through eq. (12).
        phi, theta, psi = euler
        assert_allclose(Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix(), R_ref, atol=1e-12)


@pytest.mark.parametrize("which", list(PARAMS))
def test_dh_table_reproduces_tool_pose(which):
    params = PARAMS[which]()
    table = dh_table(params)
    zero = np.zeros(3)
    for k, (_, _, q, _) in enumerate(_random_states(2, 2)):
        T = dh_forward(table, q)
        p_ref, R_ref = closed_form(params, zero, np.eye(3), q)
        assert_allclose(T[:3, 3], p_ref, atol=1e-12, err_msg=f"q={q}")
        assert_allclose(T[:3, :3], R_ref, atol=1e-12, err_msg=f"q={q}")
        assert_allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=0)


def test_dh_table_is_classic_dh():
    """The table's rows, multiplied as Rz(theta) Tz(d) Tx(a) Rx(alpha) here, give dh_forward."""
    params = other_params()
    table = dh_table(params)
    assert len(table["rows"]) == 2
    for M in (table["base"][:3, :3], table["tool_rotation"]):
        assert_allclose(M @ M.T, np.eye(3), atol=1e-15)
        assert_allclose(np.linalg.det(M), 1.0)

    def hom(R=np.eye(3), t=np.zeros(3)):
        H = np.eye(4)
        H[:3, :3], H[:3, 3] = R, t
        return H

    for _, _, q, _ in _random_states(3, 2):
        T = table["base"].copy()
        for row, qi in zip(table["rows"], q):
            T = T @ hom(Rotation.from_euler("z", qi + row["theta_offset"]).as_matrix()) \
                  @ hom(t=[0.0, 0.0, row["d"]]) @ hom(t=[row["a"], 0.0, 0.0]) \
                  @ hom(Rotation.from_euler("x", row["alpha"]).as_matrix())
        T = T @ hom(table["tool_rotation"])
        assert_allclose(dh_forward(table, q), T, atol=1e-12)


@pytest.mark.parametrize("which", ["default", "three_joint"])
def test_D_E_matches_finite_differences(which):
    chain = arm_chain(ModelParams()) if which == "default" else oracle.three_joint_chain()
    h = 1e-6
    checked = 0
    for k, (p, R, q, xi) in enumerate(_random_states(4, chain.n, 40, max_tilt=0.6)):
        ee = dyn.ee_kinematics(chain, p, R, q, xi)
        if abs(ee.euler[1]) > 1.2:  # stay clear of the Euler singularity
            continue
        checked += 1
        assert ee.D_E.shape == (6, chain.nv)
        poses = []
        for t in (h, -h):
            pt, Rt, qt = _motion(p, R, q, xi, t)
            r, R_BE = oracle.tool_pose_in_body(chain, qt)
            poses.append((pt + Rt @ r, zyx_euler(Rt @ R_BE), Rt))
        dp = (poses[0][0] - poses[1][0]) / (2 * h)
        de = _wrap(poses[0][1] - poses[1][1]) / (2 * h)
        assert_allclose(ee.D_E[:3] @ xi, dp, rtol=1e-6, atol=1e-7, err_msg=f"state {k}")
        assert_allclose(ee.D_E[3:] @ xi, de, rtol=1e-6, atol=1e-7, err_msg=f"state {k}")
        assert_allclose(ee.rate, ee.D_E @ xi, rtol=1e-14, atol=1e-14)
        # J_t: the tool-point velocity w.r.t. W, in B axes.
        assert_allclose(ee.J_t @ xi, R.T @ dp, rtol=1e-6, atol=1e-7, err_msg=f"state {k}")
        assert_allclose(ee.euler, zyx_euler(R @ oracle.tool_pose_in_body(chain, q)[1]), atol=1e-12)
    assert checked >= N_STATES


@pytest.mark.parametrize("which", ["default", "three_joint"])
def test_dD_E_matches_finite_differences(which):
    chain = arm_chain(ModelParams()) if which == "default" else oracle.three_joint_chain()
    h = 1e-6
    checked = 0
    for k, (p, R, q, xi) in enumerate(_random_states(5, chain.n, 40, max_tilt=0.6)):
        ee = dyn.ee_kinematics(chain, p, R, q, xi)
        if abs(ee.euler[1]) > 1.2:
            continue
        checked += 1
        D = [dyn.ee_kinematics(chain, *_motion(p, R, q, xi, t)).D_E for t in (h, -h)]
        dD = (D[0] - D[1]) / (2 * h)
        assert_allclose(ee.dD_E, dD, rtol=1e-6, atol=1e-7, err_msg=f"state {k}")
        assert np.abs(ee.dD_E).max() > 1e-2  # not trivially zero
    assert checked >= N_STATES


@pytest.mark.parametrize("which", ["default", "three_joint"])
def test_arm_jacobians_match_finite_differences(which):
    chain = arm_chain(ModelParams()) if which == "default" else oracle.three_joint_chain()
    h = 1e-6
    for k, (_, _, q, _) in enumerate(_random_states(6, chain.n)):
        J_v, J_w = dyn.arm_jacobians(chain, q)
        for j in range(chain.n):
            e = np.zeros(chain.n)
            e[j] = h
            (r1, R1), (r0, R0) = oracle.tool_pose_in_body(chain, q + e), oracle.tool_pose_in_body(chain, q - e)
            assert_allclose(J_v[:, j], (r1 - r0) / (2 * h), rtol=1e-7, atol=1e-9, err_msg=f"q={q} j={j}")
            # Angular velocity of E relative to B, in B axes: dR_BE R_BE^T.
            _, R_BE = oracle.tool_pose_in_body(chain, q)
            w = _vee((R1 - R0) / (2 * h) @ R_BE.T)
            assert_allclose(J_w[:, j], w, rtol=1e-7, atol=1e-9, err_msg=f"q={q} j={j}")


def test_default_arm_hangs_straight_below_the_body():
    chain = arm_chain(ModelParams())
    for yaw in (0.0, 1.0, -2.5):
        R = Rotation.from_euler("z", yaw).as_matrix()
        p = np.array([0.3, -1.2, 2.0])
        p_E, R_WE, euler = dyn.ee_pose(chain, p, R, np.zeros(2))
        assert_allclose(p_E, p - np.array([0.0, 0.0, 0.45]), atol=1e-15)  # d0 + l1 + l2
        assert_allclose(R_WE, R, atol=1e-15)
        assert_allclose(euler, [0.0, 0.0, yaw], atol=1e-15)
