"""Microseconds per call of the forward dynamics, the plant's per-step outputs and the
controller's model terms, and the cost of the generated kernels in aba units.

Compares :class:`uavarm.core.fastdyn.FastDynamics` (plain floats, compiled ABA) with the numpy
reference :mod:`uavarm.core.dynamics` and with Pinocchio's ``aba`` (C++) on the same state, and
each of the controller's model terms (mass matrix, non-linear effects, gravity, CoM, tool
point, EE terms) with the numpy function it replaces. Then the generated kernels
(:mod:`uavarm.core.codegen`), C next to Python, in microseconds and in aba units (the time of
Pinocchio's ``aba`` on the default arm, measured in the same process): ``accel``, one plant
sub-step, the plant's outputs, one 1 ms plant step, and the plant step for n = 2, 3, 4, 6, 8
joints. With ``--instantiate`` it builds the plant FMU and times instantiation to the end of
``exitInitializationMode`` through FMPy, for the first instance in a fresh process and for
later ones. Prints tables; asserts nothing (speed is measured, never asserted). On a loaded
machine every figure grows; compare within a table, and read the aba units.

    python benchmarks/bench_dynamics.py [--joints N ...] [--repeat R] [--instantiate]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import timeit

import numpy as np


import pinocchio as pin  # noqa: E402

from uavarm.core import dynamics as dyn  # noqa: E402
from uavarm.core.chain import Chain, Link, arm_chain  # noqa: E402
from uavarm.core.fastdyn import FastDynamics  # noqa: E402
from uavarm.core import codegen  # noqa: E402
from uavarm.core.params import ModelParams, PlantParams  # noqa: E402
from uavarm.core.plant import PlantModel  # noqa: E402
from uavarm.core.rotation import euler_to_rot  # noqa: E402

G = 9.81


def pinocchio_model(chain: Chain, g: float) -> pin.Model:
    """Free-flyer root, one RevoluteUnaligned joint per link, payload as a point inertia."""
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, -g])
    parent = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    model.appendBodyToJoint(parent, pin.Inertia(chain.body_mass, np.zeros(3),
                                                np.asarray(chain.body_inertia, float)),
                            pin.SE3.Identity())
    for i, link in enumerate(chain.links):
        parent = model.addJoint(parent, pin.JointModelRevoluteUnaligned(np.asarray(link.axis, float)),
                                pin.SE3(np.eye(3), np.asarray(link.offset, float)), f"joint{i + 1}")
        model.appendBodyToJoint(parent, pin.Inertia(link.mass, np.asarray(link.com, float),
                                                    np.asarray(link.inertia, float)),
                                pin.SE3.Identity())
    if chain.payload_mass > 0.0:
        model.appendBodyToJoint(parent, pin.Inertia(chain.payload_mass, np.asarray(chain.tool, float),
                                                    np.zeros((3, 3))), pin.SE3.Identity())
    return model


def generic_chain(n: int, seed: int = 0) -> Chain:
    """An n-joint arm with unaligned axes and full inertia tensors (no zeros to fold)."""
    rng = np.random.default_rng(seed)
    links = []
    for i in range(n):
        axis = rng.normal(size=3)
        s = rng.uniform(0.2, 1.0, 3) * 1e-3
        Q = euler_to_rot(rng.uniform(-np.pi, np.pi, 3))
        inertia = Q @ np.diag([s[1] + s[2], s[0] + s[2], s[0] + s[1]]) @ Q.T
        links.append(Link(rng.uniform(-0.2, 0.2, 3), axis / np.linalg.norm(axis),
                          float(rng.uniform(0.05, 0.3)), rng.uniform(-0.1, 0.1, 3), inertia))
    return Chain(1.5, np.diag([0.015, 0.015, 0.028]), tuple(links), rng.uniform(-0.2, 0.2, 3), 0.1)


def best_us(fn, repeat: int, budget_s: float = 0.2) -> float:
    """Best-of-``repeat`` microseconds per call, each repeat timing ~``budget_s``."""
    timer = timeit.Timer(fn)
    number, _ = timer.autorange()
    number = max(1, int(number * budget_s / 0.2))
    return min(timer.repeat(repeat=repeat, number=number)) / number * 1e6


def bench_chain(label: str, chain: Chain, repeat: int) -> list[tuple[str, float]]:
    rng = np.random.default_rng(1)
    R = euler_to_rot(np.array([0.3, -0.2, 1.0]))
    q = rng.uniform(-1.0, 1.0, chain.n)
    xi = rng.normal(size=chain.nv)
    tau = rng.normal(size=chain.nv)
    F = np.array([1.0, -2.0, 0.5])
    p = np.array([0.1, 0.2, 1.0])
    Rt, qt, xit, taut, Ft, pt = (tuple(R.ravel().tolist()), q.tolist(), xi.tolist(), tau.tolist(),
                                 tuple(F.tolist()), p.tolist())
    zero = (0.0, 0.0, 0.0)

    t0 = time.perf_counter()
    fd = FastDynamics(chain, G)
    build_ms = (time.perf_counter() - t0) * 1e3

    model = pinocchio_model(chain, G)
    data = model.createData()
    quat = pin.Quaternion(R)
    qp = np.concatenate([p, quat.coeffs(), q])
    pin.forwardKinematics(model, data, qp)
    last = model.njoints - 1
    F_local = data.oMi[last].rotation.T @ F
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    fext[last] = pin.Force(F_local, np.cross(np.asarray(chain.tool, float), F_local))
    Q = tau + dyn.tool_jacobian(chain, q).T @ (R.T @ F)

    # The three implementations agree on this state (else the timings compare nothing).
    a_fast = np.array(fd.accel(Rt, qt, xit, taut, Ft))
    a_ref = dyn.forward_dynamics(chain, R, q, xi, Q, G)
    a_pin = pin.aba(model, data, qp, xi, tau, fext)
    agree = max(float(np.max(np.abs(a_fast - a_ref))), float(np.max(np.abs(a_fast - a_pin))))

    rows = [
        ("FastDynamics.accel (F_tool = 0)", best_us(lambda: fd.accel(Rt, qt, xit, taut, zero), repeat)),
        ("FastDynamics.accel (F_tool != 0)", best_us(lambda: fd.accel(Rt, qt, xit, taut, Ft), repeat)),
        ("dynamics.forward_dynamics (numpy)", best_us(lambda: dyn.forward_dynamics(chain, R, q, xi, Q, G), repeat)),
        ("pinocchio.aba", best_us(lambda: pin.aba(model, data, qp, xi, tau), repeat)),
        ("pinocchio.aba with fext", best_us(lambda: pin.aba(model, data, qp, xi, tau, fext), repeat)),
        ("FastDynamics.tool_point_and_velocity", best_us(lambda: fd.tool_point_and_velocity(Rt, pt, qt, xit), repeat)),
        ("FastDynamics.tool_rotation", best_us(lambda: fd.tool_rotation(Rt, qt), repeat)),
        ("FastDynamics.tool_kinematics", best_us(lambda: fd.tool_kinematics(Rt, pt, qt, xit), repeat)),
        ("FastDynamics.energy", best_us(lambda: fd.energy(pt, Rt, qt, xit), repeat)),
        ("dynamics.ee_kinematics (numpy)", best_us(lambda: dyn.ee_kinematics(chain, p, R, q, xi), repeat)),
        ("dynamics.energy (numpy)", best_us(lambda: dyn.energy(chain, p, R, q, xi, G), repeat)),
    ]
    print(f"\n{label}: n = {chain.n}, nv = {chain.nv}; FastDynamics built in {build_ms:.1f} ms; "
          f"max |difference| of the three accelerations {agree:.1e}")
    width = max(len(r[0]) for r in rows)
    print(f"  {'call':<{width}}  {'us/call':>9}")
    for name, us in rows:
        print(f"  {name:<{width}}  {us:9.2f}")
    bench_model_terms(chain, fd, R, p, q, xi, repeat)
    return rows


def bench_model_terms(chain: Chain, fd: FastDynamics, R, p, q, xi, repeat: int) -> list:
    """The controller's per-step model terms: FastDynamics next to the numpy reference."""
    Rt, pt, qt, xit = tuple(R.ravel().tolist()), p.tolist(), q.tolist(), xi.tolist()
    ee_fields = ("p", "R", "R_BE", "r_E", "J_w", "dJ_w", "J_v", "dJ_v")

    # Agreement on this state (else the timings compare nothing).
    ee_f, ee_r = fd.ee_terms(Rt, pt, qt, xit), dyn.ee_kinematics(chain, p, R, q, xi)
    agree = max([
        float(np.max(np.abs(fd.mass_matrix(qt) - dyn.mass_matrix(chain, q)))),
        float(np.max(np.abs(fd.nonlinear_effects(Rt, qt, xit) - dyn.nonlinear_effects(chain, R, q, xi, G)))),
        float(np.max(np.abs(fd.gravity(Rt, qt) - dyn.gravity_vector(chain, R, q, G)))),
        float(np.max(np.abs(fd.com_body(qt) - dyn.center_of_mass(chain, q)))),
        float(np.max(np.abs(fd.tool_point_body(qt) - dyn.tool_point(chain, q)))),
    ] + [float(np.max(np.abs(ee_f[k] - getattr(ee_r, k)), initial=0.0)) for k in ee_fields])

    def numpy_step():  # what the controller's _coordinated computes per step with the reference
        kin = dyn.chain_kinematics(chain, q, xi)
        dyn.mass_matrix(chain, q, kin)
        dyn.nonlinear_effects(chain, R, q, xi, G, kin)
        dyn.ee_kinematics(chain, p, R, q, xi)
        dyn.center_of_mass(chain, q)
        dyn.tool_point(chain, q)

    def fast_step():
        fd.mass_matrix(qt)
        fd.nonlinear_effects(Rt, qt, xit)
        fd.ee_terms(Rt, pt, qt, xit)
        fd.com_body(qt)
        fd.tool_point_body(qt)

    def fast_step_ndarray():  # the same, passing the controller's numpy arrays (converted inside)
        fd.mass_matrix(q)
        fd.nonlinear_effects(R, q, xi)
        fd.ee_terms(R, p, q, xi)
        fd.com_body(q)
        fd.tool_point_body(q)

    rows = [
        ("mass_matrix", lambda: fd.mass_matrix(qt), lambda: dyn.mass_matrix(chain, q)),
        ("nonlinear_effects", lambda: fd.nonlinear_effects(Rt, qt, xit),
         lambda: dyn.nonlinear_effects(chain, R, q, xi, G)),
        ("gravity / gravity_vector", lambda: fd.gravity(Rt, qt), lambda: dyn.gravity_vector(chain, R, q, G)),
        ("com_body / center_of_mass", lambda: fd.com_body(qt), lambda: dyn.center_of_mass(chain, q)),
        ("tool_point_body / tool_point", lambda: fd.tool_point_body(qt), lambda: dyn.tool_point(chain, q)),
        ("com_and_tool_point_body", lambda: fd.com_and_tool_point_body(qt),
         lambda: (dyn.center_of_mass(chain, q), dyn.tool_point(chain, q))),
        ("ee_terms / ee_kinematics", lambda: fd.ee_terms(Rt, pt, qt, xit),
         lambda: dyn.ee_kinematics(chain, p, R, q, xi)),
        ("step: M + h + ee + com + tool", fast_step, numpy_step),
        ("step, ndarray inputs", fast_step_ndarray, None),
    ]
    print(f"  controller model terms (max |fast - numpy| {agree:.1e}):")
    width = max(len(r[0]) for r in rows)
    print(f"  {'call':<{width}}  {'fast us':>9}  {'numpy us':>9}  {'ratio':>6}")
    out = []
    for name, fast, ref in rows:
        tf = best_us(fast, repeat)
        tr = best_us(ref, repeat) if ref is not None else float("nan")
        ratio = f"{tr / tf:6.0f}" if ref is not None else f"{'':>6}"
        print(f"  {name:<{width}}  {tf:9.2f}  {tr:9.1f}  {ratio}")
        out.append((name, tf, tr))
    return out


