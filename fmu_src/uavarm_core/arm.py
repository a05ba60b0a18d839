"""The arm a build is for: the kit's default roll-tilt wrist, or a serial revolute arm read from a URDF.

An :class:`Arm` is what the FMUs, the controller and the scenarios need to know about the arm
besides the parameters that stay tunable at run time (body mass and inertia, payload, drag,
rotors, per-joint friction and torque limits): the links' geometry and inertia, the joints'
names, axes and limits, and where the tool is. The default arm (:data:`PAPER_ARM`) has no
numbers of its own: its geometry is the ``arm.*`` parameters of :class:`~.params.ArmParams`, as
it always was. A URDF arm's numbers are fixed when its FMUs are built
(:func:`uavarm_core.urdf.load_arm`, docs/arms.md).

Conventions (those of :class:`~.chain.Link`): frame 0 is the body frame B, at the body's CoM;
frame i is obtained from frame i-1 by translating by ``offset`` and rotating by ``q_i`` about
``axis``, both in frame i-1 coordinates. A URDF's fixed rotations (joint ``rpy``) are carried
into the offsets, axes and inertias, so every link frame is parallel to B at ``q = 0``; the EE
frame is the last link's frame, parallel to B at ``q = 0`` (docs/arms.md, "Frames").
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from .chain import Chain, Link

# A joint with no velocity limit in its URDF keeps the kit's validity bound (plant.MAX_JOINT_RATE).
DEFAULT_JOINT_RATE = 500.0   # rad/s
DEFAULT_TAU_MAX = 5.0        # N.m, the default arm's arm.tau_max
DEFAULT_FRICTION = 0.01      # N.m.s/rad, the default arm's arm.friction


@dataclass(frozen=True)
class Joint:
    """One revolute joint of a URDF arm.

    Attributes
    ----------
    name : str
        The URDF joint's name.
    link : str
        The URDF link it moves (with the fixed links folded into it).
    lower, upper : float, [rad]
        Position limits; ``-inf`` and ``inf`` for a continuous joint.
    velocity : float, [rad/s]
        Velocity limit (:data:`DEFAULT_JOINT_RATE` where the URDF gives none).
    effort : float, [N.m]
        Torque limit, the default of ``arm.tau_max.q<k>`` (:data:`DEFAULT_TAU_MAX` where the URDF
        gives none).
    damping : float, [N.m.s/rad]
        Viscous friction, the default of ``arm.friction.q<k>`` (URDF ``<dynamics damping>``,
        :data:`DEFAULT_FRICTION` where the URDF gives none).
    continuous : bool
    """

    name: str
    link: str
    lower: float
    upper: float
    velocity: float
    effort: float
    damping: float
    continuous: bool = False


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial revolute arm on the UAV body.

    ``kind`` is ``"paper"`` for the default arm (:data:`PAPER_ARM`; every other field is then
    unused) and ``"urdf"`` for an arm read from a URDF. Two arms are equal when their JSON forms
    (:meth:`to_json`) are; the hash follows.

    Attributes
    ----------
    kind : str
    name : str
        The URDF robot's name.
    source : str
        The URDF file it was read from (for messages; not part of the equality).
    root, tool_link : str
        The URDF links of the UAV body and of the tool.
    links : tuple of Link
        The moving links in the conventions of :class:`~.chain.Link` (``name`` = the joint's).
    joints : tuple of Joint
    tool : tuple of 3 float, [m]
        The tool point in the last link's frame.
    body_mass : float or None, [kg]
        The root link's mass (with the links fixed to it), or None when the URDF gives none (the
        kit's ``body.m`` default applies).
    body_inertia : tuple of 9 float or None, [kg.m2]
        Its inertia about its CoM in B axes, row-major, or None.
    notes : tuple of str
        What the reading assumed (a default used, a link folded), for the build to print.
    """

    kind: str = "paper"
    name: str = "uavarm_paper_arm"
    source: str = ""
    root: str = "body"
    tool_link: str = "tool"
    links: tuple = ()
    joints: tuple = ()
    tool: tuple = (0.0, 0.0, 0.0)
    body_mass: float | None = None
    body_inertia: tuple | None = None
    notes: tuple = field(default=(), compare=False)

    @property
    def n(self) -> int:
        """Number of joints."""
        return 2 if self.kind == "paper" else len(self.joints)

    @property
    def is_paper(self) -> bool:
        return self.kind == "paper"

    @property
    def is_roll_tilt(self) -> bool:
        """The roll-tilt wrist: two joints about x_B, then y (the default arm, or a URDF of it):
        every control law runs on it, with its closed forms (docs/controller.md)."""
        if self.is_paper:
            return True
        return (self.n == 2 and [float(x) for x in self.links[0].axis] == [1.0, 0.0, 0.0]
                and [float(x) for x in self.links[1].axis] == [0.0, 1.0, 0.0])

    def joint_names(self) -> tuple:
        """The URDF joint names (the default arm: ``roll``, ``tilt``)."""
        return ("roll", "tilt") if self.is_paper else tuple(j.name for j in self.joints)

    def neutral(self) -> tuple:
        """The neutral posture [rad]: each joint at 0 where its limits allow, else mid-range (the
        default ``init.q<k>`` and the posture the controller returns to)."""
        if self.is_paper:
            return (0.0, 0.0)
        return tuple(0.0 if j.lower <= 0.0 <= j.upper else 0.5 * (j.lower + j.upper) for j in self.joints)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        if self.is_paper:
            return {"kind": "paper"}
        return {
            "kind": self.kind, "name": self.name, "source": self.source, "root": self.root,
            "tool_link": self.tool_link,
            "links": [{"name": l.name, "offset": [float(x) for x in l.offset],
                       "axis": [float(x) for x in l.axis], "mass": float(l.mass),
                       "com": [float(x) for x in l.com],
                       "inertia": [float(x) for x in np.asarray(l.inertia).ravel()]} for l in self.links],
            "joints": [{"name": j.name, "link": j.link, "lower": _num(j.lower), "upper": _num(j.upper),
                        "velocity": _num(j.velocity), "effort": _num(j.effort), "damping": _num(j.damping),
                        "continuous": j.continuous} for j in self.joints],
            "tool": [float(x) for x in self.tool],
            "body_mass": self.body_mass,
            "body_inertia": None if self.body_inertia is None else [float(x) for x in self.body_inertia],
            "notes": list(self.notes),
        }

    def to_json(self) -> str:
        """The arm as JSON (floats as Python's repr: exact), the FMUs' ``resources/arm.json``."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "Arm":
        if d.get("kind", "paper") == "paper":
            return PAPER_ARM
        links = tuple(Link(np.array(l["offset"], dtype=float), np.array(l["axis"], dtype=float),
                           float(l["mass"]), np.array(l["com"], dtype=float),
                           np.array(l["inertia"], dtype=float).reshape(3, 3), l["name"])
                      for l in d["links"])
        joints = tuple(Joint(j["name"], j["link"], _unnum(j["lower"]), _unnum(j["upper"]),
                             _unnum(j["velocity"]), _unnum(j["effort"]), _unnum(j["damping"]),
                             bool(j["continuous"])) for j in d["joints"])
        bi = d.get("body_inertia")
        return cls(kind=d["kind"], name=d["name"], source=d.get("source", ""), root=d["root"],
                   tool_link=d["tool_link"], links=links, joints=joints,
                   tool=tuple(float(x) for x in d["tool"]), body_mass=d.get("body_mass"),
                   body_inertia=None if bi is None else tuple(float(x) for x in bi),
                   notes=tuple(d.get("notes", ())))

    @classmethod
    def from_json(cls, text: str) -> "Arm":
        return cls.from_dict(json.loads(text))

    def _key(self) -> str:
        d = self.to_dict()
        d.pop("source", None)
        d.pop("notes", None)
        return json.dumps(d, sort_keys=True)

    def __eq__(self, other):
        return isinstance(other, Arm) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    # ------------------------------------------------------------------ the chain
    def chain(self, body_mass: float, body_inertia_diag, payload_mass: float) -> Chain:
        """The URDF arm's :class:`~.chain.Chain` with the run-time body and payload numbers:
        ``body_inertia_diag`` (xx, yy, zz) replaces the diagonal of :attr:`body_inertia`, whose
        products of inertia (fixed by the URDF) stay."""
        if self.is_paper:
            raise ValueError("the default arm's chain comes from its parameters (chain.arm_chain)")
        I = np.zeros((3, 3)) if self.body_inertia is None else np.array(self.body_inertia, dtype=float).reshape(3, 3)
        I = I.copy()
        for k in range(3):
            I[k, k] = float(body_inertia_diag[k])
        return Chain(body_mass=float(body_mass), body_inertia=I, links=self.links,
                     tool=np.array(self.tool, dtype=float), payload_mass=float(payload_mass))


def _num(x: float):
    """A float for JSON: infinities as the strings ``"inf"``, ``"-inf"``."""
    x = float(x)
    return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")


def _unnum(x) -> float:
    return float(x)


PAPER_ARM = Arm()
