"""The results table of sensing (docs/sensing.md, "Results"): the EE error over each scenario's
window for every preset, and the controller at 500 and 250 Hz, through the FMUs under the kit's
master; plus the figure comparing ``ideal`` and ``lab`` on ``circle``.

    python benchmarks/sensing_results.py [--dist dist] [--fmus native] [--figure docs/sensing_circle.png]
                                         [--update-readme]

``--update-readme`` writes the table between the ``<!-- sensing:begin -->`` and
``<!-- sensing:end -->`` markers of docs/results.md.

Each row also gives the estimator's body position error (RMSE of ``estimator.p`` against the
plant's ``p`` over the window) where there is an estimator. A run that stops (a limit of the
plant's envelope) is reported as such, with its time.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from uavarm.cosim.cli import fmu_folder
from uavarm.cosim.master import Master
from uavarm.cosim.metrics import ee_metrics, estimate_metrics, measured_window
from uavarm.cosim.scenarios import scenario_run
from uavarm.cosim.sensing import PRESETS

SCENARIOS = ("circle", "wrist", "tower")
RATES = (500.0, 250.0)


def run_case(dist: Path, scenario: str, sensors: str, rate: float | None = None, overrides=()) -> dict:
    """One run of ``scenario`` (``--set`` items ``overrides``): its EE metrics over the window
    and, with sensing, the estimate's (``"estimate"``: :func:`estimate_metrics`)."""
    rates = {"controller": rate} if rate else None
    run = scenario_run(scenario, dist, sensors=sensors, rates=rates, overrides=list(overrides), output_interval=0.01)
    res = Master(run.config).run()
    data = res.data
    out = {"scenario": scenario, "sensors": sensors, "rate": rate or 1000.0, "ok": res.ok, "error": res.error,
           "t": float(data["time"][-1]) if data.size else 0.0, "data": data, "window": run.window}
    window = measured_window(run.window, data, res.ok)
    if window is not None:
        out.update(ee_metrics(data, window, 10.0))
        if "estimator.p.x" in data.dtype.names:
            out["estimate"] = estimate_metrics(data, window)
    return out


def row(r: dict) -> str:
    status = "finished" if r["ok"] else f"stops at {r['t']:.2f} s"
    if "pos_rmse" not in r:
        return f"| `{r['scenario']}` | {r['sensors']} | {r['rate']:g} | {status} | | | |"
    est = f"{r['estimate']['p_rmse'] * 1e3:.3f}" if "estimate" in r else "-"
    return (f"| `{r['scenario']}` | {r['sensors']} | {r['rate']:g} | {status} | {r['pos_rmse'] * 1e3:.3f} | "
            f"{r['pos_max'] * 1e3:.3f} | {est} |")


def figure(cases: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name, r in cases.items():
        d = r["data"]
        err = np.linalg.norm(np.column_stack([d[f"plant.ee.p.{k}"] - d[f"reference.ref.p.{k}"] for k in "xyz"]),
                             axis=1)
        ax.plot(d["time"], err * 1e3, label=f"--sensors {name}", lw=1.0)
    w = next(iter(cases.values()))["window"]
    if w is not None:
        ax.axvspan(w[0], w[1], color="0.9", zorder=0, label="measurement window")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("EE position error [mm]")
    ax.set_ylim(bottom=0.0)
    ax.set_title("circle: the controller on the plant's state (ideal) and on the estimate (lab)")
    ax.legend(loc="upper right", framealpha=0.9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", default="dist")
    ap.add_argument("--fmus", default="native", help="native (default), fmi3, or a folder")
    ap.add_argument("--figure", type=Path, default=None, help="also write the ideal/lab figure here")
    ap.add_argument("--update-readme", action="store_true", help="write the table into docs/results.md")
    args = ap.parse_args(argv)
    dist = fmu_folder(args.dist, args.fmus)
    lines = ["| scenario | sensors | controller [Hz] | run | EE RMSE [mm] | EE max [mm] | estimate p RMSE [mm] |",
             "|---|---|---|---|---|---|---|"]
    print("\n".join(lines))
    circle = {}

    def add(r):
        lines.append(row(r))
        print(lines[-1], flush=True)

    for sensors in PRESETS:
        for scenario in SCENARIOS:
            r = run_case(dist, scenario, sensors)
            add(r)
            if scenario == "circle" and sensors in ("ideal", "lab"):
                circle[sensors] = r
    for sensors in ("ideal", "lab"):
        for rate in RATES:
            add(run_case(dist, "circle", sensors, rate))
    if args.figure is not None:
        figure(circle, args.figure)
        print(f"\nfigure: {args.figure}")
    if args.update_readme:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from readme_block import write_readme_block

        if not write_readme_block("sensing", "\n".join(lines)):
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
