"""The coordinated, decoupled and paper control laws as one scalar function each: one control step.

A control step reads the measurement, the EE reference, the law's states, its gains and the
filter coefficients for the step ``dt``, and returns the control input, the diagnostics, the
states as the step starts (after a first-call reset) and the states advanced over ``dt``. It is
written on the float API of :mod:`.scalar` (lists of scalars, :func:`~.scalar.select` for every
data-dependent choice, no numpy), and it calls the traceable model recursions of
:mod:`.fastdyn` (``mass_matrix_rec``, ``bias_force_rec``, ``ee_terms_rec``, ``com_body_rec``,
``tool_point_body_rec``), so one trace covers the whole step:

* on floats (:func:`coordinated_step`, :func:`decoupled_step` called with floats) it is the
  readable reference of the law;
* traced, it becomes straight-line generated code (Python or C), bit for bit the same floats.

What each law does is in docs/controller.md (the paper's law: docs/paper_law.md, written in
:mod:`.paper_law` from this module's pieces); :class:`uavarm_core.controller.Controller` packs
the inputs (:meth:`~uavarm_core.controller.Controller.kernel_inputs`), runs a step and unpacks
it; :class:`LawKernel` gives the step as a generated kernel.

Layouts (flat lists; ``n`` joints, ``S`` the law's state size), in this order:

* run-time inputs (:func:`state_input_size`): the measurement ``p (3), quat (4), v (3),
  omega (3), q (n), dq (n)``, the reference ``p, euler, v, euler_rate, a, euler_acc`` (3 each),
  the state (:data:`COORD_STATE`, :data:`DECOUPLED_STATE` or :data:`PAPER_STATE`);
* the gain vector, constant over a run (the kernel's constant ``gains``): the mode's gains
  (:data:`COORD_GAINS`, :data:`DECOUPLED_GAINS` or :data:`PAPER_GAINS`), the shared scalars :data:`SHARED_PARAMS`
  (ending with the step ``dt``) and the filter coefficients for ``dt`` (:data:`COORD_COEFFS`
  or :data:`DECOUPLED_COEFFS`: exact transition matrices of the command filters, row-major,
  and the low-pass factor; the paper law has none).
  For an arm of ``n`` joints the gain vector may end with an arm tail, after the
  coefficients: for the coordinated law :func:`coord_arm_gains`, ``posture.kp (1/s2),
  posture.kd (1/s), posture.limit_margin (rad), q_neutral (n), q_lower (n), q_upper (n)
  (rad, +-inf for a continuous joint), friction (n) (N.m.s/rad)``; for the decoupled and
  paper laws :func:`arm_friction_gains`, ``friction (n)``. The tail is optional for the
  roll-tilt wrist (the laws then read only its ``friction``, in place of ``arm.friction`` for
  every joint: with every entry equal to ``arm.friction`` the result is bit for bit the one
  without the tail) and required for any other arm in the coordinated law;
* outputs: ``u (4 + n)``, :data:`DIAGNOSTICS`, the state at the start of the step (``S``) and
  the state after the step (``S``).

The model's numbers (masses, inertias, lengths, ``g``) are the chain's constants
(:class:`~uavarm_core.fastdyn.ChainConstants`), the kernel's constant ``chain``.

Which arm: the coordinated law has a closed form for the default roll-tilt wrist (two joints
about ``x_B`` then ``y``, :func:`is_roll_tilt`, decided at trace time from the chain's
constant axes) and a general path for every other arm of ``n >= 2`` joints (iterative
nominal inverse kinematics, :func:`nominal_posture`, and a posture task in the null space of
the EE attitude rows, :func:`_rotational_accelerations_general`); ``n < 2`` is refused. The
decoupled and paper laws serve the roll-tilt wrist only (:func:`require_roll_tilt`).
"""
from __future__ import annotations

import math

from . import codegen
from .fastdyn import (
    ChainConstants,
    _rodrigues,
    bias_force_rec,
    com_body_rec,
    ee_terms_rec,
    mass_matrix_rec,
    tool_point_body_rec,
)
from .lyapunov import paper_lyapunov, thrust_attitude_reference
from .lyapunov import rotation_euler as rot_to_euler
from .scalar import atan2, clamp, cos, fmax, fmin, remainder, select, sin, sqrt, tan

TWO_PI = 2.0 * math.pi
# Below this norm a direction is left as it is instead of normalised.
UNIT_EPS = 1e-12
# so3_log switches to its small-angle and near-pi forms this close to 0 and pi [rad].
LOG_EPS = 1e-6

# Names once: the layouts of the kernel's flat inputs and outputs.
REF_FIELDS = ("p", "euler", "v", "euler_rate", "a", "euler_acc")
COORD_GAINS = ("pos_kp", "pos_kd", "pos_ki", "pos_i_max", "pos_err_max", "vel_err_max",
               "tilt_max", "lift_min", "offset_corr_max", "tilt_kp", "tilt_kd", "att_kp", "att_kd")
DECOUPLED_GAINS = ("kx", "kv", "ki", "i_max", "kR", "kW", "joint_kp", "joint_kd")
# Model scalars the law uses besides the chain's constants (which hold g and the total mass),
# the paper's Lambda for V, and the step.
SHARED_PARAMS = ("drag.lin.x", "drag.lin.y", "drag.lin.z", "drag.rot.x",
                 "drag.rot.y", "drag.rot.z", "arm.friction", "body.I.xx", "body.I.yy",
                 "body.I.zz", "paper.lam_p", "paper.lam_att", "dt")
# (name, size) of the states; a "ready" flag is 1.0 once its filter has been reset.
COORD_STATE = (("offset.y", 3), ("offset.dy", 3), ("offset.ddy", 3),
               ("offset1.y", 3), ("offset1.dy", 3), ("offset1.ddy", 3),
               ("tilt.y", 3), ("tilt.dy", 3), ("tilt.ddy", 3),
               ("corr.y", 3), ("integral", 3),
               ("offset.ready", 1), ("tilt.ready", 1), ("corr.ready", 1))
DECOUPLED_STATE = (("pose.y", 4), ("pose.dy", 4), ("pose.ddy", 4), ("integral", 3),
                   ("pose.ready", 1))
COORD_COEFFS = (("offset.Phi", 9), ("offset1.Phi", 9), ("tilt.Phi", 9), ("corr.a", 1))
DECOUPLED_COEFFS = (("pose.Phi", 9),)
DIAGNOSTICS = ("V", "err_pos", "err_att", "V1", "V2", "V3")
# The paper's law (:mod:`.paper_law`): its gains besides Lambda (in SHARED_PARAMS), its one
# state Theta_r of eq. 53 with its "ready" flag, no filter coefficients.
PAPER_GAINS = ("k_p", "k_att", "gamma", "kinematics")
PAPER_STATE = (("theta_r", 3), ("theta_r.ready", 1))
PAPER_COEFFS = ()


def coord_arm_gains(n: int) -> tuple:
    """(name, size) of the coordinated gain vector's arm tail for ``n`` joints: the posture
    task's gains, the joints' neutral posture and limits [rad] (+-inf for a continuous joint)
    and the viscous friction of each joint [N.m.s/rad]. Required for an arm other than the
    roll-tilt wrist; optional for the roll-tilt wrist, which then reads only ``friction``."""
    return (("posture.kp", 1), ("posture.kd", 1), ("posture.limit_margin", 1),
            ("q_neutral", n), ("q_lower", n), ("q_upper", n), ("friction", n))


def arm_friction_gains(n: int) -> tuple:
    """(name, size) of the decoupled and paper gain vectors' optional arm tail: the friction
    of each joint [N.m.s/rad] (without it every joint has the scalar ``arm.friction``)."""
    return (("friction", n),)


