"""Closed-loop consistency: FMU path against core path, communication step, repeatability."""
from __future__ import annotations

import numpy as np
import pytest

from uavarm.cosim.master import Master
from uavarm.cosim.scenarios import MODES, scenario_run
from uavarm.core.closed_loop import LoopConfig, run_loop
from uavarm.core.reference import EXAMPLE_WAYPOINTS_FILE, SCENARIOS

PLANT_COLUMNS = ("p.x", "p.y", "p.z", "quat.w", "quat.x", "quat.y", "quat.z", "q1", "q2",
                 "ee.p.x", "ee.p.y", "ee.p.z", "ee.euler.phi", "ee.euler.theta", "ee.euler.psi",
                 "rotor.f1", "rotor.f2", "rotor.f3", "rotor.f4")


@pytest.fixture(scope="module")
def fmu_step_run(dist):
    run = scenario_run("step", dist, t_end=2.5)
    res = Master(run.config).run()
    assert res.ok, res.error
    return res


def test_fmu_path_equals_core_path(fmu_step_run):
    """The three FMUs under the Gauss-Seidel master and the core loop: same trajectory."""
    core = run_loop(LoopConfig(scenario="step", t_end=2.5))
    data = fmu_step_run.data
    assert len(data) == len(core["time"])
    np.testing.assert_array_equal(data["time"], core["time"])
    for c in PLANT_COLUMNS:
        np.testing.assert_allclose(data[f"plant.{c}"], core[c], rtol=0, atol=1e-9, err_msg=c)
    np.testing.assert_allclose(data["controller.u.f"], core["u"][:, 0], rtol=0, atol=1e-9)
    # the run moved: the step reference was tracked, not a hover
    assert np.ptp(data["plant.ee.p.x"]) > 0.4


# Every law on every scenario, over the start where the laws' filters and integrators begin:
# the FMU path must take the same start as the core loop (a filter started from the FMU's
# input start values, not from the first real inputs, gave 86 N at t = 34 ms on circle).
T_FIRST = 2.0
_RECORD = [f"plant.{c}" for c in PLANT_COLUMNS] + ["controller.u.f", "controller.u.tau_x",
                                                   "controller.u.tau_q1", "controller.lyapunov.V"]


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("scenario", [s.name for s in SCENARIOS])
def test_fmu_path_equals_core_path_for_every_mode_and_scenario(dist, scenario, mode):
    ref_set = {"waypoints.file": EXAMPLE_WAYPOINTS_FILE} if scenario == "waypoints" else {}
    run = scenario_run(scenario, dist, mode=mode, t_end=T_FIRST,
                       overrides=[f"reference.{k}={v}" for k, v in ref_set.items()])
    run.config.record = _RECORD
    res = Master(run.config).run()
    core = run_loop(LoopConfig(scenario=scenario, mode=MODES[mode], t_end=T_FIRST, reference_set=ref_set))
    assert core["error"] is None, core["error"]
    assert res.ok, res.error
    data = res.data
    np.testing.assert_array_equal(data["time"], core["time"])
    for c in PLANT_COLUMNS:
        np.testing.assert_allclose(data[f"plant.{c}"], core[c], rtol=0, atol=1e-9, err_msg=c)
    for j, c in ((0, "u.f"), (1, "u.tau_x"), (4, "u.tau_q1")):
        np.testing.assert_allclose(data[f"controller.{c}"], core["u"][:, j], rtol=0, atol=1e-9, err_msg=c)
    np.testing.assert_allclose(data["controller.lyapunov.V"], core["lyapunov.V"], rtol=1e-9, atol=1e-9)


def test_two_runs_are_identical(dist, fmu_step_run):
    run = scenario_run("step", dist, t_end=2.5)
    again = Master(run.config).run()
    assert again.ok
    for c in fmu_step_run.data.dtype.names:
        np.testing.assert_array_equal(again.data[c], fmu_step_run.data[c], err_msg=c)


def _ee(res, every):
    return np.column_stack([res["ee.p.x"], res["ee.p.y"], res["ee.p.z"]])[::every]


def test_closed_loop_converges_as_the_communication_step_shrinks():
    """circle, first 10 s: 4, 2 and 1 ms steps; compared every 4 ms."""
    t_end = 10.0
    runs = {h: run_loop(LoopConfig(scenario="circle", t_end=t_end, step=h)) for h in (0.004, 0.002, 0.001)}
    for h, r in runs.items():
        assert r["error"] is None, (h, r["error"])
    e4, e2, e1 = _ee(runs[0.004], 1), _ee(runs[0.002], 2), _ee(runs[0.001], 4)
    dev_42 = np.max(np.linalg.norm(e4 - e2, axis=1))
    dev_21 = np.max(np.linalg.norm(e2 - e1, axis=1))
    r1 = runs[0.001]
    track = np.linalg.norm(np.column_stack([r1["ee.p.x"], r1["ee.p.y"], r1["ee.p.z"]]) - r1["ref.p"], axis=1)
    after = r1["time"] >= 5.0
    rmse = float(np.sqrt(np.mean(track[after] ** 2)))
    assert dev_21 < rmse, (dev_21, rmse)
    assert dev_21 < dev_42


@pytest.mark.parametrize("mode", list(MODES.values()))
def test_reading_outputs_first_does_not_start_the_filters(mode):
    """Controller.output() leaves the state alone: outputs read with other inputs first (an
    FMU's start values at initialization) do not change what the loop then computes."""
    from uavarm.core.closed_loop import reference_from_sample
    from uavarm.core.controller import Controller, ControllerParams, Measurement, Reference
    from uavarm.core.reference import ReferenceGenerator, ReferenceParams

    rp = ReferenceParams()
    rp.scenario = 2  # circle: starts at [0.3, 0, 1], away from the input start values
    gen = ReferenceGenerator(rp)
    cp = ControllerParams()
    cp.mode = mode
    clean, probed = Controller(cp), Controller(cp)
    z3 = np.zeros(3)
    start_values = (Measurement(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]), z3, z3,
                                np.zeros(2), np.zeros(2)),
                    Reference(np.array([0.0, 0.0, 0.55]), z3, z3, z3, z3, z3))
    probed.output(*start_values)
    ref = reference_from_sample(gen.sample(0.0))
    meas = Measurement(ref.p + np.array([0.0, 0.0, 0.45]), np.array([1.0, 0.0, 0.0, 0.0]), z3, z3,
                       np.zeros(2), np.zeros(2))
    for k in range(3):
        u_clean, u_probed = clean.output(meas, ref).u, probed.output(meas, ref).u
        np.testing.assert_array_equal(u_probed, u_clean)
        clean.advance(meas, ref, 1e-3)
        probed.advance(meas, ref, 1e-3)
        ref = reference_from_sample(gen.sample((k + 1) * 1e-3))
