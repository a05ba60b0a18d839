"""The flying arm as a kinematic chain: a floating body carrying n revolute joints.

The dynamics never assume n = 2: the default roll-tilt wrist of docs/model.md ("The arm") is one
instance built by :func:`arm_chain`. Frame 0 is the body frame B; frame i (i = 1..n) is link i's
frame, obtained from frame i-1 by translating by ``offset`` and rotating by ``q_i`` about
``axis`` (both in frame i-1 coordinates; the axis is the same in frame i).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .params import ModelParams


@dataclass(frozen=True)
class Link:
    """One revolute joint and the rigid link it moves.

    Parameters
    ----------
    offset : ndarray, shape (3,), [m]
        Joint position in the parent frame.
    axis : ndarray, shape (3,)
        Unit joint axis in the parent frame.
    mass : float, [kg]
    com : ndarray, shape (3,), [m]
        Centre of mass in the link frame.
    inertia : ndarray, shape (3, 3), [kg.m2]
        Inertia about the CoM in link-frame axes.
    name : str
    """

    offset: np.ndarray
    axis: np.ndarray
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    name: str = ""


@dataclass(frozen=True)
class Chain:
    """Body + links + tool point + optional point payload at the tool.

    Parameters
    ----------
    body_mass : float, [kg]
    body_inertia : ndarray, shape (3, 3), [kg.m2]
        About the body CoM (= origin of B) in B axes.
    links : tuple of Link
    tool : ndarray, shape (3,), [m]
        Tool point in the last link's frame (in B if there are no links).
    payload_mass : float, [kg]
    """

    body_mass: float
    body_inertia: np.ndarray
    links: tuple[Link, ...]
    tool: np.ndarray
    payload_mass: float = 0.0
    bodies: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        # Rigid bodies as (frame index, mass, CoM in frame, inertia at CoM): the dynamics
        # sum over these. The payload is a point mass carried by the last frame.
        bodies = [(0, self.body_mass, np.zeros(3), self.body_inertia)]
        for i, link in enumerate(self.links, start=1):
            bodies.append((i, link.mass, link.com, link.inertia))
        if self.payload_mass > 0.0:
            bodies.append((len(self.links), self.payload_mass, self.tool, np.zeros((3, 3))))
        object.__setattr__(self, "bodies", tuple(bodies))

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.links)

    @property
    def nv(self) -> int:
        """Size of the generalised velocity xi."""
        return 6 + len(self.links)

    @property
    def total_mass(self) -> float:
        return self.body_mass + sum(l.mass for l in self.links) + self.payload_mass


EX = np.array([1.0, 0.0, 0.0])
EY = np.array([0.0, 1.0, 0.0])
EZ = np.array([0.0, 0.0, 1.0])


def arm_chain(p: "ModelParams") -> Chain:
    """The arm's chain from the model parameters: the default roll-tilt wrist of docs/model.md
    ("The arm"), or a URDF arm (:meth:`uavarm_core.arm.Arm.chain`) with the parameters' body and
    payload."""
    from .params import arm_of

    arm = arm_of(p)
    if not arm.is_paper:
        I = p.body.I
        return arm.chain(p.body.m, (I.xx, I.yy, I.zz), p.payload.m)
    a = p.arm
    links = (
        Link(np.array([0.0, 0.0, -a.d0]), EX, a.m1, np.array([0.0, 0.0, -a.c1]),
             np.diag([a.I1.xx, a.I1.yy, a.I1.zz]), "roll"),
        Link(np.array([0.0, 0.0, -a.l1]), EY, a.m2, np.array([0.0, 0.0, -a.c2]),
             np.diag([a.I2.xx, a.I2.yy, a.I2.zz]), "tilt"),
    )
    return Chain(
        body_mass=p.body.m,
        body_inertia=np.diag([p.body.I.xx, p.body.I.yy, p.body.I.zz]),
        links=links,
        tool=np.array([0.0, 0.0, -a.l2]),
        payload_mass=p.payload.m,
    )


def arm_description(value, arm=None) -> dict:
    """The arm's numbers (:func:`arm_chain`) in the form of
    :func:`uavarm_core.fastdyn.chain_description`, from ``value(name)``: the model parameter of
    that dotted name, a float or a traced scalar (the parameter -> constants kernels trace
    this with the parameters as inputs; on floats it gives the numbers of
    ``chain_description(arm_chain(p))`` exactly). ``arm`` (:class:`uavarm_core.arm.Arm`, default
    the paper's arm): a URDF arm's links are its fixed numbers, only the body and the payload
    come from ``value``."""
    if arm is not None and not arm.is_paper:
        from .fastdyn import chain_description

        desc = chain_description(arm.chain(1.0, (1.0, 1.0, 1.0), 0.0))
        desc["body_mass"] = value("body.m")
        J = [list(row) for row in desc["body_inertia"]]
        for k, key in enumerate(("xx", "yy", "zz")):
            J[k][k] = value(f"body.I.{key}")
        desc["body_inertia"] = J
        desc["payload_mass"] = value("payload.m")
        return desc

    def diag(prefix):
        return [[value(f"{prefix}.xx"), 0.0, 0.0], [0.0, value(f"{prefix}.yy"), 0.0],
                [0.0, 0.0, value(f"{prefix}.zz")]]

    return {
        "body_mass": value("body.m"),
        "body_inertia": diag("body.I"),
        "links": [([0.0, 0.0, -value("arm.d0")], value("arm.m1"), [0.0, 0.0, -value("arm.c1")], diag("arm.I1")),
                  ([0.0, 0.0, -value("arm.l1")], value("arm.m2"), [0.0, 0.0, -value("arm.c2")], diag("arm.I2"))],
        "tool": [0.0, 0.0, -value("arm.l2")],
        "payload_mass": value("payload.m"),
    }


# Constant rotations around the D-H chain of the default arm (see dh_table).
_R_B_D0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # Ry(+90 deg)
_R_DN_E = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def dh_table(p: ModelParams) -> dict:
    """Classic Denavit-Hartenberg description of the default arm, body frame to EE frame.

    Each row gives ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with
    ``theta_i = q_i + theta_offset``. D-H frame 0 sits at joint 1 with z_0 = x_B (the roll axis)
    and x_0 = -z_B (along the hanging arm); ``base`` is the constant transform from B to it and
    ``tool_rotation`` the constant rotation from the last D-H frame to the EE axes E.

    Returns
    -------
    dict
        ``base`` (4x4), ``rows`` (list of dicts with theta_offset, d, a, alpha), ``tool_rotation``
        (3x3).
    """
    a = p.arm
    base = np.eye(4)
    base[:3, :3] = _R_B_D0
    base[:3, 3] = [0.0, 0.0, -a.d0]
    rows = [
        {"theta_offset": 0.0, "d": 0.0, "a": a.l1, "alpha": -np.pi / 2},
        {"theta_offset": 0.0, "d": 0.0, "a": a.l2, "alpha": 0.0},
    ]
    return {"base": base, "rows": rows, "tool_rotation": _R_DN_E.copy()}


def dh_forward(table: dict, q: np.ndarray) -> np.ndarray:
    """EE pose in B (4x4 homogeneous transform) from a D-H table and joint angles."""
    T = table["base"].copy()
    for row, qi in zip(table["rows"], q):
        th = qi + row["theta_offset"]
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(row["alpha"]), np.sin(row["alpha"])
        A = np.array(
            [
                [ct, -st * ca, st * sa, row["a"] * ct],
                [st, ct * ca, -ct * sa, row["a"] * st],
                [0.0, sa, ca, row["d"]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ A
    tool = np.eye(4)
    tool[:3, :3] = table["tool_rotation"]
    return T @ tool