# The general coordinated path (arms other than the roll-tilt wrist, docs/controller.md).
# Damped Gauss-Newton iterations of the nominal inverse kinematics (offset_nominal); the
# warm start is the neutral posture at the body rotation nearest R_d (pass 0) or pass 0's
# answer (pass 1): both are functions of the reference alone, whether or not the iterations
# have converged (a warm start from the measurement would feed the measured joints into the
# predicted offset wherever they have not).
IK_ITERATIONS = 4
# Damping lambda^2 of the inverse kinematics' 3x3 solve [rad^2].
IK_DAMPING = 1e-6
# Largest change of (yaw, q) in one iteration [rad].
IK_STEP_MAX = 0.5
# The joint-limit zone (limit_force): its cost's gradient is LIMIT_STIFFNESS d^2 / margin,
# d the depth of q inside the margin next to a limit smoothed over LIMIT_SMOOTHING margin
# (smooth_depth), so that the cost is smooth to every order. The predicted offset is
# differentiated four times before it reaches the CoM loop (pass 0's filter gives its second
# derivative, which tilts pass 1's thrust; pass 1's filter differentiates that twice more): a
# zone whose curvature grows within a few hundredths of a radian (the earlier cubic zone, 100
# times as stiff, or this one smoothed over less than the margin) bends the nominal posture
# within a few milliseconds as the reference enters it, and that kick diverged the loop
# (docs/controller.md). Stiffness 10 keeps a joint inside half its margin where the neutral
# split would take it 0.1 rad past the margin's start.
LIMIT_STIFFNESS = 10.0
LIMIT_SMOOTHING = 1.0
# Smallest joint-limit margin the posture cost divides by [rad].
MARGIN_MIN = 1e-6
# Damping of the rotational-acceleration solve, relative to the trace of A W^-1 A^T (small:
# with POSTURE_GROWTH the metric spans four decades, and the damping must stay below the
# smallest direction's eigenvalue).
ACC_DAMPING = 1e-12
# Weight of the body yaw in the metric W = diag(YAW_WEIGHT, joint curvatures) of both the
# inverse kinematics and the rotational-acceleration solve. The yaw has no posture cost; a small
# weight lets the minimum-norm motion move it as the posture-optimal solution does, so that
# the null-space posture task has little to correct.
YAW_WEIGHT = 0.01
# An infinite joint limit enters the generated kernel (whose constants must be finite) as
# this number, with the same effect: no limit zone.
LIMIT_INF = 1e300
# Joint i's posture cost (and so its weight in the metric W) is POSTURE_GROWTH**i times joint
# 0's: a body tilt is taken up by the joints nearest the body. With equal weights the nominal
# posture split a body pitch between all the joints about y, so the tool swung with the body by
# the depth of the last of them (arm3: 0.156 m/rad, arm4: 0.256 m/rad of thrust tilt), and the
# offset prediction's two passes amplified that on every fast reference (docs/controller.md).
POSTURE_GROWTH = 10.0


def layout_size(layout) -> int:
    return sum(size for _, size in layout)


def split(values, layout) -> dict:
    """``values`` cut into the named pieces of ``layout`` (``(name, size)`` pairs)."""
    out, k = {}, 0
    for name, size in layout:
        out[name] = list(values[k:k + size])
        k += size
    return out


def join(pieces, layout) -> list:
    """The flat list of ``layout``'s named pieces, as floats: :func:`split`'s inverse."""
    out = []
    for name, size in layout:
        piece = [float(x) for x in pieces[name]]
        if len(piece) != size:
            raise ValueError(f"{name} has {len(piece)} values; the layout gives it {size}")
        out += piece
    return out


# ---------------------------------------------------------------------------------------------
# Small vector algebra on lists of scalars; 3x3 matrices are flat row-major 9-lists.
# ---------------------------------------------------------------------------------------------

def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    s = a[0] * b[0]
    for k in range(1, len(a)):
        s = s + a[k] * b[k]
    return s


def _norm(a):
    return sqrt(_dot(a, a))


def _add(a, b):
    return [x + y for x, y in zip(a, b)]


def _sub(a, b):
    return [x - y for x, y in zip(a, b)]


def _scale(s, a):
    return [s * x for x in a]


def _mv(M, v):
    """``M v`` for a flat 3x3 ``M``."""
    return [M[0] * v[0] + M[1] * v[1] + M[2] * v[2],
            M[3] * v[0] + M[4] * v[1] + M[5] * v[2],
            M[6] * v[0] + M[7] * v[1] + M[8] * v[2]]


def _mtv(M, v):
    """``M^T v`` for a flat 3x3 ``M``."""
    return [M[0] * v[0] + M[3] * v[1] + M[6] * v[2],
            M[1] * v[0] + M[4] * v[1] + M[7] * v[2],
            M[2] * v[0] + M[5] * v[1] + M[8] * v[2]]


def _mm(A, B):
    """``A B``, flat 3x3."""
    return [A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j]
            for i in range(3) for j in range(3)]


def _mmt(A, B):
    """``A B^T``, flat 3x3."""
    return [A[3 * i] * B[3 * j] + A[3 * i + 1] * B[3 * j + 1] + A[3 * i + 2] * B[3 * j + 2]
            for i in range(3) for j in range(3)]


def _col(M, j):
    return [M[j], M[3 + j], M[6 + j]]


def _columns(c0, c1, c2):
    """The flat 3x3 matrix with columns ``c0, c1, c2``."""
    return [c0[0], c1[0], c2[0], c0[1], c1[1], c2[1], c0[2], c1[2], c2[2]]


def _jac_times(J, dq, n):
    """``J dq`` for a 3 x n row-major ``J``."""
    return [_dot(J[k * n:(k + 1) * n], dq) for k in range(3)]


def unit(v):
    """``v / |v|``; ``v`` itself when ``|v| <= UNIT_EPS``."""
    nv = _norm(v)
    big = nv > UNIT_EPS
    d = select(big, nv, 1.0)
    return [select(big, x / d, x) for x in v]


def clip_norm(v, limit):
    """``v`` scaled down to the norm ``limit`` when it is longer."""
    nv = _norm(v)
    over = nv > limit
    k = limit / select(over, nv, 1.0)
    return [select(over, x * k, x) for x in v]


def acos(c):
    """``arccos c`` for ``c`` in [-1, 1], from the functions the generated code has.

    ``1 - c`` and ``1 + c`` are exact where they matter (Sterbenz), so this is as accurate as
    the C library's ``acos`` to about one rounding.
    """
    return atan2(sqrt((1.0 - c) * (1.0 + c)), c)


# ---------------------------------------------------------------------------------------------
# Rotations (docs/model.md conventions: R = Rz(psi) Ry(theta) Rx(phi), quaternion (w, x, y, z)).
# ---------------------------------------------------------------------------------------------

def quat_to_rot(quat):
    """``R_WB`` (flat 3x3) of the normalised ``quat``; a zero quaternion gives the identity."""
    n = _norm(quat)
    d = select(n > 0.0, n, 1.0)
    w, x, y, z = quat[0] / d, quat[1] / d, quat[2] / d, quat[3] / d
    return [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]


def euler_to_rot(e):
    """``Rz(psi) Ry(theta) Rx(phi)`` (eq. 12), flat 3x3."""
    cf, sf, ct, st, cp, sp = cos(e[0]), sin(e[0]), cos(e[1]), sin(e[1]), cos(e[2]), sin(e[2])
    # As the product of the three elementary rotations, so that it rounds as they do.
    Rz = [cp, -sp, 0.0, sp, cp, 0.0, 0.0, 0.0, 1.0]
    Ry = [ct, 0.0, st, 0.0, 1.0, 0.0, -st, 0.0, ct]
    Rx = [1.0, 0.0, 0.0, 0.0, cf, -sf, 0.0, sf, cf]
    return _mm(_mm(Rz, Ry), Rx)