def aligned_chain(n: int) -> Chain:
    """An n-joint arm like the default one: axes alternating x and y, links hanging along -z,
    diagonal inertias (the structural zeros the kernels fold)."""
    p = ModelParams()
    a = p.arm
    axes = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    links = []
    for i in range(n):
        links.append(Link(np.array([0.0, 0.0, -(a.d0 if i == 0 else a.l1)]), axes[i % 2], a.m1,
                          np.array([0.0, 0.0, -a.c1]), np.diag([a.I1.xx, a.I1.yy, a.I1.zz]), f"j{i + 1}"))
    return Chain(p.body.m, np.diag([p.body.I.xx, p.body.I.yy, p.body.I.zz]), tuple(links),
                 np.array([0.0, 0.0, -a.l2]), 0.0)


def aba_unit(repeat: int) -> float:
    """Microseconds of Pinocchio's ``aba`` on the default arm: the unit of the kernel tables."""
    from tests_oracle import aba_call

    return best_us(aba_call(), repeat)


def _busy_plant(chain: Chain, backend: str) -> tuple[PlantModel, list, list]:
    p = PlantParams()
    plant = PlantModel(p, chain=chain, backend=backend)
    plant.x[plant.layout.xi] = [0.2, -0.1, 0.05, 0.5, -0.3, 0.2] + [0.5] * chain.n  # moving
    u = [1.2 * chain.total_mass * p.g, 0.01, -0.01, 0.002] + [0.05] * chain.n
    return plant, u, [1.0, -0.5, 0.0]


