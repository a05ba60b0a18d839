"""End-effector reference trajectories and scenario disturbances (docs/model.md, "Scenarios").

Each scenario is an analytic EE pose ``[p (3), euler (3)]`` with exact first and second time
derivatives, plus the scenario's wind and external force. Everything here is pure Python and
numpy; the UAVARMReference FMU only unpacks parameters, calls
:meth:`ReferenceGenerator.sample_vector` and copies the result to the outputs named in
:data:`REF_OUTPUTS`.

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
import io
import math
import os
from dataclasses import dataclass
from typing import NamedTuple, Optional, Sequence

import numpy as np

from .paramtools import ParameterError, group, iter_params, param, vector
from .rotation import euler_to_rot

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
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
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
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return u - 0.5
    u2 = u * u
    return u2 * u2 * (2.5 + u * (-3.0 + u))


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
    if t < t0 + rise + hold:
        return quintic_blend((t - t0) / rise)[0]
    return 1.0 - quintic_blend((t - t0 - rise - hold) / fall)[0]


# --------------------------------------------------------------------------------------------
# Waypoint files
# --------------------------------------------------------------------------------------------

WAYPOINT_COLUMNS = ("t", "x", "y", "z", "phi", "theta", "psi")
"""Columns of a waypoint CSV file (SI units, rad)."""

WAYPOINT_HOLD = 2.0
"""Time [s] a waypoint run goes on after the file's last waypoint, holding its pose: the run
lasts as long as the file, plus this settling time."""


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
        value, a time not greater than the previous one, fewer than two rows, or a pitch within
        :data:`PITCH_MARGIN` of +-90 deg.
    """
    import csv  # here: only the waypoint scenario reads a file

    header: Optional[list[str]] = None
    header_line = 0
    times: list[float] = []
    poses: list[list[float]] = []
    last_line = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        last_line = lineno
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
        with open(full, encoding="utf-8-sig") as f:
            text = f.read()
    except OSError as e:
        raise WaypointError(full, None, f"cannot read the file ({e.strerror or e}); set "
                            "waypoints.file to an existing CSV file") from None
    except UnicodeDecodeError as e:
        raise WaypointError(full, None, f"not a UTF-8 text file ({e.reason})") from None
    return parse_waypoints(text, full)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------

def _require(ok: bool, name: str, value: float, what: str) -> None:
    if not ok:
        raise ParameterError(f"reference parameter {name} = {value!r}: {what}")


def _check_params(params: ReferenceParams) -> None:
    """Everything of :func:`validate_reference_params` that does not read a file."""
    for p in iter_params(params):
        if p.type is float:
            _require(math.isfinite(p.value), p.name, p.value, "must be finite")
    _require(params.scenario in SCENARIO_BY_ID, "scenario", params.scenario,
             "unknown scenario id; known: " + ", ".join(f"{s.id} {s.name}" for s in SCENARIOS))

    positive = (
        "step.T", "circle.radius", "circle.ramp", "helix.radius", "helix.ramp", "wrist.move",
        "tower.fly", "tower.approach", "tower.retreat", "tower.back", "tower.gust.rise",
        "tower.gust.fall", "force.rise", "force.fall",
    )
    non_negative = (
        "step.t0", "wrist.t0", "wrist.hold", "tower.t0", "tower.hold", "tower.standoff",
        "tower.gust.speed", "tower.gust.delay", "tower.gust.hold", "force.hold",
    )
    values = {p.name: p.value for p in iter_params(params)}
    for name in positive:
        _require(values[name] > 0.0, name, values[name], "must be > 0")
    for name in non_negative:
        _require(values[name] >= 0.0, name, values[name], "must be >= 0")

    limit = f"must stay {math.degrees(PITCH_MARGIN):g} deg clear of +-90 deg EE pitch " \
            f"(|value| <= {PITCH_LIMIT:.4f} rad)"
    _require(abs(params.wrist.pitch) <= PITCH_LIMIT, "wrist.pitch", params.wrist.pitch, limit)
    _require(abs(params.tower.tilt) <= PITCH_LIMIT, "tower.tilt", params.tower.tilt, limit)

    for prefix, vec, needed in (("tower.gust.dir", params.tower.gust.dir,
                                 params.tower.gust.speed != 0.0),
                                ("force.dir", params.force.dir, params.force.magnitude != 0.0)):
        norm = math.sqrt(vec.x * vec.x + vec.y * vec.y + vec.z * vec.z)
        _require(norm > 0.0 or not needed, prefix + ".x", vec.x,
                 f"{prefix}.x|y|z is the zero vector; give a direction")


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

_ZERO6 = (0.0,) * 6


