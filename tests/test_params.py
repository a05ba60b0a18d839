"""Parameter defaults against docs/model.md ("Parameters"), metadata, and validation of bad values."""
from __future__ import annotations

import math
import re

import pytest

from uavarm.core.params import ModelParams, PlantParams, validate_model_params, validate_plant_params
from uavarm.core.paramtools import ParameterError, iter_params, set_param

# docs/model.md, "Parameters", copied literally: name -> (default, unit).
MODEL_MD_TABLE = {
    "g": (9.81, "m/s2"),
    "body.m": (1.5, "kg"),
    "body.I.xx": (0.015, "kg.m2"),
    "body.I.yy": (0.015, "kg.m2"),
    "body.I.zz": (0.028, "kg.m2"),
    "arm.d0": (0.05, "m"),
    "arm.l1": (0.15, "m"),
    "arm.c1": (0.075, "m"),
    "arm.m1": (0.15, "kg"),
    "arm.I1.xx": (2.8125e-4, "kg.m2"),
    "arm.I1.yy": (2.8125e-4, "kg.m2"),
    "arm.I1.zz": (7.5e-6, "kg.m2"),
    "arm.l2": (0.25, "m"),
    "arm.c2": (0.125, "m"),
    "arm.m2": (0.10, "kg"),
    "arm.I2.xx": (5.2083e-4, "kg.m2"),
    "arm.I2.yy": (5.2083e-4, "kg.m2"),
    "arm.I2.zz": (5.0e-6, "kg.m2"),
    "arm.friction": (0.01, "N.m.s/rad"),
    "arm.tau_max": (5.0, "N.m"),
    "payload.m": (0.0, "kg"),
    "drag.lin.x": (0.25, "N.s/m"),
    "drag.lin.y": (0.25, "N.s/m"),
    "drag.lin.z": (0.30, "N.s/m"),
    "drag.rot.x": (0.01, "N.m.s/rad"),
    "drag.rot.y": (0.01, "N.m.s/rad"),
    "drag.rot.z": (0.01, "N.m.s/rad"),
    "rotor.L": (0.215, "m"),
    "rotor.kappa": (0.016, "m"),
    "rotor.f_max": (10.0, "N"),
    "rotor.tau_m": (0.0, "s"),
    "solver.h_max": (1e-3, "s"),
    # hover at p = [0, 0, 1], level, q = 0, at rest
    "init.p.x": (0.0, "m"),
    "init.p.y": (0.0, "m"),
    "init.p.z": (1.0, "m"),
    "init.euler.phi": (0.0, "rad"),
    "init.euler.theta": (0.0, "rad"),
    "init.euler.psi": (0.0, "rad"),
    "init.v.x": (0.0, "m/s"),
    "init.v.y": (0.0, "m/s"),
    "init.v.z": (0.0, "m/s"),
    "init.omega.x": (0.0, "rad/s"),
    "init.omega.y": (0.0, "rad/s"),
    "init.omega.z": (0.0, "rad/s"),
    "init.q1": (0.0, "rad"),
    "init.q2": (0.0, "rad"),
    "init.dq1": (0.0, "rad/s"),
    "init.dq2": (0.0, "rad/s"),
}

# The rotor aerodynamics (docs/model.md, "Rotor aerodynamics"): the plant's alone, all zero.
MODEL_MD_TABLE.update({
    "rotor.k_eta": (0.0, "N.s2/rad2"), "rotor.radius": (0.0, "m"), "aero.k_d": (0.0, "kg/rad"),
    "aero.k_z": (0.0, "kg/rad"), "aero.k_h": (0.0, "kg/m"), "aero.k_flap": (0.0, "kg.m/rad"),
    "aero.c_D.x": (0.0, "N.s2/m2"), "aero.c_D.y": (0.0, "N.s2/m2"), "aero.c_D.z": (0.0, "N.s2/m2"),
    "aero.ground.z": (0.0, "m"),
})
PLANT_ONLY = ("solver.", "init.", "aero.", "rotor.k_eta", "rotor.radius")
MODEL_ONLY = {n for n in MODEL_MD_TABLE if not n.startswith(PLANT_ONLY)}


