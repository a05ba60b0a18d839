"""The plain-float dynamics (uavarm_core.fastdyn) against the numpy reference and Pinocchio.

Pinocchio's model is built here from the chain's raw data (free-flyer root, one
RevoluteUnaligned joint per link, the payload as a point inertia on the last joint), so it
shares no code with either implementation. Its free-flyer velocity is ``[v_B, omega_B]`` in body
axes, the same as xi.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest


import pinocchio as pin  # noqa: E402

from uavarm.core import dynamics as dyn  # noqa: E402
from uavarm.core.chain import Chain, Link, arm_chain  # noqa: E402
from uavarm.core.fastdyn import (  # noqa: E402
    FastDynamics, FastDynamicsError, articulated_body_accel, bias_force_rec, com_body_rec,
    ee_terms_rec, energy_rec, mass_matrix_rec, tool_kinematics_rec, tool_point_body_rec)
from uavarm.core.params import ModelParams  # noqa: E402
from uavarm.core.rotation import euler_to_rot  # noqa: E402

G = 9.81
N_STATES = 20
RTOL = 1e-10
RTOL_MODEL = 1e-12  # the controller's model terms against the numpy reference


# ------------------------------------------------------------------------------ chains
def _random_inertia(rng, scale):
    """A rigid body's inertia: principal moments from second moments (triangle inequality holds
    by construction), in randomly rotated axes."""
    s = rng.uniform(0.2, 1.0, 3) * scale
    principal = np.array([s[1] + s[2], s[0] + s[2], s[0] + s[1]])
    Q = euler_to_rot(rng.uniform(-np.pi, np.pi, 3))
    return Q @ np.diag(principal) @ Q.T


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def random_chain(n, seed, payload=0.0):
    """An n-joint arm with unaligned axes, random offsets, CoMs and full inertia tensors."""
    rng = np.random.default_rng(seed)
    base_axes = [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])]
    links = []
    for i in range(n):
        axis = _unit(base_axes[i % 3] + 0.3 * rng.normal(size=3))
        links.append(Link(
            offset=rng.uniform(-0.2, 0.2, 3),
            axis=axis,
            mass=float(rng.uniform(0.05, 0.3)),
            com=rng.uniform(-0.1, 0.1, 3),
            inertia=_random_inertia(rng, 1e-3),
            name=f"j{i + 1}",
        ))
    return Chain(
        body_mass=1.5,
        body_inertia=_random_inertia(rng, 1e-2),
        links=tuple(links),
        tool=rng.uniform(-0.2, 0.2, 3),
        payload_mass=payload,
    )


def _params_with_payload(m):
    p = ModelParams()
    p.payload.m = m
    return p


CHAINS = {
    "default": lambda: arm_chain(ModelParams()),
    "default+payload": lambda: arm_chain(_params_with_payload(0.2)),
    "3-joint unaligned": lambda: random_chain(3, seed=3),
    "3-joint unaligned+payload": lambda: random_chain(3, seed=4, payload=0.15),
}


@pytest.fixture(params=list(CHAINS), scope="module")
def chain(request):
    return CHAINS[request.param]()


# ------------------------------------------------------------------------------ oracle
def pinocchio_model(chain: Chain, g: float) -> pin.Model:
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, -g])
    root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    model.appendBodyToJoint(root, pin.Inertia(chain.body_mass, np.zeros(3),
                                              np.asarray(chain.body_inertia, float)),
                            pin.SE3.Identity())
    parent = root
    for i, link in enumerate(chain.links):
        jid = model.addJoint(parent, pin.JointModelRevoluteUnaligned(np.asarray(link.axis, float)),
                             pin.SE3(np.eye(3), np.asarray(link.offset, float)), f"joint{i + 1}")
        model.appendBodyToJoint(jid, pin.Inertia(link.mass, np.asarray(link.com, float),
                                                 np.asarray(link.inertia, float)),
                                pin.SE3.Identity())
        parent = jid
    if chain.payload_mass > 0.0:
        model.appendBodyToJoint(parent, pin.Inertia(chain.payload_mass, np.asarray(chain.tool, float),
                                                    np.zeros((3, 3))), pin.SE3.Identity())
    return model


def pinocchio_accel(model, chain, R, q, xi, tau, f_tool):
    data = model.createData()
    quat = pin.Quaternion(R)
    quat.normalize()
    qp = np.concatenate([np.zeros(3), quat.coeffs(), q])  # [p, x, y, z, w, q]
    pin.forwardKinematics(model, data, qp)
    last = model.njoints - 1
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    F_local = data.oMi[last].rotation.T @ f_tool
    fext[last] = pin.Force(F_local, np.cross(np.asarray(chain.tool, float), F_local))
    return pin.aba(model, data, qp, xi, tau, fext)


# ------------------------------------------------------------------------------ states
def random_states(chain, seed, count=N_STATES):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        euler = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-1.4, 1.4),
                          rng.uniform(-np.pi, np.pi)])
        yield dict(
            R=euler_to_rot(euler),
            p=rng.normal(size=3),
            q=rng.uniform(-np.pi, np.pi, chain.n),
            xi=rng.normal(size=chain.nv),
            tau=rng.normal(size=chain.nv) * 2.0,
            F=rng.normal(size=3) * 5.0,
        )


def flat(R):
    return tuple(float(x) for x in np.asarray(R).ravel())


def assert_rel(actual, expected, rtol=RTOL):
    expected = np.asarray(expected, dtype=float)
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(np.asarray(actual, dtype=float), expected, rtol=rtol,
                               atol=rtol * scale)


# ------------------------------------------------------------------------------ tests
def test_accel_matches_numpy_reference(chain):
    fd = FastDynamics(chain, G)
    for s in random_states(chain, seed=1):
        Q = s["tau"] + dyn.tool_jacobian(chain, s["q"]).T @ (s["R"].T @ s["F"])
        ref = dyn.forward_dynamics(chain, s["R"], s["q"], s["xi"], Q, G)
        got = fd.accel(flat(s["R"]), s["q"].tolist(), s["xi"].tolist(), s["tau"].tolist(),
                       tuple(s["F"].tolist()))
        assert isinstance(got, list) and len(got) == chain.nv
        assert all(isinstance(x, float) for x in got)
        assert_rel(got, ref)
        # Without tool force (the other compiled variant).
        ref0 = dyn.forward_dynamics(chain, s["R"], s["q"], s["xi"], s["tau"], G)
        assert_rel(fd.accel(flat(s["R"]), s["q"].tolist(), s["xi"].tolist(), s["tau"].tolist()), ref0)


def test_accel_matches_pinocchio_aba(chain):
    fd = FastDynamics(chain, G)
    model = pinocchio_model(chain, G)
    for s in random_states(chain, seed=2):
        ref = pinocchio_accel(model, chain, s["R"], s["q"], s["xi"], s["tau"], s["F"])
        got = fd.accel(flat(s["R"]), s["q"].tolist(), s["xi"].tolist(), s["tau"].tolist(),
                       tuple(s["F"].tolist()))
        assert_rel(got, ref)


def test_pinocchio_model_is_the_reference_model(chain):
    """The oracle itself: Pinocchio's mass matrix equals the reference's (guards the oracle)."""
    model = pinocchio_model(chain, G)
    data = model.createData()
    for s in random_states(chain, seed=3, count=3):
        quat = pin.Quaternion(s["R"])
        qp = np.concatenate([s["p"], quat.coeffs(), s["q"]])
        M = pin.crba(model, data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        assert_rel(M, dyn.mass_matrix(chain, s["q"]))


def test_generated_code_is_the_float_recursion(chain):
    """The compiled functions give bit for bit what the recursion gives when run on floats."""
    fd = FastDynamics(chain, G)
    K = fd.constants
    for s in random_states(chain, seed=4, count=5):
        R, p, q, xi, tau, F = (flat(s["R"]), s["p"].tolist(), s["q"].tolist(), s["xi"].tolist(),
                               s["tau"].tolist(), s["F"].tolist())
        assert fd.accel(R, q, xi, tau, F) == articulated_body_accel(K, G, R, q, xi, tau, F)
        assert fd.accel(R, q, xi, tau) == articulated_body_accel(K, G, R, q, xi, tau)
        kin = tool_kinematics_rec(K, R, p, q, xi)
        assert fd.tool_point_and_velocity(R, p, q, xi) == kin[:6]
        assert fd.tool_rotation(R, q) == kin[6:15]
        assert fd.energy(p, R, q, xi) == energy_rec(K, G, p, R, q, xi)


def test_zero_tool_force_variants_agree(chain):
    fd = FastDynamics(chain, G)
    for s in random_states(chain, seed=5, count=3):
        args = (flat(s["R"]), s["q"].tolist(), s["xi"].tolist(), s["tau"].tolist())
        assert_rel(fd._accel_f(*args, (0.0, 0.0, 0.0)), fd.accel(*args), rtol=1e-14)


def test_tool_outputs_and_energy_match_reference(chain):
    fd = FastDynamics(chain, G)
    for s in random_states(chain, seed=6):
        R, p, q, xi = s["R"], s["p"], s["q"], s["xi"]
        ee = dyn.ee_kinematics(chain, p, R, q, xi)
        pv = fd.tool_point_and_velocity(flat(R), p.tolist(), q.tolist(), xi.tolist())
        assert len(pv) == 6
        assert_rel(pv[:3], ee.p)
        assert_rel(pv[3:], ee.rate[:3])
        assert_rel(fd.tool_rotation(flat(R), q.tolist()), ee.R.ravel())
        kin = fd.tool_kinematics(flat(R), p.tolist(), q.tolist(), xi.tolist())
        assert_rel(kin["p"], ee.p)
        assert_rel(kin["v"], ee.rate[:3])
        assert_rel(kin["R"], ee.R.ravel())
        J_n = dyn.chain_kinematics(chain, q).J[chain.n]
        assert_rel(kin["omega_E"], J_n[:3] @ xi)  # EE angular velocity in E axes
        E = fd.energy(p.tolist(), flat(R), q.tolist(), xi.tolist())
        assert isinstance(E, float)
        assert_rel([E], [dyn.energy(chain, p, R, q, xi, G)])


def test_power_balance(chain):
    """Physics: dE/dt along the motion equals the power of tau and of the tool force.

    Gravity is in the potential, so ``dE/dt = xi . tau + F . v_tool``; this holds only if the
    accelerations, the energy and the tool velocity are mutually consistent.
    """
    fd = FastDynamics(chain, G)
    h = 1e-5
    for s in random_states(chain, seed=7, count=5):
        R, p, q, xi, tau, F = s["R"], s["p"], s["q"], s["xi"], s["tau"], s["F"]
        dxi = np.array(fd.accel(flat(R), q.tolist(), xi.tolist(), tau.tolist(), F.tolist()))
        dp = R @ xi[:3]
        dR = R @ np.array([[0.0, -xi[5], xi[4]], [xi[5], 0.0, -xi[3]], [-xi[4], xi[3], 0.0]])
        dq = xi[6:]

        def E(sign):
            return fd.energy((p + sign * h * dp).tolist(), flat(R + sign * h * dR),
                             (q + sign * h * dq).tolist(), (xi + sign * h * dxi).tolist())

        dE = (E(1.0) - E(-1.0)) / (2.0 * h)
        v_tool = np.array(fd.tool_point_and_velocity(flat(R), p.tolist(), q.tolist(), xi.tolist())[3:])
        power = float(xi @ tau + F @ v_tool)
        assert dE == pytest.approx(power, rel=1e-6, abs=1e-6 * (1.0 + abs(xi @ tau)))


@pytest.mark.parametrize("n", [0, 1, 6])
def test_other_chain_lengths(n):
    """Nothing assumes two joints: no arm at all, one joint, a six-joint arm with payload."""
    chain = random_chain(n, seed=10 + n, payload=0.1)
    fd = FastDynamics(chain, G)
    model = pinocchio_model(chain, G)
    for s in random_states(chain, seed=8, count=5):
        Q = s["tau"] + dyn.tool_jacobian(chain, s["q"]).T @ (s["R"].T @ s["F"])
        ref = dyn.forward_dynamics(chain, s["R"], s["q"], s["xi"], Q, G)
        got = fd.accel(flat(s["R"]), s["q"].tolist(), s["xi"].tolist(), s["tau"].tolist(),
                       s["F"].tolist())
        assert_rel(got, ref)
        assert_rel(got, pinocchio_accel(model, chain, s["R"], s["q"], s["xi"], s["tau"], s["F"]))
        assert_rel([fd.energy(s["p"].tolist(), flat(s["R"]), s["q"].tolist(), s["xi"].tolist())],
                   [dyn.energy(chain, s["p"], s["R"], s["q"], s["xi"], G)])


def test_default_arm_at_rest_hangs_in_free_fall():
    """At rest with no force, everything falls with g and nothing rotates (sanity of gravity)."""
    chain = arm_chain(ModelParams())
    fd = FastDynamics(chain, G)
    R = flat(np.eye(3))
    a = fd.accel(R, [0.0, 0.0], [0.0] * 8, [0.0] * 8)
    np.testing.assert_allclose(a, [0.0, 0.0, -G, 0.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("axis", [[1.0, 0.1, 0.0], [math.nan, 0.0, 0.0]])
def test_non_unit_axis_is_refused(axis):
    c = arm_chain(ModelParams())
    bad = Link(c.links[0].offset, np.array(axis), c.links[0].mass, c.links[0].com,
               c.links[0].inertia, "bad")
    chain = Chain(c.body_mass, c.body_inertia, (bad,) + c.links[1:], c.tool)
    with pytest.raises(FastDynamicsError, match="not a unit"):
        FastDynamics(chain, G)


# ------------------------------------------------------------------------------ model terms
EE_FIELDS = ("p", "R", "R_BE", "r_E", "J_w", "dJ_w", "J_v", "dJ_v")


def _check_model_terms(chain, fd, s, rtol=RTOL_MODEL):
    """Every model-term function of ``fd`` against :mod:`uavarm.core.dynamics` at state ``s``."""
    n, nv = chain.n, chain.nv
    R, p, q, xi = s["R"], s["p"], s["q"], s["xi"]
    Rt, pl, ql, xl = flat(R), p.tolist(), q.tolist(), xi.tolist()

    def check(got, ref, shape):
        assert isinstance(got, np.ndarray) and got.dtype == np.float64 and got.shape == shape
        assert got.flags.writeable
        if got.size:  # (the arm Jacobians of a chain without joints are 3 x 0)
            assert_rel(got, ref, rtol)

    M_ref = dyn.mass_matrix(chain, q)
    h_ref = dyn.nonlinear_effects(chain, R, q, xi, G)
    M = fd.mass_matrix(ql)
    check(M, M_ref, (nv, nv))
    assert np.array_equal(M, M.T)
    check(fd.nonlinear_effects(Rt, ql, xl), h_ref, (nv,))
    check(fd.gravity(Rt, ql), dyn.gravity_vector(chain, R, q, G), (nv,))
    c_ref, r_ref = dyn.center_of_mass(chain, q), dyn.tool_point(chain, q)
    check(fd.com_body(ql), c_ref, (3,))
    check(fd.tool_point_body(ql), r_ref, (3,))
    c2, r2 = fd.com_and_tool_point_body(ql)
    check(c2, c_ref, (3,))
    check(r2, r_ref, (3,))
    ee_ref = dyn.ee_kinematics(chain, p, R, q, xi)
    ee = fd.ee_terms(Rt, pl, ql, xl)
    assert set(ee) == set(EE_FIELDS)
    for k in EE_FIELDS:
        ref = getattr(ee_ref, k)
        check(ee[k], ref, ref.shape)
    assert ee["J_w"].shape == ee["dJ_w"].shape == ee["J_v"].shape == ee["dJ_v"].shape == (3, n)


def test_model_terms_match_numpy_reference(chain):
    fd = FastDynamics(chain, G)
    for s in random_states(chain, seed=11):
        _check_model_terms(chain, fd, s)


@pytest.mark.parametrize("n", [0, 1, 6])
def test_model_terms_other_chain_lengths(n):
    chain = random_chain(n, seed=20 + n, payload=0.1)
    fd = FastDynamics(chain, G)
    for s in random_states(chain, seed=12, count=5):
        _check_model_terms(chain, fd, s)


def test_model_terms_are_the_float_recursions(chain):
    """The compiled model terms give bit for bit what the recursions give on floats."""
    fd = FastDynamics(chain, G)
    K, nv = fd.constants, chain.nv
    for s in random_states(chain, seed=13, count=5):
        R, p, q, xi = flat(s["R"]), s["p"].tolist(), s["q"].tolist(), s["xi"].tolist()
        M = mass_matrix_rec(K, q)
        h = bias_force_rec(K, G, R, q, xi)
        assert fd.mass_matrix(q).ravel().tolist() == M
        assert fd.nonlinear_effects(R, q, xi).tolist() == h
        assert fd.gravity(R, q).tolist() == bias_force_rec(K, G, R, q, [0.0] * nv)
        assert fd.com_body(q).tolist() == com_body_rec(K, chain.total_mass, q)
        assert fd.tool_point_body(q).tolist() == tool_point_body_rec(K, q)
        ee = fd.ee_terms(R, p, q, xi)
        assert np.concatenate([ee[k].ravel() for k in EE_FIELDS]).tolist() == ee_terms_rec(K, R, p, q, xi)
        # numpy inputs are accepted too (slower) and give the same floats.
        assert fd.nonlinear_effects(s["R"], s["q"], s["xi"]).tolist() == h
        assert fd.ee_terms(s["R"], s["p"], s["q"], s["xi"])["dJ_v"].tolist() == ee["dJ_v"].tolist()


def test_model_terms_match_pinocchio(chain):
    """Independent oracle: Pinocchio's CRBA, non-linear effects, gravity and centre of mass."""
    fd = FastDynamics(chain, G)
    model = pinocchio_model(chain, G)
    data = model.createData()
    for s in random_states(chain, seed=14, count=10):
        R, q, xi = s["R"], s["q"], s["xi"]
        quat = pin.Quaternion(R)
        quat.normalize()
        qp = np.concatenate([np.zeros(3), quat.coeffs(), q])
        Rt, ql, xl = flat(R), q.tolist(), xi.tolist()
        M = pin.crba(model, data, qp)
        assert_rel(fd.mass_matrix(ql), np.triu(M) + np.triu(M, 1).T)
        assert_rel(fd.nonlinear_effects(Rt, ql, xl), pin.nonLinearEffects(model, data, qp, xi))
        assert_rel(fd.gravity(Rt, ql), pin.computeGeneralizedGravity(model, data, qp))
        c_W = pin.centerOfMass(model, data, qp)  # in W, with the body origin at the W origin
        assert_rel(R @ fd.com_body(ql), c_W)


