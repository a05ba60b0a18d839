"""Tracking metrics of a co-simulation result (columns ``<instance>.<variable>``).

The metrics are the core's (:func:`uavarm.core.closed_loop.tracking_metrics`), so a run
through the FMUs and a run on the core are measured by the same code.
"""
from __future__ import annotations

import numpy as np

from uavarm.core.closed_loop import tracking_metrics
from uavarm.core.windows import in_window

_EE = ("ee.p.x", "ee.p.y", "ee.p.z", "ee.euler.phi", "ee.euler.theta", "ee.euler.psi",
       "rotor.f1", "rotor.f2", "rotor.f3", "rotor.f4")


def ee_metrics(data, window: tuple[float, float], f_max: float = 10.0) -> dict:
    """EE position/attitude RMSE and max over ``window``, peak rotor thrust and the fraction
    of the run with a rotor at a thrust limit (0 or ``f_max``)."""
    res = {"time": data["time"], "error": None}
    res.update({k: data[f"plant.{k}"] for k in _EE})
    for fld, keys in (("p", ("x", "y", "z")), ("euler", ("phi", "theta", "psi"))):
        res[f"ref.{fld}"] = np.column_stack([data[f"reference.ref.{fld}.{k}"] for k in keys])
    out = tracking_metrics(res, window[0], window[1], f_max)
    del out["finished"]  # the master's RunResult says that
    return out


def measured_window(window, data, finished: bool):
    """The part of a run's measurement ``window`` that its ``data`` covers: the whole window
    for a run that finished, cut where a run stopped otherwise; None when that part is empty
    (no window, no data, or a run that stopped before its window began)."""
    if window is None or not data.size:
        return None
    if not finished:
        window = (window[0], min(window[1], float(data["time"][-1])))
    return window if window[1] > window[0] else None


def estimate_attitude_error(data, estimate: str = "estimator", truth: str = "plant"):
    """The estimate's attitude error as a rotation vector in the body frame, ``(n, 3)`` [rad]:
    ``delta`` with ``q_true = q_est (x) Exp(delta)``, the error state of the estimator's
    covariance (docs/estimator.md)."""
    qe = np.column_stack([data[f"{estimate}.quat.{k}"] for k in "wxyz"])
    qt = np.column_stack([data[f"{truth}.quat.{k}"] for k in "wxyz"])
    w = qe[:, :1] * qt[:, :1] + np.sum(qe[:, 1:] * qt[:, 1:], axis=1, keepdims=True)
    vec = qe[:, :1] * qt[:, 1:] - qt[:, :1] * qe[:, 1:] - np.cross(qe[:, 1:], qt[:, 1:])
    vec = np.where(w < 0.0, -vec, vec)  # the shorter way round
    s = np.linalg.norm(vec, axis=1, keepdims=True)
    angle = 2.0 * np.arctan2(s[:, 0], np.abs(w[:, 0]))
    return vec * np.where(s[:, 0] > 0.0, angle / np.maximum(s[:, 0], 1e-300), 2.0)[:, None]


def estimate_metrics(data, window: tuple[float, float]) -> dict:
    """How well the estimator's body state followed the plant's over ``window``.

    Returns ``p_rmse`` [m], ``v_rmse`` [m/s] and ``att_rmse`` [rad] (norms of the errors), and
    ``nees``: the mean over the window of ``sum_i e_i^2 / P_ii`` over the nine position,
    velocity and attitude error states, with ``P_ii`` the estimator's ``cov.*`` outputs. For a
    consistent filter its expectation is 9 (whatever the correlations, since each term has
    expectation 1), and each term's mean is given too (``nees.p.x`` ... ``nees.att.z``).
    """
    m = in_window(data["time"], window)
    errors = {f"{s}.{k}": data[f"estimator.{s}.{k}"] - data[f"plant.{s}.{k}"] for s in ("p", "v") for k in "xyz"}
    att = estimate_attitude_error(data)
    errors.update({f"att.{k}": att[:, i] for i, k in enumerate("xyz")})
    out = {f"{s}_rmse": float(np.sqrt(np.mean(sum(errors[f"{s}.{k}"][m] ** 2 for k in "xyz"))))
           for s in ("p", "v", "att")}
    terms = {f"nees.{name}": float(np.mean(e[m] ** 2 / data[f"estimator.cov.{name}"][m])) for name, e in errors.items()}
    out.update(terms, nees=sum(terms.values()))
    return out
