"""The plant: state, fixed-step RK4 integration and outputs of the flying arm (docs/model.md).

The state is ``x = [p (3), quat (4), q (n), v_B (3), omega_B (3), dq (n)]`` plus the four motor
thrusts. One call of :meth:`PlantModel.step` integrates one communication step on equal
sub-steps of at most ``solver.h_max`` that end exactly on the communication point, so the
outputs at an instant do not depend on the communication step (for the same input signal).
Inputs are held constant over a step (zero-order hold), as FMI co-simulation prescribes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .chain import Chain, arm_chain
from .fastdyn import FastDynamics
from .params import PlantParams, validate_plant_params
from .rotation import euler_to_quat
from .rotors import RotorSet

# Validity envelope of the model: beyond these the rigid-body model (and the integrator's
# step) no longer describe a flying arm, so the step ends with an error instead of going on.
MAX_SPEED = 100.0        # m/s, body linear speed
MAX_BODY_RATE = 200.0    # rad/s, body angular rate
MAX_JOINT_RATE = 500.0   # rad/s
MAX_DISTANCE = 1.0e5     # m from the world origin
# |cos(theta_E)| floor for the EE Euler rates at the EE pitch singularity (reported, not used).
EULER_COS_FLOOR = 1e-9


class PlantError(RuntimeError):
    """A step that cannot be taken: non-finite input, or a state leaving the model's validity."""


@dataclass(frozen=True)
class StateLayout:
    """Named slices of the plant state ``x = [p (3), quat (4), q (n), xi (6 + n)]`` with
    ``xi = [v_B, omega_B, dq]`` contiguous, as the dynamics take it."""

    n: int

    @property
    def p(self):
        return slice(0, 3)

    @property
    def quat(self):
        return slice(3, 7)

    @property
    def q(self):
        return slice(7, 7 + self.n)

    @property
    def xi(self):
        return slice(7 + self.n, 13 + 2 * self.n)

    @property
    def v(self):
        return slice(7 + self.n, 10 + self.n)

    @property
    def omega(self):
        return slice(10 + self.n, 13 + self.n)

    @property
    def dq(self):
        return slice(13 + self.n, 13 + 2 * self.n)

    @property
    def size(self):
        return 13 + 2 * self.n


def _quat_rot(qw, qx, qy, qz):
    """Row-major R_WB of a unit quaternion, on floats."""
    return (
        1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy),
        2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx),
        2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy),
    )


def _euler_of(R):
    """ZYX Euler angles of a row-major rotation (9 floats), as rotation.rot_to_euler."""
    return (math.atan2(R[7], R[8]), -math.asin(max(-1.0, min(1.0, R[6]))), math.atan2(R[3], R[0]))


