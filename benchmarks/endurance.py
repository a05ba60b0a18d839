"""Endurance of the three FMUs in one host process: many instances, and one long run.

Prints (asserts nothing; not run by the tests):

1. ``cycles``: N cycles (default 1000) of instantiate, simulate 0.1 s of closed-loop hover
   (plant, reference and controller, 100 steps of 1 ms, Jacobi exchange name to name), terminate
   and free, in this one process, from one extraction of each FMU (as a host that keeps its
   FMUs unpacked). Prints the resident memory (RSS) along the way and its growth, and checks
   that every cycle ends in the same state (a cycle leaks no state into the next).
2. ``hover``: T seconds (default 600) of simulated hover through the FMUs under the kit's
   master, from a 0.02 rad roll offset so that the attitude is really integrated. Prints the
   largest deviation of the quaternion norm from 1, the EE position error (controller output
   ``err.pos``) over the run and over its last minute, and the RSS sampled along the run.

Speeds are printed in microseconds and in "aba units" (Pinocchio's ``aba`` on the default arm,
timed in the same process), because the machine is shared and noisy.

    python benchmarks/endurance.py [--cycles 1000] [--hover 600] [--skip-cycles] [--skip-hover]
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from uavarm.build.build import build_all  # noqa: E402
from uavarm.cosim.master import Master  # noqa: E402
from uavarm.cosim.scenarios import scenario_run  # noqa: E402

FMU_ORDER = ("UAVARMPlant", "UAVARMReference", "UAVARMController")
CYCLE_STEPS, STEP = 100, 1e-3


def rss_mb() -> float:
    """Resident set size of this process [MB], from /proc/self/status."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def aba_us() -> float:
    """Pinocchio's aba on the default arm [us per call], or NaN without Pinocchio."""
    from tests_oracle import aba_call

    call = aba_call()
    return float("nan") if call is None else min(timeit.repeat(call, number=5000, repeat=5)) / 5000 * 1e6


def _in_aba(us: float, aba: float) -> str:
    return f"{us / aba:,.0f} aba units" if math.isfinite(aba) else "aba not timed (no pinocchio)"


class Unpacked:
    """One FMU extracted once; instances are made and freed from it repeatedly."""

    def __init__(self, path: Path, where: Path):
        from fmpy import read_model_description

        self.md = read_model_description(str(path))
        self.dir = where / self.md.modelName
        shutil.unpack_archive(str(path), str(self.dir), "zip")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]

    def instance(self, name: str):
        from fmpy.fmi2 import FMU2Slave

        fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(self.dir),
                        modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        fmu.instantiate(loggingOn=False)
        return fmu


def one_cycle(units: dict, k: int) -> list[float]:
    """Instantiate the three, run 0.1 s of closed-loop hover, free; the plant's final outputs."""
    fmus = {}
    try:
        for name in FMU_ORDER:
            fmus[name] = units[name].instance(f"{name}_{k}")
        placement = {"init.p.z": 0.55 + 0.05 + 0.15 + 0.25}  # EE at the hover reference, arm hanging
        for name, fmu in fmus.items():
            fmu.setupExperiment(startTime=0.0)
            if name == "UAVARMPlant":
                fmu.setReal([units[name].vr[n] for n in placement], list(placement.values()))
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
        # Connections name to name: every input fed from the FMU that outputs that name.
        links = []
        for dst, unit in units.items():
            for inp in unit.inputs:
                src = next((s for s in FMU_ORDER if s != dst and inp in units[s].outputs), None)
                if src is not None:
                    links.append((src, units[src].vr[inp], dst, unit.vr[inp]))
        for step in range(CYCLE_STEPS):
            t = step * STEP
            values = [fmus[s].getReal([vs])[0] for s, vs, _, _ in links]
            for (s, vs, d, vd), v in zip(links, values):
                fmus[d].setReal([vd], [v])
            for fmu in fmus.values():
                fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        plant = units["UAVARMPlant"]
        return fmus["UAVARMPlant"].getReal([plant.vr[n] for n in plant.outputs])
    finally:
        for fmu in fmus.values():
            try:
                fmu.terminate()
            finally:
                fmu.freeInstance()  # FMPy's: it also unloads the library


