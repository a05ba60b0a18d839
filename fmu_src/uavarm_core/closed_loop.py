"""The closed loop on the pure core (no FMI): plant, reference and controller called directly.

This is the reference path that the FMU co-simulation is held against, and the quick way to
run a scenario from Python. It steps in the same order as the kit's Gauss-Seidel master:
plant outputs, then reference, then controller, then the plant step.
"""
from __future__ import annotations

import copy
import math
from operator import itemgetter
from dataclasses import dataclass, field

import numpy as np

from . import control_law as law
from .arm import PAPER_ARM, Arm
from .controller import Controller, ControllerParams, Measurement, Reference, controller_params_class
from .params import PlantParams, arm_of, model_classes
from .paramtools import get_param, set_param
from .plant import PlantModel
from .reference import (REF_OUTPUTS, WAYPOINT_HOLD, RefSample, ReferenceGenerator, ReferenceParams,
                        get_scenario)
from .rotation import euler_to_rot, so3_log
from .signals import DIAGNOSTIC_NAMES, REF_NAMES, arm_signals
from .windows import in_window
from .windows import measurement_window  # noqa: F401 (its old place, which the tests import)

# Where the controller's reference inputs and the plant's disturbances sit in the reference
# generator's sample vector.
_REF_AT = tuple(REF_OUTPUTS.index(name) for name in REF_NAMES)
_WIND_AT = tuple(REF_OUTPUTS.index(f"wind.{k}") for k in ("x", "y", "z"))
_FEXT_AT = tuple(REF_OUTPUTS.index(f"F_ext.{k}") for k in ("x", "y", "z"))


def arm_placement(arm: Arm, value, p_E, euler_E) -> dict:
    """The plant's ``init.*`` that start a URDF arm at rest at its neutral posture (``init.q<k>``
    of ``value``), the body level, the tool point on ``p_E`` and the EE yaw on ``euler_E[2]``
    (docs/arms.md, "Scenarios"). ``value(name)`` gives the plant's parameters (body, payload,
    ``init.q<k>``)."""
    from .dynamics import chain_kinematics, tool_point

    q0 = np.array([float(value(f"init.q{k}")) for k in range(1, arm.n + 1)])
    chain = arm.chain(float(value("body.m")), [float(value(f"body.I.{k}")) for k in ("xx", "yy", "zz")],
                      float(value("payload.m")))
    R_BE = chain_kinematics(chain, q0).R_B[-1]
    psi = float(euler_E[2]) - math.atan2(R_BE[1, 0], R_BE[0, 0])
    p = np.asarray(p_E, dtype=float) - euler_to_rot(np.array([0.0, 0.0, psi])) @ tool_point(chain, q0)
    out = {"init.p.x": float(p[0]), "init.p.y": float(p[1]), "init.p.z": float(p[2]),
           "init.euler.phi": 0.0, "init.euler.theta": 0.0, "init.euler.psi": psi}
    for k in range(1, arm.n + 1):
        out[f"init.q{k}"], out[f"init.dq{k}"] = float(q0[k - 1]), 0.0
    for v in ("v", "omega"):
        for c in ("x", "y", "z"):
            out[f"init.{v}.{c}"] = 0.0
    return out


def place_plant(plant: PlantParams, p_E: np.ndarray, euler_E: np.ndarray) -> PlantParams:
    """Plant parameters whose initial state puts the EE at ``p_E``: at rest, level, arm hanging
    (``q = 0``; a URDF arm: at its neutral posture, :func:`arm_placement`), UAV yaw = the EE yaw
    (docs/scenarios.md)."""
    from .chain import arm_chain
    from .dynamics import tool_point

    out = copy.deepcopy(plant)
    arm = arm_of(out)
    if not arm.is_paper:
        for name, v in arm_placement(arm, lambda k: get_param(out, k), p_E, euler_E).items():
            set_param(out, name, v)
        return out
    psi = float(euler_E[2])
    r_E = tool_point(arm_chain(out), np.zeros(2))
    p = np.asarray(p_E) - euler_to_rot(np.array([0.0, 0.0, psi])) @ r_E
    for k, name in enumerate(("x", "y", "z")):
        setattr(out.init.p, name, float(p[k]))
        setattr(out.init.v, name, 0.0)
        setattr(out.init.omega, name, 0.0)
    out.init.euler.phi = out.init.euler.theta = 0.0
    out.init.euler.psi = psi
    out.init.q1 = out.init.q2 = out.init.dq1 = out.init.dq2 = 0.0
    return out