def euler_rate_matrix(e):
    """``T(Theta)`` with ``dTheta/dt = T omega_body`` (eq. 13), flat 3x3."""
    sp, cp, ct, tt = sin(e[0]), cos(e[0]), cos(e[1]), tan(e[1])
    return [1.0, sp * tt, cp * tt, 0.0, cp, -sp, 0.0, sp / ct, cp / ct]


def ee_angular_reference(euler, rate, acc):
    """EE reference rotation ``R_d`` and its angular velocity and acceleration in W."""
    sp, cp, st, ct = sin(euler[0]), cos(euler[0]), sin(euler[1]), cos(euler[1])
    T_inv = [1.0, 0.0, -st, 0.0, cp, sp * ct, 0.0, -sp, cp * ct]
    w_b = _mv(T_inv, rate)
    # dT/dt along the Euler rates (T w_b = dTheta differentiated).
    dphi, dth = rate[0], rate[1]
    tt = tan(euler[1])
    sec2 = 1.0 / (ct * ct)
    dT = [0.0, cp * tt * dphi + sp * sec2 * dth, -sp * tt * dphi + cp * sec2 * dth,
          0.0, -sp * dphi, -cp * dphi,
          0.0, cp / ct * dphi + sp * st * sec2 * dth, -sp / ct * dphi + cp * st * sec2 * dth]
    dw_b = _mv(T_inv, _sub(acc, _mv(dT, w_b)))
    R_d = euler_to_rot(euler)
    return R_d, _mv(R_d, w_b), _mv(R_d, dw_b)


def so3_log(R):
    """Rotation vector ``phi`` with ``R = exp([phi]x)``, ``|phi| <= pi`` (flat 3x3 ``R``)."""
    c = clamp(0.5 * (R[0] + R[4] + R[8] - 1.0), -1.0, 1.0)
    angle = acos(c)
    w = [R[7] - R[5], R[2] - R[6], R[3] - R[1]]
    small = angle < LOG_EPS
    near_pi = math.pi - angle < LOG_EPS
    # Near pi the antisymmetric part vanishes: the axis is the largest column of (R + I) / 2.
    B = [0.5 * (R[k] + (1.0 if k in (0, 4, 8) else 0.0)) for k in range(9)]
    pick1 = B[4] > B[0]
    bk = select(pick1, B[4], B[0])
    pick2 = B[8] > bk
    colk = [select(pick2, B[3 * i + 2], select(pick1, B[3 * i + 1], B[3 * i])) for i in range(3)]
    bkk = select(pick2, B[8], bk)
    s = sqrt(fmax(bkk, 1e-300))
    axis = [colk[0] / s, colk[1] / s, colk[2] / s]
    k = angle / (2.0 * select(small, 1.0, sin(angle)))
    return [select(small, 0.5 * w[i], select(near_pi, angle * axis[i], k * w[i])) for i in range(3)]


# ---------------------------------------------------------------------------------------------
# Filters and small solves.
# ---------------------------------------------------------------------------------------------

def command_filter_advance(P, u, y, dy, ddy):
    """Third-order command filter moved over a step with ``u`` held (``P``: flat 3x3
    transition of the deviation from ``u``, see :mod:`uavarm_core.filters`)."""
    y1, dy1, ddy1 = [], [], []
    for i in range(len(u)):
        x0, x1, x2 = y[i] - u[i], dy[i], ddy[i]
        y1.append(u[i] + P[0] * x0 + P[1] * x1 + P[2] * x2)
        dy1.append(P[3] * x0 + P[4] * x1 + P[5] * x2)
        ddy1.append(P[6] * x0 + P[7] * x1 + P[8] * x2)
    return y1, dy1, ddy1


def _reset(ready, state, value):
    """A filter's state, or ``value`` when it has not been reset yet (``ready`` = 0)."""
    r = ready > 0.5
    return [select(r, s, v) for s, v in zip(state, value)]


def _cholesky_solve3(A, b):
    """``A x = b`` for a symmetric positive-definite 3x3 ``A`` (flat, upper triangle read)."""
    l00 = sqrt(A[0])
    l10 = A[1] / l00
    l20 = A[2] / l00
    l11 = sqrt(A[4] - l10 * l10)
    l21 = (A[5] - l20 * l10) / l11
    l22 = sqrt(A[8] - l20 * l20 - l21 * l21)
    y0 = b[0] / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    return [x0, x1, x2]


# ---------------------------------------------------------------------------------------------
# Model terms and pieces shared by the laws.
# ---------------------------------------------------------------------------------------------

class _Model:
    """The model terms at the measurement: R, xi, M (row lists), C xi + G, EE terms."""

    def __init__(self, K: ChainConstants, g, meas):
        n = K.n
        self.n, self.nv = n, 6 + n
        self.R = quat_to_rot(meas["quat"])
        self.xi = meas["v"] + meas["omega"] + meas["dq"]
        self.q, self.dq = meas["q"], meas["dq"]
        flatM = mass_matrix_rec(K, self.q)
        nv = self.nv
        self.M = [flatM[i * nv:(i + 1) * nv] for i in range(nv)]
        self._K, self._g = K, g
        t = ee_terms_rec(K, self.R, meas["p"], self.q, self.xi)
        k = 3 * n
        self.p_E, self.R_WE, self.R_BE, self.r_E = t[0:3], t[3:12], t[12:21], t[21:24]
        self.J_w, self.dJ_w = t[24:24 + k], t[24 + k:24 + 2 * k]
        self.J_v, self.dJ_v = t[24 + 2 * k:24 + 3 * k], t[24 + 3 * k:24 + 4 * k]
        self.euler_E = rot_to_euler(self.R_WE)

    def bias(self):
        """``C xi + G`` (nv)."""
        return bias_force_rec(self._K, self._g, self.R, self.q, self.xi)

    def gravity(self):
        return bias_force_rec(self._K, self._g, self.R, self.q, [0.0] * self.nv)

    def D_E(self):
        """``D_E`` (6 x nv row lists) of eq. (20): ``[dp_E; dTheta_E] = D_E xi``."""
        n, R, r = self.n, self.R, self.r_E
        # Rr = R [r_E]x, row by row; the block of D_E is -Rr.
        Rr = [[R[3 * i + 1] * r[2] - R[3 * i + 2] * r[1],
               R[3 * i + 2] * r[0] - R[3 * i] * r[2],
               R[3 * i] * r[1] - R[3 * i + 1] * r[0]] for i in range(3)]
        RJv = [[R[3 * i] * self.J_v[j] + R[3 * i + 1] * self.J_v[n + j] + R[3 * i + 2] * self.J_v[2 * n + j]
                for j in range(n)] for i in range(3)]
        top = [R[3 * i:3 * i + 3] + [-x for x in Rr[i]] + RJv[i] for i in range(3)]
        TRt = _mmt(euler_rate_matrix(self.euler_E), self.R_BE)
        TJ = [[TRt[3 * i] * self.J_w[j] + TRt[3 * i + 1] * self.J_w[n + j] + TRt[3 * i + 2] * self.J_w[2 * n + j]
               for j in range(n)] for i in range(3)]
        bottom = [[0.0, 0.0, 0.0] + TRt[3 * i:3 * i + 3] + TJ[i] for i in range(3)]
        return top + bottom


def wrist_ik(R_rel):
    """Joint angles ``q`` with ``Rx(q1) Ry(q2)`` closest to ``R_rel`` (exact when it has that form)."""
    return [atan2(R_rel[7], R_rel[4]), atan2(R_rel[2], R_rel[0])]


