"""The reference FMU's plain-float path, ``ReferenceGenerator.sample_list``: floats only, and
the values the scenario table promises (checked against closed forms, not against itself)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavarm.core.paramtools import set_param
from uavarm.core.reference import EXAMPLE_WAYPOINTS_FILE, SCENARIOS, ReferenceGenerator, ReferenceParams


def _params(**values):
    p = ReferenceParams()
    for k, v in values.items():
        set_param(p, k, v)
    return p


CASES = [{"scenario": s.id} for s in SCENARIOS if s.name != "waypoints"] + [
    {"scenario": 6, "waypoints.file": EXAMPLE_WAYPOINTS_FILE},
]


@pytest.mark.parametrize("values", CASES, ids=lambda v: str(v["scenario"]))
def test_sample_list_is_24_plain_floats(values):
    gen = ReferenceGenerator(_params(**values))
    for t in np.linspace(-0.5, gen.scenario.t_end + 1.0, 301):
        got = gen.sample_list(float(t))
        assert len(got) == 24 and all(type(v) is float for v in got), t


def test_circle_after_its_ramp_is_the_closed_form():
    gen = ReferenceGenerator(_params(scenario=2))
    r, w, ramp = 0.3, 0.3 * math.pi, 2.0
    for t in (2.0, 3.7, 11.0, 19.5):
        ph = w * (t - 0.5 * ramp)  # the ramped phase lags the full rate by half the ramp
        y = gen.sample_list(t)
        assert y[0:3] == pytest.approx([r * math.cos(ph), r * math.sin(ph), 1.0], abs=1e-12)
        assert y[6:9] == pytest.approx([-r * w * math.sin(ph), r * w * math.cos(ph), 0.0], abs=1e-12)
        assert y[12:15] == pytest.approx([-r * w * w * math.cos(ph), -r * w * w * math.sin(ph), 0.0], abs=1e-12)
        assert y[18:24] == [0.0] * 6  # no wind, no force


def test_disturbances_appear_when_a_scenario_has_them():
    tower = ReferenceGenerator(_params(scenario=5))
    # Gust: 3 m/s along +y, at its peak from 16 s to 18 s, nothing before 15 s or after 19 s.
    assert tower.sample_list(17.0)[18:21] == pytest.approx([0.0, 3.0, 0.0], abs=1e-15)
    assert tower.sample_list(14.9)[18:21] == [0.0, 0.0, 0.0]
    assert tower.sample_list(19.5)[18:21] == [0.0, 0.0, 0.0]
    pushed = ReferenceGenerator(_params(scenario=2, **{"force.magnitude": 2.0, "force.t0": 0.5}))
    # Force: 2 N along +x, rise 0.5 s, hold 2 s.
    assert pushed.sample_list(2.0)[21:24] == pytest.approx([2.0, 0.0, 0.0], abs=1e-15)
    assert pushed.sample_list(0.4)[21:24] == [0.0, 0.0, 0.0]
    assert pushed.sample_list(2.0)[18:21] == [0.0, 0.0, 0.0]
