"""The state estimator: an error-state EKF on the body and a 2-state KF per joint (docs/estimator.md).

What it computes. From the sensor FMU's samples (IMU, motion capture, joint encoders; names in
:func:`sensor_signals`) the estimate of the plant's state that the controller reads, under the
plant's state names, with the diagonal of its covariance:

* body: an error-state EKF (Sola, "Quaternion kinematics for the error-state Kalman filter",
  arXiv:1711.02508, 2017; equations cited as "Sola eq. (n)"). Nominal state
  ``x = [p_W (3), v_W (3), q_WB (4, w x y z), b_g (3), b_a (3)]``, error state
  ``dx = [dp, dv, dtheta (body frame, local), db_g, db_a]`` (15), so that the truth is
  ``p + dp, v + dv, q (x) Exp(dtheta), b + db``. One IMU sample propagates the nominal state
  and the covariance over the interval to the next sample (the sample held, zero-order);
  a motion-capture sample (position of the marker frame, attitude) corrects it at its stamp;
* joints: per joint a constant-velocity Kalman filter on ``(q, dq)`` driven by white
  acceleration of density ``joint.accel_noise``, corrected by each encoder sample with the
  variance of a uniform quantization ``(2 pi / cpr)^2 / 12`` plus ``enc.sigma^2``.

Latency. The mocap sample stamped ``s`` arrives late (its latency). The estimator keeps the
history of the last :data:`HISTORY` IMU intervals as nodes ``(t, x, P, u)`` (the estimate at
``t`` and the IMU sample held from ``t`` on). A mocap sample rolls back to the node ``i`` with
``t_i <= s``, propagates it to ``s``, updates there, and propagates the later nodes again with
their own IMU samples. The updated node at ``s`` replaces node ``i`` (stamps increase: no later
sample needs the nodes before it). This is exactly the filter that had the sample at ``s``
without latency: the same kernel calls on the same numbers, hence the same bits.

How. The math is written once on scalars (:mod:`.scalar`, plain lists, no numpy, no ``if`` on
data) and traced by :mod:`.codegen` into the kernels ``est_predict``, ``est_update``,
``est_outputs``, ``joint_predict``, ``joint_update`` and the setup kernels of the native FMU.
The error-state transition ``F`` is written as its blocks with literal zeros and ones, which
the tracer folds: the traced ``F P F^T`` has only the products of nonzero blocks. The
covariance is kept as its upper triangle (row-major, 120 values), so it is symmetric by
construction; the update uses Joseph's form. :class:`Estimator` holds the history, the
rollback and the bookkeeping of the samples, and calls the kernels; the native FMU
(``fmu_src/native/estimator.c``) does the same in C with the same kernels.

What it promises: the kernels are bit for bit the scalar code run on floats (codegen's
promise); the pythonfmu and the native FMU give the same bits (a test).
"""
from __future__ import annotations

import ctypes
import dataclasses
import math
import struct
from dataclasses import dataclass, make_dataclass
from functools import lru_cache

from . import codegen, scalar
from .arm import PAPER_ARM, Arm
from .sensors import SensorParams
from .paramtools import (ParameterError, Rule, check_rules, finite_rules, group, iter_params, param,  # noqa: F401
                         vector)

__all__ = [
    "EstimatorError", "Estimator", "EstimatorParams", "HISTORY", "N_ERR", "N_NOM", "N_P",
    "estimator_params_class", "estimator_rules", "estimator_spec", "sensor_signals", "output_signals",
    "predict_rec", "mocap_update_rec", "strapdown_rec", "joint_predict_rec", "joint_update_rec",
    "shipped_kernels", "validate_estimator_params",
]

N_NOM = 16   # nominal state: p, v, q, b_g, b_a
N_ERR = 15   # error state: dp, dv, dtheta, db_g, db_a
N_P = N_ERR * (N_ERR + 1) // 2  # the covariance's upper triangle
N_U = 6      # IMU sample: gyro (3), acc (3)
N_J = 5      # one joint filter: q, dq, P_qq, P_qdq, P_dqdq
# IMU nodes the history keeps: the longest mocap latency served is HISTORY IMU periods
# (256 ms at 1 kHz). A mocap sample older than the history refuses the step.
HISTORY = 256
# A mocap quaternion whose norm is off 1 by more than this is no rotation (a host that set no
# sample yet, a lost track): the sample is skipped, with a note (the FMUs log it as a warning).
QUAT_NORM_TOL = 0.5
# Below this rotation angle [rad] Exp and Log use their series (the exact forms divide by it).
SMALL_ANGLE = 1e-6

XYZ = ("x", "y", "z")


class EstimatorError(RuntimeError):
    """A sample the estimator cannot use, or a filter that diverged; the state is unchanged."""


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------

def _vec(name, keys, defaults, unit, what):
    return vector(name, keys, defaults, unit, what, __name__)


# Densities per sqrt(Hz) have a half exponent, which FMI 2's BaseUnit cannot write (as the sensor FMU).
_PER_RT_HZ = "FMI 2 units have whole exponents, so the variable carries none"


# The sensor FMU's defaults (the lab preset): the filter's model of the sensors starts from the
# noise they make, one table of those numbers for both FMUs.
_LAB = SensorParams()


@dataclass
class GyroNoise:
    """Gyroscope noise (Kalibr / Allan variance convention), the sensor FMU's names and defaults."""

    noise_density: float = param(_LAB.imu.gyro.noise_density, "1", f"gyro white-noise density [rad/s/sqrt(Hz)] ({_PER_RT_HZ})")
    random_walk: float = param(_LAB.imu.gyro.random_walk, "1", f"gyro bias random walk [rad/s2/sqrt(Hz)] ({_PER_RT_HZ})")
    bias0: float = param(_LAB.imu.gyro.bias0, "rad/s", "std of the gyro turn-on bias (the bias estimate's initial std)")


@dataclass
class AccNoise:
    """Accelerometer noise (Kalibr / Allan variance convention), the sensor FMU's names and defaults."""

    noise_density: float = param(_LAB.imu.acc.noise_density, "1", f"accelerometer white-noise density [m/s2/sqrt(Hz)] ({_PER_RT_HZ})")
    random_walk: float = param(_LAB.imu.acc.random_walk, "1", f"accelerometer bias random walk [m/s3/sqrt(Hz)] ({_PER_RT_HZ})")
    bias0: float = param(_LAB.imu.acc.bias0, "m/s2", "std of the accelerometer turn-on bias (the bias estimate's initial std)")


@dataclass
class ImuNoise:
    """The IMU's noise model."""

    gyro: GyroNoise = group(GyroNoise)
    acc: AccNoise = group(AccNoise)


