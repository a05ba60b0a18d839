"""Plant parameters: one dataclass per component, the single source of every default.

Field metadata carries unit and description; the FMU variables, the modelDescription units and
the README's parameter table are generated from these classes (docs/model.md, "Parameters").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .paramtools import ParameterError, group, iter_params, param, vector


def _vec(name: str, keys: tuple[str, ...], defaults: tuple[float, ...], unit: str, what: str):
    return vector(name, keys, defaults, unit, what, __name__)


XYZ = ("x", "y", "z")

Inertia1 = _vec("Inertia1", ("xx", "yy", "zz"), (2.8125e-4, 2.8125e-4, 7.5e-6), "kg.m2",
                "link 1 principal inertia about its CoM in L1 axes")
Inertia2 = _vec("Inertia2", ("xx", "yy", "zz"), (5.2083e-4, 5.2083e-4, 5.0e-6), "kg.m2",
                "link 2 principal inertia about its CoM in L2 axes")
BodyInertia = _vec("BodyInertia", ("xx", "yy", "zz"), (0.015, 0.015, 0.028), "kg.m2",
                   "UAV body principal inertia about its CoM in B axes")
LinDrag = _vec("LinDrag", XYZ, (0.25, 0.25, 0.30), "N.s/m", "body linear drag coefficient along B axis")
RotDrag = _vec("RotDrag", XYZ, (0.01, 0.01, 0.01), "N.m.s/rad", "body rotational drag coefficient about B axis")
InitP = _vec("InitP", XYZ, (0.0, 0.0, 1.0), "m", "initial body position in W")
InitEuler = _vec("InitEuler", ("phi", "theta", "psi"), (0.0, 0.0, 0.0), "rad",
                 "initial body ZYX Euler angle")
InitV = _vec("InitV", XYZ, (0.0, 0.0, 0.0), "m/s", "initial body velocity in B")
InitOmega = _vec("InitOmega", XYZ, (0.0, 0.0, 0.0), "rad/s", "initial body angular velocity in B")


@dataclass
class BodyParams:
    """The UAV body: mass and principal inertia."""

    m: float = param(1.5, "kg", "UAV body mass")
    I: BodyInertia = group(BodyInertia)


@dataclass
class ArmParams:
    """The 2-link arm: joint 1 offset, link lengths, centres of mass, masses and inertias, joint friction and torque limit."""

    d0: float = param(0.05, "m", "joint 1 below the body CoM along -z_B")
    l1: float = param(0.15, "m", "link 1 length")
    c1: float = param(0.075, "m", "link 1 CoM distance from joint 1")
    m1: float = param(0.15, "kg", "link 1 mass")
    I1: Inertia1 = group(Inertia1)
    l2: float = param(0.25, "m", "link 2 length (joint 2 to tool point)")
    c2: float = param(0.125, "m", "link 2 CoM distance from joint 2")
    m2: float = param(0.10, "kg", "link 2 mass")
    I2: Inertia2 = group(Inertia2)
    friction: float = param(0.01, "N.m.s/rad", "joint viscous friction")
    tau_max: float = param(5.0, "N.m", "joint torque limit (symmetric)")


@dataclass
class PayloadParams:
    """A point-mass payload at the tool point."""

    m: float = param(0.0, "kg", "point-mass payload at the tool point")


@dataclass
class DragParams:
    """Linear and rotational body drag."""

    lin: LinDrag = group(LinDrag)
    rot: RotDrag = group(RotDrag)


@dataclass
class RotorParams:
    """The four rotors: arm length, drag-torque ratio, thrust limit, motor lag."""

    L: float = param(0.215, "m", "rotor arm length (X layout)")
    kappa: float = param(0.016, "m", "rotor drag-torque to thrust ratio")
    f_max: float = param(10.0, "N", "maximum thrust of one rotor")
    tau_m: float = param(0.0, "s", "motor time constant (0 = ideal)")


@dataclass
class SolverParams:
    """The plant's internal integration."""

    h_max: float = param(1e-3, "s", "largest internal integration step")


@dataclass
class InitParams:
    """The initial state: body pose and velocity, joint angles and rates."""

    p: InitP = group(InitP)
    euler: InitEuler = group(InitEuler)
    v: InitV = group(InitV)
    omega: InitOmega = group(InitOmega)
    q1: float = param(0.0, "rad", "initial joint 1 (roll) angle")
    q2: float = param(0.0, "rad", "initial joint 2 (tilt) angle")
    dq1: float = param(0.0, "rad/s", "initial joint 1 rate")
    dq2: float = param(0.0, "rad/s", "initial joint 2 rate")


