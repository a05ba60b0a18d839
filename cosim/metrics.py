"""Tracking metrics of a co-simulation result (columns ``<instance>.<variable>``).

The metrics are the core's (:func:`uavarm.core.closed_loop.tracking_metrics`), so a run
through the FMUs and a run on the core are measured by the same code.
"""
from __future__ import annotations

import numpy as np

from uavarm.core.closed_loop import tracking_metrics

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
