"""The master's compiled exchange against a per-variable master: the same numbers, bit for bit.

:func:`_per_variable_run` is the exchange written the plain way (one ``getReal`` / ``setReal``
of one value reference per connection, level by level, the row read variable by variable). The
master holds back sets, merges them, carries recorded outputs on its exchange gets and moves
values with ``memmove``; none of that may change a single bit of the results or the CSV.
"""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from uavarm.cosim.config import GAUSS_SEIDEL, JACOBI, InputSignal
from uavarm.cosim.instance import LoggedSlave
from uavarm.cosim.master import Master, _load, _split, exchange_plan
from uavarm.cosim.scenarios import scenario_run
from uavarm.core.signals import REF_NAMES


def _per_variable_run(cfg):
    """Rows ``[t, *recorded]`` of ``cfg`` with every value moved one value reference at a time."""
    master = Master(cfg)
    instances = {f.name: _load(f) for f in cfg.fmus}
    conns = [(_split(a, instances), _split(b, instances)) for a, b in cfg.connections]
    ext = [(_split(s.target, instances), s) for s in cfg.inputs]
    plan = exchange_plan(instances, conns) if cfg.algorithm == GAUSS_SEIDEL else [conns]
    record = master._record_list(instances, cfg.record)
    t0, h, n = cfg.start_time, cfg.step, cfg.n_steps
    every = 1 if cfg.output_interval is None else int(round(cfg.output_interval / h))
    by_name = {f.name: f for f in cfg.fmus}
    try:
        for name, inst in instances.items():
            inst.slave = LoggedSlave(inst.md, inst.unzip, name)
            inst.slave.instantiate(t0)
            inst.fmu.setupExperiment(startTime=t0, stopTime=cfg.stop_time)
            master._set_parameters(inst, by_name[name].parameters, t0)
            inst.fmu.enterInitializationMode()
            inst.fmu.exitInitializationMode()
            inst.slave.initialized = True

        def get(name, var):
            return instances[name].fmu.getReal([instances[name].vars[var].valueReference])[0]

        def put(name, var, value):
            instances[name].fmu.setReal([instances[name].vars[var].valueReference], [value])

        rows = []
        for k in range(n + 1):
            t = t0 + k * h
            recording = k % every == 0 or k == n
            if recording and cfg.algorithm == JACOBI:
                rows.append([t] + [get(*r) for r in record])
            for (name, var), sig in ext:
                put(name, var, sig.at(t))
            for level in plan:
                if k == 0 and cfg.initial_inputs == "zero":
                    values = [0.0] * len(level)
                else:
                    values = [get(*src) for src, _ in level]
                for (_, dst), value in zip(level, values):
                    put(*dst, value)
            if recording and cfg.algorithm == GAUSS_SEIDEL:
                rows.append([t] + [get(*r) for r in record])
            if k == n:
                break
            for inst in instances.values():
                inst.fmu.doStep(t, h)
        return rows
    finally:
        master._release(instances)


def _bits(rows):
    return np.array(rows, dtype=np.float64).view(np.uint64)


def _assert_same(res, rows):
    assert res.ok, res.error
    got = np.stack([res.data[c] for c in res.data.dtype.names], axis=1)
    assert got.shape == (len(rows), len(rows[0]))
    np.testing.assert_array_equal(got.view(np.uint64), _bits(rows))


@pytest.mark.parametrize("algorithm", [GAUSS_SEIDEL, JACOBI])
def test_circle_through_three_fmus_is_bit_identical_to_the_per_variable_exchange(dist, tmp_path, algorithm):
    run = scenario_run("circle", dist, t_end=0.15, csv=tmp_path / "run.csv", algorithm=algorithm)
    res = Master(run.config).run()
    rows = _per_variable_run(run.config)
    _assert_same(res, rows)
    assert len(rows) == 151 and res.steps == 150
    # The CSV says the same, to the last bit (repr reads back exactly).
    with open(tmp_path / "run.csv", newline="") as f:
        text = list(csv.reader(f))
    assert text[0] == list(res.data.dtype.names)
    np.testing.assert_array_equal(_bits([[float(x) for x in r] for r in text[1:]]), _bits(rows))
    # The controller answers the plant within the same instant (Gauss-Seidel) or one step late.
    assert res["controller.u.f"][0] == pytest.approx(res["controller.u.f"][1], rel=0.05)


