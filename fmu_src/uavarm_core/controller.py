"""The end-effector controller of the flying arm: coordinated, paper and decoupled laws.

All three laws are pure numpy on the core's kinematics and dynamics (:mod:`.dynamics`) and
keep their few internal states (integrators, command filters) in :class:`Controller`, which an
FMU adapter or a script drives with :meth:`Controller.output` (read-only, valid whenever the
inputs are known) and :meth:`Controller.advance` (moves the internal states over a step).

The coordinated law (docs/controller.md):

* The EE position is produced by the translation of the system's centre of mass (CoM), whose
  acceleration only thrust, gravity, drag and external forces change. The CoM reference is the
  EE reference minus the EE-CoM offset ``d`` predicted from the reference alone (nominal
  attitude and joint angles), with its derivatives from a command filter; the measured offset
  enters only through a slow low-pass. A PID (integral on the EE error) closes the CoM loop.
* The thrust direction gives the UAV roll/pitch reference; the EE orientation is produced by
  the UAV yaw together with the joints, which compensate the UAV roll and pitch.
* Body and joint torques come from the full coupled model ``M xi' + C xi + G = B_u u + Q`` for
  the commanded thrust and the commanded rotational accelerations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .chain import arm_chain
from .dynamics import arm_ee_kinematics
from .fastdyn import FastDynamics
from .lyapunov import rotation_euler
from .filters import CommandFilter, LowPass
from .paper_law import (
    PaperGains,
    advance_attitude_reference,
    paper_terms,
    report_lyapunov,
    thrust_attitude_reference,
    validate_paper_gains,
)
from .params import ModelParams, validate_model_params
from .paramtools import ParameterError, group, param
from .rotation import (
    cross,
    euler_rate_matrix_dot,
    euler_rate_matrix_inv,
    euler_to_rot,
    quat_to_rot,
    rot_to_euler,
    so3_log,
)

MODES = {0: "coordinated", 1: "paper", 2: "decoupled"}


class ControllerError(ValueError):
    """An input the controller cannot act on (non-finite, or a singular reference)."""


@dataclass
class CoordinatedGains:
    pos_kp: float = param(48.0, "1/s2", "CoM position loop stiffness")
    pos_kd: float = param(12.0, "1/s", "CoM position loop damping")
    pos_ki: float = param(64.0, "1/s3", "integral gain on the EE position error")
    pos_i_max: float = param(0.05, "m.s", "bound on each EE position error integral (anti-windup)")
    pos_err_max: float = param(0.1, "m", "bound on the CoM position error entering the loop")
    vel_err_max: float = param(1.0, "m/s", "bound on the CoM velocity error entering the loop")
    tilt_max: float = param(math.radians(25.0), "rad", "largest thrust tilt from vertical the CoM loop may ask for")
    lift_min: float = param(0.2, "1", "smallest vertical thrust the CoM loop may ask for, as a fraction of the weight")
    offset_tau: float = param(1.0, "s", "time constant of the measured EE-CoM offset correction")
    offset_filter: float = param(120.0, "rad/s", "bandwidth of the filter on the offset predicted from the EE acceleration")
    offset_corr_max: float = param(0.005, "m", "bound on the tilt-induced part of the predicted offset")
    offset_filter1: float = param(80.0, "rad/s", "bandwidth of the filter on the offset with its own tilt correction")
    tilt_kp: float = param(625.0, "1/s2", "UAV tilt (thrust direction) stiffness")
    tilt_kd: float = param(50.0, "1/s", "UAV tilt damping")
    tilt_filter: float = param(30.0, "rad/s", "bandwidth of the thrust-direction command filter")
    att_kp: float = param(625.0, "1/s2", "EE attitude stiffness")
    att_kd: float = param(50.0, "1/s", "EE attitude damping")


@dataclass
class DecoupledGains:
    kx: float = param(16.0, "1/s2", "UAV position stiffness (geometric SE(3) controller)")
    kv: float = param(8.0, "1/s", "UAV velocity damping")
    ki: float = param(4.0, "1/s3", "UAV position integral gain")
    i_max: float = param(0.5, "m.s", "bound on each UAV position error integral")
    kR: float = param(400.0, "1/s2", "UAV attitude stiffness")
    kW: float = param(40.0, "1/s", "UAV angular-rate damping")
    ref_filter: float = param(20.0, "rad/s", "bandwidth of the filter differentiating the UAV pose reference")
    joint_kp: float = param(400.0, "1/s2", "joint PD stiffness (per unit of joint inertia)")
    joint_kd: float = param(40.0, "1/s", "joint PD damping (per unit of joint inertia)")


@dataclass
class ControllerLimits:
    euler_margin: float = param(math.radians(5.0), "rad",
                                "refuse EE references whose pitch is this close to +-90 deg")


@dataclass
class ControllerParams(ModelParams):
    """Controller parameters: the mode, its gains and its own copy of the model parameters."""

    mode: int = param(0, "1", "control law: 0 = coordinated, 1 = paper, 2 = decoupled")
    coord: CoordinatedGains = group(CoordinatedGains)
    paper: PaperGains = group(PaperGains)
    decoupled: DecoupledGains = group(DecoupledGains)
    limits: ControllerLimits = group(ControllerLimits)


def validate_controller_params(p: ControllerParams) -> None:
    validate_model_params(p)
    if p.mode not in MODES:
        raise ParameterError(f"mode = {p.mode!r}: must be one of {sorted(MODES)} ({', '.join(MODES.values())})")
    from .paramtools import iter_params

    for info in iter_params(p):
        if info.name.startswith(("coord.", "decoupled.")) and not info.value > 0.0:
            raise ParameterError(f"{info.name} = {info.value!r}: gains must be positive")
    validate_paper_gains(p.paper)
    if not 0.0 < p.limits.euler_margin < math.pi / 2:
        raise ParameterError(f"limits.euler_margin = {p.limits.euler_margin!r}: must be in (0, pi/2)")


@dataclass
class Measurement:
    """The plant state as the controller reads it (docs/model.md, "FMU interfaces")."""

    p: np.ndarray      # (3,) body position in W [m]
    quat: np.ndarray   # (4,) R_WB, (w, x, y, z)
    v: np.ndarray      # (3,) body velocity in B [m/s]
    omega: np.ndarray  # (3,) body angular velocity in B [rad/s]
    q: np.ndarray      # (n,) [rad]
    dq: np.ndarray     # (n,) [rad/s]

    @property
    def xi(self) -> np.ndarray:
        return np.concatenate([self.v, self.omega, self.dq])


@dataclass
class Reference:
    """EE reference pose and its first two derivatives."""

    p: np.ndarray
    euler: np.ndarray
    v: np.ndarray
    euler_rate: np.ndarray
    a: np.ndarray
    euler_acc: np.ndarray


@dataclass
class ControlOutput:
    u: np.ndarray        # (4 + n,) [f, tau_x, tau_y, tau_z, tau_q...]
    V: float             # the paper's Lyapunov function V = V1 + V2 + V3 (eq. 43)
    err_pos: float       # [m]
    err_att: float       # [rad]
    V1: float            # 1/2 |e_p|^2 (eq. 30)
    V2: float            # 1/2 |Theta - Theta_r|^2 with the mode's own Theta_r (eq. 37)
    V3: float            # 1/2 |r_E|^2 (eq. 41)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


def limit_tilt(F: np.ndarray, tilt_max: float, lift_min: float) -> tuple[np.ndarray, bool]:
    """Bound a desired force's tilt from vertical and its vertical part; say if it was bound."""
    Fz = max(float(F[2]), lift_min)
    Fh = F[:2]
    nh = float(np.hypot(Fh[0], Fh[1]))
    h_max = math.tan(tilt_max) * Fz
    limited = Fz != F[2]
    if nh > h_max:
        Fh = Fh * (h_max / nh)
        limited = True
    return np.array([Fh[0], Fh[1], Fz]), limited


