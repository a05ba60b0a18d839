"""Speed of the loop with sensing: five FMUs (``--sensors lab``) against three, per
1 ms step under the kit's master, in microseconds and aba units, from one run.

Each row is the thread CPU time of the stepping loop of ``circle`` per communication step, with
each FMU's share, from the fastest of ``--repeat`` runs of each loop, the two loops taking
turns; the unit (Pinocchio's ``aba`` on the default arm) is timed beside every row
(``bench_fmu.Table``). Prints (asserts nothing); the issue asks for the five-FMU loop to cost at
most twice the three-FMU loop.

    python benchmarks/bench_sensing.py [--t-end 5] [--repeat 3] [--dist DIR]

Without ``--dist`` it builds the FMUs into a temporary folder first. It times the pythonfmu FMUs
of DIR and, when present, the native ones of DIR/native.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_fmu import CLOCK, Table, aba_timer, best_us  # noqa: E402

from uavarm.build.build import build_all  # noqa: E402
from uavarm.cosim.master import Master  # noqa: E402
from uavarm.cosim.scenarios import scenario_run  # noqa: E402


def best_runs(dist: Path, t_end: float, presets: tuple[str, ...], repeat: int) -> dict:
    """``{preset: run}``, each the run of ``circle`` with the least loop time of ``repeat``. The
    presets take turns (one run of each, ``repeat`` times), so that a slow spell of a shared
    machine falls on both loops alike, and the fastest run of each is the least disturbed."""
    best = {}
    for _ in range(repeat):
        for sensors in presets:
            run = scenario_run("circle", dist, t_end=t_end, output_interval=0.01, sensors=sensors)
            res = Master(run.config, clock=CLOCK).run()
            if not res.ok:
                raise RuntimeError(f"circle --sensors {sensors} failed: {res.error}")
            if sensors not in best or res.times.loop < best[sensors].times.loop:
                best[sensors] = res
    return best


def loop_us(res, table: Table, sensors: str) -> float:
    """Add the rows of one preset's run; returns its microseconds per step."""
    tm, n = res.times, res.times.steps
    reading = best_us(CLOCK, repeat=7) * 1e-6  # the clock readings' own cost, taken out
    calls = sum(t.calls for t in tm.fmus.values())
    loop = tm.loop - 2 * calls * reading
    us = loop / n * 1e6
    k = len(tm.fmus)
    table.add(f"closed loop per 1 ms step, {k} FMUs (--sensors {sensors}), `circle`", us,
              f"({calls / n:.1f} FMI calls a step)")
    for name, t in tm.fmus.items():
        table.add(f"... of which {name} ({k} FMUs)", (t.stepping - t.calls * reading) / n * 1e6,
                  f"(doStep {t.do_step / n * 1e6:.1f}, get {t.get / n * 1e6:.1f}, set {t.set / n * 1e6:.1f} us)",
                  part=True)
    return us


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=5.0, help="simulated seconds of circle per row")
    ap.add_argument("--dist", type=Path, default=None, help="the FMUs to time (default: build them)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each loop; the fastest is reported")
    args = ap.parse_args(argv)
    aba = aba_timer()
    if aba is None:
        print("Pinocchio is not installed: no aba unit (pip install pin)")
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        dist = args.dist
        if dist is None:
            dist = Path(tmp) / "dist"
            build_all(dist)
        table = Table(aba)
        kinds = [("pythonfmu", dist)] + ([("native", dist / "native")] if (dist / "native").is_dir() else [])
        for kind, folder in kinds:
            table.kind = kind
            runs = best_runs(folder, args.t_end, ("ideal", "lab"), args.repeat)
            three, five = (loop_us(runs[sensors], table, sensors) for sensors in ("ideal", "lab"))
            print(f"  [{kind}] five FMUs / three FMUs: {five / three:.2f} (the requirement: at most 2)")
        print()
        print(table.markdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