def measurement_from_outputs(y: dict) -> Measurement:
    """The controller's inputs from the plant's outputs, name to name (any number of joints)."""
    n = sum(1 for k in y if k.startswith("q") and k[1:].isdigit())
    return Measurement(
        p=np.array([y["p.x"], y["p.y"], y["p.z"]]),
        quat=np.array([y["quat.w"], y["quat.x"], y["quat.y"], y["quat.z"]]),
        v=np.array([y["v.x"], y["v.y"], y["v.z"]]),
        omega=np.array([y["omega.x"], y["omega.y"], y["omega.z"]]),
        q=np.array([y[f"q{k}"] for k in range(1, n + 1)]),
        dq=np.array([y[f"dq{k}"] for k in range(1, n + 1)]),
    )


def reference_from_sample(s) -> Reference:
    return Reference(s.p, s.euler, s.v, s.euler_rate, s.a, s.euler_acc)


@dataclass
class LoopConfig:
    """One closed-loop run on the core.

    ``plant_set`` / ``controller_set`` / ``reference_set`` map dotted parameter names to values
    (the FMU parameter names). ``place`` puts the UAV so that the EE starts on the reference.
    ``full_tau`` (paper mode only, no FMU counterpart) also applies the two lateral body forces
    of the paper's ``tau`` that ``u = B_u^+ tau`` drops, as if the body had lateral thrusters:
    the counterfactual of docs/paper_law.md.
    """

    scenario: str | int = "hover"
    mode: int = 0
    t_end: float | None = None
    step: float = 0.001
    plant_set: dict = field(default_factory=dict)
    controller_set: dict = field(default_factory=dict)
    reference_set: dict = field(default_factory=dict)
    place: bool = True
    full_tau: bool = False
    arm: Arm = PAPER_ARM


def run_loop(cfg: LoopConfig, progress=None) -> dict[str, np.ndarray]:
    """Run a scenario on the core; returns arrays keyed by signal name plus ``time``.

    The run stops early (keeping what it has) if the plant or the controller refuses a step;
    the reason is in ``result["error"]``.
    """
    sc = get_scenario(cfg.scenario)
    rp = ReferenceParams()
    rp.scenario = sc.id
    for k, v in cfg.reference_set.items():
        set_param(rp, k, v)
    ref = ReferenceGenerator(rp)
    pp = model_classes(cfg.arm).PlantParams()
    if cfg.place:
        p_E0, eul0 = ref.initial_pose()
        pp = place_plant(pp, p_E0, eul0)
    for k, v in cfg.plant_set.items():
        set_param(pp, k, v)
    cp = controller_params_class(cfg.arm)()
    cp.mode = int(cfg.mode)
    for k, v in cfg.controller_set.items():
        set_param(cp, k, v)
    plant = PlantModel(pp)
    ctrl = Controller(cp)
    if cfg.full_tau:
        from .paper_law import LateralForceDynamics, paper_terms

        if cp.mode != 1:
            raise ValueError(f"full_tau applies the paper law's tau: it needs mode 1, not {cp.mode}")
        # The plant's step runs on its kernels (dyn None): the lateral forces need a backend.
        plant.dyn = LateralForceDynamics(plant.dyn or plant.fast)
    t_end = cfg.t_end
    if t_end is None:  # the scenario's; a waypoint run lasts as long as its file, plus the hold
        t_end = sc.t_end if ref.waypoints is None else float(ref.waypoints.t[-1]) + WAYPOINT_HOLD
    h = cfg.step
    nsteps = int(round(t_end / h))
    rows = []
    error = None
    nu = 4 + ctrl.n
    # Everything on flat float lists: the plant's state outputs and the reference, name to
    # name, as the FMU master connects them.
    names = plant.output_names
    state_of = itemgetter(*(names.index(name) for name in arm_signals(cfg.arm)["STATE_NAMES"]))
    ref_of, wind_of, f_ext_of = itemgetter(*_REF_AT), itemgetter(*_WIND_AT), itemgetter(*_FEXT_AT)
    for k in range(nsteps + 1):
        t = k * h
        y = plant.output_vector()
        r = ref.sample_list(t)
        x = [*state_of(y), *ref_of(r)]
        try:
            out = ctrl.output_values(x)
        except ValueError as exc:
            error = f"controller at t = {t:.6g} s: {exc}"
            break
        rows.append((t, y, r, out))
        if k == nsteps:
            break
        if cfg.full_tau:
            meas = measurement_from_outputs(dict(zip(names, y)))
            rr = reference_from_sample(RefSample.from_vector(np.array(r)))
            lateral = paper_terms(cp, ctrl.chain, ctrl.fast, meas, rr, ctrl.theta_r).tau[:2]
            plant.dyn.force = (float(lateral[0]), float(lateral[1]))
        try:
            plant.step(h, out[:nu], wind_of(r), f_ext_of(r))
        except RuntimeError as exc:
            error = f"plant at t = {t:.6g} s: {exc}"
            break
        ctrl.advance_values(x, h)
        if progress is not None:
            progress(k + 1, nsteps)
    return _collect(rows, error, nu, names)


