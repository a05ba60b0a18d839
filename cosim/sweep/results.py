"""A study's results: rows on disk (``samples.csv``, ``samples.parquet``, ``meta.json``) and
the printed summary."""
from __future__ import annotations

import csv
import hashlib
import math
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .study import METRICS, STATUS_OK, Study, SweepError, _columns, parse_pass, passes


# ---------------------------------------------------------------------------------------------
# Rows on disk
# ---------------------------------------------------------------------------------------------

def _cell(value) -> str:
    if isinstance(value, float):
        return repr(value)  # exact round trip
    return str(value)


def _parse_cell(column: str, text: str, names: Sequence[str]):
    if column in ("sample", "seed"):
        return int(text)
    if column in METRICS or column in ("fail_time", "wall_time"):
        return float(text)
    if column in names:
        try:
            return float(text)
        except ValueError:
            return text
    return text


def read_rows(path: Path, names: Sequence[str]) -> list[dict]:
    """The complete rows of a ``samples.csv`` (a row cut short by a crash is left out).

    Raises
    ------
    SweepError
        If the file's header is not that of a study varying ``names``.
    """
    path = Path(path)
    if not path.is_file():
        return []
    columns = _columns(names)
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        if header != columns:
            raise SweepError(f"{path}: its columns {header} are not those of this study {columns}")
        rows = []
        for cells in reader:
            if len(cells) != len(columns):
                continue
            try:
                rows.append({c: _parse_cell(c, v, names) for c, v in zip(columns, cells)})
            except ValueError:
                continue
    return rows


class _RowWriter:
    """Appends rows to ``samples.csv``, each flushed to disk as it comes."""

    def __init__(self, path: Path, names: Sequence[str], rows: list[dict]):
        self.columns = _columns(names)
        # Rewrite from the complete rows, so that a line cut short by a crash goes away.
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for row in rows:
                w.writerow([_cell(row[c]) for c in self.columns])
        os.replace(tmp, path)
        self.file = open(path, "a", newline="", encoding="utf-8")
        self.writer = csv.writer(self.file)

    def write(self, row: dict) -> None:
        self.writer.writerow([_cell(row[c]) for c in self.columns])
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        self.file.close()


def _write_parquet(rows: list[dict], path: Path) -> bool:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    pq.write_table(pa.Table.from_pylist(sorted(rows, key=lambda r: r["sample"])), str(path))
    return True


def _meta(study: Study, dist: Optional[Path]) -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        kit = version("uavarm")
    except PackageNotFoundError:
        kit = "unknown"
    meta = {"kit_version": kit, "python": sys.version.split()[0], "study": study.identity(),
            "n_samples": study.n_samples, "fmus": {}}
    if study.engine == "fmu" and dist is not None:
        from fmpy import read_model_description

        from ..scenarios import fmu_paths

        for inst, p in fmu_paths(Path(dist)).items():
            md = read_model_description(str(p))
            meta["fmus"][inst] = {"file": p.name, "guid": md.guid, "version": md.version,
                                  "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}
    return meta


# ---------------------------------------------------------------------------------------------
# Summary and plots
# ---------------------------------------------------------------------------------------------


def summarize(study: Study, rows: list[dict]) -> str:
    """The printed summary: p50, p95 and max of each metric, failures, and the pass map."""
    ok = [r for r in rows if r["status"] == STATUS_OK]
    failed = len(rows) - len(ok)
    lines = [f"study {study.scenario}, {study.mode} mode, engine {study.engine}: {len(rows)} of "
             f"{study.n_samples} samples, {failed} failed",
             f"  {'metric':<16} {'unit':<5} {'p50':>11} {'p95':>11} {'max':>11}"]
    for m, (unit, _) in METRICS.items():
        v = np.array([r[m] for r in ok], dtype=float)
        v = v[~np.isnan(v)]
        if v.size:
            p50, p95, mx = np.percentile(v, 50), np.percentile(v, 95), v.max()
            lines.append(f"  {m:<16} {unit:<5} {p50:11.4g} {p95:11.4g} {mx:11.4g}")
        else:
            lines.append(f"  {m:<16} {unit:<5} {'-':>11} {'-':>11} {'-':>11}")
    for r in sorted((r for r in rows if r["status"] != STATUS_OK), key=lambda r: r["sample"])[:5]:
        lines.append(f"  sample {r['sample']} failed at t = {r['fail_time']:g} s: {r['message']}")
    if study.pass_:
        criteria = parse_pass(study.pass_)
        n_pass = sum(passes(r, criteria) for r in rows)
        lines.append(f"  pass ({study.pass_}): {n_pass} of {len(rows)}")
        grid = _pass_grid(study, rows, criteria)
        if grid is not None:
            lines += _pass_table(grid, criteria)
    return "\n".join(lines)


def _pass_grid(study: Study, rows, criteria):
    """For a study with two grid parameters: (x name, y name, xs, ys, pass fraction, worst
    value of the first criterion's metric), arrays of shape (len(ys), len(xs))."""
    names = study.grid_names
    if len(names) != 2:
        return None
    d = study.distributions()
    xs, ys = d[names[0]].points, d[names[1]].points
    frac = np.full((len(ys), len(xs)), np.nan)
    worst = np.full((len(ys), len(xs)), np.nan)
    metric, op, _ = criteria[0]
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            cell = [r for r in rows if r[names[0]] == x and r[names[1]] == y]
            if not cell:
                continue
            frac[j, i] = np.mean([passes(r, criteria) for r in cell])
            vals = [r[metric] for r in cell if r["status"] == STATUS_OK and not math.isnan(r[metric])]
            if len(vals) == len(cell):
                worst[j, i] = max(vals) if op.startswith("<") else min(vals)
    return names[0], names[1], xs, ys, frac, worst


def _pass_table(grid, criteria) -> list[str]:
    xname, yname, xs, ys, frac, worst = grid
    metric = criteria[0][0]
    scale, unit = _display_unit(metric)
    lines = [f"  pass map: rows {yname}, columns {xname}; cells: {metric} [{unit}], the worst "
             f"sample of the cell; * = does not pass"]
    lines.append("  " + f"{'':>10}" + "".join(f"{x:>10.4g}" for x in xs))
    for j, y in enumerate(ys):
        cells = []
        for i in range(len(xs)):
            if np.isnan(frac[j, i]):
                cells.append(f"{'-':>10}")
            else:
                mark = " " if frac[j, i] == 1.0 else "*"
                value = "failed" if np.isnan(worst[j, i]) else f"{worst[j, i] * scale:.3g}"
                cells.append(f"{value + mark:>10}")
        lines.append("  " + f"{y:>10.4g}" + "".join(cells))
    return lines


def _display_unit(metric: str) -> tuple[float, str]:
    """Scale and unit to show a metric in: mm for lengths, deg for angles."""
    unit = METRICS[metric][0]
    return {"m": (1e3, "mm"), "rad": (180.0 / math.pi, "deg")}.get(unit, (1.0, unit))
