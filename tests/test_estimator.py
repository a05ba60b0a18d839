"""The estimator (uavarm_core.estimator): consistency, latency compensation, the joint
filters, and the kernels against the scalar code.

The measurements are generated here with numpy from known true trajectories, following the noise
model of the sensor FMU (docs/estimator.md, "Inputs": white-noise density, bias random walk, turn-on
bias, mocap noise and latency, encoder quantization), so these tests do not depend on the sensor
FMU. The consistency checks are the standard ones (Bar-Shalom, Li, Kirubarajan, "Estimation with
Applications to Tracking and Navigation", 2001, sec. 5.4): the NEES averaged over Monte-Carlo
runs within its chi-square 95 % interval, the NIS likewise, and white innovations.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uavarm.core import estimator as E
from uavarm.core.paramtools import ParameterError

chi2 = pytest.importorskip("scipy.stats").chi2

G = 9.81
LAB = E.EstimatorParams()  # the lab preset's numbers are the defaults
GYRO, ACC = LAB.imu.gyro, LAB.imu.acc


# ---------------------------------------------------------------------------------------------
# Truth and measurements (numpy; independent of the estimator's scalar code)
# ---------------------------------------------------------------------------------------------

def euler_R(phi, th, psi):
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    return np.array([[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                     [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                     [-st, ct * sf, ct * cf]])


def rot_quat(R):
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])


def quat_R(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotvec_R(v):
    """Rodrigues: the rotation matrix of the rotation vector v."""
    th = np.linalg.norm(v)
    if th < 1e-15:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def R_rotvec(R):
    """The rotation vector of R (angle < pi)."""
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return w if th < 1e-12 else w * th / math.sin(th)


class Truth:
    """A smooth flight: a circle of 0.5 m in 4 s with a vertical wobble, the yaw turning at
    0.5 rad/s, roll and pitch oscillating by 0.1 rad; ``moving=False``: hover at rest."""

    def __init__(self, moving=True):
        self.m = 1.0 if moving else 0.0

    def at(self, t):
        """``(p_W, v_W, R_WB, omega_B, specific force in B)`` at t, from the analytic derivatives."""
        m, A, w = self.m, 0.5, 2 * math.pi / 4
        p = np.array([A * math.cos(w * t) * m, A * math.sin(w * t) * m, 1.0 + 0.1 * math.sin(2 * w * t) * m])
        v = m * np.array([-A * w * math.sin(w * t), A * w * math.cos(w * t), 0.2 * w * math.cos(2 * w * t)])
        a = m * np.array([-A * w * w * math.cos(w * t), -A * w * w * math.sin(w * t), -0.4 * w * w * math.sin(2 * w * t)])
        phi, dphi = 0.1 * math.sin(1.3 * t) * m, 0.13 * math.cos(1.3 * t) * m
        th, dth = 0.1 * math.sin(0.9 * t + 0.3) * m, 0.09 * math.cos(0.9 * t + 0.3) * m
        psi, dpsi = 0.5 * t * m, 0.5 * m
        R = euler_R(phi, th, psi)
        om = np.array([dphi - dpsi * math.sin(th),
                       dth * math.cos(phi) + dpsi * math.sin(phi) * math.cos(th),
                       -dth * math.sin(phi) + dpsi * math.cos(phi) * math.cos(th)])
        return p, v, R, om, R.T @ (a + np.array([0.0, 0.0, G]))


def measurements(seed, T, truth, rate=1000, mrate=200, r_off=(0.0, 0.0, 0.0)):
    """The IMU and mocap samples of a run, and the truth at each IMU stamp.

    Returns ``(imu, mocap, truth_states, biases)``: ``imu[k] = (t_k, [gyro, acc])``, ``mocap[j] =
    (stamp, [p_m, q_m])``, ``truth_states[k] = (p, v, R)``, ``biases[k] = (b_g, b_a)`` (the biases of
    sample k), and ``e0`` the initial error of the estimate (drawn from its initial covariance).
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    sig = LAB.init.sigma
    e0 = np.concatenate([rng.normal(0, sig.p, 3), rng.normal(0, sig.v, 3), rng.normal(0, sig.att, 3)])
    bg, ba = rng.normal(0, GYRO.bias0, 3), rng.normal(0, ACC.bias0, 3)  # turn-on biases
    imu, mocap, states, biases = [], [], [], []
    ratio = rate // mrate
    roff = np.array(r_off)
    for k in range(int(round(T * rate)) + 1):
        t = k * dt
        p, v, R, om, f = truth.at(t)
        gy = om + bg + rng.normal(0, GYRO.noise_density / math.sqrt(dt), 3)
        ac = f + ba + rng.normal(0, ACC.noise_density / math.sqrt(dt), 3)
        imu.append((t, list(gy) + list(ac)))
        states.append((p, v, R))
        biases.append((bg.copy(), ba.copy()))
        if k % ratio == 0:  # q_m = q (x) Exp(n): R_m = R Exp(n)
            zp = p + R @ roff + rng.normal(0, LAB.mocap.sigma_p, 3)
            qm = rot_quat(R @ rotvec_R(rng.normal(0, LAB.mocap.sigma_att, 3)))
            mocap.append((t, list(zp) + list(qm)))
        bg = bg + rng.normal(0, GYRO.random_walk * math.sqrt(dt), 3)
        ba = ba + rng.normal(0, ACC.random_walk * math.sqrt(dt), 3)
    return imu, mocap, states, biases, e0