def bench_kernels(repeat: int, unit: float) -> None:
    """The generated kernels, C next to Python, in us and aba units."""
    have_c = codegen.find_compiler() is not None
    backends = ["c", "python"] if have_c else ["python"]
    chain = arm_chain(ModelParams())
    rng = np.random.default_rng(1)
    Rt = tuple(euler_to_rot(np.array([0.3, -0.2, 1.0])).ravel().tolist())
    qt, xit, taut = rng.uniform(-1, 1, 2).tolist(), rng.normal(size=8).tolist(), rng.normal(size=8).tolist()
    rows = []
    for b in backends:
        fd = FastDynamics(chain, G, backend=b)
        rows.append((f"FastDynamics.accel [{b}]", best_us(lambda: fd.accel(Rt, qt, xit, taut), repeat)))
    for b in backends:
        plant, u, wind = _busy_plant(chain, b)
        s = plant.x + plant.thrust
        c = u + wind + [0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0]
        rows.append((f"plant sub-step kernel (4 x ABA, rotors, RK4) [{b}]", best_us(lambda: plant._step_free(s, c), repeat)))
        rows.append((f"plant outputs kernel (all 37 outputs) [{b}]", best_us(plant.output_vector, repeat)))
        rows.append((f"PlantModel.step, 1 ms [{b}]", best_us(lambda: plant.step(1e-3, u, wind), repeat)))
    print(f"\ngenerated kernels, default arm (aba unit: pinocchio.aba = {unit:.2f} us)"
          + ("" if have_c else "; no C compiler: Python kernels only"))
    width = max(len(r[0]) for r in rows)
    print(f"  {'call':<{width}}  {'us/call':>9}  {'aba units':>9}")
    for name, us in rows:
        print(f"  {name:<{width}}  {us:9.2f}  {us / unit:9.1f}")

    print("\nplant step (1 ms, one sub-step) by number of joints, arms like the default one:")
    print(f"  {'n':>2}  " + "  ".join(f"{b + ' us':>9}  {'aba':>6}" for b in backends) + "  trace+compile s")
    for n in (2, 3, 4, 6, 8):
        cells, first = [], None
        for b in backends:
            t0 = time.perf_counter()
            plant, u, wind = _busy_plant(aligned_chain(n), b)
            first = time.perf_counter() - t0 if first is None else first
            us = best_us(lambda: plant.step(1e-3, u, wind), repeat)
            cells.append(f"{us:9.2f}  {us / unit:6.1f}")
        print(f"  {n:>2}  " + "  ".join(cells) + f"  {first:15.2f}")


