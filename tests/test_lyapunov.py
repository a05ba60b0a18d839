"""The paper's errors and Lyapunov functions (uavarm_core.lyapunov) against numpy written
straight from the equations (eqs. 26-43), and the promise that the code is traceable: it runs
on scalars that refuse to be used in a Python ``if``."""
from __future__ import annotations

import math
import operator

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uavarm.core import scalar
from uavarm.core.lyapunov import (
    attitude_error,
    paper_errors,
    paper_lyapunov,
    rotation_euler,
    thrust_attitude_reference,
    wrap_angle,
)


def _wrap_np(a):
    """(-pi, pi] by a different route than the module's: floor-based."""
    a = np.asarray(a, float)
    return a - 2 * np.pi * np.ceil((a - np.pi) / (2 * np.pi))


def _numpy_lyapunov(R, p_E, Th_E, v_E, dTh_E, p_D, Th_D, v_D, dTh_D, Th, Th_r, lp, la):
    W = np.zeros((6, 6))
    W[:3, :3] = R.T
    W[3:, 3:] = np.eye(3)
    dx = np.concatenate([p_E - p_D, _wrap_np(Th_E - Th_D)])
    ddx = np.concatenate([v_E - v_D, dTh_E - dTh_D])
    e_p = W @ dx                                      # eq. 26
    e_v = W @ ddx                                     # eq. 28
    Lam = np.diag([lp] * 3 + [la] * 3)                # eq. 34
    r_E = Lam @ e_p + e_v                             # eq. 33
    e_T = _wrap_np(Th - Th_r)                         # eq. 38
    V1, V2, V3 = 0.5 * e_p @ e_p, 0.5 * e_T @ e_T, 0.5 * r_E @ r_E
    return e_p, e_v, r_E, (V1, V2, V3, V1 + V2 + V3)


def _random_case(rng):
    eul = rng.uniform([-1.2, -1.2, -3.1], [1.2, 1.2, 3.1])
    R = Rotation.from_euler("ZYX", eul[::-1]).as_matrix()
    vec = lambda s=1.0: rng.normal(size=3) * s  # noqa: E731
    return dict(R=R, p_E=vec(), Th_E=eul, v_E=vec(), dTh_E=vec(), p_D=vec(),
                Th_D=rng.uniform(-3.1, 3.1, 3), v_D=vec(), dTh_D=vec(),
                Th=rng.uniform(-3.1, 3.1, 3), Th_r=rng.uniform(-3.1, 3.1, 3),
                lp=rng.uniform(0.1, 5), la=rng.uniform(0.1, 40))


def _args(c):
    return (list(c["R"].ravel()), list(c["p_E"]), list(c["Th_E"]), list(c["v_E"]), list(c["dTh_E"]),
            list(c["p_D"]), list(c["Th_D"]), list(c["v_D"]), list(c["dTh_D"]))


@pytest.mark.parametrize("seed", range(5))
def test_errors_and_V_match_numpy_from_the_equations(seed):
    c = _random_case(np.random.default_rng(seed))
    e_p, e_v, r_E, V = _numpy_lyapunov(c["R"], c["p_E"], c["Th_E"], c["v_E"], c["dTh_E"], c["p_D"],
                                       c["Th_D"], c["v_D"], c["dTh_D"], c["Th"], c["Th_r"],
                                       c["lp"], c["la"])
    got = paper_errors(*_args(c), c["lp"], c["la"])
    np.testing.assert_allclose(got[0], e_p, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got[1], e_v, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got[2], r_E, rtol=0, atol=1e-12)
    Vs = paper_lyapunov(*_args(c), list(c["Th"]), list(c["Th_r"]), c["lp"], c["la"])
    np.testing.assert_allclose(Vs, V, rtol=1e-13, atol=1e-14)
    assert Vs[3] == Vs[0] + Vs[1] + Vs[2]


