"""The run summary of ``uavarm run``: where the wall time went, per FMU and in the master."""
from __future__ import annotations

import numpy as np

from uavarm.cosim.cli import summary, time_lines
from uavarm.cosim.master import FmuTimes, RunResult, RunTimes


def _result():
    times = RunTimes(fmus={"plant": FmuTimes(instantiate=0.25, do_step=0.5, get=0.125, set=0.0625),
                           "controller": FmuTimes(instantiate=0.5, do_step=0.25, get=2.0, set=0.03125)},
                     loop=4.0, steps=1000)
    data = np.zeros(1001, dtype=[("time", np.float64)])
    data["time"] = np.arange(1001) * 1e-3
    return RunResult(data, None, 5.0, 1000, None, times)


def test_times_are_listed_per_fmu_as_totals_and_per_step():
    lines = time_lines(_result().times)
    assert lines[0] == "  wall time over 1000 steps, total s and per step us:"
    plant = next(line for line in lines if line.strip().startswith("plant"))
    # doStep 0.5 s = 500 us a step, get 0.125 s = 125 us, set 0.0625 s = 62.5 us, instantiate 0.25 s.
    assert plant.split() == ["plant", "0.500", "500.0", "0.125", "125.0", "0.062", "62.5", "0.250", "s"]
    ctrl = next(line for line in lines if line.strip().startswith("controller"))
    assert ctrl.split()[1:7] == ["0.250", "250.0", "2.000", "2000.0", "0.031", "31.2"]
    # The master: the loop minus every FMU call, 4 - (0.6875 + 2.28125) s.
    master = next(line for line in lines if line.strip().startswith("master"))
    assert master.split()[1:3] == ["1.031", "1031.2"]


def test_the_summary_of_uavarm_run_carries_the_times():
    text = summary("hover", "coordinated", _result(), {}, "results/hover_coordinated")
    assert "real-time factor 0.20" in text
    assert "wall time over 1000 steps" in text
    assert text.index("wall time over") < text.index("results in")
    assert sum(line.strip().startswith(("plant", "controller", "master")) for line in text.splitlines()) == 3