class PlantModel:
    """The flying arm as a stepping simulator.

    Parameters
    ----------
    params : PlantParams
        Validated here; a physically impossible value raises ``ParameterError``.
    chain : Chain, optional
        The arm; by default :func:`arm_chain` of ``params``. Any number of joints.
    dynamics : object, optional
        Forward-dynamics backend with ``accel(R, q, xi, tau, f_tool_world)``; default
        :class:`FastDynamics`.
    """

    def __init__(self, params: PlantParams, chain: Chain | None = None, dynamics=None):
        validate_plant_params(params)
        self.params = params
        self.chain = chain if chain is not None else arm_chain(params)
        self.layout = StateLayout(self.chain.n)
        self.fast = FastDynamics(self.chain, params.g)
        self.dyn = dynamics if dynamics is not None else self.fast
        r = params.rotor
        self.rotors = RotorSet(r.L, r.kappa, r.f_max, r.tau_m)
        d = params.drag
        self._c_lin = (d.lin.x, d.lin.y, d.lin.z)
        self._c_rot = (d.rot.x, d.rot.y, d.rot.z)
        self._friction = params.arm.friction
        self._tau_max = params.arm.tau_max
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Set the initial state from ``params.init`` (hover thrust in the motors)."""
        ini = self.params.init
        n = self.chain.n
        quat = euler_to_quat(np.array([ini.euler.phi, ini.euler.theta, ini.euler.psi]))
        q0 = [ini.q1, ini.q2][:n] + [0.0] * max(0, n - 2)
        dq0 = [ini.dq1, ini.dq2][:n] + [0.0] * max(0, n - 2)
        self.x = (
            [ini.p.x, ini.p.y, ini.p.z]
            + [float(c) for c in quat]
            + q0
            + [ini.v.x, ini.v.y, ini.v.z, ini.omega.x, ini.omega.y, ini.omega.z]
            + dq0
        )
        # The motors start at the hover share of the total weight: every scenario starts in
        # hover, and the motor state must not depend on an input (no direct feedthrough).
        hover = self.chain.total_mass * self.params.g / 4.0
        self.thrust = [min(max(hover, 0.0), self.rotors.f_max)] * 4
        self.t = 0.0
        self._check_state(self.x, self.t)

    def get_state(self) -> dict:
        """Everything needed to repeat the future bit for bit (JSON-serialisable)."""
        return {"x": list(self.x), "thrust": list(self.thrust), "t": self.t}

    def set_state(self, state: dict) -> None:
        x, thrust = [float(v) for v in state["x"]], [float(v) for v in state["thrust"]]
        if len(x) != self.layout.size or len(thrust) != 4:
            raise PlantError(
                f"state has {len(x)} states and {len(thrust)} thrusts, expected "
                f"{self.layout.size} and 4"
            )
        self.x, self.thrust, self.t = x, thrust, float(state["t"])

    # ------------------------------------------------------------------ dynamics
    def derivative(self, x, wrench, tau_joint, wind, f_ext):
        """``dx/dt`` for the rotors' wrench ``[f, tau_x, tau_y, tau_z]`` and joint torques
        ``tau_joint`` (floats)."""
        L = self.layout
        n = L.n
        qw, qx, qy, qz = x[3], x[4], x[5], x[6]
        R = _quat_rot(qw, qx, qy, qz)
        q = x[L.q]
        xi = x[L.xi]
        vx, vy, vz, wx, wy, wz = xi[0], xi[1], xi[2], xi[3], xi[4], xi[5]
        dq = xi[6:]
        f, tx, ty, tz = wrench
        # Drag acts on the air-relative velocity, wind taken to B: R^T wind.
        ax = vx - (R[0] * wind[0] + R[3] * wind[1] + R[6] * wind[2])
        ay = vy - (R[1] * wind[0] + R[4] * wind[1] + R[7] * wind[2])
        az = vz - (R[2] * wind[0] + R[5] * wind[1] + R[8] * wind[2])
        cl, cr = self._c_lin, self._c_rot
        fr = self._friction
        tau = [
            -cl[0] * ax, -cl[1] * ay, f - cl[2] * az,
            tx - cr[0] * wx, ty - cr[1] * wy, tz - cr[2] * wz,
        ] + [tau_joint[i] - fr * dq[i] for i in range(n)]
        dxi = self.dyn.accel(R, q, xi, tau, f_ext)
        dp = [
            R[0] * vx + R[1] * vy + R[2] * vz,
            R[3] * vx + R[4] * vy + R[5] * vz,
            R[6] * vx + R[7] * vy + R[8] * vz,
        ]
        dquat = [
            -0.5 * (qx * wx + qy * wy + qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy + qz * wx - qx * wz),
            0.5 * (qw * wz + qx * wy - qy * wx),
        ]
        return dp + dquat + list(dq) + list(dxi)

    def step(self, dt: float, u, wind=(0.0, 0.0, 0.0), f_ext=(0.0, 0.0, 0.0)) -> None:
        """Advance by ``dt`` with the inputs held; on error the state is left untouched.

        Parameters
        ----------
        dt : float, [s]
        u : sequence of 4 + n floats
            ``[f, tau_x, tau_y, tau_z, tau_q1, ...]`` as commanded (saturated here).
        wind : sequence of 3 floats, [m/s] in W
        f_ext : sequence of 3 floats, [N] in W at the tool point

        Raises
        ------
        PlantError
            Non-finite input or step, or a state leaving the validity envelope.
        """
        n = self.chain.n
        vals = list(u) + list(wind) + list(f_ext) + [dt]
        if len(u) != 4 + n:
            raise PlantError(f"u has {len(u)} entries, expected {4 + n}")
        if not all(math.isfinite(v) for v in vals):
            raise PlantError(f"non-finite input at t = {self.t:.6g} s")
        if dt <= 0.0:
            raise PlantError(f"step size {dt!r} must be positive")
        # Plain floats from here on: numpy scalars would slow every operation of the step.
        u = [float(v) for v in u]
        wind = [float(v) for v in wind]
        f_ext = [float(v) for v in f_ext]
        f_cmd = self.rotors.command(u[:4])
        tm = self._tau_max
        tau_joint = [min(max(t, -tm), tm) for t in u[4:]]
        nsub = max(1, math.ceil(dt / self.params.solver.h_max - 1e-9))
        h = dt / nsub
        x, thrust = self.x, self.thrust
        lag, wrench = self.rotors.lag, self.rotors.wrench
        deriv = self.derivative
        lagged = self.rotors.tau_m > 0.0
        if not lagged:  # ideal motors: one wrench for the whole step
            w0 = w_mid = w_end = wrench(f_cmd)
            th_end = f_cmd
        for k in range(nsub):
            if lagged:
                th_end = lag(thrust, f_cmd, h)
                w0, w_mid, w_end = wrench(thrust), wrench(lag(thrust, f_cmd, 0.5 * h)), wrench(th_end)
            k1 = deriv(x, w0, tau_joint, wind, f_ext)
            x2 = [a + 0.5 * h * b for a, b in zip(x, k1)]
            k2 = deriv(x2, w_mid, tau_joint, wind, f_ext)
            x3 = [a + 0.5 * h * b for a, b in zip(x, k2)]
            k3 = deriv(x3, w_mid, tau_joint, wind, f_ext)
            x4 = [a + h * b for a, b in zip(x, k3)]
            k4 = deriv(x4, w_end, tau_joint, wind, f_ext)
            h6 = h / 6.0
            x = [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
            # Project back on the unit quaternions (RK4 drifts off them at O(h^5)).
            qn = math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6])
            if qn > 0.0 and math.isfinite(qn):
                x[3], x[4], x[5], x[6] = x[3] / qn, x[4] / qn, x[5] / qn, x[6] / qn
            thrust = th_end
            self._check_state(x, self.t + (k + 1) * h)
        self.x, self.thrust = x, list(thrust)
        self.t = self.t + dt

    def _check_state(self, x, t: float) -> None:
        L = self.layout
        if not all(math.isfinite(v) for v in x):
            bad = [i for i, v in enumerate(x) if not math.isfinite(v)]
            raise PlantError(f"state became non-finite at t = {t:.6g} s (entries {bad})")
        speed = math.sqrt(sum(v * v for v in x[L.v]))
        rate = math.sqrt(sum(v * v for v in x[L.omega]))
        dist = math.sqrt(sum(v * v for v in x[L.p]))
        jrate = max((abs(v) for v in x[L.dq]), default=0.0)
        for what, val, lim, unit in (
            ("body speed", speed, MAX_SPEED, "m/s"),
            ("body angular rate", rate, MAX_BODY_RATE, "rad/s"),
            ("joint rate", jrate, MAX_JOINT_RATE, "rad/s"),
            ("distance from the origin", dist, MAX_DISTANCE, "m"),
        ):
            if val > lim:
                raise PlantError(
                    f"{what} {val:.4g} {unit} exceeds the model's validity limit {lim:g} {unit} "
                    f"at t = {t:.6g} s"
                )

    # ------------------------------------------------------------------ outputs
    def outputs(self) -> dict[str, float]:
        """Output values by name at the current state (docs/model.md, "FMU interfaces": UAVARMPlant)."""
        x, L = self.x, self.layout
        qw, qx, qy, qz = x[L.quat]
        R = _quat_rot(qw, qx, qy, qz)
        q, dq = x[L.q], x[L.dq]
        euler = _euler_of(R)
        ee = self.fast.tool_kinematics(R, x[L.p], q, x[L.xi])
        out = {
            "p.x": x[0], "p.y": x[1], "p.z": x[2],
            "quat.w": qw, "quat.x": qx, "quat.y": qy, "quat.z": qz,
            "euler.phi": float(euler[0]), "euler.theta": float(euler[1]), "euler.psi": float(euler[2]),
            "v.x": x[L.v][0], "v.y": x[L.v][1], "v.z": x[L.v][2],
            "omega.x": x[L.omega][0], "omega.y": x[L.omega][1], "omega.z": x[L.omega][2],
        }
        for i in range(self.chain.n):
            out[f"q{i + 1}"] = q[i]
            out[f"dq{i + 1}"] = dq[i]
        eul_E = _euler_of(ee["R"])
        wE = ee["omega_E"]  # EE angular velocity in E axes
        sp, cp = math.sin(eul_E[0]), math.cos(eul_E[0])
        ct = math.cos(eul_E[1])
        ct = math.copysign(max(abs(ct), EULER_COS_FLOOR), ct)
        tt = math.sin(eul_E[1]) / ct
        rates = (
            wE[0] + sp * tt * wE[1] + cp * tt * wE[2],
            cp * wE[1] - sp * wE[2],
            (sp * wE[1] + cp * wE[2]) / ct,
        )
        for k, key in enumerate(("x", "y", "z")):
            out[f"ee.p.{key}"] = ee["p"][k]
            out[f"ee.v.{key}"] = ee["v"][k]
        for k, key in enumerate(("phi", "theta", "psi")):
            out[f"ee.euler.{key}"] = float(eul_E[k])
            out[f"ee.euler_rate.{key}"] = rates[k]
        for i in range(4):
            out[f"rotor.f{i + 1}"] = self.thrust[i]
        out["energy"] = self.fast.energy(x[L.p], R, q, x[L.xi])
        return out