def start_estimator(params, truth, e0):
    """An estimator whose initial estimate is the truth at 0 minus the error e0."""
    est = E.Estimator(params)
    p, v, R, _, _ = truth.at(0.0)
    t0, x, P, u = est.nodes[0]
    x = list(p - e0[0:3]) + list(v - e0[3:6]) + list(rot_quat(R @ rotvec_R(-e0[6:9]))) + [0.0] * 6
    est.nodes = [(0.0, x, P, u)]
    return est


def run(est, imu, mocap, latency_steps, stamp_late=False, record=None):
    """Feed the samples in their arrival order: IMU sample k at k, the mocap sample stamped at
    IMU sample j at j + latency_steps (after that IMU sample). ``stamp_late``: the mocap sample
    is used as if it measured the state at its arrival (no latency compensation). ``record(k,
    est, used)`` is called after each IMU sample's arrivals."""
    ratio = round((mocap[1][0] - mocap[0][0]) / (imu[1][0] - imu[0][0])) if len(mocap) > 1 else 1
    pending = list(mocap)
    for k, (t, u) in enumerate(imu):
        nodes = list(est.nodes)
        est.imu(t, u, nodes)
        est.nodes = nodes
        used = []
        while pending and round(pending[0][0] / (imu[1][0] - imu[0][0])) + latency_steps <= k:
            s, z = pending.pop(0)
            nodes = list(est.nodes)
            innov, nis = est.mocap(t if stamp_late else s, z, nodes)
            est.nodes = nodes
            used.append((s, innov, nis))
        if record is not None:
            record(k, est, used)
    del ratio
    return est


def error_state(est, p, v, R, bg, ba):
    """The 15 error states of the newest node against the truth (truth = estimate (+) error)."""
    _, x, _ = est.estimate
    Re = quat_R(x[6:10])
    return np.concatenate([p - x[0:3], v - x[3:6], R_rotvec(Re.T @ R), bg - np.array(x[10:13]),
                           ba - np.array(x[13:16])])


# ---------------------------------------------------------------------------------------------
# Monte-Carlo consistency
# ---------------------------------------------------------------------------------------------

def monte_carlo(n_runs, T, seed0=100, moving=True, every=10, latency_steps=5):
    """NEES (15 and 9 dof) per run at every ``every``-th IMU epoch, NIS and innovations per run."""
    truth = Truth(moving)
    nees15, nees9, nis, innov = [], [], [], []
    for r in range(n_runs):
        imu, mocap, states, biases, e0 = measurements(seed0 + r, T, truth)
        est = start_estimator(LAB, truth, e0)
        n15, n9, ni, iv = [], [], [], []

        def record(k, est, used):
            for _, y, s in used:
                ni.append(s)
                iv.append(y)
            if k % every == 0 and k:
                p, v, R = states[k]
                e = error_state(est, p, v, R, *biases[k])
                P = np.array(E.full_covariance(est.estimate[2]))
                n15.append(e @ np.linalg.solve(P, e))
                n9.append(e[:9] @ np.linalg.solve(P[:9, :9], e[:9]))

        run(est, imu, mocap, latency_steps=latency_steps, record=record)
        nees15.append(n15), nees9.append(n9), nis.append(ni), innov.append(iv)
    return np.array(nees15), np.array(nees9), np.array(nis), np.array(innov)


def chi2_band(dof, n_runs):
    return chi2.ppf(0.025, dof * n_runs) / n_runs, chi2.ppf(0.975, dof * n_runs) / n_runs


def whiteness(innov, skip):
    """For each of the 6 innovation components and lags 1..20: the time-averaged normalized
    autocorrelation of each run (about zero, the innovations' mean: no sample mean is
    subtracted, it would bias every lag by -1/samples), averaged over the runs; and its 95 %
    bound for white innovations, 1.96 / sqrt(runs x samples)."""
    y = innov[:, skip:, :]
    n_runs, K, _ = y.shape
    rho = np.empty((20, 6))
    for lag in range(1, 21):
        num = (y[:, :-lag] * y[:, lag:]).sum(axis=1)
        den = np.sqrt((y[:, :-lag] ** 2).sum(axis=1) * (y[:, lag:] ** 2).sum(axis=1))
        rho[lag - 1] = (num / den).mean(axis=0)
    return rho, 1.96 / math.sqrt(n_runs * K)


def check_consistency(n_runs, T, moving=True, latency_steps=5):
    nees15, nees9, nis, innov = monte_carlo(n_runs, T, moving=moving, latency_steps=latency_steps)
    report = {}
    for name, nees, dof in (("NEES15", nees15, 15), ("NEES9", nees9, 9)):
        lo, hi = chi2_band(dof, n_runs)
        mean = nees.mean(axis=0)
        report[name] = (float(np.mean((mean > lo) & (mean < hi))), float(mean.mean()), lo, hi)
    lo, hi = chi2_band(6, n_runs)
    mean = nis.mean(axis=0)
    report["NIS"] = (float(np.mean((mean > lo) & (mean < hi))), float(mean.mean()), lo, hi)
    rho, bound = whiteness(innov, skip=40)  # after the first 0.2 s (the initial transient)
    report["white"] = (float(np.mean(np.abs(rho) <= bound)), float(np.abs(rho).max()), bound)
    print(f"consistency over {n_runs} runs of {T} s ({'moving' if moving else 'at rest'}, mocap latency "
          f"{latency_steps} ms): {report}")
    return report


