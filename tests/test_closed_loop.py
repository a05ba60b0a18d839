"""The coordinated controller against its requirements, on the core loop (1 ms, defaults).

Each scenario runs once per session; the assertions are the numbers the kit promises
(README "Results"). The FMU path equals this loop to 1e-9 (tests/test_consistency.py).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavarm.core.closed_loop import (
    LoopConfig,
    lyapunov_decay_time,
    measurement_window,
    run_loop,
    tracking_metrics,
)
from uavarm.core.params import PlantParams
from uavarm.core.reference import get_scenario

F_MAX = PlantParams().rotor.f_max
DEG = math.pi / 180.0

_cache: dict = {}


def run(name, t_end=None, **plant_set):
    key = (name, t_end, tuple(sorted(plant_set.items())))
    if key not in _cache:
        _cache[key] = run_loop(LoopConfig(scenario=name, t_end=t_end, plant_set=plant_set))
    return _cache[key]


def metrics(res, name, t_end=None):
    sc = get_scenario(name)
    w = measurement_window(name, t_end or sc.t_end)
    return tracking_metrics(res, w[0], w[1], F_MAX)


def saturated_time(res) -> float:
    """Longest stretch [s] during which some rotor sits on a thrust limit."""
    thr = np.column_stack([res[f"rotor.f{i}"] for i in range(1, 5)])
    sat = np.any((thr >= F_MAX - 1e-9) | (thr <= 1e-9), axis=1)
    longest = run_len = 0
    for s in sat:
        run_len = run_len + 1 if s else 0
        longest = max(longest, run_len)
    return longest * float(res["time"][1] - res["time"][0])


def test_circle_tracks_to_half_a_millimetre():
    res = run("circle")
    m = metrics(res, "circle")
    assert m["finished"]
    assert m["pos_rmse"] <= 0.5e-3
    assert m["att_rmse"] <= 0.1 * DEG
    assert saturated_time(res) == 0.0


def test_helix():
    res = run("helix")
    m = metrics(res, "helix")
    assert m["finished"]
    assert m["pos_rmse"] <= 2e-3
    assert m["att_rmse"] <= 0.3 * DEG
    assert saturated_time(res) == 0.0


def test_wrist_sweep_keeps_the_tool_in_place():
    res = run("wrist")
    m = metrics(res, "wrist")
    assert measurement_window("wrist", 19.0) == (1.0, 19.0)
    assert m["finished"]
    assert m["pos_rmse"] <= 3e-3
    # the attitude really sweeps: the EE rolls to 30 deg and yaws to 90 deg
    assert np.max(np.abs(res["ee.euler.phi"])) > 29 * DEG
    assert res["ee.euler.psi"][-1] == pytest.approx(90 * DEG, abs=0.5 * DEG)
    assert saturated_time(res) == 0.0


def test_step_settles_within_a_centimetre_and_a_degree():
    res = run("step")
    m = metrics(res, "step")
    assert measurement_window("step", 10.0) == (5.0, 10.0)
    assert m["finished"]
    assert m["pos_max"] <= 0.01
    assert m["att_max"] <= 1.0 * DEG
    # the step is faster than the offset's right-half-plane zero: rotors touch their limits
    # in the transient, but only briefly
    assert saturated_time(res) < 0.1


def test_tower_hold_through_the_gust():
    res = run("tower")
    m = metrics(res, "tower")
    assert measurement_window("tower", 30.0) == (14.0, 19.0)
    assert m["finished"]
    assert m["pos_rmse"] <= 5e-3
    assert m["pos_max"] <= 0.02
    # the gust did blow during the hold, and the tool was tilted 60 deg towards the bulb
    hold = (res["time"] >= 16.0) & (res["time"] <= 18.0)
    assert np.all(res["ref.wind"][hold, 1] == pytest.approx(3.0))
    assert np.mean(res["ee.euler.theta"][hold]) == pytest.approx(-60 * DEG, abs=0.5 * DEG)
    assert saturated_time(res) < 0.05


def test_circle_with_unknown_payload():
    res = run("circle", **{"payload.m": 0.1})
    m = metrics(res, "circle")
    assert m["finished"]
    assert m["pos_rmse"] <= 3e-3


def test_lyapunov_function_decays_from_an_offset_start():
    res = run("hover", 6.0, **{"init.p.x": 0.3, "init.euler.phi": 10 * DEG})
    assert res["error"] is None
    V = res["lyapunov.V"]
    assert V[0] > 0.05  # the start really is 0.3 m and 10 deg off
    assert lyapunov_decay_time(res) <= 5.0
    assert np.all(V[res["time"] >= 5.0] < 0.01 * V[0])


def test_hover_is_an_equilibrium_of_the_closed_loop():
    res = run("hover", 2.0)
    assert np.max(res["err.pos"]) < 1e-9
    assert np.max(res["err.att"]) < 1e-9
    assert np.allclose(res["u"][:, 0], PlantParams().body.m * 9.81 + (0.15 + 0.10) * 9.81)


def test_a_waypoint_run_lasts_as_long_as_its_file(tmp_path):
    """As through the FMUs (cosim.scenarios.scenario_run): the last waypoint, plus the hold."""
    from uavarm.core.reference import WAYPOINT_HOLD

    path = tmp_path / "short.csv"
    path.write_text("t,x,y,z,phi,theta,psi\n0.0,0,0,0.55,0,0,0\n1.5,0.1,0,0.6,0,0,0\n", encoding="utf-8")
    res = run_loop(LoopConfig(scenario="waypoints", reference_set={"waypoints.file": str(path)}))
    assert res["error"] is None
    assert res["time"][-1] == pytest.approx(1.5 + WAYPOINT_HOLD, abs=1e-12)
    assert abs(res["ee.p.x"][-1] - 0.1) < 0.01  # at the last waypoint