MocapOffset = _vec("MocapOffset", XYZ, (0.0, 0.0, 0.0), "m", "marker-frame origin in B")


@dataclass
class MocapNoise:
    """Motion capture: its noise and the marker frame."""

    sigma_p: float = param(_LAB.mocap.sigma_p, "m", "std of the mocap position noise")
    sigma_att: float = param(_LAB.mocap.sigma_att, "rad", "std of the mocap attitude noise (rotation vector, body frame)")
    offset: MocapOffset = group(MocapOffset)


@dataclass
class EncoderNoise:
    """Joint encoders: resolution and noise."""

    cpr: float = param(_LAB.enc.cpr, "1", "encoder counts per revolution (0 = no quantization)")
    sigma: float = param(_LAB.enc.sigma, "rad", "std of the encoder noise on top of the quantization")


@dataclass
class JointModel:
    """The joints' motion model."""

    accel_noise: float = param(3.0, "1", f"density of the white joint acceleration of the joint filters [rad/s2/sqrt(Hz)] ({_PER_RT_HZ})")


@dataclass
class InitSigma:
    """The initial standard deviations of the estimate."""

    p: float = param(0.01, "m", "initial std of the body position, per axis")
    v: float = param(0.01, "m/s", "initial std of the body velocity (world), per axis")
    att: float = param(0.01, "rad", "initial std of the body attitude, per axis")
    q: float = param(0.01, "rad", "initial std of each joint angle")
    dq: float = param(0.01, "rad/s", "initial std of each joint rate")


def estimator_params_class(arm: Arm = PAPER_ARM) -> type:
    """The estimator's parameter class for ``arm``: the noise parameters, ``g``, the joint
    model and ``init`` with the plant's own ``init.*`` (same names and defaults) plus
    ``init.sigma.*``."""
    return _params_class(arm)


@lru_cache(maxsize=None)
def _params_class(arm: Arm):
    from .params import _classes_name, model_classes

    plant_init = model_classes(arm).InitParams
    fields = [(f.name, f.type, dataclasses.field(default_factory=f.default_factory)
               if f.default_factory is not dataclasses.MISSING else
               dataclasses.field(default=f.default, metadata=f.metadata))
              for f in dataclasses.fields(plant_init)]
    fields.append(("sigma", InitSigma, group(InitSigma)))
    base = "EstimatorInit" if arm.is_paper else _classes_name(arm, "EstimatorInit")
    init_cls = make_dataclass(base, fields, namespace={
        "__doc__": "The initial estimate: the plant's init parameters (the master copies them) and the "
                   "initial standard deviations."})
    init_cls.__module__ = __name__
    globals()[base] = init_cls
    name = "EstimatorParams" if arm.is_paper else _classes_name(arm, "EstimatorParams")
    cls = make_dataclass(name, [
        ("imu", ImuNoise, group(ImuNoise)),
        ("mocap", MocapNoise, group(MocapNoise)),
        ("enc", EncoderNoise, group(EncoderNoise)),
        ("g", float, param(9.81, "m/s2", "gravity acceleration (world -z)")),
        ("joint", JointModel, group(JointModel)),
        ("init", init_cls, group(init_cls)),
    ], namespace={"__doc__": "Everything the estimator FMU exposes as parameters (docs/estimator.md)."})
    cls.__module__ = __name__
    cls.ARM = arm
    globals()[name] = cls
    return cls


EstimatorParams = estimator_params_class()

# Largest noise density or standard deviation taken: its square (a variance) stays finite.
MAX_STD = 1e100
_NON_NEGATIVE = ("imu.gyro.noise_density", "imu.gyro.random_walk", "imu.gyro.bias0",
                 "imu.acc.noise_density", "imu.acc.random_walk", "imu.acc.bias0", "enc.cpr", "enc.sigma")
_POSITIVE = ("mocap.sigma_p", "mocap.sigma_att", "g", "joint.accel_noise",
             "init.sigma.p", "init.sigma.v", "init.sigma.att", "init.sigma.q", "init.sigma.dq")


def estimator_rules(arm: Arm = PAPER_ARM) -> tuple:
    """The estimator's parameter rules (:class:`uavarm_core.paramtools.Rule`), in the order
    they are checked: every Real finite, then the signs."""
    return _rules(arm)


@lru_cache(maxsize=None)
def _rules(arm: Arm) -> tuple:
    rules = finite_rules(estimator_params_class(arm)())
    rules += [Rule((n,), lambda v: v >= 0.0, f"{n} = {{0}}: must be non-negative") for n in _NON_NEGATIVE]
    why = {"mocap.sigma_p": "the mocap update divides by its variance",
           "mocap.sigma_att": "the mocap update divides by its variance",
           "g": "gravity", "joint.accel_noise": "the joint filters' only process noise"}
    rules += [Rule((n,), lambda v: v > 0.0, f"{n} = {{0}}: must be positive"
                   + (f" ({why[n]})" if n in why else " (an initial std)")) for n in _POSITIVE]
    rules += [Rule((n,), lambda v: v <= MAX_STD, f"{n} = {{0}}: must be at most {MAX_STD:g} (its square "
                   f"enters the covariance)") for n in _NON_NEGATIVE + _POSITIVE if n not in ("enc.cpr", "g")]
    return tuple(rules)


def validate_estimator_params(p) -> None:
    """Refuse impossible estimator parameters.

    Raises
    ------
    ParameterError
        Naming the first offending parameter.
    """
    check_rules(estimator_rules(getattr(type(p), "ARM", PAPER_ARM)), p)


def _n_joints(p) -> int:
    return sum(1 for f in dataclasses.fields(p.init) if f.name.startswith("q") and f.name[1:].isdigit())


# ---------------------------------------------------------------------------------------------
# Signals and the FMU's variable table
# ---------------------------------------------------------------------------------------------

def sensor_signals(n: int) -> list:
    """``(name, unit, description)`` of the sensor FMU's outputs (the estimator's inputs), for
    ``n`` joints (docs/estimator.md, "Inputs"): :func:`uavarm_core.sensors.sensor_output_signals`,
    the one table of that interface."""
    from .sensors import sensor_output_signals

    return sensor_output_signals(n)


def output_signals(arm: Arm = PAPER_ARM) -> list:
    """``(name, unit, description)`` of the estimator's outputs: the plant's state names first
    (the controller connects unchanged), then covariance diagonal, biases, innovation."""
    return _output_signals(arm.joint_names())


