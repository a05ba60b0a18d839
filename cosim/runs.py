"""One scenario run as ``uavarm run`` makes it: the FMUs through the master, the CSV, the
metrics and the figures in a results folder of its own."""
from __future__ import annotations

import hashlib
import re
import sys
import time
from pathlib import Path

# Both relative to the current folder: the kit may be installed anywhere (site-packages).
DEFAULT_DIST = Path("dist")
DEFAULT_OUT = Path("results")


class _Progress:
    """tqdm bar that appears only once a run has lasted more than a second."""

    def __init__(self, total: int, desc: str, enabled: bool = True):
        # Only on a terminal: in a log or a pipe every redraw would be a line of its own.
        enabled = enabled and sys.stderr.isatty()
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
                 dist=DEFAULT_DIST, plots=True, gif=False, algorithm="gauss-seidel", quiet=False,
                 sensors="ideal", rates=None):
    """Run one scenario through the FMUs; returns (RunResult, metrics dict, output folder).

    The metrics are :func:`~uavarm.cosim.metrics.ee_metrics` over the scenario's window and, for
    a run with sensing, ``metrics["estimate"]``: the estimator's errors and consistency over the
    same window (:func:`~uavarm.cosim.metrics.estimate_metrics`).

    The folder is ``<out>/<scenario>_<mode>``, with the sensing preset (other than ``ideal``),
    the rates and the overrides appended when there are any (so a run with ``--set`` never
    overwrites the nominal one). It is created only once the scenario is set up, so a refused
    run leaves nothing behind. ``sensors`` and ``rates`` are those of
    :func:`uavarm.cosim.scenarios.scenario_run`.
    """
    from uavarm.core.windows import measurement_window

    from .master import Master
    from .metrics import ee_metrics, estimate_metrics, measured_window
    from .scenarios import scenario_run

    tags = ([] if sensors == "ideal" else [f"sensors={sensors}"]) + [f"rate.{k}={v:g}" for k, v in (rates or {}).items()]
    folder = Path(out) / results_folder_name(name, mode, tags + list(sets))
    run = scenario_run(name, Path(dist), mode=mode, t_end=t_end, step=step, overrides=list(sets),
                       csv=folder / "results.csv", algorithm=algorithm, sensors=sensors, rates=rates)
    progress = _Progress(run.config.n_steps, f"{name} ({mode})", enabled=not quiet)
    try:
        result = Master(run.config).run(progress=progress)
    finally:
        progress.close()
        _remove_if_empty(folder)
    metrics = {"window": run.window,
               "scenario_window": measurement_window(name, run.config.stop_time)}
    if result.data.size:
        f_max = _param(run.config, "plant", "rotor.f_max", 10.0)
        metrics["window"] = measured_window(run.window, result.data, result.ok)  # to where a run stopped
        found = ee_metrics(result.data, metrics["window"] or (0.0, run.config.stop_time), f_max)
        if metrics["window"] is None:  # the thrust covers the whole run; errors need the window
            found = {k: v for k, v in found.items() if k.startswith("thrust")}
        metrics.update(found, f_max=f_max)
        if metrics["window"] is not None and "estimator.p.x" in result.data.dtype.names:
            metrics["estimate"] = estimate_metrics(result.data, metrics["window"])
    if plots and result.data.size > 1:
        from .plots import animate_run, plot_run

        limits = {"f_max": metrics.get("f_max", 10.0),
                  "tau_max": _param(run.config, "plant", "arm.tau_max", 5.0)}
        marks = None
        if name == "tower":  # where the tool has to go: marked, with a close-up of the reach
            marks = {"bulb": [_param(run.config, "reference", f"tower.bulb.{k}", 0.0) for k in "xyz"]}
        plot_run(result.data, folder, title=f"{name}, {mode} mode", limits=limits, window=run.window,
                 marks=marks)
        if gif:
            animate_run(result.data, folder / "animation.gif")
    return result, metrics, folder


def results_folder_name(name: str, mode: str, sets=()) -> str:
    """``<scenario>_<mode>``, plus the overrides in a file-system-safe form when there are any."""
    base = f"{name}_{mode}"
    if not sets:
        return base
    text = "__".join(sets)
    safe = re.sub(r"[^A-Za-z0-9._=+-]+", "_", text)
    if len(safe) > 80 or safe != text:
        # long or path-like values (a waypoint file): keep it readable, keep it unique
        safe = f"{safe[:60]}_{hashlib.sha1(text.encode()).hexdigest()[:8]}"
    return f"{base}__{safe}"


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()  # only succeeds on an empty folder
    except OSError:
        pass


def _param(cfg, inst, name, default):
    from .values import parameter_value

    return parameter_value(next(f for f in cfg.fmus if f.name == inst), name, default)