class _PoseKnots:
    """Piecewise quintic (rest-to-rest) path through poses ``[x, y, z, phi, theta, psi]``.

    Held at the first pose before the first knot and at the last pose after the last one.
    """

    def __init__(self, times: Sequence[float], poses: Sequence[Sequence[float]]):
        self.times = [float(t) for t in times]
        self.poses = [tuple(float(c) for c in q) for q in poses]
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError(f"knot times must increase strictly: {self.times}")
        # Per segment: start pose, pose change, 1/duration (precomputed for the 1 ms loop).
        self._segments = [
            (q0, tuple(b - a for a, b in zip(q0, q1)), 1.0 / (t1 - t0))
            for t0, t1, q0, q1 in zip(self.times, self.times[1:], self.poses, self.poses[1:])
        ]

    def __call__(self, t: float) -> list[float]:
        """``[pose (6), pose rate (6), pose acc (6)]`` at ``t``."""
        k = bisect.bisect_right(self.times, t) - 1
        if k < 0:
            return [*self.poses[0], *_ZERO6, *_ZERO6]
        if k >= len(self._segments):
            return [*self.poses[-1], *_ZERO6, *_ZERO6]
        q0, dq, inv = self._segments[k]
        s, ds, dds = quintic_blend((t - self.times[k]) * inv)
        ds *= inv
        dds *= inv * inv
        return ([a + d * s for a, d in zip(q0, dq)] + [d * ds for d in dq]
                + [d * dds for d in dq])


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
        self._knots: Optional[_PoseKnots] = None
        sid = params.scenario

        if sid == _CIRCLE or sid == _HELIX:
            c = params.circle if sid == _CIRCLE else params.helix
            self._radius, self._rate, self._ramp = c.radius, c.rate, c.ramp
            self._center = (c.center.x, c.center.y, c.center.z)
            self._climb = params.helix.climb if sid == _HELIX else 0.0
            # Yaw along the horizontal tangent: +90 deg ahead of the radius when turning
            # counter-clockwise, -90 deg when clockwise; the circle keeps yaw 0.
            self._follow_tangent = sid == _HELIX
            self._yaw_offset = math.copysign(0.5 * math.pi, self._rate)
            self._pose = self._circular
            self.t_last = math.inf
        else:
            self._knots = self._build_knots(params, base_dir)
            self._pose = self._knots
            self.t_last = self._knots.times[-1]

        # Wind: a steady part in every scenario (None when calm, so that a calm run adds
        # nothing and stays bit-identical to a run without it), and only the tower scenario
        # has a gust, timed relative to reaching the bulb.
        w = params.wind.steady
        self._steady_wind = (w.x, w.y, w.z) if (w.x, w.y, w.z) != (0.0, 0.0, 0.0) else None
        self._gust = None
        if sid == _TOWER and params.tower.gust.speed != 0.0:
            tw, g = params.tower, params.tower.gust
            n = math.sqrt(g.dir.x ** 2 + g.dir.y ** 2 + g.dir.z ** 2)
            t_bulb = tw.t0 + tw.fly + tw.approach
            self._gust = (t_bulb + g.delay, g.rise, g.hold, g.fall,
                          tuple(g.speed * c / n for c in (g.dir.x, g.dir.y, g.dir.z)))
        self._force = None
        f = params.force
        if f.magnitude != 0.0:
            n = math.sqrt(f.dir.x ** 2 + f.dir.y ** 2 + f.dir.z ** 2)
            self._force = (f.t0, f.rise, f.hold, f.fall,
                           tuple(f.magnitude * c / n for c in (f.dir.x, f.dir.y, f.dir.z)))

    # -- construction ---------------------------------------------------------------------

    def _build_knots(self, params: ReferenceParams, base_dir: Optional[str]) -> _PoseKnots:
        sid = params.scenario
        if sid == _HOVER:
            h = params.hover
            return _PoseKnots([0.0], [(h.p.x, h.p.y, h.p.z, 0.0, 0.0, h.psi)])
        if sid == _STEP:
            s = params.step
            q0 = (s.p0.x, s.p0.y, s.p0.z, 0.0, 0.0, 0.0)
            q1 = (s.p0.x + s.dx, s.p0.y + s.dy, s.p0.z + s.dz, 0.0, 0.0, s.dpsi)
            return _PoseKnots([s.t0, s.t0 + s.T], [q0, q1])
        if sid == _WRIST:
            return _wrist_knots(params.wrist)
        if sid == _TOWER:
            return _tower_knots(params.tower)
        self.waypoints = load_waypoints(_waypoint_file(params), base_dir)
        return _PoseKnots(self.waypoints.t, self.waypoints.pose)

    # -- evaluation -----------------------------------------------------------------------

    def _circular(self, t: float) -> list[float]:
        """Circle / helix: ``[pose (6), pose rate (6), pose acc (6)]`` with a ramped rate."""
        S, dS, ddS = ramped_phase(t, self._ramp)
        rate, r = self._rate, self._radius
        ph, dph, ddph = rate * S, rate * dS, rate * ddS
        c, s = math.cos(ph), math.sin(ph)
        cx, cy, cz = self._center
        k = self._climb
        centripetal = r * dph * dph
        if self._follow_tangent:
            yaw = (ph + self._yaw_offset, dph, ddph)
        else:
            yaw = (0.0, 0.0, 0.0)
        return [
            cx + r * c, cy + r * s, cz + k * S, 0.0, 0.0, yaw[0],
            -r * dph * s, r * dph * c, k * dS, 0.0, 0.0, yaw[1],
            -r * ddph * s - centripetal * c, r * ddph * c - centripetal * s, k * ddS,
            0.0, 0.0, yaw[2],
        ]

    def _disturbances(self, t: float) -> list[float]:
        """``[wind (3), force (3)]`` at ``t``."""
        if self._gust is None and self._force is None and self._steady_wind is None:  # calm: nothing to evaluate
            return [0.0] * 6
        out = [0.0] * 6
        if self._gust is not None:
            t0, rise, hold, fall, amp = self._gust
            w = pulse(t, t0, rise, hold, fall)
            out[0:3] = [w * a for a in amp]
        if self._steady_wind is not None:
            out[0:3] = [s + g for s, g in zip(self._steady_wind, out[0:3])]
        if self._force is not None:
            t0, rise, hold, fall, amp = self._force
            w = pulse(t, t0, rise, hold, fall)
            out[3:6] = [w * a for a in amp]
        return out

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
        return self._pose(t) + self._disturbances(t)

    def sample(self, t: float) -> RefSample:
        """The reference at time ``t`` (s) as a :class:`RefSample` of (3,) arrays."""
        return RefSample.from_vector(self.sample_vector(t))

    def initial_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """EE position (3,) [m] and ZYX Euler angles (3,) [rad] at t = 0."""
        r = self.sample(0.0)
        return r.p.copy(), r.euler.copy()


