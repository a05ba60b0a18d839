"""A co-simulation master for FMI 2.0 co-simulation FMUs, on FMPy's ``FMU2Slave``.

One :class:`~cosim.config.MasterConfig` describes the run. The master

- resolves every variable name to a value reference once, and gets and sets in batches;
- orders the data exchange of a communication point from the declared output dependencies
  (Gauss-Seidel): an input is set once the output feeding it is current, so direct-feedthrough
  FMUs (the controller) act on the same instant's measurements with no one-step delay, and an
  algebraic loop is reported as such; Jacobi is an option;
- counts time as ``t0 + k h``;
- streams results to CSV as the run goes and, when an FMI call fails, stops with a
  :class:`MasterError` naming the FMU, the call, the time and the FMU's own log lines, while
  the result keeps every row recorded before;
- releases every instance and temporary folder, also when a run fails.
"""
from __future__ import annotations

import csv
import shutil
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description

from .config import GAUSS_SEIDEL, JACOBI, ConfigError, MasterConfig
from .instance import STATUS_LABELS, LoggedSlave, MasterError
from .values import fmi_value

__all__ = ["AlgebraicLoopError", "Master", "MasterError", "RunResult", "STATUS_LABELS",
           "connect_by_name", "exchange_plan"]


class AlgebraicLoopError(ConfigError):
    """The connections close a loop through direct-feedthrough outputs."""


@dataclass
class RunResult:
    """What a run produced.

    ``data`` is a structured array with column ``time`` and ``<instance>.<variable>`` columns;
    ``error`` is the :class:`MasterError` that stopped the run, or ``None``.
    """

    data: np.ndarray
    error: MasterError | None
    wall_time: float
    steps: int
    csv: Path | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def __getitem__(self, name):
        return self.data[name]


@dataclass
class _Instance:
    name: str
    path: Path
    md: object
    unzip: str
    slave: LoggedSlave | None = None
    vars: dict = field(default_factory=dict)
    feedthrough: dict = field(default_factory=dict)  # output name -> tuple of input names

    @property
    def fmu(self):
        return self.slave.fmu

    @property
    def log(self):
        return self.slave.log if self.slave is not None else ()


def _load(cfg_fmu) -> _Instance:
    path = Path(cfg_fmu.path)
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # FMPy's parser: a broken or foreign modelDescription
        raise ConfigError(f"FMU {cfg_fmu.name}: cannot read the modelDescription of {path} "
                          f"({type(exc).__name__}: {exc})") from None
    if md.coSimulation is None:
        raise ConfigError(f"FMU {cfg_fmu.name}: {path} is not a co-simulation FMU")
    unzip = extract(str(path))
    inst = _Instance(cfg_fmu.name, path, md, unzip)
    inst.vars = {v.name: v for v in md.modelVariables}
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    for u in md.outputs:
        deps = u.dependencies
        inst.feedthrough[u.variable.name] = (
            tuple(d.name for d in deps) if deps is not None
            else tuple(v.name for v in md.modelVariables if v.causality == "input")
        )
    for v in outputs:
        inst.feedthrough.setdefault(v.name, tuple(v2.name for v2 in md.modelVariables if v2.causality == "input"))
    return inst


def _split(qualified: str, instances: dict) -> tuple[str, str]:
    name, _, var = qualified.partition(".")
    if name not in instances or not var:
        raise ConfigError(f"{qualified!r}: expected '<instance>.<variable>' with instance in {sorted(instances)}")
    if var not in instances[name].vars:
        raise ConfigError(f"{qualified!r}: {instances[name].path.name} has no variable {var!r}")
    return name, var


def exchange_plan(instances: dict, connections, external_targets=()):
    """Order the connections of a communication point (Gauss-Seidel).

    Returns a list of levels; each level is a list of connections ``((src, out), (dst, in))``
    whose sources are current once the earlier levels are set. Raises
    :class:`AlgebraicLoopError` if outputs depend on themselves through the connections.
    """
    source_of = {}
    for (s, o), (d, i) in connections:
        source_of[(d, i)] = (s, o)
    level_out: dict = {}
    visiting: set = set()

    def out_level(node, path):
        if node in level_out:
            return level_out[node]
        if node in visiting:
            chain = " -> ".join(f"{a}.{b}" for a, b in path + [node])
            raise AlgebraicLoopError(f"algebraic loop through direct-feedthrough outputs: {chain}")
        visiting.add(node)
        inst_name, out = node
        lvl = 0
        for inp in instances[inst_name].feedthrough.get(out, ()):
            src = source_of.get((inst_name, inp))
            if src is not None:
                lvl = max(lvl, out_level(src, path + [node, (inst_name, inp)]) + 1)
        visiting.discard(node)
        level_out[node] = lvl
        return lvl

    levels: dict[int, list] = {}
    for conn in connections:
        lvl = out_level(conn[0], [])
        levels.setdefault(lvl, []).append(conn)
    return [levels[k] for k in sorted(levels)]


