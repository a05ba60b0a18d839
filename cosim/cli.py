"""The ``uavarm`` command line: build, list, run, sweep, validate, check-steps, demo."""
from __future__ import annotations

import argparse
import math
import sys
import traceback
from pathlib import Path

from .runs import DEFAULT_DIST, DEFAULT_OUT, run_scenario
from .runs import results_folder_name  # noqa: F401 (its old place, which the tests import)

# ``--fmus native``: the native FMUs that ``uavarm build`` writes into this subfolder of --dist.
NATIVE = "native"
# ``--fmus fmi3``: the FMI 3.0 co-simulation FMUs that ``uavarm build`` writes there.
FMI3 = "fmi3"


def fmu_folder(dist, fmus=None) -> Path:
    """The folder of the three FMUs a run or a sweep uses.

    Parameters
    ----------
    dist : path
        ``--dist``, the folder of the pythonfmu FMUs.
    fmus : str or None
        ``--fmus``: None for ``dist`` itself, ``"native"`` for ``dist/native``, ``"fmi3"`` for
        ``dist/fmi3`` (the FMI 3.0 FMUs), else a folder holding the three FMUs (``./native``
        for a folder of that name in the current one).

    Raises
    ------
    ScenarioError
        For ``native`` or ``fmi3`` without that folder.
    """
    if fmus is None:
        return Path(dist)
    if fmus in (NATIVE, FMI3):
        folder = Path(dist) / fmus
        if not folder.is_dir():
            from .scenarios import ScenarioError

            what = "native" if fmus == NATIVE else "FMI 3.0"
            raise ScenarioError(f"--fmus {fmus}: no folder {folder}; 'uavarm build' writes the {what} "
                                "FMUs there (it needs a C compiler; see its warnings)")
        return folder
    return Path(fmus)


def cmd_build(args) -> int:
    from uavarm.build.build import NATIVE_FOLDER, build_all

    from .scenarios import FMU_FILES, SENSING_FILES

    arm = None
    if getattr(args, "arm", None):
        from uavarm.core.urdf import load_arm

        arm = load_arm(args.arm, tool=args.tool)
        joints = ", ".join(f"{j.name} ({j.lower:g}..{j.upper:g} rad)" for j in arm.joints)
        print(f"{args.arm}: arm {arm.name}, {arm.n} joints from link {arm.root} to {arm.tool_link}: {joints}")
        for note in arm.notes:
            print(f"{args.arm}: {note}")
    elif getattr(args, "tool", None):
        from .scenarios import ScenarioError

        raise ScenarioError("--tool picks the tool link of a URDF: give --arm ARM.urdf too")
    build_all(Path(args.dist), report=lambda f: print(
        f"{f.path}  {f.n_variables} variables, {f.seconds:.1f} s", flush=True), arm=arm)
    try:
        from .ssp import write_ssp
    except ImportError:
        write_ssp = None
    if write_ssp is not None:
        ssp_scenario = {}
        if arm is not None:  # the SSP's scenario, if the arm can take its EE attitudes; else hover
            ssp_scenario = _ssp_scenario_for(arm, args.arm)
        native = Path(args.dist) / NATIVE_FOLDER
        for folder, what in ((Path(args.dist), "FMUs"), (native, "native FMUs")):
            if not all((folder / f).is_file() for f in FMU_FILES.values()):  # native: unless UAVARM_NATIVE=0
                continue
            print(f"{write_ssp(folder, **ssp_scenario)}  SSP 1.0 system of the three {what}")
            if all((folder / f).is_file() for f in SENSING_FILES.values()):
                print(f"{write_ssp(folder, sensors='lab', **ssp_scenario)}  SSP 1.0 system of the five {what}, "
                      "with the sensors and the estimator (lab preset)")
    return 0


