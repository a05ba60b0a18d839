"""The ``uavarm`` command line, run as a user runs it."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def uavarm(*args, cwd=None):
    proc = subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or ROOT, timeout=600)
    return proc.returncode, proc.stdout + proc.stderr


def test_list_names_every_scenario():
    code, out = uavarm("list")
    assert code == 0
    names = [line.split()[0] for line in out.splitlines() if line.strip()]
    assert names == ["hover", "step", "circle", "helix", "wrist", "tower", "waypoints"]


@pytest.fixture(scope="module")
def cli_dist(dist, tmp_path_factory):
    """The session's FMUs plus the SSP, in a folder of their own."""
    from cosim.ssp import write_ssp

    out = tmp_path_factory.mktemp("cli_dist")
    for f in dist.glob("*.fmu"):
        shutil.copy(f, out / f.name)
    write_ssp(out)
    return out


def test_run_writes_results_plots_and_a_summary(cli_dist, tmp_path):
    code, out = uavarm("--dist", cli_dist, "run", "step", "--t-end", "1.5", "--set",
                       "plant.payload.m=0.05", "--out", tmp_path)
    assert code == 0, out
    assert "scenario step, coordinated mode: finished" in out
    assert "real-time factor" in out and "peak rotor thrust" in out
    folder = tmp_path / "step_coordinated"
    data = np.genfromtxt(folder / "results.csv", delimiter=",", names=True, deletechars="")
    assert data["time"][-1] == pytest.approx(1.5)
    assert sorted(p.name for p in folder.glob("*.png")) == sorted(
        ["ee_path_3d.png", "ee_errors.png", "uav_attitude.png", "joints.png", "inputs.png", "lyapunov.png"])


def test_run_reports_a_bad_override(cli_dist, tmp_path):
    code, out = uavarm("--dist", cli_dist, "run", "hover", "--t-end", "0.1", "--no-plots",
                       "--set", "plant.body.m=-1", "--out", tmp_path)
    assert code == 1
    # refused where FMI says, at initialization
    assert "FAILED" in out and "body.m" in out and "fmi2ExitInitializationMode" in out


def test_validate_passes_on_the_shipped_fmus(cli_dist):
    code, out = uavarm("--dist", cli_dist, "validate")
    assert code == 0, out
    assert out.count(": ok") == 4


def test_check_steps_on_the_plant(cli_dist):
    code, out = uavarm("check-steps", cli_dist / "UAVARMPlant.fmu", "--steps", "0.001,0.002,0.005",
                       "--t-end", "0.05")
    assert code == 0, out
