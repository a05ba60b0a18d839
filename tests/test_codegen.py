"""The kernel generator (uavarm_core.codegen): traced code against the same code on floats,
the C backend against the Python backend bit for bit, run-time constants, bundles, fallbacks.
"""
from __future__ import annotations

import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest


from uavarm.core import codegen, scalar  # noqa: E402
from uavarm.core import dynamics as dyn  # noqa: E402
from uavarm.core import fastdyn  # noqa: E402
from uavarm.core.chain import arm_chain  # noqa: E402
from uavarm.core.fastdyn import (  # noqa: E402
    ChainConstants, FastDynamics, articulated_body_accel, dynamics_kernels, ee_terms_rec)
from uavarm.core.params import ModelParams  # noqa: E402
from uavarm.core.rotation import euler_to_rot  # noqa: E402

HAVE_CC = codegen.find_compiler() is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler on this machine")
N_RANDOM = 3000


def bits(values):
    """The IEEE bit patterns (signs of zeros included) of a float sequence."""
    return np.asarray(values, dtype=np.float64).view(np.int64).tolist()


def every_function(x, k):
    """Uses every function of uavarm_core.scalar, every comparison and select."""
    a, b, c, d = x
    r = scalar.sqrt(a * a + b * b + k[0])
    s = scalar.sin(a) * scalar.cos(b) + scalar.tan(0.5 * c)
    t = scalar.asin(scalar.clamp(d, -1.0, 1.0)) - scalar.exp(-scalar.fabs(c))
    u = scalar.atan2(b, a) + scalar.remainder(c * k[1], 2.0 * math.pi)
    v = scalar.select(a < b, a / r, b / r) + scalar.select(c <= d, 1.0, -1.0)
    w = scalar.fmin(a, c) * scalar.fmax(b, d) + scalar.select(a >= c, c - a, a - c)
    z = scalar.select(d > 0.25, scalar.fmax(d, s), 0.0)  # a select whose other side is a number
    return [r, s, t, u, v, w, z, (a - b) * k[1] - (c + d) / k[0]]


def random_inputs(rng, count):
    x = rng.uniform(-3.0, 3.0, (count, 4))
    # Ties and exact zeros, where comparisons and select decide.
    x[::7, 1] = x[::7, 0]
    x[::11, 3] = x[::11, 2]
    x[::13, 0] = 0.0
    return x.tolist()


def trace_every_function(consts):
    tr = codegen.Tracer()
    x = tr.inputs("x", 4)
    k = tr.constants("k", consts)
    return tr.kernel("every", [("x", x)], every_function(x, k), [("k", k)])


# ------------------------------------------------------------------------------ tracing
def test_python_kernel_is_the_float_code():
    consts = [1e-3, 0.7]
    lib = codegen.KernelLibrary([trace_every_function(consts)], tag="test-every", backend="python")
    f = lib.bind("every", k=consts)
    for x in random_inputs(np.random.default_rng(0), N_RANDOM):
        assert f(x) == every_function(x, consts)


@needs_cc
def test_c_kernel_equals_python_kernel_bit_for_bit():
    consts = [1e-3, 0.7]
    lib = codegen.KernelLibrary([trace_every_function(consts)], tag="test-every", backend="c")
    assert lib.backend == "c"
    fc, fp = lib.bind("every", k=consts), lib.bind("every", backend="python", k=consts)
    for x in random_inputs(np.random.default_rng(1), N_RANDOM):
        assert bits(fc(x)) == bits(fp(x))


def test_emitted_c_is_plain_c_with_math_h():
    src = trace_every_function([1e-3, 0.7])
    for fn in ("sqrt(", "sin(", "cos(", "tan(", "asin(", "exp(", "fabs(", "atan2(", "remainder("):
        assert fn in src.c
    assert " ? " in src.c and "const int" in src.c  # conditions and select
    assert src.c.startswith("void every(const double *restrict x, const double *restrict k, double *restrict out)")


def test_folding_is_exact_and_shares_subexpressions():
    tr = codegen.Tracer()
    x, y = tr.inputs("x", 2)
    assert tr.mul(x, 0.0) == 0.0 and tr.mul(1.0, x) is x and tr.add(x, 0.0) is x
    assert (x * y) is (y * x)                      # commutativity, shared
    assert (x + -y) is (x - y)                     # a + (-b) = a - b
    assert (-(x - y)) is (y - x)
    assert scalar.select(x < y, x, x) is x         # both sides the same
    assert scalar.sqrt(4.0) == 2.0                 # numbers fold


