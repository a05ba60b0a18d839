"""Where a run of each scenario has its tracking errors measured (docs/scenarios.md)."""
from __future__ import annotations

from .reference import ReferenceParams, get_scenario, tower_phases


def measurement_window(scenario: str | int, t_end: float) -> tuple[float, float]:
    """The interval ``(t_from, t_to)`` [s] over which a run of ``scenario`` to ``t_end`` has
    its tracking errors measured.

    ``tower``: its 5 s hold at the bulb (through the gust); ``step``: from 3 s after the
    smoothed step ends; ``wrist``: from t = 1 s; otherwise from ``t_measure`` (5 s). The
    window ends at ``t_end`` at the latest, and is empty (``t_to <= t_from``) when the run
    ends before it begins: a caller that reports no metrics then checks for that.
    """
    sc = get_scenario(scenario)
    if sc.name == "tower":
        t_from, t_to = tower_phases(ReferenceParams())["hold"]
        return (t_from, min(t_to, t_end))
    if sc.name == "step":
        rp = ReferenceParams()
        return (rp.step.t0 + rp.step.T + 3.0, t_end)
    return (sc.t_measure, t_end)


# Samples this close to a window's ends belong to it (the times are sums of steps).
WINDOW_SLACK = 1e-9


def in_window(t, window: tuple[float, float]):
    """The samples of the times ``t`` (an array [s]) inside ``window = (t_from, t_to)``, a
    closed interval with :data:`WINDOW_SLACK` at each end: the one window test of the
    metrics, the run summary and the plots."""
    return (t >= window[0] - WINDOW_SLACK) & (t <= window[1] + WINDOW_SLACK)
