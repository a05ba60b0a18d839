"""End-effector reference trajectories and scenario disturbances (docs/model.md, "Scenarios").

Each scenario is an analytic EE pose ``[p (3), euler (3)]`` with exact first and second time
derivatives, plus the scenario's wind and external force. The pythonfmu UAVARMReference FMU
only unpacks parameters, calls :meth:`ReferenceGenerator.sample_list` and copies the result to
the outputs named in :data:`REF_OUTPUTS`.

The arithmetic is written once, on scalars (:mod:`.scalar`: ``select`` instead of an ``if`` on
data): :func:`reference_setup` (parameters -> every scenario's constants), :func:`segment_data`
and :func:`segment_sample` (the quintic between two knots), :func:`circular_sample`,
:func:`disturbances_sample` and the rules :data:`PARAM_RULES`. The generator runs them on
floats; :func:`kernel_sources` traces them into the C of the native Reference FMU
(fmu_src/native/reference.c, with :func:`native_tables`), which therefore gives the same bits.
What is structure rather than arithmetic (which constants a scenario uses, :func:`kept_knots`,
the knot lookup) is written here and in reference.c, and tests/test_reference_native.py holds
the two together. The waypoint parser has its C twin too (fmu_src/native/waypoints.c).

Design choices (written down here and in docs/model.md, "Scenarios"):

- Pose paths are piecewise quintic ("minimum jerk", rest to rest) between pose knots, so every
  scenario except circle and helix is one :class:`_PoseKnots` table. Euler angles are blended
  component-wise and never wrapped (a continuous yaw keeps the derivatives continuous).
- Circle and helix ramp their angular rate from 0 with a quintic blend; the phase is the
  closed-form integral of the ramped rate, so position, velocity and acceleration are exact and
  start at rest. The helix climb uses the same ramp.
- The tool axis is ``-z`` of the EE frame; the tower scenario tilts it by EE pitch
  ``theta = -tower.tilt`` towards ``+x`` of the EE yaw frame. Its timeline is documented at
  :class:`TowerParams`.
- The generator copies the parameters when it is built; build a new one after changing them.
"""
from __future__ import annotations

import bisect
import functools
import io
import math
import os
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional, Sequence

import numpy as np

from . import scalar
from .paramtools import ParameterError, group, iter_params, param, vector

# Refuse references whose EE pitch comes closer than this to +-90 deg, where ZYX Euler angles
# (and the controller's reference derivatives expressed in them) are singular.
PITCH_MARGIN = math.radians(5.0)
PITCH_LIMIT = 0.5 * math.pi - PITCH_MARGIN

# Every scenario parks the EE here at t = 0: arm hanging 0.45 m below a UAV at 1 m.
_HOME = (0.0, 0.0, 0.55)

# The bundled example for scenario 6 (``waypoints.file``).
EXAMPLE_WAYPOINTS_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data",
                                      "waypoints_example.csv")
# The same file as the Reference FMU finds it: relative to its resources folder.
EXAMPLE_WAYPOINTS_RELATIVE = "uavarm_core/data/waypoints_example.csv"


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------

def _vec(name: str, keys: Sequence[str], defaults: Sequence[float], unit: str, what: str):
    return vector(name, tuple(keys), tuple(defaults), unit, what, __name__)


_XYZ = ("x", "y", "z")

HoverPoint = _vec("HoverPoint", _XYZ, _HOME, "m", "hover EE position in W")
StepStart = _vec("StepStart", _XYZ, _HOME, "m", "step EE start position in W")
CircleCenter = _vec("CircleCenter", _XYZ, (0.0, 0.0, 1.0), "m", "circle centre in W")
HelixCenter = _vec("HelixCenter", _XYZ, (0.0, 0.0, 1.0), "m",
                   "helix axis point at the start height in W")
WristPoint = _vec("WristPoint", _XYZ, _HOME, "m", "wrist EE position (held) in W")
TowerStart = _vec("TowerStart", _XYZ, _HOME, "m", "tower EE start and end position in W")
TowerBulb = _vec("TowerBulb", _XYZ, (3.0, 0.0, 8.0), "m", "tower bulb (tool contact) position in W")
GustDirection = _vec("GustDirection", _XYZ, (0.0, 1.0, 0.0), "1",
                     "tower gust direction in W (normalised)")
ForceDirection = _vec("ForceDirection", _XYZ, (1.0, 0.0, 0.0), "1",
                      "external force direction in W (normalised)")
SteadyWind = _vec("SteadyWind", _XYZ, (0.0, 0.0, 0.0), "m/s",
                  "steady wind velocity in W, added to the scenario's own wind")


@dataclass
class HoverParams:
    """Hover: hold one EE pose."""

    p: HoverPoint = group(HoverPoint)
    psi: float = param(0.0, "rad", "hover EE yaw")


@dataclass
class StepParams:
    """Step: a quintic step of the EE position and yaw."""

    p0: StepStart = group(StepStart)
    dx: float = param(0.5, "m", "step of the EE position along x of W")
    dy: float = param(0.0, "m", "step of the EE position along y of W")
    dz: float = param(0.0, "m", "step of the EE position along z of W")
    dpsi: float = param(math.radians(30.0), "rad", "step of the EE yaw")
    t0: float = param(1.0, "s", "start time of the step")
    T: float = param(1.0, "s", "duration of the quintic step")


@dataclass
class CircleParams:
    """Circle: the EE on a horizontal circle, its angular rate ramped up from rest."""

    radius: float = param(0.3, "m", "circle radius")
    rate: float = param(0.3 * math.pi, "rad/s", "full angular rate (positive = counter-clockwise)")
    center: CircleCenter = group(CircleCenter)
    ramp: float = param(2.0, "s", "time of the quintic ramp of the angular rate from 0")


@dataclass
class HelixParams:
    """Helix: the EE on a climbing helix, its angular rate and climb ramped up from rest."""

    radius: float = param(1.0, "m", "helix radius")
    climb: float = param(0.1, "m/s", "full climb rate along z of W")
    rate: float = param(2.0 * math.pi / 10.0, "rad/s",
                        "full angular rate (positive = counter-clockwise)")
    center: HelixCenter = group(HelixCenter)
    ramp: float = param(2.0, "s", "time of the quintic ramp of rate and climb from 0")


@dataclass
class WristParams:
    """Wrist: position held, attitude through roll, pitch, roll, pitch, level, yaw."""

    p: WristPoint = group(WristPoint)
    roll: float = param(math.radians(30.0), "rad", "roll amplitude of the wrist moves")
    pitch: float = param(math.radians(30.0), "rad", "pitch amplitude of the wrist moves")
    yaw: float = param(math.radians(90.0), "rad", "yaw reached by the last wrist move")
    t0: float = param(1.0, "s", "start time of the first wrist move")
    move: float = param(2.0, "s", "duration of each quintic wrist move")
    hold: float = param(1.0, "s", "hold after each wrist move")


@dataclass
class GustParams:
    """The tower scenario's gust."""

    speed: float = param(3.0, "m/s", "tower gust peak wind speed")
    dir: GustDirection = group(GustDirection)
    delay: float = param(1.0, "s", "gust start after the EE reaches the bulb")
    rise: float = param(1.0, "s", "quintic rise time of the gust")
    hold: float = param(2.0, "s", "time the gust stays at its peak")
    fall: float = param(1.0, "s", "quintic fall time of the gust")


@dataclass
class TowerParams:
    """Tower (flagship): fly to a bulb, touch it with the tool tilted, hold through a gust.

    Default timeline (s), every motion a quintic rest to rest:

    - 0-1, ``t0``: hold at ``start``, level.
    - 1-11, ``fly``: fly to the stand-off point, ``standoff`` back along the tilted tool axis
      from the bulb (so above and short of it), tool still pointing straight down.
    - 11-14, ``approach``: move onto the bulb while the tool tilt blends in.
    - 14-19, ``hold``: hold at the bulb, tool tilted; the gust rises 15-16, stays at its peak
      16-18 and falls 18-19 (``gust.delay``, ``gust.rise``, ``gust.hold``, ``gust.fall``).
    - 19-22, ``retreat``: back to the stand-off point while the tilt blends out.
    - 22-30, ``back``: fly back to ``start``.

    Peak speeds 1.5 m/s (out) and 1.9 m/s (back), peak accelerations below 0.8 m/s2.
    """

    start: TowerStart = group(TowerStart)
    bulb: TowerBulb = group(TowerBulb)
    tilt: float = param(math.radians(60.0), "rad",
                        "tool tilt from straight down towards +x of the EE yaw frame "
                        "(EE pitch = -tilt)")
    psi: float = param(0.0, "rad", "EE yaw throughout the tower scenario")
    standoff: float = param(0.3, "m", "stand-off distance from the bulb along the tilted tool axis")
    t0: float = param(1.0, "s", "hold at the start before the flight")
    fly: float = param(10.0, "s", "duration of the flight to the stand-off point")
    approach: float = param(3.0, "s", "duration of the approach onto the bulb (tilt blends in)")
    hold: float = param(5.0, "s", "hold at the bulb")
    retreat: float = param(3.0, "s",
                           "duration of the retreat to the stand-off point (tilt blends out)")
    back: float = param(8.0, "s", "duration of the flight back to the start")
    gust: GustParams = group(GustParams)


