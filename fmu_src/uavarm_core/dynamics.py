"""Kinematics and dynamics of the floating body with an n-joint revolute arm (docs/model.md).

Spatial algebra in the style of Featherstone: a spatial motion vector is ``[omega; v]``
(angular first) in the coordinates of the frame it belongs to. Each rigid body k contributes
through its Jacobian ``J_k(q)`` (6 x nv, mapping xi to the body's spatial velocity in its own
frame) and its constant spatial inertia ``I_k``:

    M = sum_k J_k^T I_k J_k
    C = sum_k J_k^T (I_k dJ_k/dt + B(I_k, V_k) J_k)                        (eq. 1-7)

with ``B(I, V) = 1/2 (V x* I + I V x + (I V) xbar*)``, which makes ``dM/dt - 2 C`` skew-
symmetric (each term of ``2 B`` is skew). Nothing here assumes two joints.

The generalised velocity is ``xi = [v_B, omega_B, dq]`` (the paper's xi), so the Jacobian
columns of the base are a permutation of the identity.

This module is the readable reference used by the controller and the tests; the plant's
integrator uses the plain-float recursion in :mod:`uavarm_core.fastdyn`, which the tests hold
against this one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .chain import Chain
from .rotation import cross, euler_rate_matrix, euler_rate_matrix_dot, rot_axis, rot_to_euler, skew


def spatial_inertia(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> np.ndarray:
    """6x6 spatial inertia at the frame origin of a body with CoM ``com`` (frame coordinates)."""
    c = skew(com)
    I = np.empty((6, 6))
    I[:3, :3] = inertia_com + mass * (c @ c.T)
    I[:3, 3:] = mass * c
    I[3:, :3] = mass * c.T
    I[3:, 3:] = mass * np.eye(3)
    return I


def crm(V: np.ndarray) -> np.ndarray:
    """Spatial motion cross product matrix ``V x``."""
    w, v = skew(V[:3]), skew(V[3:])
    X = np.zeros((6, 6))
    X[:3, :3] = w
    X[3:, :3] = v
    X[3:, 3:] = w
    return X


def crf(V: np.ndarray) -> np.ndarray:
    """Spatial force cross product matrix ``V x* = -(V x)^T``."""
    return -crm(V).T


def crf_bar(F: np.ndarray) -> np.ndarray:
    """The matrix with ``crf_bar(F) @ V == crf(V) @ F`` (skew-symmetric)."""
    n, f = skew(F[:3]), skew(F[3:])
    X = np.zeros((6, 6))
    X[:3, :3] = -n
    X[:3, 3:] = -f
    X[3:, :3] = -f
    return X


def _motion_transform(E: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Spatial transform of motion vectors into a frame rotated by ``E^T`` and moved by ``r``."""
    X = np.zeros((6, 6))
    X[:3, :3] = E
    X[3:, 3:] = E
    X[3:, :3] = -E @ skew(r)
    return X


@dataclass
class ChainKinematics:
    """Everything one kinematic pass over the chain gives, for frames 0 (body) .. n.

    Attributes
    ----------
    R_B : list of ndarray (3, 3)
        Frame orientation relative to B.
    r_B : list of ndarray (3,), [m]
        Frame origin in B.
    J : list of ndarray (6, nv)
        Frame Jacobian: spatial velocity of the frame in its own coordinates is ``J @ xi``.
    Jdot : list of ndarray (6, nv) or None
        Time derivative of ``J`` along ``xi`` (only when ``xi`` was given).
    V : list of ndarray (6,) or None
        Spatial velocities ``J @ xi``.
    """

    R_B: list
    r_B: list
    J: list
    Jdot: list | None
    V: list | None


def chain_kinematics(chain: Chain, q: np.ndarray, xi: np.ndarray | None = None) -> ChainKinematics:
    """Forward kinematics, frame Jacobians and, given ``xi``, their time derivatives."""
    nv = chain.nv
    J0 = np.zeros((6, nv))
    J0[:3, 3:6] = np.eye(3)  # omega_B
    J0[3:, 0:3] = np.eye(3)  # v_B
    R_B, r_B, J = [np.eye(3)], [np.zeros(3)], [J0]
    with_rates = xi is not None
    Jdot = [np.zeros((6, nv))] if with_rates else None
    V = [J0 @ xi] if with_rates else None
    for i, link in enumerate(chain.links):
        Rj = rot_axis(link.axis, q[i])
        R_B.append(R_B[-1] @ Rj)
        r_B.append(r_B[-1] + R_B[-2] @ link.offset)
        X = _motion_transform(Rj.T, link.offset)
        S = np.concatenate([link.axis, np.zeros(3)])
        Ji = X @ J[-1]
        Ji[:, 6 + i] += S
        J.append(Ji)
        if with_rates:
            # d/dt X_{i,p} = -(S dq_i) x X_{i,p}; the S e_i^T column is constant.
            Jd = X @ Jdot[-1] - crm(S * xi[6 + i]) @ Ji
            Jdot.append(Jd)
            V.append(Ji @ xi)
    return ChainKinematics(R_B, r_B, J, Jdot, V)


