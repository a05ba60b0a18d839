"""The core's dynamics against Pinocchio and against physics (symmetry, skew-symmetry, energy,
momentum), for the default arm, the default arm with a payload and a general 3-joint arm."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

import oracle
from oracle import three_joint_chain
from uavarm.core import dynamics as dyn
from uavarm.core.chain import Chain, arm_chain
from uavarm.core.params import ModelParams

G = 9.81
N_STATES = 20
TOL = dict(rtol=1e-9, atol=1e-10)


def _payload_chain() -> Chain:
    p = ModelParams()
    p.payload.m = 0.2
    return arm_chain(p)


CHAINS = {
    "default": lambda: arm_chain(ModelParams()),
    "payload": _payload_chain,
    "three_joint": three_joint_chain,
}
SEEDS = {"default": 11, "payload": 22, "three_joint": 33}


class Case:
    """A chain, its Pinocchio twin and a fixed set of random states."""

    def __init__(self, name: str):
        self.name = name
        self.chain = CHAINS[name]()
        self.model = oracle.pinocchio_model(self.chain, G)
        self.data = self.model.createData()
        self.tool_id = self.model.getFrameId(oracle.TOOL_FRAME)
        rng = np.random.default_rng(SEEDS[name])
        n, nv = self.chain.n, self.chain.nv
        self.states = []
        for R in Rotation.random(N_STATES, random_state=SEEDS[name]).as_matrix():
            p = rng.uniform(-2.0, 2.0, 3)
            q = rng.uniform(-np.pi, np.pi, n)
            xi = rng.normal(0.0, 1.0, nv)
            tau = rng.normal(0.0, 2.0, nv)
            self.states.append((p, R, q, xi, tau))

    def config(self, p, R, q):
        return oracle.pin_config(p, R, q)


@pytest.fixture(scope="module", params=list(CHAINS))
def case(request) -> Case:
    return Case(request.param)


@pytest.fixture(scope="module", params=["default", "payload"])
def arm_case(request) -> Case:
    return Case(request.param)


def _pin_mass(case, qp):
    M = pin.crba(case.model, case.data, qp)
    return np.triu(M) + np.triu(M, 1).T


# ---------------------------------------------------------------------------------------------
# Oracle self-checks: the 3-joint arm is a valid rigid-body system and the oracle is faithful.

def test_three_joint_chain_is_physical():
    chain = three_joint_chain()
    for I in [chain.body_inertia] + [l.inertia for l in chain.links]:
        assert_allclose(I, I.T)
        e = np.sort(np.linalg.eigvalsh(I))
        assert e[0] > 0.0 and e[0] + e[1] >= e[2]
    for l in chain.links:
        assert_allclose(np.linalg.norm(l.axis), 1.0)


def test_oracle_total_mass(case):
    assert_allclose(sum(i.mass for i in case.model.inertias), case.chain.total_mass, rtol=1e-14)
    assert case.model.nv == case.chain.nv


# ---------------------------------------------------------------------------------------------
# Against Pinocchio

def test_mass_matrix_vs_crba(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        M = dyn.mass_matrix(case.chain, q)
        assert_allclose(M, _pin_mass(case, case.config(p, R, q)), **TOL, err_msg=f"state {k}")


def test_nonlinear_effects_vs_pinocchio(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        h = dyn.nonlinear_effects(case.chain, R, q, xi, G)
        h_pin = pin.nonLinearEffects(case.model, case.data, case.config(p, R, q), xi)
        assert_allclose(h, h_pin, **TOL, err_msg=f"state {k}")


def test_coriolis_times_xi_plus_gravity_is_nle(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        C = dyn.coriolis_matrix(case.chain, q, xi)
        Gv = dyn.gravity_vector(case.chain, R, q, G)
        h_pin = pin.nonLinearEffects(case.model, case.data, case.config(p, R, q), xi)
        assert_allclose(C @ xi + Gv, h_pin, **TOL, err_msg=f"state {k}")


def test_coriolis_matrix_vs_pinocchio(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        C = dyn.coriolis_matrix(case.chain, q, xi)
        C_pin = pin.computeCoriolisMatrix(case.model, case.data, case.config(p, R, q), xi)
        assert_allclose(C, C_pin, **TOL, err_msg=f"state {k}")


def test_gravity_vs_pinocchio(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        Gv = dyn.gravity_vector(case.chain, R, q, G)
        G_pin = pin.computeGeneralizedGravity(case.model, case.data, case.config(p, R, q))
        assert_allclose(Gv, G_pin, **TOL, err_msg=f"state {k}")


def test_forward_dynamics_vs_aba(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        a = dyn.forward_dynamics(case.chain, R, q, xi, tau, G)
        a_pin = pin.aba(case.model, case.data, case.config(p, R, q), xi, tau)
        assert_allclose(a, a_pin, rtol=1e-8, atol=1e-8, err_msg=f"state {k}")


def test_tool_pose_vs_pinocchio(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        pin.framesForwardKinematics(case.model, case.data, case.config(p, R, q))
        oMf = case.data.oMf[case.tool_id]
        r_E = dyn.tool_point(case.chain, q)
        assert_allclose(p + R @ r_E, oMf.translation, **TOL, err_msg=f"state {k}")
        p_E, R_WE, euler = dyn.ee_pose(case.chain, p, R, q)
        assert_allclose(p_E, oMf.translation, **TOL, err_msg=f"state {k}")
        assert_allclose(R_WE, oMf.rotation, **TOL, err_msg=f"state {k}")
        ee = dyn.ee_kinematics(case.chain, p, R, q)
        assert_allclose(ee.p, oMf.translation, **TOL, err_msg=f"state {k}")
        assert_allclose(ee.R_BE, R.T @ oMf.rotation, **TOL, err_msg=f"state {k}")


def test_tool_jacobian_vs_pinocchio(case):
    n = case.chain.n
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        J = pin.computeFrameJacobian(case.model, case.data, case.config(p, R, q), case.tool_id,
                                     pin.LOCAL_WORLD_ALIGNED)
        # LOCAL_WORLD_ALIGNED: tool-point velocity w.r.t. W in W axes; J_t wants B axes.
        J_t = dyn.tool_jacobian(case.chain, q)
        assert J_t.shape == (3, case.chain.nv)
        assert_allclose(J_t, R.T @ J[:3], **TOL, err_msg=f"state {k}")
        J_v, J_w = dyn.arm_jacobians(case.chain, q)
        assert J_v.shape == J_w.shape == (3, n)
        assert_allclose(J_v, (R.T @ J[:3])[:, 6:], **TOL, err_msg=f"state {k}")
        assert_allclose(J_w, (R.T @ J[3:])[:, 6:], **TOL, err_msg=f"state {k}")
        # The same through LOCAL (tool axes), rotated to B with R_BE.
        J_loc = pin.computeFrameJacobian(case.model, case.data, case.config(p, R, q), case.tool_id,
                                         pin.LOCAL)
        R_BE = R.T @ case.data.oMf[case.tool_id].rotation
        assert_allclose(J_t, R_BE @ J_loc[:3], **TOL, err_msg=f"state {k}")


def test_center_of_mass_vs_pinocchio(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        c_W = pin.centerOfMass(case.model, case.data, case.config(p, R, q))
        assert_allclose(dyn.center_of_mass(case.chain, q), R.T @ (c_W - p), **TOL, err_msg=f"state {k}")


# ---------------------------------------------------------------------------------------------
# Physics

def test_mass_matrix_symmetric_positive_definite(case):
    rng = np.random.default_rng(5)
    for k in range(50):
        q = rng.uniform(-np.pi, np.pi, case.chain.n)
        M = dyn.mass_matrix(case.chain, q)
        assert_allclose(M, M.T, rtol=0, atol=1e-15, err_msg=f"q={q}")
        assert np.linalg.eigvalsh(M).min() > 0.0, f"q={q}"


def test_dM_minus_2C_is_skew_symmetric(case):
    h = 1e-5
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        dq = xi[6:]
        dM = (dyn.mass_matrix(case.chain, q + h * dq) - dyn.mass_matrix(case.chain, q - h * dq)) / (2 * h)
        C = dyn.coriolis_matrix(case.chain, q, xi)
        S = dM - 2.0 * C
        assert_allclose(S + S.T, 0.0, atol=1e-7, err_msg=f"state {k}")
        # ...and C is not trivially zero at these states.
        assert np.abs(C).max() > 1e-3


def test_coriolis_matrix_is_linear_in_xi(case):
    p, R, q, xi, tau = case.states[0]
    xi2 = case.states[1][3]
    C = lambda x: dyn.coriolis_matrix(case.chain, q, x)  # noqa: E731
    assert_allclose(C(2.0 * xi - 3.0 * xi2), 2.0 * C(xi) - 3.0 * C(xi2), rtol=1e-10, atol=1e-12)


def test_mass_blocks_reassemble(case):
    chain = case.chain
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        M = dyn.mass_matrix(chain, q)
        b = dyn.mass_blocks(chain, q)
        M_v = np.zeros((6, 6))
        M_v[:3, :3] = chain.body_mass * np.eye(3)
        M_v[3:, 3:] = chain.body_inertia
        assert_allclose(b["M_v"], M_v, rtol=0, atol=0)
        assert_allclose(b["M_v"] + b["M_1"], M[:6, :6], **TOL)
        assert_allclose(b["M_c"], M[:6, 6:], **TOL)
        assert_allclose(b["M_m"], M[6:, 6:], **TOL)
        assert b["M_c"].shape == (6, chain.n) and b["M_m"].shape == (chain.n, chain.n)
        # The arm's share of the base block carries the arm's mass.
        assert_allclose(np.diag(b["M_1"])[:3], chain.total_mass - chain.body_mass, rtol=1e-12)


def test_coriolis_blocks_reassemble(case):
    chain = case.chain
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        C = dyn.coriolis_matrix(chain, q, xi)
        b = dyn.coriolis_blocks(chain, q, xi)
        top = np.hstack([b["C_v"] + b["C_1"], b["C_2"]])
        bottom = np.hstack([b["C_3"], b["C_m"]])
        assert_allclose(np.vstack([top, bottom]), C, **TOL, err_msg=f"state {k}")
        # C_v is the free rigid body alone: its C_v xi is [omega x m v; omega x I omega].
        v, w = xi[:3], xi[3:6]
        Ib = chain.body_inertia
        expected = np.concatenate([np.cross(w, chain.body_mass * v), np.cross(w, Ib @ w)])
        assert_allclose(b["C_v"] @ xi[:6], expected, **TOL, err_msg=f"state {k}")


def test_gravity_blocks_reassemble(case):
    chain = case.chain
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        Gv = dyn.gravity_vector(chain, R, q, G)
        b = dyn.gravity_blocks(chain, R, q, G)
        assert_allclose(np.concatenate([b["G_v"] + b["G_e"], b["G_m"]]), Gv, **TOL)
        # G_v is the body's own weight in B axes (left-hand side: minus the applied force).
        assert_allclose(b["G_v"][:3], chain.body_mass * G * R.T @ np.array([0, 0, 1.0]), **TOL)
        assert_allclose(b["G_v"][3:], 0.0, atol=1e-15)


def test_gravity_level_carries_total_weight(case):
    rng = np.random.default_rng(7)
    for k in range(20):
        R = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()  # level, any yaw
        q = rng.uniform(-np.pi, np.pi, case.chain.n)
        Gv = dyn.gravity_vector(case.chain, R, q, G)
        assert_allclose(Gv[:3], [0.0, 0.0, case.chain.total_mass * G], rtol=1e-12, atol=1e-12)


def test_gravity_hanging_arm_is_in_equilibrium(arm_case):
    for yaw in (0.0, 0.7, -2.1):
        R = Rotation.from_euler("z", yaw).as_matrix()
        Gv = dyn.gravity_vector(arm_case.chain, R, np.zeros(2), G)
        assert_allclose(Gv[3:], 0.0, atol=1e-14)  # no body torque, no joint torque
        assert_allclose(Gv[:3], [0.0, 0.0, arm_case.chain.total_mass * G], rtol=1e-12)
    # ...and it is not in equilibrium once the arm swings out: joint 1 feels a restoring torque.
    Gv = dyn.gravity_vector(arm_case.chain, np.eye(3), np.array([0.3, 0.0]), G)
    assert Gv[6] > 0.01


def _motion(p, R, q, xi, t):
    """Pose after time t along xi: p + t R v_B, R exp(t [omega]), q + t dq."""
    return p + t * (R @ xi[:3]), R @ expm(t * np.array(
        [[0.0, -xi[5], xi[4]], [xi[5], 0.0, -xi[3]], [-xi[4], xi[3], 0.0]])), q + t * xi[6:]


def _body_velocities(chain, p, R, q, xi, h=1e-6):
    """Per body: (mass, CoM velocity in W, angular velocity in body axes, inertia, CoM, R_Wk)."""
    plus = oracle.body_points_world(chain, *_motion(p, R, q, xi, h))
    minus = oracle.body_points_world(chain, *_motion(p, R, q, xi, -h))
    now = oracle.body_points_world(chain, p, R, q)
    out = []
    for (m, c1, R1, I), (_, c0, R0, _), (_, c, Rk, _) in zip(plus, minus, now):
        v = (c1 - c0) / (2 * h)
        W = Rk.T @ (R1 - R0) / (2 * h)
        w = 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])
        out.append((m, v, w, I, c, Rk))
    return out


def test_kinetic_energy_matches_sum_over_bodies(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        M = dyn.mass_matrix(case.chain, q)
        T = sum(0.5 * m * v @ v + 0.5 * w @ I @ w for m, v, w, I, _, _ in
                _body_velocities(case.chain, p, R, q, xi))
        assert_allclose(0.5 * xi @ M @ xi, T, rtol=1e-7, atol=1e-9, err_msg=f"state {k}")
        U = sum(m * G * c[2] for m, c, _, _ in oracle.body_points_world(case.chain, p, R, q))
        assert_allclose(dyn.energy(case.chain, p, R, q, xi, G), T + U, rtol=1e-7, atol=1e-9,
                        err_msg=f"state {k}")


def test_momentum_matches_sum_over_bodies(case):
    for k, (p, R, q, xi, tau) in enumerate(case.states):
        h = dyn.mass_matrix(case.chain, q) @ xi  # generalised momentum
        bodies = _body_velocities(case.chain, p, R, q, xi)
        P_W = sum(m * v for m, v, *_ in bodies)
        assert_allclose(R @ h[:3], P_W, rtol=1e-7, atol=1e-8, err_msg=f"state {k}")
        # The omega_B rows: angular momentum about the body origin, in B axes.
        L_W = sum(np.cross(c - p, m * v) + Rk @ (I @ w) for m, v, w, I, c, Rk in bodies)
        assert_allclose(R @ h[3:6], L_W, rtol=1e-7, atol=1e-8, err_msg=f"state {k}")