@dataclass
class ModelParams:
    """The physical model: what the plant simulates and the controller's model copy."""

    g: float = param(9.81, "m/s2", "gravity acceleration (world -z)")
    body: BodyParams = group(BodyParams)
    arm: ArmParams = group(ArmParams)
    payload: PayloadParams = group(PayloadParams)
    drag: DragParams = group(DragParams)
    rotor: RotorParams = group(RotorParams)


@dataclass
class PlantParams(ModelParams):
    """Everything the plant FMU exposes as parameters (docs/model.md, "Parameters")."""

    solver: SolverParams = group(SolverParams)
    init: InitParams = group(InitParams)


# Upper bound on the internal step: beyond this RK4 on this model stops being accurate.
H_MAX_LIMIT = 0.01


def _check_inertia(prefix: str, xx: float, yy: float, zz: float) -> None:
    for k, v in (("xx", xx), ("yy", yy), ("zz", zz)):
        if not v > 0.0:
            raise ParameterError(f"{prefix}.{k} = {v!r}: principal inertia must be positive")
    # A rigid body's principal moments obey the triangle inequality; small slack for rounding.
    tol = 1e-12 + 1e-9 * (xx + yy + zz)
    for a, b, c, name in ((xx, yy, zz, "zz"), (yy, zz, xx, "xx"), (zz, xx, yy, "yy")):
        if a + b < c - tol:
            raise ParameterError(
                f"{prefix}.{name} = {c!r} exceeds the sum of the other two principal moments "
                f"({a!r} + {b!r}): no rigid body has this inertia"
            )


def validate_model_params(p: ModelParams) -> None:
    """Refuse physically impossible model parameters.

    Raises
    ------
    ParameterError
        Naming the first offending parameter and why it is wrong.
    """
    for info in iter_params(p):
        if isinstance(info.value, float) and not math.isfinite(info.value):
            raise ParameterError(f"{info.name} = {info.value!r}: must be finite")
    positive = {
        "g": p.g >= 0.0,
        "body.m": p.body.m > 0.0,
        "arm.l1": p.arm.l1 > 0.0,
        "arm.m1": p.arm.m1 > 0.0,
        "arm.l2": p.arm.l2 > 0.0,
        "arm.m2": p.arm.m2 > 0.0,
        "arm.friction": p.arm.friction >= 0.0,
        "arm.tau_max": p.arm.tau_max > 0.0,
        "payload.m": p.payload.m >= 0.0,
        "rotor.L": p.rotor.L > 0.0,
        "rotor.kappa": p.rotor.kappa > 0.0,
        "rotor.f_max": p.rotor.f_max > 0.0,
        "rotor.tau_m": p.rotor.tau_m >= 0.0,
    }
    for name, ok in positive.items():
        if not ok:
            sign = "non-negative" if name in ("g", "arm.friction", "payload.m", "rotor.tau_m") else "positive"
            raise ParameterError(f"{name} = {_get(p, name)!r}: must be {sign}")
    for k in XYZ:
        for grp in ("lin", "rot"):
            v = getattr(getattr(p.drag, grp), k)
            if v < 0.0:
                raise ParameterError(f"drag.{grp}.{k} = {v!r}: drag coefficients must be non-negative")
    for i in (1, 2):
        c, l = getattr(p.arm, f"c{i}"), getattr(p.arm, f"l{i}")
        if not 0.0 <= c <= l:
            raise ParameterError(f"arm.c{i} = {c!r}: the CoM must lie on the link, in [0, arm.l{i} = {l!r}]")
    _check_inertia("body.I", p.body.I.xx, p.body.I.yy, p.body.I.zz)
    _check_inertia("arm.I1", p.arm.I1.xx, p.arm.I1.yy, p.arm.I1.zz)
    _check_inertia("arm.I2", p.arm.I2.xx, p.arm.I2.yy, p.arm.I2.zz)


def validate_plant_params(p: PlantParams) -> None:
    """:func:`validate_model_params` plus the solver and initial-state parameters."""
    validate_model_params(p)
    if not 0.0 < p.solver.h_max <= H_MAX_LIMIT:
        raise ParameterError(f"solver.h_max = {p.solver.h_max!r}: must be in (0, {H_MAX_LIMIT}] s")


def _get(p, name):
    for part in name.split("."):
        p = getattr(p, part)
    return p