def _output_signals(joints: tuple) -> list:
    from .signals import joint_signals

    n = len(joints)
    state = [(nm, u, f"estimated {d}") for nm, u, d in joint_signals(joints)["STATE_SIGNALS"]]
    cov = ([(f"cov.p.{k}", "m2", f"variance of the position estimate, {k}") for k in XYZ]
           + [(f"cov.v.{k}", "m2/s2", f"variance of the world velocity estimate, {k}") for k in XYZ]
           + [(f"cov.att.{k}", "rad2", f"variance of the attitude estimate (body rotation vector), {k}") for k in XYZ]
           + [(f"cov.bg.{k}", "rad2/s2", f"variance of the gyro bias estimate, {k}") for k in XYZ]
           + [(f"cov.ba.{k}", "m2/s4", f"variance of the accelerometer bias estimate, {k}") for k in XYZ]
           + [(f"cov.q{k}", "rad2", f"variance of the joint {k} angle estimate") for k in range(1, n + 1)]
           + [(f"cov.dq{k}", "rad2/s2", f"variance of the joint {k} rate estimate") for k in range(1, n + 1)])
    rest = ([(f"bias.gyro.{k}", "rad/s", f"estimated gyro bias, {k}") for k in XYZ]
            + [(f"bias.acc.{k}", "m/s2", f"estimated accelerometer bias, {k}") for k in XYZ]
            + [(f"innov.p.{k}", "m", f"last mocap position innovation, {k}") for k in XYZ]
            + [(f"innov.att.{k}", "rad", f"last mocap attitude innovation (body rotation vector), {k}") for k in XYZ]
            + [("nis", "1", "normalized innovation squared of the last mocap update (6 dof)"),
               ("mocap.used", "1", "mocap updates done")])
    return state + cov + rest


def output_names(n: int) -> tuple:
    """The estimator's output names for ``n`` joints, in the order of :meth:`Estimator.output_vector`
    (the names do not depend on the joints' names)."""
    return tuple(s[0] for s in _output_signals(tuple(f"q{k}" for k in range(1, n + 1))))


@lru_cache(maxsize=None)  # pure; the tables are immutable
def estimator_spec(arm: Arm = PAPER_ARM):
    """UAVARMEstimator for ``arm``: the sensor FMU's outputs in, the state estimate out.

    Outputs have no direct feedthrough (they depend on inputs held over earlier steps only);
    their initial values depend on the parameters only (the initial estimate)."""
    from .fmi_support import FmuSpec, VarSpec, _param_specs

    params = _param_specs(estimator_params_class(arm)())
    param_names = tuple(p.name for p in params)
    inputs = [VarSpec(nm, "input", "Real", u, d, start=0.0) for nm, u, d in sensor_signals(arm.n)]
    outputs = [VarSpec(nm, "output", "Real", u, d, depends_on=(), initial_depends_on=param_names)
               for nm, u, d in output_signals(arm)]
    return FmuSpec(
        model_name="UAVARMEstimator",
        description="State estimator of the flying arm: error-state EKF on IMU and motion capture "
                    "(latency compensated), Kalman filters on the joint encoders",
        default_experiment={"start_time": 0.0, "stop_time": 10.0, "step_size": 1e-3},
        variables=tuple(inputs + outputs + params),
    )


# ---------------------------------------------------------------------------------------------
# Quaternions and small matrices on scalars
# ---------------------------------------------------------------------------------------------

def quat_rot(q):
    """Row-major rotation matrix (9 scalars) of the unit quaternion ``q = (w, x, y, z)``."""
    w, x, y, z = q
    return [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]


