"""Rotor allocation, thrust saturation and first-order motor lag (docs/model.md, "Rotors").

X layout: rotor i at ``L [cos a_i, sin a_i, 0]`` in B with ``a = 45, 135, 225, 315 deg`` and spin
``s = +1, -1, +1, -1`` (+1 counter-clockwise seen from above); thrust ``f_i`` along +z_B and drag
torque ``-s_i kappa f_i`` about z_B.
"""
from __future__ import annotations

import math

import numpy as np

ROTOR_ANGLES = tuple(math.radians(a) for a in (45.0, 135.0, 225.0, 315.0))
ROTOR_SPIN = (1.0, -1.0, 1.0, -1.0)


def allocation_matrix(L: float, kappa: float) -> np.ndarray:
    """``A`` with ``[f, tau_x, tau_y, tau_z] = A @ [f_1..f_4]``, shape (4, 4)."""
    A = np.empty((4, 4))
    for i, (a, s) in enumerate(zip(ROTOR_ANGLES, ROTOR_SPIN)):
        # r_i x (f_i z_B) = L f_i [sin a_i, -cos a_i, 0]
        A[:, i] = [1.0, L * math.sin(a), -L * math.cos(a), -s * kappa]
    return A


class RotorSet:
    """The four rotors of one UAV: inverse allocation, per-rotor clamp, motor lag.

    Parameters
    ----------
    L : float, [m]
    kappa : float, [m]
    f_max : float, [N]
        Upper thrust limit of each rotor (lower limit 0: rotors do not reverse).
    tau_m : float, [s]
        Motor time constant; 0 means the commanded thrust is applied at once.
    """

    def __init__(self, L: float, kappa: float, f_max: float, tau_m: float):
        self.A = allocation_matrix(L, kappa)
        self.A_inv = np.linalg.inv(self.A)
        self._A = tuple(tuple(float(v) for v in row) for row in self.A)
        self._A_inv = tuple(tuple(float(v) for v in row) for row in self.A_inv)
        self.f_max = float(f_max)
        self.tau_m = float(tau_m)

    def command(self, wrench) -> list[float]:
        """Rotor thrusts for a commanded ``[f, tau_x, tau_y, tau_z]``, each clamped to [0, f_max]."""
        out = []
        for row in self._A_inv:
            fi = row[0] * wrench[0] + row[1] * wrench[1] + row[2] * wrench[2] + row[3] * wrench[3]
            out.append(min(max(fi, 0.0), self.f_max))
        return out

    def wrench(self, thrusts) -> tuple[float, float, float, float]:
        """``[f, tau_x, tau_y, tau_z]`` produced by rotor thrusts."""
        (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3), (d0, d1, d2, d3) = self._A
        f1, f2, f3, f4 = thrusts
        return (a0 * f1 + a1 * f2 + a2 * f3 + a3 * f4, b0 * f1 + b1 * f2 + b2 * f3 + b3 * f4,
                c0 * f1 + c1 * f2 + c2 * f3 + c3 * f4, d0 * f1 + d1 * f2 + d2 * f3 + d3 * f4)

    def lag(self, f_now, f_cmd, dt: float) -> list[float]:
        """Motor thrusts ``dt`` after ``f_now`` with ``f_cmd`` held (exact first-order response)."""
        if self.tau_m <= 0.0:
            return list(f_cmd)
        a = math.exp(-dt / self.tau_m)
        return [c + (f - c) * a for f, c in zip(f_now, f_cmd)]