def wrist_ik(R_rel: np.ndarray) -> np.ndarray:
    """Joint angles ``q`` with ``Rx(q1) Ry(q2)`` closest to ``R_rel`` (exact when it has that form)."""
    return np.array([math.atan2(R_rel[2, 1], R_rel[1, 1]), math.atan2(R_rel[0, 2], R_rel[0, 0])])


def body_frame_for(b3: np.ndarray, y_E: np.ndarray) -> np.ndarray:
    """Body rotation with thrust axis ``b3`` whose x axis is perpendicular to the EE y axis.

    The roll-tilt wrist ``Rx(q1) Ry(q2)`` keeps the EE y axis in the body y-z plane, so this
    yaw is the one that lets the two joints produce the EE orientation exactly.
    """
    b1 = _unit(cross(y_E, b3))
    b2 = cross(b3, b1)
    return np.column_stack([b1, b2, b3])


def ee_angular_reference(ref: Reference):
    """EE reference rotation, angular velocity and acceleration (both in W) from Euler data."""
    R_d = euler_to_rot(ref.euler)
    T_inv = euler_rate_matrix_inv(ref.euler)
    w_b = T_inv @ ref.euler_rate                          # body-frame EE angular velocity
    dT = euler_rate_matrix_dot(ref.euler, ref.euler_rate)
    dw_b = T_inv @ (ref.euler_acc - dT @ w_b)             # from T w = dTheta differentiated
    return R_d, R_d @ w_b, R_d @ dw_b