def bench_cycles(dist: Path, n: int, aba: float) -> None:
    with tempfile.TemporaryDirectory(prefix="uavarm_endurance_") as tmp:
        units = {name: Unpacked(dist / f"{name}.fmu", Path(tmp)) for name in FMU_ORDER}
        print(f"{n} cycles of instantiate, 0.1 s closed-loop hover ({CYCLE_STEPS} steps), free; "
              "RSS in MB:", flush=True)
        rss0 = rss_mb()
        first = one_cycle(units, 0)
        rss_warm = rss_mb()
        print(f"  before the first cycle {rss0:8.1f}")
        print(f"  after cycle 1          {rss_warm:8.1f}", flush=True)
        marks = {10, 100, 250, 500, 750, n}
        same = 1
        start = time.perf_counter()
        rss10 = rss_warm
        for k in range(2, n + 1):
            y = one_cycle(units, k)
            same += y == first
            if not all(math.isfinite(v) for v in y):
                print(f"  cycle {k}: non-finite plant output", flush=True)
            if k == 10:
                rss10 = rss_mb()
            if k in marks:
                print(f"  after cycle {k:<10d} {rss_mb():8.1f}", flush=True)
        per = (time.perf_counter() - start) / max(n - 1, 1) * 1e6
        end = rss_mb()
        print(f"  RSS growth: {end - rss_warm:+.1f} MB from cycle 1 to {n}, {end - rss10:+.1f} MB from cycle 10 "
              f"to {n}")
        print(f"  cycles ending in the first cycle's state, bit for bit: {same} of {n}")
        print(f"  wall time per cycle: {per / 1e3:.1f} ms ({_in_aba(per, aba)})", flush=True)


def bench_hover(dist: Path, t_end: float, aba: float) -> None:
    record = ["plant.quat.w", "plant.quat.x", "plant.quat.y", "plant.quat.z", "controller.err.pos",
              "controller.err.att"]
    run = scenario_run("hover", dist, t_end=t_end, output_interval=0.1,
                       overrides=["plant.init.euler.phi=0.02"])
    run.config.record = record
    samples = []
    n_total = run.config.n_steps
    every = max(n_total // 20, 1)

    def progress(k, n):
        if k % every == 0 or k == n:
            samples.append((k * run.config.step, rss_mb()))
            print(f"  t = {k * run.config.step:7.1f} s  RSS {samples[-1][1]:8.1f} MB", flush=True)

    print(f"hover through the FMUs for {t_end:g} s of simulated time (1 ms steps), from a 0.02 rad roll "
          "offset:", flush=True)
    start = time.perf_counter()
    result = Master(run.config).run(progress=progress)
    wall = time.perf_counter() - start
    if result.error is not None:
        print(f"  the run stopped: {result.error}")
    d = result.data
    norm_dev = np.abs(np.sqrt(d["plant.quat.w"] ** 2 + d["plant.quat.x"] ** 2 + d["plant.quat.y"] ** 2
                              + d["plant.quat.z"] ** 2) - 1.0)
    err = d["controller.err.pos"]
    last = d["time"] >= d["time"][-1] - 60.0
    after = d["time"] >= min(5.0, d["time"][-1])
    print(f"  steps done {result.steps} of {n_total}; wall {wall:.0f} s, real-time factor {t_end / wall:.2f}; "
          f"{wall / max(result.steps, 1) * 1e6:.0f} us per step ({_in_aba(wall / max(result.steps, 1) * 1e6, aba)})")
    print(f"  max |quaternion norm - 1| over the run: {norm_dev.max():.3e}")
    print(f"  EE position error err.pos: max {err.max() * 1e3:.4f} mm over the run, max {err[after].max() * 1e3:.4f} mm "
          f"after 5 s, max {err[last].max() * 1e3:.4f} mm in the last minute")
    print(f"  EE attitude error err.att: max {np.degrees(d['controller.err.att'][after]).max():.4f} deg after 5 s")
    if len(samples) >= 3:
        print(f"  RSS: {samples[0][1]:.1f} MB at t = {samples[0][0]:.0f} s, {samples[-1][1]:.1f} MB at the end "
              f"({samples[-1][1] - samples[0][1]:+.1f} MB)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=1000)
    parser.add_argument("--hover", type=float, default=600.0, help="simulated seconds of hover")
    parser.add_argument("--skip-cycles", action="store_true")
    parser.add_argument("--skip-hover", action="store_true")
    parser.add_argument("--dist", type=Path, default=None, help="folder of built FMUs (default: build them)")
    args = parser.parse_args(argv)
    aba = aba_us()
    print(f"pinocchio.aba (default arm): {aba:.2f} us per call (1 aba unit)", flush=True)
    with tempfile.TemporaryDirectory(prefix="uavarm_endurance_fmus_") as tmp:
        dist = args.dist
        if dist is None:
            dist = Path(tmp)
            build_all(dist)
        if not args.skip_cycles:
            bench_cycles(dist, args.cycles, aba)
        if not args.skip_hover:
            bench_hover(dist, args.hover, aba)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "default")
    sys.exit(main())