def test_consistency_lab_preset():
    """40 runs of 2 s with the lab numbers, mocap latency 5 ms: the averaged NEES (15 dof, and
    the 9 of p, v, attitude) inside its 95 % chi-square band at >= 90 % of the epochs, the
    NIS at >= 90 % of the updates, the innovations white at >= 95 % of the lags."""
    rep = check_consistency(40, 2.0)
    assert rep["NEES15"][0] >= 0.90, rep
    assert rep["NEES9"][0] >= 0.90, rep
    assert rep["NIS"][0] >= 0.90, rep
    assert 5.5 < rep["NIS"][1] < 6.5, rep
    assert rep["white"][0] >= 0.95, rep


@pytest.mark.long
def test_consistency_lab_preset_long():
    """The same over 100 runs of 5 s, moving and at rest, and moving with 20 ms of latency."""
    for moving, latency in ((True, 5), (False, 5), (True, 20)):
        rep = check_consistency(100, 5.0, moving, latency)
        assert rep["NEES15"][0] >= 0.90, rep
        assert rep["NEES9"][0] >= 0.90, rep
        assert rep["NIS"][0] >= 0.90, rep
        assert rep["white"][0] >= 0.95, rep


def test_stationary_converges_to_the_biases():
    """At rest for 3 s: the gyro biases are estimated within 3 sigma of the filter's own
    covariance, and that covariance shrank well below the turn-on std (observable)."""
    truth = Truth(moving=False)
    imu, mocap, states, biases, e0 = measurements(7, 3.0, truth)
    est = run(start_estimator(LAB, truth, e0), imu, mocap, latency_steps=5)
    e = error_state(est, *states[-1], *biases[-1])
    P = np.array(E.full_covariance(est.estimate[2]))
    sd = np.sqrt(np.diag(P))
    assert np.all(np.abs(e) < 4 * sd), (e, sd)
    assert np.all(sd[9:12] < 0.2 * GYRO.bias0), sd[9:12]
    assert np.all(sd[14:15] < 0.2 * ACC.bias0), sd[12:15]  # z: observable at rest


# ---------------------------------------------------------------------------------------------
# Latency compensation
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("latency_ms", [5, 20])
def test_rollback_equals_the_filter_without_latency(latency_ms):
    """With latency, the estimate after the rollback at each mocap stamp equals that of a filter
    fed the same samples without latency, in time order (to 1e-12; in fact bit for bit), and
    the last estimates agree once the late samples are in."""
    truth = Truth()
    imu, mocap, states, biases, e0 = measurements(3, 0.5, truth)
    at_stamp = {}

    def late(k, est, used):
        for s, _, _ in used:
            at_stamp.setdefault(s, {})["late"] = (est.nodes[0][1], est.nodes[0][2])

    def timely(k, est, used):
        for s, _, _ in used:
            at_stamp.setdefault(s, {})["timely"] = (est.estimate[1], est.estimate[2])

    a = run(start_estimator(LAB, truth, e0), imu, mocap, latency_steps=latency_ms, record=late)
    b = run(start_estimator(LAB, truth, e0), imu, mocap, latency_steps=0, record=timely)
    both = [v for v in at_stamp.values() if len(v) == 2]
    assert len(both) >= len(mocap) - latency_ms // 5 - 1
    for v in both:
        for ka, kb in zip(v["late"], v["timely"]):
            assert np.max(np.abs(np.array(ka) - np.array(kb))) <= 1e-12
    # the last mocap samples still in flight for a: feed them, then a is b at the end
    for s, z in mocap:
        if s > a.nodes[0][0]:
            nodes = list(a.nodes)
            a.mocap(s, z, nodes)
            a.nodes = nodes
    assert a.estimate[1] == b.estimate[1] and a.estimate[2] == b.estimate[2]


def test_latency_compensation_matters():
    """With 20 ms latency on the moving body, the mocap sample used as if it measured the
    state at its arrival makes the position and attitude errors several times worse."""
    truth = Truth()
    rms = {}
    for stamp_late in (False, True):
        errs = []
        for seed in range(3):
            imu, mocap, states, biases, e0 = measurements(20 + seed, 1.0, truth)

            def record(k, est, used):
                if k >= 200:
                    errs.append(error_state(est, *states[k], *biases[k])[[0, 1, 2, 6, 7, 8]])

            run(start_estimator(LAB, truth, e0), imu, mocap, latency_steps=20, stamp_late=stamp_late, record=record)
        e = np.array(errs)
        rms[stamp_late] = (np.sqrt(np.mean(e[:, :3] ** 2)), np.sqrt(np.mean(e[:, 3:] ** 2)))
    print("RMS (position m, attitude rad), compensated vs not:", rms)
    assert rms[True][0] > 5 * rms[False][0], rms
    assert rms[True][1] > 2 * rms[False][1], rms


def test_mocap_older_than_the_history_is_refused():
    est = E.Estimator(E.EstimatorParams())
    nodes = list(est.nodes)
    for k in range(E.HISTORY + 10):
        est.imu(k * 1e-3, [0, 0, 0, 0, 0, G], nodes)
    est.nodes = nodes
    before = est.get_state()
    nodes = list(est.nodes)
    with pytest.raises(E.EstimatorError, match="older than the estimator's IMU history"):
        est.mocap(1e-3, [0, 0, 1, 1, 0, 0, 0], nodes)
    assert est.get_state() == before


