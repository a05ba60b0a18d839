"""Rotations: ZYX Euler angles (the paper's eq. 12), unit quaternions, skew matrices.

Conventions (docs/model.md, "Frames and conventions"): ``R = Rz(psi) @ Ry(theta) @ Rx(phi)``
maps body to world; quaternions are ``(w, x, y, z)``, scalar first, Hamilton product.
"""
from __future__ import annotations

import math

import numpy as np

def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def cross(a, b) -> np.ndarray:
    """``a x b`` for 3-vectors (``np.cross`` costs ~10 us of argument handling per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: np.ndarray, a: float) -> np.ndarray:
    """Rotation by angle ``a`` about the unit vector ``axis`` (Rodrigues)."""
    k = skew(axis)
    return np.eye(3) + math.sin(a) * k + (1.0 - math.cos(a)) * (k @ k)


def euler_to_rot(euler: np.ndarray) -> np.ndarray:
    """``R = Rz(psi) Ry(theta) Rx(phi)`` from ``euler = [phi, theta, psi]`` (eq. 12)."""
    return rot_z(euler[2]) @ rot_y(euler[1]) @ rot_x(euler[0])


def rot_to_euler(R: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``[phi, theta, psi]`` of a rotation matrix, theta in [-pi/2, pi/2]."""
    theta = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    phi = math.atan2(R[2, 1], R[2, 2])
    psi = math.atan2(R[1, 0], R[0, 0])
    return np.array([phi, theta, psi])


def euler_rate_matrix(euler: np.ndarray) -> np.ndarray:
    """``T(Theta)`` with ``dTheta/dt = T @ omega_body`` (eq. 13); singular at theta = +-90 deg."""
    phi, theta = euler[0], euler[1]
    sp, cp = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sp * tt, cp * tt], [0.0, cp, -sp], [0.0, sp / ct, cp / ct]])


def euler_rate_matrix_inv(euler: np.ndarray) -> np.ndarray:
    """``T(Theta)^-1``: ``omega_body = T^-1 @ dTheta/dt``."""
    phi, theta = euler[0], euler[1]
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cp, sp * ct], [0.0, -sp, cp * ct]])


def euler_rate_matrix_dot(euler: np.ndarray, euler_rate: np.ndarray) -> np.ndarray:
    """Time derivative of ``T(Theta)`` along ``dTheta/dt = euler_rate``."""
    phi, theta = euler[0], euler[1]
    dphi, dtheta = euler_rate[0], euler_rate[1]
    sp, cp = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    sec2 = 1.0 / (ct * ct)
    st = math.sin(theta)
    return np.array(
        [
            [0.0, cp * tt * dphi + sp * sec2 * dtheta, -sp * tt * dphi + cp * sec2 * dtheta],
            [0.0, -sp * dphi, -cp * dphi],
            [
                0.0,
                cp / ct * dphi + sp * st * sec2 * dtheta,
                -sp / ct * dphi + cp * st * sec2 * dtheta,
            ],
        ]
    )


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def euler_to_quat(euler: np.ndarray) -> np.ndarray:
    """Unit quaternion of ZYX Euler angles."""
    hp, ht, hs = 0.5 * euler[0], 0.5 * euler[1], 0.5 * euler[2]
    cp, sp = math.cos(hp), math.sin(hp)
    ct, st = math.cos(ht), math.sin(ht)
    cs, ss = math.cos(hs), math.sin(hs)
    return np.array(
        [
            cs * ct * cp + ss * st * sp,
            cs * ct * sp - ss * st * cp,
            cs * st * cp + ss * ct * sp,
            ss * ct * cp - cs * st * sp,
        ]
    )


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``phi`` with ``R = exp(skew(phi))``, ``|phi| <= pi``."""
    c = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    angle = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return 0.5 * w
    if math.pi - angle < 1e-6:
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        B = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        return angle * axis
    return angle / (2.0 * math.sin(angle)) * w
