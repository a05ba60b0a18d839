"""Read a serial revolute arm on a UAV body from a URDF file into an :class:`~.arm.Arm`.

The parser is the standard library's :mod:`xml.etree.ElementTree`: the kit reads a small
subset of URDF (links' ``<inertial>``, joints' type, origin, axis, limit, dynamics), so it needs
no run-time dependency. Meshes, visuals, collisions, transmissions and plugins are ignored.

What is read (docs/arms.md):

- the tree: one root link (the UAV body) and the chain from it to the tool link, the unique
  leaf after fixed links are folded into their parents (or the ``tool`` argument);
- revolute and continuous joints about any axis; fixed joints are folded into their parent
  (composite mass, CoM and inertia by the parallel-axis theorem); the tool point is the tool
  link's origin;
- the fixed rotations (joint and inertial ``rpy``) are carried into the offsets, axes, CoMs and
  inertias so that every link frame is parallel to B at ``q = 0``: with ``C_0 = I`` and
  ``C_i = C_{i-1} R(rpy_i)``, ``offset_i = C_{i-1} xyz_i``, ``axis_i = C_i axis_i``,
  ``com_i = C_i com``, ``I_i = C_i I C_i^T`` and ``tool = C_n tool``;
- B's origin is the CoM of the root link (with the links fixed to it), where the root has an
  inertial; otherwise the root link's frame, and the kit's ``body.m`` and ``body.I`` apply.

Anything else (prismatic, planar, floating or mimic joints, two roots, loops, a movable joint
off the root-to-tool path, a moving link without a physical inertia) is refused with a
:class:`UrdfError` of one line naming the file and the joint or link.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .arm import DEFAULT_FRICTION, DEFAULT_JOINT_RATE, DEFAULT_TAU_MAX, Arm, Joint
from .chain import Link

# The example arms shipped with the kit (uavarm.core.data.arms).
EXAMPLES_DIR = Path(__file__).resolve().parent / "data" / "arms"

# Relative tolerance of the inertia checks (symmetry, positive definiteness, triangle
# inequalities), against the largest principal moment: a URDF's inertias are written with a
# few digits, and an exact "A + B = C" rod is still physical.
_INERTIA_RTOL = 1e-9
# A joint axis shorter than this cannot be normalised.
_MIN_AXIS_NORM = 1e-12

_MOVING = ("revolute", "continuous")
_REFUSED = {
    "prismatic": "prismatic joints are not supported (revolute and continuous only)",
    "floating": "floating joints are not supported: the UAV body is the only floating base",
    "planar": "planar joints are not supported (revolute and continuous only)",
}


class UrdfError(ValueError):
    """A URDF the kit cannot read as a serial revolute arm; the message is one line,
    ``"<path>: <what is wrong>"``."""


def example(name: str) -> Path:
    """The path of a shipped example arm: ``"paper_arm"``, ``"arm3"`` or ``"arm4"``."""
    path = EXAMPLES_DIR / (name if name.endswith(".urdf") else name + ".urdf")
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in EXAMPLES_DIR.glob("*.urdf")))
        raise FileNotFoundError(f"no example arm {name!r} (known: {known})")
    return path


@dataclass
class _Inertial:
    mass: float
    com: np.ndarray        # in the link frame
    inertia: np.ndarray    # about the CoM, in the link frame's axes


@dataclass
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    xyz: np.ndarray
    rpy: np.ndarray
    axis: np.ndarray
    element: ET.Element = field(repr=False)


def load_arm(path, tool: str | None = None) -> Arm:
    """Read the arm of a URDF file.

    Parameters
    ----------
    path : str or Path
        The URDF file.
    tool : str, optional
        The tool link, where the tree has several leaves.

    Returns
    -------
    Arm
        ``kind="urdf"``, its numbers in the kit's conventions (module docstring).

    Raises
    ------
    UrdfError
        Where the file is not a URDF of a serial revolute arm; one line naming the file and
        what is wrong.
    """
    return _Reader(Path(path)).read(tool)


class _Reader:
    def __init__(self, path: Path):
        self.path = path
        self.notes: list[str] = []

    def fail(self, what: str):
        raise UrdfError(f"{self.path}: {what}")

    # ------------------------------------------------------------------ parsing
    def read(self, tool: str | None) -> Arm:
        robot = self._parse_xml()
        links = self._links(robot)
        joints = self._joints(robot, links)
        root = self._root(links, joints)
        by_child = {j.child: j for j in joints.values()}
        children: dict[str, list[_Joint]] = {name: [] for name in links}
        for j in joints.values():
            children[j.parent].append(j)
        tool_link = self._tool(tool, root, links, children)
        path = [tool_link]
        while path[-1] != root:
            path.append(by_child[path[-1]].parent)
        path.reverse()
        on_path = set(path)
        moving = [by_child[l] for l in path[1:] if by_child[l].type in _MOVING]
        if not moving:
            self.fail(f"no revolute or continuous joint between the root link {root!r} and the tool link {tool_link!r}")
        return self._arm(robot.get("name", ""), root, tool_link, links, joints, children, on_path, moving)

    def _parse_xml(self) -> ET.Element:
        try:
            tree = ET.parse(self.path)
        except ET.ParseError as e:
            line, col = e.position
            msg = str(e).split(":")[0]
            self.fail(f"malformed XML at line {line}, column {col + 1}: {msg}")
        except OSError as e:
            self.fail(f"cannot read the file: {e.strerror}")
        robot = tree.getroot()
        if robot.tag != "robot":
            self.fail(f"not a URDF: the top element is <{robot.tag}>, expected <robot>")
        return robot

    def _floats(self, text: str | None, n: int, what: str, default=None) -> np.ndarray:
        if text is None:
            if default is None:
                self.fail(f"{what} is missing")
            return np.array(default, dtype=float)
        parts = text.split()
        try:
            v = [float(x) for x in parts]
        except ValueError:
            v = []
        if len(v) != n or not all(math.isfinite(x) for x in v):
            self.fail(f"{what} = {text!r}: expected {n} finite numbers")
        return np.array(v, dtype=float)

    def _float(self, el: ET.Element, attr: str, what: str, default: float | None = None) -> float | None:
        text = el.get(attr)
        if text is None:
            return default
        return float(self._floats(text, 1, f"{what} {attr}")[0])

    def _origin(self, el: ET.Element, what: str):
        o = el.find("origin")
        if o is None:
            return np.zeros(3), np.zeros(3)
        return (self._floats(o.get("xyz"), 3, f"{what} <origin xyz>", (0.0, 0.0, 0.0)),
                self._floats(o.get("rpy"), 3, f"{what} <origin rpy>", (0.0, 0.0, 0.0)))

    def _new_name(self, el: ET.Element, kind: str, seen: dict) -> str:
        """The ``name`` of a ``<link>`` or ``<joint>``, refused when missing or seen before."""
        name = el.get("name")
        if not name:
            self.fail(f"a <{kind}> has no name")
        if name in seen:
            self.fail(f"{kind} {name!r} is defined twice")
        return name

    def _links(self, robot: ET.Element) -> dict:
        links: dict[str, _Inertial | None] = {}
        for el in robot.findall("link"):
            name = self._new_name(el, "link", links)
            links[name] = self._inertial(el, name)
        if not links:
            self.fail("no <link>")
        return links

    def _inertial(self, link_el: ET.Element, name: str) -> _Inertial | None:
        el = link_el.find("inertial")
        if el is None:
            return None
        what = f"link {name!r}: <inertial>"
        xyz, rpy = self._origin(el, what)
        m_el = el.find("mass")
        if m_el is None:
            self.fail(f"{what} has no <mass>")
        mass = self._float(m_el, "value", f"{what} <mass>")
        if mass is None or mass < 0.0:
            self.fail(f"{what} <mass value> must be given and >= 0")
        i_el = el.find("inertia")
        if i_el is None:
            self.fail(f"{what} has no <inertia>")
        ixx, ixy, ixz, iyy, iyz, izz = (self._float(i_el, k, f"{what} <inertia>", 0.0)
                                        for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
        I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        R = _rpy(rpy)
        if R is not None:
            I = R @ I @ R.T
        return _Inertial(mass, xyz, I)

    def _joints(self, robot: ET.Element, links: dict) -> dict:
        joints: dict[str, _Joint] = {}
        for el in robot.findall("joint"):
            name = self._new_name(el, "joint", joints)
            jtype = el.get("type")
            what = f"joint {name!r}"
            if jtype in _REFUSED:
                self.fail(f"{what} is {jtype}: {_REFUSED[jtype]}")
            if jtype not in _MOVING + ("fixed",):
                self.fail(f"{what} has type {jtype!r}: expected revolute, continuous or fixed")
            if el.find("mimic") is not None:
                self.fail(f"{what} has a <mimic>: mimic joints are not supported (every joint is actuated)")
            ends = []
            for tag in ("parent", "child"):
                e = el.find(tag)
                link = None if e is None else e.get("link")
                if not link:
                    self.fail(f"{what} has no <{tag} link=...>")
                if link not in links:
                    self.fail(f"{what}: its {tag} link {link!r} is not defined")
                ends.append(link)
            if ends[0] == ends[1]:
                self.fail(f"{what} connects link {ends[0]!r} to itself: a closed chain")
            xyz, rpy = self._origin(el, what)
            axis = np.array([1.0, 0.0, 0.0])
            if jtype in _MOVING:
                a_el = el.find("axis")
                if a_el is not None:
                    axis = self._floats(a_el.get("xyz"), 3, f"{what} <axis xyz>", (1.0, 0.0, 0.0))
                norm = float(np.linalg.norm(axis))
                if norm < _MIN_AXIS_NORM:
                    self.fail(f"{what} has a zero axis {a_el.get('xyz')!r}")
                if norm != 1.0:
                    axis = axis / norm
            joints[name] = _Joint(name, jtype, ends[0], ends[1], xyz, rpy, axis, el)
        return joints

    def _root(self, links: dict, joints: dict) -> str:
        parent_of: dict[str, str] = {}
        for j in joints.values():
            if j.child in parent_of:
                self.fail(f"link {j.child!r} has two parents (joints {parent_of[j.child]!r} and {j.name!r}): "
                          "a closed chain, not a serial arm")
            parent_of[j.child] = j.name
        roots = [l for l in links if l not in parent_of]
        if not roots:
            self.fail("no root link: every link is a joint's child (a closed chain)")
        if len(roots) > 1:
            self.fail(f"{len(roots)} root links ({', '.join(roots)}): the URDF must be one tree "
                      "with the UAV body at its root")
        root = roots[0]
        # One root and one parent per link: a link not reached from the root is on a cycle.
        reached, todo = {root}, [root]
        while todo:
            l = todo.pop()
            for j in joints.values():
                if j.parent == l and j.child not in reached:
                    reached.add(j.child)
                    todo.append(j.child)
        lost = [l for l in links if l not in reached]
        if lost:
            self.fail(f"links {', '.join(lost)} form a closed chain, not reached from the root link {root!r}")
        return root

    def _tool(self, tool: str | None, root: str, links: dict, children: dict) -> str:
        if tool is not None:
            if tool not in links:
                self.fail(f"no link named {tool!r} (the tool)")
            if tool == root:
                self.fail(f"the tool link {tool!r} is the root link")
            return tool
        # Leaves after folding: links whose fixed subtree holds no movable joint, and that are
        # either moved themselves or hang by fixed joints off such a link. Their raw leaves are
        # the tool candidates.
        def has_moving_below(link):
            return any(j.type in _MOVING or has_moving_below(j.child) for j in children[link])

        leaves = []

        def walk(link, group_is_leaf):
            if not children[link]:
                if group_is_leaf and link != root:
                    leaves.append(link)
                return
            for j in children[link]:
                if j.type in _MOVING:
                    walk(j.child, not has_moving_below(j.child))
                else:
                    walk(j.child, group_is_leaf)

        walk(root, not has_moving_below(root))
        if len(leaves) == 1:
            return leaves[0]
        if not leaves:
            self.fail(f"no tool link: no leaf below a revolute or continuous joint of root link {root!r}")
        self.fail(f"several leaves ({', '.join(leaves)}): choose the tool link with --tool LINK")

    # ------------------------------------------------------------------ the arm
    def _arm(self, name, root, tool_link, links, joints, children, on_path, moving) -> Arm:
        # Each URDF link's place: (group k = the kit frame it rides on, A = its axes in frame k's,
        # p = its origin in frame k, measured from the group head's origin).
        place: dict[str, tuple] = {root: (0, None, np.zeros(3))}
        order = [root]
        heads = [root]
        folded: list[tuple] = []
        todo = [root]
        while todo:
            parent = todo.pop()
            k, A, p = place[parent]
            for j in children[parent]:
                if j.type in _MOVING and j.child not in on_path:
                    self.fail(f"joint {j.name!r} ({j.type}) moves link {j.child!r}, which is off the path "
                              f"from the root link {root!r} to the tool link {tool_link!r}: the arm must be serial")
                R = _rpy(j.rpy)
                C = _compose(A, R)
                if j.type in _MOVING:
                    place[j.child] = (k + 1, C, np.zeros(3))
                    heads.append(j.child)
                else:
                    place[j.child] = (k, C, p + _apply(A, j.xyz))
                    folded.append((j.child, heads[k], j.name))
                order.append(j.child)
                todo.append(j.child)
        n = len(moving)
        for child, head, jname in folded:
            if links[child] is not None and links[child].mass > 0.0:
                self.notes.append(f"link {child} folded into {head} (fixed joint {jname})")

        # The bodies of each group, in the group head's frame axes (kit axes).
        groups: list[list[tuple]] = [[] for _ in range(n + 1)]
        for l in order:
            ine = links[l]
            if ine is None or ine.mass == 0.0:
                continue
            k, A, p = place[l]
            groups[k].append((l, ine.mass, p + _apply(A, ine.com), _rotate(A, ine.inertia)))
        for l in order:
            if links[l] is not None:
                self._check_inertia(l, links[l], moving=False)

        # The body: B at the root group's CoM.
        body_mass = body_inertia = None
        c0 = np.zeros(3)
        body = _composite(groups[0])
        if body is None:
            self.notes.append(f"root link {root} has no <inertial>: the kit's body.m and body.I defaults apply")
        else:
            body_mass, c0, I0 = body
            self._check_composite(f"the root link {root!r} (with the links fixed to it)", body_mass, I0)
            body_inertia = tuple(float(x) for x in I0.ravel())

        out_links, out_joints = [], []
        for k, j in enumerate(moving, start=1):
            kp, A, p = place[j.parent]
            offset = p + _apply(A, j.xyz)
            if kp == 0 and body is not None:
                offset = offset - c0
            C = place[j.child][1]
            axis = _apply(C, j.axis)
            comp = _composite(groups[k])
            if links[j.child] is None or links[j.child].mass <= 0.0:
                self.fail(f"link {j.child!r}, moved by joint {j.name!r}, has no <inertial> with a mass > 0")
            self._check_inertia(j.child, links[j.child], moving=True)
            m, com, I = comp
            self._check_composite(f"link {j.child!r} (with the links fixed to it)", m, I)
            out_links.append(Link(offset, axis, m, com, I, j.name))
            out_joints.append(self._limits(j))
        kt, A, p = place[tool_link]
        tool = tuple(float(x) for x in p)
        return Arm(kind="urdf", name=name, source=str(self.path), root=root, tool_link=tool_link,
                   links=tuple(out_links), joints=tuple(out_joints), tool=tool, body_mass=body_mass,
                   body_inertia=body_inertia, notes=tuple(self.notes))

    def _limits(self, j: _Joint) -> Joint:
        what = f"joint {j.name!r}"
        lim = j.element.find("limit")
        if j.type == "revolute":
            if lim is None:
                self.fail(f"{what} is revolute without a <limit>: give lower and upper, or make it continuous")
            lower = self._float(lim, "lower", f"{what} <limit>", 0.0)
            upper = self._float(lim, "upper", f"{what} <limit>", 0.0)
            if lower > upper:
                self.fail(f"{what} has <limit lower={lower!r}> above upper={upper!r}")
        else:
            lower, upper = -math.inf, math.inf
        velocity = effort = None
        if lim is not None:
            velocity = self._float(lim, "velocity", f"{what} <limit>")
            effort = self._float(lim, "effort", f"{what} <limit>")
        if velocity is not None and velocity < 0.0 or effort is not None and effort < 0.0:
            self.fail(f"{what} has a negative <limit velocity> or <limit effort>")
        if not velocity:
            velocity = DEFAULT_JOINT_RATE
            self.notes.append(f"joint {j.name} has no velocity limit: {DEFAULT_JOINT_RATE} rad/s")
        if not effort:
            effort = DEFAULT_TAU_MAX
            self.notes.append(f"joint {j.name} has no effort limit: tau_max {DEFAULT_TAU_MAX} N.m")
        dyn = j.element.find("dynamics")
        damping = None if dyn is None else self._float(dyn, "damping", f"{what} <dynamics>")
        if damping is None:
            damping = DEFAULT_FRICTION
            self.notes.append(f"joint {j.name} has no <dynamics damping>: friction {DEFAULT_FRICTION} N.m.s/rad")
        elif damping < 0.0:
            self.fail(f"{what} has a negative <dynamics damping={damping!r}>")
        return Joint(j.name, j.child, lower, upper, velocity, effort, damping, j.type == "continuous")

    def _check_inertia(self, link: str, ine: _Inertial, moving: bool):
        why = _inertia_problem(ine.inertia, definite=moving)
        if why:
            self.fail(f"link {link!r}: its <inertia> {why}")

    def _check_composite(self, what: str, mass: float, I: np.ndarray):
        why = _inertia_problem(I, definite=True)
        if mass <= 0.0 or why:
            self.fail(f"{what}: mass {mass!r} and inertia not physical ({why or 'mass <= 0'})")


def _inertia_problem(I: np.ndarray, definite: bool) -> str:
    """Why a 3x3 inertia about a CoM is not physical, or ``""``."""
    scale = float(np.max(np.abs(I))) if I.size else 0.0
    if scale == 0.0:
        return "is zero" if definite else ""
    tol = _INERTIA_RTOL * scale
    e = np.sort(np.linalg.eigvalsh(0.5 * (I + I.T)))
    if e[0] <= (0.0 if definite else -tol):
        return f"is not positive definite (principal moments {', '.join(f'{x:.6g}' for x in e)})"
    if e[0] + e[1] < e[2] - tol:
        return (f"breaks the triangle inequality (principal moments {', '.join(f'{x:.6g}' for x in e)}: "
                "the two smaller must sum to at least the largest)")
    return ""


def _rpy(rpy: np.ndarray) -> np.ndarray | None:
    """URDF's fixed-axis roll-pitch-yaw rotation ``Rz(y) Ry(p) Rx(r)``; None for no rotation."""
    if not np.any(rpy):
        return None
    r, p, y = (float(x) for x in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


# Rotations are None for the identity, so that an arm without rpy keeps its numbers exactly
# (the default arm's URDF gives chain.arm_chain's numbers bit for bit).
def _compose(A, R):
    if A is None:
        return R
    return A if R is None else A @ R


def _apply(A, v: np.ndarray) -> np.ndarray:
    return np.array(v, dtype=float) if A is None else A @ v


def _rotate(A, I: np.ndarray) -> np.ndarray:
    return np.array(I, dtype=float) if A is None else A @ I @ A.T


def _composite(bodies: list):
    """Mass, CoM and inertia about the CoM of rigidly joined bodies ``(name, m, c, I)``, or
    None if there are none."""
    if not bodies:
        return None
    if len(bodies) == 1:
        _, m, c, I = bodies[0]
        return m, c, I
    m = sum(b[1] for b in bodies)
    c = sum(b[1] * b[2] for b in bodies) / m
    I = np.zeros((3, 3))
    for _, mb, cb, Ib in bodies:
        d = cb - c
        I += Ib + mb * (float(d @ d) * np.eye(3) - np.outer(d, d))  # parallel axis theorem
    return m, c, I
