"""The ``uavarm`` command line: build, list, run, sweep, validate, check-steps, demo."""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DIST = REPO / "dist"
DEFAULT_OUT = Path("results")


def _ensure_core_on_path() -> None:
    # The scenario table lives in the core; an editable install maps it, a plain clone does not.
    try:
        import uavarm_core  # noqa: F401
    except ImportError:
        sys.path.insert(0, str(REPO / "fmu_src"))


def cmd_build(args) -> int:
    from build_fmu.build import build_all

    built = build_all(Path(args.dist), report=lambda f: print(
        f"{f.path}  {f.n_variables} variables, {f.seconds:.1f} s", flush=True))
    try:
        from .ssp import write_ssp
    except ImportError:
        write_ssp = None
    if write_ssp is not None:
        ssp = write_ssp(Path(args.dist))
        print(f"{ssp}  SSP 1.0 system of the {len(built)} FMUs")
    return 0


def cmd_list(args) -> int:
    _ensure_core_on_path()
    from uavarm_core.reference import SCENARIOS

    for sc in SCENARIOS:
        print(f"{sc.name:<10} {sc.t_end:5.0f} s  {sc.description}")
    return 0


class _Progress:
    """tqdm bar that appears only once a run has lasted more than a second."""

    def __init__(self, total: int, desc: str, enabled: bool = True):
        self.total, self.desc, self.enabled = total, desc, enabled
        self.t0 = time.perf_counter()
        self.bar = None
        self.last = 0

    def __call__(self, k: int, n: int) -> None:
        if not self.enabled or (k % 50 and k != n):
            return
        if self.bar is None:
            if time.perf_counter() - self.t0 < 1.0:
                return
            from tqdm import tqdm

            self.bar = tqdm(total=n, desc=self.desc, unit="step", unit_scale=True, leave=False)
        self.bar.update(k - self.last)
        self.last = k

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_scenario(name, *, mode="coordinated", t_end=None, step=None, sets=(), out=DEFAULT_OUT,
                 dist=DEFAULT_DIST, plots=True, gif=False, algorithm="gauss-seidel", quiet=False):
    """Run one scenario through the FMUs; returns (RunResult, metrics dict, output folder)."""
    _ensure_core_on_path()
    from .master import Master
    from .metrics import ee_metrics
    from .scenarios import scenario_run

    folder = Path(out) / f"{name}_{mode}"
    folder.mkdir(parents=True, exist_ok=True)
    run = scenario_run(name, Path(dist), mode=mode, t_end=t_end, step=step, overrides=list(sets),
                       csv=folder / "results.csv", algorithm=algorithm)
    progress = _Progress(run.config.n_steps, f"{name} ({mode})", enabled=not quiet)
    try:
        result = Master(run.config).run(progress=progress)
    finally:
        progress.close()
    metrics = {}
    if result.data.size:
        f_max = _param(run.config, "plant", "rotor.f_max", 10.0)
        metrics = ee_metrics(result.data, run.window, f_max)
        metrics["f_max"] = f_max
    metrics["window"] = run.window
    if plots and result.data.size > 1:
        from .plots import animate_run, plot_run

        limits = {"f_max": metrics.get("f_max", 10.0),
                  "tau_max": _param(run.config, "plant", "arm.tau_max", 5.0)}
        plot_run(result.data, folder, title=f"{name}, {mode} mode", limits=limits)
        if gif:
            animate_run(result.data, folder / "animation.gif")
    return result, metrics, folder


def _param(cfg, inst, name, default):
    from fmpy import read_model_description

    fmu = next(f for f in cfg.fmus if f.name == inst)
    if name in fmu.parameters:
        return float(fmu.parameters[name])
    md = read_model_description(str(fmu.path))
    v = next((v for v in md.modelVariables if v.name == name), None)
    return float(v.start) if v is not None else default


def summary(name, mode, result, metrics, folder) -> str:
    sim_t = result.steps * (result.data["time"][1] - result.data["time"][0]) if result.data.size > 1 else 0.0
    rtf = sim_t / result.wall_time if result.wall_time > 0 else math.nan
    w = metrics.get("window", (math.nan, math.nan))
    lines = [f"scenario {name}, {mode} mode: " + ("finished" if result.ok else "FAILED")]
    if "pos_rmse" in metrics:
        lines += [
            f"  EE position error over {w[0]:g}-{w[1]:g} s: RMSE {metrics['pos_rmse'] * 1e3:.3f} mm, "
            f"max {metrics['pos_max'] * 1e3:.3f} mm",
            f"  EE attitude error over {w[0]:g}-{w[1]:g} s: RMSE {math.degrees(metrics['att_rmse']):.4f} deg, "
            f"max {math.degrees(metrics['att_max']):.4f} deg",
            f"  peak rotor thrust {metrics['thrust_peak']:.2f} N of {metrics['f_max']:g} N "
            f"(a rotor at a thrust limit {100 * metrics.get('thrust_sat_frac', 0.0):.1f} % of the time)",
        ]
    lines += [f"  simulated {sim_t:.3f} s in {result.wall_time:.1f} s wall: real-time factor {rtf:.2f}",
              f"  results in {folder}"]
    if not result.ok:
        lines.append(f"  {result.error}")
    return "\n".join(lines)