def body_frame_for(b3, y_E):
    """Body rotation with thrust axis ``b3`` whose x axis is perpendicular to the EE y axis
    (the yaw that lets the roll-tilt wrist produce the EE orientation exactly)."""
    b1 = unit(_cross(y_E, b3))
    return _columns(b1, _cross(b3, b1), b3)


def offset_nominal(K, total_mass, R_d, thrust_dir):
    """EE-CoM offset (W) when the thrust axis is along ``thrust_dir`` and the wrist produces
    ``R_d``."""
    R_B = body_frame_for(unit(thrust_dir), _col(R_d, 1))
    q = wrist_ik(_mm([R_B[0], R_B[3], R_B[6], R_B[1], R_B[4], R_B[7], R_B[2], R_B[5], R_B[8]], R_d))
    com = com_body_rec(K, total_mass, q)
    tool = tool_point_body_rec(K, q)
    return _mv(R_B, _sub(tool, com))


def body_kinematics(K: ChainConstants, q):
    """``R_BE(q)`` (flat 3x3) and the joint axes in B (``J_w``'s columns, n 3-lists)."""
    Rb = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    z = []
    for i in range(K.n):
        z.append(_mv(Rb, K.axis[i]))
        Rj = _rodrigues(K.K[i], K.K2[i], q[i])
        Rb = _mm(Rb, Rj[0] + Rj[1] + Rj[2])
    return Rb, z


def smooth_depth(x, eps):
    """``max(x, 0)`` smoothed over ``eps`` (the hyperbola ``(x + sqrt(x^2 + eps^2)) / 2``, in a
    form without cancellation for ``x < 0``) and its derivative ``d / r``; an infinite limit
    (``x = -inf``, or ``-1e300`` in a kernel) gives 0 and 0, never NaN."""
    r = sqrt(x * x + eps * eps)
    pos = x > 0.0
    # each branch's operands are finite where it is not selected (-inf + inf would be NaN)
    d = select(pos, 0.5 * (select(pos, x, 0.0) + select(pos, r, 0.0)), (0.5 * eps * eps) / select(pos, 1.0, r - x))
    return d, d / r


def limit_force(q, lower, upper, margin):
    """Gradient and curvature of one joint's limit-zone cost (docs/controller.md): the
    gradient ``LIMIT_STIFFNESS (d_up^2 - d_low^2) / margin``, ``d`` the smoothed depth of ``q``
    inside the margin next to each limit (:func:`smooth_depth`, width ``LIMIT_SMOOTHING
    margin``). Smooth in ``q`` to every order, so that the nominal posture, and the predicted
    offset with its filtered derivatives, are smooth in the reference as a zone engages."""
    m = fmax(margin, MARGIN_MIN)
    eps = LIMIT_SMOOTHING * m
    du, su = smooth_depth(q - (upper - margin), eps)
    dl, sl = smooth_depth((lower + margin) - q, eps)
    k = LIMIT_STIFFNESS / m
    return k * (du * du - dl * dl), (2.0 * k) * (du * su + dl * sl)


def posture_step(q, post):
    """Newton step of the posture cost (per joint ``0.5 (q - q_neutral)^2`` plus the limit
    zone's, :func:`limit_force`) and its curvature, per joint: ``(step, curvature)`` lists."""
    step, curv = [], []
    for i in range(len(q)):
        lo, hi, mg, q_n = post["q_lower"][i], post["q_upper"][i], post["margin"], post["q_neutral"][i]
        gl, hl = limit_force(q[i], lo, hi, mg)
        h = 1.0 + hl
        # less the zone's gradient at the neutral posture, so that it is the cost's minimum
        grad = (q[i] - q_n) + (gl - limit_force(q_n, lo, hi, mg)[0])
        step.append(-grad / h)
        curv.append(h * POSTURE_GROWTH ** i)
    return step, curv


def _posture(co):
    return {"kp": co["posture.kp"][0], "kd": co["posture.kd"][0], "margin": co["posture.limit_margin"][0],
            "q_neutral": co["q_neutral"], "q_lower": co["q_lower"], "q_upper": co["q_upper"]}


def _rot_z_about(R_B, angle, b):
    """``R_B Rz(angle)`` for a ``R_B`` whose third column is ``b`` (a turn about the thrust axis)."""
    c, s = cos(angle), sin(angle)
    c0, c1 = _col(R_B, 0), _col(R_B, 1)
    return _columns([c * x + s * y for x, y in zip(c0, c1)], [c * y - s * x for x, y in zip(c0, c1)], b)


def thrust_frame_near(R0, b):
    """The body rotation with thrust axis ``b`` nearest ``R0``: ``R0`` turned by the smallest
    rotation taking its thrust axis onto ``b``, then orthonormalised."""
    a = _col(R0, 2)
    k = _cross(a, b)
    c1 = fmax(1.0 + _dot(a, b), 1e-6)  # 0 only for a body upside down w.r.t. b
    x = _col(R0, 0)
    kx = _cross(k, x)
    x = [x[i] + kx[i] + _cross(k, kx)[i] / c1 for i in range(3)]
    xb = _dot(x, b)
    b1 = unit([x[i] - xb * b[i] for i in range(3)])
    return _columns(b1, _cross(b, b1), b)


def nominal_posture(K, R_d, b, R0, q0, post):
    """Body rotation (thrust axis ``b``) and joint angles that produce the EE rotation ``R_d``
    with the posture cost smallest, by :data:`IK_ITERATIONS` damped Gauss-Newton steps from
    the body rotation nearest ``R0`` and ``q0``.

    Unknowns ``x = [psi, q]`` (``psi`` a turn of the body about ``b``), error ``e`` the
    rotation vector from the EE rotation to ``R_d`` in B, Jacobian ``J = [e_z, J_w]`` (B). Each
    step is the constrained Newton step ``dx = d0 + W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1
    (e - J d0)``, ``d0`` the posture cost's Newton step (0 for ``psi``: the yaw is free) and
    ``W = diag(YAW_WEIGHT, its curvature)``: its fixed point is the posture-optimal solution, which does
    not depend on the warm start.

    Returns
    -------
    (R_B, q) : flat 3x3, n-list
    """
    R_B = thrust_frame_near(R0, b)
    q = list(q0)
    lam = IK_DAMPING
    for _ in range(IK_ITERATIONS):
        R_BE, z = body_kinematics(K, q)
        e = so3_log(_mmt(_mm(_transpose(R_B), R_d), R_BE))
        d0, h = posture_step(q, post)
        r = list(e)
        for i in range(K.n):
            r = [r[k] - z[i][k] * d0[i] for k in range(3)]
        S = [lam, 0.0, 0.0, 0.0, lam, 0.0, 0.0, 0.0, 1.0 / YAW_WEIGHT + lam]
        for i in range(K.n):
            S = [S[3 * a + c] + z[i][a] * z[i][c] / h[i] for a in range(3) for c in range(3)]
        mu = _cholesky_solve3(S, r)
        step = clip_norm([mu[2] / YAW_WEIGHT] + [d0[i] + _dot(z[i], mu) / h[i] for i in range(K.n)], IK_STEP_MAX)
        R_B = _rot_z_about(R_B, step[0], b)
        q = [q[i] + step[1 + i] for i in range(K.n)]
    return R_B, q


def offset_nominal_general(K, total_mass, R_d, thrust_dir, R0, q0, post):
    """:func:`offset_nominal` for any arm: the EE-CoM offset (W) at the posture of
    :func:`nominal_posture`; returns ``(offset, R_B, q)``."""
    R_B, q = nominal_posture(K, R_d, unit(thrust_dir), R0, q0, post)
    com = com_body_rec(K, total_mass, q)
    tool = tool_point_body_rec(K, q)
    return _mv(R_B, _sub(tool, com)), R_B, q


