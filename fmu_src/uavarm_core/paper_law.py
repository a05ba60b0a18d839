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
The law is numpy: it is not on the kit's speed path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import arm_ee_kinematics, coriolis_matrix
from .lyapunov import attitude_error, paper_errors, paper_lyapunov
from .lyapunov import thrust_attitude_reference as _thrust_attitude
from .paramtools import ParameterError, param
from .rotation import euler_rate_matrix, euler_rate_matrix_dot, quat_to_rot, rot_to_euler, skew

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


def validate_paper_gains(g: PaperGains) -> None:
    """Raise :class:`ParameterError` naming the first gain that is not usable."""
    for name in ("lam_p", "lam_att", "k_p", "k_att", "gamma"):
        v = getattr(g, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
            raise ParameterError(f"paper.{name} = {v!r}: gains must be positive and finite")
    if g.kinematics not in KINEMATICS or float(g.kinematics) != int(g.kinematics):
        raise ParameterError(f"paper.kinematics = {g.kinematics!r}: must be 0 (the paper's D_E) "
                             f"or 1 (exact)")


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
    b = -math.expm1(-gamma * dt)  # 1 - exp(-Gamma dt), accurate for small steps
    return [float(r + e * b + w * b / gamma) for r, e, w in zip(Theta_r, e_Theta, Theta_dot)]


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