def quat_mul(a, b):
    """Hamilton product ``a (x) b`` (Sola eq. (12))."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return [aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw]


def quat_exp(phi):
    """``Exp(phi)``: the unit quaternion of the rotation vector ``phi`` (Sola eq. (101)); the
    series of ``sin(|phi|/2)/|phi|`` below :data:`SMALL_ANGLE`."""
    n2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    n = scalar.sqrt(n2)
    big = n > SMALL_ANGLE
    s = scalar.select(big, scalar.sin(0.5 * n) / scalar.select(big, n, 1.0), 0.5 - n2 / 48.0)
    return [scalar.cos(0.5 * n), s * phi[0], s * phi[1], s * phi[2]]


def quat_log(q):
    """``Log(q)``: the rotation vector of the unit quaternion ``q`` taken with ``w >= 0`` (the
    shorter rotation; Sola eq. (105))."""
    sgn = scalar.select(q[0] < 0.0, -1.0, 1.0)
    w, x, y, z = sgn * q[0], sgn * q[1], sgn * q[2], sgn * q[3]
    n = scalar.sqrt(x * x + y * y + z * z)
    big = n > SMALL_ANGLE
    f = scalar.select(big, 2.0 * scalar.atan2(n, w) / scalar.select(big, n, 1.0), 2.0 / scalar.select(big, 1.0, w))
    return [f * x, f * y, f * z]


def _normalized(q):
    n = scalar.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    d = scalar.select(n > 0.0, n, 1.0)
    return [q[0] / d, q[1] / d, q[2] / d, q[3] / d]


def _ut_index(n: int):
    """``idx[i][j]``: the position of ``P[i][j]`` in the row-major upper triangle of an n x n."""
    idx = [[0] * n for _ in range(n)]
    k = 0
    for i in range(n):
        for j in range(i, n):
            idx[i][j] = idx[j][i] = k
            k += 1
    return idx


_IDX = _ut_index(N_ERR)


def _full(Pu, n=N_ERR, idx=None):
    idx = _IDX if idx is None else idx
    return [[Pu[idx[i][j]] for j in range(n)] for i in range(n)]


def _sandwich_upper(A, P, n):
    """The upper triangle of ``A P A^T`` (A, P as lists of rows; literal zeros fold)."""
    AP = [[_dot(A[i], [P[k][j] for k in range(n)]) for j in range(n)] for i in range(n)]
    return [_dot(AP[i], A[j]) for i in range(n) for j in range(i, n)]


def _dot(a, b):
    s = 0.0
    for x, y in zip(a, b):
        s = s + x * y
    return s


def _health(Pu, x, n=N_ERR, idx=None):
    """``[smallest diagonal of P, sum of squares of x and P]``: the divergence check reads them
    (a negative diagonal: P lost positivity; a non-finite sum: a non-finite filter)."""
    idx = _IDX if idx is None else idx
    d = Pu[idx[0][0]]
    for i in range(1, n):
        d = scalar.fmin(d, Pu[idx[i][i]])
    s = 0.0
    for e in list(x) + list(Pu):
        s = s + e * e
    return [d, s]


# ---------------------------------------------------------------------------------------------
# The body filter on scalars
# ---------------------------------------------------------------------------------------------

def strapdown_rec(x, u, dt, g):
    """The nominal state after ``dt`` [s] with the IMU sample ``u = [gyro (3), acc (3)]`` held
    (Sola eqs. (260a-f), the nominal-state kinematics with the biases removed).

    Returns
    -------
    (list of 16 scalars, R, a_B, w_B)
        The new nominal state, and at the start of the interval ``R_WB`` (row-major), the
        bias-corrected specific force and angular rate in B (what the transition needs).
    """
    p, v, q, bg, ba = x[0:3], x[3:6], x[6:10], x[10:13], x[13:16]
    w = [u[k] - bg[k] for k in range(3)]
    a = [u[3 + k] - ba[k] for k in range(3)]
    R = quat_rot(q)
    acc = [R[3 * i] * a[0] + R[3 * i + 1] * a[1] + R[3 * i + 2] * a[2] for i in range(3)]
    acc[2] = acc[2] - g
    hdt2 = 0.5 * dt * dt
    p2 = [p[k] + v[k] * dt + acc[k] * hdt2 for k in range(3)]
    v2 = [v[k] + acc[k] * dt for k in range(3)]
    q2 = _normalized(quat_mul(q, quat_exp([w[0] * dt, w[1] * dt, w[2] * dt])))
    return p2 + v2 + q2 + list(bg) + list(ba), R, a, w


def predict_rec(x, Pu, u, dt, c):
    """One IMU interval of the error-state EKF: the nominal state (:func:`strapdown_rec`) and
    ``P <- F P F^T + Q`` (Sola eqs. (269), (270) and (271)-(274) for the local attitude error).

    Parameters
    ----------
    x : 16 scalars, nominal state
    Pu : 120 scalars, upper triangle of P (row-major)
    u : 6 scalars, the IMU sample [rad/s, m/s2]
    dt : scalar, [s]
    c : 5 scalars
        ``[gyro noise density^2, acc noise density^2, gyro random walk^2, acc random walk^2, g]``.

    Returns
    -------
    list of 16 + 120 + 2 scalars
        The nominal state, P's upper triangle, then :func:`_health`.
    """
    x2, R, a, w = strapdown_rec(x, u, dt, c[4])
    n = N_ERR
    F = [[0.0] * n for _ in range(n)]
    for i in range(n):
        F[i][i] = 1.0
    # dtheta <- R{w dt}^T dtheta - db_g dt; R{w dt}^T is the rotation of Exp(-w dt).
    Rw = quat_rot(quat_exp([-w[0] * dt, -w[1] * dt, -w[2] * dt]))
    ax = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]  # [a]x
    for i in range(3):
        F[i][3 + i] = dt                                      # dp <- dp + dv dt
        for j in range(3):
            F[3 + i][6 + j] = -(_dot([R[3 * i + k] for k in range(3)], [ax[k][j] for k in range(3)])) * dt
            F[3 + i][12 + j] = -R[3 * i + j] * dt             # dv <- ... - R db_a dt
            F[6 + i][6 + j] = Rw[3 * i + j]
        F[6 + i][9 + i] = -dt
    P2 = _sandwich_upper(F, _full(Pu), n)
    q_diag = [c[1] * dt] * 3 + [c[0] * dt] * 3 + [c[2] * dt] * 3 + [c[3] * dt] * 3
    for k, qk in enumerate(q_diag):
        i = 3 + k
        P2[_IDX[i][i]] = P2[_IDX[i][i]] + qk
    return x2 + P2 + _health(P2, x2)


def _cholesky(S, m):
    """Lower Cholesky factor of the m x m ``S`` and its smallest pivot (a pivot <= 0: not
    positive definite; the factor is then garbage, the pivot says so)."""
    L = [[0.0] * m for _ in range(m)]
    low = None
    for j in range(m):
        d = S[j][j] - _dot(L[j][:j], L[j][:j])
        low = d if low is None else scalar.fmin(low, d)
        ljj = scalar.sqrt(scalar.select(d > 0.0, d, 1.0))
        L[j][j] = ljj
        for i in range(j + 1, m):
            L[i][j] = (S[i][j] - _dot(L[i][:j], L[j][:j])) / ljj
    return L, low


def _solve_chol(L, b, m):
    """``S^-1 b`` from the Cholesky factor ``L`` of S, and ``|L^-1 b|^2``."""
    z = [0.0] * m
    for i in range(m):
        z[i] = (b[i] - _dot(L[i][:i], z[:i])) / L[i][i]
    nz = _dot(z, z)
    y = [0.0] * m
    for i in reversed(range(m)):
        y[i] = (z[i] - _dot([L[k][i] for k in range(i + 1, m)], y[i + 1:])) / L[i][i]
    return y, nz


def mocap_update_rec(x, Pu, z, mc):
    """The motion-capture update (Sola sec. 6: eqs. (274)-(287)): position of the marker frame
    ``p + R r`` and attitude ``q (x) Exp(n)``, Joseph's form, injection and the reset of the
    attitude error.

    Parameters
    ----------
    x, Pu : the nominal state (16) and P's upper triangle (120) at the sample's stamp
    z : 7 scalars, ``[p_m (3), q_m (4)]``
    mc : 5 scalars, ``[sigma_p^2, sigma_att^2, r_x, r_y, r_z]`` (r: the marker offset in B)

    Returns
    -------
    list of 16 + 120 + 6 + 1 + 3 scalars
        The nominal state and P after the update, the innovation ``[y_p (3), y_theta (3)]``,
        its NIS, then the smallest Cholesky pivot of the innovation covariance S, and
        :func:`_health` of the updated P.
    """
    n, m = N_ERR, 6
    p, q = x[0:3], x[6:10]
    R = quat_rot(q)
    r = mc[2:5]
    Rr = [R[3 * i] * r[0] + R[3 * i + 1] * r[1] + R[3 * i + 2] * r[2] for i in range(3)]
    y = [z[k] - (p[k] + Rr[k]) for k in range(3)]
    qc = [q[0], -q[1], -q[2], -q[3]]
    y += quat_log(quat_mul(qc, z[3:7]))
    # H: d(p + R Exp(dth) r)/d(dth) = -R [r]x; the attitude innovation is dth to first order.
    rx = [[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]]
    H = [[0.0] * n for _ in range(m)]
    for i in range(3):
        H[i][i] = 1.0
        H[3 + i][6 + i] = 1.0
        for j in range(3):
            H[i][6 + j] = -_dot([R[3 * i + k] for k in range(3)], [rx[k][j] for k in range(3)])
    P = _full(Pu)
    PHt = [[_dot(P[i], H[k]) for k in range(m)] for i in range(n)]
    Rm = [mc[0]] * 3 + [mc[1]] * 3
    S = [[_dot(H[i], [PHt[k][j] for k in range(n)]) + (Rm[i] if i == j else 0.0) for j in range(m)]
         for i in range(m)]
    S = [[S[min(i, j)][max(i, j)] for j in range(m)] for i in range(m)]  # exactly symmetric
    L, low = _cholesky(S, m)
    K = [_solve_chol(L, PHt[i], m)[0] for i in range(n)]   # rows of P H^T S^-1
    Sy, nis = _solve_chol(L, y, m)
    dx = [_dot(K[i], y) for i in range(n)]
    # Joseph: P+ = (I - K H) P (I - K H)^T + K Rm K^T (Sola eq. (278)).
    A = [[(1.0 if i == j else 0.0) - _dot(K[i], [H[k][j] for k in range(m)]) for j in range(n)] for i in range(n)]
    P2 = _sandwich_upper(A, P, n)
    t = 0
    for i in range(n):
        for j in range(i, n):
            P2[t] = P2[t] + _dot([K[i][k] * Rm[k] for k in range(m)], K[j])
            t += 1
    # Injection (eq. (282)) and reset (eqs. (284)-(287)): G = I - [dth/2]x on the attitude block.
    dth = dx[6:9]
    x2 = ([x[k] + dx[k] for k in range(6)] + _normalized(quat_mul(q, quat_exp(dth)))
          + [x[10 + k] + dx[9 + k] for k in range(6)])
    G = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    hx = [[0.0, -0.5 * dth[2], 0.5 * dth[1]], [0.5 * dth[2], 0.0, -0.5 * dth[0]], [-0.5 * dth[1], 0.5 * dth[0], 0.0]]
    for i in range(3):
        for j in range(3):
            G[6 + i][6 + j] = G[6 + i][6 + j] - hx[i][j]
    P3 = _sandwich_upper(G, _full(P2), n)
    del Sy
    return x2 + P3 + y + [nis, low] + _health(P3, x2)


def body_outputs_rec(x, u, dt, g):
    """The body outputs at ``dt`` [s] after the node ``x`` with its IMU sample ``u`` held:
    ``[p (3), quat (4), v_B (3), omega_B (3)]`` (mean only: the output predictor)."""
    x2 = strapdown_rec(x, u, dt, g)[0]
    R = quat_rot(x2[6:10])
    vB = [R[k] * x2[3] + R[3 + k] * x2[4] + R[6 + k] * x2[5] for k in range(3)]
    return x2[0:3] + x2[6:10] + vB + [u[k] - x2[10 + k] for k in range(3)]


# ---------------------------------------------------------------------------------------------
# The joint filters on scalars
# ---------------------------------------------------------------------------------------------

def joint_predict_rec(s, dt, sj2):
    """Constant-velocity prediction of one joint over ``dt`` [s]: ``s = [q, dq, P_qq, P_qdq,
    P_dqdq]``, white acceleration of density^2 ``sj2`` (Q = sj2 [[dt^3/3, dt^2/2], [dt^2/2, dt]])."""
    q, dq, pqq, pqd, pdd = s
    return [q + dq * dt, dq,
            pqq + 2.0 * dt * pqd + dt * dt * pdd + sj2 * dt * dt * dt / 3.0,
            pqd + dt * pdd + sj2 * dt * dt / 2.0,
            pdd + sj2 * dt]


def joint_update_rec(s, z, r):
    """The encoder update of one joint (measurement ``z`` of q with variance ``r``), Joseph's
    form. Returns ``[q, dq, P_qq, P_qdq, P_dqdq, S]`` (S: the innovation variance)."""
    q, dq, pqq, pqd, pdd = s
    S = pqq + r
    k0, k1 = pqq / S, pqd / S
    y = z - q
    a = 1.0 - k0
    # A = [[1 - k0, 0], [-k1, 1]]; P+ = A P A^T + r k k^T
    nqq = a * a * pqq + r * k0 * k0
    nqd = a * (pqd - k1 * pqq) + r * k0 * k1
    ndd = k1 * k1 * pqq - 2.0 * k1 * pqd + pdd + r * k1 * k1
    return [q + k0 * y, dq + k1 * y, nqq, nqd, ndd, S]


# ---------------------------------------------------------------------------------------------
# Parameters -> constants and the initial estimate, on scalars
# ---------------------------------------------------------------------------------------------

def constants_rec(value) -> dict:
    """The kernels' constant vectors from the parameters (``value(name)``): ``noise`` (for
    :func:`predict_rec`), ``mocap`` (for :func:`mocap_update_rec`) and ``joint`` = ``[sj2, r]``."""
    gy, ac = "imu.gyro.", "imu.acc."
    sq = lambda k: value(k) * value(k)  # noqa: E731
    cpr = value("enc.cpr")
    on = cpr > 0.0
    step = 2.0 * math.pi / scalar.select(on, cpr, 1.0)
    r = scalar.select(on, step * step / 12.0, 0.0) + sq("enc.sigma")
    return {"noise": [sq(gy + "noise_density"), sq(ac + "noise_density"), sq(gy + "random_walk"),
                      sq(ac + "random_walk"), value("g")],
            "mocap": [sq("mocap.sigma_p"), sq("mocap.sigma_att"), value("mocap.offset.x"),
                      value("mocap.offset.y"), value("mocap.offset.z")],
            "joint": [sq("joint.accel_noise"), r]}


SETUP_VECTORS = ("noise", "mocap", "joint")


def initial_rec(value, n: int) -> tuple:
    """``(x (16), P (120), u (6), joints (5 n))``: the initial estimate from ``init.*``, the
    initial IMU sample assumed before the first one (the rates ``init.omega``, the specific
    force of the body at rest in that attitude), and the joint filters."""
    from .plant import _euler_quat

    q = _euler_quat(value("init.euler.phi"), value("init.euler.theta"), value("init.euler.psi"))
    R = quat_rot(q)
    vB = [value(f"init.v.{k}") for k in XYZ]
    vW = [R[3 * i] * vB[0] + R[3 * i + 1] * vB[1] + R[3 * i + 2] * vB[2] for i in range(3)]
    x = [value(f"init.p.{k}") for k in XYZ] + vW + q + [0.0] * 6
    var = ([value("init.sigma.p")] * 3 + [value("init.sigma.v")] * 3 + [value("init.sigma.att")] * 3
           + [value("imu.gyro.bias0")] * 3 + [value("imu.acc.bias0")] * 3)
    P = [0.0] * N_P
    for i in range(N_ERR):
        P[_IDX[i][i]] = var[i] * var[i]
    g = value("g")
    u = [value(f"init.omega.{k}") for k in XYZ] + [R[6] * g, R[7] * g, R[8] * g]
    sq, sdq = value("init.sigma.q"), value("init.sigma.dq")
    joints = []
    for k in range(1, n + 1):
        joints += [value(f"init.q{k}"), value(f"init.dq{k}"), sq * sq, 0.0, sdq * sdq]
    return x, P, u, joints


# ---------------------------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------------------------

def kernel_sources() -> list:
    """Trace the estimator's step kernels (the same for every arm and parameter value: the
    constants are never folded).

    * ``est_predict(x, P, u, dt; noise) -> [x, P, health]`` (:func:`predict_rec`);
    * ``est_update(x, P, z; mocap) -> [x, P, innovation, nis, pivot, health]``
      (:func:`mocap_update_rec`);
    * ``est_outputs(x, u, dt; noise) -> [p, quat, v_B, omega_B]`` (:func:`body_outputs_rec`);
    * ``joint_predict(s, dt; joint) -> s`` and ``joint_update(s, z; joint) -> [s, S]``.
    """
    out = []
    tr = codegen.Tracer()
    c = tr.constants("noise", [1.0] * 5, fold=False)
    x, P, u, dt = tr.inputs("x", N_NOM), tr.inputs("P", N_P), tr.inputs("u", N_U), tr.inputs("dt", 1)
    out.append(tr.kernel("est_predict", [("x", x), ("P", P), ("u", u), ("dt", dt)],
                         predict_rec(x, P, u, dt[0], c), [("noise", c)]))
    tr = codegen.Tracer()
    mc = tr.constants("mocap", [1.0] * 5, fold=False)
    x, P, z = tr.inputs("x", N_NOM), tr.inputs("P", N_P), tr.inputs("z", 7)
    out.append(tr.kernel("est_update", [("x", x), ("P", P), ("z", z)], mocap_update_rec(x, P, z, mc),
                         [("mocap", mc)]))
    tr = codegen.Tracer()
    c = tr.constants("noise", [1.0] * 5, fold=False)
    x, u, dt = tr.inputs("x", N_NOM), tr.inputs("u", N_U), tr.inputs("dt", 1)
    out.append(tr.kernel("est_outputs", [("x", x), ("u", u), ("dt", dt)], body_outputs_rec(x, u, dt[0], c[4]),
                         [("noise", c)]))
    tr = codegen.Tracer()
    jc = tr.constants("joint", [1.0] * 2, fold=False)
    s, dt = tr.inputs("s", N_J), tr.inputs("dt", 1)
    out.append(tr.kernel("joint_predict", [("s", s), ("dt", dt)], joint_predict_rec(s, dt[0], jc[0]),
                         [("joint", jc)]))
    tr = codegen.Tracer()
    jc = tr.constants("joint", [1.0] * 2, fold=False)
    s, z = tr.inputs("s", N_J), tr.inputs("z", 1)
    out.append(tr.kernel("joint_update", [("s", s), ("z", z)], joint_update_rec(s, z[0], jc[1]),
                         [("joint", jc)]))
    return out


def estimator_params(arm: Arm = PAPER_ARM) -> tuple:
    """The estimator FMU's parameters in value-reference order (the setup kernels' ``p``)."""
    return tuple(i.name for i in iter_params(estimator_params_class(arm)()))


def setup_sources(arm: Arm = PAPER_ARM) -> tuple:
    """The native FMU's parameter kernels: ``est_setup(p) -> [noise (5), mocap (5), joint (2)]``
    and ``est_initial(p) -> [x (16), P (120), u (6), joints (5 n)]`` over the parameter vector
    in value-reference order (:func:`estimator_params`), traced from :func:`constants_rec` and
    :func:`initial_rec`."""
    names = estimator_params(arm)
    tr = codegen.Tracer()
    p = tr.inputs("p", len(names))
    value = dict(zip(names, p)).__getitem__
    k = constants_rec(value)
    setup = tr.kernel("est_setup", [("p", p)], [e for v in SETUP_VECTORS for e in k[v]])
    tr = codegen.Tracer()
    p = tr.inputs("p", len(names))
    value = dict(zip(names, p)).__getitem__
    x, P, u, j = initial_rec(value, arm.n)
    initial = tr.kernel("est_initial", [("p", p)], x + P + u + j)
    return setup, initial


def shipped_kernels(arm: Arm = PAPER_ARM) -> dict:
    """The kernel libraries the estimator FMU ships (``uavarm.build``): ``{"estimator": sources}``."""
    return {"estimator": kernel_sources()}


_LIBRARIES: dict = {}


def estimator_library(backend: str | None = None) -> codegen.KernelLibrary:
    """The estimator's kernel library (traced once per process and backend)."""
    want = backend or codegen.backend_choice()
    lib = _LIBRARIES.get(want)
    if lib is None:
        lib = _LIBRARIES[want] = codegen.KernelLibrary(kernel_sources(), tag="estimator", backend=want)
    return lib


