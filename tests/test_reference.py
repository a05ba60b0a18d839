"""Core tier: the reference trajectories, their derivatives, scenarios and waypoint files.

Run ``python tests/test_reference.py`` to print the time per sample of every scenario.
"""
from __future__ import annotations

import math
import os
import pickle
import sys

import numpy as np
import pytest
from scipy.integrate import quad

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

from uavarm.core.paramtools import ParameterError, iter_params, set_param  # noqa: E402
from uavarm.core.reference import (  # noqa: E402
    EXAMPLE_WAYPOINTS_FILE,
    PITCH_LIMIT,
    REF_OUTPUT_INFO,
    REF_OUTPUTS,
    REF_SLICES,
    SCENARIOS,
    ReferenceGenerator,
    ReferenceParams,
    RefSample,
    WaypointError,
    get_scenario,
    initial_pose,
    load_waypoints,
    pulse,
    quintic_blend,
    quintic_blend_integral,
    ramped_phase,
    reference,
    smooth_step,
    tower_phases,
    validate_reference_params,
)
from uavarm.core.rotation import euler_to_rot  # noqa: E402

DEG = math.pi / 180.0
HOME = np.array([0.0, 0.0, 0.55])
SCENARIO_NAMES = [s.name for s in SCENARIOS]


def make_params(name: str, **overrides) -> ReferenceParams:
    params = ReferenceParams()
    params.scenario = get_scenario(name).id
    if name == "waypoints":
        params.waypoints.file = EXAMPLE_WAYPOINTS_FILE
    for key, value in overrides.items():
        set_param(params, key, value)
    return params


def make(name: str, **overrides) -> ReferenceGenerator:
    return ReferenceGenerator(make_params(name, **overrides))