def _collect(rows, error, nu: int, names) -> dict:
    res = {"time": np.array([r[0] for r in rows])}
    if rows:
        y = np.array([r[1] for r in rows]).T
        for k, name in enumerate(names):
            res[name] = np.ascontiguousarray(y[k])
        ref = RefSample.from_vector(np.array([r[2] for r in rows]).T)
        for fld in RefSample._fields:
            res[f"ref.{fld}"] = np.ascontiguousarray(getattr(ref, fld).T)
        out = np.array([r[3] for r in rows])
        res["u"] = out[:, :nu]
        for k, name in enumerate(law.DIAGNOSTICS):
            res[DIAGNOSTIC_NAMES[name]] = out[:, nu + k]
    res["error"] = error
    return res


def tracking_metrics(res: dict, t_from: float = 5.0, t_to: float | None = None,
                     f_max: float = 10.0) -> dict:
    """EE position and attitude RMSE and max over ``[t_from, t_to]``, peak rotor thrust."""
    t = res["time"]
    mask = in_window(t, (t_from, t[-1] if t_to is None else t_to))
    pE = np.column_stack([res["ee.p.x"], res["ee.p.y"], res["ee.p.z"]])
    eE = np.column_stack([res["ee.euler.phi"], res["ee.euler.theta"], res["ee.euler.psi"]])
    dp = np.linalg.norm(pE - res["ref.p"], axis=1)[mask]
    datt = np.array([np.linalg.norm(so3_log(euler_to_rot(a).T @ euler_to_rot(b)))
                     for a, b in zip(eE[mask], res["ref.euler"][mask])])
    thr = np.column_stack([res[f"rotor.f{i}"] for i in range(1, 5)])
    return {
        "pos_rmse": float(np.sqrt(np.mean(dp ** 2))) if dp.size else math.nan,
        "pos_max": float(dp.max()) if dp.size else math.nan,
        "att_rmse": float(np.sqrt(np.mean(datt ** 2))) if datt.size else math.nan,
        "att_max": float(datt.max()) if datt.size else math.nan,
        "thrust_peak": float(thr.max()),
        "thrust_sat_frac": float(np.mean(np.any((thr >= f_max - 1e-9) | (thr <= 1e-9), axis=1))),
        "finished": res["error"] is None,
    }


def lyapunov_decay_time(res: dict, fraction: float = 0.01) -> float:
    """First time after which ``V`` stays below ``fraction`` of its initial value (inf if never)."""
    V = res["lyapunov.V"]
    t = res["time"]
    if V.size == 0:
        return math.inf
    above = np.nonzero(V > fraction * V[0])[0]
    if above.size == 0:
        return float(t[0])
    k = above[-1] + 1
    return float(t[k]) if k < t.size else math.inf