def _time_instantiation(fmu: str, repeat: int) -> dict:
    """In this (fresh) process: the first instance of ``fmu`` and later ones, with the aba unit."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu)
    unzip = extract(fmu)

    def instantiate(name):
        t0 = time.perf_counter()
        f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        dt = time.perf_counter() - t0
        f.terminate()
        f.freeInstance()
        return dt * 1e6

    first = instantiate("first")
    later = min(instantiate(f"i{k}") for k in range(10))
    return {"first_us": first, "later_us": later, "aba_us": aba_unit(repeat)}


def bench_instantiation(repeat: int) -> None:
    from uavarm.build.build import build_one

    with tempfile.TemporaryDirectory() as tmp:
        built = build_one("UAVARMPlant", tmp)
        print(f"\nplant FMU instantiate to end of exitInitializationMode (FMPy; kernels shipped: "
              f"{', '.join(f'{b} compiled' if c else f'{b} Python only' for b, c in built.kernels)}):")
        for run in range(3):
            out = subprocess.run([sys.executable, __file__, "--_time-instantiate", str(built.path),
                                  "--repeat", str(repeat)], capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            a = r["aba_us"]
            print(f"  fresh process {run + 1}: first instance {r['first_us'] / 1e3:7.1f} ms = "
                  f"{r['first_us'] / a:7.0f} aba units; later instances {r['later_us'] / 1e3:6.2f} ms = "
                  f"{r['later_us'] / a:6.0f} aba units (aba {a:.2f} us)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--joints", type=int, nargs="*", default=[6],
                    help="also time generic unaligned arms with these joint counts")
    ap.add_argument("--repeat", type=int, default=7, help="timeit repeats (best is reported)")
    ap.add_argument("--instantiate", action="store_true",
                    help="build the plant FMU and time its instantiation through FMPy")
    ap.add_argument("--_time-instantiate", dest="time_instantiate", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.time_instantiate:
        print(json.dumps(_time_instantiation(args.time_instantiate, args.repeat)))
        return
    print(f"Python {sys.version.split()[0]}, numpy {np.__version__}, pinocchio {pin.__version__}; "
          f"best of {args.repeat}; kernels: {codegen.backend_choice()}")
    bench_chain("default arm (docs/model.md)", arm_chain(ModelParams()), args.repeat)
    for n in args.joints:
        bench_chain(f"generic {n}-joint arm, unaligned axes, payload", generic_chain(n), args.repeat)
    bench_kernels(args.repeat, aba_unit(args.repeat))
    if args.instantiate:
        bench_instantiation(args.repeat)


if __name__ == "__main__":
    main()