def _ssp_scenario_for(arm, source) -> dict:
    """``write_ssp``'s scenario for a URDF arm: its default (``tower``), or ``hover`` with a
    note when the arm cannot take the tower's EE tilt with the body level."""
    from .scenarios import ScenarioError, check_reachable, reference_attitudes
    from .ssp import DEFAULT_SCENARIO

    times, euler = reference_attitudes(DEFAULT_SCENARIO)
    try:
        check_reachable(arm, DEFAULT_SCENARIO, euler, times, arm.neutral())
    except ScenarioError as exc:
        print(f"{source}: the SSP flies hover: {exc}")
        return {"scenario": "hover"}
    return {}


def cmd_list(args) -> int:
    from uavarm.core.reference import SCENARIOS, WAYPOINT_HOLD

    for sc in SCENARIOS:
        print(f"{sc.name:<10} {sc.t_end:5.0f} s  {sc.description}" if sc.name != "waypoints" else
              f"{sc.name:<10} {'file':>5}    {sc.description}; runs to the last waypoint + {WAYPOINT_HOLD:g} s")
    return 0


def summary(name, mode, result, metrics, folder) -> str:
    sim_t = result.steps * (result.data["time"][1] - result.data["time"][0]) if result.data.size > 1 else 0.0
    rtf = sim_t / result.wall_time if result.wall_time > 0 else math.nan
    w = metrics.get("window")
    lines = [f"scenario {name}, {mode} mode: " + ("finished" if result.ok else "FAILED")]
    finite = all(math.isfinite(metrics.get(k, math.nan)) for k in ("pos_rmse", "pos_max", "att_rmse", "att_max"))
    if w is None and "scenario_window" in metrics:
        s0 = metrics["scenario_window"][0]
        how = "ends" if result.ok else "stopped"
        lines.append(f"  EE errors not measured: the run {how} at {sim_t:g} s, before {name}'s "
                     f"measurement window ({s0:g} s on) begins")
    elif "pos_rmse" in metrics and finite:
        lines += [
            f"  EE position error over {w[0]:g}-{w[1]:g} s: RMSE {metrics['pos_rmse'] * 1e3:.3f} mm, "
            f"max {metrics['pos_max'] * 1e3:.3f} mm",
            f"  EE attitude error over {w[0]:g}-{w[1]:g} s: RMSE {math.degrees(metrics['att_rmse']):.4f} deg, "
            f"max {math.degrees(metrics['att_max']):.4f} deg",
        ]
        est = metrics.get("estimate")
        if est is not None:
            lines.append(f"  estimate of the body over {w[0]:g}-{w[1]:g} s: RMSE {est['p_rmse'] * 1e3:.3f} mm, "
                         f"{est['v_rmse'] * 1e3:.2f} mm/s, {est['att_rmse'] * 1e3:.3f} mrad; mean NEES "
                         f"{est['nees']:.2f} (9 for a consistent filter)")
    if math.isfinite(metrics.get("thrust_peak", math.nan)):
        lines.append(
            f"  peak rotor thrust over the whole run {metrics['thrust_peak']:.2f} N of {metrics['f_max']:g} N "
            f"(a rotor at a thrust limit {100 * metrics.get('thrust_sat_frac', 0.0):.1f} % of the time)")
    lines += [f"  simulated {sim_t:.3f} s in {result.wall_time:.1f} s wall: real-time factor {rtf:.2f}"]
    lines += time_lines(result.times)
    lines += [f"  results in {folder}"]
    if not result.ok:
        lines.append(f"  {result.error}")
    return "\n".join(lines)


def time_lines(times) -> list[str]:
    """Where the wall time of a run went: each FMU's FMI calls and the master, as totals [s]
    and per communication step [us] (``RunResult.times``)."""
    steps = max(times.steps, 1)

    def cell(seconds):
        return f"{seconds:8.3f} {seconds / steps * 1e6:7.1f}"

    lines = [f"  wall time over {times.steps} steps, total s and per step us:",
             f"    {'':<12} {'doStep':>16} {'get':>16} {'set':>16}   instantiate"]
    for name, tm in times.fmus.items():
        lines.append(f"    {name:<12} {cell(tm.do_step)} {cell(tm.get)} {cell(tm.set)}   {tm.instantiate:8.3f} s")
    lines.append(f"    {'master':<12} {cell(times.master)}  (exchange, recording, CSV, progress)")
    lines.append("    (an FMU that computes its outputs when they are first read, as the controller's "
                 "direct feedthrough does, counts that in get)")
    return lines