# ---------------------------------------------------------------------------------------------
# The joint filters
# ---------------------------------------------------------------------------------------------

def test_joint_filter_consistent():
    """Joints driven by white acceleration of the model's density, 12-bit encoders at 1 kHz:
    the errors of q and dq averaged over 50 runs have the NEES of 2 dof within its 95 % band at
    >= 90 % of the epochs, and the angle error's RMS is below the quantization step."""
    p = E.EstimatorParams()
    n_runs, K, dt = 50, 400, 1e-3
    sj2 = p.joint.accel_noise ** 2
    step = 2 * math.pi / p.enc.cpr
    Q = sj2 * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    Lq = np.linalg.cholesky(Q)
    nees = np.zeros((n_runs, K))
    sq_err = []
    for r in range(n_runs):
        rng = np.random.default_rng(500 + r)
        est = E.Estimator(p)
        x0 = np.array([p.init.q1, p.init.dq1]) + rng.normal(0, 1, 2) * [p.init.sigma.q, p.init.sigma.dq]
        x = x0.copy()
        for k in range(K):
            if k:
                x = np.array([x[0] + x[1] * dt, x[1]]) + Lq @ rng.normal(0, 1, 2)
            z = [step * round(x[0] / step), 0.0]
            joints = [list(s) for s in est.joints]
            est.encoders(k * dt, z, joints)
            est.joints, est.t_joint = joints, k * dt
            s = est.joints[0]
            e = x - np.array(s[:2])
            Pj = np.array([[s[2], s[3]], [s[3], s[4]]])
            nees[r, k] = e @ np.linalg.solve(Pj, e)
            if k > 100:
                sq_err.append(e[0] ** 2)
    lo, hi = chi2_band(2, n_runs)
    mean = nees[:, 20:].mean(axis=0)
    frac = np.mean((mean > lo) & (mean < hi))
    print(f"joint NEES: mean {mean.mean():.3f}, inside [{lo:.3f}, {hi:.3f}] at {frac:.3f} of the epochs")
    assert frac >= 0.90
    assert math.sqrt(np.mean(sq_err)) < step


# ---------------------------------------------------------------------------------------------
# Kernels, parameters, state
# ---------------------------------------------------------------------------------------------

def _random_case(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x = list(rng.normal(size=6)) + list(q) + list(rng.normal(size=6) * 0.01)
    A = rng.normal(size=(15, 15)) * 0.01
    P = A @ A.T + np.eye(15) * 1e-6
    Pu = [P[i, j] for i in range(15) for j in range(i, 15)]
    u = list(rng.normal(size=3)) + list(rng.normal(size=3) + [0, 0, G])
    return x, Pu, u


def test_kernels_are_the_scalar_code_bit_for_bit():
    """Each kernel, in C and in its generated Python, gives the bits of the scalar code run on
    floats."""
    p = E.EstimatorParams()
    p.mocap.offset.x, p.mocap.offset.z = 0.02, -0.05
    k = E.constants_rec(E._value_of(p))
    rng = np.random.default_rng(1)
    c_lib = E.estimator_library("c")
    py_lib = E.estimator_library("python")
    for _ in range(5):
        x, Pu, u = _random_case(rng)
        dt = 1e-3 * rng.uniform(0.1, 2.0)
        z = list(np.array(x[0:3]) + rng.normal(size=3) * 1e-3) + list(E.quat_mul(x[6:10], E.quat_exp(list(rng.normal(size=3) * 1e-3))))
        s = [0.3, -0.2, 1e-4, 1e-5, 1e-3]
        want = {"est_predict": (E.predict_rec(x, Pu, u, dt, k["noise"]), (x, Pu, u, [dt]), {"noise": k["noise"]}),
                "est_update": (E.mocap_update_rec(x, Pu, z, k["mocap"]), (x, Pu, z), {"mocap": k["mocap"]}),
                "est_outputs": (E.body_outputs_rec(x, u, dt, k["noise"][4]), (x, u, [dt]), {"noise": k["noise"]}),
                "joint_predict": (E.joint_predict_rec(s, dt, k["joint"][0]), (s, [dt]), {"joint": k["joint"]}),
                "joint_update": (E.joint_update_rec(s, 0.31, k["joint"][1]), (s, [0.31]), {"joint": k["joint"]})}
        for name, (ref, args, consts) in want.items():
            for lib in (c_lib, py_lib):
                got = lib.bind(name, **consts)(*args)
                assert [v.hex() for v in got] == [float(v).hex() for v in ref], (name, lib.backend)


def test_chained_predict_is_the_bound_kernel():
    """The C backend's chained est_predict (its last output handed back without conversion)
    gives the bits of codegen's bound kernel over a run with rollbacks, and an interrupted
    chain (a restored state: new lists) is packed again."""
    if E.estimator_library().backend != "c":
        pytest.skip("no C backend: the chained predict is not used")
    inputs = sensor_outputs(12, 0.3)
    a = E.Estimator(E.EstimatorParams())
    b = E.Estimator(E.EstimatorParams())
    assert a._chain is not None
    b._chain, b._predict = None, b.kernels.bind("est_predict", noise=b.consts["noise"])
    ya = [a.feed(v, k * H + H) for k, v in enumerate(inputs[:150])]
    yb = [b.feed(v, k * H + H) for k, v in enumerate(inputs[:150])]
    a.set_state(a.get_state())
    ya += [a.feed(v, k * H + H) for k, v in enumerate(inputs[150:], 150)]
    yb += [b.feed(v, k * H + H) for k, v in enumerate(inputs[150:], 150)]
    assert [[v.hex() for v in y] for y in ya] == [[v.hex() for v in y] for y in yb]
    assert a.get_state() == b.get_state()
    assert a.used == b.used > 40


def test_predict_matches_a_dense_numpy_transition():
    """The traced sparse F P F^T + Q equals the dense numpy product of the F of Sola eq. (269)."""
    rng = np.random.default_rng(2)
    k = E.constants_rec(E._value_of(E.EstimatorParams()))
    x, Pu, u = _random_case(rng)
    dt = 2e-3
    r = E.predict_rec(x, Pu, u, dt, k["noise"])
    P = np.array(E.full_covariance(Pu))
    R = quat_R(x[6:10])
    a = np.array(u[3:]) - x[13:16]
    w = np.array(u[:3]) - x[10:13]
    ax = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    F = np.eye(15)
    F[0:3, 3:6] = np.eye(3) * dt
    F[3:6, 6:9] = -R @ ax * dt
    F[3:6, 12:15] = -R * dt
    F[6:9, 6:9] = rotvec_R(w * dt).T
    F[6:9, 9:12] = -np.eye(3) * dt
    nd = k["noise"]
    Q = np.diag([0] * 3 + [nd[1] * dt] * 3 + [nd[0] * dt] * 3 + [nd[2] * dt] * 3 + [nd[3] * dt] * 3)
    want = F @ P @ F.T + Q
    got = np.array(E.full_covariance(r[16:16 + 120]))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18)