@dataclass
class WaypointParams:
    """Waypoints: an EE path read from a CSV file."""

    file: str = param("", "1", "CSV file of waypoints (t,x,y,z,phi,theta,psi) for scenario 6")


@dataclass
class ForceParams:
    """External force at the tool: a smooth pulse, applied in every scenario (default off)."""

    magnitude: float = param(0.0, "N", "peak external force at the tool")
    dir: ForceDirection = group(ForceDirection)
    t0: float = param(5.0, "s", "start of the force pulse")
    rise: float = param(0.5, "s", "quintic rise time of the force pulse")
    hold: float = param(2.0, "s", "time the force stays at its peak")
    fall: float = param(0.5, "s", "quintic fall time of the force pulse")


@dataclass
class WindParams:
    """A steady wind in every scenario (default calm), on top of the tower's gust.

    It lets a study vary the wind of any scenario, e.g. ``reference.wind.steady.x``.
    """

    steady: SteadyWind = group(SteadyWind)


@dataclass
class ReferenceParams:
    """All parameters of the UAVARMReference FMU (flattened dotted names are FMU names)."""

    scenario: int = param(5, "1",
                          "0 hover, 1 step, 2 circle, 3 helix, 4 wrist, 5 tower, 6 waypoints")
    hover: HoverParams = group(HoverParams)
    step: StepParams = group(StepParams)
    circle: CircleParams = group(CircleParams)
    helix: HelixParams = group(HelixParams)
    wrist: WristParams = group(WristParams)
    tower: TowerParams = group(TowerParams)
    waypoints: WaypointParams = group(WaypointParams)
    force: ForceParams = group(ForceParams)
    wind: WindParams = group(WindParams)


# --------------------------------------------------------------------------------------------
# Scenarios
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    """One row of the scenario table (docs/model.md, "Scenarios").

    Attributes
    ----------
    id : int
        Value of the ``scenario`` parameter.
    name : str
        Short name used by the master and the docs.
    description : str
        One line.
    t_end : float
        Default run time, s.
    step : float
        Communication step, s.
    t_measure : float
        Time from which tracking errors are measured, s.
    """

    id: int
    name: str
    description: str
    t_end: float
    step: float = 0.001
    t_measure: float = 5.0


SCENARIOS: tuple[Scenario, ...] = (
    Scenario(0, "hover", "hold the EE at [0, 0, 0.55], level, yaw 0, from rest", 10.0),
    Scenario(1, "step", "EE step of 0.5 m in x and 30 deg in yaw at t = 1 s, quintic over 1 s",
             10.0),
    Scenario(2, "circle", "horizontal circle r = 0.3 m at 0.3 pi rad/s about [0, 0, 1], 2 s ramp",
             20.0),
    Scenario(3, "helix", "helix r = 1 m, 0.1 m/s climb, 2 pi/10 rad/s, yaw along the tangent",
             20.0),
    Scenario(4, "wrist", "EE held at [0, 0, 0.55] while roll, pitch and yaw move in turn", 19.0,
             t_measure=1.0),
    Scenario(5, "tower", "fly to a bulb at [3, 0, 8], touch it tilted 60 deg, hold through a gust",
             30.0),
    Scenario(6, "waypoints", "minimum-jerk path through the CSV file waypoints.file", 20.0),
)

SCENARIO_BY_ID = {s.id: s for s in SCENARIOS}
SCENARIO_BY_NAME = {s.name: s for s in SCENARIOS}

_HOVER, _STEP, _CIRCLE, _HELIX, _WRIST, _TOWER, _WAYPOINTS = (
    SCENARIO_BY_NAME[n].id for n in ("hover", "step", "circle", "helix", "wrist", "tower",
                                     "waypoints")
)


def get_scenario(key: int | str) -> Scenario:
    """The scenario with this id or name.

    Raises
    ------
    KeyError
        For an unknown id or name; the message lists the known names.
    """
    table = SCENARIO_BY_NAME if isinstance(key, str) else SCENARIO_BY_ID
    try:
        return table[key]
    except KeyError:
        known = ", ".join(f"{s.id} {s.name}" for s in SCENARIOS)
        raise KeyError(f"unknown scenario {key!r}; known: {known}") from None


# --------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------

# (RefSample field, FMU name prefix, components, unit, description). The order is the order of
# REF_OUTPUTS and of the flat vector; the first six groups are [pose, pose rate, pose acc].
_OUTPUT_GROUPS = (
    ("p", "ref.p", _XYZ, "m", "EE position reference in W"),
    ("euler", "ref.euler", ("phi", "theta", "psi"), "rad", "EE ZYX Euler angle reference"),
    ("v", "ref.v", _XYZ, "m/s", "EE velocity reference in W"),
    ("euler_rate", "ref.euler_rate", ("phi", "theta", "psi"), "rad/s", "EE Euler rate reference"),
    ("a", "ref.a", _XYZ, "m/s2", "EE acceleration reference in W"),
    ("euler_acc", "ref.euler_acc", ("phi", "theta", "psi"), "rad/s2",
     "EE Euler acceleration reference"),
    ("wind", "wind", _XYZ, "m/s", "scenario wind velocity in W"),
    ("f_ext", "F_ext", _XYZ, "N", "scenario external force at the tool in W"),
)

REF_OUTPUTS: tuple[str, ...] = tuple(
    f"{prefix}.{c}" for _, prefix, comps, _, _ in _OUTPUT_GROUPS for c in comps
)
"""FMU output names of the reference, in the order of :meth:`ReferenceGenerator.sample_vector`."""

REF_OUTPUT_INFO: dict[str, tuple[str, str]] = {
    f"{prefix}.{c}": (unit, f"{what}, {c} component")
    for _, prefix, comps, unit, what in _OUTPUT_GROUPS
    for c in comps
}
"""``name -> (unit, description)`` for every name of :data:`REF_OUTPUTS`."""


def _group_slices() -> dict[str, slice]:
    slices, start = {}, 0
    for key, _, comps, _, _ in _OUTPUT_GROUPS:
        slices[key] = slice(start, start + len(comps))
        start += len(comps)
    return slices


REF_SLICES: dict[str, slice] = _group_slices()
"""``RefSample field -> slice`` of the flat vector."""


class RefSample(NamedTuple):
    """The reference at one instant; every field an ndarray of shape (3,).

    Attributes
    ----------
    p : ndarray, shape (3,), [m]
        EE position in W.
    euler : ndarray, shape (3,), [rad]
        EE ZYX Euler angles ``[phi, theta, psi]``.
    v : ndarray, shape (3,), [m/s]
        dp/dt.
    euler_rate : ndarray, shape (3,), [rad/s]
        d(euler)/dt.
    a : ndarray, shape (3,), [m/s2]
        d2p/dt2.
    euler_acc : ndarray, shape (3,), [rad/s2]
        d2(euler)/dt2.
    wind : ndarray, shape (3,), [m/s]
        Wind velocity in W.
    f_ext : ndarray, shape (3,), [N]
        External force at the tool in W.
    """

    p: np.ndarray
    euler: np.ndarray
    v: np.ndarray
    euler_rate: np.ndarray
    a: np.ndarray
    euler_acc: np.ndarray
    wind: np.ndarray
    f_ext: np.ndarray

    @classmethod
    def from_vector(cls, vec: np.ndarray) -> "RefSample":
        """Split a flat vector of shape (24,) ordered as :data:`REF_OUTPUTS` (views, no copy)."""
        return cls(*(vec[REF_SLICES[name]] for name in cls._fields))

    def to_vector(self) -> np.ndarray:
        """The flat vector, shape (24,), ordered as :data:`REF_OUTPUTS`."""
        return np.concatenate(self)


# The flat vector is [pose, pose rate, pose acc, wind, force]; RefSample's fields must follow.
assert RefSample._fields == tuple(g[0] for g in _OUTPUT_GROUPS)


# --------------------------------------------------------------------------------------------
# Smoothing
# --------------------------------------------------------------------------------------------
# Written on scalars (uavarm_core.scalar: select instead of an if on data) so that the same code
# runs on floats here and is traced into the native Reference FMU's C (kernel_sources).