class Controller:
    """Stateful controller; the law is chosen by ``params.mode``.

    Parameters
    ----------
    params : ControllerParams
    """

    def __init__(self, params: ControllerParams):
        validate_controller_params(params)
        self.params = params
        self.chain = arm_chain(params)
        self.fast = FastDynamics(self.chain, params.g)
        self.n = self.chain.n
        self.m_tot = self.chain.total_mass
        self.g_W = np.array([0.0, 0.0, -params.g])
        c = params.coord
        self.offset_filter = CommandFilter(c.offset_filter, 3)
        self.offset_filter1 = CommandFilter(c.offset_filter1, 3)
        self.tilt_filter = CommandFilter(c.tilt_filter, 3)
        self.offset_corr = LowPass(c.offset_tau, 3)
        self.pose_filter = CommandFilter(params.decoupled.ref_filter, 4)
        self._filters = (self.offset_filter, self.offset_filter1, self.tilt_filter, self.offset_corr,
                         self.pose_filter)
        self.integral = [0.0, 0.0, 0.0]
        self.theta_r = None  # paper mode: Theta_r of eq. 53, set to Theta at the first step
        self._D_lin = np.diag([params.drag.lin.x, params.drag.lin.y, params.drag.lin.z])
        self._last = None

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        return {
            "offset_filter": self.offset_filter.get_state(),
            "offset_filter1": self.offset_filter1.get_state(),
            "tilt_filter": self.tilt_filter.get_state(),
            "offset_corr": self.offset_corr.get_state(),
            "pose_filter": self.pose_filter.get_state(),
            "integral": list(self.integral),
            "theta_r": None if self.theta_r is None else list(self.theta_r),
        }

    def set_state(self, s: dict) -> None:
        self.offset_filter.set_state(s["offset_filter"])
        self.offset_filter1.set_state(s["offset_filter1"])
        self.tilt_filter.set_state(s["tilt_filter"])
        self.offset_corr.set_state(s["offset_corr"])
        self.pose_filter.set_state(s["pose_filter"])
        self.integral = list(s["integral"])
        self.theta_r = None if s["theta_r"] is None else [float(v) for v in s["theta_r"]]
        self._last = None

    # ------------------------------------------------------------------ checks
    def check_inputs(self, meas: Measurement, ref: Reference) -> None:
        fields = (("p", meas.p), ("quat", meas.quat), ("v", meas.v), ("omega", meas.omega),
                  ("q", meas.q), ("dq", meas.dq), ("ref.p", ref.p), ("ref.euler", ref.euler),
                  ("ref.v", ref.v), ("ref.euler_rate", ref.euler_rate), ("ref.a", ref.a),
                  ("ref.euler_acc", ref.euler_acc))
        if not np.isfinite(np.concatenate([a for _, a in fields])).all():
            for name, arr in fields:
                if not np.all(np.isfinite(arr)):
                    raise ControllerError(f"input {name} is not finite: {np.asarray(arr).tolist()}")
        qn = float(np.linalg.norm(meas.quat))
        if qn != 0.0 and not 0.5 < qn < 1.5:
            raise ControllerError(f"input quat {meas.quat.tolist()} is not a unit quaternion")
        margin = self.params.limits.euler_margin
        if abs(ref.euler[1]) > math.pi / 2 - margin:
            raise ControllerError(
                f"reference EE pitch ref.euler.theta = {math.degrees(ref.euler[1]):.2f} deg is within "
                f"{math.degrees(margin):.1f} deg of the ZYX Euler singularity at +-90 deg"
            )

    # ------------------------------------------------------------------ public
    def output(self, meas: Measurement, ref: Reference) -> ControlOutput:
        """The control input for the current measurement and reference (state unchanged).

        An all-zero attitude quaternion is what an unconnected (or zero-initialised)
        measurement looks like, not an attitude: the controller then holds its internal states
        and commands the hover thrust of its own model.
        """
        self.check_inputs(meas, ref)
        if not np.any(meas.quat):
            u = np.zeros(4 + self.n)
            u[0] = self.m_tot * self.params.g
            self._last = {}
            self._last_key = self._key(meas, ref)
            return ControlOutput(u, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        mode = self.params.mode
        unstarted = [f for f in self._filters if not f.ready]
        try:
            if mode == 0:
                out, memo = self._coordinated(meas, ref)
            elif mode == 1:
                out, memo = self._paper(meas, ref)
            else:
                out, memo = self._decoupled(meas, ref)
        finally:
            # A law starts a filter at its first input; that start belongs to the inputs the
            # loop steps with (advance), not to whatever a host read the outputs with first
            # (an FMU's input start values at initialization): output() leaves it unstarted.
            started = [f for f in unstarted if f.ready]
            for f in started:
                f.ready = False
        memo = {**memo, "started": started}
        if not np.all(np.isfinite(out.u)):
            raise ControllerError(f"control law produced a non-finite input {out.u.tolist()}")
        self._last = memo
        self._last_key = self._key(meas, ref)
        return out

    @staticmethod
    def _key(meas: Measurement, ref: Reference) -> bytes:
        return b"".join(np.asarray(a, dtype=float).tobytes() for a in (
            meas.p, meas.quat, meas.v, meas.omega, meas.q, meas.dq,
            ref.p, ref.euler, ref.v, ref.euler_rate, ref.a, ref.euler_acc))

    def advance(self, meas: Measurement, ref: Reference, dt: float) -> None:
        """Move the internal states over ``dt`` with this step's inputs held."""
        if self._last is None or self._last_key != self._key(meas, ref):
            self.output(meas, ref)
        memo = self._last
        self._last = None
        for f in memo.get("started", ()):
            f.ready = True  # from the start output() computed for these inputs
        if "offset_u" in memo:
            self.offset_filter.advance(memo["offset_u"], dt)
            self.offset_filter1.advance(memo["offset1_u"], dt)
        if "tilt_u" in memo:
            self.tilt_filter.advance(memo["tilt_u"], dt)
        if "corr_u" in memo:
            self.offset_corr.advance(memo["corr_u"], dt)
        if "pose_u" in memo:
            self.pose_filter.advance(memo["pose_u"], dt)
        if "int_u" in memo:
            lim = memo["int_max"]
            self.integral = [min(max(i + dt * e, -lim), lim) for i, e in zip(self.integral, memo["int_u"])]
        if "theta_r_u" in memo:
            Theta_r, e_Theta, Theta_dot = memo["theta_r_u"]
            self.theta_r = advance_attitude_reference(Theta_r, e_Theta, Theta_dot,
                                                      self.params.paper.gamma, dt)

    # ------------------------------------------------------------------ shared pieces
    def _model_terms(self, meas: Measurement, with_dD: bool = False):
        """Rotation, xi, M, C xi + G and the EE terms (D_E; dD_E only when asked) at the
        measurement."""
        R = quat_to_rot(meas.quat / np.linalg.norm(meas.quat))
        xi = meas.xi
        Rf = R.ravel()
        M = self.fast.mass_matrix(meas.q)
        h = self.fast.nonlinear_effects(Rf, meas.q, xi)
        t = self.fast.ee_terms(Rf, meas.p, meas.q, xi)
        ee = arm_ee_kinematics(meas.p, R, xi, t["R_BE"], t["r_E"], t["J_v"], t["J_w"],
                               t["dJ_v"] if with_dD else None, t["dJ_w"])
        return R, xi, M, h, ee

    def _known_forces(self, R: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """Generalised drag and friction the controller can predict (still air)."""
        p = self.params
        Q = np.zeros(self.chain.nv)
        Q[:3] = -self._D_lin @ xi[:3]
        Q[3:6] = -np.array([p.drag.rot.x, p.drag.rot.y, p.drag.rot.z]) * xi[3:6]
        Q[6:] = -p.arm.friction * xi[6:]
        return Q

    def _torques(self, M, h, Q, f, a_rot):
        """Body and joint torques that give the rotational accelerations ``a_rot`` (5,) under
        thrust ``f``, from the full coupled model (all of M_1, M_c, C, G_e)."""
        rhs = -h[:3] + Q[:3] - M[:3, 3:] @ a_rot
        rhs[2] += f
        dv = np.linalg.solve(M[:3, :3], rhs)
        tau = M[3:, :3] @ dv + M[3:, 3:] @ a_rot + h[3:] - Q[3:]
        return np.concatenate([[f], tau])

    def lyapunov(self, ref: Reference, ee, R: np.ndarray, Theta_r: np.ndarray):
        """The paper's ``(V1, V2, V3, V)`` (eqs. 30, 37, 41, 43) with the mode's own UAV
        attitude reference ``Theta_r`` (ZYX, [rad]) and the paper's Lambda gains."""
        return report_lyapunov(ee, ref, rot_to_euler(R), Theta_r, self.params.paper)

    # ------------------------------------------------------------------ coordinated
    def _coordinated(self, meas: Measurement, ref: Reference):
        gp = self.params.coord
        R, xi, M, h, ee = self._model_terms(meas)
        R_d, w_d, dw_d = ee_angular_reference(ref)
        memo = {}

        # Offset EE - CoM predicted from the reference alone, in two passes. Pass 0: thrust
        # along the EE reference acceleration, body yaw that lets the wrist produce R_d, wrist
        # angles from inverse kinematics. Pass 1: the same with the CoM acceleration that
        # pass 0's offset asks for, which adds the tilt-induced part of the offset. Each pass
        # is differentiated by its own command filter; pass 1 reads only pass 0's filter, so
        # no loop closes through the non-minimum-phase offset response.
        a_thrust = ref.a - self.g_W
        if not self.offset_filter.ready:
            d0 = self._offset_nominal(R_d, a_thrust)  # from rest: the filters start settled
            self.offset_filter.reset_to(d0)
            self.offset_filter1.reset_to(d0)
        d_0 = self._offset_nominal(R_d, a_thrust)
        _, _, dd_0 = self.offset_filter.output()
        d_nom = self._offset_nominal(R_d, a_thrust - np.array(dd_0))
        # Bound the tilt-induced part: on aggressive references (faster than the offset's
        # right-half-plane zero) it would ask for more than the thrust can give.
        corr = d_nom - d_0
        n_corr = float(np.linalg.norm(corr))
        if n_corr > gp.offset_corr_max:
            d_nom = d_0 + corr * (gp.offset_corr_max / n_corr)
        memo["offset_u"] = d_0
        memo["offset1_u"] = d_nom
        _, dd_f, ddd_f = (np.array(v) for v in self.offset_filter1.output())

        # Measured CoM and offset.
        c_B = self.fast.com_body(meas.q)
        p_com = meas.p + R @ c_B
        v_com = R @ (M[:3] @ xi) / self.m_tot
        d_meas = ee.p - p_com
        if not self.offset_corr.ready:
            self.offset_corr.reset_to(d_meas - d_nom)
        memo["corr_u"] = d_meas - d_nom
        d_corr = np.array(self.offset_corr.y)

        # CoM loop with integral action on the EE position error.
        e_E = ref.p - ee.p
        memo["int_u"] = e_E
        memo["int_max"] = gp.pos_i_max
        p_ref = ref.p - d_nom - d_corr
        v_ref = ref.v - dd_f
        a_ref = ref.a - ddd_f
        # Large errors (a start away from the reference) enter bounded, so that the CoM loop
        # asks for a fly-over, not for the largest tilt the rotors can give.
        e_p = _clip_norm(p_ref - p_com, gp.pos_err_max)
        e_v = _clip_norm(v_ref - v_com, gp.vel_err_max)
        a_cmd = a_ref + gp.pos_kd * e_v + gp.pos_kp * e_p + gp.pos_ki * np.array(self.integral)
        F_drag = -R @ (self._D_lin @ meas.v)
        F_d = self.m_tot * (a_cmd - self.g_W) - F_drag
        F_d, limited = limit_tilt(F_d, gp.tilt_max, gp.lift_min * self.m_tot * self.params.g)
        if limited:
            memo["int_u"] = np.zeros(3)  # conditional integration: no windup while limited
        b3 = R[:, 2]
        f = float(F_d @ b3)
        b3_d = _unit(F_d)

        # Thrust-direction command filter: smooth b3_d with its first two derivatives.
        if not self.tilt_filter.ready:
            self.tilt_filter.reset_to(b3_d)
        memo["tilt_u"] = b3_d
        y, dy, ddy = (np.array(v) for v in self.tilt_filter.output())
        b3_f = _unit(y)
        w_tilt = cross(b3_f, dy)         # angular velocity that turns b3_f (perpendicular part)
        dw_tilt = cross(b3_f, ddy)
        w_W = R @ meas.omega
        alpha_tilt = gp.tilt_kp * cross(b3, b3_f) + gp.tilt_kd * (w_tilt - w_W) + dw_tilt
        alpha_tilt_B = R.T @ alpha_tilt

        # EE attitude: SO(3) PD with the reference's angular acceleration as feedforward.
        e_R = so3_log(R_d @ ee.R.T)
        w_E = R @ (meas.omega + ee.J_w @ meas.dq)
        alpha_E = dw_d + gp.att_kp * e_R + gp.att_kd * (w_d - w_E)
        b_a = (R.T @ alpha_E - ee.dJ_w @ meas.dq - cross(meas.omega, ee.J_w @ meas.dq))

        # Rotational accelerations [dω_B (3), ddq (n)]: EE angular acceleration (3 rows) and
        # body tilt about x_B, y_B (2 rows). Body yaw is left to the EE task.
        n = self.n
        A = np.zeros((3 + 2, 3 + n))
        A[:3, :3] = np.eye(3)
        A[:3, 3:] = ee.J_w
        A[3, 0] = 1.0
        A[4, 1] = 1.0
        b = np.concatenate([b_a, alpha_tilt_B[:2]])
        a_rot = np.linalg.lstsq(A, b, rcond=None)[0] if n != 2 else np.linalg.solve(A, b)

        Q = self._known_forces(R, xi)
        u = self._torques(M, h, Q, f, a_rot)
        # V2 with this law's UAV attitude reference: the thrust along F_d, at the UAV's yaw.
        V1, V2, V3, V = self.lyapunov(ref, ee, R, thrust_attitude_reference(F_d, math.atan2(R[1, 0], R[0, 0])))
        out = ControlOutput(u, V, float(np.linalg.norm(e_E)), float(np.linalg.norm(e_R)), V1, V2, V3)
        return out, memo

    def _offset_nominal(self, R_d: np.ndarray, thrust_dir: np.ndarray) -> np.ndarray:
        """EE-CoM offset (W) when the body thrust axis is along ``thrust_dir`` and the wrist
        produces the EE rotation ``R_d``."""
        R_B = body_frame_for(_unit(thrust_dir), R_d[:, 1])
        q = wrist_ik(R_B.T @ R_d)
        com, tool = self.fast.com_and_tool_point_body(q)
        return R_B @ (tool - com)

    # ------------------------------------------------------------------ decoupled
    def _decoupled(self, meas: Measurement, ref: Reference):
        gp = self.params.decoupled
        R = quat_to_rot(meas.quat / np.linalg.norm(meas.quat))
        R_d = euler_to_rot(ref.euler)
        memo = {}
        # Arm inverse kinematics for a level UAV: yaw that lets the wrist produce R_d.
        R_Bd = body_frame_for(np.array([0.0, 0.0, 1.0]), R_d[:, 1])
        q_d = wrist_ik(R_Bd.T @ R_d)
        psi_d = math.atan2(R_Bd[1, 0], R_Bd[0, 0])
        p_d = ref.p - R_Bd @ self.fast.tool_point_body(q_d)
        pose = np.concatenate([p_d, [psi_d]])
        if not self.pose_filter.ready:
            self.pose_filter.reset_to(pose)
        # Unwrap the yaw reference next to the filter's state.
        pose[3] = self.pose_filter.y[3] + math.remainder(pose[3] - self.pose_filter.y[3], 2 * math.pi)
        memo["pose_u"] = pose
        y, dy, ddy = (np.array(v) for v in self.pose_filter.output())
        p_f, v_f, a_f = y[:3], dy[:3], ddy[:3]

        # Geometric SE(3) controller (Lee, Leok, McClamroch) on the UAV with the total mass.
        v_W = R @ meas.v
        e_x = meas.p - p_f
        e_v = v_W - v_f
        memo["int_u"] = -e_x
        memo["int_max"] = gp.i_max
        F = self.m_tot * (-gp.kx * e_x - gp.kv * e_v + gp.ki * np.array(self.integral) + a_f - self.g_W)
        f = float(F @ R[:, 2])
        b3d = _unit(F)
        b1c = np.array([math.cos(y[3]), math.sin(y[3]), 0.0])
        b2d = _unit(cross(b3d, b1c))
        Rc = np.column_stack([cross(b2d, b3d), b2d, b3d])
        e_R = 0.5 * _vee(Rc.T @ R - R.T @ Rc)
        W_d = np.array([0.0, 0.0, dy[3]])
        e_W = meas.omega - R.T @ Rc @ W_d
        J = np.diag([self.params.body.I.xx, self.params.body.I.yy, self.params.body.I.zz])
        tau_B = -gp.kR * (J @ e_R) - gp.kW * (J @ e_W) + cross(meas.omega, J @ meas.omega)
        tau_B += J @ (R.T @ Rc @ np.array([0.0, 0.0, ddy[3]]))

        # Independent joint PD with the arm's own gravity compensation at the measured attitude.
        _, _, M, _, ee = self._model_terms(meas)
        G = self.fast.gravity(R.ravel(), meas.q)
        Mm = M[6:, 6:]
        tau_q = Mm @ (gp.joint_kp * (q_d - meas.q) - gp.joint_kd * meas.dq) + G[6:]
        u = np.concatenate([[f], tau_B, tau_q])
        e_E = ref.p - ee.p
        V1, V2, V3, V = self.lyapunov(ref, ee, R, rotation_euler(Rc.ravel().tolist()))  # V2 towards Rc
        out = ControlOutput(u, V, float(np.linalg.norm(e_E)),
                            float(np.linalg.norm(so3_log(R_d @ ee.R.T))), V1, V2, V3)
        return out, memo

    # ------------------------------------------------------------------ paper
    def _paper(self, meas: Measurement, ref: Reference):
        """The paper's law (:mod:`.paper_law`); its one state is ``Theta_r`` of eq. 53."""
        t = paper_terms(self.params, self.chain, self.fast, meas, ref, self.theta_r)
        V1, V2, V3, V = self.lyapunov(ref, t.ee, t.R, t.Theta_r)
        err_att = float(np.linalg.norm(so3_log(euler_to_rot(ref.euler) @ t.ee.R.T)))
        out = ControlOutput(t.u, V, float(np.linalg.norm(ref.p - t.ee.p)), err_att, V1, V2, V3)
        return out, {"theta_r_u": (list(t.Theta_r), list(t.e_Theta), list(t.Theta_dot))}


def _vee(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1], S[0, 2], S[1, 0]])
