"""Coefficients of the controller's exact-discretisation filters.

The filters' states live in the control law's state vector (:mod:`.control_law`), which moves
them over a step with these coefficients; exact for an input held over the step, so a run does
not depend on how it is cut into steps. Both filters are per component:

* the command filter, third order with a triple pole at ``-omega``:
  ``y''' = w^3 (u - y) - 3 w^2 y' - 3 w y''``. ``y``, ``y'`` and ``y''`` are all states, so it
  has no direct feedthrough: a command that depends on the measured state opens no high-gain
  algebraic path, as a second-order filter's ``y''`` would. Over a step the deviation from the
  held input decays freely, ``x(dt) - u = Phi (x(0) - u)`` with ``x = (y, y', y'')``;
* the first-order low-pass ``tau y' = u - y``: ``y(dt) = y + a (u - y)``, ``a = 1 - exp(-dt/tau)``.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np


def expm_small(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (small matrices)."""
    norm = float(np.abs(A).sum(axis=1).max())
    k = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    B = A / (2.0 ** k)
    E = np.eye(A.shape[0])
    term = np.eye(A.shape[0])
    for i in range(1, 20):
        term = term @ B / i
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


@lru_cache(maxsize=256)  # a run uses one or two step sizes per bandwidth
def command_filter_transition(omega: float, dt: float) -> tuple[float, ...]:
    """``Phi = exp(A dt)`` of the command filter, 9 floats row-major.

    Parameters
    ----------
    omega : float, [rad/s]
        Bandwidth (triple pole at ``-omega``).
    dt : float, [s]
        Step.
    """
    w = float(omega)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-w ** 3, -3.0 * w ** 2, -3.0 * w]])
    return tuple(float(v) for v in expm_small(A * dt).ravel())


def low_pass_factor(tau: float, dt: float) -> float:
    """``a = 1 - exp(-dt / tau)`` of the low-pass over ``dt`` [s] (1 for ``tau = 0``)."""
    return 1.0 - math.exp(-dt / tau) if tau > 0.0 else 1.0