def cmd_run(args) -> int:
    result, metrics, folder = run_scenario(
        args.scenario, mode=args.mode, t_end=args.t_end, step=args.step, sets=args.set or (),
        out=args.out, dist=args.dist, plots=not args.no_plots, gif=args.gif, algorithm=args.algorithm)
    print(summary(args.scenario, args.mode, result, metrics, folder))
    return 0 if result.ok else 1


def cmd_demo(args) -> int:
    cmd_build(args)
    result, metrics, folder = run_scenario("tower", out=args.out, dist=args.dist, gif=True)
    print(summary("tower", "coordinated", result, metrics, folder))
    return 0 if result.ok else 1


def cmd_sweep(args) -> int:
    _ensure_core_on_path()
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
                "out"):
        value = getattr(args, opt)
        if value is not None:
            setattr(study, opt, value)
    if args.pass_ is not None:
        study.pass_ = args.pass_
    if args.workers is not None:  # where to run, given here, replaces the spec's choice
        study.scheduler = None
    if args.scheduler is not None:
        study.workers = None
    try:
        result = run_sweep(study, dist=Path(args.dist), resume=args.resume,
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

    problems = validate_dist(Path(args.dist), report=print)
    return 1 if problems else 0


def cmd_check_steps(argv) -> int:
    from .check_steps import main

    return main(argv)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="uavarm", description="UAVARM co-simulation kit")
    ap.add_argument("--dist", default=str(DEFAULT_DIST), help="folder of the FMUs (default: %(default)s)")
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("build", help="build the three FMUs and the SSP")
    sub.add_parser("list", help="list the scenarios")
    r = sub.add_parser("run", help="run a scenario through the FMUs")
    r.add_argument("scenario")
    r.add_argument("--mode", default="coordinated", choices=["coordinated", "paper", "decoupled"])
    r.add_argument("--t-end", type=float, default=None, help="run time [s] (default: the scenario's)")
    r.add_argument("--step", type=float, default=None, help="communication step [s] (default 0.001)")
    r.add_argument("--set", action="append", metavar="FMU.PARAM=VALUE",
                   help="parameter override, e.g. plant.payload.m=0.1 (repeatable)")
    r.add_argument("--out", default=str(DEFAULT_OUT), help="results folder (default: %(default)s)")
    r.add_argument("--algorithm", default="gauss-seidel", choices=["gauss-seidel", "jacobi"])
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
    where.add_argument("--workers", type=int, help="worker processes of a local cluster (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="join a running Dask cluster, e.g. tcp://host:8786")
    w.add_argument("--engine", choices=["fmu", "core"], help="the built FMUs (default) or the pure core loop")
    w.add_argument("--out", help="results folder (default: results/sweep_SCENARIO_MODE)")
    w.add_argument("--resume", action="store_true", help="run only the samples missing from OUT/samples.csv")
    w.add_argument("--pass", dest="pass_", metavar="CRITERION",
                   help='pass criterion for the summary and the pass/fail map, e.g. "pos_rmse<0.005"')
    w.add_argument("--no-plots", action="store_true", help="write the rows and the summary only")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    sub.add_parser("validate", help="check every shipped FMU")
    sub.add_parser("check-steps", help="step-consistency check of an FMU (see uavarm check-steps -h)",
                   add_help=False)
    d = sub.add_parser("demo", help="build, run the tower scenario, write results, plots, animation")
    d.add_argument("--out", default=str(DEFAULT_OUT), help="results folder (default: %(default)s)")
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # check-steps has its own argument interface; hand it everything after the command.
    if "check-steps" in argv:
        i = argv.index("check-steps")
        return cmd_check_steps(argv[i + 1:])
    args = build_parser().parse_args(argv)
    handlers = {"build": cmd_build, "list": cmd_list, "run": cmd_run, "validate": cmd_validate,
                "demo": cmd_demo, "sweep": cmd_sweep}
    try:
        return handlers[args.command](args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"uavarm {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