def test_traced_values_refuse_branches_and_conditions_as_numbers():
    tr = codegen.Tracer()
    x, y = tr.inputs("x", 2)
    with pytest.raises(TypeError, match="select"):
        bool(x < y)
    with pytest.raises(TypeError, match="select"):
        if x:  # noqa: SIM108 - the point is the branch
            pass
    with pytest.raises(codegen.CodegenError, match="condition"):
        (x < y) + 1.0
    with pytest.raises(codegen.CodegenError, match="comparison"):
        scalar.select(x, 1.0, 2.0)
    with pytest.raises(codegen.CodegenError, match="unknown scalar function"):
        tr.call("log", x)


def test_bad_declarations_are_refused():
    tr = codegen.Tracer()
    tr.inputs("x", 2)
    with pytest.raises(codegen.CodegenError, match="declared twice"):
        tr.inputs("x", 1)
    for bad in ("t", "x1", "_x", "out", "1x"):
        with pytest.raises(codegen.CodegenError, match="argument name"):
            tr.inputs(bad, 1)
    with pytest.raises(codegen.CodegenError, match="non-finite"):
        tr.constants("k", [math.inf])
    other = codegen.Tracer()
    z = other.inputs("z", 1)
    with pytest.raises(codegen.CodegenError, match="not declared"):
        tr.kernel("f", [("z", z)], z)


# ------------------------------------------------------------------------------ constants
def test_constants_are_runtime_values_and_zeros_are_structure():
    tr = codegen.Tracer()
    x = tr.inputs("x", 2)
    k = tr.constants("k", [2.0, 0.0, 3.0])
    src = tr.kernel("lin", [("x", x)], [k[0] * x[0] + k[1] * x[1] + k[2]], [("k", k)], ret="scalar")
    assert src.folded == {"k": [1]}
    lib = codegen.KernelLibrary([src], tag="test-lin", backend="python")
    assert lib.bind("lin", k=[5.0, 0.0, -1.0])([2.0, 7.0]) == 9.0  # other values, same kernel
    with pytest.raises(codegen.StructureError, match=r"k\[1\] = 0.5 is nonzero"):
        lib.bind("lin", k=[5.0, 0.5, -1.0])
    with pytest.raises(codegen.StructureError, match="has 2 values"):
        lib.bind("lin", k=[5.0, 0.0])
    with pytest.raises(codegen.StructureError, match="not given"):
        lib.bind("lin")


def _sweep_params():
    """Parameter sets of one structure: payload, link lengths and masses changed."""
    out = []
    for m_pay, l1, m1, bm in ((0.0, 0.15, 0.15, 1.5), (0.12, 0.2, 0.2, 1.8), (0.3, 0.11, 0.09, 1.2)):
        p = ModelParams()
        p.payload.m, p.arm.l1, p.arm.c1, p.arm.m1, p.body.m = m_pay, l1, 0.5 * l1, m1, bm
        out.append(p)
    return out


def _random_state(rng, n):
    R = tuple(euler_to_rot(rng.uniform(-1.0, 1.0, 3)).ravel().tolist())
    return (R, rng.uniform(-1.5, 1.5, n).tolist(), rng.normal(size=6 + n).tolist(),
            rng.normal(size=6 + n).tolist(), rng.normal(size=3).tolist())


@pytest.mark.parametrize("backend", ["python", pytest.param("c", marks=needs_cc)])
def test_one_kernel_serves_every_parameter_value_of_a_structure(backend):
    params = _sweep_params()
    fds = [FastDynamics(arm_chain(p), p.g, backend=backend) for p in params]
    assert all(fd.library is fds[0].library for fd in fds)  # traced once
    rng = np.random.default_rng(5)
    for fd in fds:
        K = fd.constants
        # a fresh trace with these numbers as the constants
        fresh = codegen.KernelLibrary(dynamics_kernels(K, fd.g), tag="test-fresh", backend=backend)
        accel_fresh = fresh.bind("accel_tool_force", chain=K.vector(fd.g))
        for _ in range(50):
            R, q, xi, tau, F = _random_state(rng, fd.n)
            got = fd.accel(R, q, xi, tau, F)
            assert got == articulated_body_accel(K, fd.g, R, q, xi, tau, F)  # the float recursion
            assert bits(got) == bits(accel_fresh(R, q, xi, tau, F))
            M = dyn.mass_matrix(fd.chain, np.asarray(q))
            h = dyn.nonlinear_effects(fd.chain, np.reshape(R, (3, 3)), np.asarray(q), np.asarray(xi), fd.g)
            ref = np.linalg.solve(M, np.asarray(tau) - h + _tool_force_gen(fd.chain, R, q, F))
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def _tool_force_gen(chain, R, q, F):
    """``J_t^T R^T F`` with the numpy model's tool Jacobian."""
    Jt = dyn.tool_jacobian(chain, np.asarray(q))
    return Jt.T @ (np.reshape(R, (3, 3)).T @ np.asarray(F))