def _body_inertias(chain: Chain) -> list:
    return [(frame, spatial_inertia(m, c, Ic)) for frame, m, c, Ic in chain.bodies]


def mass_matrix(chain: Chain, q: np.ndarray, kin: ChainKinematics | None = None) -> np.ndarray:
    """Generalised mass matrix ``M(q)``, shape (nv, nv), symmetric positive definite."""
    kin = kin or chain_kinematics(chain, q)
    M = np.zeros((chain.nv, chain.nv))
    for frame, I in _body_inertias(chain):
        J = kin.J[frame]
        M += J.T @ I @ J
    return M


def coriolis_matrix(chain: Chain, q: np.ndarray, xi: np.ndarray,
                    kin: ChainKinematics | None = None) -> np.ndarray:
    """Coriolis/centripetal matrix ``C(q, xi)`` with ``dM/dt - 2C`` skew-symmetric."""
    if kin is None or kin.Jdot is None:
        kin = chain_kinematics(chain, q, xi)
    C = np.zeros((chain.nv, chain.nv))
    for frame, I in _body_inertias(chain):
        J, Jd, V = kin.J[frame], kin.Jdot[frame], kin.V[frame]
        B = 0.5 * (crf(V) @ I + I @ crm(V) + crf_bar(I @ V))
        C += J.T @ (I @ Jd + B @ J)
    return C


def gravity_vector(chain: Chain, R: np.ndarray, q: np.ndarray, g: float,
                   kin: ChainKinematics | None = None) -> np.ndarray:
    """Generalised gravity ``G(R, q)`` (on the left-hand side of the equations)."""
    kin = kin or chain_kinematics(chain, q)
    G = np.zeros(chain.nv)
    gW = np.array([0.0, 0.0, -g])
    for frame, m, c, _ in chain.bodies:
        f = m * (kin.R_B[frame].T @ (R.T @ gW))
        G -= kin.J[frame].T @ np.concatenate([cross(c, f), f])
    return G


def mass_blocks(chain: Chain, q: np.ndarray) -> dict:
    """The paper's blocks of ``M``: ``M_v`` (body alone), ``M_1`` (arm's share of the 6x6 base
    block), ``M_c`` (6 x n coupling) and ``M_m`` (n x n arm)."""
    M = mass_matrix(chain, q)
    M_v = np.zeros((6, 6))
    M_v[:3, :3] = chain.body_mass * np.eye(3)
    M_v[3:, 3:] = chain.body_inertia
    return {"M_v": M_v, "M_1": M[:6, :6] - M_v, "M_c": M[:6, 6:], "M_m": M[6:, 6:]}


def coriolis_blocks(chain: Chain, q: np.ndarray, xi: np.ndarray) -> dict:
    """The paper's blocks of ``C``: ``C_v`` (body alone), ``C_1``, ``C_2``, ``C_3``, ``C_m``."""
    C = coriolis_matrix(chain, q, xi)
    # The body alone (a free rigid body in body coordinates, CoM at the origin).
    body = Chain(chain.body_mass, chain.body_inertia, (), np.zeros(3))
    C_v = coriolis_matrix(body, np.zeros(0), xi[:6])
    return {"C_v": C_v, "C_1": C[:6, :6] - C_v, "C_2": C[:6, 6:], "C_3": C[6:, :6], "C_m": C[6:, 6:]}


def gravity_blocks(chain: Chain, R: np.ndarray, q: np.ndarray, g: float) -> dict:
    """The paper's blocks of ``G``: ``G_v`` (body weight), ``G_e`` (arm weight on the base
    coordinates) and ``G_m`` (arm weight on the joints)."""
    G = gravity_vector(chain, R, q, g)
    G_v = np.zeros(6)
    G_v[:3] = -chain.body_mass * (R.T @ np.array([0.0, 0.0, -g]))
    return {"G_v": G_v, "G_e": G[:6] - G_v, "G_m": G[6:]}


def nonlinear_effects(chain: Chain, R: np.ndarray, q: np.ndarray, xi: np.ndarray, g: float,
                      kin: ChainKinematics | None = None) -> np.ndarray:
    """``C(q, xi) xi + G(R, q)`` without forming ``C``."""
    if kin is None or kin.Jdot is None:
        kin = chain_kinematics(chain, q, xi)
    h = gravity_vector(chain, R, q, g, kin)
    for frame, I in _body_inertias(chain):
        J, Jd, V = kin.J[frame], kin.Jdot[frame], kin.V[frame]
        h += J.T @ (I @ (Jd @ xi) + crf(V) @ (I @ V))
    return h


