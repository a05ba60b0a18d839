"""The paper's own control law (eqs. 20-53), as the paper writes it, on the kit's model.

This is the ``paper`` mode of the controller (docs/paper_law.md gives the equations, the
readings taken where the paper is ambiguous, and what the law does on the plant). In short:

* EE pose error ``e_p``, velocity error ``e_v`` and filtered error ``r_E = Lambda e_p + e_v``
  (eqs. 26, 28, 33), from :mod:`.lyapunov`, with ``x_E_dot = D_E xi`` (eq. 20);
* the generalised force in R^8 (eq. 52), with ``D_E^+ x_E_dot`` in place of ``xi`` where the
  paper writes it and ``D_E^+ = D_E^T (D_E D_E^T)^-1`` the right inverse::

      tau = (C + D) D_E^+ x_E_dot + G
            + M D_E^+ { x_D_ddot - D_E_dot D_E^+ x_E_dot - blkdiag(R_WE, I3) (K r_E + e_p + Lambda e_v) }

* the UAV attitude reference ``Theta_r_dot = Gamma e_Theta + Theta_dot`` (eq. 53), from
  ``Theta_r(0) = Theta(0)``; it enters neither ``tau`` nor ``u`` (the paper's own algebra);
* the input ``u = B_u^+ tau = tau[2:]``, which drops the two lateral body forces.

``D_E`` is either the paper's as printed (eq. 20: no lever arm, ``T_IF J_omega``; gains
``paper.kinematics = 0``) or the exact map of docs/model.md (``paper.kinematics = 1``).

The law is written twice:

* :func:`paper_step`, one control step on the scalar API of :mod:`.control_law` (plain floats or
  traced scalars, no numpy): the controller's ``paper`` mode runs it as a generated kernel
  (:func:`paper_source`, :class:`uavarm_core.control_law.LawKernel`), the same kernel that a
  native FMU runs as C. Its inputs and outputs follow the layout convention of
  :mod:`.control_law` with :data:`~.control_law.PAPER_GAINS` and
  :data:`~.control_law.PAPER_STATE`;
* :func:`paper_terms`, the same law on numpy matrices (``np.linalg.solve``, the readable model of
  :mod:`.dynamics` for ``C``): the readable reference that :func:`paper_step` is tested against
  (tests/test_paper_law.py) and that the analysis scripts and the ``full_tau`` counterfactual
  of the core loop read the law's intermediate terms from.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import control_law as law
from .control_law import (
    PAPER_COEFFS,
    PAPER_GAINS,
    PAPER_STATE,
    _dot,
    _mm,
    _mmt,
    _mv,
    _norm,
    _sub,
    euler_rate_matrix as euler_rate_matrix_s,
    euler_to_rot as euler_to_rot_s,
    so3_log as so3_log_s,
)
from .dynamics import arm_ee_kinematics, coriolis_matrix
from .fastdyn import ChainConstants, _add3, _add6, _crf, _cross, _force_to_parent, _inertia_times
from .fastdyn import _motion_to_child, _rodrigues
from .lyapunov import attitude_error, paper_errors, paper_lyapunov
from .lyapunov import rotation_euler as rot_to_euler_s
from .lyapunov import thrust_attitude_reference as _thrust_attitude
from .paramtools import ParameterError, Rule, check_rules, finite, integral, param
from .rotation import euler_rate_matrix, euler_rate_matrix_dot, quat_to_rot, rot_to_euler, skew
from .scalar import cos, expm1, select, sin, sqrt, tan

KINEMATICS = {0: "paper", 1: "exact"}


@dataclass
class PaperGains:
    """Gains of the paper's law (eqs. 33-34, 52, 53); the paper gives no numbers.

    The defaults are a set that is stable at hover on this model with the paper's ``D_E``
    (``benchmarks/paper_gain_search.py``, docs/paper_law.md).
    """

    lam_p: float = param(0.5, "1/s", "Lambda_1 = lam_p I3, position block of Lambda in r_E = Lambda e_p + e_v (eq. 34)")
    lam_att: float = param(30.0, "1/s", "Lambda_2 = lam_att I3, attitude block of Lambda (eq. 34)")
    k_p: float = param(2.0, "1/s", "position block of the gain K on r_E (eq. 52)")
    k_att: float = param(30.0, "1/s", "attitude block of the gain K on r_E (eq. 52)")
    gamma: float = param(5.0, "1/s", "Gamma of the UAV attitude reference Theta_r_dot = Gamma e_Theta + Theta_dot (eq. 53)")
    kinematics: int = param(0, "1", "EE velocity map D_E: 0 = the paper's eq. 20 as printed, 1 = exact")


# The gains' rules (paramtools.Rule), in the order they are checked.
PAPER_RULES = tuple(
    [Rule((f"paper.{name}",), lambda v: (v > 0.0, finite(v)),
          f"paper.{name} = {{0}}: gains must be positive and finite")
     for name in ("lam_p", "lam_att", "k_p", "k_att", "gamma")]
    + [Rule(("paper.kinematics",), lambda k: (k >= 0.0, k <= 1.0) + integral(k),
            "paper.kinematics = {0}: must be 0 (the paper's D_E) or 1 (exact)")])


def validate_paper_gains(g: PaperGains) -> None:
    """Raise :class:`ParameterError` naming the first gain that is not usable (:data:`PAPER_RULES`)."""
    check_rules(PAPER_RULES, g, prefix="paper.")


# ---------------------------------------------------------------------------------------------
# The law on scalars: one control step, traced into the controller's kernel.
# ---------------------------------------------------------------------------------------------

def _rows3n(A, J, n):
    """``A J`` as 3 row lists of ``n``, for a flat 3x3 ``A`` and a row-major 3 x n ``J``."""
    return [[A[3 * i] * J[j] + A[3 * i + 1] * J[n + j] + A[3 * i + 2] * J[2 * n + j] for j in range(n)]
            for i in range(3)]


def _skew(v):
    """``[v]x``, flat 3x3."""
    return [0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0]


def euler_rate_matrix_dot_s(e, rate):
    """``dT/dt`` along ``dTheta/dt = rate`` (flat 3x3); :func:`.rotation.euler_rate_matrix_dot`."""
    sp, cp, ct, tt = sin(e[0]), cos(e[0]), cos(e[1]), tan(e[1])
    dphi, dth = rate[0], rate[1]
    sec2 = 1.0 / (ct * ct)
    st = sin(e[1])
    return [0.0, cp * tt * dphi + sp * sec2 * dth, -sp * tt * dphi + cp * sec2 * dth,
            0.0, -sp * dphi, -cp * dphi,
            0.0, cp / ct * dphi + sp * st * sec2 * dth, -sp / ct * dphi + cp * st * sec2 * dth]


def printed_ee_map_s(R, Theta, omega, J_v, J_w, dJ_v, dJ_w, n):
    """:func:`paper_ee_map` on scalars: ``D_E`` and its rate, 6 row lists of ``6 + n`` each."""
    T = euler_rate_matrix_s(Theta)
    dT = euler_rate_matrix_dot_s(Theta, _mv(T, omega))
    dR = _mm(R, _skew(omega))
    RJv, TJw = _rows3n(R, J_v, n), _rows3n(T, J_w, n)
    dRJv, RdJv = _rows3n(dR, J_v, n), _rows3n(R, dJ_v, n)
    dTJw, TdJw = _rows3n(dT, J_w, n), _rows3n(T, dJ_w, n)
    z3 = [0.0, 0.0, 0.0]
    D = ([R[3 * i:3 * i + 3] + z3 + RJv[i] for i in range(3)]
         + [z3 + T[3 * i:3 * i + 3] + TJw[i] for i in range(3)])
    dD = ([dR[3 * i:3 * i + 3] + z3 + [a + b for a, b in zip(dRJv[i], RdJv[i])] for i in range(3)]
          + [z3 + dT[3 * i:3 * i + 3] + [a + b for a, b in zip(dTJw[i], TdJw[i])] for i in range(3)])
    return D, dD


def exact_ee_map_s(m):
    """The exact ``D_E`` (:meth:`.control_law._Model.D_E`) and its rate along ``xi``, as
    :func:`uavarm_core.dynamics.arm_ee_kinematics` writes them, 6 row lists of ``6 + n``.

    ``dD_E[:3] = [dR, -dR [r_E]x - R [J_v dq]x, dR J_v + R dJ_v]`` with ``dR = R [omega]x``;
    ``dD_E[3:] = [0, dTRt, dTRt J_w + TRt dJ_w]`` with ``TRt = T(Theta_E) R_BE^T`` and
    ``dTRt = dT R_BE^T + T dR_BE^T``, ``dR_BE = R_BE [R_BE^T J_w dq]x``.
    """
    n, R, xi = m.n, m.R, m.xi
    D = m.D_E()
    rate = [_dot(D[i], xi) for i in range(6)]
    dq = xi[6:]
    dR = _mm(R, _skew(xi[3:6]))
    Jv_dq = [_dot(m.J_v[k * n:(k + 1) * n], dq) for k in range(3)]
    Jw_dq = [_dot(m.J_w[k * n:(k + 1) * n], dq) for k in range(3)]
    R_BE = m.R_BE
    R_BEt = [R_BE[0], R_BE[3], R_BE[6], R_BE[1], R_BE[4], R_BE[7], R_BE[2], R_BE[5], R_BE[8]]
    dR_BE = _mm(R_BE, _skew(_mv(R_BEt, Jw_dq)))
    top_w = [-(a + b) for a, b in zip(_mm(dR, _skew(m.r_E)), _mm(R, _skew(Jv_dq)))]
    dRJv, RdJv = _rows3n(dR, m.J_v, n), _rows3n(R, m.dJ_v, n)
    T = euler_rate_matrix_s(m.euler_E)
    dT = euler_rate_matrix_dot_s(m.euler_E, rate[3:])
    TRt = _mmt(T, R_BE)
    dTRt = [a + b for a, b in zip(_mmt(dT, R_BE), _mmt(T, dR_BE))]
    dTJw, TdJw = _rows3n(dTRt, m.J_w, n), _rows3n(TRt, m.dJ_w, n)
    z3 = [0.0, 0.0, 0.0]
    dD = ([dR[3 * i:3 * i + 3] + top_w[3 * i:3 * i + 3] + [a + b for a, b in zip(dRJv[i], RdJv[i])]
           for i in range(3)]
          + [z3 + dTRt[3 * i:3 * i + 3] + [a + b for a, b in zip(dTJw[i], TdJw[i])] for i in range(3)])
    return D, dD


def _crm(V, W):
    """``V x W`` (spatial motion cross product)."""
    w, v, a, b = V[:3], V[3:], W[:3], W[3:]
    return _cross(w, a) + _add3(_cross(v, a), _cross(w, b))


def coriolis_times_rec(K: ChainConstants, q, xi, w):
    """``C(q, xi) w`` (6 + n scalars) for the ``C`` of :func:`uavarm_core.dynamics.coriolis_matrix`,
    by one outward and one inward pass (the matrix is never formed).

    That ``C`` is ``sum_k J_k^T (I_k dJ_k + B(I_k, V_k) J_k)`` with ``V_k = J_k xi`` and
    ``B(I, V) W = 1/2 (V x* I W + I (V x W) + W x* I V)``. Outward, frame by frame:
    ``V_i = X_i V_p + S_i dq_i``, ``W_i = X_i W_p + S_i w_i`` (``= J_i w``) and
    ``A_i = X_i A_p + W_i x S_i dq_i`` (``= dJ_i w``, from ``dJ_i = X_i dJ_p - (S_i dq_i) x J_i``;
    the base's ``J_0`` is constant), then ``f_i = I_i A_i + B(I_i, V_i) W_i``; inward, as
    :func:`uavarm_core.fastdyn.bias_force_rec`, ``tau_i = S_i^T f_i``, ``f_p += X_i^T f_i``.
    With ``w = xi`` it is ``C xi``, the bias force without gravity.
    """
    n = K.n

    def force(I, A, V, W):
        IW, IV = _inertia_times(I, W), _inertia_times(I, V)
        b = [x + y + z for x, y, z in zip(_crf(V, IW), _inertia_times(I, _crm(V, W)), _crf(W, IV))]
        return _add6(_inertia_times(I, A), [0.5 * x for x in b])

    V = [xi[3], xi[4], xi[5], xi[0], xi[1], xi[2]]
    W = [w[3], w[4], w[5], w[0], w[1], w[2]]
    A = [0.0] * 6
    f = [force(K.inertia[0], A, V, W)]
    Rjs = [None]
    for i in range(n):
        Rj = _rodrigues(K.K[i], K.K2[i], q[i])
        a, dq, wq = K.axis[i], xi[6 + i], w[6 + i]
        sJ = [a[0] * dq, a[1] * dq, a[2] * dq]
        V = _motion_to_child(Rj, K.offset[i], V)
        V = _add3(V[:3], sJ) + V[3:]
        W = _motion_to_child(Rj, K.offset[i], W)
        W = _add3(W[:3], [a[0] * wq, a[1] * wq, a[2] * wq]) + W[3:]
        A = _add6(_motion_to_child(Rj, K.offset[i], A), _cross(W[:3], sJ) + _cross(W[3:], sJ))
        Rjs.append(Rj)
        f.append(force(K.inertia[i + 1], A, V, W))
    tau = [None] * n
    for i in range(n, 0, -1):
        a, fi = K.axis[i - 1], f[i]
        tau[i - 1] = a[0] * fi[0] + a[1] * fi[1] + a[2] * fi[2]
        f[i - 1] = _add6(f[i - 1], _force_to_parent(Rjs[i], K.offset[i - 1], fi))
    f0 = f[0]
    return f0[3:] + f0[:3] + tau


def cholesky(A):
    """Lower-triangular ``L`` (row lists) with ``A = L L^T``, for a symmetric positive-definite
    ``A`` (row lists; only its lower triangle is read)."""
    n = len(A)
    L = [[0.0] * n for _ in range(n)]
    for j in range(n):
        s = A[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        d = sqrt(s)
        L[j][j] = d
        for i in range(j + 1, n):
            s = A[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / d
    return L


def cholesky_solve(L, b):
    """``x`` with ``L L^T x = b`` (:func:`cholesky`'s ``L``)."""
    n = len(L)
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [None] * n
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return x


def right_inverse_times(D, L, b):
    """``D^+ b = D^T (D D^T)^-1 b`` (nv scalars) for ``D`` (6 row lists) and ``L`` the Cholesky
    factor of ``D D^T`` (reading A8 of eq. 24: ``D D^+ = I6``)."""
    y = cholesky_solve(L, b)
    return [_dot([D[k][j] for k in range(6)], y) for j in range(len(D[0]))]


def paper_step(K: ChainConstants, g, values):
    """One step of the paper's law on scalars (floats, or traced).

    Parameters
    ----------
    K : ChainConstants
        The controller's model of the chain (numbers or traced constants).
    g : float, [m/s2]
    values : list
        The flat inputs in the layout of :mod:`.control_law`: the measurement, the reference,
        :data:`~.control_law.PAPER_STATE` (``Theta_r`` [rad] and its ready flag), then
        :data:`~.control_law.PAPER_GAINS` (``k_p``, ``k_att`` [1/s], ``gamma`` [1/s],
        ``kinematics`` 0 or 1), :data:`~.control_law.SHARED_PARAMS` (drag and joint friction
        for ``D``, ``paper.lam_p`` and ``paper.lam_att`` for ``Lambda``, the step ``dt`` [s]).

    Returns
    -------
    list
        ``u (4 + n)`` (``tau[2:]``), :data:`~.control_law.DIAGNOSTICS`, the state as the step
        starts (``Theta_r``, 1.0: ``Theta_r = Theta`` on the first step) and the state after
        ``dt`` with the inputs held (:func:`advance_attitude_reference`, 1.0).
    """
    n = K.n
    law.require_roll_tilt(K, "paper (mode 1)")
    meas, ref, st, gp, sp, co = law._unpack(values, n, PAPER_STATE, PAPER_GAINS, PAPER_COEFFS,
                                            law.arm_friction_gains(n))
    m = law._Model(K, g, meas)
    R, xi, nv = m.R, m.xi, m.nv
    omega = meas["omega"]
    Theta = list(rot_to_euler_s(R))
    Theta_dot = _mv(euler_rate_matrix_s(Theta), omega)

    # D_E of paper.kinematics and its rate (eqs. 20, 46): both traced, one chosen per run.
    exact = gp["kinematics"] > 0.5
    D_p, dD_p = printed_ee_map_s(R, Theta, omega, m.J_v, m.J_w, m.dJ_v, m.dJ_w, n)
    D_x, dD_x = exact_ee_map_s(m)
    D = [[select(exact, a, b) for a, b in zip(rx, rp)] for rx, rp in zip(D_x, D_p)]
    dD = [[select(exact, a, b) for a, b in zip(rx, rp)] for rx, rp in zip(dD_x, dD_p)]
    x_dot = [_dot(D[i], xi) for i in range(6)]                                   # eq. 20
    lam_p, lam_att = sp["paper.lam_p"], sp["paper.lam_att"]
    e_p, e_v, r_E = paper_errors(m.R_WE, m.p_E, m.euler_E, x_dot[:3], x_dot[3:], ref["p"],
                                 ref["euler"], ref["v"], ref["euler_rate"], lam_p, lam_att)  # eqs. 26, 28, 33

    # D^+ = D^T (D D^T)^-1 through one Cholesky factor of the 6x6 D D^T (eq. 24, reading A8).
    DDt = [[_dot(D[i], D[j]) if j <= i else None for j in range(6)] for i in range(6)]
    L = cholesky(DDt)
    xi_hat = right_inverse_times(D, L, x_dot)                                    # eq. 23
    Lam = [lam_p] * 3 + [lam_att] * 3
    Kg = [gp["k_p"]] * 3 + [gp["k_att"]] * 3
    fb = [Kg[i] * r_E[i] + e_p[i] + Lam[i] * e_v[i] for i in range(6)]
    back = _mv(m.R_WE, fb[:3]) + fb[3:]                                          # blkdiag(R_WE, I3)
    x_D_ddot = ref["a"] + ref["euler_acc"]
    rhs = [x_D_ddot[i] - _dot(dD[i], xi_hat) - back[i] for i in range(6)]
    acc = right_inverse_times(D, L, rhs)
    C_xi = coriolis_times_rec(K, m.q, xi, xi_hat)
    damp = [sp["drag.lin.x"], sp["drag.lin.y"], sp["drag.lin.z"], sp["drag.rot.x"], sp["drag.rot.y"],
            sp["drag.rot.z"]] + co.get("friction", [sp["arm.friction"]] * n)
    G = m.gravity()
    tau = [C_xi[i] + damp[i] * xi_hat[i] + G[i] + _dot(m.M[i], acc) for i in range(nv)]  # eq. 52
    u = tau[2:]                                                                  # B_u^+ tau (eq. 3)

    # Theta_r (eq. 53): Theta on the first step, then advanced exactly over the held step.
    Theta_r = law._reset(st["theta_r.ready"][0], st["theta_r"], Theta)
    e_Theta = list(attitude_error(Theta, Theta_r))
    Theta_r_next = advance_attitude_reference(Theta_r, e_Theta, Theta_dot, gp["gamma"], sp["dt"])
    V1, V2, V3, V = law.lyapunov_terms(m, ref, Theta_r, lam_p, lam_att)
    err_pos = _norm(_sub(ref["p"], m.p_E))
    err_att = _norm(so3_log_s(_mmt(euler_to_rot_s(ref["euler"]), m.R_WE)))
    return u + [V, err_pos, err_att, V1, V2, V3] + Theta_r + [1.0] + Theta_r_next + [1.0]


def paper_source(K: ChainConstants, g: float, gains):
    """The paper step as a :class:`~uavarm_core.codegen.KernelSource` ``paper_step(x)`` with the
    constants ``chain`` and ``gains``: :func:`uavarm_core.control_law.law_source` of ``"paper"``
    (the ``kinematics`` slot of ``gains`` is traced even when it is 0, so the kernel serves
    both ``D_E``)."""
    return law.law_source(K, g, "paper", gains)


# ---------------------------------------------------------------------------------------------
# The readable reference on numpy (and the terms the analysis reads).
# ---------------------------------------------------------------------------------------------

def right_inverse(D: np.ndarray) -> np.ndarray:
    """``D^+ = D^T (D D^T)^-1`` (reading A8 of eq. 24), shape (nv, 6): ``D D^+ = I6``.

    The printed ``(D^T D)^-1 D^T`` cannot be evaluated: ``D^T D`` is 8x8 of rank 6.
    """
    return np.linalg.solve(D @ D.T, D).T


def damping_matrix(params, n: int) -> np.ndarray:
    """The model's ``D`` of eq. (2) in still air, shape (6 + n, 6 + n): body linear and
    rotational drag, then the viscous friction of each of the ``n`` joints."""
    d = params.drag
    return np.diag([d.lin.x, d.lin.y, d.lin.z, d.rot.x, d.rot.y, d.rot.z] + [params.arm.friction] * n)


def paper_ee_map(R: np.ndarray, Theta: np.ndarray, omega: np.ndarray, J_v: np.ndarray,
                 J_w: np.ndarray, dJ_v: np.ndarray, dJ_w: np.ndarray):
    """The paper's ``D_E`` (eq. 20 as printed) and its rate (eq. 46).

    ``D_E = [[R_IF, 0, R_IF J_v], [0, T_IF, T_IF J_w]]`` with ``T_IF = T(Theta)`` the UAV's
    Euler-rate matrix (readings A6 main and A7: no lever arm). Its rate is the product rule
    (A12) with exact ``dJ_v``, ``dJ_w`` (A13): ``[[R S(omega), 0, R S(omega) J_v + R dJ_v],
    [0, dT, dT J_w + T dJ_w]]``.

    Parameters
    ----------
    R : ndarray (3, 3)
        ``R_WB``.
    Theta : ndarray (3,), [rad]
        UAV ZYX Euler angles.
    omega : ndarray (3,), [rad/s]
        Body angular velocity in B.
    J_v, J_w, dJ_v, dJ_w : ndarray (3, n)
        The arm's tool-point linear and EE angular Jacobians in B and their rates.

    Returns
    -------
    D_E, dD_E : ndarray (6, 6 + n)
    """
    n = J_v.shape[1]
    T = euler_rate_matrix(Theta)
    dT = euler_rate_matrix_dot(Theta, T @ omega)
    dR = R @ skew(omega)
    D = np.zeros((6, 6 + n))
    D[:3, :3] = R
    D[:3, 6:] = R @ J_v
    D[3:, 3:6] = T
    D[3:, 6:] = T @ J_w
    dD = np.zeros((6, 6 + n))
    dD[:3, :3] = dR
    dD[:3, 6:] = dR @ J_v + R @ dJ_v
    dD[3:, 3:6] = dT
    dD[3:, 6:] = dT @ J_w + T @ dJ_w
    return D, dD


@dataclass
class PaperTerms:
    """Everything the paper's law computes at one state (units as in docs/paper_law.md).

    Attributes
    ----------
    R : (3, 3) ``R_WB``; Theta : (3,) UAV Euler angles [rad]; Theta_dot : (3,) their rates
    xi : (8,) measured generalised velocity; ee : EEKinematics (exact, with ``dD_E``)
    D_E, dD_E : (6, 8) the map of ``paper.kinematics`` and its rate
    D_pinv : (8, 6) its right inverse; x_E_dot : (6,) ``D_E xi``; xi_hat : (8,) ``D_E^+ x_E_dot``
    e_p, e_v, r_E : (6,) eqs. 26, 28, 33; M, C, D, G : model terms
    tau : (8,) eq. 52; u : (6,) ``B_u^+ tau``
    Theta_r : (3,) the attitude reference used; e_Theta : (3,) ``Theta - Theta_r`` wrapped
    Theta_r_dot : (3,) eq. 53
    """

    R: np.ndarray
    Theta: np.ndarray
    Theta_dot: np.ndarray
    xi: np.ndarray
    ee: object
    D_E: np.ndarray
    dD_E: np.ndarray
    D_pinv: np.ndarray
    x_E_dot: np.ndarray
    xi_hat: np.ndarray
    e_p: np.ndarray
    e_v: np.ndarray
    r_E: np.ndarray
    M: np.ndarray
    C: np.ndarray
    D: np.ndarray
    G: np.ndarray
    tau: np.ndarray
    u: np.ndarray
    Theta_r: np.ndarray
    e_Theta: np.ndarray
    Theta_r_dot: np.ndarray


def paper_terms(params, chain, fast, meas, ref, Theta_r=None) -> PaperTerms:
    """The paper's law at one measurement (eqs. 20-53).

    Parameters
    ----------
    params : ControllerParams
        Gains ``params.paper`` and the controller's copy of the model.
    chain : Chain
        The arm (``arm_chain(params)``).
    fast : FastDynamics
        Model terms of ``chain``.
    meas : Measurement
        ``p`` (3,) [m], ``quat`` (4,), ``v``, ``omega`` (3,) in B, ``q``, ``dq`` (n,).
    ref : Reference
        EE reference ``p, euler, v, euler_rate, a, euler_acc`` (3,) each.
    Theta_r : ndarray (3,), optional, [rad]
        The integrated attitude reference; ``None`` at the start, where ``Theta_r = Theta``.
    """
    g = params.paper
    R = quat_to_rot(meas.quat / np.linalg.norm(meas.quat))
    Rf = R.ravel()
    xi = np.concatenate([meas.v, meas.omega, meas.dq])
    Theta = rot_to_euler(R)
    Theta_dot = euler_rate_matrix(Theta) @ meas.omega
    t = fast.ee_terms(Rf, meas.p, meas.q, xi)
    ee = arm_ee_kinematics(meas.p, R, xi, t["R_BE"], t["r_E"], t["J_v"], t["J_w"], t["dJ_v"], t["dJ_w"])
    if int(g.kinematics) == 1:
        D_E, dD_E = ee.D_E, ee.dD_E
    else:
        D_E, dD_E = paper_ee_map(R, Theta, meas.omega, t["J_v"], t["J_w"], t["dJ_v"], t["dJ_w"])
    x_E_dot = D_E @ xi                                                      # eq. 20
    e_p, e_v, r_E = (np.array(a) for a in paper_errors(
        ee.R.ravel().tolist(), ee.p.tolist(), ee.euler.tolist(), x_E_dot[:3].tolist(),
        x_E_dot[3:].tolist(), ref.p.tolist(), ref.euler.tolist(), ref.v.tolist(),
        ref.euler_rate.tolist(), g.lam_p, g.lam_att))                      # eqs. 26, 28, 33
    D_pinv = right_inverse(D_E)                                             # eq. 24, reading A8
    xi_hat = D_pinv @ x_E_dot                                               # eq. 23
    M = fast.mass_matrix(meas.q)
    C = coriolis_matrix(chain, np.asarray(meas.q, float), xi)
    Dm = damping_matrix(params, chain.n)
    G = fast.gravity(Rf, meas.q)
    Lam = np.repeat([g.lam_p, g.lam_att], 3)
    K = np.repeat([g.k_p, g.k_att], 3)
    fb = K * r_E + e_p + Lam * e_v
    back = np.concatenate([ee.R @ fb[:3], fb[3:]])                          # blkdiag(R_WE, I3)
    x_D_ddot = np.concatenate([ref.a, ref.euler_acc])
    tau = (C + Dm) @ xi_hat + G + M @ (D_pinv @ (x_D_ddot - dD_E @ xi_hat - back))  # eq. 52
    u = tau[2:].copy()                                                      # B_u^+ tau (eq. 3)
    Th_r = Theta.copy() if Theta_r is None else np.asarray(Theta_r, float)
    e_Theta = np.array(attitude_error(Theta.tolist(), Th_r.tolist()))
    Theta_r_dot = g.gamma * e_Theta + Theta_dot                            # eq. 53
    return PaperTerms(R, Theta, Theta_dot, xi, ee, D_E, dD_E, D_pinv, x_E_dot, xi_hat, e_p, e_v,
                      r_E, M, C, Dm, G, tau, u, Th_r, e_Theta, Theta_r_dot)


def advance_attitude_reference(Theta_r, e_Theta, Theta_dot, gamma: float, dt: float) -> list:
    """``Theta_r`` after ``dt`` of eq. (53), exactly for ``Theta`` and ``Theta_dot`` held.

    With ``e = Theta - Theta_r`` and the input held, ``de/dt = -Gamma e - Theta_dot``, so
    ``Theta_r(dt) = Theta_r + e (1 - a) + Theta_dot (1 - a) / Gamma`` with ``a = exp(-Gamma dt)``.
    The result does not depend on how a run is cut into steps of held input.
    """
    b = -expm1(-gamma * dt)  # 1 - exp(-Gamma dt), accurate for small steps
    return [r + e * b + w * b / gamma for r, e, w in zip(Theta_r, e_Theta, Theta_dot)]


def report_lyapunov(ee, ref, Theta, Theta_r, gains: PaperGains) -> tuple[float, float, float, float]:
    """``(V1, V2, V3, V)`` (eqs. 30, 37, 41, 43) that every mode reports.

    The EE rate is the exact one (``ee.rate``), whatever ``D_E`` a law uses, so that all modes
    are measured alike; ``Theta_r`` is the mode's own UAV attitude reference.
    """
    return paper_lyapunov(ee.R.ravel().tolist(), ee.p.tolist(), ee.euler.tolist(),
                          ee.rate[:3].tolist(), ee.rate[3:].tolist(), ref.p.tolist(),
                          ref.euler.tolist(), ref.v.tolist(), ref.euler_rate.tolist(),
                          [float(a) for a in Theta], [float(a) for a in Theta_r],
                          gains.lam_p, gains.lam_att)


def thrust_attitude_reference(F_d: np.ndarray, psi: float) -> np.ndarray:
    """``[phi_r, theta_r, psi]`` (3,), [rad]: the roll and pitch that point the thrust axis
    along ``F_d`` (W, [N]) at the yaw ``psi``; :func:`.lyapunov.thrust_attitude_reference`.

    This is the UAV attitude reference of a law that tilts its thrust towards a desired force
    (the coordinated mode).
    """
    return np.array(_thrust_attitude(float(F_d[0]), float(F_d[1]), float(F_d[2]), float(psi)))


class LateralForceDynamics:
    """A forward-dynamics backend that adds held lateral body forces ``[tau_1, tau_2]``.

    It lets the core loop apply the paper's ``tau`` in full, as if the body had lateral
    thrusters: the assumption of the paper's proof (docs/paper_law.md, the counterfactual).
    It exists for that analysis only; no FMU uses it.

    Parameters
    ----------
    inner : object
        The plant's backend (``accel(R, q, xi, tau, f_tool_world)``).
    """

    def __init__(self, inner):
        self.inner = inner
        self.force = (0.0, 0.0)  # [N] along x_B, y_B, held over the next plant step

    def accel(self, R, q, xi, tau, f_tool_world=(0.0, 0.0, 0.0)):
        tau = list(tau)
        tau[0] += self.force[0]
        tau[1] += self.force[1]
        return self.inner.accel(R, q, xi, tau, f_tool_world)
