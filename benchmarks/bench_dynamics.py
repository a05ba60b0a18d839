"""Microseconds per call of the forward dynamics, the plant's per-step outputs and the
controller's model terms.

Compares :class:`uavarm_core.fastdyn.FastDynamics` (plain floats, compiled ABA) with the numpy
reference :mod:`uavarm_core.dynamics` and with Pinocchio's ``aba`` (C++) on the same state, and
each of the controller's model terms (mass matrix, non-linear effects, gravity, CoM, tool
point, EE terms) with the numpy function it replaces. Prints tables; asserts nothing (speed is
measured, never asserted). On a loaded machine every figure grows; compare within a table.

    /tmp/venv/bin/python benchmarks/bench_dynamics.py [--joints N ...] [--repeat R]
"""
from __future__ import annotations

import argparse
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fmu_src"))

import pinocchio as pin  # noqa: E402

from uavarm_core import dynamics as dyn  # noqa: E402
from uavarm_core.chain import Chain, Link, arm_chain  # noqa: E402
from uavarm_core.fastdyn import FastDynamics  # noqa: E402
from uavarm_core.params import ModelParams  # noqa: E402
from uavarm_core.rotation import euler_to_rot  # noqa: E402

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


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--joints", type=int, nargs="*", default=[6],
                    help="also time generic unaligned arms with these joint counts")
    ap.add_argument("--repeat", type=int, default=7, help="timeit repeats (best is reported)")
    args = ap.parse_args(argv)
    print(f"Python {sys.version.split()[0]}, numpy {np.__version__}, pinocchio {pin.__version__}; "
          f"best of {args.repeat}")
    bench_chain("default arm (docs/model.md)", arm_chain(ModelParams()), args.repeat)
    for n in args.joints:
        bench_chain(f"generic {n}-joint arm, unaligned axes, payload", generic_chain(n), args.repeat)


if __name__ == "__main__":
    main()