def aero_sets() -> list[str]:
    """The ``--aero on`` preset as ``--set`` overrides of the plant (``uavarm_core.aero.preset``
    for the default vehicle: RotorPy's Hummingbird scaled by the rule of docs/model.md,
    "Rotor aerodynamics")."""
    from uavarm.core.aero import preset
    from uavarm.core.chain import arm_chain
    from uavarm.core.params import PlantParams

    p = PlantParams()
    values = preset(float(arm_chain(p).total_mass), float(p.rotor.L))
    return [f"plant.{k}={v!r}" for k, v in values.items()]


def parse_rates(items) -> dict:
    """``["controller=250"]`` -> ``{"controller": 250.0}`` (``--rate INSTANCE=HZ``)."""
    from .scenarios import ScenarioError

    rates = {}
    for item in items or ():
        inst, sep, value = item.partition("=")
        try:
            hz = float(value)
        except ValueError:
            hz = math.nan
        if not sep or not inst or not (math.isfinite(hz) and hz > 0.0):
            raise ScenarioError(f"--rate {item!r}: expected INSTANCE=HZ with a positive rate, e.g. controller=250")
        rates[inst] = hz
    return rates


def cmd_run(args) -> int:
    sets = (aero_sets() if args.aero == "on" else []) + list(args.set or ())
    result, metrics, folder = run_scenario(
        args.scenario, mode=args.mode, t_end=args.t_end, step=args.step, sets=sets,
        out=args.out, dist=fmu_folder(args.dist, args.fmus), plots=not args.no_plots, gif=args.gif,
        algorithm=args.algorithm, sensors=args.sensors, rates=parse_rates(args.rate))
    print(summary(args.scenario, args.mode, result, metrics, folder))
    return 0 if result.ok else 1


def cmd_demo(args) -> int:
    cmd_build(args)
    result, metrics, folder = run_scenario("tower", out=args.out, dist=args.dist, gif=True)
    print(summary("tower", "coordinated", result, metrics, folder))
    return 0 if result.ok else 1


def cmd_sweep(args) -> int:
    from .sweep import Study, SweepError, run_sweep

    if args.spec is not None:
        if args.scenario is not None:
            raise SweepError("give a SCENARIO or --spec FILE, not both")
        study = Study.from_toml(args.spec)
    elif args.scenario is None:
        raise SweepError("give a SCENARIO (see uavarm list) or --spec FILE")
    else:
        study = Study(args.scenario)
    if args.vary:
        vary = {}
        for item in args.vary:
            name, sep, dist = item.partition("=")
            if not sep or not name or not dist:
                raise SweepError(f"--vary {item!r}: expected NAME=DIST, e.g. plant.payload.m=uniform:0:0.3")
            vary[name.strip()] = dist.strip()
        study.vary = vary
    # Options given on the command line win over the spec file's.
    for opt in ("samples", "mode", "t_end", "seed", "sampling", "engine", "workers", "scheduler",
                "out", "pool", "sensors"):
        value = getattr(args, opt)
        if value is not None:
            setattr(study, opt, value)
    if args.pass_ is not None:
        study.pass_ = args.pass_
    if args.workers is not None:  # where to run, given here, replaces the spec's choice
        study.scheduler = None
    if args.scheduler is not None:
        study.workers = None
        if args.pool is None:  # the spec's pool was for a local cluster
            study.pool = None
    try:
        result = run_sweep(study, dist=fmu_folder(args.dist, args.fmus), resume=args.resume,
                           progress=not args.no_progress, plots=not args.no_plots)
    except KeyboardInterrupt:  # while the cluster starts
        return 130
    print(result.summary)
    print(f"  {result.ran} samples run in {result.wall_time:.1f} s ({result.throughput:.1f} samples/min "
          f"once the cluster was up); results in {result.folder}")
    if result.interrupted:
        return 130
    return 0 if result.complete else 1


def cmd_validate(args) -> int:
    from .validate import validate_dist

    problems = validate_dist(fmu_folder(args.dist, args.fmus), report=print)
    return 1 if problems else 0