def test_a_nonzero_where_the_kernel_folded_a_zero_needs_a_new_trace():
    p = ModelParams()
    fd = FastDynamics(arm_chain(p), p.g, backend="python")
    K = fd.constants
    moved = ChainConstants(arm_chain(p))
    moved.offset[0] = [0.01, 0.0, -p.arm.d0]  # joint 1 off the body's z axis: a new structure
    with pytest.raises(codegen.StructureError, match="trace the kernel again"):
        fd.library.bind("accel_free", chain=moved.vector(p.g))
    assert moved.structure(p.g) != K.structure(p.g)
    assert K.structure(p.g) == ChainConstants(arm_chain(_sweep_params()[1])).structure(p.g)


def test_traced_constants_run_the_recursions_of_another_trace():
    """The API a second trace (the controller's law) uses: the chain's constants as symbols."""
    p = ModelParams()
    chain = arm_chain(p)
    K = ChainConstants(chain)
    tr = codegen.Tracer()
    Ks, gs = K.traced(tr, p.g)
    R, pos, q, xi = tr.inputs("R", 9), tr.inputs("p", 3), tr.inputs("q", 2), tr.inputs("xi", 8)
    src = tr.kernel("ee", [("R", R), ("p", pos), ("q", q), ("xi", xi)], ee_terms_rec(Ks, R, pos, q, xi),
                    [("chain", None)])
    p2 = _sweep_params()[2]
    K2 = ChainConstants(arm_chain(p2))
    f = codegen.KernelLibrary([src], tag="test-ee", backend="python").bind("ee", chain=K2.vector(p2.g))
    rng = np.random.default_rng(9)
    for _ in range(20):
        Rv, qv, xiv, _, pv = _random_state(rng, 2)
        assert f(Rv, pv, qv, xiv) == ee_terms_rec(K2, Rv, pv, qv, xiv)


# ------------------------------------------------------------------------------ C vs Python
CHAINS_C = {
    "default": lambda: arm_chain(ModelParams()),
    "3-joint": lambda: __import__("test_fastdyn").random_chain(3, seed=3, payload=0.1),
}


@needs_cc
@pytest.mark.parametrize("name", list(CHAINS_C))
def test_dynamics_kernels_c_equal_python_bit_for_bit(name):
    chain = CHAINS_C[name]()
    fc = FastDynamics(chain, 9.81, backend="c")
    fp = FastDynamics(chain, 9.81, backend="python")
    assert fc.backend == "c" and fp.backend == "python"
    rng = np.random.default_rng(11)
    for i in range(N_RANDOM if name == "default" else 500):
        R, q, xi, tau, F = _random_state(rng, chain.n)
        p = rng.normal(size=3).tolist()
        assert bits(fc.accel(R, q, xi, tau)) == bits(fp.accel(R, q, xi, tau))
        assert bits(fc.accel(R, q, xi, tau, F)) == bits(fp.accel(R, q, xi, tau, F))
        if i % 10 == 0:
            assert bits(fc._tool_all(R, p, q, xi)) == bits(fp._tool_all(R, p, q, xi))
            assert bits([fc.energy(p, R, q, xi)]) == bits([fp.energy(p, R, q, xi)])
            assert fc._mass(q) == fp._mass(q)  # packed bytes
            assert fc._nle(R, q, xi) == fp._nle(R, q, xi)
            assert fc._ee(R, p, q, xi) == fp._ee(R, p, q, xi)