def _plant(**changes) -> PlantParams:
    p = PlantParams()
    for name, value in changes.items():
        set_param(p, name, value)
    return p


def test_plant_parameter_names_are_model_md_table():
    names = [i.name for i in iter_params(PlantParams())]
    assert len(names) == len(set(names))
    assert set(names) == set(MODEL_MD_TABLE)
    assert {i.name for i in iter_params(ModelParams())} == MODEL_ONLY


@pytest.mark.parametrize("name", list(MODEL_MD_TABLE))
def test_default_and_unit_match_model_md(name):
    info = {i.name: i for i in iter_params(PlantParams())}[name]
    value, unit = MODEL_MD_TABLE[name]
    assert info.value == value, f"{name}: default {info.value!r}, the model document says {value!r}"
    assert info.unit == unit, f"{name}: unit {info.unit!r}, the model document says {unit!r}"
    assert isinstance(info.value, float)


def test_every_parameter_has_unit_and_description():
    for info in iter_params(PlantParams()):
        assert info.unit.strip(), info.name
        assert info.description.strip(), info.name
    # Descriptions tell parameters apart (no copy-paste of one text over a whole group).
    descs = [i.description for i in iter_params(PlantParams())]
    assert len(set(descs)) == len(descs)


def test_defaults_are_valid():
    validate_plant_params(PlantParams())
    validate_model_params(ModelParams())


def test_borderline_values_are_accepted():
    # A CoM at the link's end, a flat-plate inertia (xx + yy == zz), zero drag and zero payload.
    p = _plant(**{"arm.c2": 0.25, "arm.I1.zz": 2 * 2.8125e-4, "drag.lin.x": 0.0,
                  "drag.rot.z": 0.0, "payload.m": 0.0, "solver.h_max": 1e-4})
    validate_plant_params(p)


BAD = [
    ("body.m", 0.0),
    ("body.m", -1.5),
    ("arm.l1", 0.0),
    ("arm.l1", -0.15),
    ("arm.l2", 0.0),
    ("arm.m2", -0.1),
    ("arm.c2", 0.26),       # beyond arm.l2 = 0.25
    ("arm.c1", -0.01),
    ("arm.I1.zz", 6.0e-4),  # > xx + yy = 5.625e-4
    ("arm.I1.xx", 3.0e-4),  # > yy + zz = 2.8875e-4
    ("arm.I2.yy", 0.0),
    ("body.I.zz", 0.031),   # > xx + yy = 0.030
    ("drag.lin.x", -0.25),
    ("drag.lin.z", -1e-6),
    ("drag.rot.y", -0.01),
    ("arm.friction", -0.01),
    ("payload.m", -0.2),
    ("arm.m1", math.nan),
    ("body.I.yy", math.nan),
    ("drag.rot.x", math.nan),
    ("rotor.kappa", math.inf),
    ("solver.h_max", 0.0),
    ("solver.h_max", -1e-3),
    ("solver.h_max", math.nan),
]


@pytest.mark.parametrize("name,value", BAD, ids=[f"{n}={v}" for n, v in BAD])
def test_bad_value_raises_naming_the_parameter(name, value):
    p = _plant(**{name: value})
    with pytest.raises(ParameterError, match=re.escape(name)):
        validate_plant_params(p)
    assert issubclass(ParameterError, ValueError)


@pytest.mark.parametrize("name,value", [b for b in BAD if not b[0].startswith("solver.")])
def test_model_validation_also_refuses(name, value):
    p = ModelParams()
    set_param(p, name, value)
    with pytest.raises(ParameterError, match=re.escape(name)):
        validate_model_params(p)