# ---------------------------------------------------------------------------------------------
# The estimator
# ---------------------------------------------------------------------------------------------

# The input names feed reads, built once (not formatted at every step).
_IMU_U = tuple(f"imu.{a}.{k}" for a in ("gyro", "acc") for k in XYZ)
_MOCAP_Z = tuple(f"mocap.p.{k}" for k in XYZ) + tuple(f"mocap.quat.{k}" for k in ("w", "x", "y", "z"))
# P's diagonal in the upper triangle.
_DIAG = tuple(_IDX[i][i] for i in range(N_ERR))


def _diverged(low, sumsq, t, where):
    """The message of a health check that failed (:func:`_health`: ``low`` the smallest
    diagonal of P, ``sumsq`` the sum of squares of the state and P)."""
    if not (sumsq < math.inf and low == low):
        return f"the body filter diverged in the {where} to t = {t:.10g} s (non-finite state or covariance)"
    return (f"the body filter diverged in the {where} to t = {t:.10g} s (its covariance lost "
            f"positivity: a diagonal entry {low!r})")


class _ChainedPredict:
    """``est_predict`` on the C backend, fed its own last output without converting it again.

    The history's propagations are chained: each starts from the state the previous call
    produced (the newest node at each IMU sample, the later nodes in a rollback). The bound
    kernel of :meth:`codegen.KernelLibrary.bind` packs its 136 inputs from lists at every call;
    this one keeps its outputs in two ctypes buffers used in turn and, when ``x`` and ``P`` are
    the very lists it returned last, hands the kernel that buffer instead (its bits are those
    of the lists: the lists were read from it, and the estimator never changes a node's lists in
    place). Otherwise it packs them as the bound kernel does. The same kernel on the same
    doubles: the same bits.

    Called as the bound kernel, ``f(x, P, u, dt) -> [x (16), P (120), health (2)]``.
    """

    def __init__(self, lib: codegen.KernelLibrary, noise):
        self._fn = fn = getattr(lib._cdll, "est_predict")  # the library's object (backend "c")
        fn.restype, fn.argtypes = None, None  # arrays pass as pointers, as in codegen's binding
        n_out = N_NOM + N_P + 2
        self._out = [(ctypes.c_double * n_out)(), (ctypes.c_double * n_out)()]
        # x and P of each output buffer, as views that pass as pointers into it.
        self._views = [((ctypes.c_double * N_NOM).from_buffer(b), (ctypes.c_double * N_P).from_buffer(b, 8 * N_NOM))
                       for b in self._out]
        self._read = [memoryview(b).cast("B").cast("d").tolist for b in self._out]
        self._x, self._P = (ctypes.c_double * N_NOM)(), (ctypes.c_double * N_P)()
        self._u, self._dt = (ctypes.c_double * N_U)(), (ctypes.c_double * 1)()
        self._noise = (ctypes.c_double * len(noise))(*noise)
        self._pack_x = struct.Struct(f"={N_NOM}d").pack_into
        self._pack_P = struct.Struct(f"={N_P}d").pack_into
        self._pack_u = struct.Struct(f"={N_U}d").pack_into
        self._cur = 0                    # the buffer holding the last output
        self._last = (None, None)        # the lists of x and P that output was read into

    def __call__(self, x, P, u, dt):
        cur = self._cur
        lx, lP = self._last
        if x is lx and P is lP:
            bx, bP = self._views[cur]
        else:
            bx, bP = self._x, self._P
            self._pack_x(bx, 0, *x)
            self._pack_P(bP, 0, *P)
        self._pack_u(self._u, 0, *u)
        self._dt[0] = dt[0]
        nxt = 1 - cur
        self._fn(bx, bP, self._u, self._dt, self._noise, self._out[nxt])
        r = self._read[nxt]()
        self._cur = nxt
        self._last = (None, None)
        return r

    def split(self, r):
        """``(x, P)`` of the result ``r`` of the last call, remembered as that output's lists."""
        x, P = r[:N_NOM], r[N_NOM:N_NOM + N_P]
        self._last = (x, P)
        return x, P