def cmd_check_steps(argv) -> int:
    from .check_steps import main

    return main(argv)


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    ap = OneLineParser(prog="uavarm", description="UAVARM co-simulation kit")
    ap.add_argument("--version", action="version", version=f"uavarm {__version__}")
    ap.add_argument("--dist", default=str(DEFAULT_DIST),
                    help="folder of the FMUs (default: %(default)s of the current folder)")
    ap.add_argument("--debug", action="store_true",
                    help="show the Python traceback of an error (anywhere on the command line)")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    b = sub.add_parser("build", help="build the five FMUs and the SSPs (for your own arm with --arm)")
    b.add_argument("--arm", metavar="ARM.urdf", default=None,
                   help="build the plant and the controller for the serial revolute arm of this URDF "
                        "(docs/arms.md); default: the kit's roll-tilt wrist")
    b.add_argument("--tool", metavar="LINK", default=None,
                   help="the URDF's tool link, where its tree has several leaves")
    b.add_argument("--dist", default=argparse.SUPPRESS,
                   help="folder for the FMUs, as uavarm's own --dist (either place works)")
    sub.add_parser("list", help="list the scenarios")
    r = sub.add_parser("run", help="run a scenario through the FMUs")
    r.add_argument("scenario")
    r.add_argument("--mode", default="coordinated", choices=["coordinated", "paper", "decoupled"])
    r.add_argument("--t-end", type=float, default=None, help="run time [s] (default: the scenario's)")
    r.add_argument("--step", type=float, default=None, help="communication step [s] (default 0.001)")
    r.add_argument("--set", action="append", metavar="FMU.PARAM=VALUE",
                   help="parameter override, e.g. plant.payload.m=0.1 (repeatable)")
    r.add_argument("--aero", choices=["on", "off"], default="off",
                   help="rotor aerodynamics in the plant: 'on' sets the preset of docs/model.md, "
                        "\"Rotor aerodynamics\" (before any --set); default off")
    from .sensing import PRESETS

    r.add_argument("--sensors", default="ideal", choices=list(PRESETS),
                   help="sensing: 'ideal' (default) feeds the controller the plant's state; the others add the "
                        "sensor and estimator FMUs with that preset (docs/sensing.md)")
    r.add_argument("--rate", action="append", metavar="INSTANCE=HZ",
                   help="an FMU's own communication rate, the base rate divided by an integer, e.g. "
                        "controller=250 (repeatable; docs/sensing.md, \"Multi-rate\")")
    r.add_argument("--out", default=str(DEFAULT_OUT), help="results folder (default: %(default)s of the current folder)")
    r.add_argument("--algorithm", default="gauss-seidel", choices=["gauss-seidel", "jacobi"])
    fmus_help = ("the FMUs to run: 'native' for the native FMUs in the native folder of --dist, 'fmi3' for the "
                 "FMI 3.0 FMUs in its fmi3 folder, or a folder of the three FMUs, FMI 2.0 or 3.0 "
                 "(default: the pythonfmu FMUs in --dist)")
    r.add_argument("--fmus", metavar="native|fmi3|FOLDER", help=fmus_help)
    r.add_argument("--no-plots", action="store_true", help="write the CSV only")
    r.add_argument("--gif", action="store_true", help="also write an animation of the run")
    w = sub.add_parser("sweep", help="Monte-Carlo or grid study of a scenario on Dask (see uavarm sweep -h)",
                       description="Run a scenario many times with parameters drawn at random or on a "
                                   "grid, on a Dask cluster; one row per sample in OUT/samples.csv.")
    w.add_argument("scenario", nargs="?", help="scenario name (uavarm list)")
    w.add_argument("--spec", help="TOML file of the study (the same fields as the options)")
    w.add_argument("--samples", type=int, help="random draws per grid point (default 1)")
    w.add_argument("--vary", action="append", metavar="NAME=DIST",
                   help="FMU parameter and its distribution: uniform:LO:HI, normal:MU:SIGMA, "
                        "choice:A,B,C or grid:LO:HI:N (repeatable), e.g. plant.payload.m=uniform:0:0.3")
    w.add_argument("--mode", choices=["coordinated", "paper", "decoupled"])
    w.add_argument("--t-end", type=float, help="run time [s] (default: the scenario's)")
    w.add_argument("--seed", type=int, help="seed of the random draws (default 0)")
    w.add_argument("--sampling", choices=["random", "lhs"], help="random draws or a Latin hypercube")
    where = w.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="samples at once on a local cluster (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="join a running Dask cluster, e.g. tcp://host:8786")
    w.add_argument("--pool", choices=["processes", "threads"],
                   help="run the samples in worker processes or in threads of one worker process (threads: "
                        "FMUs that run no Python only; default: the faster for the FMUs)")
    w.add_argument("--fmus", metavar="native|fmi3|FOLDER", help=fmus_help)
    w.add_argument("--engine", choices=["fmu", "core"], help="the built FMUs (default) or the pure core loop")
    w.add_argument("--sensors", choices=list(PRESETS),
                   help="sensing preset, as for uavarm run (default ideal); with one, sensors.* and estimator.* "
                        "can be varied")
    w.add_argument("--out", help="results folder (default: results/sweep_SCENARIO_MODE)")
    w.add_argument("--resume", action="store_true", help="run only the samples missing from OUT/samples.csv")
    w.add_argument("--pass", dest="pass_", metavar="CRITERION",
                   help='pass criterion for the summary and the pass/fail map, e.g. "pos_rmse<0.005"')
    w.add_argument("--no-plots", action="store_true", help="write the rows and the summary only")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    v = sub.add_parser("validate", help="check every shipped FMU")
    v.add_argument("--fmus", metavar="native|fmi3|FOLDER",
                   help="the FMUs to check: 'native' or 'fmi3' for that folder of --dist, or a folder of the "
                        "three FMUs (default: the FMUs in --dist)")
    sub.add_parser("check-steps", help="step-consistency check of an FMU (see uavarm check-steps -h)",
                   add_help=False)
    d = sub.add_parser("demo", help="build, run the tower scenario, write results, plots, animation")
    d.add_argument("--out", default=str(DEFAULT_OUT), help="results folder (default: %(default)s)")
    return ap