def known_forces(m: _Model, sp, friction=None):
    """Generalised drag and joint friction the controller can predict (still air);
    ``friction`` per joint [N.m.s/rad], by default ``arm.friction`` for every joint."""
    xi = m.xi
    if friction is None:
        friction = [sp["arm.friction"]] * m.n
    return ([-(sp["drag.lin.x"] * xi[0]), -(sp["drag.lin.y"] * xi[1]), -(sp["drag.lin.z"] * xi[2]),
             -(sp["drag.rot.x"] * xi[3]), -(sp["drag.rot.y"] * xi[4]), -(sp["drag.rot.z"] * xi[5])]
            + [-(fr * x) for fr, x in zip(friction, xi[6:])])


def torques(m: _Model, h, Q, f, a_rot):
    """Body and joint torques that give the rotational accelerations ``a_rot`` (3 + n) under
    thrust ``f``, from the full coupled model (all of M_1, M_c, C, G_e)."""
    M, nv = m.M, m.nv
    rhs = [-h[i] + Q[i] - _dot(M[i][3:], a_rot) for i in range(3)]
    rhs[2] = rhs[2] + f
    dv = _cholesky_solve3(M[0][:3] + M[1][:3] + M[2][:3], rhs)
    tau = [_dot(M[i][:3], dv) + _dot(M[i][3:], a_rot) + h[i] - Q[i] for i in range(3, nv)]
    return [f] + tau


def limit_tilt(F, tilt_max, lift_min):
    """Bound a desired force's tilt from vertical and its vertical part; 1.0 if bound."""
    lift = lift_min > F[2]
    Fz = select(lift, lift_min, F[2])
    nh = sqrt(F[0] * F[0] + F[1] * F[1])
    h_max = tan(tilt_max) * Fz
    tilt = nh > h_max
    k = h_max / select(tilt, nh, 1.0)
    limited = select(lift, 1.0, select(tilt, 1.0, 0.0))
    return [select(tilt, F[0] * k, F[0]), select(tilt, F[1] * k, F[1]), Fz], limited


def lyapunov_terms(m: _Model, ref, Theta_r, lam_p, lam_att):
    """The paper's ``[V1, V2, V3, V]`` (eqs. 30, 37, 41, 43) through :func:`.lyapunov.paper_lyapunov`,
    with the exact EE rate ``D_E xi`` and the law's own UAV attitude reference ``Theta_r``."""
    D = m.D_E()
    rate = [_dot(D[i], m.xi) for i in range(6)]
    V1, V2, V3, V = paper_lyapunov(m.R_WE, m.p_E, m.euler_E, rate[:3], rate[3:], ref["p"], ref["euler"],
                                   ref["v"], ref["euler_rate"], rot_to_euler(m.R), Theta_r, lam_p, lam_att)
    return [V1, V2, V3, V]


# ---------------------------------------------------------------------------------------------
# The laws.
# ---------------------------------------------------------------------------------------------

def _unpack(values, n, state_layout, gains, coeff_layout, tail=(), need_tail=False):
    """The named pieces of the flat inputs; the optional arm ``tail`` (after the
    coefficients) is in the last dict with the coefficients when the inputs have it."""
    meas_layout = (("p", 3), ("quat", 4), ("v", 3), ("omega", 3), ("q", n), ("dq", n))
    ref_layout = tuple((f, 3) for f in REF_FIELDS)
    layout = ([("m." + k, s) for k, s in meas_layout] + [("r." + k, s) for k, s in ref_layout]
              + [("s." + k, s) for k, s in state_layout] + [("g." + k, 1) for k in gains]
              + [("p." + k, 1) for k in SHARED_PARAMS] + [("c." + k, s) for k, s in coeff_layout])
    base = layout_size(layout)
    if tail and len(values) == base + layout_size(tail):
        layout += [("c." + k, s) for k, s in tail]
    elif need_tail:
        raise ValueError(f"control step: {len(values)} inputs, the layout with the arm's gains "
                         f"({', '.join(k for k, _ in tail)}) has {base + layout_size(tail)}")
    if len(values) != layout_size(layout):
        raise ValueError(f"control step: {len(values)} inputs, the layout has {layout_size(layout)}")
    d = split(values, layout)
    pick = lambda pre: {k[len(pre):]: v for k, v in d.items() if k.startswith(pre)}  # noqa: E731
    sc = lambda pre: {k: v[0] for k, v in pick(pre).items()}  # noqa: E731
    return pick("m."), pick("r."), pick("s."), sc("g."), sc("p."), pick("c.")


def input_size(n: int, mode: str, arm_gains: bool = False) -> int:
    """Length of the flat inputs; with ``arm_gains`` the gain vector ends with the arm tail
    (:func:`coord_arm_gains`, :func:`arm_friction_gains`)."""
    st, gains, co = _LAYOUTS[mode]
    tail = (coord_arm_gains(n) if mode == "coordinated" else arm_friction_gains(n)) if arm_gains else ()
    return (13 + 2 * n + 18 + layout_size(st) + len(gains) + len(SHARED_PARAMS) + layout_size(co)
            + layout_size(tail))


def is_roll_tilt(K: ChainConstants) -> bool:
    """Whether ``K`` is the roll-tilt wrist: two joints about ``x_B`` then ``x_1 = y``
    (decided from the chain's constant axes, at trace time)."""
    return K.n == 2 and [list(a) for a in K.axis] == [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]


def joints_text(K: ChainConstants) -> str:
    """The chain's joints for a message: ``joint 1 about (1, 0, 0), ...``."""
    return ", ".join(f"joint {i + 1} about ({', '.join(f'{x:.4g}' for x in a)})"
                     for i, a in enumerate(K.axis)) or "no joints"


def require_roll_tilt(K: ChainConstants, mode: str) -> None:
    """Refuse a chain other than the roll-tilt wrist for the laws written for it only."""
    if not is_roll_tilt(K):
        raise ValueError(f"the {mode} law is written for the 2-joint roll-tilt wrist (joint 1 "
                         f"about x_B, joint 2 about y); this arm has {K.n} joint(s): "
                         f"{joints_text(K)}. Use the coordinated law (mode 0)")


