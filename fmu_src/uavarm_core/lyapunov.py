"""The paper's tracking errors and Lyapunov functions V1, V2, V3 and V (eqs. 26-43).

Every controller mode reports these, so that each law is judged by the paper's own measure
(docs/paper_law.md). The code is written on plain floats with :mod:`.scalar` only (no numpy,
no Python ``if`` on data), so the same function runs as the readable reference and inside a
traced control law that is emitted as generated code.

Definitions (the EE pose is ``x_E = [p_E; Theta_E]``, the reference ``x_D = [p_D; Theta_D]``,
``R_WE`` the EE rotation, ``Theta`` the UAV's ZYX Euler angles, ``Theta_r`` a UAV attitude
reference; angle differences wrapped to (-pi, pi]):

    e_p     = [R_WE^T (p_E - p_D); Theta_E - Theta_D]               (eq. 26)
    e_v     = [R_WE^T (v_E - v_D); Theta_E_rate - Theta_D_rate]     (eq. 28)
    r_E     = Lambda e_p + e_v,  Lambda = blkdiag(lam_p I3, lam_att I3)   (eqs. 33-34)
    e_Theta = Theta - Theta_r                                       (eq. 38)
    V1 = 1/2 e_p^T e_p (30),  V2 = 1/2 e_Theta^T e_Theta (37),  V3 = 1/2 r_E^T r_E (41)
    V  = V1 + V2 + V3                                                (eq. 43)

Both errors are actual minus desired, with the position parts in EE axes. ``V`` adds m^2,
rad^2 and (m/s)^2 as the paper does; it is reported without a unit.
"""
from __future__ import annotations

import math

from .scalar import asin, atan2, clamp, cos, select, sin, sqrt
from .scalar import remainder

_TWO_PI = 2.0 * math.pi


def wrap_angle(a):
    """``a`` wrapped to (-pi, pi] [rad].

    ``remainder`` gives [-pi, pi]; the one value it maps to -pi is moved to +pi, so that a
    difference of exactly half a turn has one representation.
    """
    w = remainder(a, _TWO_PI)
    return select(w <= -math.pi, w + _TWO_PI, w)


def _three(name: str, x) -> tuple:
    if len(x) != 3:
        raise ValueError(f"{name} must have 3 entries, got {len(x)}")
    return tuple(x)


def paper_errors(R_WE, p_E, Theta_E, v_E, Theta_E_rate, p_D, Theta_D, v_D, Theta_D_rate,
                 lam_p, lam_att):
    """The paper's EE errors ``e_p`` (eq. 26), ``e_v`` (eq. 28) and ``r_E`` (eq. 33).

    Parameters
    ----------
    R_WE : sequence of 9 floats
        EE rotation E -> W (the paper's ``R_E^I``), row-major.
    p_E, Theta_E : sequences of 3 floats, [m], [rad]
        EE position in W and EE ZYX Euler angles.
    v_E, Theta_E_rate : sequences of 3 floats, [m/s], [rad/s]
        EE velocity in W and EE Euler-angle rates (``x_E_dot``).
    p_D, Theta_D, v_D, Theta_D_rate : sequences of 3 floats
        The desired EE pose and its rate, same units and frames.
    lam_p, lam_att : float, [1/s]
        ``Lambda_1 = lam_p I3`` and ``Lambda_2 = lam_att I3`` (eq. 34).

    Returns
    -------
    e_p, e_v, r_E : tuples of 6 floats
        ``[m, m, m, rad, rad, rad]``, ``[m/s, ..., rad/s, ...]`` and ``[m/s, ..., rad/s, ...]``.
    """
    if len(R_WE) != 9:
        raise ValueError(f"R_WE must be a row-major 3x3 rotation (9 entries), got {len(R_WE)}")
    R = tuple(R_WE)
    p_E, Theta_E, v_E, Theta_E_rate = (_three(n, x) for n, x in (
        ("p_E", p_E), ("Theta_E", Theta_E), ("v_E", v_E), ("Theta_E_rate", Theta_E_rate)))
    p_D, Theta_D, v_D, Theta_D_rate = (_three(n, x) for n, x in (
        ("p_D", p_D), ("Theta_D", Theta_D), ("v_D", v_D), ("Theta_D_rate", Theta_D_rate)))
    dp = [p_E[k] - p_D[k] for k in range(3)]
    dv = [v_E[k] - v_D[k] for k in range(3)]
    # R_WE^T d: column i of R_WE dotted with d (row-major: R[3 k + i]).
    e_pos = [R[i] * dp[0] + R[3 + i] * dp[1] + R[6 + i] * dp[2] for i in range(3)]
    e_vel = [R[i] * dv[0] + R[3 + i] * dv[1] + R[6 + i] * dv[2] for i in range(3)]
    e_att = [wrap_angle(Theta_E[k] - Theta_D[k]) for k in range(3)]
    e_rate = [Theta_E_rate[k] - Theta_D_rate[k] for k in range(3)]
    e_p = tuple(e_pos + e_att)
    e_v = tuple(e_vel + e_rate)
    r_E = tuple([lam_p * e_pos[k] + e_vel[k] for k in range(3)]
                + [lam_att * e_att[k] + e_rate[k] for k in range(3)])
    return e_p, e_v, r_E