def _lazy_select(cond, a, b):
    """``scalar.select(cond, a(), b())`` (element by element for lists) for two functions
    without side effects: traced, both
    are computed (the C computes both sides); on floats only the chosen one is called, which
    gives the same value at a fraction of the cost (the generator samples at every step)."""
    if isinstance(cond, scalar.Traced):
        va, vb = a(), b()
        if isinstance(va, list):
            return [scalar.select(cond, x, y) for x, y in zip(va, vb)]
        return scalar.select(cond, va, vb)
    return a() if cond else b()


def _unit_clamp(u):
    """``u`` limited to [0, 1] as the case analysis of :func:`quintic_blend` reads it: 0 where
    ``u <= 0`` (a +0.0 for u = -0.0), 1 where ``u >= 1``, ``u`` otherwise (NaN stays NaN)."""
    if isinstance(u, scalar.Traced):
        return scalar.select(u <= 0.0, 0.0, scalar.select(u >= 1.0, 1.0, u))
    return 0.0 if u <= 0.0 else 1.0 if u >= 1.0 else u  # the same choice on floats, inline


def _blend_value(u):
    """:func:`quintic_blend`'s ``s`` alone (the pulses need no derivative)."""
    u = _unit_clamp(u)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def quintic_blend(u: float) -> tuple[float, float, float]:
    """Rest-to-rest quintic ``s(u) = 10u^3 - 15u^4 + 6u^5`` and its derivatives.

    Parameters
    ----------
    u : float
        Normalised time; clamped to [0, 1] (0 before, 1 after).

    Returns
    -------
    s, ds_du, d2s_du2 : float
        Value in [0, 1] and its first and second derivative with respect to ``u``
        (all zero outside (0, 1) except ``s = 1`` after).
    """
    # The polynomials at u = 0 and u = 1 are exactly (0, 0, 0) and (1, 0, 0) (+0.0 zeros), so
    # evaluating them at the clamped u is the case analysis without a branch (traced); on
    # floats the ends skip the polynomials, for the same values.
    if not isinstance(u, scalar.Traced):
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        if u >= 1.0:
            return 1.0, 0.0, 0.0
    u = _unit_clamp(u)
    u2 = u * u
    return (
        u2 * u * (10.0 + u * (-15.0 + 6.0 * u)),
        30.0 * u2 * (1.0 + u * (-2.0 + u)),
        60.0 * u * (1.0 + u * (-3.0 + 2.0 * u)),
    )


def quintic_blend_integral(u: float) -> float:
    """``int_0^u s(w) dw`` of :func:`quintic_blend` (closed form), for any ``u``.

    Equals ``2.5u^4 - 3u^5 + u^6`` on [0, 1], 0 before and ``u - 0.5`` after.
    """
    if not isinstance(u, scalar.Traced) and (u <= 0.0 or u >= 1.0):
        return 0.0 if u <= 0.0 else u - 0.5  # the select below on floats, without the polynomial
    w = _unit_clamp(u)  # the polynomial is exactly +0.0 at w = 0
    w2 = w * w
    return scalar.select(u >= 1.0, u - 0.5, w2 * w2 * (2.5 + w * (-3.0 + w)))


def smooth_step(t: float, t0: float, duration: float) -> tuple[float, float, float]:
    """Quintic blend from 0 at ``t0`` to 1 at ``t0 + duration``, with exact time derivatives.

    Returns
    -------
    s : float
        Blend value, [1].
    ds_dt : float
        [1/s].
    d2s_dt2 : float
        [1/s2].
    """
    inv = 1.0 / duration
    s, ds, dds = quintic_blend((t - t0) * inv)
    return s, ds * inv, dds * inv * inv


def ramped_phase(t: float, ramp: float) -> tuple[float, float, float]:
    """Integral of a unit rate that ramps from 0 at t = 0 to 1 at ``ramp`` (quintic blend).

    Multiply by the full rate to get a phase (or by the climb rate to get a height) whose rate
    starts from rest: ``S(t) = ramp * quintic_blend_integral(t / ramp)``.

    Returns
    -------
    S : float
        [s]; ``t - ramp/2`` once the ramp is over.
    dS_dt : float
        The ramped unit rate, [1].
    d2S_dt2 : float
        [1/s].
    """
    u = t / ramp
    s, ds, _ = quintic_blend(u)
    return ramp * quintic_blend_integral(u), s, ds / ramp


def pulse(t: float, t0: float, rise: float, hold: float, fall: float) -> float:
    """Smooth pulse in [0, 1]: quintic rise from ``t0``, ``hold`` at 1, quintic fall.

    Parameters
    ----------
    t, t0, rise, hold, fall : float
        Time and timing, s (``rise, fall > 0``, ``hold >= 0``).
    """
    return _lazy_select(t < t0 + rise + hold, lambda: _blend_value((t - t0) / rise),
                        lambda: 1.0 - _blend_value((t - t0 - rise - hold) / fall))


# --------------------------------------------------------------------------------------------
# Waypoint files
# --------------------------------------------------------------------------------------------

WAYPOINT_COLUMNS = ("t", "x", "y", "z", "phi", "theta", "psi")
"""Columns of a waypoint CSV file (SI units, rad)."""

WAYPOINT_HOLD = 2.0
"""Time [s] a waypoint run goes on after the file's last waypoint, holding its pose: the run
lasts as long as the file, plus this settling time."""


WAYPOINT_MAX_BYTES = 64 * 1024 * 1024
"""A waypoint file larger than this many bytes is refused (the FMU reads it with bounded memory)."""

WAYPOINT_MAX_LINE = 1024
"""A line of more characters than this is refused (a row of seven numbers needs far fewer)."""

WAYPOINT_MAX_ROWS = 100_000
"""A file of more waypoints than this is refused."""


class WaypointError(ParameterError):
    """A waypoint file that is missing or malformed.

    The message reads ``"<file>, line <n>: <what is wrong>"``.

    Attributes
    ----------
    path : str
        The file as given.
    line : int or None
        1-based line number, None if the file could not be read.
    reason : str
        What is wrong.
    """

    def __init__(self, path: str, line: Optional[int], reason: str):
        where = f"{path}, line {line}" if line is not None else f"{path}"
        super().__init__(f"waypoint file {where}: {reason}")
        self.path, self.line, self.reason = path, line, reason


@dataclass(frozen=True)
class Waypoints:
    """Parsed waypoints.

    Attributes
    ----------
    t : ndarray, shape (n,), [s]
        Strictly increasing times.
    pose : ndarray, shape (n, 6), [m, rad]
        ``[x, y, z, phi, theta, psi]`` per waypoint, rows in time order.
    path : str
        The file they came from.
    """

    t: np.ndarray
    pose: np.ndarray
    path: str