class Master:
    """Runs a :class:`MasterConfig`; see the module docstring."""

    def __init__(self, config: MasterConfig):
        config.validate()
        self.config = config

    # ------------------------------------------------------------------ public
    def run(self, progress=None) -> RunResult:
        """Run to ``stop_time`` or to the first failing FMI call.

        Parameters
        ----------
        progress : callable(k, n) or None
            Called after each communication step.
        """
        cfg = self.config
        instances: dict[str, _Instance] = {}
        writer = csv_file = None
        rows: list = []
        error = None
        t_wall = _time.perf_counter()
        k_done = 0
        columns: list[str] = []
        try:
            for f in cfg.fmus:
                instances[f.name] = _load(f)
            connections = [(_split(a, instances), _split(b, instances)) for a, b in cfg.connections]
            self._check_connections(instances, connections)
            ext = [(_split(s.target, instances), s) for s in cfg.inputs]
            self._check_external_inputs(instances, connections, ext)
            if cfg.algorithm == GAUSS_SEIDEL:
                plan = exchange_plan(instances, connections)
            else:
                plan = [connections]
            record = self._record_list(instances, cfg.record)
            columns = ["time"] + [f"{n}.{v}" for n, v in record]
            if cfg.csv is not None:
                Path(cfg.csv).parent.mkdir(parents=True, exist_ok=True)
                csv_file = open(cfg.csv, "w", newline="")
                writer = csv.writer(csv_file)
                writer.writerow(columns)
            batches = self._compile(instances, plan, ext, record)
            t0, h, n = cfg.start_time, cfg.step, cfg.n_steps
            every = 1 if cfg.output_interval is None else int(round(cfg.output_interval / h))
            self._instantiate(instances, t0)
            record_first = cfg.algorithm == JACOBI
            for k in range(n + 1):
                t = t0 + k * h
                recording = k % every == 0 or k == n
                if recording and record_first:
                    rows.append(self._read_row(instances, batches["record"], t))
                if k == 0 and cfg.initial_inputs == "zero":
                    self._zero_inputs(instances, batches, ext, t)
                else:
                    self._exchange(instances, batches, ext, t)
                if recording and not record_first:
                    rows.append(self._read_row(instances, batches["record"], t))
                if recording and writer is not None:
                    writer.writerow([repr(v) for v in rows[-1]])
                    if len(rows) % 200 == 0:
                        csv_file.flush()
                if k == n:
                    break
                for inst in instances.values():
                    self._call(inst, "fmi2DoStep", t, inst.fmu.doStep, t, h)
                k_done = k + 1
                if progress is not None:
                    progress(k_done, n)
        except MasterError as exc:
            error = exc
        finally:
            if csv_file is not None:
                csv_file.close()
            self._release(instances)
        data = self._to_structured(columns, rows)
        return RunResult(data, error, _time.perf_counter() - t_wall, k_done,
                         Path(cfg.csv) if cfg.csv is not None else None)

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _check_connections(instances, connections):
        seen = {}
        for (s, o), (d, i) in connections:
            vo, vi = instances[s].vars[o], instances[d].vars[i]
            if vo.causality != "output":
                raise ConfigError(f"connection {s}.{o} -> {d}.{i}: {s}.{o} is not an output")
            if vi.causality != "input":
                raise ConfigError(f"connection {s}.{o} -> {d}.{i}: {d}.{i} is not an input")
            if vo.type != "Real" or vi.type != "Real":
                raise ConfigError(f"connection {s}.{o} -> {d}.{i}: only Real connections are supported")
            if (d, i) in seen:
                raise ConfigError(f"{d}.{i} is fed twice: from {seen[(d, i)]} and {s}.{o}")
            seen[(d, i)] = f"{s}.{o}"

    @staticmethod
    def _check_external_inputs(instances, connections, ext):
        fed = {dst for _, dst in connections}
        for (n, v), sig in ext:
            var = instances[n].vars[v]
            if var.causality != "input" or var.type != "Real":
                raise ConfigError(f"input signal {sig.target}: {n}.{v} is a {var.causality} {var.type}, "
                                  "not a Real input")
            if (n, v) in fed:
                raise ConfigError(f"input signal {sig.target}: {n}.{v} is also fed by a connection")

    @staticmethod
    def _record_list(instances, record):
        if record is None:
            return [(n, v.name) for n, inst in instances.items()
                    for v in inst.md.modelVariables if v.causality == "output" and v.type == "Real"]
        return [_split(r, instances) for r in record]

    @staticmethod
    def _compile(instances, plan, ext, record):
        """Value references per FMU for each exchange level and for recording."""
        levels = []
        for level in plan:
            reads: dict[str, list] = {}
            writes: dict[str, list] = {}
            for (s, o), (d, i) in level:
                reads.setdefault(s, []).append(instances[s].vars[o].valueReference)
                writes.setdefault(d, []).append((instances[d].vars[i].valueReference, s, len(reads[s]) - 1))
            levels.append((reads, writes))
        rec: dict[str, list] = {}
        order = []
        for n, v in record:
            rec.setdefault(n, []).append(instances[n].vars[v].valueReference)
            order.append((n, len(rec[n]) - 1))
        ext_vrs = [(n, instances[n].vars[v].valueReference, sig) for (n, v), sig in ext]
        return {"levels": levels, "record": (rec, order), "ext": ext_vrs}

    def _instantiate(self, instances, t0):
        cfg = self.config
        by_name = {f.name: f for f in cfg.fmus}
        for name, inst in instances.items():
            md = inst.md
            inst.slave = LoggedSlave(md, inst.unzip, name, echo=by_name[name].logging)
            inst.slave.instantiate(t0)
            self._call(inst, "fmi2SetupExperiment", t0, inst.fmu.setupExperiment,
                       startTime=t0, stopTime=cfg.stop_time)
            self._set_parameters(inst, by_name[name].parameters, t0)
            self._call(inst, "fmi2EnterInitializationMode", t0, inst.fmu.enterInitializationMode)
            self._call(inst, "fmi2ExitInitializationMode", t0, inst.fmu.exitInitializationMode)
            inst.slave.initialized = True

    def _set_parameters(self, inst, params, t0):
        for pname, value in params.items():
            v = inst.vars.get(pname)
            if v is None:
                raise MasterError(inst.name, "set parameter", t0, None, inst.log,
                                  f"{inst.path.name} has no variable {pname!r}")
            if v.causality not in ("parameter", "input") or v.variability == "constant":
                raise MasterError(inst.name, "set parameter", t0, None, inst.log,
                                  f"{pname!r} is a {v.causality} ({v.variability}), not a settable parameter")
            setter = {"Real": inst.fmu.setReal, "Integer": inst.fmu.setInteger,
                      "Boolean": inst.fmu.setBoolean, "String": inst.fmu.setString}[v.type]
            try:
                val = fmi_value(v.type, value)
                val = val.encode("utf-8") if v.type == "String" else val
            except (ValueError, TypeError):
                raise MasterError(inst.name, "set parameter", t0, None, inst.log,
                                  f"{pname} = {value!r} is not a valid {v.type}") from None
            self._call(inst, f"fmi2Set{v.type}", t0, setter, [v.valueReference], [val])

    # ------------------------------------------------------------------ stepping
    @staticmethod
    def _call(inst, call, t, fn, *args, **kwargs):
        return inst.slave.call(call, t, fn, *args, **kwargs)

    def _exchange(self, instances, batches, ext, t):
        for name, vr, sig in batches["ext"]:
            self._call(instances[name], "fmi2SetReal", t, instances[name].fmu.setReal, [vr], [sig.at(t)])
        for reads, writes in batches["levels"]:
            values = {s: self._call(instances[s], "fmi2GetReal", t, instances[s].fmu.getReal, vrs)
                      for s, vrs in reads.items()}
            for d, items in writes.items():
                self._call(instances[d], "fmi2SetReal", t, instances[d].fmu.setReal,
                           [vr for vr, _, _ in items], [values[s][j] for _, s, j in items])

    def _zero_inputs(self, instances, batches, ext, t):
        for name, vr, sig in batches["ext"]:
            self._call(instances[name], "fmi2SetReal", t, instances[name].fmu.setReal, [vr], [sig.at(t)])
        for _, writes in batches["levels"]:
            for d, items in writes.items():
                self._call(instances[d], "fmi2SetReal", t, instances[d].fmu.setReal,
                           [vr for vr, _, _ in items], [0.0] * len(items))

    def _read_row(self, instances, record, t):
        rec, order = record
        vals = {n: self._call(instances[n], "fmi2GetReal", t, instances[n].fmu.getReal, vrs)
                for n, vrs in rec.items()}
        return [t] + [vals[n][j] for n, j in order]

    @staticmethod
    def _release(instances):
        for inst in instances.values():
            if inst.slave is not None:
                inst.slave.release()
            shutil.rmtree(inst.unzip, ignore_errors=True)

    @staticmethod
    def _to_structured(columns, rows):
        dtype = [(c, np.float64) for c in columns]
        arr = np.zeros(len(rows), dtype=dtype)
        if rows:
            flat = np.array(rows, dtype=np.float64)
            for j, c in enumerate(columns):
                arr[c] = flat[:, j]
        return arr


def connect_by_name(instances: dict[str, Path | str]) -> list[tuple[str, str]]:
    """Connect every output to the input of the same name in another FMU.

    Parameters
    ----------
    instances : dict
        Instance name -> FMU path.
    """
    mds = {n: read_model_description(str(p)) for n, p in instances.items()}
    outs = {n: {v.name for v in md.modelVariables if v.causality == "output"} for n, md in mds.items()}
    conns = []
    for d, md in mds.items():
        for v in md.modelVariables:
            if v.causality != "input":
                continue
            srcs = [s for s in mds if s != d and v.name in outs[s]]
            if len(srcs) > 1:
                raise ConfigError(f"input {d}.{v.name} matches outputs of {srcs}: connect it explicitly")
            if srcs:
                conns.append((f"{srcs[0]}.{v.name}", f"{d}.{v.name}"))
    return conns