def _value_of(params):
    from .paramtools import get_param

    return lambda name: float(get_param(params, name))


class Estimator:
    """The estimator as a sample-driven object (:meth:`feed`, :meth:`output_vector`).

    Parameters
    ----------
    params : EstimatorParams (of the arm)
        Validated here (``ParameterError``).
    kernels : uavarm_core.codegen.KernelLibrary, optional
        The estimator kernels (an FMU's shipped ones); by default traced in this process.
    backend : {"auto", "c", "python"}, optional

    The estimate lives in the history ``nodes``: a list of ``(t, x, P, u)`` (time [s], nominal
    state, P's upper triangle, the IMU sample held from ``t`` on), the last one the newest.
    """

    def __init__(self, params, kernels=None, backend: str | None = None):
        validate_estimator_params(params)
        self.params = params
        self.n = _n_joints(params)
        value = _value_of(params)
        self.consts = constants_rec(value)
        lib = kernels if kernels is not None else estimator_library(backend)
        self.kernels = lib
        k = self.consts
        self._chain = _ChainedPredict(lib, k["noise"]) if lib.backend == "c" else None
        self._predict = self._chain or lib.bind("est_predict", noise=k["noise"])
        self._update = lib.bind("est_update", mocap=k["mocap"])
        self._outputs = lib.bind("est_outputs", noise=k["noise"])
        # The joint filters run their scalar code: about 20 operations each, a third of a bound
        # kernel's call (the kernels, the native FMU's, are that code traced: the same bits).
        self._sj2, self._r = k["joint"]
        self.output_names = output_names(self.n)
        self._enc_z = tuple(f"enc.q{k}" for k in range(1, self.n + 1))
        self.reset(0.0)

    # ------------------------------------------------------------------ state
    def reset(self, t0: float) -> None:
        """The initial estimate at ``t0`` [s] (``init.*``), no sample seen."""
        x, P, u, j = initial_rec(_value_of(self.params), self.n)
        self.nodes = [(float(t0), x, P, u)]
        self.joints = [j[N_J * i:N_J * (i + 1)] for i in range(self.n)]
        self.t_joint = float(t0)
        self.counts = [0.0, 0.0, 0.0]  # imu, mocap, enc samples consumed
        self.used = 0
        self.innov = [0.0] * 6
        self.nis = 0.0
        self.notes = []  # what the last feed skipped

    def get_state(self) -> dict:
        """Everything needed to repeat the future bit for bit (JSON types)."""
        return {"nodes": [[t, list(x), list(P), list(u)] for t, x, P, u in self.nodes],
                "joints": [list(s) for s in self.joints], "t_joint": self.t_joint,
                "counts": list(self.counts), "used": self.used, "innov": list(self.innov), "nis": self.nis}

    def set_state(self, state: dict) -> None:
        nodes = [(float(t), [float(v) for v in x], [float(v) for v in P], [float(v) for v in u])
                 for t, x, P, u in state["nodes"]]
        joints = [[float(v) for v in s] for s in state["joints"]]
        if (not nodes or len(nodes) > HISTORY or any(len(x) != N_NOM or len(P) != N_P or len(u) != N_U
                                                     for _, x, P, u in nodes)
                or len(joints) != self.n or any(len(s) != N_J for s in joints)):
            raise EstimatorError("the state does not fit this estimator (history or joints of another size)")
        self.nodes, self.joints = nodes, joints
        self.t_joint = float(state["t_joint"])
        self.counts = [float(c) for c in state["counts"]]
        self.used = int(state["used"])
        self.innov = [float(v) for v in state["innov"]]
        self.nis = float(state["nis"])

    # ------------------------------------------------------------------ samples
    def _propagate(self, node, t: float):
        """The node ``node`` propagated with its IMU sample to ``t`` (> node's time)."""
        t0, x, P, u = node
        r = self._predict(x, P, u, [t - t0])
        h = N_NOM + N_P
        if not (r[h] >= 0.0 and r[h + 1] < math.inf):
            raise EstimatorError(_diverged(r[h], r[h + 1], t, "propagation"))
        if self._chain is not None:
            return self._chain.split(r)
        return r[:N_NOM], r[N_NOM:h]

    def imu(self, stamp: float, u, nodes: list) -> None:
        """An IMU sample ``u = [gyro (3), acc (3)]`` stamped ``stamp``, applied to ``nodes``."""
        t, x, P, _ = nodes[-1]
        if stamp < t:
            raise EstimatorError(f"IMU sample stamped {stamp:.10g} s is older than the estimate ({t:.10g} s)")
        if stamp == t:  # the first sample at t0 (or a sample at a mocap node's time): it takes over
            nodes[-1] = (t, x, P, list(u))
            return
        x2, P2 = self._propagate(nodes[-1], stamp)
        nodes.append((stamp, x2, P2, list(u)))
        if len(nodes) > HISTORY:
            del nodes[0]

    def mocap(self, stamp: float, z, nodes: list) -> tuple:
        """A mocap sample ``z = [p (3), quat (4)]`` stamped ``stamp``: roll back, update,
        propagate again (in ``nodes``). Returns ``(innovation, nis)``."""
        i = len(nodes) - 1
        while i >= 0 and nodes[i][0] > stamp:
            i -= 1
        if i < 0:
            raise EstimatorError(
                f"mocap sample stamped {stamp:.10g} s is older than the estimator's IMU history, which starts "
                f"at {nodes[0][0]:.10g} s (it keeps the last {HISTORY} IMU samples and nothing before the "
                f"last mocap sample used: a mocap latency beyond {HISTORY} IMU periods cannot be compensated)")
        t_i, x, P, u = nodes[i]
        if stamp > t_i:
            x, P = self._propagate(nodes[i], stamp)
        r = self._update(x, P, list(z))
        k = N_NOM + N_P
        innov, nis, low = r[k:k + 6], r[k + 6], r[k + 7]
        if not (low > 0.0):
            raise EstimatorError(f"the mocap update at t = {stamp:.10g} s has an innovation covariance that "
                                 f"is not positive definite (Cholesky pivot {low!r}): the body filter diverged")
        if not (r[k + 8] >= 0.0 and r[k + 9] < math.inf):
            raise EstimatorError(_diverged(r[k + 8], r[k + 9], stamp, "mocap update"))
        tail = [(stamp, r[:N_NOM], r[N_NOM:k], u)]
        for node in nodes[i + 1:]:
            x2, P2 = self._propagate(tail[-1], node[0])
            tail.append((node[0], x2, P2, node[3]))
        nodes[:] = tail
        return innov, nis

    def encoders(self, stamp: float, z, joints: list) -> None:
        """An encoder sample ``z`` (n angles) stamped ``stamp``, applied to ``joints``."""
        dt = stamp - self.t_joint
        if dt < 0.0:
            raise EstimatorError(f"encoder sample stamped {stamp:.10g} s is older than the joint estimate "
                                 f"({self.t_joint:.10g} s)")
        sj2, var = self._sj2, self._r
        for i in range(self.n):
            r = joint_update_rec(joint_predict_rec(joints[i], dt, sj2), z[i], var)
            if not (r[5] > 0.0 and math.isfinite(sum(r))):
                raise EstimatorError(f"the filter of joint {i + 1} diverged at t = {stamp:.10g} s")
            joints[i] = r[:N_J]

    def feed(self, values, t_out: float | None = None):
        """Use the new samples among the sensor outputs ``values`` (``{name: float}``, the
        names of :func:`sensor_signals`): a sample is new when its count increased. The IMU
        sample first, then the encoders, then mocap. All or nothing: on
        :class:`EstimatorError` the estimator is unchanged. A mocap sample whose quaternion is no
        rotation (norm off 1 by more than :data:`QUAT_NORM_TOL`) is skipped, as a lost sample;
        :attr:`notes` then says so.

        With ``t_out`` [s], returns :meth:`output_vector` at ``t_out`` of the new estimate,
        checked finite before anything is committed.
        """
        get = values.__getitem__
        total = sum(values.values())
        if total - total != 0.0:  # a NaN or an infinity among them (or finite values that overflow)
            bad = next((k for k, v in values.items() if not math.isfinite(v)), None)
            if bad is not None:
                raise EstimatorError(f"input {bad} = {values[bad]!r}: inputs must be finite")
        nodes, joints, t_joint = self.nodes, self.joints, self.t_joint
        counts = list(self.counts)
        if get("imu.count") > counts[0]:
            nodes = list(nodes)
            self.imu(get("imu.stamp"), list(map(get, _IMU_U)), nodes)
            counts[0] = get("imu.count")
        if get("enc.count") > counts[2]:
            joints = [list(s) for s in joints]
            self.encoders(get("enc.stamp"), list(map(get, self._enc_z)), joints)
            t_joint = get("enc.stamp")
            counts[2] = get("enc.count")
        innov, nis, used = self.innov, self.nis, self.used
        notes = []
        if get("mocap.count") > counts[1]:
            z = list(map(get, _MOCAP_Z))
            norm = math.sqrt(z[3] * z[3] + z[4] * z[4] + z[5] * z[5] + z[6] * z[6])
            if abs(norm - 1.0) <= QUAT_NORM_TOL:
                nodes = list(nodes) if nodes is self.nodes else nodes
                innov, nis = self.mocap(get("mocap.stamp"), z, nodes)
                used += 1
            else:
                notes.append(f"mocap sample stamped {get('mocap.stamp'):.10g} s skipped: its quaternion "
                             f"({z[3]!r}, {z[4]!r}, {z[5]!r}, {z[6]!r}) is no rotation (norm {norm!r})")
            counts[1] = get("mocap.count")
        y = None
        if t_out is not None:
            y = self._output_from(nodes, joints, t_joint, innov, nis, used, t_out)
            if not math.isfinite(sum(y)):
                k = next(i for i, v in enumerate(y) if not math.isfinite(v))
                raise EstimatorError(f"the estimate diverged: output {self.output_names[k]} = {y[k]!r} "
                                     f"at t = {t_out:.10g} s")
        self.nodes, self.joints, self.t_joint = nodes, joints, t_joint
        self.innov, self.nis, self.used, self.counts = innov, nis, used, counts
        self.notes = notes
        return y

    # ------------------------------------------------------------------ outputs
    def output_vector(self, t: float) -> list:
        """The outputs at ``t`` [s] (:func:`output_names` order): the newest node propagated to
        ``t`` with its IMU sample (mean), the joints predicted to ``t``; the covariance of the
        body is the newest node's (at most one IMU period old)."""
        return self._output_from(self.nodes, self.joints, self.t_joint, self.innov, self.nis, self.used, t)

    def _output_from(self, nodes, joints, t_joint, innov, nis, used, t):
        tn, x, P, u = nodes[-1]
        body = self._outputs(x, u, [t - tn])
        dt, sj2 = t - t_joint, self._sj2
        js = [joint_predict_rec(s, dt, sj2) for s in joints]
        body += [s[0] for s in js]
        body += [s[1] for s in js]
        body += map(P.__getitem__, _DIAG)
        body += [s[2] for s in js]
        body += [s[4] for s in js]
        body += x[10:16]
        body += innov
        body += (nis, float(used))
        return body

    def outputs(self, t: float) -> dict:
        return dict(zip(self.output_names, self.output_vector(t)))

    @property
    def estimate(self):
        """``(t, x, P)`` of the newest node."""
        t, x, P, _ = self.nodes[-1]
        return t, x, P


def full_covariance(Pu) -> list:
    """P (15 x 15, lists of rows) from its upper triangle."""
    return _full(list(Pu))