def _wrist_knots(w: WristParams) -> _PoseKnots:
    x, y, z = w.p.x, w.p.y, w.p.z
    r, p = w.roll, w.pitch
    # docs/model.md, "Scenarios": roll 0->r, pitch 0->p, roll r->-r, pitch p->-p, roll and
    # pitch ->0, yaw 0->yaw.
    attitudes = [(r, 0.0, 0.0), (r, p, 0.0), (-r, p, 0.0), (-r, -p, 0.0), (0.0, 0.0, 0.0),
                 (0.0, 0.0, w.yaw)]
    t = w.t0
    times, poses = [t], [(x, y, z, 0.0, 0.0, 0.0)]
    for k, att in enumerate(attitudes):
        if k > 0 and w.hold > 0.0:
            t += w.hold
            times.append(t)
            poses.append(poses[-1])
        t += w.move
        times.append(t)
        poses.append((x, y, z, *att))
    return _PoseKnots(times, poses)


def tower_tool_axis(tilt: float, psi: float) -> np.ndarray:
    """Unit tool axis in W (``-z`` of the EE frame) at EE Euler ``[0, -tilt, psi]``, shape (3,)."""
    return euler_to_rot(np.array([0.0, -tilt, psi])) @ np.array([0.0, 0.0, -1.0])


def _tower_knots(tw: TowerParams) -> _PoseKnots:
    start = (tw.start.x, tw.start.y, tw.start.z)
    bulb = (tw.bulb.x, tw.bulb.y, tw.bulb.z)
    axis = tower_tool_axis(tw.tilt, tw.psi)
    standoff = tuple(b - tw.standoff * a for b, a in zip(bulb, axis))
    level = (0.0, 0.0, tw.psi)
    tilted = (0.0, -tw.tilt, tw.psi)
    times, poses = [], []
    t = tw.t0
    for duration, q in (
        (0.0, (*start, *level)),          # leave the start
        (tw.fly, (*standoff, *level)),     # stand-off point, tool still straight down
        (tw.approach, (*bulb, *tilted)),   # on the bulb, tool tilted
        (tw.hold, (*bulb, *tilted)),       # hold through the gust
        (tw.retreat, (*standoff, *level)),
        (tw.back, (*start, *level)),
    ):
        if duration == 0.0 and times:
            continue                       # a zero hold adds no knot
        t += duration
        times.append(t)
        poses.append(q)
    return _PoseKnots(times, poses)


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