def example_rows() -> np.ndarray:
    """The example file's rows, read independently of the module's parser: shape (n, 7)."""
    with open(EXAMPLE_WAYPOINTS_FILE) as f:
        lines = [ln for ln in f if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines[0].replace(" ", "").strip() == "t,x,y,z,phi,theta,psi"
    return np.loadtxt(lines[1:], delimiter=",", ndmin=2)


# ---------------------------------------------------------------------------------------------
# Derivatives, rest, continuity
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_derivatives_match_central_differences(name):
    gen = make(name)
    h = 1e-5
    # An irrational step keeps the samples off the knots (where the jerk jumps) by far more than h.
    times = np.arange(-0.5, gen.scenario.t_end + 0.5, math.sqrt(2.0) / 50.0)
    pairs = (("p", "v"), ("euler", "euler_rate"), ("v", "a"), ("euler_rate", "euler_acc"))
    checked = 0
    for t in times:
        now, ahead, behind = gen.sample(t), gen.sample(t + h), gen.sample(t - h)
        for value, rate in pairs:
            fd = (getattr(ahead, value) - getattr(behind, value)) / (2.0 * h)
            analytic = getattr(now, rate)
            scale = max(1.0, float(np.max(np.abs(getattr(now, value)))),
                        float(np.max(np.abs(analytic))))
            np.testing.assert_allclose(analytic, fd, rtol=0.0, atol=1e-6 * scale,
                                       err_msg=f"{name}: d({value})/dt at t = {t}")
            checked += 1
    assert checked > 1000


@pytest.mark.parametrize(
    "name, p0, euler0",
    [
        ("hover", HOME, [0.0, 0.0, 0.0]),
        ("step", HOME, [0.0, 0.0, 0.0]),
        ("circle", [0.3, 0.0, 1.0], [0.0, 0.0, 0.0]),
        ("helix", [1.0, 0.0, 1.0], [0.0, 0.0, math.pi / 2]),
        ("wrist", HOME, [0.0, 0.0, 0.0]),
        ("tower", HOME, [0.0, 0.0, 0.0]),
        ("waypoints", HOME, [0.0, 0.0, 0.0]),
    ],
)
def test_starts_at_rest_at_the_documented_pose(name, p0, euler0):
    params = make_params(name)
    gen = ReferenceGenerator(params)
    for t in (-1.0, 0.0):
        r = gen.sample(t)
        np.testing.assert_allclose(r.p, p0, atol=1e-12)
        np.testing.assert_allclose(r.euler, euler0, atol=1e-12)
        for rate in (r.v, r.euler_rate, r.a, r.euler_acc, r.wind, r.f_ext):
            np.testing.assert_array_equal(rate, 0.0)
    p_e, euler_e = initial_pose(params)
    np.testing.assert_allclose(p_e, p0, atol=1e-12)
    np.testing.assert_allclose(euler_e, euler0, atol=1e-12)
    assert p_e.shape == euler_e.shape == (3,)


@pytest.mark.parametrize(
    "name, breaks",
    [
        ("step", [1.0, 2.0]),
        ("circle", [2.0]),
        ("helix", [2.0]),
        ("wrist", [1.0, 3.0, 4.0, 6.0, 7.0, 9.0, 10.0, 12.0, 13.0, 15.0, 16.0, 18.0]),
        ("tower", [1.0, 11.0, 14.0, 19.0, 22.0, 30.0]),
        ("waypoints", [0.0, 3.0, 6.0, 9.0, 12.0, 15.0, 18.0]),
    ],
)
def test_pose_velocity_and_acceleration_are_continuous_at_breaks(name, breaks):
    gen = make(name)
    eps = 1e-9
    for t in breaks:
        before, after = gen.sample_vector(t - eps), gen.sample_vector(t + eps)
        np.testing.assert_allclose(before, after, atol=1e-6, err_msg=f"{name} at t = {t}")


# ---------------------------------------------------------------------------------------------
# Scenario values
# ---------------------------------------------------------------------------------------------


def test_hover_holds_still():
    gen = make("hover")
    for t in np.linspace(0.0, 10.0, 11):
        r = gen.sample(t)
        np.testing.assert_array_equal(r.p, HOME)
        np.testing.assert_array_equal(r.to_vector()[3:], 0.0)


def test_step_reaches_the_target_and_is_symmetric():
    gen = make("step")
    for t in (0.0, 0.5, 1.0):
        np.testing.assert_allclose(gen.sample(t).p, HOME, atol=1e-15)
    for t in (2.0, 3.0, 10.0):
        r = gen.sample(t)
        np.testing.assert_allclose(r.p, [0.5, 0.0, 0.55], atol=1e-15)
        np.testing.assert_allclose(r.euler, [0.0, 0.0, 30 * DEG], atol=1e-15)
        np.testing.assert_array_equal(r.v, 0.0)
    mid = gen.sample(1.5)
    np.testing.assert_allclose(mid.p, [0.25, 0.0, 0.55], atol=1e-15)
    np.testing.assert_allclose(mid.euler[2], 15 * DEG, atol=1e-15)
    # Quintic peak speed: 15/8 * distance / duration, at mid-time, with zero acceleration.
    np.testing.assert_allclose(mid.v[0], 15.0 / 8.0 * 0.5, rtol=1e-12)
    np.testing.assert_allclose(mid.a[0], 0.0, atol=1e-12)


def test_circle_geometry_speed_and_phase():
    params = make_params("circle")
    gen = ReferenceGenerator(params)
    c = params.circle
    r_full = c.radius * c.rate
    np.testing.assert_allclose(gen.sample(0.0).p, [0.3, 0.0, 1.0], atol=1e-15)
    for t in np.linspace(0.0, 20.0, 81):
        r = gen.sample(t)
        np.testing.assert_allclose(np.hypot(r.p[0], r.p[1]), 0.3, rtol=1e-12)
        assert r.p[2] == 1.0 and r.v[2] == 0.0
        np.testing.assert_array_equal(r.euler, 0.0)
        # Phase = integral of the ramped rate, checked against numerical quadrature.
        phase, _ = quad(lambda w: c.rate * quintic_blend(w / c.ramp)[0], 0.0, t, limit=200,
                        epsabs=1e-13, points=[c.ramp] if t > c.ramp else None)
        np.testing.assert_allclose(r.p[:2], [0.3 * math.cos(phase), 0.3 * math.sin(phase)],
                                   atol=1e-10)
    for t in (2.0, 5.0, 13.7, 20.0):
        r = gen.sample(t)
        np.testing.assert_allclose(np.linalg.norm(r.v), r_full, rtol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(r.a), c.radius * c.rate**2, rtol=1e-12)
    # Half the rate is reached at half the ramp (the quintic blend is symmetric).
    np.testing.assert_allclose(np.linalg.norm(gen.sample(1.0).v), 0.5 * r_full, rtol=1e-12)


def test_helix_climbs_and_yaw_follows_the_tangent():
    params = make_params("helix")
    gen = ReferenceGenerator(params)
    h = params.helix
    for t in np.linspace(0.05, 20.0, 60):
        r = gen.sample(t)
        np.testing.assert_allclose(np.hypot(r.p[0], r.p[1]), 1.0, rtol=1e-12)
        climb, _ = quad(lambda w: h.climb * quintic_blend(w / h.ramp)[0], 0.0, t, limit=200,
                        epsabs=1e-13, points=[h.ramp] if t > h.ramp else None)
        np.testing.assert_allclose(r.p[2], 1.0 + climb, atol=1e-12)
        heading = math.atan2(r.v[1], r.v[0])
        np.testing.assert_allclose(math.remainder(r.euler[2] - heading, 2 * math.pi), 0.0,
                                   atol=1e-12)
        np.testing.assert_array_equal(r.euler[:2], 0.0)
    for t in (2.0, 10.0, 20.0):
        r = gen.sample(t)
        np.testing.assert_allclose(r.p[2], 1.0 + 0.1 * (t - 1.0), rtol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(r.v), math.hypot(1.0 * h.rate, 0.1), rtol=1e-12)
        np.testing.assert_allclose(r.euler_rate[2], 2 * math.pi / 10, rtol=1e-12)
    # Clockwise: the tangent lies 90 deg behind the radius.
    cw = make("helix", **{"helix.rate": -0.5})
    r = cw.sample(7.0)
    np.testing.assert_allclose(math.remainder(r.euler[2] - math.atan2(r.v[1], r.v[0]), 2 * math.pi),
                               0.0, atol=1e-12)


@pytest.mark.parametrize(
    "t, roll, pitch, yaw",
    [
        (0.5, 0, 0, 0),
        (3.0, 30, 0, 0),
        (3.9, 30, 0, 0),
        (6.5, 30, 30, 0),
        (9.5, -30, 30, 0),
        (12.5, -30, -30, 0),
        (15.5, 0, 0, 0),
        (18.0, 0, 0, 90),
        (19.0, 0, 0, 90),
    ],
)
def test_wrist_angles_at_the_hold_times(t, roll, pitch, yaw):
    r = make("wrist").sample(t)
    np.testing.assert_allclose(r.euler, np.array([roll, pitch, yaw]) * DEG, atol=1e-15)
    np.testing.assert_array_equal(r.p, HOME)
    for rate in (r.v, r.a, r.euler_rate, r.euler_acc):
        np.testing.assert_array_equal(rate, 0.0)


def test_wrist_position_never_moves():
    gen = make("wrist")
    for t in np.linspace(0.0, 19.0, 191):
        r = gen.sample(t)
        np.testing.assert_array_equal(r.p, HOME)
        np.testing.assert_array_equal(r.v, 0.0)


def test_tower_reaches_the_bulb_tilted_and_holds_through_the_gust():
    params = make_params("tower")
    gen = ReferenceGenerator(params)
    phases = tower_phases(params)
    assert phases["hold"] == (14.0, 19.0) and phases["gust"] == (15.0, 19.0)
    assert gen.t_last == 30.0
    axis_tilted = np.array([math.sin(60 * DEG), 0.0, -math.cos(60 * DEG)])
    for t in np.linspace(14.0, 19.0, 26):
        r = gen.sample(t)
        np.testing.assert_allclose(r.p, [3.0, 0.0, 8.0], atol=1e-12)
        np.testing.assert_allclose(r.euler, [0.0, -60 * DEG, 0.0], atol=1e-12)
        # The tool axis is -z of the EE frame.
        np.testing.assert_allclose(euler_to_rot(r.euler) @ [0.0, 0.0, -1.0], axis_tilted,
                                   atol=1e-12)
        np.testing.assert_array_equal(r.v, 0.0)
    # Stand-off: 0.3 m back along the tilted tool axis, tool still pointing down.
    r = gen.sample(11.0)
    np.testing.assert_allclose(r.p, np.array([3.0, 0.0, 8.0]) - 0.3 * axis_tilted, atol=1e-12)
    np.testing.assert_allclose(r.euler, 0.0, atol=1e-15)
    # Gust: 3 m/s along +y at its peak, zero outside, half at mid-rise and mid-fall.
    for t in (16.0, 17.0, 18.0):
        np.testing.assert_allclose(gen.sample(t).wind, [0.0, 3.0, 0.0], atol=1e-15)
    for t in (15.5, 18.5):
        np.testing.assert_allclose(gen.sample(t).wind, [0.0, 1.5, 0.0], atol=1e-12)
    for t in (0.0, 10.0, 14.9, 15.0, 19.0, 25.0, 30.0):
        np.testing.assert_array_equal(gen.sample(t).wind, 0.0)
    # Back at the start, level, at rest.
    for t in (30.0, 31.0):
        r = gen.sample(t)
        np.testing.assert_allclose(r.p, HOME, atol=1e-12)
        np.testing.assert_array_equal(r.to_vector()[3:], 0.0)


def test_tower_speeds_and_accelerations_are_sane():
    gen = make("tower")
    samples = [gen.sample(t) for t in np.arange(0.0, 30.0, 0.01)]
    v_max = max(np.linalg.norm(r.v) for r in samples)
    a_max = max(np.linalg.norm(r.a) for r in samples)
    assert 1.0 < v_max <= 2.5 and a_max <= 2.0
    assert all(np.all(r.f_ext == 0.0) for r in samples)
    assert max(abs(r.euler[1]) for r in samples) == pytest.approx(60 * DEG, rel=1e-12)


def test_force_pulse_is_shaped_by_its_parameters():
    gen = make("hover", **{"force.magnitude": 2.0, "force.dir.x": 0.0, "force.dir.z": -5.0})
    np.testing.assert_array_equal(gen.sample(4.9).f_ext, 0.0)
    np.testing.assert_allclose(gen.sample(5.25).f_ext, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(gen.sample(6.0).f_ext, [0.0, 0.0, -2.0], atol=1e-15)
    np.testing.assert_allclose(gen.sample(7.75).f_ext, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_array_equal(gen.sample(8.0).f_ext, 0.0)
    np.testing.assert_array_equal(gen.sample(6.0).wind, 0.0)


def test_waypoints_pass_through_every_row_and_hold_outside():
    rows = example_rows()
    assert len(rows) >= 5
    gen = make("waypoints")
    assert gen.t_last == rows[-1, 0]
    for row in rows:
        r = gen.sample(row[0])
        np.testing.assert_allclose(np.concatenate([r.p, r.euler]), row[1:], atol=1e-12)
        for rate in (r.v, r.a, r.euler_rate, r.euler_acc):
            np.testing.assert_allclose(rate, 0.0, atol=1e-12)
    np.testing.assert_allclose(gen.sample(rows[-1, 0] + 5.0).p, rows[-1, 1:4], atol=1e-15)
    # Halfway between two rows the quintic is at the mean of the two poses.
    mid = gen.sample(0.5 * (rows[2, 0] + rows[3, 0]))
    np.testing.assert_allclose(np.concatenate([mid.p, mid.euler]),
                               0.5 * (rows[2, 1:] + rows[3, 1:]), atol=1e-12)


def test_waypoint_columns_in_any_order_with_trailing_comments(tmp_path):
    path = tmp_path / "shuffled.csv"
    path.write_text("psi, t ,x,y,z,phi,theta  # header\n0,0,1,2,3,0,0\n\n"
                    "0.5,4,1,2,3,0.1,-0.2 # turn\n")
    wp = load_waypoints(str(path))
    np.testing.assert_array_equal(wp.t, [0.0, 4.0])
    np.testing.assert_array_equal(wp.pose[1], [1.0, 2.0, 3.0, 0.1, -0.2, 0.5])


def test_waypoints_relative_file_uses_base_dir(tmp_path):
    (tmp_path / "wp.csv").write_text("t,x,y,z,phi,theta,psi\n0,1,2,3,0,0,0\n2,1,2,4,0,0,0.5\n")
    params = make_params("waypoints", **{"waypoints.file": "wp.csv"})
    gen = ReferenceGenerator(params, base_dir=str(tmp_path))
    np.testing.assert_allclose(gen.sample(1.0).p, [1.0, 2.0, 3.5])
    np.testing.assert_allclose(gen.waypoints.t, [0.0, 2.0])


# ---------------------------------------------------------------------------------------------
# Malformed waypoint files
# ---------------------------------------------------------------------------------------------

HEADER = "t,x,y,z,phi,theta,psi"
ROW0 = "0,0,0,0.55,0,0,0"


@pytest.mark.parametrize(
    "text, line, fragment",
    [
        ("t,x,y,z,phi,theta\n0,0,0,0,0,0\n1,0,0,0,0,0\n", 1, "missing column 'psi'"),
        ("t,x,y,z,phi,theta,psi,w\n", 1, "unknown column 'w'"),
        ("t,x,x,z,phi,theta,psi\n", 1, "appears twice"),
        (f"# comment\n\n{HEADER}\n{ROW0}\n1,abc,0,0,0,0,0\n", 5, "'abc' is not a number"),
        (f"{HEADER}\n{ROW0}\n1,0,0,,0,0,0\n", 3, "is not a number"),
        (f"{HEADER}\n{ROW0}\n1,0,nan,0,0,0,0\n", 3, "not finite"),
        (f"{HEADER}\n{ROW0}\n1,0,0,inf,0,0,0\n", 3, "not finite"),
        (f"{HEADER}\n{ROW0}\n\n# same time\n0,1,0,0,0,0,0\n", 5, "not greater than"),
        (f"{HEADER}\n{ROW0}\n2,1,0,0,0,0,0\n1,1,0,0,0,0,0\n", 4, "not greater than"),
        (f"{HEADER}\n{ROW0}\n# only one row\n", 3, "at least 2 waypoints"),
        (f"{HEADER}\n", 1, "at least 2 waypoints"),
        ("# nothing but a comment\n\n", 2, "no header"),
        ("", 1, "no header"),
        (f"{HEADER}\n{ROW0}\n1,0,0,0,0,0\n", 3, "expected 7 values"),
        (f"{HEADER}\n{ROW0}\n1,0,0,0,0,{86 * DEG},0\n", 3, "within 5 deg of +-90 deg"),
        (f"{HEADER}\n{ROW0}\n1,0,0,0,0,{-88 * DEG},0\n", 3, "within 5 deg of +-90 deg"),
        # bounded reading: a line of more than 1024 characters, even a comment, is refused
        (f"{HEADER}\n{ROW0}\n#{'-' * 1023}\n#{'-' * 1024}\n", 4, "the line is longer than 1024 characters"),
        (f"{HEADER}\n{ROW0}\n1_0,0,0,0,0,0,0\n2_,0,0,0,0,0,0\n", 4, "'2_' is not a number"),
    ],
)
def test_malformed_waypoint_file_names_file_line_and_problem(tmp_path, text, line, fragment):
    path = tmp_path / "bad_waypoints.csv"
    path.write_text(text)
    params = make_params("waypoints", **{"waypoints.file": str(path)})
    for attempt in (lambda: load_waypoints(str(path)), lambda: ReferenceGenerator(params),
                    lambda: validate_reference_params(params)):
        with pytest.raises(WaypointError) as info:
            attempt()
        message = str(info.value)
        assert "bad_waypoints.csv" in message
        assert f"line {line}:" in message
        assert fragment in message
        assert info.value.line == line
        assert isinstance(info.value, ParameterError) and isinstance(info.value, ValueError)


def test_missing_waypoint_file_and_empty_name(tmp_path):
    missing = tmp_path / "no_such_file.csv"
    with pytest.raises(WaypointError, match="no_such_file.csv.*cannot read"):
        ReferenceGenerator(make_params("waypoints", **{"waypoints.file": str(missing)}))
    with pytest.raises(ParameterError, match="waypoints.file is empty"):
        ReferenceGenerator(make_params("waypoints", **{"waypoints.file": ""}))
    # The file is only needed by the waypoint scenario.
    validate_reference_params(make_params("tower", **{"waypoints.file": str(missing)}))


def test_waypoint_files_are_read_within_bounds(tmp_path):
    import uavarm.core.reference as ref

    rows = tmp_path / "rows.csv"
    rows.write_text(HEADER + "\n" + "".join(f"{k},0,0,0,0,0,0\n" for k in range(ref.WAYPOINT_MAX_ROWS + 1)))
    with pytest.raises(WaypointError, match=f"line {ref.WAYPOINT_MAX_ROWS + 2}: more than 100000 waypoints"):
        load_waypoints(str(rows))
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(ref.WAYPOINT_MAX_BYTES + 1)
    with pytest.raises(WaypointError, match="big.csv: the file is larger than 67108864 bytes") as info:
        load_waypoints(str(big))
    assert info.value.line is None
    # a BOM is dropped, the line breaks of str.splitlines count, bad bytes are named
    text = tmp_path / "crlf.csv"
    text.write_bytes(b"\xef\xbb\xbf" + f"{HEADER}\r\n{ROW0}\r1,0,0,0,0,0,0\x0c2,0,0,0,0,0,0".encode())
    assert load_waypoints(str(text)).t.tolist() == [0.0, 1.0, 2.0]
    text.write_bytes(f"{HEADER}\n{ROW0}\n".encode() + b"\xe2\x82")
    with pytest.raises(WaypointError, match=r"not a UTF-8 text file \(unexpected end of data\)"):
        load_waypoints(str(text))


def test_pitch_exactly_at_the_limit_is_accepted(tmp_path):
    path = tmp_path / "edge.csv"
    path.write_text(f"{HEADER}\n{ROW0}\n1,0,0,0,0,{PITCH_LIMIT!r},0\n")
    assert load_waypoints(str(path)).pose[1, 4] == PITCH_LIMIT


# ---------------------------------------------------------------------------------------------
# Parameters and validation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, value",
    [
        ("scenario", 7),
        ("scenario", -1),
        ("circle.radius", -0.3),
        ("circle.ramp", 0.0),
        ("helix.radius", 0.0),
        ("helix.ramp", -2.0),
        ("step.T", 0.0),
        ("step.t0", -1.0),
        ("wrist.move", 0.0),
        ("wrist.hold", -0.5),
        ("wrist.pitch", 86 * DEG),
        ("wrist.pitch", -89 * DEG),
        ("tower.tilt", 88 * DEG),
        ("tower.fly", 0.0),
        ("tower.standoff", -0.1),
        ("tower.gust.rise", 0.0),
        ("tower.gust.speed", -3.0),
        ("hover.p.x", math.nan),
        ("circle.center.z", math.inf),
        ("force.fall", 0.0),
    ],
)
def test_nonsense_parameters_are_refused_by_name(name, value):
    params = ReferenceParams()
    set_param(params, name, value)
    with pytest.raises(ParameterError, match=f"parameter {name} ="):
        validate_reference_params(params)
    with pytest.raises(ParameterError, match=f"parameter {name} ="):
        ReferenceGenerator(params)


def test_zero_direction_is_refused_only_when_used():
    params = ReferenceParams()
    for c in "xyz":
        set_param(params, f"force.dir.{c}", 0.0)
    validate_reference_params(params)  # no force: direction unused
    params.force.magnitude = 1.0
    with pytest.raises(ParameterError, match="force.dir"):
        validate_reference_params(params)
    params = ReferenceParams()
    params.tower.gust.dir.y = 0.0
    with pytest.raises(ParameterError, match="tower.gust.dir"):
        validate_reference_params(params)
    params.tower.gust.speed = 0.0  # no gust: direction unused
    np.testing.assert_array_equal(ReferenceGenerator(params).sample(17.0).wind, 0.0)


# The tower's gust peaks over 16-18 s, the force pulse (t0 5 s, rise 0.5 s) over 5.5-7.5 s.
DIRECTIONS = [("tower.gust.dir", "tower.gust.speed", "wind", 17.0), ("force.dir", "force.magnitude", "f_ext", 6.0)]


@pytest.mark.parametrize("prefix, amount, field, t_peak", DIRECTIONS, ids=[d[0] for d in DIRECTIONS])
@pytest.mark.parametrize("size", [5.99e307, 1.7976931348623157e308, 1e200, 1e-200, 5e-324])
def test_a_huge_or_tiny_direction_is_normalised(prefix, amount, field, t_peak, size):
    # The fuzzer's case: tower.gust.dir.x = 5.99e307, whose sum of squares overflows (the norm
    # was inf, the direction NaN at a speed that makes speed * x overflow, and wind.x NaN with
    # fmi2OK); a tiny direction's squares underflow (it was refused as the zero vector).
    for xyz, want in (((size, 0.0, 0.0), [4.0, 0.0, 0.0]), ((0.0, -size, 0.0), [0.0, -4.0, 0.0]),
                      ((size, size, 0.0), [4.0 / math.sqrt(2.0), 4.0 / math.sqrt(2.0), 0.0])):
        params = make_params("tower", **{amount: 4.0})
        for c, v in zip("xyz", xyz):
            set_param(params, f"{prefix}.{c}", v)
        validate_reference_params(params)
        gen = ReferenceGenerator(params)
        for t in (0.0, 5.75, t_peak, 18.5, 40.0):
            assert np.isfinite(gen.sample_vector(t)).all(), (xyz, t)
        np.testing.assert_allclose(getattr(gen.sample(t_peak), field), want, rtol=1e-15, atol=0.0)


def test_an_ordinary_direction_gives_the_bits_of_the_plain_norm():
    # The robust normalisation changes nothing where the plain one neither overflows nor underflows.
    from uavarm.core.reference import _DI

    rng = np.random.default_rng(7)
    for trial in range(300):
        x, y, z = (float(v) for v in rng.uniform(-10.0, 10.0, 3) * 10.0 ** rng.integers(-100, 100))
        amount = float(rng.uniform(0.0, 20.0) * 10.0 ** rng.integers(-50, 50))
        params = make_params("tower", **{"tower.gust.speed": amount, "force.magnitude": amount})
        for prefix in ("tower.gust.dir", "force.dir"):
            for c, v in zip("xyz", (x, y, z)):
                set_param(params, f"{prefix}.{c}", v)
        d = ReferenceGenerator(params)._dist
        n = math.sqrt(x * x + y * y + z * z)
        want = [amount * x / n, amount * y / n, amount * z / n]
        for part in ("gust", "force"):
            got = d[_DI[f"{part}_x"]:_DI[f"{part}_x"] + 3]
            assert [v.hex() for v in got] == [v.hex() for v in want], (trial, part, x, y, z, amount)


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_defaults_are_valid(name):
    validate_reference_params(make_params(name))


def test_parameter_names_defaults_and_metadata():
    infos = {p.name: p for p in iter_params(ReferenceParams())}
    expected = {
        "scenario": 5,
        "waypoints.file": "",
        "hover.p.z": 0.55,
        "step.dx": 0.5,
        "step.dpsi": 30 * DEG,
        "step.t0": 1.0,
        "step.T": 1.0,
        "circle.radius": 0.3,
        "circle.rate": 0.3 * math.pi,
        "circle.center.z": 1.0,
        "circle.ramp": 2.0,
        "helix.radius": 1.0,
        "helix.climb": 0.1,
        "helix.rate": 2 * math.pi / 10,
        "helix.ramp": 2.0,
        "wrist.roll": 30 * DEG,
        "wrist.yaw": 90 * DEG,
        "tower.bulb.x": 3.0,
        "tower.bulb.z": 8.0,
        "tower.tilt": 60 * DEG,
        "tower.hold": 5.0,
        "tower.gust.speed": 3.0,
        "tower.gust.dir.y": 1.0,
        "tower.gust.rise": 1.0,
        "tower.gust.hold": 2.0,
        "tower.gust.fall": 1.0,
        "force.magnitude": 0.0,
    }
    for name, value in expected.items():
        assert infos[name].value == pytest.approx(value) if not isinstance(value, str) else \
            infos[name].value == value, name
    assert infos["scenario"].type is int and infos["waypoints.file"].type is str
    for p in infos.values():
        assert p.unit and p.description, p.name
        assert all(part.isidentifier() for part in p.name.split(".")), p.name
    assert infos["circle.rate"].unit == "rad/s" and infos["tower.bulb.x"].unit == "m"
    # Parameter trees are plain data: they survive pickling (e.g. to worker processes).
    params = make_params("circle", **{"circle.radius": 0.7})
    assert pickle.loads(pickle.dumps(params)) == params


def test_scenario_table():
    assert [s.id for s in SCENARIOS] == list(range(7))
    assert SCENARIO_NAMES == ["hover", "step", "circle", "helix", "wrist", "tower", "waypoints"]
    assert [s.t_end for s in SCENARIOS[:6]] == [10.0, 10.0, 20.0, 20.0, 19.0, 30.0]
    assert all(s.step == 0.001 and s.description for s in SCENARIOS)
    assert [s.t_measure for s in SCENARIOS] == [5.0, 5.0, 5.0, 5.0, 1.0, 5.0, 5.0]
    assert get_scenario("tower") is get_scenario(5)
    with pytest.raises(KeyError, match="unknown scenario"):
        get_scenario("loop")


# ---------------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------------


def test_output_names_units_and_slices():
    assert len(REF_OUTPUTS) == len(set(REF_OUTPUTS)) == 24
    assert set(REF_OUTPUT_INFO) == set(REF_OUTPUTS)
    # The controller's input names (docs/model.md, "FMU interfaces") and the plant's disturbance inputs.
    for name in ("ref.p.x", "ref.euler.theta", "ref.v.z", "ref.euler_rate.psi", "ref.a.y",
                 "ref.euler_acc.phi", "wind.x", "F_ext.z"):
        assert name in REF_OUTPUTS
    assert REF_OUTPUT_INFO["ref.a.x"][0] == "m/s2" and REF_OUTPUT_INFO["F_ext.y"][0] == "N"
    assert REF_OUTPUT_INFO["ref.euler_rate.phi"][0] == "rad/s"
    gen = make("helix")
    vec = gen.sample_vector(7.3)
    r = gen.sample(7.3)
    assert vec.shape == (24,)
    for field, arr in zip(RefSample._fields, r):
        assert arr.shape == (3,)
        np.testing.assert_array_equal(vec[REF_SLICES[field]], arr)
    np.testing.assert_array_equal(vec[REF_OUTPUTS.index("ref.euler.psi")], r.euler[2])
    np.testing.assert_array_equal(vec[REF_OUTPUTS.index("ref.v.y")], r.v[1])
    np.testing.assert_array_equal(r.to_vector(), vec)
    np.testing.assert_array_equal(reference(7.3, make_params("helix")).to_vector(), vec)


# ---------------------------------------------------------------------------------------------
# Smoothing helpers
# ---------------------------------------------------------------------------------------------


def test_quintic_blend_and_its_integral():
    assert quintic_blend(0.0) == (0.0, 0.0, 0.0) and quintic_blend(1.0) == (1.0, 0.0, 0.0)
    assert quintic_blend(-3.0) == (0.0, 0.0, 0.0) and quintic_blend(4.0) == (1.0, 0.0, 0.0)
    assert quintic_blend(0.5)[0] == 0.5
    h = 1e-6
    for u in np.linspace(0.01, 0.99, 33):
        s, ds, dds = quintic_blend(u)
        assert 0.0 < s < 1.0 and ds > 0.0
        ahead, behind = quintic_blend(u + h), quintic_blend(u - h)
        np.testing.assert_allclose(ds, (ahead[0] - behind[0]) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(dds, (ahead[1] - behind[1]) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(s, 1.0 - quintic_blend(1.0 - u)[0], atol=1e-15)
    for u in (0.0, 0.3, 0.5, 1.0, 2.5):
        integral, _ = quad(lambda w: quintic_blend(w)[0], 0.0, u)
        np.testing.assert_allclose(quintic_blend_integral(u), integral, atol=1e-13)
    s, ds, dds = smooth_step(2.0, 1.0, 2.0)
    assert (s, ds, dds) == (0.5, quintic_blend(0.5)[1] / 2.0, 0.0)
    S, dS, ddS = ramped_phase(5.0, 2.0)
    assert (S, dS, ddS) == (4.0, 1.0, 0.0)


def test_pulse_shape():
    assert pulse(0.0, 1.0, 1.0, 2.0, 1.0) == 0.0
    assert pulse(1.5, 1.0, 1.0, 2.0, 1.0) == pytest.approx(0.5)
    assert pulse(2.0, 1.0, 1.0, 2.0, 1.0) == 1.0 == pulse(4.0, 1.0, 1.0, 2.0, 1.0)
    assert pulse(4.5, 1.0, 1.0, 2.0, 1.0) == pytest.approx(0.5)
    assert pulse(5.0, 1.0, 1.0, 2.0, 1.0) == 0.0 == pulse(9.0, 1.0, 1.0, 2.0, 1.0)
    values = [pulse(t, 1.0, 1.0, 2.0, 1.0) for t in np.linspace(0.0, 6.0, 601)]
    assert max(np.abs(np.diff(values))) < 0.02  # smooth, no jump


# ---------------------------------------------------------------------------------------------
# Benchmark (prints numbers; run this file as a script)
# ---------------------------------------------------------------------------------------------


def _benchmark() -> None:
    import timeit

    for name in SCENARIO_NAMES:
        gen = make(name)
        times = np.linspace(0.0, gen.scenario.t_end, 1000).tolist()
        calls = 20 * len(times)
        sample = timeit.timeit(lambda: [gen.sample(t) for t in times], number=20) / calls
        vector = timeit.timeit(lambda: [gen.sample_vector(t) for t in times], number=20) / calls
        print(f"{name:10s} sample(t) {sample * 1e6:6.2f} us   "
              f"sample_vector(t) {vector * 1e6:6.2f} us")


if __name__ == "__main__":
    _benchmark()
