"""String parameters (the waypoint file) through every path that sets one: the scenario set-up,
the master and the step checker. FMPy 0.3.32's ``setString`` encodes a str itself and raises on
bytes, which is how the waypoint scenario failed for any file."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavarm.cosim.check_steps import check_steps
from uavarm.cosim.config import FMUConfig, MasterConfig
from uavarm.cosim.master import Master
from uavarm.cosim.scenarios import ScenarioError, reference_start
from uavarm.cosim.values import with_article

EXAMPLE = "uavarm_core/data/waypoints_example.csv"  # in the Reference FMU's resources
ROWS = "t,x,y,z,phi,theta,psi\n0,0,0,0.55,0,0,0\n0.01,0,0,0.56,0,0,0.2\n"


def test_scenario_setup_reads_the_file_where_the_fmu_does(dist, tmp_path):
    start = reference_start(dist / "UAVARMReference.fmu", {"scenario": 6, "waypoints.file": EXAMPLE})
    assert start.p == pytest.approx([0.0, 0.0, 0.55])
    assert list(start.waypoints.t) == [0.0, 3.0, 6.0, 9.0, 12.0, 15.0, 18.0]
    own = tmp_path / "own.csv"
    own.write_text(ROWS)
    start = reference_start(dist / "UAVARMReference.fmu", {"scenario": 6, "waypoints.file": str(own)})
    assert list(start.waypoints.t) == [0.0, 0.01]


def test_scenario_setup_reports_the_fmus_refusal(dist, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z,phi,theta\n")
    with pytest.raises(ScenarioError, match=r"bad\.csv, line 1: missing column 'psi'"):
        reference_start(dist / "UAVARMReference.fmu", {"scenario": 6, "waypoints.file": str(bad)})


def test_master_sets_a_string_parameter(dist, tmp_path):
    own = tmp_path / "own.csv"
    own.write_text(ROWS)
    cfg = MasterConfig([FMUConfig("reference", dist / "UAVARMReference.fmu",
                                  {"scenario": 6, "waypoints.file": str(own)})], stop_time=0.02, step=0.001)
    res = Master(cfg).run()
    assert res.ok, res.error
    assert res["reference.ref.p.z"][-1] == pytest.approx(0.56, abs=1e-12)
    assert res["reference.ref.euler.psi"][-1] == pytest.approx(0.2, abs=1e-12)
    assert np.all(np.diff(res["reference.ref.p.z"][:11]) > 0.0)  # it moved along the file's path


def test_step_checker_sets_a_string_parameter(dist, tmp_path):
    own = tmp_path / "own.csv"
    own.write_text(ROWS)
    report = check_steps(dist / "UAVARMReference.fmu", (0.001, 0.002), stop_time=0.02,
                         parameters={"scenario": 6, "waypoints.file": str(own)})
    assert report.ok, report.table()
    z = report.values[0.001][:, report.outputs.index("ref.p.z")]
    assert z[-1] == pytest.approx(0.56, abs=1e-12)


def test_a_parameter_that_is_an_output_is_named_with_its_article(dist):
    cfg = MasterConfig([FMUConfig("plant", dist / "UAVARMPlant.fmu", {"p.x": 1.0})], stop_time=0.01)
    res = Master(cfg).run()
    assert not res.ok
    assert "'p.x' is an output" in str(res.error)
    assert [with_article(w) for w in ("output", "input", "parameter", "Integer")] == \
        ["an output", "an input", "a parameter", "an Integer"]