def test_zero_initial_inputs_external_signals_and_a_mixed_record(dist):
    plant, ctrl = dist / "UAVARMPlant.fmu", dist / "UAVARMController.fmu"
    run = scenario_run("hover", dist, t_end=0.05)
    cfg = run.config
    cfg.fmus = [f for f in cfg.fmus if f.name in ("plant", "controller")]
    cfg.connections = [c for c in cfg.connections if not c[0].startswith("reference.")]
    # The reference as external signals: one ramps, the others hold.
    cfg.inputs = [InputSignal(f"controller.{n}", [0.0, 1.0], [0.55, 0.65] if n == "ref.p.z" else [0.0, 0.0])
                  for n in REF_NAMES]
    cfg.inputs.append(InputSignal("plant.wind.x", [0.0, 0.02, 1.0], [0.0, 2.0, 2.0], interpolation="hold"))
    cfg.initial_inputs = "zero"
    cfg.output_interval = 0.005
    # Columns of two FMUs interleaved, inputs among them.
    cfg.record = ["controller.u.f", "plant.p.z", "controller.err.pos", "plant.ee.p.z", "plant.wind.x",
                  "plant.q1", "controller.ref.p.z", "controller.lyapunov.V"]
    for algorithm in (GAUSS_SEIDEL, JACOBI):
        cfg.algorithm = algorithm
        res = Master(cfg).run()
        rows = _per_variable_run(cfg)
        _assert_same(res, rows)
        assert len(rows) == 11
        # Gauss-Seidel records the inputs of the instant, Jacobi those of the step before.
        t_set = 0.05 if algorithm == GAUSS_SEIDEL else 0.049
        assert res["controller.ref.p.z"][-1] == pytest.approx(0.55 + 0.1 * t_set, abs=1e-15)
        assert res["plant.wind.x"][-1] == 2.0 and res["plant.wind.x"][0] == 0.0
    assert plant.exists() and ctrl.exists()


def test_run_times_cover_every_fmu_and_the_master(dist):
    run = scenario_run("circle", dist, t_end=0.05)
    res = Master(run.config).run()
    assert res.ok, res.error
    times = res.times
    assert list(times.fmus) == [f.name for f in run.config.fmus]
    assert times.steps == res.steps == 50
    for name, tm in times.fmus.items():
        assert tm.instantiate > 0.0 and tm.do_step > 0.0 and tm.get > 0.0, name
        assert math.isclose(tm.stepping, tm.do_step + tm.get + tm.set)
    # The reference has no inputs: nothing is ever set on it.
    assert times.fmus["reference"].set == 0.0
    assert times.fmus["plant"].set > 0.0 and times.fmus["controller"].set > 0.0
    assert 0.0 < times.master < times.loop <= res.wall_time
    assert times.loop == pytest.approx(times.master + sum(t.stepping for t in times.fmus.values()), rel=1e-12)


def test_one_get_and_one_set_per_fmu_and_exchange(dist):
    """circle: the plant is read, then set once with u, wind and force; the controller set once
    and read once; the reference only read; rows ride on those reads (no extra get)."""
    import time

    run = scenario_run("circle", dist, t_end=0.05)
    res = Master(run.config, clock=time.thread_time).run()
    assert res.ok, res.error
    exchanges, steps = 51, 50
    calls = {name: t.calls for name, t in res.times.fmus.items()}
    assert calls == {"plant": 2 * exchanges + steps, "reference": exchanges + steps,
                     "controller": 2 * exchanges + steps}
    assert 0.0 < res.times.loop < res.wall_time
