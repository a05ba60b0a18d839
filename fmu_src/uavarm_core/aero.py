"""Rotor aerodynamics: rotor drag, flapping, translational lift, parasitic drag, ground effect
(docs/model.md, "Rotor aerodynamics").

The wrench that the rotors and the air exert on the body, in B about the body origin, follows
RotorPy's ``Multirotor.compute_body_wrench`` (the tests hold the two together) with a
Cheeseman-Bennett ground effect on top. Each rotor's speed comes from its thrust state,
``Omega_i = sqrt(f_i / rotor.k_eta)``; ``v_i = v_air + omega_B x r_i`` is the airspeed at hub i,
``v_air = v_B - R^T wind``:

* rotor drag (H-force) at hub i: ``H_i = -Omega_i diag(k_d, k_d, k_z) v_i``;
* blade flapping moment: ``-k_flap Omega_i (v_i x z_B)``;
* thrust with translational lift and ground effect: ``T_i = g_i (f_i + k_h (v_ix^2 + v_iy^2))``,
  ``g_i = 1 / (1 - (R / 4 z_i)^2)`` with ``z_i`` the hub's height above the ground plane,
  floored at :data:`GROUND_HEIGHT_MIN` rotor radii (the cap of the factor);
* the yaw moment stays ``-s_i kappa f_i``;
* parasitic drag at the body origin: ``D = -|v_air| diag(c_D) v_air``.

Written once on scalars (:func:`body_wrench_rec`), traced into the plant's step and outputs
kernels (``uavarm_core.plant``); the hub positions are read from the allocation matrix of
``uavarm_core.rotors`` (column i of ``A`` is ``[1, y_i, -x_i, -s_i kappa]``), so the layout has
one source. With every coefficient zero (the defaults) the plant runs its kernels without this
module, so that it is bit for bit the plant without aerodynamics.
"""
from __future__ import annotations

from dataclasses import dataclass

from . import scalar
from .paramtools import group, param, vector

# Floor of the hub height in the ground-effect factor, in rotor radii: Cheeseman and Bennett's
# image-vortex result diverges at z = R/4 and is held valid down to about z = R/2, where the
# factor is 1 / (1 - 1/4) = 4/3, its cap.
GROUND_HEIGHT_MIN = 0.5

ParasiticDrag = vector("ParasiticDrag", ("x", "y", "z"), (0.0, 0.0, 0.0), "N.s2/m2",
                       "parasitic (frame) drag coefficient along B axis", __name__)


@dataclass
class GroundParams:
    """A horizontal ground plane for the ground effect (active when ``rotor.radius > 0``)."""

    z: float = param(0.0, "m", "height of the ground plane in W (ground effect acts when rotor.radius > 0)")


@dataclass
class AeroParams:
    """Rotor aerodynamics (RotorPy's coefficients); all zero = no aerodynamic effect."""

    k_d: float = param(0.0, "kg/rad", "rotor drag (H-force) coefficient in the rotor plane")
    k_z: float = param(0.0, "kg/rad", "induced-inflow drag coefficient along the rotor axis")
    k_h: float = param(0.0, "kg/m", "translational lift coefficient")
    k_flap: float = param(0.0, "kg.m/rad", "blade flapping moment coefficient")
    c_D: ParasiticDrag = group(ParasiticDrag)
    ground: GroundParams = group(GroundParams)


# The aerodynamic parameters in the order of the kernels' constant vector ``aero``.
AERO_CONSTANTS = ("rotor.k_eta", "aero.k_d", "aero.k_z", "aero.k_h", "aero.k_flap", "aero.c_D.x",
                  "aero.c_D.y", "aero.c_D.z", "aero.ground.z", "rotor.radius")


def aero_constants_rec(value) -> list:
    """The constant vector ``aero`` of the plant's kernels (:data:`AERO_CONSTANTS`),
    ``value(name)`` giving each parameter (a float, or a traced input)."""
    return [value(k) for k in AERO_CONSTANTS]


def aero_active(ac) -> bool:
    """Whether the constant vector ``ac`` (floats) has any aerodynamic effect: the plant then
    runs its aerodynamic step kernels."""
    return any(v != 0.0 for v in ac)


def ground_factor_rec(radius, height):
    """Cheeseman-Bennett factor ``1 / (1 - (R / 4 z)^2)`` with ``z`` floored at
    ``GROUND_HEIGHT_MIN R`` (so at most 4/3); 1 for ``R = 0``. Scalars [m]."""
    z = scalar.fmax(height, GROUND_HEIGHT_MIN * radius)
    rho = radius / scalar.select(z > 0.0, 4.0 * z, 1.0)
    return 1.0 / (1.0 - rho * rho)