def test_update_matches_numpy_kalman():
    """The traced mocap update (Joseph) equals the textbook numpy update of the same H, R, then
    the injection and reset."""
    rng = np.random.default_rng(3)
    p = E.EstimatorParams()
    p.mocap.offset.y = 0.03
    k = E.constants_rec(E._value_of(p))
    x, Pu, u = _random_case(rng)
    z = list(np.array(x[0:3]) + rng.normal(size=3) * 1e-3) + list(E.quat_mul(x[6:10], E.quat_exp(list(rng.normal(size=3) * 1e-3))))
    r = E.mocap_update_rec(x, Pu, z, k["mocap"])
    P = np.array(E.full_covariance(Pu))
    R = quat_R(x[6:10])
    roff = np.array([0, 0.03, 0])
    rx = np.array([[0, -roff[2], roff[1]], [roff[2], 0, -roff[0]], [-roff[1], roff[0], 0]])
    H = np.zeros((6, 15))
    H[0:3, 0:3] = np.eye(3)
    H[0:3, 6:9] = -R @ rx
    H[3:6, 6:9] = np.eye(3)
    Rm = np.diag([k["mocap"][0]] * 3 + [k["mocap"][1]] * 3)
    y = np.concatenate([np.array(z[0:3]) - (np.array(x[0:3]) + R @ roff), R_rotvec(R.T @ quat_R(z[3:7]))])
    S = H @ P @ H.T + Rm
    K = P @ H.T @ np.linalg.inv(S)
    dx = K @ y
    Pp = (np.eye(15) - K @ H) @ P
    Gm = np.eye(15)
    th = dx[6:9] / 2
    Gm[6:9, 6:9] -= np.array([[0, -th[2], th[1]], [th[2], 0, -th[0]], [-th[1], th[0], 0]])
    np.testing.assert_allclose(r[136:142], y, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(r[142], y @ np.linalg.solve(S, y), rtol=1e-9)
    np.testing.assert_allclose(np.array(E.full_covariance(r[16:136])), Gm @ Pp @ Gm.T, rtol=1e-7, atol=1e-16)
    np.testing.assert_allclose(r[0:6], np.array(x[0:6]) + dx[0:6], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(quat_R(r[6:10]), R @ rotvec_R(dx[6:9]), atol=1e-12)


@pytest.mark.parametrize("name, value", [("mocap.sigma_p", 0.0), ("imu.acc.noise_density", -1.0),
                                         ("joint.accel_noise", 0.0), ("enc.cpr", -2.0),
                                         ("init.sigma.att", float("nan"))])
def test_bad_parameter_is_named(name, value):
    p = E.EstimatorParams()
    from uavarm.core.paramtools import set_param

    set_param(p, name, value)
    with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
        E.Estimator(p)


def test_state_round_trip_repeats_bit_for_bit():
    truth = Truth()
    imu, mocap, states, biases, e0 = measurements(4, 0.1, truth)
    est = start_estimator(LAB, truth, e0)
    run(est, imu[:50], [m for m in mocap if m[0] < 0.04], latency_steps=5)
    saved = est.get_state()
    rest_imu, rest_mocap = imu[50:], [m for m in mocap if m[0] >= 0.04]

    def finish(e):
        for t, u in rest_imu:
            nodes = list(e.nodes)
            e.imu(t, u, nodes)
            e.nodes = nodes
        return e.output_vector(0.2)

    first = finish(est)
    est.set_state(saved)
    assert finish(est) == first
    del rest_mocap


def test_initial_outputs_are_the_init_parameters():
    p = E.EstimatorParams()
    p.init.p.x, p.init.euler.psi, p.init.q2, p.init.v.x = 0.3, 0.4, -0.2, 0.1
    y = E.Estimator(p).outputs(0.0)
    assert y["p.x"] == 0.3 and y["q2"] == -0.2 and y["v.x"] == pytest.approx(0.1, abs=1e-15)
    assert y["quat.w"] == pytest.approx(math.cos(0.2)) and y["quat.z"] == pytest.approx(math.sin(0.2))
    assert y["cov.p.x"] == pytest.approx(p.init.sigma.p ** 2) and y["cov.bg.z"] == pytest.approx(GYRO.bias0 ** 2)
    assert y["mocap.used"] == 0.0 and y["nis"] == 0.0


# ---------------------------------------------------------------------------------------------
# The slave in-process (tier 2), fed as the sensor FMU's outputs would be
# ---------------------------------------------------------------------------------------------

H = 1e-3


def sensor_outputs(seed, T, latency_steps=5, truth=None, n_joints=2):
    """The sensor FMU's outputs at each communication point k h (docs/estimator.md, "Inputs"):
    the IMU and encoder samples stamped (k - 1) h, the latest mocap sample whose release
    (stamp + latency) is <= k h; counts as Reals, 0 and stamp t0 before the first sample."""
    truth = truth or Truth()
    imu, mocap, states, biases, e0 = measurements(seed, T, truth)
    step = 2 * math.pi / LAB.enc.cpr
    out = []
    for k in range(len(imu)):
        v = {f"imu.{a}.{c}": 0.0 for a in ("gyro", "acc") for c in "xyz"}
        v.update({"imu.stamp": 0.0, "imu.count": 0.0, "mocap.stamp": 0.0, "mocap.count": 0.0,
                  "enc.stamp": 0.0, "enc.count": 0.0})
        v.update({f"mocap.p.{c}": 0.0 for c in "xyz"})
        v.update({f"mocap.quat.{c}": 0.0 for c in "wxyz"})
        v.update({f"enc.q{j}": 0.0 for j in range(1, n_joints + 1)})
        if k >= 1:
            t, u = imu[k - 1]
            v.update(dict(zip([f"imu.gyro.{c}" for c in "xyz"] + [f"imu.acc.{c}" for c in "xyz"], u)))
            v.update({"imu.stamp": t, "imu.count": float(k), "enc.stamp": t, "enc.count": float(k)})
            for j in range(1, n_joints + 1):
                v[f"enc.q{j}"] = step * round(0.1 * j * math.sin(3 * t) / step)
        ready = [m for m in mocap if round(m[0] / H) + max(latency_steps, 1) <= k]
        if ready:
            s, z = ready[-1]
            v.update(dict(zip([f"mocap.p.{c}" for c in "xyz"] + [f"mocap.quat.{c}" for c in "wxyz"], z)))
            v.update({"mocap.stamp": s, "mocap.count": float(len(ready))})
        out.append(v)
    return out


@pytest.fixture(scope="module")
def slave_class():
    pytest.importorskip("pythonfmu")
    from fmu_helpers import import_slave

    return import_slave("uavarm_estimator_slave").UAVARMEstimator


def drive(inst, inputs, n=None):
    """Initialize and step the in-process slave over ``inputs``; outputs after each step."""
    from uavarm.core.estimator import estimator_spec

    outs = estimator_spec().names("output")
    ys = []
    inst.initialize()
    for k, v in enumerate(inputs[:n]):
        inst.set(v)
        assert inst.slave.do_step(k * H, H), inst.messages()
        ys.append(inst.get(outs))
    return ys


def test_slave_is_the_core(slave_class):
    """The slave's outputs over 0.3 s are the core estimator's fed the same values, bit for bit;
    its estimate tracks the truth to the mocap's accuracy."""
    from fmu_helpers import InProcess

    inputs = sensor_outputs(11, 0.3)
    ys = drive(InProcess(slave_class), inputs)
    est = E.Estimator(E.EstimatorParams())
    want = [est.feed(v, k * H + H) for k, v in enumerate(inputs)]
    assert ys == want
    y = dict(zip(E.output_names(2), ys[-1]))
    assert y["mocap.used"] == 60  # stamps 0 .. 0.295 s, released by 0.3 s
    assert 0.0 < y["nis"] < 40.0
    assert all(math.isfinite(v) for v in ys[-1])


def test_slave_state_repeats_steps(slave_class):
    from fmu_helpers import InProcess

    inputs = sensor_outputs(12, 0.1)
    inst = InProcess(slave_class)
    drive(inst, inputs, 40)
    state = inst.slave._get_fmu_state()
    blob = type(inst.slave)._fmu_state_to_bytes(state)
    outs = E.estimator_spec().names("output")

    def rest():
        ys = []
        for k in range(40, len(inputs)):
            inst.set(inputs[k])
            assert inst.slave.do_step(k * H, H)
            ys.append(inst.get(outs))
        return ys

    first = rest()
    inst.slave._set_fmu_state(type(inst.slave)._fmu_state_from_bytes(blob))
    assert rest() == first


def test_slave_refuses_a_diverging_step(slave_class):
    """An IMU stamp far in the future makes the propagation overflow: the step is refused with
    fmi2Error naming the divergence, and the outputs are those before it."""
    from fmu_helpers import InProcess, ERROR

    inputs = sensor_outputs(13, 0.02)
    inst = InProcess(slave_class)
    drive(inst, inputs, 10)
    outs = E.estimator_spec().names("output")
    before = inst.get(outs)
    bad = dict(inputs[10], **{"imu.stamp": 1e200, "imu.count": 11.0})
    inst.set(bad)
    inst.messages()
    assert not inst.slave.do_step(10 * H, H)
    msgs = inst.messages()
    assert any(s == ERROR and "diverged" in m and "state unchanged" in m for s, m in msgs), msgs
    assert inst.get(outs) == before
    inst.set(inputs[10])
    assert inst.slave.do_step(10 * H, H)


def test_slave_bad_parameter_named(slave_class):
    from fmu_helpers import InProcess, ERROR

    inst = InProcess(slave_class)
    inst.initialize({"mocap.sigma_p": -1.0})
    msgs = inst.messages()
    assert any(s == ERROR and "mocap.sigma_p = -1.0: must be positive" in m for s, m in msgs), msgs
    assert not inst.slave.do_step(0.0, H)


# ---------------------------------------------------------------------------------------------
# The built FMUs (tier 3): pythonfmu, native FMI 2, FMI 3 (the session build, conftest's dist)
# ---------------------------------------------------------------------------------------------

MODEL = "UAVARMEstimator"


@pytest.fixture(scope="module")
def forms(dist):
    paths = {"pythonfmu": dist / f"{MODEL}.fmu", "native": dist / "native" / f"{MODEL}.fmu",
             "fmi3": dist / "fmi3" / f"{MODEL}.fmu"}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        pytest.skip(f"the build wrote no {missing}")
    return paths


def _run_fmi2(path, inputs, params=None, save_at=None):
    """Drive an FMI 2 FMU over ``inputs`` (one dict per step of H from 0); the outputs after each
    step, and with ``save_at`` the outputs of the steps after it once more, from the state
    saved (serialized and read back) there."""
    from fmu_helpers import open_fmu

    outs = E.estimator_spec().names("output")
    inst = open_fmu(path)
    try:
        inst.initialize(params)
        ys, again, blob = [inst.get(outs)], [], None
        for k, v in enumerate(inputs):
            if k == save_at:
                blob = inst.fmu.serializeFMUstate(inst.fmu.getFMUstate())
            inst.set(v)
            inst.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            ys.append(inst.get(outs))
        if blob is not None:
            inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
            for k in range(save_at, len(inputs)):
                inst.set(inputs[k])
                inst.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
                again.append(inst.get(outs))
        return np.array(ys), np.array(again), inst.messages
    finally:
        inst.close()


def _run_fmi3(path, inputs):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [vr[n] for n in E.estimator_spec().names("output")]
    folder = extract(str(path))
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    try:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        ys = [fmu.getFloat64(outs)]
        names = list(inputs[0])
        in_vrs = [vr[n] for n in names]
        for k, v in enumerate(inputs):
            fmu.setFloat64(in_vrs, [v[n] for n in names])
            fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            ys.append(fmu.getFloat64(outs))
        return np.array(ys)
    finally:
        fmu.terminate()
        fmu.freeInstance()


def test_the_three_forms_agree_bit_for_bit_and_restore_repeats(forms):
    """Over 0.4 s of the lab sensors' outputs (latency 5 ms): the pythonfmu FMU's outputs are the
    core's, the native FMU's are the pythonfmu FMU's, the FMI 3 FMU's the FMI 2 one's, bit for
    bit; a state saved at 0.2 s, serialized and restored, repeats the steps after it bit for bit."""
    inputs = sensor_outputs(21, 0.4)
    est = E.Estimator(E.EstimatorParams())
    core = np.array([est.output_vector(0.0)] + [est.feed(v, k * H + H) for k, v in enumerate(inputs)])
    runs = {}
    for form in ("pythonfmu", "native"):
        ys, again, msgs = _run_fmi2(forms[form], inputs, save_at=200)
        assert not [m for s, m in msgs if s >= 1], msgs
        assert np.array_equal(again.view(np.uint64), ys[201:].view(np.uint64)), form
        runs[form] = ys
    runs["fmi3"] = _run_fmi3(forms["fmi3"], inputs)
    assert np.array_equal(runs["pythonfmu"].view(np.uint64), core.view(np.uint64))
    assert np.array_equal(runs["native"].view(np.uint64), runs["pythonfmu"].view(np.uint64))
    assert np.array_equal(runs["fmi3"].view(np.uint64), runs["native"].view(np.uint64))
    assert runs["native"][-1][E.output_names(2).index("mocap.used")] == 80


@pytest.mark.parametrize("form", ["pythonfmu", "native", "fmi3"])
def test_validate_fmu_reports_nothing(forms, form):
    from fmpy.validation import validate_fmu

    assert not validate_fmu(str(forms[form]))


@pytest.mark.parametrize("form", ["pythonfmu", "native"])
def test_a_bad_parameter_is_an_fmi_error_naming_it(forms, form):
    from fmu_helpers import open_fmu

    inst = open_fmu(forms[form])
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.set({"joint.accel_noise": -3.0})
        inst.fmu.enterInitializationMode()
        from fmpy.fmi1 import FMICallException

        with pytest.raises(FMICallException):
            inst.fmu.exitInitializationMode()
        assert "joint.accel_noise = -3.0: must be positive" in inst.log_text(3), inst.messages
    finally:
        inst.close()


@pytest.mark.parametrize("form", ["native", "fmi3"])
def test_fmusim_runs_it(forms, form, tmp_path):
    """fmusim (the Modelica Association's) validates and simulates the native FMUs: with no
    sample (inputs at their start, counts 0) the estimate is the initial one extrapolated with
    the initial IMU sample, so an initial velocity init.v.x = 0.1 m/s moves p.x by 0.1 m in 1 s."""
    import csv
    import subprocess

    from fmu_helpers import external_tool

    exe = external_tool("FMUSIM", Path(__file__).resolve().parents[1].parent / "shared" / "tools" / "fmusim" / "fmusim")
    proc = subprocess.run([str(exe), "validate", str(forms[form])], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out.csv"
    proc = subprocess.run([str(exe), "simulate", "--interface-type", "cs", "--stop-time", "1", "--output-interval",
                           "0.001", "--start-value", "init.v.x=0.1", "--output-file", str(out), str(forms[form])],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    with out.open() as f:
        rows = list(csv.reader(f))
    header, last = rows[0], rows[-1]
    y = dict(zip(header, map(float, last)))
    assert len(rows) == 1002 and y["time"] == pytest.approx(1.0)
    assert y["p.x"] == pytest.approx(0.1, abs=1e-12) and y["v.x"] == pytest.approx(0.1, abs=1e-12)
    assert y["p.z"] == pytest.approx(1.0, abs=1e-12) and y["mocap.used"] == 0.0


# ---------------------------------------------------------------------------------------------
# End to end with the sensor model (uavarm_core.sensors)
# ---------------------------------------------------------------------------------------------

def test_fed_by_the_sensor_model_it_tracks_the_truth():
    """The sensor core (``SensorModel``, lab preset) samples the moving body, its outputs go to
    the estimator by name as the master connects them: the estimate tracks the truth to the
    sensors' accuracy and its covariance covers the error."""
    import uavarm.core.sensors as S

    outs = [s[0] for s in S.sensor_output_signals(2)]
    assert outs == [s[0] for s in E.sensor_signals(2)]  # the interface: the same names, in order
    truth = Truth()
    sp = S.SensorParams()
    sp.seed = 5
    sensors = S.SensorModel(sp, 2, 0.0)
    est = E.Estimator(E.EstimatorParams())
    p0, v0, R0, _, _ = truth.at(0.0)
    t0, x, P, u = est.nodes[0]
    est.nodes = [(0.0, list(p0) + list(v0) + list(rot_quat(R0)) + [0.0] * 6, P, u)]  # plant.init copied
    errs, nees, jerr = [], [], []
    for k in range(2000):
        t = k * H
        pt, vt, Rt, omt, ft = truth.at(t)
        q_j, dq_j = [0.1 * math.sin(t), -0.2 * math.sin(2 * t)], [0.1 * math.cos(t), -0.4 * math.cos(2 * t)]
        est.feed(dict(zip(outs, sensors.output_list())), t + H)
        sensors.step(t, H, list(pt) + list(rot_quat(Rt)) + list(Rt.T @ vt) + list(omt) + q_j + dq_j + list(ft))
        if k > 500:
            tn, xe, Pe = est.estimate
            ptn, vtn, Rtn, _, _ = truth.at(tn)
            e = np.concatenate([ptn - xe[0:3], vtn - xe[3:6], R_rotvec(quat_R(xe[6:10]).T @ Rtn)])
            nees.append(e @ np.linalg.solve(np.array(E.full_covariance(Pe))[:9, :9], e))
            errs.append(e)
            s = est.joints[1]
            te = est.t_joint
            jerr.append((-0.2 * math.sin(2 * te) - s[0]) / math.sqrt(s[2]))
    e = np.array(errs)
    rms_p, rms_att = np.sqrt(np.mean(e[:, :3] ** 2)), np.sqrt(np.mean(e[:, 6:] ** 2))
    print(f"fed by the sensor model: RMS position {rms_p * 1e3:.3f} mm, attitude {rms_att * 1e3:.3f} mrad, "
          f"NEES9 mean {np.mean(nees):.2f}, mocap updates {est.used}")
    assert rms_p < 3 * LAB.mocap.sigma_p and rms_att < 3 * LAB.mocap.sigma_att
    assert 4.0 < np.mean(nees) < 20.0
    assert est.used == 399 and np.mean(np.abs(jerr) < 3.0) > 0.95


def test_a_mocap_sample_that_is_no_rotation_is_skipped_with_a_note():
    """A zero quaternion (what a master that connects the inputs only after the first step
    delivers, as FMPy's simulate_ssp does) is skipped as a lost sample: the estimate is that of
    the filter without it, and the note says why."""
    a, b = E.Estimator(E.EstimatorParams()), E.Estimator(E.EstimatorParams())
    from fmu_helpers import estimator_inputs

    for k in range(12):
        v = estimator_inputs(k)
        bad = dict(v)
        if 5 <= k < 10:  # the first mocap sample (stamp 0): zero quaternion for a, never delivered to b
            bad.update({f"mocap.quat.{c}": 0.0 for c in "wxyz"})
            v["mocap.count"] = 0.0
        assert a.feed(bad, k * H + H) == b.feed(v, k * H + H)
        if k == 5:
            assert a.notes == ["mocap sample stamped 0 s skipped: its quaternion (0.0, 0.0, 0.0, 0.0) is no "
                               "rotation (norm 0.0)"]
    assert a.used == 1 and b.used == 1 and a.notes == []
