"""Speed of the controller in one run, in microseconds and in aba units.

Prints (asserts nothing), each figure beside its ratio to Pinocchio's ``aba`` on the default
arm timed in the same process: each row alternates rounds of ``aba`` and of the figure and
divides the best of each (the machine's load changes between rows and within them):

1. the control step on the core (``Controller.output_values`` + ``advance_values``, new
   inputs every call) for each law and backend;
2. the core loop per 1 ms step (plant + reference + controller, ``run_loop`` on ``circle``);
3. through FMPy on the built controller FMU: set all inputs, ``fmi2DoStep``, get ``u``.

    python benchmarks/bench_controller.py [--t-end 4] [--skip-fmu]
"""
from __future__ import annotations

import argparse
import tempfile
import time
import timeit
from pathlib import Path

from uavarm.core.closed_loop import LoopConfig, run_loop
from uavarm.core.controller import Controller, ControllerParams
from uavarm.core.signals import CONTROLLER_INPUT_SIGNALS, U_SIGNALS, names


def best_us(fn, number: int, repeat: int = 5) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def row(what: str, fn, number: int, rounds: int = 5) -> None:
    """``fn``'s best time and aba's, each the best of ``rounds`` alternating rounds (the
    machine's load changes between rows and within them)."""
    us, aba = [], []
    for _ in range(rounds):
        aba.append(aba_us())
        us.append(best_us(fn, number, 3))
    line(what, min(us), min(aba))


_aba_call = None


def aba_us() -> float:
    """Pinocchio's ``aba`` on the default arm [us], best of 5 x 5000 calls."""
    global _aba_call
    if _aba_call is None:
        from tests_oracle import aba_call

        _aba_call = aba_call()
    return best_us(_aba_call, 5000)


def hover_inputs() -> list:
    """The controller's inputs at the default hover, the reference on the EE."""
    from uavarm.core.fmi_support import controller_spec

    return [float(v.start) for v in controller_spec().variables if v.causality == "input"]


def line(what: str, us: float, aba: float) -> None:
    print(f"  {what:<44s} {us:9.2f} us  {us / aba:8.1f} aba units  (aba {aba:.2f} us)")


def bench_core() -> None:
    x0 = hover_inputs()
    print("control step on the core (output + advance, new inputs every call):")
    for mode, name in ((0, "coordinated"), (2, "decoupled")):
        for backend in ("c", "python", "reference"):
            p = ControllerParams()
            p.mode = mode
            ctrl = Controller(p, backend=backend)
            k = [0]

            def step():
                x = list(x0)
                x[2] += 1e-6 * (k[0] % 7)
                k[0] += 1
                ctrl.output_values(x)
                ctrl.advance_values(x, 1e-3)

            row(f"{name}, {ctrl.backend}", step, 2000 if backend == "c" else 200,
                5 if backend != "reference" else 1)


def bench_loop(t_end: float) -> None:
    run_loop(LoopConfig(scenario="circle", t_end=0.01))  # kernels traced and loaded
    steps = round(t_end / 1e-3)
    walls, abas = [], []
    for _ in range(3):
        abas.append(aba_us())
        t0 = time.perf_counter()
        res = run_loop(LoopConfig(scenario="circle", t_end=t_end))
        walls.append(time.perf_counter() - t0)
        assert res["error"] is None
    print(f"core loop, circle, {t_end:g} s at 1 ms (plant + reference + controller), best of 3:")
    line("per step", min(walls) / steps * 1e6, min(abas))


def bench_fmu() -> None:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from uavarm.build.build import build_all

    with tempfile.TemporaryDirectory() as tmp:
        built = {f.name: f for f in build_all(Path(tmp))}
        path = built["UAVARMController"].path
        md = read_model_description(str(path))
        unzip = extract(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        t0 = time.perf_counter()
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        t_init = time.perf_counter() - t0
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        # As the kit's master drives an FMU: FMPy's fmi2SetReal/fmi2GetReal/fmi2DoStep on
        # value-reference and value arrays allocated once.
        c = fmu.component
        in_names, u_names = names(CONTROLLER_INPUT_SIGNALS), names(U_SIGNALS)
        ins = (fmi2ValueReference * len(in_names))(*(vr[n] for n in in_names))
        vals = (fmi2Real * len(in_names))(*hover_inputs())
        uvr = (fmi2ValueReference * len(u_names))(*(vr[n] for n in u_names))
        u = (fmi2Real * len(u_names))()
        z0, k = vals[2], [0]

        def step():
            vals[2] = z0 + 1e-6 * (k[0] % 7)  # a new measurement each call: no cached output
            fmu.fmi2SetReal(c, ins, len(in_names), vals)
            fmu.fmi2GetReal(c, uvr, len(u_names), u)
            fmu.fmi2DoStep(c, k[0] * 1e-3, 1e-3, 1)  # from the end of the last step
            k[0] += 1

        print("controller FMU through FMPy:")
        row(f"set {len(in_names)} inputs + get u + doStep", step, 1000)
        line("instantiate to exitInitializationMode (first in process)", t_init * 1e6, aba_us())
        fmu.terminate()
        fmu.freeInstance()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=4.0)
    ap.add_argument("--skip-fmu", action="store_true")
    args = ap.parse_args(argv)
    print("pinocchio.aba (C++) on the default arm = 1 aba unit")
    bench_core()
    bench_loop(args.t_end)
    if not args.skip_fmu:
        bench_fmu()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