def forward_dynamics(chain: Chain, R: np.ndarray, q: np.ndarray, xi: np.ndarray,
                     tau: np.ndarray, g: float) -> np.ndarray:
    """``dxi/dt = M^-1 (tau - C xi - G)``; ``tau`` is the total generalised force, shape (nv,)."""
    kin = chain_kinematics(chain, q, xi)
    M = mass_matrix(chain, q, kin)
    return np.linalg.solve(M, tau - nonlinear_effects(chain, R, q, xi, g, kin))



def tool_jacobian(chain: Chain, q: np.ndarray, kin: ChainKinematics | None = None) -> np.ndarray:
    """``J_t(q)``, shape (3, nv): tool-point velocity (w.r.t. W) in B axes is ``J_t @ xi``."""
    kin = kin or chain_kinematics(chain, q)
    n = chain.n
    K = np.hstack([-skew(chain.tool), np.eye(3)])
    return kin.R_B[n] @ K @ kin.J[n]


def tool_point(chain: Chain, q: np.ndarray, kin: ChainKinematics | None = None) -> np.ndarray:
    """``r_E(q)``: the tool point in B, [m]."""
    kin = kin or chain_kinematics(chain, q)
    n = chain.n
    return kin.r_B[n] + kin.R_B[n] @ chain.tool


def arm_jacobians(chain: Chain, q: np.ndarray, kin: ChainKinematics | None = None):
    """``J_v``, ``J_w`` (3 x n each): the arm's tool-point linear and angular Jacobians in B."""
    kin = kin or chain_kinematics(chain, q)
    n = chain.n
    J_t = tool_jacobian(chain, q, kin)
    J_w = kin.R_B[n] @ kin.J[n][:3, 6:]
    return J_t[:, 6:], J_w


def ee_pose(chain: Chain, p: np.ndarray, R: np.ndarray, q: np.ndarray):
    """EE position in W, rotation ``R_WE`` and ZYX Euler angles."""
    kin = chain_kinematics(chain, q)
    n = chain.n
    R_WE = R @ kin.R_B[n]
    p_E = p + R @ (kin.r_B[n] + kin.R_B[n] @ chain.tool)
    return p_E, R_WE, rot_to_euler(R_WE)


@dataclass
class EEKinematics:
    """EE quantities of eq. (20) at one state."""

    p: np.ndarray          # (3,) EE position in W [m]
    R: np.ndarray          # (3, 3) R_WE
    euler: np.ndarray      # (3,) EE ZYX Euler angles [rad]
    r_E: np.ndarray        # (3,) tool point in B [m]
    R_BE: np.ndarray       # (3, 3)
    J_t: np.ndarray        # (3, nv)
    J_v: np.ndarray        # (3, n)
    J_w: np.ndarray        # (3, n)
    D_E: np.ndarray        # (6, nv)
    dD_E: np.ndarray | None  # (6, nv), time derivative along xi
    rate: np.ndarray | None  # (6,) [dp_E/dt (W); dTheta_E/dt] = D_E @ xi
    dJ_v: np.ndarray | None = None  # (3, n) time derivative of J_v along xi
    dJ_w: np.ndarray | None = None  # (3, n) time derivative of J_w along xi