def test_position_error_is_in_EE_axes_and_actual_minus_desired():
    # EE yawed by +90 deg, 1 m ahead of the reference along world x: in EE axes that is -y.
    R = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    z3 = [0.0, 0.0, 0.0]
    e_p, e_v, r_E = paper_errors(list(R.ravel()), [1.0, 0, 0], [0, 0, math.pi / 2], [0, 0.5, 0], z3,
                                 z3, [0, 0, math.pi / 2], z3, z3, 2.0, 3.0)
    np.testing.assert_allclose(e_p, [0, -1, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(e_v, [0.5, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(r_E, [0.5, -2.0, 0, 0, 0, 0], atol=1e-15)


def test_angle_differences_are_wrapped_to_half_open_interval():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi, abs=1e-15)
    assert wrap_angle(0.5 - 4 * math.pi) == pytest.approx(0.5, abs=1e-14)
    # yaw 179 deg against a reference of -179 deg is 2 deg apart, not 358
    e = attitude_error([0.0, 0.0, math.radians(179)], [0.0, 0.0, math.radians(-179)])
    assert e[2] == pytest.approx(math.radians(-2), abs=1e-14)
    V = paper_lyapunov([1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0], [0, 0, math.radians(179)], [0] * 3,
                       [0] * 3, [0, 0, 0], [0, 0, math.radians(-179)], [0] * 3, [0] * 3,
                       [0, 0, 0], [0, 0, 0], 1.0, 1.0)
    assert V[0] == pytest.approx(0.5 * math.radians(2) ** 2, rel=1e-12)


def test_bad_lengths_are_named():
    with pytest.raises(ValueError, match="R_WE"):
        paper_errors([1, 0, 0], [0] * 3, [0] * 3, [0] * 3, [0] * 3, [0] * 3, [0] * 3, [0] * 3,
                     [0] * 3, 1.0, 1.0)
    with pytest.raises(ValueError, match="Theta_r"):
        attitude_error([0, 0, 0], [0, 0])


# ---------------------------------------------------------------------------------------------
# Traceability: a minimal tracer that carries the float value along, counts the operations and
# refuses truth-testing, as a code generator's traced scalars do.
# ---------------------------------------------------------------------------------------------

class _Cond(scalar.Traced):
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value

    def __bool__(self):
        raise TypeError("a traced condition was used in a Python if")

    def select(self, a, b):
        return _Sym(_val(a) if self.value else _val(b))


class _Sym(scalar.Traced):
    __slots__ = ("value",)
    ops = 0

    def __init__(self, value):
        self.value = float(value)
        _Sym.ops += 1

    def __bool__(self):
        raise TypeError("a traced scalar was used in a Python if")

    def call(self, fn, *args, _binary=False):
        vals = [self.value] if not _binary else [_val(a) for a in args]
        return _Sym(getattr(math, fn)(*vals))


def _val(x):
    return x.value if isinstance(x, (_Sym, _Cond)) else float(x)


def _binop(op, reflected=False):
    def f(self, other):
        a, b = (_val(other), self.value) if reflected else (self.value, _val(other))
        return _Sym(op(a, b))
    return f


for _name, _op in (("add", operator.add), ("sub", operator.sub), ("mul", operator.mul),
                   ("truediv", operator.truediv)):
    setattr(_Sym, f"__{_name}__", _binop(_op))
    setattr(_Sym, f"__r{_name}__", _binop(_op, reflected=True))
_Sym.__neg__ = lambda self: _Sym(-self.value)
for _name, _op in (("lt", operator.lt), ("le", operator.le), ("gt", operator.gt), ("ge", operator.ge)):
    setattr(_Sym, f"__{_name}__", (lambda op: lambda self, o: _Cond(op(self.value, _val(o))))(_op))


def test_runs_on_traced_scalars_with_the_float_result():
    c = _random_case(np.random.default_rng(11))
    c["Th_D"][2] = c["Th_E"][2] - 2 * math.pi + 0.1  # exercise the wrap
    floats = paper_lyapunov(*_args(c), list(c["Th"]), list(c["Th_r"]), c["lp"], c["la"])
    sym = lambda xs: [_Sym(x) for x in xs]  # noqa: E731
    _Sym.ops = 0
    traced = paper_lyapunov(*[sym(a) for a in _args(c)], sym(c["Th"]), sym(c["Th_r"]),
                            _Sym(c["lp"]), _Sym(c["la"]))
    assert _Sym.ops > 100  # it really went through the tracer
    assert [t.value for t in traced] == list(floats)  # bit for bit


@pytest.mark.parametrize("seed", range(4))
def test_thrust_attitude_reference_points_the_thrust_along_the_force(seed):
    rng = np.random.default_rng(seed)
    F = rng.normal(size=3) + np.array([0.0, 0.0, 3.0])
    psi = rng.uniform(-3, 3)
    phi, theta, psi_r = thrust_attitude_reference(*F, psi)
    assert psi_r == psi
    R = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
    np.testing.assert_allclose(R[:, 2], F / np.linalg.norm(F), atol=1e-14)
    assert thrust_attitude_reference(0.0, 0.0, 0.0, 0.7) == (0.0, 0.0, 0.7)
    # traced: the same floats, and the zero-force guard is a select, not an if
    traced = thrust_attitude_reference(*[_Sym(v) for v in F], _Sym(psi))
    assert [t.value for t in traced] == [phi, theta, psi]


def test_rotation_euler_matches_scipy():
    rng = np.random.default_rng(7)
    for _ in range(5):
        eul = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        R = Rotation.from_euler("ZYX", eul[::-1]).as_matrix()
        np.testing.assert_allclose(rotation_euler(list(R.ravel())), eul, atol=1e-12)
    with pytest.raises(ValueError, match="9 entries"):
        rotation_euler([1.0, 0.0])