# ------------------------------------------------------------------------------ backends
def test_environment_forces_python(monkeypatch):
    monkeypatch.setenv("UAVARM_KERNELS", "python")
    lib = codegen.KernelLibrary([trace_every_function([1e-3, 0.7])], tag="test-env")
    assert lib.backend == "python" and "requested" in lib.reason
    monkeypatch.setenv("UAVARM_KERNELS", "fortran")
    with pytest.raises(codegen.CodegenError, match="UAVARM_KERNELS"):
        codegen.backend_choice()


def test_without_a_compiler_the_python_kernels_run(monkeypatch, tmp_path):
    monkeypatch.setenv("UAVARM_CACHE", str(tmp_path / "cache"))  # nothing compiled there
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    src = trace_every_function([1e-3, 0.7])
    lib = codegen.KernelLibrary([src], tag="test-nocc", backend="auto")
    assert lib.backend == "python" and "no C compiler" in lib.reason
    x = [0.3, -1.2, 2.0, 0.5]
    assert lib.bind("every", k=[1e-3, 0.7])(x) == every_function(x, [1e-3, 0.7])
    with pytest.raises(codegen.CodegenError, match="no C compiler"):
        codegen.KernelLibrary([src], tag="test-nocc", backend="c")


@needs_cc
def test_compile_cache_is_reused(monkeypatch, tmp_path):
    monkeypatch.setenv("UAVARM_CACHE", str(tmp_path))
    src = trace_every_function([1e-3, 0.7])
    codegen.KernelLibrary([src], tag="test-cache", backend="c")
    (so,) = (tmp_path / "kernels").glob("test-cache-*")
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)  # a second one cannot compile
    assert codegen.KernelLibrary([src], tag="test-cache", backend="c").backend == "c"
    assert so.name.endswith(codegen.KernelLibrary([src], tag="x").c_hash + so.suffix)


@pytest.mark.parametrize("compiled", [pytest.param(True, marks=needs_cc), False])
def test_bundle_round_trip(tmp_path, monkeypatch, compiled):
    src = trace_every_function([1e-3, 0.7])
    info = codegen.write_bundle(tmp_path / "b", "every_lib", [src], compile=compiled)
    assert info["compiled"] is compiled
    monkeypatch.setenv("UAVARM_CACHE", str(tmp_path / "empty-cache"))
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)  # loading never compiles
    lib = codegen.load_bundle(tmp_path / "b", "every_lib", backend="auto")
    assert lib.backend == ("c" if compiled else "python")
    x = [0.3, -1.2, 2.0, 0.5]
    assert lib.bind("every", k=[1e-3, 0.7])(x) == every_function(x, [1e-3, 0.7])
    got = lib.sources["every"]
    assert (got.inputs, got.constants, got.folded, got.ret) == (src.inputs, src.constants, src.folded, src.ret)
    assert codegen.load_bundle(tmp_path / "b", "every_lib", backend="auto") is lib  # once per process


def test_bundle_whose_python_was_edited_is_refused(tmp_path):
    codegen.write_bundle(tmp_path, "lib", [trace_every_function([1.0, 1.0])], compile=False)
    py = tmp_path / "lib.py"
    py.write_text(py.read_text().replace("return [", "return [0.0 * "))
    lib = codegen.load_bundle(tmp_path, "lib", backend="python")
    with pytest.raises(codegen.CodegenError, match="does not match its manifest"):
        lib.bind("every", k=[1.0, 1.0])


def test_bundle_of_another_format_is_refused(tmp_path):
    codegen.write_bundle(tmp_path, "lib", [trace_every_function([1.0, 1.0])], compile=False)
    text = (tmp_path / "lib.json").read_text()
    (tmp_path / "lib.json").write_text(text.replace(f'"format": {codegen.FORMAT}', '"format": 999'))
    with pytest.raises(codegen.CodegenError, match="format 999"):
        codegen.load_bundle(tmp_path, "lib")


def test_pack_kernels_are_native_doubles():
    tr = codegen.Tracer()
    x = tr.inputs("x", 2)
    src = tr.kernel("pk", [("x", x)], [x[0] * x[1], x[0] - x[1], 1.5], ret="pack")
    for backend in ["python"] + (["c"] if HAVE_CC else []):
        f = codegen.KernelLibrary([src], tag="test-pack", backend=backend).bind("pk")
        assert struct.unpack("=3d", f([3.0, 2.0])) == (6.0, 1.0, 1.5)