def test_gravity_is_total_weight_at_the_com(chain):
    """Physics: the base part of G is the total weight acting at the CoM, in B."""
    fd = FastDynamics(chain, G)
    for s in random_states(chain, seed=15, count=5):
        R, q = s["R"], s["q"].tolist()
        w = chain.total_mass * G * R[2]  # -(weight) in B: m g R^T e_z
        Gv = fd.gravity(flat(R), q)
        assert_rel(Gv[:3], w, RTOL_MODEL)
        assert_rel(Gv[3:6], np.cross(fd.com_body(q), w), RTOL_MODEL)
        assert_rel(fd.nonlinear_effects(flat(R), q, [0.0] * chain.nv), Gv, RTOL_MODEL)


def test_ee_jacobians_are_time_derivatives(chain):
    """``J_w dq`` is the EE angular velocity relative to B, and dJ_w, dJ_v the derivatives of
    J_w, J_v along the motion (central differences in q along dq)."""
    fd = FastDynamics(chain, G)
    h = 1e-6
    for s in random_states(chain, seed=16, count=5):
        R, p, q, xi = flat(s["R"]), s["p"].tolist(), s["q"], s["xi"]
        dq = xi[6:]
        ee = fd.ee_terms(R, p, q.tolist(), xi.tolist())
        plus = fd.ee_terms(R, p, (q + h * dq).tolist(), xi.tolist())
        minus = fd.ee_terms(R, p, (q - h * dq).tolist(), xi.tolist())
        for k in ("J_w", "J_v"):
            np.testing.assert_allclose((plus[k] - minus[k]) / (2 * h), ee["d" + k], atol=1e-7)
        dR_BE = (plus["R_BE"] - minus["R_BE"]) / (2 * h)
        w_rel = ee["J_w"] @ dq  # B axes
        np.testing.assert_allclose(dR_BE, skew_matrix(w_rel) @ ee["R_BE"], atol=1e-7)
        np.testing.assert_allclose((plus["r_E"] - minus["r_E"]) / (2 * h), ee["J_v"] @ dq, atol=1e-7)


def skew_matrix(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
