"""Monte-Carlo and grid parameter sweeps of one scenario, run on Dask distributed.

A study is one scenario flown many times with some parameters drawn at random or laid on a
grid (:class:`Study`). The client draws every sample before anything runs, so a sample's
values depend on the study and its id only, never on the workers or the order in which they
finish. The samples run as Dask tasks on worker processes (the FMUs hold the GIL, so threads
would not help). The client ships the FMU files to the workers in a worker plugin
(:class:`FmuShipment`); each worker writes them to its own folder, instantiates them once
and reuses the instances for every sample it runs (:class:`cosim.master.MasterSession`,
``fmi2Reset`` between samples). A sample's row is the metrics that ``uavarm run`` reports for
the same ``--set`` values.

Rows are appended to ``samples.csv`` as samples complete, so an interrupted study keeps them,
and ``--resume`` runs only the missing ones. A failing sample is a row with its status and
message; a worker process that dies has its task rerun by the Dask scheduler.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import itertools
import json
import math
import operator
import os
import re
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

try:  # the sweep's extra; without it everything but running a study still works
    from distributed import WorkerPlugin
except ImportError:  # pragma: no cover - exercised only without the extra
    WorkerPlugin = object

__all__ = ["METRICS", "Choice", "FmuShipment", "Grid", "Normal", "Sample", "Study", "SweepError",
           "SweepResult", "Uniform", "draw_samples", "evaluate_sample", "parse_distribution",
           "parse_pass", "read_rows", "run_sweep", "summarize"]

FMU_INSTANCES = ("plant", "controller", "reference")
ENGINES = ("fmu", "core")
SAMPLINGS = ("random", "lhs")

# name: (unit, description). The metrics are those of ``uavarm run`` (cosim.metrics), over the
# scenario's measurement window, and the controller's Lyapunov function at the end of the run.
METRICS: dict[str, tuple[str, str]] = {
    "pos_rmse": ("m", "EE position error, RMSE over the window"),
    "pos_max": ("m", "EE position error, max over the window"),
    "att_rmse": ("rad", "EE attitude error (geodesic angle), RMSE over the window"),
    "att_max": ("rad", "EE attitude error (geodesic angle), max over the window"),
    "thrust_peak": ("N", "peak rotor thrust over the run"),
    "thrust_sat_frac": ("1", "fraction of the run with a rotor at a thrust limit"),
    "lyapunov_V": ("1", "the controller's lyapunov.V at the end of the run"),
}
STATUS_OK, STATUS_FAILED = "ok", "failed"


def _columns(names: Sequence[str]) -> list[str]:
    """The columns of ``samples.csv`` for a study varying ``names``, in order."""
    return (["sample", "seed", *names, *METRICS, "status", "message", "fail_time", "wall_time",
             "worker"])


class SweepError(ValueError):
    """A study that cannot run as given; the message says what to change."""


# ---------------------------------------------------------------------------------------------
# Distributions
# ---------------------------------------------------------------------------------------------

def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SweepError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise SweepError(f"{what}: {text!r} is not finite")
    return value


@dataclass(frozen=True)
class Uniform:
    """``uniform:LO:HI``: uniform on [LO, HI]."""

    lo: float
    hi: float

    def from_unit(self, u: float) -> float:
        return self.lo + (self.hi - self.lo) * u


@dataclass(frozen=True)
class Normal:
    """``normal:MU:SIGMA``: Gaussian of mean MU and standard deviation SIGMA."""

    mu: float
    sigma: float

    def from_unit(self, u: float) -> float:
        if self.sigma == 0.0:
            return self.mu
        # Keep u inside (0, 1): the inverse CDF is infinite at the ends.
        u = min(max(u, 1e-12), 1.0 - 1e-12)
        return statistics.NormalDist(self.mu, self.sigma).inv_cdf(u)


@dataclass(frozen=True)
class Choice:
    """``choice:A,B,C``: one of the values, each equally likely."""

    values: tuple

    def from_unit(self, u: float):
        return self.values[min(int(u * len(self.values)), len(self.values) - 1)]


@dataclass(frozen=True)
class Grid:
    """``grid:LO:HI:N``: N equally spaced values from LO to HI; grids form a full factorial."""

    lo: float
    hi: float
    n: int

    @property
    def points(self) -> list[float]:
        return [float(v) for v in np.linspace(self.lo, self.hi, self.n)]


def parse_distribution(text: str, name: str = "--vary") -> Uniform | Normal | Choice | Grid:
    """A distribution from its command-line form.

    Parameters
    ----------
    text : str
        ``uniform:LO:HI``, ``normal:MU:SIGMA``, ``choice:A,B,C`` or ``grid:LO:HI:N``.
    name : str
        The parameter it is for, named in errors.

    Raises
    ------
    SweepError
        Naming the parameter and what is wrong with ``text``.
    """
    kind, _, rest = str(text).partition(":")
    where = f"{name}={text}"
    parts = rest.split(":") if rest else []
    if kind == "uniform" and len(parts) == 2:
        lo, hi = (_number(p, where) for p in parts)
        if hi < lo:
            raise SweepError(f"{where}: HI must not be below LO")
        return Uniform(lo, hi)
    if kind == "normal" and len(parts) == 2:
        mu, sigma = (_number(p, where) for p in parts)
        if sigma < 0.0:
            raise SweepError(f"{where}: SIGMA must be >= 0")
        return Normal(mu, sigma)
    if kind == "choice" and rest:
        values = []
        for item in rest.split(","):
            item = item.strip()
            if not item:
                raise SweepError(f"{where}: empty choice")
            try:
                values.append(_number(item, where))
            except SweepError:
                values.append(item)  # a String parameter, e.g. a waypoint file
        return Choice(tuple(values))
    if kind == "grid" and len(parts) == 3:
        lo, hi = (_number(p, where) for p in parts[:2])
        n = _number(parts[2], where)
        if n != int(n) or n < 1:
            raise SweepError(f"{where}: N must be a whole number >= 1")
        return Grid(lo, hi, int(n))
    raise SweepError(f"{where}: expected uniform:LO:HI, normal:MU:SIGMA, choice:A,B,C or "
                     f"grid:LO:HI:N")


def _known_parameters() -> dict[str, set]:
    """Settable parameter names of each FMU instance (they are the core's dataclass names)."""
    from uavarm_core.controller import ControllerParams
    from uavarm_core.params import PlantParams
    from uavarm_core.paramtools import iter_params
    from uavarm_core.reference import ReferenceParams

    return {"plant": {p.name for p in iter_params(PlantParams())},
            "controller": {p.name for p in iter_params(ControllerParams())},
            "reference": {p.name for p in iter_params(ReferenceParams())}}


def parameter_label(name: str) -> str:
    """``"plant.payload.m [kg]"``: a varied parameter with its unit, for plot axes."""
    from uavarm_core.controller import ControllerParams
    from uavarm_core.params import PlantParams
    from uavarm_core.paramtools import iter_params
    from uavarm_core.reference import ReferenceParams

    inst, _, param = name.partition(".")
    tree = {"plant": PlantParams, "controller": ControllerParams, "reference": ReferenceParams}.get(inst)
    unit = next((p.unit for p in iter_params(tree()) if p.name == param), None) if tree else None
    return f"{name} [{unit}]" if unit and unit != "1" else name


def check_parameter_name(name: str) -> None:
    """Refuse a ``--vary`` name that no FMU has, as ``--set`` would (with a hint)."""
    inst, _, param = name.partition(".")
    known = _known_parameters()
    if inst not in known or not param:
        raise SweepError(f"--vary {name}: expected FMU.PARAM with FMU in {list(FMU_INSTANCES)}, "
                         "e.g. plant.payload.m")
    if param not in known[inst]:
        close = sorted(n for n in known[inst] if n.split(".")[0] == param.split(".")[0])
        hint = f"; {inst} has {', '.join(close[:8])}" if close else ""
        raise SweepError(f"--vary {name}: the {inst} FMU has no parameter {param!r}{hint}")
    if inst == "reference" and param == "scenario":
        raise SweepError("--vary reference.scenario: a study flies one scenario; run one study each")


# ---------------------------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------------------------

# Study fields that decide the samples and their rows (the rest says where and how to run).
_IDENTITY = ("scenario", "vary", "samples", "mode", "t_end", "seed", "sampling", "engine")


@dataclass
class Study:
    """A sweep: what to vary, how many samples, and where to run them.

    Parameters
    ----------
    scenario : str
        A scenario name (``uavarm list``).
    vary : dict
        ``FMU.PARAM`` -> distribution text (:func:`parse_distribution`), in column order.
    samples : int
        Random draws per grid point (the grid's full factorial times ``samples`` in all).
    mode : str
        Control law: coordinated, paper or decoupled.
    t_end : float or None, [s]
        Run time; ``None`` is the scenario's.
    seed : int
        Seed of every random draw.
    sampling : str
        ``random`` (each sample draws its own values) or ``lhs`` (a Latin hypercube over all
        samples: every parameter's range is cut into as many strata as there are samples).
    engine : str
        ``fmu`` (the built FMUs under the kit's master) or ``core`` (the pure core loop).
    workers : int or None
        Worker processes of a local cluster (default: one per core).
    scheduler : str or None
        Address of a running Dask scheduler to use instead, e.g. ``tcp://host:8786``.
    out : str or None
        Results folder (default ``results/sweep_<scenario>_<mode>``).
    pass_ : str or None
        Pass criterion, e.g. ``pos_rmse<0.005`` (``pass`` in a TOML spec).
    """

    scenario: str
    vary: dict = field(default_factory=dict)
    samples: int = 1
    mode: str = "coordinated"
    t_end: Optional[float] = None
    seed: int = 0
    sampling: str = "random"
    engine: str = "fmu"
    workers: Optional[int] = None
    scheduler: Optional[str] = None
    out: Optional[str] = None
    pass_: Optional[str] = None

    def __post_init__(self):
        self.vary = dict(self.vary)
        self.samples = int(self.samples)
        self.seed = int(self.seed)
        self.t_end = None if self.t_end is None else float(self.t_end)

    # -- checks --------------------------------------------------------------------------------

    def validate(self) -> None:
        """Raise :class:`SweepError` for anything that would make the study fail."""
        from uavarm_core.reference import SCENARIO_BY_NAME

        from .scenarios import MODES

        if self.scenario not in SCENARIO_BY_NAME:
            raise SweepError(f"unknown scenario {self.scenario!r}; choose from {list(SCENARIO_BY_NAME)}")
        if self.mode not in MODES:
            raise SweepError(f"unknown mode {self.mode!r}; choose from {list(MODES)}")
        if self.engine not in ENGINES:
            raise SweepError(f"--engine {self.engine!r}: choose from {list(ENGINES)}")
        if self.sampling not in SAMPLINGS:
            raise SweepError(f"--sampling {self.sampling!r}: choose from {list(SAMPLINGS)}")
        if self.samples < 1:
            raise SweepError(f"--samples {self.samples}: must be >= 1")
        if self.t_end is not None and not self.t_end > 0.0:
            raise SweepError(f"--t-end {self.t_end!r}: must be > 0")
        if self.t_end is not None:
            from uavarm_core.closed_loop import measurement_window

            t_from, _ = measurement_window(self.scenario, self.t_end)
            if self.t_end <= t_from:
                raise SweepError(f"--t-end {self.t_end:g}: {self.scenario} measures its errors "
                                 f"from t = {t_from:g} s, so every error metric would be empty; "
                                 f"give --t-end above {t_from:g}")
        if not self.vary:
            raise SweepError("nothing to vary: give at least one --vary NAME=DIST")
        if self.workers is not None and int(self.workers) < 1:
            raise SweepError(f"--workers {self.workers}: must be >= 1")
        if self.workers is not None and self.scheduler is not None:
            raise SweepError("give --workers (a local cluster) or --scheduler (an existing one), not both")
        for name, text in self.vary.items():
            check_parameter_name(name)
            parse_distribution(text, name)
        if self.pass_ is not None:
            parse_pass(self.pass_)

    def distributions(self) -> dict:
        return {name: parse_distribution(text, name) for name, text in self.vary.items()}

    @property
    def grid_names(self) -> list[str]:
        return [n for n, d in self.distributions().items() if isinstance(d, Grid)]

    @property
    def n_samples(self) -> int:
        return math.prod(d.n for d in self.distributions().values() if isinstance(d, Grid)) * self.samples

    def identity(self) -> dict:
        """The fields that decide the samples and their rows; a resumed study must match them."""
        return {k: getattr(self, k) for k in _IDENTITY}

    def key(self) -> str:
        """Short digest of :meth:`identity` (Dask task keys, so two studies never mix)."""
        text = json.dumps(self.identity(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @property
    def folder(self) -> Path:
        return Path(self.out) if self.out else Path("results") / f"sweep_{self.scenario}_{self.mode}"

    # -- TOML ------------------------------------------------------------------------------------

    @classmethod
    def from_toml(cls, path: str | Path) -> "Study":
        """Read a study written by :meth:`to_toml` or by hand (same keys as the options)."""
        try:
            import tomllib
        except ImportError:  # Python 3.10
            try:
                import tomli as tomllib
            except ImportError:
                raise SweepError("reading a TOML spec on Python 3.10 needs tomli: pip install tomli") from None
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SweepError(f"--spec {path}: no such file") from None
        except tomllib.TOMLDecodeError as exc:
            raise SweepError(f"--spec {path}: not valid TOML ({exc})") from None
        data = {k.replace("-", "_"): v for k, v in data.items()}
        if "pass" in data:
            data["pass_"] = data.pop("pass")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise SweepError(f"--spec {path}: unknown key(s) {unknown}; known: "
                             f"{sorted(n.rstrip('_') for n in names)}")
        if "scenario" not in data:
            raise SweepError(f"--spec {path}: no scenario")
        if not isinstance(data.get("vary", {}), dict):
            raise SweepError(f"--spec {path}: vary must be a table of NAME = \"DIST\"")
        return cls(**data)

    def to_toml(self) -> str:
        """The study as TOML, readable by :meth:`from_toml` (``uavarm sweep --spec``)."""
        lines = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "vary" or value is None:
                continue
            lines.append(f"{f.name.rstrip('_')} = {_toml_value(value)}")
        lines.append("")
        lines.append("[vary]")
        lines += [f"{_toml_value(k)} = {_toml_value(v)}" for k, v in self.vary.items()]
        return "\n".join(lines) + "\n"


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(str(value))  # a JSON string is a TOML basic string


# ---------------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Sample:
    """One run of a study: its id, its own seed and the value of every varied parameter."""

    id: int
    seed: int
    values: dict

    def sets(self) -> list[str]:
        """The ``--set FMU.PARAM=VALUE`` items of this sample (``repr``: exact round trip)."""
        return [f"{k}={v!r}" if isinstance(v, float) else f"{k}={v}" for k, v in self.values.items()]


def _sample_seed(seed: int, k: int) -> int:
    return int(np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1)[0])


def draw_samples(study: Study) -> list[Sample]:
    """Every sample of ``study``, in id order; a pure function of :meth:`Study.identity`.

    Sample ``k`` lies at grid point ``k % G`` (of the ``G`` points of the grid's full factorial,
    the last grid parameter running fastest) and is its draw number ``k // G``, so a study with
    more samples keeps the first ones as they were. With ``random`` sampling sample ``k`` draws
    its random values from its own seed (the ``seed`` column); with ``lhs`` the values come from
    one Latin hypercube over all samples, drawn from the study's seed.
    """
    dists = study.distributions()
    grids = {n: d.points for n, d in dists.items() if isinstance(d, Grid)}
    randoms = [n for n, d in dists.items() if not isinstance(d, Grid)]
    points = list(itertools.product(*grids.values())) or [()]
    total = len(points) * study.samples
    units = {}
    if study.sampling == "lhs" and randoms:
        rng = np.random.default_rng(study.seed)
        for n in randoms:
            units[n] = (rng.permutation(total) + rng.random(total)) / total
    out = []
    for k in range(total):
        seed = _sample_seed(study.seed, k)
        grid_values = dict(zip(grids, points[k % len(points)]))
        rng = np.random.default_rng(seed)
        values = {}
        for n, d in dists.items():
            if n in grid_values:
                values[n] = grid_values[n]
            elif n in units:
                values[n] = _plain(d.from_unit(float(units[n][k])))
            elif isinstance(d, Normal):
                values[n] = float(rng.normal(d.mu, d.sigma))
            else:
                values[n] = _plain(d.from_unit(float(rng.random())))
        out.append(Sample(k, seed, values))
    return out


def _plain(value):
    return float(value) if isinstance(value, (float, np.floating)) else value


# ---------------------------------------------------------------------------------------------
# One sample (runs on a worker)
# ---------------------------------------------------------------------------------------------

# What the metrics need; recording only these keeps the run lean (outputs are computed when
# read, so reading fewer changes nothing but the time).
_RECORD = ([f"plant.ee.p.{c}" for c in "xyz"]
           + [f"plant.ee.euler.{c}" for c in ("phi", "theta", "psi")]
           + [f"plant.rotor.f{i}" for i in range(1, 5)]
           + [f"reference.ref.p.{c}" for c in "xyz"]
           + [f"reference.ref.euler.{c}" for c in ("phi", "theta", "psi")]
           + ["controller.lyapunov.V"])

_START_VALUES: dict = {}


def _start_value(path: Path, name: str) -> float:
    from fmpy import read_model_description

    key = (str(path), Path(path).stat().st_mtime_ns)
    if key not in _START_VALUES:
        md = read_model_description(str(path))
        _START_VALUES[key] = {v.name: v.start for v in md.modelVariables}
    return float(_START_VALUES[key][name])


def _failed(message: str, fail_time=math.nan) -> dict:
    return {**{m: math.nan for m in METRICS}, "status": STATUS_FAILED, "message": message,
            "fail_time": float(fail_time)}


def _fmu_sample(study: Study, sample: Sample, dist: Path, session) -> dict:
    from .metrics import ee_metrics
    from .scenarios import scenario_run

    run = scenario_run(study.scenario, dist, mode=study.mode, t_end=study.t_end,
                       overrides=sample.sets())
    run.config.record = list(_RECORD)
    result = session.run(run.config)
    if not result.ok:
        first = str(result.error).splitlines()
        log = [line.strip() for line in first[1:] if line.strip() and "FMU log" not in line]
        message = first[0] + (f" | {log[-1]}" if log else "")
        return _failed(message, result.error.time)
    plant = next(f for f in run.config.fmus if f.name == "plant")
    f_max = float(plant.parameters.get("rotor.f_max", _start_value(plant.path, "rotor.f_max")))
    metrics = ee_metrics(result.data, run.window, f_max)
    metrics["lyapunov_V"] = float(result.data["controller.lyapunov.V"][-1])
    return {**metrics, "status": STATUS_OK, "message": "", "fail_time": math.nan}


def _core_sample(study: Study, sample: Sample) -> dict:
    from uavarm_core.closed_loop import LoopConfig, measurement_window, run_loop, tracking_metrics
    from uavarm_core.params import PlantParams
    from uavarm_core.paramtools import get_param, set_param

    from .scenarios import MODES

    sets = {inst: {} for inst in FMU_INSTANCES}
    for name, value in sample.values.items():
        inst, _, param = name.partition(".")
        sets[inst][param] = value
    cfg = LoopConfig(scenario=study.scenario, mode=MODES[study.mode], t_end=study.t_end,
                     plant_set=sets["plant"], controller_set=sets["controller"],
                     reference_set=sets["reference"])
    res = run_loop(cfg)
    if res["error"] is not None:
        t = re.search(r"t = ([-+0-9.eE]+) s", res["error"])
        return _failed(res["error"], float(t.group(1)) if t else math.nan)
    pp = PlantParams()
    for k, v in sets["plant"].items():
        set_param(pp, k, v)
    t_end = float(res["time"][-1])
    window = measurement_window(study.scenario, t_end)
    metrics = tracking_metrics(res, window[0], window[1], float(get_param(pp, "rotor.f_max")))
    del metrics["finished"]
    metrics["lyapunov_V"] = float(res["lyapunov.V"][-1])
    return {**metrics, "status": STATUS_OK, "message": "", "fail_time": math.nan}


def evaluate_sample(study: Study, sample: Sample, dist: Optional[Path] = None, session=None,
                    worker: str = "local") -> dict:
    """Run one sample and return its row (see :data:`METRICS` for the metric columns).

    Parameters
    ----------
    study : Study
    sample : Sample
    dist : Path
        Folder of the three FMUs (engine ``fmu``).
    session : cosim.master.MasterSession or None
        The instances to reuse; ``None`` runs on a session of its own.
    worker : str
        Written to the ``worker`` column.

    A sample that fails, in an FMU or anywhere else, gives a row with status ``failed``, the
    message and the time of the failure (NaN when it did not fail in a step): it never raises.
    """
    t0 = time.perf_counter()
    try:
        if study.engine == "core":
            row = _core_sample(study, sample)
        elif session is None:
            from .master import MasterSession

            with MasterSession() as own:
                row = _fmu_sample(study, sample, Path(dist), own)
        else:
            row = _fmu_sample(study, sample, Path(dist), session)
    except Exception as exc:  # a row, not an exception that ends the sweep
        row = _failed(f"{type(exc).__name__}: {exc}")
    return {"sample": sample.id, "seed": sample.seed, **sample.values, **row,
            "wall_time": time.perf_counter() - t0, "worker": worker}


# One session per FMU set in a worker process, for the life of the process. A plugin can be
# registered again (the next study on the same cluster) while a task of the last study still
# runs: Dask then tears the old plugin down and sets the new one up, and if either freed or
# rewrote the FMUs under the running task, the worker would crash.
_WORKER_SESSIONS: dict = {}


def _worker_session(digest: str):
    from .master import MasterSession

    if not _WORKER_SESSIONS:
        import atexit
        from multiprocessing import util

        atexit.register(_close_worker_sessions)
        # a worker started by a nanny is a multiprocessing child, which skips atexit
        util.Finalize(None, _close_worker_sessions, exitpriority=10)
    return _WORKER_SESSIONS.setdefault(digest, MasterSession())


def _close_worker_sessions() -> None:
    while _WORKER_SESSIONS:
        _, session = _WORKER_SESSIONS.popitem()
        try:
            session.close()
        except Exception:  # at exit, nothing is left to report to
            pass


class FmuShipment(WorkerPlugin):
    """The FMU files, carried to every worker (also to those that join or restart later).

    On a worker the files go to a folder of the worker's own (nothing is assumed of a shared
    disk) and one :class:`cosim.master.MasterSession` per FMU set serves every sample the
    worker runs, for as long as the worker process lives.

    Parameters
    ----------
    fmus : dict
        File name -> file content.
    """

    def __init__(self, fmus: dict[str, bytes]):
        self.fmus = dict(fmus)
        digest = hashlib.sha256()
        for name in sorted(self.fmus):
            digest.update(name.encode() + b"\0" + self.fmus[name])
        self.digest = digest.hexdigest()[:12]
        self.name = f"uavarm-fmus-{self.digest}"
        self.dist: Optional[Path] = None
        self.session = None

    @classmethod
    def from_folder(cls, dist: Path) -> "FmuShipment":
        from .scenarios import fmu_paths

        return cls({p.name: p.read_bytes() for p in fmu_paths(Path(dist)).values()})

    def setup(self, worker=None):
        base = Path(worker.local_directory) if worker is not None else Path.cwd()
        self.dist = base / self.name
        self.dist.mkdir(parents=True, exist_ok=True)
        for name, data in self.fmus.items():
            target = self.dist / name
            if target.is_file() and target.read_bytes() == data:
                continue  # in use by the session: keep the file (and its mtime) as it is
            tmp = target.with_suffix(".part")
            tmp.write_bytes(data)
            os.replace(tmp, target)  # a new file, never one rewritten under a running FMU
        self.session = _worker_session(self.digest)

    def teardown(self, worker=None):
        # The session and the files stay: see _WORKER_SESSIONS. Dask removes the worker's
        # folder when the worker closes, and the session closes when the process exits.
        self.session = None


def _sample_task(study: Study, sample: Sample, plugin_name: Optional[str]) -> dict:
    """The Dask task of one sample: the row, run with the worker's FMUs and session."""
    from distributed import get_worker

    worker = get_worker()
    if study.engine == "core":
        return evaluate_sample(study, sample, worker=worker.address)
    plugin = worker.plugins.get(plugin_name)
    if plugin is None or plugin.session is None:
        return {"sample": sample.id, "seed": sample.seed, **sample.values,
                **_failed(f"worker {worker.address} has no FMUs (worker plugin {plugin_name} "
                          "missing)"), "wall_time": 0.0, "worker": worker.address}
    return evaluate_sample(study, sample, plugin.dist, plugin.session, worker=worker.address)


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

        from .scenarios import fmu_paths

        for inst, p in fmu_paths(Path(dist)).items():
            md = read_model_description(str(p))
            meta["fmus"][inst] = {"file": p.name, "guid": md.guid, "version": md.version,
                                  "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}
    return meta


# ---------------------------------------------------------------------------------------------
# Summary and plots
# ---------------------------------------------------------------------------------------------

_OPS = {"<=": operator.le, ">=": operator.ge, "<": operator.lt, ">": operator.gt}


def parse_pass(text: str) -> list[tuple[str, str, float]]:
    """``"pos_rmse<0.005"`` (``,`` or ``and`` between several) -> ``[(metric, op, value)]``."""
    out = []
    for part in re.split(r",|\band\b", text):
        m = re.fullmatch(r"\s*(\w+)\s*(<=|>=|<|>)\s*([-+0-9.eE]+)\s*", part)
        if not m:
            raise SweepError(f"--pass {text!r}: expected METRIC<VALUE (or <=, >, >=), "
                             f"e.g. pos_rmse<0.005")
        metric, op, value = m.group(1), m.group(2), _number(m.group(3), f"--pass {text!r}")
        if metric not in METRICS:
            raise SweepError(f"--pass {text!r}: unknown metric {metric!r}; choose from {list(METRICS)}")
        out.append((metric, op, value))
    return out


def passes(row: dict, criteria) -> bool:
    """A failed sample does not pass; nor does a NaN metric."""
    if row["status"] != STATUS_OK:
        return False
    return all(not math.isnan(row[m]) and _OPS[op](row[m], v) for m, op, v in criteria)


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


# ---------------------------------------------------------------------------------------------
# The sweep (client side)
# ---------------------------------------------------------------------------------------------

@dataclass
class SweepResult:
    """What :func:`run_sweep` leaves: every row on disk (sorted by sample) and the summary."""

    study: Study
    folder: Path
    rows: list[dict]
    summary: str
    ran: int
    interrupted: bool = False
    dashboard: Optional[str] = None
    wall_time: float = 0.0
    plots: list = field(default_factory=list)
    run_time: float = math.nan

    @property
    def throughput(self) -> float:
        """Samples per minute, from submitting the first sample to the last row (the cluster's
        start left out, the workers' first instantiation of the FMUs counted)."""
        return 60.0 * self.ran / self.run_time if self.ran and self.run_time > 0 else math.nan

    @property
    def complete(self) -> bool:
        return len(self.rows) == self.study.n_samples


def _require_dask():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise SweepError("uavarm sweep runs on Dask distributed, which is not installed: "
                         "pip install 'uavarm[sweep]'") from None


def _default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _local_cluster(n_workers: int):
    """A LocalCluster of ``n_workers`` single-threaded worker processes that ignore Ctrl-C.

    Ctrl-C reaches every process of the terminal's process group. The workers inherit an
    ignored SIGINT, so that the client alone stops the sweep (keeping its rows) and then closes
    the cluster in order, instead of every worker dying with a traceback.
    """
    import signal
    import threading

    from distributed import LocalCluster

    in_main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None
    try:
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True)
    finally:
        if in_main:
            signal.signal(signal.SIGINT, old)


def _prepare_folder(study: Study, folder: Path, resume: bool, dist: Optional[Path]) -> list[dict]:
    names = list(study.vary)
    csv_path = folder / "samples.csv"
    spec_path = folder / "study.toml"
    if csv_path.exists() and not resume:
        raise SweepError(f"{folder} holds a study already: add --resume to run its missing "
                         "samples, or give another --out")
    rows = []
    if resume and spec_path.is_file():
        before = Study.from_toml(spec_path)
        if before.identity() != study.identity():
            diff = {k: (before.identity()[k], v) for k, v in study.identity().items()
                    if before.identity()[k] != v}
            raise SweepError(f"--resume: {folder} holds another study (recorded vs now: {diff})")
    if resume:
        rows = read_rows(csv_path, names)
    folder.mkdir(parents=True, exist_ok=True)
    spec_path.write_text(study.to_toml(), encoding="utf-8")
    (folder / "meta.json").write_text(json.dumps(_meta(study, dist), indent=2) + "\n",
                                      encoding="utf-8")
    return rows


def run_sweep(study: Study, *, dist: Optional[Path] = None, resume: bool = False, client=None,
              progress: bool = True, plots: bool = True, echo: Callable[[str], None] = print,
              on_row: Optional[Callable[[dict], None]] = None) -> SweepResult:
    """Run a study on Dask and write its results folder.

    Parameters
    ----------
    study : Study
    dist : Path
        Folder of the three built FMUs (engine ``fmu``).
    resume : bool
        Keep the rows of ``samples.csv`` in the study's folder and run only the missing samples.
    client : distributed.Client or None
        Run on this client; ``None`` starts a ``LocalCluster`` of ``study.workers`` processes
        (one per core by default), or joins ``study.scheduler``.
    progress : bool
        Show a progress bar over the samples.
    plots : bool
        Write the histograms, scatter plots and pass map.
    echo : callable
        Where the dashboard address and notes go.
    on_row : callable or None
        Called with each new row once it is on disk.

    Returns
    -------
    SweepResult
        Also after Ctrl-C (``interrupted``): every row completed by then is in ``samples.csv``.
    """
    study.validate()
    _require_dask()
    from distributed import Client, as_completed

    t_wall = time.perf_counter()
    folder = study.folder
    if study.engine == "fmu":
        from .scenarios import fmu_paths

        if dist is None:
            raise SweepError("engine fmu needs the folder of the built FMUs (--dist)")
        fmu_paths(Path(dist))  # a clear error before any cluster starts
    rows = _prepare_folder(study, folder, resume, dist)
    done = {r["sample"] for r in rows}
    todo = [s for s in draw_samples(study) if s.id not in done]
    writer = _RowWriter(folder / "samples.csv", list(study.vary), rows)
    cluster = own_client = None
    interrupted = False
    dashboard = None
    bar = None
    futures = []
    t_submit = t_last = math.nan
    try:
        if client is None:
            if study.scheduler:
                own_client = client = Client(study.scheduler)
            else:
                cluster = _local_cluster(int(study.workers or _default_workers()))
                own_client = client = Client(cluster)
        services = client.scheduler_info().get("services", {})
        if "dashboard" in services:
            dashboard = client.dashboard_link
            echo(f"Dask dashboard: {dashboard}")
        plugin_name = None
        if study.engine == "fmu" and todo:
            shipment = FmuShipment.from_folder(Path(dist))
            client.register_plugin(shipment, name=shipment.name)
            plugin_name = shipment.name
        t_submit = time.perf_counter()
        futures = [client.submit(_sample_task, study, s, plugin_name, pure=False,
                                 key=f"uavarm-sweep-{study.key()}-{s.id}") for s in todo]
        by_key = {f.key: s for f, s in zip(futures, todo)}
        if progress and todo:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc=f"sweep {study.scenario}", unit="sample")
        for fut in as_completed(futures):
            sample = by_key[fut.key]
            try:
                row = fut.result()
            except Exception as exc:  # e.g. KilledWorker: the task killed every worker it met
                row = {"sample": sample.id, "seed": sample.seed, **sample.values,
                       **_failed(f"{type(exc).__name__}: {exc}"), "wall_time": math.nan,
                       "worker": ""}
            fut.release()
            writer.write(row)
            rows.append(row)
            if bar is not None:
                bar.update(1)
            t_last = time.perf_counter()
            if on_row is not None:
                on_row(row)
    except KeyboardInterrupt:
        interrupted = True
        if futures:
            client.cancel(futures)
    finally:
        writer.close()
        if bar is not None:
            bar.close()
        if own_client is not None:
            own_client.close()
        if cluster is not None:
            cluster.close()
    rows.sort(key=lambda r: r["sample"])
    _write_parquet(rows, folder / "samples.parquet")
    summary = summarize(study, rows)
    if interrupted:
        summary += (f"\n  interrupted: {len(rows)} rows kept in {folder / 'samples.csv'}; "
                    "run again with --resume for the rest")
    (folder / "summary.txt").write_text(summary + "\n", encoding="utf-8")
    written = write_plots(study, rows, folder) if plots and rows else []
    return SweepResult(study, folder, rows, summary, len(rows) - len(done), interrupted, dashboard,
                       time.perf_counter() - t_wall, written, t_last - t_submit)