def coordinated_step(K: ChainConstants, g, values, general: bool | None = None):
    """One step of the coordinated law (docs/controller.md).

    Parameters
    ----------
    K : ChainConstants
        The controller's model of the chain (numbers or traced constants).
    g : float, [m/s2]
    values : list
        The flat inputs (module docstring).
    general : bool, optional
        Use the general path (iterative inverse kinematics, null-space posture task) even for
        the roll-tilt wrist; by default it is used for every other arm (decided at trace time
        from the chain's axes, :func:`is_roll_tilt`).

    Returns
    -------
    list
        The flat outputs (module docstring).
    """
    n = K.n
    if n < 2:
        inputs = "five inputs" if n == 1 else f"{4 + n} inputs"
        raise ValueError(f"the coordinated law (mode 0) needs an arm of at least 2 joints; this one "
                         f"has {n} ({joints_text(K)}): {inputs} cannot track a 6-DOF pose")
    if general is None:
        general = not is_roll_tilt(K)
    meas, ref, st, gp, sp, co = _unpack(values, n, COORD_STATE, COORD_GAINS, COORD_COEFFS,
                                        coord_arm_gains(n), general)
    friction = co.get("friction")
    post = _posture(co) if general else None
    m_tot = K.total_mass
    m = _Model(K, g, meas)
    R, xi = m.R, m.xi
    h = m.bias()
    R_d, w_d, dw_d = ee_angular_reference(ref["euler"], ref["euler_rate"], ref["euler_acc"])

    # Offset EE - CoM predicted from the reference alone, in two passes (docs/controller.md):
    # pass 0 points the thrust along the EE reference acceleration; pass 1 adds the CoM
    # acceleration that pass 0's filtered offset asks for. Pass 1 reads only pass 0's filter,
    # so no loop closes through the non-minimum-phase offset response.
    a_thrust = [ref["a"][0], ref["a"][1], ref["a"][2] + g]
    if general:  # the nominal posture by iterations, from the neutral posture (reference alone)
        d_0, R_B0, q_0 = offset_nominal_general(K, m_tot, R_d, a_thrust, R_d, post["q_neutral"], post)
    else:
        d_0 = offset_nominal(K, m_tot, R_d, a_thrust)
    zero3 = [0.0, 0.0, 0.0]
    r_off = st["offset.ready"][0]
    o_y, o_dy, o_ddy = (_reset(r_off, st["offset.y"], d_0), _reset(r_off, st["offset.dy"], zero3),
                        _reset(r_off, st["offset.ddy"], zero3))
    o1_y, o1_dy, o1_ddy = (_reset(r_off, st["offset1.y"], d_0), _reset(r_off, st["offset1.dy"], zero3),
                           _reset(r_off, st["offset1.ddy"], zero3))
    if general:  # pass 1 from pass 0's posture; its joint angles are the posture task's target
        d_nom, _, q_nom = offset_nominal_general(K, m_tot, R_d, _sub(a_thrust, o_ddy), R_B0, q_0, post)
    else:
        d_nom = offset_nominal(K, m_tot, R_d, _sub(a_thrust, o_ddy))
    # Bound the tilt-induced part: on references faster than the offset's right-half-plane
    # zero it would ask for more than the thrust can give.
    corr = _sub(d_nom, d_0)
    n_corr = _norm(corr)
    over = n_corr > gp["offset_corr_max"]
    kc = gp["offset_corr_max"] / select(over, n_corr, 1.0)
    d_nom = [select(over, d_0[i] + corr[i] * kc, d_nom[i]) for i in range(3)]
    dd_f, ddd_f = o1_dy, o1_ddy

    # Measured CoM and offset.
    c_B = com_body_rec(K, m_tot, m.q)
    p_com = _add(meas["p"], _mv(R, c_B))
    Mxi = [_dot(m.M[i], xi) for i in range(3)]
    v_com = [x / m_tot for x in _mv(R, Mxi)]
    d_meas = _sub(m.p_E, p_com)
    corr_u = _sub(d_meas, d_nom)
    d_corr = _reset(st["corr.ready"][0], st["corr.y"], corr_u)

    # CoM loop with integral action on the EE position error; large errors enter bounded.
    e_E = _sub(ref["p"], m.p_E)
    p_ref = _sub(_sub(ref["p"], d_nom), d_corr)
    v_ref = _sub(ref["v"], dd_f)
    a_ref = _sub(ref["a"], ddd_f)
    e_p = clip_norm(_sub(p_ref, p_com), gp["pos_err_max"])
    e_v = clip_norm(_sub(v_ref, v_com), gp["vel_err_max"])
    I = st["integral"]
    a_cmd = [a_ref[i] + gp["pos_kd"] * e_v[i] + gp["pos_kp"] * e_p[i] + gp["pos_ki"] * I[i]
             for i in range(3)]
    v = meas["v"]
    F_drag = [-x for x in _mv(R, [sp["drag.lin.x"] * v[0], sp["drag.lin.y"] * v[1], sp["drag.lin.z"] * v[2]])]
    a_g = [a_cmd[0], a_cmd[1], a_cmd[2] + g]
    F_d = [m_tot * a_g[i] - F_drag[i] for i in range(3)]
    F_d, limited = limit_tilt(F_d, gp["tilt_max"], gp["lift_min"] * m_tot * g)
    b3 = _col(R, 2)
    f = _dot(F_d, b3)
    b3_d = unit(F_d)

    # Thrust-direction command filter: b3_d smoothed, with its first two derivatives.
    r_tilt = st["tilt.ready"][0]
    t_y, t_dy, t_ddy = (_reset(r_tilt, st["tilt.y"], b3_d), _reset(r_tilt, st["tilt.dy"], zero3),
                        _reset(r_tilt, st["tilt.ddy"], zero3))
    b3_f = unit(t_y)
    w_tilt = _cross(b3_f, t_dy)   # angular velocity that turns b3_f (perpendicular part)
    dw_tilt = _cross(b3_f, t_ddy)
    w_W = _mv(R, meas["omega"])
    cb = _cross(b3, b3_f)
    alpha_tilt = [gp["tilt_kp"] * cb[i] + gp["tilt_kd"] * (w_tilt[i] - w_W[i]) + dw_tilt[i]
                  for i in range(3)]
    alpha_tilt_B = _mtv(R, alpha_tilt)

    # EE attitude: SO(3) PD with the reference's angular acceleration as feedforward.
    e_R = so3_log(_mmt(R_d, m.R_WE))
    Jdq = _jac_times(m.J_w, m.dq, n)
    w_E = _mv(R, _add(meas["omega"], Jdq))
    alpha_E = [dw_d[i] + gp["att_kp"] * e_R[i] + gp["att_kd"] * (w_d[i] - w_E[i]) for i in range(3)]
    b_a = _sub(_sub(_mtv(R, alpha_E), _jac_times(m.dJ_w, m.dq, n)), _cross(meas["omega"], Jdq))

    # Rotational accelerations [domega_B (3), ddq (n)] from the EE angular acceleration
    # (domega_B + J_w ddq = b_a) and the body tilt about x_B, y_B (domega_x, domega_y given):
    # the first two rows leave J_w[0:2] ddq = b_a[0:2] - alpha_tilt_B, the third gives domega_z.
    # Any other arm: the minimum-norm solution of the three EE rows plus the posture task in
    # their null space.
    if general:
        a_rot = _rotational_accelerations_general(m, b_a, alpha_tilt_B, q_nom, post)
    else:
        a_rot = _rotational_accelerations(m.J_w, b_a, alpha_tilt_B, n)

    Q = known_forces(m, sp, friction)
    u = torques(m, h, Q, f, a_rot)
    # V2 with this law's UAV attitude reference: the thrust along F_d, at the UAV's yaw.
    V1, V2, V3, V = lyapunov_terms(m, ref, thrust_attitude_reference(*F_d, atan2(R[3], R[0])),
                                   sp["paper.lam_p"], sp["paper.lam_att"])

    # States advanced over the step.
    dt = sp["dt"]
    int_e = [select(limited > 0.5, 0.0, e) for e in e_E]  # no windup while a limit is active
    lim = gp["pos_i_max"]
    I_next = [fmin(fmax(I[i] + dt * int_e[i], -lim), lim) for i in range(3)]
    o_next = command_filter_advance(co["offset.Phi"], d_0, o_y, o_dy, o_ddy)
    o1_next = command_filter_advance(co["offset1.Phi"], d_nom, o1_y, o1_dy, o1_ddy)
    t_next = command_filter_advance(co["tilt.Phi"], b3_d, t_y, t_dy, t_ddy)
    a = co["corr.a"][0]
    corr_next = [d_corr[i] + a * (corr_u[i] - d_corr[i]) for i in range(3)]
    ready = [1.0, 1.0, 1.0]
    now = o_y + o_dy + o_ddy + o1_y + o1_dy + o1_ddy + t_y + t_dy + t_ddy + d_corr + I + ready
    nxt = (o_next[0] + o_next[1] + o_next[2] + o1_next[0] + o1_next[1] + o1_next[2]
           + t_next[0] + t_next[1] + t_next[2] + corr_next + I_next + ready)
    return u + [V, _norm(e_E), _norm(e_R), V1, V2, V3] + now + nxt