def parse_waypoints(text: str, path: str = "<string>") -> Waypoints:
    """Parse waypoint CSV text (header ``t,x,y,z,phi,theta,psi``, any column order).

    ``#`` starts a comment (whole line or trailing); blank lines are ignored.

    Raises
    ------
    WaypointError
        On a missing or unknown column, a wrong number of fields, a non-number, a non-finite
        value, a time not greater than the previous one, fewer than two rows, a pitch within
        :data:`PITCH_MARGIN` of +-90 deg, a line longer than :data:`WAYPOINT_MAX_LINE`
        characters or more than :data:`WAYPOINT_MAX_ROWS` rows.

    fmu_src/native/waypoints.c parses the same way, with the same messages.
    """
    import csv  # here: only the waypoint scenario reads a file

    header: Optional[list[str]] = None
    header_line = 0
    times: list[float] = []
    poses: list[list[float]] = []
    last_line = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        last_line = lineno
        if len(raw) > WAYPOINT_MAX_LINE:
            raise WaypointError(path, lineno, f"the line is longer than {WAYPOINT_MAX_LINE} characters")
        content = raw.split("#", 1)[0].strip()
        if not content:
            continue
        cells = [c.strip() for c in next(csv.reader(io.StringIO(content)))]
        if header is None:
            header, header_line = cells, lineno
            _check_header(header, path, lineno)
            continue
        if len(cells) != len(header):
            raise WaypointError(path, lineno, f"expected {len(header)} values "
                                f"({','.join(header)}), found {len(cells)}")
        row = {}
        for name, cell in zip(header, cells):
            try:
                value = float(cell)
            except ValueError:
                raise WaypointError(path, lineno,
                                    f"column {name!r}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise WaypointError(path, lineno, f"column {name!r}: {cell!r} is not finite")
            row[name] = value
        if times and row["t"] <= times[-1]:
            raise WaypointError(path, lineno, f"time t = {row['t']:g} s is not greater than the "
                                f"previous waypoint's t = {times[-1]:g} s (times must increase)")
        if abs(row["theta"]) > PITCH_LIMIT:
            raise WaypointError(path, lineno, f"pitch theta = {row['theta']:g} rad is within "
                                f"{math.degrees(PITCH_MARGIN):g} deg of +-90 deg "
                                "(ZYX Euler singularity)")
        if len(times) == WAYPOINT_MAX_ROWS:
            raise WaypointError(path, lineno, f"more than {WAYPOINT_MAX_ROWS} waypoints")
        times.append(row["t"])
        poses.append([row[c] for c in WAYPOINT_COLUMNS[1:]])
    if header is None:
        raise WaypointError(path, max(last_line, 1), "no header line "
                            f"({','.join(WAYPOINT_COLUMNS)}) found")
    if len(times) < 2:
        raise WaypointError(path, max(last_line, header_line), "at least 2 waypoints are "
                            f"needed, found {len(times)}")
    return Waypoints(t=np.array(times), pose=np.array(poses), path=path)


def _check_header(header: list[str], path: str, lineno: int) -> None:
    for name in header:
        if name not in WAYPOINT_COLUMNS:
            raise WaypointError(path, lineno, f"unknown column {name!r} in the header; the "
                                f"columns are {','.join(WAYPOINT_COLUMNS)}")
        if header.count(name) > 1:
            raise WaypointError(path, lineno, f"column {name!r} appears twice in the header")
    for name in WAYPOINT_COLUMNS:
        if name not in header:
            raise WaypointError(path, lineno, f"missing column {name!r} in the header; the "
                                f"columns are {','.join(WAYPOINT_COLUMNS)}")


def load_waypoints(path: str, base_dir: Optional[str] = None) -> Waypoints:
    """Read and parse a waypoint CSV file.

    Parameters
    ----------
    path : str
        File name; a relative name is taken relative to ``base_dir`` (e.g. the FMU's resources
        folder) if given, else to the working directory.

    Raises
    ------
    WaypointError
        If the file cannot be read or is malformed (see :func:`parse_waypoints`).
    """
    full = os.path.join(base_dir, path) if base_dir and not os.path.isabs(path) else path
    try:
        with open(full, "rb") as f:
            data = f.read(WAYPOINT_MAX_BYTES + 1)
    except OSError as e:
        raise WaypointError(full, None, f"cannot read the file ({e.strerror or e}); set "
                            "waypoints.file to an existing CSV file") from None
    if len(data) > WAYPOINT_MAX_BYTES:
        raise WaypointError(full, None, f"the file is larger than {WAYPOINT_MAX_BYTES} bytes")
    try:
        # As a text file read: a leading BOM dropped; the line breaks are splitlines' business.
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise WaypointError(full, None, f"not a UTF-8 text file ({e.reason})") from None
    return parse_waypoints(text, full)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------

def _require(ok: bool, name: str, value: float, what: str) -> None:
    if not ok:
        raise ParameterError(param_message(name, value, what))


def param_message(name: str, value, what: str) -> str:
    """The message of a refused reference parameter (fmu_src/native/reference.c writes the same,
    the value as repr writes it)."""
    return f"reference parameter {name} = {value!r}: {what}"


@dataclass(frozen=True)
class ParamRule:
    """One rule on the Real reference parameters, checked in :data:`PARAM_RULES` order after
    every float is found finite and the scenario id known.

    Attributes
    ----------
    name : str
        The parameter the message names; its value is printed.
    reads : tuple of str
        The parameters the rule reads.
    what : str
        The reason of the message (:func:`param_message`).
    holds : callable
        ``holds(values) -> 1.0 or 0.0`` on scalars (``values``: name -> value of ``reads``):
        whether the rule holds. It traces, so the native FMU runs the same comparisons
        (the kernel ``ref_checks`` of :func:`kernel_sources`).
    """

    name: str
    reads: tuple
    what: str
    holds: Callable


def _holds(cond):
    return scalar.select(cond, 1.0, 0.0)


def _rules() -> tuple[ParamRule, ...]:
    positive = (
        "step.T", "circle.radius", "circle.ramp", "helix.radius", "helix.ramp", "wrist.move",
        "tower.fly", "tower.approach", "tower.retreat", "tower.back", "tower.gust.rise",
        "tower.gust.fall", "force.rise", "force.fall",
    )
    non_negative = (
        "step.t0", "wrist.t0", "wrist.hold", "tower.t0", "tower.hold", "tower.standoff",
        "tower.gust.speed", "tower.gust.delay", "tower.gust.hold", "force.hold",
    )
    rules = [ParamRule(n, (n,), "must be > 0", lambda v, n=n: _holds(v[n] > 0.0)) for n in positive]
    rules += [ParamRule(n, (n,), "must be >= 0", lambda v, n=n: _holds(v[n] >= 0.0)) for n in non_negative]
    limit = f"must stay {math.degrees(PITCH_MARGIN):g} deg clear of +-90 deg EE pitch " \
            f"(|value| <= {PITCH_LIMIT:.4f} rad)"
    rules += [ParamRule(n, (n,), limit, lambda v, n=n: _holds(scalar.fabs(v[n]) <= PITCH_LIMIT))
              for n in ("wrist.pitch", "tower.tilt")]
    for prefix, amount in (("tower.gust.dir", "tower.gust.speed"), ("force.dir", "force.magnitude")):
        xyz = tuple(f"{prefix}.{c}" for c in _XYZ)

        def direction(v, xyz=xyz, amount=amount):
            # not the zero vector (its largest |component| > 0: a norm of tiny components would
            # underflow to 0), or the direction is not needed (amount == 0)
            largest = _largest_component(*(v[n] for n in xyz))
            return scalar.select(largest > 0.0, 1.0, 1.0 - _flag_nonzero(v[amount]))

        rules.append(ParamRule(xyz[0], (*xyz, amount), f"{prefix}.x|y|z is the zero vector; give a direction",
                               direction))
    return tuple(rules)


PARAM_RULES: tuple[ParamRule, ...] = _rules()
"""The rules on Real parameters, in the order they are checked (the first that fails is reported)."""

SCENARIO_REASON = "unknown scenario id; known: " + ", ".join(f"{s.id} {s.name}" for s in SCENARIOS)
"""The reason given for an unknown ``scenario``."""


def param_checks(p) -> list:
    """``holds`` of every rule of :data:`PARAM_RULES` for the Real parameters ``p``
    (:data:`REAL_PARAMS` order): 1.0 where the rule holds, 0.0 where not."""
    v = dict(zip(REAL_PARAMS, p))
    return [rule.holds(v) for rule in PARAM_RULES]


def _check_params(params: ReferenceParams) -> None:
    """Everything of :func:`validate_reference_params` that does not read a file."""
    for p in iter_params(params):
        if p.type is float:
            _require(math.isfinite(p.value), p.name, p.value, "must be finite")
    _require(params.scenario in SCENARIO_BY_ID, "scenario", params.scenario, SCENARIO_REASON)
    values = real_param_values(params)
    for rule, ok in zip(PARAM_RULES, param_checks(values)):
        if ok == 0.0:
            raise ParameterError(param_message(rule.name, values[REAL_PARAMS.index(rule.name)], rule.what))


def validate_reference_params(params: ReferenceParams, base_dir: Optional[str] = None) -> None:
    """Refuse nonsensical reference parameters.

    Checks every float is finite, the scenario id is known, durations, radii and ramps are
    positive, and no scenario's EE pitch comes within :data:`PITCH_MARGIN` of +-90 deg. For the
    waypoint scenario the file is read and checked too.

    Parameters
    ----------
    params : ReferenceParams
    base_dir : str, optional
        Folder for a relative ``waypoints.file``.

    Raises
    ------
    ParameterError
        Naming the parameter and what is wrong (:class:`WaypointError` for the file).
    """
    _check_params(params)
    if params.scenario == _WAYPOINTS:
        load_waypoints(_waypoint_file(params), base_dir)


def _waypoint_file(params: ReferenceParams) -> str:
    if not params.waypoints.file:
        raise ParameterError("reference parameter waypoints.file is empty: scenario 6 "
                             f"(waypoints) needs a CSV file ({','.join(WAYPOINT_COLUMNS)}), "
                             f"e.g. {EXAMPLE_WAYPOINTS_RELATIVE}, the example the Reference "
                             "FMU carries in its resources")
    return params.waypoints.file


# --------------------------------------------------------------------------------------------
# Generator
# --------------------------------------------------------------------------------------------
# The arithmetic of a scenario is four functions on scalars, which the generator runs on floats
# and kernel_sources() traces into the native Reference FMU's C (so the two agree bit for bit):
#
# - reference_setup(p): the Real parameters (REAL_PARAMS order, = value-reference order) ->
#   every constant of every scenario at once (SETUP_PARTS): the knot tables of hover, step,
#   wrist and tower, the circle and helix constants, the disturbances' constants;
# - segment_data(k): two knots -> one quintic segment; segment_sample(t, seg): its pose, rate
#   and acceleration;
# - circular_sample(t, c): the circle or the helix;
# - disturbances_sample(t, d): wind and tool force.
#
# What is structure, not arithmetic, is written twice, here and in fmu_src/native/reference.c,
# and tested on both: which part of the setup a scenario uses, kept_knots (a knot at the time
# of the previous one replaces it: a zero hold adds no segment), the knot lookup (bisect) and
# the hold before the first knot and after the last.

KNOT = 7
"""Numbers per knot: ``[t, x, y, z, phi, theta, psi]`` (a waypoint row)."""
SEGMENT = 14
"""Numbers per segment (:func:`segment_data`): ``[t0, 1/(t1 - t0), pose0 (6), pose1 - pose0 (6)]``."""
POSE_SIZE = 18
"""Outputs of a pose sample: ``[pose (6), pose rate (6), pose acc (6)]`` (REF_OUTPUTS[0:18])."""
CIRCULAR_FIELDS = ("radius", "neg_radius", "rate", "ramp", "cx", "cy", "cz", "climb", "follow",
                   "yaw_offset")
"""The constants of :func:`circular_sample` (``follow``: 1.0 when the yaw follows the tangent)."""
DISTURBANCE_FIELDS = ("steady_x", "steady_y", "steady_z", "steady_on",
                      "gust_t0", "gust_rise", "gust_hold", "gust_fall", "gust_x", "gust_y",
                      "gust_z", "gust_on",
                      "force_t0", "force_rise", "force_hold", "force_fall", "force_x", "force_y",
                      "force_z", "force_on")
"""The constants of :func:`disturbances_sample`; ``*_on`` are 1.0 or 0.0 (a part that is off
adds nothing: a calm run is bit-identical to one without disturbances)."""
_CI = {name: k for k, name in enumerate(CIRCULAR_FIELDS)}
_DI = {name: k for k, name in enumerate(DISTURBANCE_FIELDS)}

# Knots per table: hover holds one pose, the step has two, the wrist its start and six moves
# each after a hold (the first without one), the tower six phases (the first at t0).
KNOT_TABLES = {_HOVER: ("hover", 1), _STEP: ("step", 2), _WRIST: ("wrist", 12), _TOWER: ("tower", 6)}
CIRCULAR_SCENARIOS = {_CIRCLE: "circle", _HELIX: "helix"}
GUST_SCENARIO = _TOWER
"""Only this scenario has the gust (``tower.gust.*``)."""
WAYPOINT_SCENARIO = _WAYPOINTS

SETUP_PARTS: tuple[tuple[str, int], ...] = (
    *((name, n * KNOT) for name, n in KNOT_TABLES.values()),
    *((name, len(CIRCULAR_FIELDS)) for name in CIRCULAR_SCENARIOS.values()),
    ("disturbances", len(DISTURBANCE_FIELDS)),
)
"""``(part, size)`` of :func:`reference_setup`'s output, in order."""


def _setup_slices() -> dict[str, slice]:
    out, start = {}, 0
    for name, size in SETUP_PARTS:
        out[name] = slice(start, start + size)
        start += size
    return out


SETUP_SLICES = _setup_slices()
SETUP_SIZE = sum(size for _, size in SETUP_PARTS)

REAL_PARAMS: tuple[str, ...] = tuple(p.name for p in iter_params(ReferenceParams()) if p.type is float)
"""The Real parameters in the order of :func:`reference_setup`'s input (the FMU's value-reference
order)."""


def _flag_nonzero(*values):
    """1.0 if any of ``values`` is nonzero, else 0.0 (``!=`` written with the comparisons that
    trace)."""
    flag = 0.0
    for x in reversed(values):
        flag = scalar.select(x > 0.0, 1.0, scalar.select(x < 0.0, 1.0, flag))
    return flag


# The norm sqrt(x*x + y*y + z*z) of a direction, and speed * x, round with no overflow and no
# loss to underflow while the norm and the speed lie within [2**-480, 2**480] (the squares and
# products then stay normal and finite); outside, _direction takes the scaled form.
_PLAIN_NORM_MIN, _PLAIN_NORM_MAX = 2.0 ** -480, 2.0 ** 480


def _largest_component(x, y, z):
    """``max(|x|, |y|, |z|)`` on scalars: > 0 exactly when ``(x, y, z)`` is not the zero vector
    (the norm of a direction of tiny components underflows to 0, this does not)."""
    return scalar.fmax(scalar.fmax(scalar.fabs(x), scalar.fabs(y)), scalar.fabs(z))


def _direction(speed, x, y, z):
    """``speed * (x, y, z) / |(x, y, z)|``; a zero direction (allowed while the speed is 0,
    :data:`PARAM_RULES`) divides by 1 instead of 0.

    Any finite direction gives a finite result of length ``|speed|``: the direction is scaled
    by its largest absolute component before its norm is taken (so ``(5.99e307, 0, 0)``, whose
    sum of squares overflows, gives ``speed * (1, 0, 0)``, and ``(1e-200, 0, 0)``, whose squares
    underflow, the same). Where neither the plain norm nor the speed is extreme (every ordinary
    value) it is the plain ``speed * x / n``, bit for bit as before.
    """
    n = scalar.sqrt(x * x + y * y + z * z)
    plain = scalar.select(n > 0.0, n, 1.0)
    m = _largest_component(x, y, z)
    m = scalar.select(m > 0.0, m, 1.0)
    xs, ys, zs = x / m, y / m, z / m
    ns = scalar.sqrt(xs * xs + ys * ys + zs * zs)  # in [1, sqrt(3)], or 0 for the zero vector
    ns = scalar.select(ns > 0.0, ns, 1.0)
    a = scalar.fabs(speed)
    out = []
    for c, cs in ((x, xs), (y, ys), (z, zs)):
        scaled = speed * (cs / ns)
        out.append(scalar.select(n >= _PLAIN_NORM_MIN,
                                 scalar.select(n <= _PLAIN_NORM_MAX,
                                               scalar.select(a <= _PLAIN_NORM_MAX, speed * c / plain, scaled),
                                               scaled),
                                 scaled))
    return out


def tower_tool_axis_scalar(tilt, psi) -> list:
    """The tool axis in W (``-z`` of the EE frame) at EE Euler ``[0, -tilt, psi]``, on scalars:
    minus the last column of ``Rz(psi) Ry(-tilt)``."""
    theta = -tilt
    st, ct = scalar.sin(theta), scalar.cos(theta)
    return [-(scalar.cos(psi) * st), -(scalar.sin(psi) * st), -ct]


def tower_tool_axis(tilt: float, psi: float) -> np.ndarray:
    """Unit tool axis in W (``-z`` of the EE frame) at EE Euler ``[0, -tilt, psi]``, shape (3,)."""
    return np.array(tower_tool_axis_scalar(tilt, psi))


def reference_setup(p) -> list:
    """Every scenario's constants from the Real parameters.

    Parameters
    ----------
    p : sequence of float (or traced scalars), length ``len(REAL_PARAMS)``
        The Real parameters in :data:`REAL_PARAMS` order.

    Returns
    -------
    list, length SETUP_SIZE
        The parts of :data:`SETUP_PARTS`: knot tables (:data:`KNOT` numbers per knot, before
        :func:`kept_knots`), the circle's and the helix's :data:`CIRCULAR_FIELDS`, the
        :data:`DISTURBANCE_FIELDS` (the gust switched on by its speed alone: the generator
        switches it off outside :data:`GUST_SCENARIO`).
    """
    v = dict(zip(REAL_PARAMS, p))
    out = []

    # hover: one pose
    out += [0.0, v["hover.p.x"], v["hover.p.y"], v["hover.p.z"], 0.0, 0.0, v["hover.psi"]]

    # step: a quintic from p0 to p0 + dp (and yaw 0 -> dpsi)
    x, y, z, t0 = v["step.p0.x"], v["step.p0.y"], v["step.p0.z"], v["step.t0"]
    out += [t0, x, y, z, 0.0, 0.0, 0.0]
    out += [t0 + v["step.T"], x + v["step.dx"], y + v["step.dy"], z + v["step.dz"], 0.0, 0.0,
            v["step.dpsi"]]

    # wrist, docs/model.md "Scenarios": roll 0->r, pitch 0->p, roll r->-r, pitch p->-p, roll and
    # pitch ->0, yaw 0->yaw; a hold before each move but the first (a zero hold is dropped by
    # kept_knots).
    x, y, z, r, pitch = v["wrist.p.x"], v["wrist.p.y"], v["wrist.p.z"], v["wrist.roll"], v["wrist.pitch"]
    attitudes = [(r, 0.0, 0.0), (r, pitch, 0.0), (-r, pitch, 0.0), (-r, -pitch, 0.0),
                 (0.0, 0.0, 0.0), (0.0, 0.0, v["wrist.yaw"])]
    t = v["wrist.t0"]
    pose = [x, y, z, 0.0, 0.0, 0.0]
    out += [t, *pose]
    for k, att in enumerate(attitudes):
        if k > 0:
            t = t + v["wrist.hold"]
            out += [t, *pose]
        t = t + v["wrist.move"]
        pose = [x, y, z, *att]
        out += [t, *pose]

    # tower: the timeline of TowerParams (a zero hold is dropped by kept_knots)
    start = [v["tower.start.x"], v["tower.start.y"], v["tower.start.z"]]
    bulb = [v["tower.bulb.x"], v["tower.bulb.y"], v["tower.bulb.z"]]
    tilt, psi, standoff = v["tower.tilt"], v["tower.psi"], v["tower.standoff"]
    axis = tower_tool_axis_scalar(tilt, psi)
    stand = [b - standoff * a for b, a in zip(bulb, axis)]
    level, tilted = [0.0, 0.0, psi], [0.0, -tilt, psi]
    t = v["tower.t0"]
    for duration, q in (
        (0.0, start + level),             # leave the start
        (v["tower.fly"], stand + level),  # stand-off point, tool still straight down
        (v["tower.approach"], bulb + tilted),  # on the bulb, tool tilted
        (v["tower.hold"], bulb + tilted),      # hold through the gust
        (v["tower.retreat"], stand + level),
        (v["tower.back"], start + level),
    ):
        t = t + duration
        out += [t, *q]

    # circle and helix (yaw along the horizontal tangent for the helix: +90 deg ahead of the
    # radius when turning counter-clockwise, -90 deg when clockwise, as copysign(pi/2, rate)
    # with the sign of a zero rate read by atan2)
    for prefix, climb, follow in (("circle", 0.0, 0.0), ("helix", v["helix.climb"], 1.0)):
        rate = v[f"{prefix}.rate"]
        radius = v[f"{prefix}.radius"]
        yaw_offset = scalar.select(scalar.atan2(rate, -1.0) < 0.0, -0.5 * math.pi, 0.5 * math.pi)
        out += [radius, -radius, rate, v[f"{prefix}.ramp"], v[f"{prefix}.center.x"],
                v[f"{prefix}.center.y"], v[f"{prefix}.center.z"], climb, follow, yaw_offset]

    # disturbances: the steady wind, the tower's gust, timed from reaching the bulb, the force
    sx, sy, sz = v["wind.steady.x"], v["wind.steady.y"], v["wind.steady.z"]
    out += [sx, sy, sz, _flag_nonzero(sx, sy, sz)]
    speed = v["tower.gust.speed"]
    t_bulb = v["tower.t0"] + v["tower.fly"] + v["tower.approach"]
    out += [t_bulb + v["tower.gust.delay"], v["tower.gust.rise"], v["tower.gust.hold"],
            v["tower.gust.fall"],
            *_direction(speed, v["tower.gust.dir.x"], v["tower.gust.dir.y"], v["tower.gust.dir.z"]),
            _flag_nonzero(speed)]
    mag = v["force.magnitude"]
    out += [v["force.t0"], v["force.rise"], v["force.hold"], v["force.fall"],
            *_direction(mag, v["force.dir.x"], v["force.dir.y"], v["force.dir.z"]),
            _flag_nonzero(mag)]
    assert len(out) == SETUP_SIZE
    return out


def kept_knots(table: Sequence[float]) -> list[list[float]]:
    """The knots of a setup table (:data:`KNOT` numbers each) that make the path: a knot at the
    time of the previous kept one replaces it (so a zero hold adds no segment, and a zero-length
    move is a jump). fmu_src/native/reference.c (``ref_kept_knots``) does the same."""
    kept: list[list[float]] = []
    for k in range(0, len(table), KNOT):
        knot = list(table[k:k + KNOT])
        if kept and knot[0] == kept[-1][0]:
            kept[-1] = knot
        else:
            kept.append(knot)
    return kept


def segment_data(k) -> list:
    """The quintic segment between two knots.

    Parameters
    ----------
    k : sequence, length 2 * KNOT
        ``[t0, pose0 (6), t1, pose1 (6)]``, ``t1 > t0``.

    Returns
    -------
    list, length SEGMENT
        ``[t0, 1/(t1 - t0), pose0 (6), pose1 - pose0 (6)]`` (precomputed once per segment).
    """
    t0, t1 = k[0], k[KNOT]
    q0, q1 = list(k[1:KNOT]), list(k[KNOT + 1:2 * KNOT])
    return [t0, 1.0 / (t1 - t0), *q0, *(b - a for a, b in zip(q0, q1))]


def segment_sample(t, seg) -> list:
    """``[pose (6), pose rate (6), pose acc (6)]`` at ``t`` on the segment ``seg``
    (:func:`segment_data`), rest to rest; ``t`` lies in the segment (the lookup's business)."""
    t0, inv = seg[0], seg[1]
    q0, dq = seg[2:8], seg[8:14]
    s, ds, dds = quintic_blend((t - t0) * inv)
    ds = ds * inv
    dds = dds * (inv * inv)
    return [a + d * s for a, d in zip(q0, dq)] + [d * ds for d in dq] + [d * dds for d in dq]


def circular_sample(t, c) -> list:
    """Circle / helix: ``[pose (6), pose rate (6), pose acc (6)]`` at ``t``, the angular rate
    (and the climb) ramped from rest; ``c`` holds :data:`CIRCULAR_FIELDS`."""
    r, neg_r, rate, ramp, cx, cy, cz, k, follow, yaw_offset = c
    follow = follow > 0.5
    S, dS, ddS = ramped_phase(t, ramp)
    ph, dph, ddph = rate * S, rate * dS, rate * ddS
    cos_ph, sin_ph = scalar.cos(ph), scalar.sin(ph)
    centripetal = r * dph * dph
    yaw = [scalar.select(follow, ph + yaw_offset, 0.0), scalar.select(follow, dph, 0.0),
           scalar.select(follow, ddph, 0.0)]
    # -r enters as the constant neg_r: the tracer would turn (-r*a) - b into -(r*a + b), which
    # differs from the float code in the sign of a zero.
    return [
        cx + r * cos_ph, cy + r * sin_ph, cz + k * S, 0.0, 0.0, yaw[0],
        neg_r * dph * sin_ph, r * dph * cos_ph, k * dS, 0.0, 0.0, yaw[1],
        neg_r * ddph * sin_ph - centripetal * cos_ph, r * ddph * cos_ph - centripetal * sin_ph,
        k * ddS, 0.0, 0.0, yaw[2],
    ]


def _scaled_pulse(t, d, at):
    """The pulse whose ``t0, rise, hold, fall, x, y, z`` start at ``d[at]``, times its amplitude."""
    w = pulse(t, d[at], d[at + 1], d[at + 2], d[at + 3])
    return [w * d[at + 4], w * d[at + 5], w * d[at + 6]]


_GUST_AT, _FORCE_AT = _DI["gust_t0"], _DI["force_t0"]
_GUST_ON, _STEADY_ON, _FORCE_ON = _DI["gust_on"], _DI["steady_on"], _DI["force_on"]
assert DISTURBANCE_FIELDS[_GUST_AT:_GUST_AT + 7] == ("gust_t0", "gust_rise", "gust_hold", "gust_fall",
                                                     "gust_x", "gust_y", "gust_z")
assert DISTURBANCE_FIELDS[_FORCE_AT:_FORCE_AT + 7] == ("force_t0", "force_rise", "force_hold", "force_fall",
                                                       "force_x", "force_y", "force_z")
assert DISTURBANCE_FIELDS[0:3] == ("steady_x", "steady_y", "steady_z")


def _switched(on, t, d, at):
    """:func:`_scaled_pulse` where ``on`` holds, else zeros; on floats the pulse is evaluated
    only when it is on (the same values as the select the C computes)."""
    if isinstance(on, scalar.Traced):
        return [scalar.select(on, v, 0.0) for v in _scaled_pulse(t, d, at)]
    return _scaled_pulse(t, d, at) if on else [0.0, 0.0, 0.0]


def disturbances_sample(t, d) -> list:
    """``[wind (3), force (3)]`` at ``t``; ``d`` holds :data:`DISTURBANCE_FIELDS`."""
    gust = _switched(d[_GUST_ON] > 0.5, t, d, _GUST_AT)
    steady_on = d[_STEADY_ON] > 0.5
    wind = [scalar.select(steady_on, d[k] + g, g) for k, g in enumerate(gust)]
    return wind + _switched(d[_FORCE_ON] > 0.5, t, d, _FORCE_AT)


_ZERO6 = [0.0] * 6
_ZERO12 = [0.0] * 12


class _PoseKnots:
    """Piecewise quintic (rest-to-rest) path through knots ``[t, x, y, z, phi, theta, psi]``
    with strictly increasing times; held at the first pose before the first knot and at the
    last pose after the last one."""

    def __init__(self, knots: Sequence[Sequence[float]]):
        self.times = [k[0] for k in knots]
        self._first = [*knots[0][1:], *_ZERO12]
        self._last = [*knots[-1][1:], *_ZERO12]
        self._segments = [segment_data([*a, *b]) for a, b in zip(knots, knots[1:])]

    def __call__(self, t: float) -> list[float]:
        """``[pose (6), pose rate (6), pose acc (6)]`` at ``t``."""
        k = bisect.bisect_right(self.times, t) - 1
        if k < 0:
            return list(self._first)
        if k >= len(self._segments):
            return list(self._last)
        return segment_sample(t, self._segments[k])


class ReferenceGenerator:
    """Sampler of one scenario's reference and disturbances.

    Parameters
    ----------
    params : ReferenceParams
        Validated here (:func:`validate_reference_params`); values are copied, so build a new
        generator after changing them.
    base_dir : str, optional
        Folder for a relative ``waypoints.file`` (e.g. the FMU's resources folder).

    Attributes
    ----------
    scenario : Scenario
        The selected scenario's table row.
    waypoints : Waypoints or None
        The parsed file for the waypoint scenario.
    t_last : float
        Time after which the pose reference stops moving (``inf`` for circle and helix).

    Raises
    ------
    ParameterError
        For invalid parameters; :class:`WaypointError` for a bad waypoint file.
    """

    def __init__(self, params: ReferenceParams, base_dir: Optional[str] = None):
        _check_params(params)
        self.scenario = SCENARIO_BY_ID[params.scenario]
        self.waypoints: Optional[Waypoints] = None
        sid = params.scenario
        setup = reference_setup(real_param_values(params))

        if sid in CIRCULAR_SCENARIOS:
            c = setup[SETUP_SLICES[CIRCULAR_SCENARIOS[sid]]]
            self._pose = lambda t: circular_sample(t, c)
            self.t_last = math.inf
        else:
            if sid == WAYPOINT_SCENARIO:
                self.waypoints = load_waypoints(_waypoint_file(params), base_dir)
                knots = [[float(t), *map(float, q)] for t, q in zip(self.waypoints.t, self.waypoints.pose)]
            else:
                knots = kept_knots(setup[SETUP_SLICES[KNOT_TABLES[sid][0]]])
            self._pose = _PoseKnots(knots)
            self.t_last = knots[-1][0]

        self._dist = setup[SETUP_SLICES["disturbances"]]
        if sid != GUST_SCENARIO:
            self._dist[_DI["gust_on"]] = 0.0
        self._calm = all(self._dist[_DI[f]] == 0.0 for f in ("gust_on", "steady_on", "force_on"))

    # -- evaluation -----------------------------------------------------------------------

    def sample_vector(self, t: float) -> np.ndarray:
        """The reference at time ``t`` as one vector.

        Parameters
        ----------
        t : float
            Time, s.

        Returns
        -------
        ndarray, shape (24,)
            Values ordered as :data:`REF_OUTPUTS` (units in :data:`REF_OUTPUT_INFO`).
        """
        return np.array(self.sample_list(t))

    def sample_list(self, t: float) -> list[float]:
        """:meth:`sample_vector` as a list of 24 plain floats (the FMU's outputs; no numpy)."""
        # Calm: disturbances_sample would give these zeros too, at the cost of two pulses.
        return self._pose(t) + (_ZERO6 if self._calm else disturbances_sample(t, self._dist))

    def sample(self, t: float) -> RefSample:
        """The reference at time ``t`` (s) as a :class:`RefSample` of (3,) arrays."""
        return RefSample.from_vector(self.sample_vector(t))

    def initial_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """EE position (3,) [m] and ZYX Euler angles (3,) [rad] at t = 0."""
        r = self.sample(0.0)
        return r.p.copy(), r.euler.copy()


def real_param_values(params: ReferenceParams) -> list[float]:
    """The Real parameters of ``params`` in :data:`REAL_PARAMS` order (reference_setup's input)."""
    return [float(p.value) for p in iter_params(params) if p.type is float]


def tower_phases(params: ReferenceParams) -> dict[str, tuple[float, float]]:
    """Start and end times (s) of the tower scenario's phases, for plots and checks.

    Keys: ``"wait", "fly", "approach", "hold", "retreat", "back", "gust"`` (gust: from the
    start of its rise to the end of its fall).
    """
    tw, g = params.tower, params.tower.gust
    out, t = {"wait": (0.0, tw.t0)}, tw.t0
    for name in ("fly", "approach", "hold", "retreat", "back"):
        d = getattr(tw, name)
        out[name] = (t, t + d)
        t += d
    g0 = out["hold"][0] + g.delay
    out["gust"] = (g0, g0 + g.rise + g.hold + g.fall)
    return out


def initial_pose(params: ReferenceParams,
                 base_dir: Optional[str] = None) -> tuple[np.ndarray, np.ndarray]:
    """EE pose at t = 0, for placing the UAV (docs/model.md, "Scenarios").

    Returns
    -------
    p_E : ndarray, shape (3,), [m]
        EE position in W.
    euler_E : ndarray, shape (3,), [rad]
        EE ZYX Euler angles.
    """
    return ReferenceGenerator(params, base_dir).initial_pose()


def reference(t: float, params: ReferenceParams, base_dir: Optional[str] = None) -> RefSample:
    """The reference at ``t`` for ``params`` (builds a generator: for one-off use, not loops)."""
    return ReferenceGenerator(params, base_dir).sample(t)


# --------------------------------------------------------------------------------------------
# Native kernels
# --------------------------------------------------------------------------------------------

def kernel_sources() -> list:
    """The reference's arithmetic traced into kernels, for the native Reference FMU.

    Every kernel takes run-time inputs only (no folded constants: one kernel serves every
    parameter value) and writes ``out``; the C signature is
    ``void name(const double *restrict <input>..., double *restrict out)``.

    - ``ref_setup(p) -> setup``: :func:`reference_setup`, ``p`` the ``len(REAL_PARAMS)`` Real
      parameters, ``SETUP_SIZE`` outputs laid out as :data:`SETUP_PARTS`;
    - ``ref_checks(p) -> ok``: :func:`param_checks`, one 1.0/0.0 per rule of :data:`PARAM_RULES`;
    - ``ref_segment_data(k) -> seg``: :func:`segment_data`, 2 * KNOT in, SEGMENT out;
    - ``ref_segment(now, seg) -> pose``: :func:`segment_sample` at ``t = now[0]``, POSE_SIZE out;
    - ``ref_circular(now, c) -> pose``: :func:`circular_sample`;
    - ``ref_disturbances(now, d) -> [wind (3), force (3)]``: :func:`disturbances_sample`.

    build_fmu/cgen.py emits them with its prefix (``uavarm_k_ref_setup``...), beside the tables
    of :func:`native_tables`.

    Returns
    -------
    list of uavarm_core.codegen.KernelSource
    """
    from . import codegen

    n_p = len(REAL_PARAMS)
    specs = (
        ("ref_setup", (("p", n_p),), lambda p: reference_setup(p)),
        ("ref_checks", (("p", n_p),), lambda p: param_checks(p)),
        ("ref_segment_data", (("k", 2 * KNOT),), lambda k: segment_data(k)),
        ("ref_segment", (("now", 1), ("seg", SEGMENT)), lambda t, s: segment_sample(t[0], s)),
        ("ref_circular", (("now", 1), ("c", len(CIRCULAR_FIELDS))), lambda t, c: circular_sample(t[0], c)),
        ("ref_disturbances", (("now", 1), ("d", len(DISTURBANCE_FIELDS))),
         lambda t, d: disturbances_sample(t[0], d)),
    )
    out = []
    for name, args, fn in specs:
        tr = codegen.Tracer()
        syms = [tr.inputs(a, n) for a, n in args]
        out.append(tr.kernel(name, list(zip((a for a, _ in args), syms)), fn(*syms)))
    return out


def _c_string(s: str) -> str:
    out = []
    for b in s.encode("utf-8"):
        ch = chr(b)
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "?":
            out.append("\\?")  # no trigraph can form
        elif 0x20 <= b < 0x7F:
            out.append(ch)
        else:
            out.append(f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def _c_array(ctype: str, name: str, items, per_line: int = 8) -> str:
    items = list(items) or ["0"]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return f"static const {ctype} {name}[{len(items)}] = {{\n    " + ",\n    ".join(lines) + "\n};\n"


@functools.lru_cache(maxsize=1)
def _unicode_tables():
    """(printable ranges >= 0x80, first code points of the decimal digit runs, spaces, line
    breaks) of this Python's Unicode database, as str.isprintable, float(), str.isspace and
    str.splitlines read them."""
    import unicodedata

    printable, start = [], None
    for c in range(0x80, 0x110000):
        if chr(c).isprintable():
            if start is None:
                start = c
        elif start is not None:
            printable.append((start, c - 1))
            start = None
    if start is not None:
        printable.append((start, 0x10FFFF))
    runs = []
    for c in range(0x80, 0x110000):
        d = unicodedata.decimal(chr(c), None)
        if d is not None:
            if d == 0:
                runs.append(c)
            # float() maps each digit to its value; the table keeps runs of ten, 0 to 9
            if not runs or c - runs[-1] != d:
                raise ValueError(f"U+{c:04X}: a decimal digit outside a run of ten")
    spaces = [c for c in range(0x110000) if chr(c).isspace()]
    breaks = [c for c in range(0x110000) if len(f"a{chr(c)}b".splitlines()) == 2]
    return printable, runs, spaces, breaks


def waypoint_tables_c() -> str:
    """C defining ``WAYPOINT_TABLES`` (fmu_src/native/waypoints.h) from this module: the limits,
    the pitch limit, the columns and the Unicode tables of this Python.

    The native Reference FMU's generated model file includes it (build_fmu/cgen.py); the
    parser's tests compile it beside waypoints.c.
    """
    printable, runs, spaces, breaks = _unicode_tables()
    return "\n".join([
        "/* reference.waypoint_tables_c(): the waypoint parser's numbers and Unicode tables "
        f"(Unicode {__import__('unicodedata').unidata_version}). */",
        '#include "waypoints.h"',
        "",
        "static const uint32_t WP_PRINTABLE[][2] = {\n    "
        + ",\n    ".join(", ".join(f"{{0x{a:X}, 0x{b:X}}}" for a, b in printable[i:i + 4])
                         for i in range(0, len(printable), 4)) + "\n};",
        _c_array("uint32_t", "WP_DIGIT_RUNS", [f"0x{c:X}" for c in runs]),
        _c_array("uint32_t", "WP_SPACES", [f"0x{c:X}" for c in spaces]),
        _c_array("uint32_t", "WP_LINE_BREAKS", [f"0x{c:X}" for c in breaks]),
        "const WaypointTables WAYPOINT_TABLES = {",
        f"    {WAYPOINT_MAX_BYTES}u, {WAYPOINT_MAX_LINE}u, {WAYPOINT_MAX_ROWS}u,",
        f"    {PITCH_LIMIT.hex()}, /* PITCH_LIMIT = {PITCH_LIMIT!r} rad */",
        f"    {_c_string(format(math.degrees(PITCH_MARGIN), 'g'))},",
        "    {" + ", ".join(_c_string(c) for c in WAYPOINT_COLUMNS) + "},",
        f"    {_c_string(','.join(WAYPOINT_COLUMNS))},",
        f"    WP_PRINTABLE, {len(printable)},",
        f"    WP_DIGIT_RUNS, {len(runs)},",
        f"    WP_SPACES, {len(spaces)},",
        f"    WP_LINE_BREAKS, {len(breaks)},",
        "};",
        "",
    ])


def native_tables() -> tuple[str, str]:
    """The C tables of the native Reference FMU (fmu_src/native/reference.c), from this module.

    Returns
    -------
    header, body : str
        ``header`` for the generated model header: the sizes and offsets of the kernels' vectors
        (``REF_*``), the scenario table's and the rule table's types and the message texts;
        ``body`` for the generated model file: those tables (``REF_REAL_VRS``, ``REF_SCENARIOS``,
        ``REF_RULES``) and :func:`waypoint_tables_c`.
    """
    from .fmi_support import reference_spec

    spec = reference_spec()
    vr_of = {v.name: k for k, v in enumerate(spec.variables)}
    real_vrs = [vr_of[n] for n in REAL_PARAMS]
    if [spec.variables[vr].kind for vr in real_vrs] != ["Real"] * len(real_vrs):
        raise ValueError("REAL_PARAMS holds a parameter that is not a Real of reference_spec()")
    kinds = {}
    for s in SCENARIOS:
        if s.id in KNOT_TABLES:
            name, n = KNOT_TABLES[s.id]
            kinds[s.id] = ("REF_KNOTS", SETUP_SLICES[name].start, n)
        elif s.id in CIRCULAR_SCENARIOS:
            kinds[s.id] = ("REF_CIRCULAR", SETUP_SLICES[CIRCULAR_SCENARIOS[s.id]].start, 0)
        elif s.id == WAYPOINT_SCENARIO:
            kinds[s.id] = ("REF_WAYPOINTS", 0, 0)
        else:
            raise ValueError(f"scenario {s.name}: no kind for the native FMU")
    try:
        _waypoint_file(ReferenceParams())
    except ParameterError as exc:
        no_file = str(exc)
    header = "\n".join([
        "/* reference.native_tables(): the native Reference FMU's sizes, offsets and messages */",
        f"#define REF_N_REAL {len(REAL_PARAMS)} /* ref_setup's and ref_checks' p: Real parameters, VR order */",
        f"#define REF_KNOT {KNOT} /* t, x, y, z, phi, theta, psi */",
        f"#define REF_SEGMENT {SEGMENT} /* t0, 1/(t1 - t0), pose0 (6), pose1 - pose0 (6) */",
        f"#define REF_POSE_SIZE {POSE_SIZE}",
        f"#define REF_N_OUT {len(REF_OUTPUTS)} /* pose (18), wind (3), force (3): OUTPUT_VRS order */",
        f"#define REF_N_CIRCULAR {len(CIRCULAR_FIELDS)}",
        f"#define REF_N_DISTURBANCE {len(DISTURBANCE_FIELDS)}",
        f"#define REF_SETUP_SIZE {SETUP_SIZE}",
        f"#define REF_SETUP_DISTURBANCES {SETUP_SLICES['disturbances'].start}",
        *(f"#define REF_D_{f.upper()} {_DI[f]}" for f in ("gust_on", "steady_on", "force_on")),
        f"#define REF_GUST_SCENARIO {GUST_SCENARIO}",
        f"#define REF_MAX_KNOTS {max(n for _, n in KNOT_TABLES.values())}",
        f"#define REF_N_SCENARIOS {len(SCENARIOS)}",
        f"#define REF_N_RULES {len(PARAM_RULES)}",
        f"#define REF_VR_SCENARIO {vr_of['scenario']}",
        f"#define REF_VR_WAYPOINTS_FILE {vr_of['waypoints.file']}",
        f"#define REF_SCENARIO_REASON {_c_string(SCENARIO_REASON)}",
        f"#define REF_NO_FILE_MESSAGE {_c_string(no_file)}",
        "typedef enum { REF_KNOTS, REF_CIRCULAR, REF_WAYPOINTS } RefKind;",
        "/* A scenario: its id, name, kind and, for REF_KNOTS, its knot table in ref_setup's output",
        " * (at, n knots); for REF_CIRCULAR the offset of its constants. */",
        "typedef struct { int id; const char *name; RefKind kind; int at; int n_knots; } RefScenario;",
        "/* A rule of reference.PARAM_RULES: ref_checks' out[k] is 1.0 where it holds; the message",
        " * names p[real] as `name`. */",
        "typedef struct { int real; const char *name; const char *what; } RefRule;",
        "extern const fmi2ValueReference REF_REAL_VRS[REF_N_REAL];",
        "extern const RefScenario REF_SCENARIOS[REF_N_SCENARIOS];",
        "extern const RefRule REF_RULES[REF_N_RULES];",
        "",
    ])
    body = "\n".join([
        "/* reference.native_tables() */",
        _c_array("fmi2ValueReference", "REF_REAL_VRS", [str(vr) for vr in real_vrs]).replace("static ", "", 1),
        "const RefScenario REF_SCENARIOS[REF_N_SCENARIOS] = {",
        ",\n".join(f"    {{{s.id}, {_c_string(s.name)}, {kinds[s.id][0]}, {kinds[s.id][1]}, {kinds[s.id][2]}}}"
                   for s in SCENARIOS),
        "};",
        "const RefRule REF_RULES[REF_N_RULES] = {",
        ",\n".join(f"    {{{REAL_PARAMS.index(r.name)}, {_c_string(r.name)}, {_c_string(r.what)}}}"
                   for r in PARAM_RULES),
        "};",
        "",
        waypoint_tables_c(),
    ])
    return header, body