def attitude_error(Theta, Theta_r):
    """``e_Theta = Theta - Theta_r`` (eq. 38), each component wrapped to (-pi, pi] [rad]."""
    Theta, Theta_r = _three("Theta", Theta), _three("Theta_r", Theta_r)
    return tuple(wrap_angle(Theta[k] - Theta_r[k]) for k in range(3))


def paper_lyapunov(R_WE, p_E, Theta_E, v_E, Theta_E_rate, p_D, Theta_D, v_D, Theta_D_rate,
                   Theta, Theta_r, lam_p, lam_att):
    """The paper's ``V1`` (eq. 30), ``V2`` (eq. 37), ``V3`` (eq. 41) and ``V`` (eq. 43).

    Parameters
    ----------
    R_WE, p_E, Theta_E, v_E, Theta_E_rate, p_D, Theta_D, v_D, Theta_D_rate, lam_p, lam_att
        As :func:`paper_errors`.
    Theta : sequence of 3 floats, [rad]
        The UAV's ZYX Euler angles.
    Theta_r : sequence of 3 floats, [rad]
        The mode's own UAV attitude reference (eq. 38).

    Returns
    -------
    V1, V2, V3, V : floats
        ``V1 = 1/2 |e_p|^2``, ``V2 = 1/2 |e_Theta|^2``, ``V3 = 1/2 |r_E|^2``, their sum.
    """
    e_p, _, r_E = paper_errors(R_WE, p_E, Theta_E, v_E, Theta_E_rate,
                               p_D, Theta_D, v_D, Theta_D_rate, lam_p, lam_att)
    e_T = attitude_error(Theta, Theta_r)
    V1 = 0.5 * sum_squares(e_p)
    V2 = 0.5 * sum_squares(e_T)
    V3 = 0.5 * sum_squares(r_E)
    return V1, V2, V3, V1 + V2 + V3


def sum_squares(x):
    """``sum(x_k^2)``, accumulated left to right (so a trace repeats the float result)."""
    s = x[0] * x[0]
    for v in x[1:]:
        s = s + v * v
    return s


# ---------------------------------------------------------------------------------------------
# The UAV attitude references Theta_r of the kit's modes (for V2), on the same scalar API.
# ---------------------------------------------------------------------------------------------

def thrust_attitude_reference(F_x, F_y, F_z, psi):
    """``(phi_r, theta_r, psi)``: the roll and pitch that point the thrust axis along the
    desired force ``F`` (W, [N]) at the UAV yaw ``psi`` [rad] (exact ZYX).

    Solves ``Rz(psi) Ry(theta_r) Rx(phi_r) e_z = F / |F|``. Below ``|F| = 1e-9 N`` there is no
    direction to point at, and the reference is level.
    """
    f = sqrt(F_x * F_x + F_y * F_y + F_z * F_z)
    small = f < 1e-9
    f_safe = select(small, 1.0, f)  # both operands of a select are computed: keep them finite
    s, c = sin(psi), cos(psi)
    phi = asin(clamp((F_x * s - F_y * c) / f_safe, -1.0, 1.0))
    theta = atan2(F_x * c + F_y * s, F_z)
    return select(small, 0.0, phi), select(small, 0.0, theta), psi


def rotation_euler(R):
    """ZYX Euler angles ``(phi, theta, psi)`` [rad] of a row-major rotation (9 entries),
    ``theta`` in [-pi/2, pi/2]: the attitude reference of a mode that commands a rotation."""
    if len(R) != 9:
        raise ValueError(f"R must be a row-major 3x3 rotation (9 entries), got {len(R)}")
    return atan2(R[7], R[8]), -asin(clamp(R[6], -1.0, 1.0)), atan2(R[3], R[0])