def _rotational_accelerations(J_w, b_a, alpha_B, n):
    if n != 2:
        raise ValueError(f"the coordinated law needs a 2-joint wrist, this chain has {n} joints")
    # J_w[0:2] ddq = r by elimination (the roll-tilt wrist has J_w[:, 0] = x_B, so this is
    # a triangular system; singular only at q1 = +-90 deg).
    a00, a01, a10, a11 = J_w[0], J_w[1], J_w[2], J_w[3]
    r0, r1 = b_a[0] - alpha_B[0], b_a[1] - alpha_B[1]
    l10 = a10 / a00
    ddq1 = (r1 - l10 * r0) / (a11 - l10 * a01)
    ddq0 = (r0 - a01 * ddq1) / a00
    dwz = b_a[2] - (J_w[4] * ddq0 + J_w[5] * ddq1)
    return [alpha_B[0], alpha_B[1], dwz, ddq0, ddq1]


def _rotational_accelerations_general(m: _Model, b_a, alpha_B, q_nom, post):
    """``[domega_B (3), ddq (n)]`` for any arm: ``domega_x, domega_y`` from the tilt loop;
    ``y = [domega_z, ddq]`` solves the three EE rows ``A y = r``, ``A = [e_z | J_w]``, as
    ``y = y0 + W^-1 A^T (A W^-1 A^T)^-1 (r - A y0)``: the posture acceleration ``y0`` acts only
    in the null space of ``A`` (``A y = r`` whatever ``y0``). ``W`` is the metric of
    :func:`nominal_posture` at ``q_nom`` (not at the measured joints: the split of the EE rows
    would then change with the measured joints inside a limit zone), so that the minimum-norm motion follows the
    posture-optimal solution as it moves (to first order); ``y0`` a PD towards ``q_nom`` (offset_nominal's posture) with the
    null-space velocity damped and a repulsion from the joint limits beyond ``q_nom``'s."""
    n, J, q, dq = m.n, m.J_w, m.q, m.dq
    kp, kd = post["kp"], post["kd"]
    cols = [[0.0, 0.0, 1.0]] + [[J[i], J[n + i], J[2 * n + i]] for i in range(n)]
    w = [YAW_WEIGHT] + posture_step(q_nom, post)[1]
    y0 = [-(kd * m.xi[5])]
    for i in range(n):
        lo, hi, mg = post["q_lower"][i], post["q_upper"][i], post["margin"]
        rep = limit_force(q_nom[i], lo, hi, mg)[0] - limit_force(q[i], lo, hi, mg)[0]
        y0.append(kp * ((q_nom[i] - q[i]) + rep) - kd * dq[i])
    r = [b_a[0] - alpha_B[0], b_a[1] - alpha_B[1], b_a[2]]
    for k in range(n + 1):
        r = [r[a] - cols[k][a] * y0[k] for a in range(3)]
    S = [0.0] * 9
    for k in range(n + 1):
        S = [S[3 * a + c] + cols[k][a] * cols[k][c] / w[k] for a in range(3) for c in range(3)]
    lam = ACC_DAMPING * (S[0] + S[4] + S[8])
    S = [S[k] + (lam if k in (0, 4, 8) else 0.0) for k in range(9)]
    mu = _cholesky_solve3(S, r)
    y = [y0[k] + _dot(cols[k], mu) / w[k] for k in range(n + 1)]
    return [alpha_B[0], alpha_B[1]] + y


def decoupled_step(K: ChainConstants, g, values):
    """One step of the decoupled baseline (docs/controller.md); arguments and result as
    :func:`coordinated_step`."""
    n = K.n
    require_roll_tilt(K, "decoupled (mode 2)")
    meas, ref, st, gp, sp, co = _unpack(values, n, DECOUPLED_STATE, DECOUPLED_GAINS, DECOUPLED_COEFFS,
                                        arm_friction_gains(n))
    m_tot = K.total_mass
    m = _Model(K, g, meas)
    R = m.R
    R_d = euler_to_rot(ref["euler"])
    # Arm inverse kinematics for a level UAV: the yaw that lets the wrist produce R_d.
    R_Bd = body_frame_for([0.0, 0.0, 1.0], _col(R_d, 1))
    q_d = wrist_ik(_mm([R_Bd[0], R_Bd[3], R_Bd[6], R_Bd[1], R_Bd[4], R_Bd[7], R_Bd[2], R_Bd[5], R_Bd[8]], R_d))
    psi_d = atan2(R_Bd[3], R_Bd[0])
    p_d = _sub(ref["p"], _mv(R_Bd, tool_point_body_rec(K, q_d)))
    pose = p_d + [psi_d]
    r = st["pose.ready"][0]
    zero4 = [0.0] * 4
    y, dy, ddy = _reset(r, st["pose.y"], pose), _reset(r, st["pose.dy"], zero4), _reset(r, st["pose.ddy"], zero4)
    # Unwrap the yaw reference next to the filter's state.
    pose[3] = y[3] + remainder(pose[3] - y[3], TWO_PI)
    p_f, v_f, a_f = y[:3], dy[:3], ddy[:3]

    # Geometric SE(3) controller (Lee, Leok, McClamroch) on the UAV with the total mass.
    v_W = _mv(R, meas["v"])
    e_x = _sub(meas["p"], p_f)
    e_v = _sub(v_W, v_f)
    I = st["integral"]
    F = [m_tot * ((-gp["kx"]) * e_x[i] - gp["kv"] * e_v[i] + gp["ki"] * I[i] + a_f[i]
                  - (-g if i == 2 else 0.0)) for i in range(3)]
    f = _dot(F, _col(R, 2))
    b3d = unit(F)
    b1c = [cos(y[3]), sin(y[3]), 0.0]
    b2d = unit(_cross(b3d, b1c))
    Rc = _columns(_cross(b2d, b3d), b2d, b3d)
    RcR = [a - b for a, b in zip(_mm(_transpose(Rc), R), _mm(_transpose(R), Rc))]
    e_R = [0.5 * RcR[7], 0.5 * RcR[2], 0.5 * RcR[3]]
    RtRc = _mm(_transpose(R), Rc)
    om = meas["omega"]
    e_W = _sub(om, _mv(RtRc, [0.0, 0.0, dy[3]]))
    J = [sp["body.I.xx"], sp["body.I.yy"], sp["body.I.zz"]]
    Jom = [J[i] * om[i] for i in range(3)]
    gyro = _cross(om, Jom)
    ff = _mv(RtRc, [0.0, 0.0, ddy[3]])
    tau_B = [(-gp["kR"]) * (J[i] * e_R[i]) - gp["kW"] * (J[i] * e_W[i]) + gyro[i] + J[i] * ff[i]
             for i in range(3)]

    # Independent joint PD with the arm's own gravity compensation at the measured attitude.
    G = m.gravity()
    pd = [gp["joint_kp"] * (q_d[i] - m.q[i]) - gp["joint_kd"] * m.dq[i] for i in range(n)]
    tau_q = [_dot(m.M[6 + i][6:], pd) + G[6 + i] for i in range(n)]
    u = [f] + tau_B + tau_q
    e_E = _sub(ref["p"], m.p_E)
    # V2 towards its attitude command Rc.
    V1, V2, V3, V = lyapunov_terms(m, ref, rot_to_euler(Rc), sp["paper.lam_p"], sp["paper.lam_att"])
    err_att = _norm(so3_log(_mmt(R_d, m.R_WE)))

    dt = sp["dt"]
    lim = gp["i_max"]
    I_next = [fmin(fmax(I[i] + dt * (-e_x[i]), -lim), lim) for i in range(3)]
    p_next = command_filter_advance(co["pose.Phi"], pose, y, dy, ddy)
    now = y + dy + ddy + I + [1.0]
    nxt = p_next[0] + p_next[1] + p_next[2] + I_next + [1.0]
    return u + [V, _norm(e_E), err_att, V1, V2, V3] + now + nxt