def body_wrench_rec(ac, A, f, R, p, va, w):
    """The rotors' and the air's wrench on the body, in B about the body origin.

    Parameters
    ----------
    ac : sequence of 10 scalars
        :data:`AERO_CONSTANTS`.
    A : 4 rows of 4 scalars
        The allocation matrix (``uavarm_core.rotors.allocation_rec``): hub i at
        ``[-A[2][i], A[1][i], 0]`` in B, yaw moment ``A[3][i] f_i``.
    f : 4 scalars, [N]
        The rotors' thrust states ``k_eta Omega_i^2``.
    R : 9 scalars
        ``R_WB`` row-major.
    p : 3 scalars, [m]
        Body origin in W (for the hub heights).
    va, w : 3 scalars each, [m/s], [rad/s]
        Airspeed of the body origin and angular velocity, in B.

    Returns
    -------
    (wrench, extra, factors)
        ``wrench = [sum T_i, sum y_i T_i, -sum x_i T_i, sum A[3][i] f_i]`` (the thrusts' share, in
        the order of ``rotors.wrench_rec``), ``extra = [F_x, F_y, F_z, M_x, M_y, M_z]`` (rotor
        drag, flapping and parasitic drag) and the four ground factors ``g_i``. The total force
        is ``[extra[0], extra[1], wrench[0] + extra[2]]``, the moment ``wrench[1:] + extra[3:]``.
    """
    k_eta, k_d, k_z, k_h, k_flap, cdx, cdy, cdz, gz, radius = ac
    inv = scalar.select(k_eta > 0.0, k_eta, 1.0)
    vx, vy, vz = va
    wx, wy, wz = w
    T, factors = [], []
    Fx = Fy = Fz = Mx = My = Mz = 0.0
    for i in range(4):
        xi, yi = -A[2][i], A[1][i]
        om = scalar.select(k_eta > 0.0, scalar.sqrt(f[i] / inv), 0.0)
        # Hub airspeed v + omega x r_i (r_i in the rotor plane z_B = 0).
        hx, hy, hz = vx - wz * yi, vy + wz * xi, vz + (wx * yi - wy * xi)
        g = ground_factor_rec(radius, p[2] + (R[6] * xi + R[7] * yi) - gz)
        factors.append(g)
        T.append(g * (f[i] + k_h * (hx * hx + hy * hy)))
        Hx, Hy, Hz = -om * (k_d * hx), -om * (k_d * hy), -om * (k_z * hz)
        Fx, Fy, Fz = Fx + Hx, Fy + Hy, Fz + Hz
        # r_i x H_i plus the flapping moment -k_flap Omega (v_i x z_B) = -k_flap Omega [hy, -hx, 0].
        Mx = Mx + (yi * Hz - k_flap * om * hy)
        My = My + (-xi * Hz + k_flap * om * hx)
        Mz = Mz + (xi * Hy - yi * Hx)
    speed = scalar.sqrt(vx * vx + vy * vy + vz * vz)
    Fx, Fy, Fz = Fx - speed * (cdx * vx), Fy - speed * (cdy * vy), Fz - speed * (cdz * vz)
    wrench = [row[0] * T[0] + row[1] * T[1] + row[2] * T[2] + row[3] * T[3] for row in A[:3]]
    wrench.append(A[3][0] * f[0] + A[3][1] * f[1] + A[3][2] * f[2] + A[3][3] * f[3])
    return wrench, [Fx, Fy, Fz, Mx, My, Mz], factors


def air_outputs_rec(ac, A, f, R, p, va, w) -> list:
    """``[air.F.x, .y, .z, air.M.x, .y, .z, ground.factor1..4]``: the total of
    :func:`body_wrench_rec`, as RotorPy's ``compute_body_wrench`` returns it."""
    wrench, e, factors = body_wrench_rec(ac, A, f, R, p, va, w)
    return [e[0], e[1], wrench[0] + e[2], wrench[1] + e[3], wrench[2] + e[4], wrench[3] + e[5]] + factors


# The preset `uavarm run --aero on`: RotorPy's AscTec Hummingbird (rotorpy.vehicles.
# hummingbird_params: mass 0.5 kg, arm 0.17 m, rotor radius 0.10 m) scaled to this vehicle
# (docs/model.md, "Rotor aerodynamics"): forces at a given rotor speed and airspeed scale with
# the hover thrust (the weight ratio W = 1.75 kg / 0.5 kg, keeping the Hummingbird's hover
# rotor speed), lengths with S = rotor.L / 0.17 m, the frame's drag with its area S^2.
HUMMINGBIRD = {"mass": 0.5, "arm": 0.17, "rotor_radius": 0.10, "k_eta": 5.57e-06, "k_d": 1.19e-04,
               "k_z": 2.32e-04, "k_h": 3.39e-3, "k_flap": 0.0, "c_Dx": 0.5e-2, "c_Dy": 0.5e-2, "c_Dz": 1e-2}


def preset(total_mass: float, rotor_L: float, ref: dict = HUMMINGBIRD) -> dict:
    """The ``--aero on`` parameter values ``{name: value}`` for a vehicle of ``total_mass`` [kg]
    and rotor arm ``rotor_L`` [m], scaled from ``ref`` (RotorPy's Hummingbird) by the rule
    above; the ground plane at z = 0."""
    W, S = total_mass / ref["mass"], rotor_L / ref["arm"]
    return {"rotor.k_eta": ref["k_eta"] * W, "aero.k_d": ref["k_d"] * W, "aero.k_z": ref["k_z"] * W,
            "aero.k_h": ref["k_h"] * W, "aero.k_flap": ref["k_flap"] * W * S,
            "aero.c_D.x": ref["c_Dx"] * S * S, "aero.c_D.y": ref["c_Dy"] * S * S,
            "aero.c_D.z": ref["c_Dz"] * S * S, "aero.ground.z": 0.0, "rotor.radius": ref["rotor_radius"] * S,
            # The rotor drag and the parasitic drag replace the kit's lumped linear body drag,
            # which stands for both: kept, it would count the translational drag twice.
            "drag.lin.x": 0.0, "drag.lin.y": 0.0, "drag.lin.z": 0.0}
