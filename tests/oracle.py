"""Independent oracles for the core's tests: a Pinocchio model and a plain numpy chain.

Both are built from a :class:`uavarm.core.chain.Chain` alone and use none of the core's
kinematics, spatial algebra or rotation helpers, so a test that compares the core with them
compares two implementations. Rotations come from SciPy. ``three_joint_chain`` is the
non-default arm (skew axes, full inertia tensors) that the tests run next to the default one.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from uavarm.core.chain import Chain, Link

TOOL_FRAME = "tool"


def pinocchio_model(chain, g: float = 9.81) -> pin.Model:
    """Pinocchio model of a chain: free-flyer body, one unaligned revolute joint per link.

    The payload is a point-mass inertia appended to the last joint at the tool point; an
    operational frame ``"tool"`` sits at the tool point with the last link's axes.
    """
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0.0, 0.0, -g]), np.zeros(3))
    parent = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(
        parent, pin.Inertia(float(chain.body_mass), np.zeros(3), np.array(chain.body_inertia, float)),
        pin.SE3.Identity(),
    )
    for i, link in enumerate(chain.links):
        axis = np.asarray(link.axis, float)
        parent = model.addJoint(
            parent, pin.JointModelRevoluteUnaligned(axis),
            pin.SE3(np.eye(3), np.asarray(link.offset, float)), f"joint{i + 1}",
        )
        model.appendBodyToJoint(
            parent, pin.Inertia(float(link.mass), np.asarray(link.com, float),
                                np.asarray(link.inertia, float)),
            pin.SE3.Identity(),
        )
    tool = np.asarray(chain.tool, float)
    if chain.payload_mass > 0.0:
        model.appendBodyToJoint(parent, pin.Inertia(float(chain.payload_mass), tool, np.zeros((3, 3))),
                                pin.SE3.Identity())
    model.addFrame(pin.Frame(TOOL_FRAME, parent, pin.SE3(np.eye(3), tool), pin.FrameType.OP_FRAME))
    return model


def pin_config(p: np.ndarray, R: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Pinocchio configuration ``[p, quat (x, y, z, w), q]`` of a body pose and joint angles."""
    quat_xyzw = Rotation.from_matrix(R).as_quat()
    return np.concatenate([np.asarray(p, float), quat_xyzw, np.asarray(q, float)])


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit vector ``axis`` (SciPy, not the core's Rodrigues)."""
    return Rotation.from_rotvec(np.asarray(axis, float) * angle).as_matrix()


def frame_poses(chain, q: np.ndarray):
    """Frames 0 (body) .. n as ``(R_B_i, r_B_i)`` in B, by plain matrix products."""
    Rs, rs = [np.eye(3)], [np.zeros(3)]
    for link, qi in zip(chain.links, q):
        rs.append(rs[-1] + Rs[-1] @ np.asarray(link.offset, float))
        Rs.append(Rs[-1] @ axis_rotation(link.axis, qi))
    return Rs, rs


def tool_pose_in_body(chain, q: np.ndarray):
    """Tool point in B and ``R_BE``."""
    Rs, rs = frame_poses(chain, q)
    return rs[-1] + Rs[-1] @ np.asarray(chain.tool, float), Rs[-1]


def body_points_world(chain, p: np.ndarray, R: np.ndarray, q: np.ndarray):
    """Every rigid body as ``(mass, CoM in W, R_W_body, inertia at CoM in body axes)``.

    The body first, then the links, then the payload (a point mass at the tool) if any.
    """
    Rs, rs = frame_poses(chain, q)
    out = [(float(chain.body_mass), np.asarray(p, float).copy(), R.copy(), np.asarray(chain.body_inertia))]
    for i, link in enumerate(chain.links, start=1):
        out.append((float(link.mass), p + R @ (rs[i] + Rs[i] @ np.asarray(link.com, float)),
                    R @ Rs[i], np.asarray(link.inertia)))
    if chain.payload_mass > 0.0:
        out.append((float(chain.payload_mass), p + R @ (rs[-1] + Rs[-1] @ np.asarray(chain.tool, float)),
                    R @ Rs[-1], np.zeros((3, 3))))
    return out


# ---------------------------------------------------------------------------------------------
# A non-default chain for the tests: nothing in the core may assume two joints or aligned axes.

def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _rotated_inertia(principal, rotvec):
    Q = Rotation.from_rotvec(rotvec).as_matrix()
    return Q @ np.diag(principal) @ Q.T


def three_joint_chain() -> Chain:
    """A 3-joint arm with skew axes, off-axis offsets and CoMs and full inertia tensors."""
    links = (
        Link(np.array([0.02, -0.01, -0.06]), _unit([1.0, 0.3, -0.2]), 0.20, np.array([0.01, 0.02, -0.05]),
             _rotated_inertia([3.0e-4, 2.5e-4, 1.0e-4], [0.3, -0.2, 0.5]), "a"),
        Link(np.array([0.0, 0.03, -0.12]), _unit([0.2, 1.0, 0.5]), 0.12, np.array([-0.01, 0.0, -0.07]),
             _rotated_inertia([4.0e-4, 3.0e-4, 2.0e-4], [-0.4, 0.1, 0.2]), "b"),
        Link(np.array([0.01, 0.0, -0.15]), _unit([-0.4, 0.1, 1.0]), 0.08, np.array([0.0, 0.01, -0.04]),
             _rotated_inertia([1.0e-4, 1.2e-4, 0.5e-4], [0.1, 0.6, -0.3]), "c"),
    )
    return Chain(
        body_mass=1.2,
        body_inertia=_rotated_inertia([0.012, 0.014, 0.024], [0.05, -0.1, 0.2]),
        links=links,
        tool=np.array([0.02, 0.0, -0.1]),
        payload_mass=0.05,
    )