def arm_ee_kinematics(p, R, xi, R_BE, r_E, J_v, J_w, dJ_v=None, dJ_w=None) -> EEKinematics:
    """The EE quantities of eq. (20) from the arm's terms in B.

    ``D_E = [[R, -R [r_E]x, R J_v], [0, T(Theta_E) R_BE^T, T(Theta_E) R_BE^T J_w]]`` and, given
    ``dJ_v`` and ``dJ_w``, ``dD_E/dt``. Both the readable model (:func:`ee_kinematics`) and the
    controller (on :meth:`FastDynamics.ee_terms`) assemble their EE kinematics here.

    Parameters
    ----------
    p : ndarray (3,), [m]
        Body position in W.
    R : ndarray (3, 3)
        R_WB.
    xi : ndarray (nv,) or None
        Without it, no rates and no ``dD_E``.
    R_BE : ndarray (3, 3)
    r_E : ndarray (3,), [m]
        Tool point in B.
    J_v, J_w : ndarray (3, n)
        Tool-point linear and EE angular Jacobians of the arm, in B.
    dJ_v, dJ_w : ndarray (3, n), optional
        Their time derivatives along ``xi``.
    """
    with_rates = xi is not None
    if not with_rates:
        xi = np.zeros(6 + J_v.shape[1])
        dJ_v = dJ_w = None
    n = J_v.shape[1]
    nv = 6 + n
    R_WE = R @ R_BE
    euler = rot_to_euler(R_WE)
    T = euler_rate_matrix(euler)
    J_t = np.empty((3, nv))
    J_t[:, :3] = np.eye(3)
    J_t[:, 3:6] = -skew(r_E)
    J_t[:, 6:] = J_v
    A = np.empty((3, 3 + n))  # E's angular velocity in B from [omega_B, dq]
    A[:, :3] = np.eye(3)
    A[:, 3:] = J_w
    TRt = T @ R_BE.T
    D = np.zeros((6, nv))
    D[:3] = R @ J_t
    D[3:, 3:] = TRt @ A
    rate = D @ xi
    dD = None
    if dJ_v is not None and dJ_w is not None:
        dq = xi[6:]
        dR = R @ skew(xi[3:6])
        dR_BE = R_BE @ skew(R_BE.T @ (J_w @ dq))
        dJ_t = np.zeros((3, nv))
        dJ_t[:, 3:6] = -skew(J_v @ dq)
        dJ_t[:, 6:] = dJ_v
        dA = np.zeros((3, 3 + n))
        dA[:, 3:] = dJ_w
        dT = euler_rate_matrix_dot(euler, rate[3:])
        dD = np.zeros((6, nv))
        dD[:3] = dR @ J_t + R @ dJ_t
        dD[3:, 3:] = (dT @ R_BE.T + T @ dR_BE.T) @ A + TRt @ dA
    return EEKinematics(p + R @ r_E, R_WE, euler, r_E, R_BE, J_t, J_v, J_w, D, dD,
                        rate if with_rates else None, dJ_v, dJ_w)


def ee_kinematics(chain: Chain, p: np.ndarray, R: np.ndarray, q: np.ndarray,
                  xi: np.ndarray | None = None) -> EEKinematics:
    """EE pose, ``D_E`` of eq. (20) and, given ``xi``, ``dD_E/dt`` and the EE rates."""
    kin = chain_kinematics(chain, q, xi)
    n = chain.n
    R_BE = kin.R_B[n]
    K = np.hstack([-skew(chain.tool), np.eye(3)])
    J_t = R_BE @ K @ kin.J[n]
    r_E = kin.r_B[n] + R_BE @ chain.tool
    J_ang = R_BE @ kin.J[n][:3]
    dJ_v = dJ_w = None
    if xi is not None:
        w_rel = kin.J[n][:3, 6:] @ xi[6:]  # E's angular velocity relative to B, in E axes
        dR_BE = R_BE @ skew(w_rel)
        dJ_v = (dR_BE @ K @ kin.J[n] + R_BE @ K @ kin.Jdot[n])[:, 6:]
        dJ_w = (dR_BE @ kin.J[n][:3] + R_BE @ kin.Jdot[n][:3])[:, 6:]
    return arm_ee_kinematics(p, R, xi, R_BE, r_E, J_t[:, 6:], J_ang[:, 6:], dJ_v, dJ_w)


def energy(chain: Chain, p: np.ndarray, R: np.ndarray, q: np.ndarray, xi: np.ndarray,
           g: float) -> float:
    """Kinetic plus potential energy, [J] (potential zero at z = 0)."""
    kin = chain_kinematics(chain, q)
    M = mass_matrix(chain, q, kin)
    U = 0.0
    for frame, m, c, _ in chain.bodies:
        z = p[2] + (R @ (kin.r_B[frame] + kin.R_B[frame] @ c))[2]
        U += m * g * z
    return 0.5 * xi @ M @ xi + U


def center_of_mass(chain: Chain, q: np.ndarray) -> np.ndarray:
    """Whole-system centre of mass in B, [m]."""
    kin = chain_kinematics(chain, q)
    s = np.zeros(3)
    for frame, m, c, _ in chain.bodies:
        s += m * (kin.r_B[frame] + kin.R_B[frame] @ c)
    return s / chain.total_mass


class ReferenceDynamics:
    """:func:`forward_dynamics` behind the float-sequence interface of ``FastDynamics``.

    Lets the plant run on the readable numpy model, e.g. to hold the fast one against it.
    """

    def __init__(self, chain: Chain, g: float):
        self.chain, self.g = chain, float(g)

    def accel(self, R, q, xi, tau, f_tool_world=(0.0, 0.0, 0.0)):
        R = np.asarray(R, dtype=float).reshape(3, 3)
        q = np.asarray(q, dtype=float)
        Q = np.asarray(tau, dtype=float) + tool_jacobian(self.chain, q).T @ (R.T @ np.asarray(f_tool_world, float))
        return list(forward_dynamics(self.chain, R, q, np.asarray(xi, float), Q, self.g))