def _transpose(A):
    return [A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8]]


def paper_step(K: ChainConstants, g, values):
    """One step of the paper's law (:func:`uavarm_core.paper_law.paper_step`); arguments and
    result as :func:`coordinated_step`."""
    # Imported here: the paper law is built from this module's pieces.
    from .paper_law import paper_step as step

    return step(K, g, values)


_LAYOUTS = {"coordinated": (COORD_STATE, COORD_GAINS, COORD_COEFFS),
            "decoupled": (DECOUPLED_STATE, DECOUPLED_GAINS, DECOUPLED_COEFFS),
            "paper": (PAPER_STATE, PAPER_GAINS, PAPER_COEFFS)}
STEPS = {"coordinated": coordinated_step, "decoupled": decoupled_step, "paper": paper_step}
# The paper law's gain "kinematics" (0 or 1) chooses its D_E with a select: the slot is traced
# as a symbol even when it is 0, so that one kernel serves both values.
_UNFOLDED = {"paper": (len(PAPER_GAINS) - 1,)}


# ---------------------------------------------------------------------------------------------
# The generated kernels.
# ---------------------------------------------------------------------------------------------

def kernel_name(mode: str) -> str:
    return f"{mode}_step"


def state_input_size(n: int, mode: str) -> int:
    """Length of the run-time part of the inputs: measurement, reference and state."""
    return 13 + 2 * n + 18 + layout_size(_LAYOUTS[mode][0])


def law_source(K: ChainConstants, g: float, mode: str, gains,
               general: bool | None = None) -> "codegen.KernelSource":
    """Trace the control step of ``mode`` for the structure of ``K`` and of ``gains``.

    The kernel ``<mode>_step(x)`` takes the run-time inputs ``x`` (measurement, reference,
    state: :func:`state_input_size`) and two constant vectors bound once: ``chain``
    (:meth:`ChainConstants.vector` of the controller's model, with ``g``) and ``gains`` (the
    gains, the shared model scalars and the filter coefficients for the step, in the layout
    of the module docstring). It returns the flat outputs: bit for bit the float law run on
    the same numbers. ``general`` (coordinated only) as :func:`coordinated_step`'s.
    """
    tr = codegen.Tracer()
    Ks, gs = K.traced(tr, g)
    x = tr.inputs("x", state_input_size(K.n, mode))
    gains = [1.0 if i in _UNFOLDED.get(mode, ()) else v for i, v in enumerate(gains)]
    k = tr.constants("gains", gains)
    step = STEPS[mode]
    out = step(Ks, gs, x + k) if general is None else step(Ks, gs, x + k, general=general)
    return tr.kernel(kernel_name(mode), [("x", x)], out, [("chain", None), ("gains", None)])


# Kernel libraries by (mode, chain structure, zero slots of the gains, backend): each traced
# and compiled once per process.
_LIBRARIES: dict = {}


def _zeros(v) -> tuple:
    return tuple(i for i, x in enumerate(v) if x == 0.0)


def law_library(K: ChainConstants, g: float, mode: str, gains, backend: str | None = None,
                general: bool | None = None):
    """The :class:`~uavarm_core.codegen.KernelLibrary` of ``mode``'s step for the structure of
    ``K`` and ``gains`` (traced on first use, then cached in the process)."""
    want = backend or codegen.backend_choice()
    key = (mode, K.structure(g), _zeros(gains), len(gains), want, general)
    lib = _LIBRARIES.get(key)
    if lib is None:
        tag = f"control-{mode}-n{K.n}" + ("-general" if general else "")
        lib = codegen.KernelLibrary([law_source(K, g, mode, gains, general)], tag=tag, backend=want)
        _LIBRARIES[key] = lib
    return lib


def finite_gains(gains) -> list:
    """``gains`` as floats with an infinite joint limit as ``+-LIMIT_INF`` (a generated
    kernel's constants are finite; only the limits may be infinite, and they act the same)."""
    out = []
    for v in gains:
        v = float(v)
        out.append(math.copysign(LIMIT_INF, v) if math.isinf(v) else v)
    return out


class LawKernel:
    """The control step of one mode for one model, to be bound to gain vectors.

    Parameters
    ----------
    K : ChainConstants
        The controller's model.
    g : float, [m/s2]
    mode : {"coordinated", "decoupled", "paper"}
    gains : list of float
        A gain vector of the layout (its zeros fold in a traced kernel).
    backend : {None, "auto", "c", "python", "reference"}
        ``"reference"`` runs the law itself on floats (the readable reference, slow); ``"c"``
        or ``"python"`` the generated kernel; None or ``"auto"`` C when it can be had
        (:func:`uavarm_core.codegen.backend_choice`).
    library : uavarm_core.codegen.KernelLibrary, optional
        Kernels to use when they fit (an FMU's shipped ones); otherwise the law is traced.
    general : bool, optional
        Coordinated mode: force the general path (True) on the roll-tilt wrist; None decides
        from the chain (:func:`coordinated_step`).

    Attributes
    ----------
    backend : str
        What runs: ``"c"``, ``"python"`` or ``"reference"``.
    origin : str
        ``"given"`` (``library`` served), ``"traced"`` or ``"reference"``.
    note : str
        Why ``library`` did not serve (empty otherwise).
    """

    def __init__(self, K: ChainConstants, g: float, mode: str, gains, backend: str | None = None,
                 library=None, general: bool | None = None):
        self.K, self.g, self.mode = K, float(g), mode
        self.general = general if mode == "coordinated" else None
        # Refuse an arm the law cannot serve before anything is traced or bound.
        if mode == "coordinated" and K.n < 2:
            coordinated_step(K, g, [])
        elif mode != "coordinated":
            require_roll_tilt(K, f"{mode} (mode {1 if mode == 'paper' else 2})")
        self._want = None if backend in (None, "auto") else backend
        self._chain = K.vector(self.g)
        self.note = ""
        self._first = None  # (gains, bound kernel) of the check that ``library`` fits
        if backend == "reference":
            self.lib, self.backend, self.origin = None, "reference", "reference"
            return
        if library is not None and self.general is None:
            try:
                if kernel_name(mode) not in library.sources:
                    raise codegen.StructureError(f"no kernel {kernel_name(mode)} in {library.tag}")
                gains = [float(v) for v in gains]
                self._first = (gains, library.bind(kernel_name(mode), chain=self._chain, gains=gains))
                self.lib, self.backend, self.origin = library, library.backend, "given"
                return
            except codegen.StructureError as exc:
                self.note = str(exc)
        self.lib = law_library(K, self.g, mode, finite_gains(gains), self._want, self.general)
        self.backend, self.origin = self.lib.backend, "traced"

    def bind(self, gains):
        """``f(x) -> outputs`` with ``gains`` bound; ``x`` the run-time inputs."""
        gains = finite_gains(gains) if self.lib is not None else [float(v) for v in gains]
        if self._first is not None and self._first[0] == gains:
            return self._first[1]
        if self.lib is None:
            step, K, g = STEPS[self.mode], self.K, self.g
            if self.general is not None:
                return lambda x: step(K, g, x + gains, general=self.general)
            return lambda x: step(K, g, x + gains)
        try:
            return self.lib.bind(kernel_name(self.mode), chain=self._chain, gains=gains)
        except codegen.StructureError:
            # A zero the kernel folded is nonzero here: a kernel for this structure.
            self.lib = law_library(self.K, self.g, self.mode, gains, self._want, self.general)
            return self.lib.bind(kernel_name(self.mode), chain=self._chain, gains=gains)
