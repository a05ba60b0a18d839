"""The plots of a study: histograms, scatter plots and the pass/fail map."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .results import _display_unit, _pass_grid
from .study import METRICS, STATUS_OK, Study, parameter_label, parse_pass


def write_plots(study: Study, rows: list[dict], folder: Path) -> list[Path]:
    """``histograms.png``, ``scatter.png`` and, for two grid parameters with a pass criterion,
    ``pass_map.png`` in ``folder``; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r["status"] == STATUS_OK]
    written = []
    metrics = list(METRICS)
    ncol = 4
    nrow = math.ceil(len(metrics) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, metrics):
        v = np.array([r[m] for r in ok], dtype=float)
        v = v[~np.isnan(v)]
        if v.size:
            ax.hist(v, bins=min(30, max(5, int(math.sqrt(v.size)) + 1)), color="tab:blue")
        ax.set_xlabel(f"{m} [{METRICS[m][0]}]")
        ax.set_ylabel("samples")
    for ax in list(axes.flat)[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f"{study.scenario}, {study.mode}: {len(ok)} samples ({len(rows) - len(ok)} failed)")
    fig.tight_layout()
    written.append(folder / "histograms.png")
    fig.savefig(written[-1], dpi=80)
    plt.close(fig)

    numeric = [n for n in study.vary if all(isinstance(r[n], float) for r in rows)]
    if numeric:
        fig, axes = plt.subplots(len(metrics), len(numeric), squeeze=False,
                                 figsize=(3.0 * len(numeric), 2.0 * len(metrics)))
        for i, m in enumerate(metrics):
            for j, n in enumerate(numeric):
                ax = axes[i, j]
                ax.plot([r[n] for r in ok], [r[m] for r in ok], ".", ms=4)
                bad = [r for r in rows if r["status"] != STATUS_OK]
                if bad and i == 0:
                    ax.plot([r[n] for r in bad], [0.0] * len(bad), "rx", label="failed")
                if j == 0:
                    ax.set_ylabel(f"{m}\n[{METRICS[m][0]}]", fontsize=8)
                if i == len(metrics) - 1:
                    ax.set_xlabel(parameter_label(n), fontsize=8)
                ax.tick_params(labelsize=7)
        fig.tight_layout()
        written.append(folder / "scatter.png")
        fig.savefig(written[-1], dpi=70)
        plt.close(fig)

    if study.pass_:
        criteria = parse_pass(study.pass_)
        grid = _pass_grid(study, rows, criteria)
        if grid is not None:
            written.append(plot_pass_map(grid, criteria, folder / "pass_map.png"))
    return written


def plot_pass_map(grid, criteria, path: Path) -> Path:
    """The pass/fail map of a two-parameter grid: green passes, red fails, with the worst value
    of the first criterion's metric in each cell."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    xname, yname, xs, ys, frac, worst = grid
    metric, op, limit = criteria[0]
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(xs), 1.2 + 0.6 * len(ys)))
    cmap = ListedColormap(["#d9534f", "#f0ad4e", "#5cb85c"])
    shown = np.where(np.isnan(frac), np.nan, np.where(frac == 1.0, 2, np.where(frac > 0, 1, 0)))
    ax.imshow(shown, cmap=cmap, vmin=0, vmax=2, origin="lower", aspect="auto")
    scale, shown_unit = _display_unit(metric)
    for j in range(len(ys)):
        for i in range(len(xs)):
            if not np.isnan(frac[j, i]):
                text = "failed" if np.isnan(worst[j, i]) else f"{worst[j, i] * scale:.2f}"
                ax.text(i, j, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
    ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
    ax.set_xlabel(parameter_label(xname))
    ax.set_ylabel(parameter_label(yname))
    crit = " and ".join(f"{m} {o} {v:g}" for m, o, v in criteria)
    ax.set_title(f"pass: {crit}\ncells: {metric} [{shown_unit}]", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