def main(argv=None) -> int:
    """Exit status 0: done; 1: a run or check failed; 2: a usage error (bad command, option,
    scenario, parameter or file). Errors are one line; ``--debug`` adds the traceback."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    # check-steps has its own argument interface; hand it everything after the command.
    if "check-steps" in argv:
        i = argv.index("check-steps")
        command, handler, args = "check-steps", cmd_check_steps, argv[i + 1:]
    else:
        parsed = build_parser().parse_args(argv)
        handlers = {"build": cmd_build, "list": cmd_list, "run": cmd_run, "validate": cmd_validate,
                    "demo": cmd_demo, "sweep": cmd_sweep}
        command, handler, args = parsed.command, handlers[parsed.command], parsed
    try:
        return handler(args)
    except KeyboardInterrupt:
        print(f"uavarm {command}: interrupted", file=sys.stderr)
        return 1
    except Exception as exc:  # the one place that turns any error into one line
        if debug:
            traceback.print_exc()
        usage = isinstance(exc, _usage_errors())
        text = " ".join(str(exc).split()) if usage else str(exc).strip()
        kind = "" if usage or isinstance(exc, ValueError) else f"{type(exc).__name__}: "
        hint = "" if debug or usage else " (run with --debug for the traceback)"
        print(f"uavarm {command}: {kind}{text}{hint}", file=sys.stderr)
        return 2 if usage else 1


def _usage_errors() -> tuple:
    """What the user gave that cannot run: exit status 2."""
    from .config import ConfigError
    from .scenarios import ScenarioError

    found = [ConfigError, ScenarioError, FileNotFoundError]
    try:
        from .plots import PlotOptionError

        found.append(PlotOptionError)
    except ImportError:
        pass
    return tuple(found)


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (and exit status 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message} (see '{self.prog} -h')\n")


if __name__ == "__main__":
    raise SystemExit(main())
