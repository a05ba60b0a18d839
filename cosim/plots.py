"""Figures and an animated GIF of one co-simulation result (columns ``<instance>.<variable>``).

A result is a numpy structured array or a mapping of equal-length 1-D arrays, with a ``time``
column and the FMU variables of docs/model.md ("FMU interfaces") under the instance names ``plant``,
``controller`` and ``reference``. Figures whose columns are absent are skipped, so the same
call serves a closed-loop run and a plant-only run. Rendering uses the Agg backend only.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

DPI = 110

# Defaults of docs/model.md, "Parameters". cosim/ does not import the core package, so they are repeated
# here; tests/test_plots.py checks them against uavarm_core.params so they cannot drift.
DEFAULT_LIMITS = {"f_max": 10.0, "tau_max": 5.0}
DEFAULT_CHAIN_GEOMETRY = {"d0": 0.05, "l1": 0.15, "l2": 0.25, "L": 0.215}
# Plant parameter names accepted as aliases, so a plant parameter dict slice can be passed.
_LIMIT_ALIASES = {"rotor.f_max": "f_max", "arm.tau_max": "tau_max"}
_GEOMETRY_ALIASES = {"arm.d0": "d0", "arm.l1": "l1", "arm.l2": "l2", "rotor.L": "L"}

ROTOR_ANGLES_DEG = (45.0, 135.0, 225.0, 315.0)   # rotor i at L [cos a_i, sin a_i, 0] in B
ROTOR_DISC_RATIO = 0.4                           # drawn disc radius / rotor arm length

# Without a measurement window, errors are quoted after the start transient.
T_SETTLE = 5.0
# The Lyapunov plot's log axis spans at most this many decades below the peak of V, and never
# goes below V_FLOOR: an exact start on the reference gives V ~ 1e-32, which would squash the
# range where the run actually lives.
V_DECADES = 9
V_FLOOR = 1e-12
# Close-up of the reach: a cube of this edge [m] around the marked target.
CLOSE_UP_EDGE = 0.8

# Animation budget: a GIF of at most this many frames stays under ~5 MB at 480 px and renders
# in well under a minute; longer runs get a lower frame rate, never a truncated run.
MAX_FRAMES = 300
ANIMATION_SIZE_PX = 480
FOLLOW_WINDOW = 1.5   # m, edge of the cube that follows the UAV
# window="auto" keeps the camera still when the whole scene fits in a cube this large [m]:
# a still background is cheaper to draw and compresses to a fraction of a following one.
AUTO_STILL_EXTENT = 2.5
FOLLOW_DEAD_BAND = 0.15   # fraction of the window the UAV may drift before the camera moves

XYZ = ("x", "y", "z")
EULER = ("phi", "theta", "psi")
QUAT = ("w", "x", "y", "z")

FILES = ("ee_path_3d.png", "ee_errors.png", "uav_attitude.png", "joints.png", "inputs.png",
         "lyapunov.png")


class ResultColumnsError(KeyError):
    """The result lacks columns that a figure or the animation cannot do without."""

    def __str__(self):  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class PlotOptionError(ValueError):
    """An unknown key in ``limits`` or ``chain_geometry``."""


# --------------------------------------------------------------------------------------------
# Result access
# --------------------------------------------------------------------------------------------

class _Columns:
    """Uniform read access to a structured array or a mapping of 1-D arrays."""

    def __init__(self, result):
        names = getattr(getattr(result, "dtype", None), "names", None)
        if names is not None:
            self._names = set(names)
        elif isinstance(result, Mapping) or hasattr(result, "keys"):
            self._names = set(result.keys())
        else:
            raise TypeError(
                f"result must be a numpy structured array or a mapping of 1-D arrays, "
                f"not {type(result).__name__}"
            )
        self._result = result
        if "time" not in self._names:
            raise ResultColumnsError("result has no 'time' column")
        self.t = self.get("time")

    def has(self, *names: str) -> bool:
        return all(n in self._names for n in names)

    def any(self, *names: str) -> bool:
        return any(n in self._names for n in names)

    def get(self, name: str) -> np.ndarray:
        if name not in self._names:
            raise ResultColumnsError(f"result has no column {name!r}")
        return np.asarray(self._result[name], dtype=float).reshape(-1)

    def stack(self, prefix: str, keys=XYZ) -> np.ndarray:
        """Columns ``prefix.k`` for k in keys, shape (N, len(keys))."""
        return np.column_stack([self.get(f"{prefix}.{k}") for k in keys])

    def require(self, *names: str, what: str) -> None:
        missing = [n for n in names if n not in self._names]
        if missing:
            raise ResultColumnsError(f"{what} needs the columns {missing}; the result lacks them")


def _merge_options(user, defaults: dict, aliases: dict, what: str) -> dict:
    out = dict(defaults)
    for key, value in (user or {}).items():
        key = aliases.get(key, key)
        if key not in defaults:
            raise PlotOptionError(
                f"unknown {what} key {key!r}; known: {sorted(defaults) + sorted(aliases)}"
            )
        out[key] = float(value)
    return out


# --------------------------------------------------------------------------------------------
# Rotations (vectorised over leading axes)
# --------------------------------------------------------------------------------------------

def euler_to_rot(euler: np.ndarray) -> np.ndarray:
    """``R = Rz(psi) Ry(theta) Rx(phi)`` (docs/model.md, "Frames and conventions").

    Parameters
    ----------
    euler : ndarray, shape (..., 3), [rad]
        ``[phi, theta, psi]``.

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
    """
    e = np.asarray(euler, dtype=float)
    cf, sf = np.cos(e[..., 0]), np.sin(e[..., 0])
    ct, st = np.cos(e[..., 1]), np.sin(e[..., 1])
    cp, sp = np.cos(e[..., 2]), np.sin(e[..., 2])
    R = np.empty(e.shape[:-1] + (3, 3))
    R[..., 0, 0] = cp * ct
    R[..., 0, 1] = cp * st * sf - sp * cf
    R[..., 0, 2] = cp * st * cf + sp * sf
    R[..., 1, 0] = sp * ct
    R[..., 1, 1] = sp * st * sf + cp * cf
    R[..., 1, 2] = sp * st * cf - cp * sf
    R[..., 2, 0] = -st
    R[..., 2, 1] = ct * sf
    R[..., 2, 2] = ct * cf
    return R


def quat_to_rot(quat: np.ndarray) -> np.ndarray:
    """Rotation of a quaternion ``(w, x, y, z)`` (scalar first, Hamilton), normalised first.

    Parameters
    ----------
    quat : ndarray, shape (..., 4)

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
    """
    q = np.asarray(quat, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle on SO(3) between rotations, ``|log(Ra^T Rb)|``.

    Parameters
    ----------
    Ra, Rb : ndarray, shape (..., 3, 3)

    Returns
    -------
    angle : ndarray, shape (...), [rad], in [0, pi]
    """
    M = np.swapaxes(Ra, -1, -2) @ Rb
    # atan2 of the antisymmetric and symmetric parts keeps full precision near 0, where
    # arccos((tr - 1) / 2) loses half the digits.
    c = 0.5 * (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1.0)
    w = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                  M[..., 1, 0] - M[..., 0, 1]], axis=-1)
    s = 0.5 * np.linalg.norm(w, axis=-1)
    return np.arctan2(s, c)


def attitude_error(euler_actual: np.ndarray, euler_ref: np.ndarray) -> np.ndarray:
    """Geodesic angle between two attitudes given as ZYX Euler angles.

    Parameters
    ----------
    euler_actual, euler_ref : ndarray, shape (..., 3), [rad]
        ``[phi, theta, psi]`` with ``R = Rz(psi) Ry(theta) Rx(phi)``.

    Returns
    -------
    angle : ndarray, shape (...), [rad], in [0, pi]
    """
    return rotation_angle(euler_to_rot(euler_actual), euler_to_rot(euler_ref))


def _rx(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 0, 0] = 1.0
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def _ry(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 1, 1] = 1.0
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def arm_points(p: np.ndarray, R: np.ndarray, q1: np.ndarray, q2: np.ndarray,
               geometry: dict | None = None) -> np.ndarray:
    """World positions of the body origin, joint 1, joint 2 and the tool point (docs/model.md, "The arm").

    Parameters
    ----------
    p : ndarray, shape (N, 3), [m]
    R : ndarray, shape (N, 3, 3)
        ``R_WB``.
    q1, q2 : ndarray, shape (N,), [rad]
    geometry : dict, optional
        ``d0``, ``l1``, ``l2`` [m] overriding :data:`DEFAULT_CHAIN_GEOMETRY`.

    Returns
    -------
    points : ndarray, shape (N, 4, 3), [m]
    """
    g = _merge_options(geometry, DEFAULT_CHAIN_GEOMETRY, _GEOMETRY_ALIASES, "chain_geometry")
    b = np.array([0.0, 0.0, -g["d0"]])
    R1 = R @ _rx(q1)
    R2 = R1 @ _ry(q2)
    j1 = p + R @ b
    j2 = j1 + R1 @ np.array([0.0, 0.0, -g["l1"]])
    tool = j2 + R2 @ np.array([0.0, 0.0, -g["l2"]])
    return np.stack([p, j1, j2, tool], axis=1)


def rotor_points(p: np.ndarray, R: np.ndarray, L: float) -> np.ndarray:
    """World positions of the four rotor hubs, shape (N, 4, 3), [m]."""
    a = np.radians(ROTOR_ANGLES_DEG)
    hubs_B = L * np.column_stack([np.cos(a), np.sin(a), np.zeros(4)])     # (4, 3)
    return p[:, None, :] + np.einsum("nij,kj->nki", R, hubs_B)


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------

def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _heading(title: str, what: str) -> str:
    return f"{title}: {what}" if title else what


def _finish_time_axes(axes, t: np.ndarray) -> None:
    for ax in axes:
        ax.grid(True, alpha=0.4)
        ax.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)
        handles = ax.get_legend_handles_labels()[0]
        if handles:
            # Above the axes, right-aligned: never on top of the curves.
            ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize=8,
                      ncol=min(len(handles), 6), frameon=False, borderaxespad=0.1,
                      handlelength=1.8, columnspacing=1.2)
    axes[-1].set_xlabel("time [s]")


def _window_mask(t: np.ndarray, window) -> np.ndarray:
    """Samples inside ``window`` (the same closed interval the run summary measures over)."""
    return (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)


def _stats(t: np.ndarray, y: np.ndarray, unit: str, window) -> str:
    """RMS and max of |y| over the measurement window (the whole run without one)."""
    m = np.isfinite(y) & (_window_mask(t, window) if window is not None else True)
    if not np.any(m):
        return ""
    since = f"{window[0]:g}-{window[1]:g} s" if window is not None else "whole run"
    return (f" ({since}: RMS {np.sqrt(np.mean(y[m] ** 2)):.3g} {unit}, "
            f"max {np.max(np.abs(y[m])):.3g} {unit})")


def _shade_outside(ax, t: np.ndarray, window) -> None:
    if window is None:
        return
    if window[0] > t[0]:
        ax.axvspan(t[0], window[0], color="0.5", alpha=0.08, lw=0)
    if window[1] < t[-1]:
        ax.axvspan(window[1], t[-1], color="0.5", alpha=0.08, lw=0)


def _default_window(t: np.ndarray):
    """From the end of the start transient to the end, when the caller gives no window."""
    return (float(t[0] + T_SETTLE), float(t[-1])) if t[-1] > t[0] + T_SETTLE else None


def _set_equal_3d(ax, *clouds: np.ndarray, margin: float = 0.08, min_span: float = 0.2) -> None:
    pts = np.concatenate([c.reshape(-1, 3) for c in clouds if c is not None and c.size])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.5 * max(float(np.max(hi - lo)) * (1.0 + 2.0 * margin), min_span)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))


def _fig_ee_path(c: _Columns, title: str, limits: dict, window=None, marks=None):
    if not c.has(*(f"plant.ee.p.{k}" for k in XYZ)):
        return None
    ee = c.stack("plant.ee.p")
    ref = c.stack("reference.ref.p") if c.has(*(f"reference.ref.p.{k}" for k in XYZ)) else None
    body = c.stack("plant.p") if c.has(*(f"plant.p.{k}" for k in XYZ)) else None
    marks = {k: np.asarray(v, dtype=float).reshape(3) for k, v in (marks or {}).items()}
    target = next(iter(marks.items()), None)
    # A close-up only when the target is small against the whole scene (at equal axes the
    # reach of the tower's bulb is a few pixels).
    scene = np.concatenate([a for a in (ee, ref, body) if a is not None])
    extent = float(np.nanmax(np.ptp(scene, axis=0))) if scene.size else 0.0
    close_up = target is not None and extent > 3.0 * CLOSE_UP_EDGE

    fig = _figure(13.0 if close_up else 7.0, 6.5)
    panels = [fig.add_subplot(1, 2 if close_up else 1, 1, projection="3d")]
    if close_up:
        panels.append(fig.add_subplot(1, 2, 2, projection="3d"))
    for i, ax in enumerate(panels):
        clip = {"axlim_clip": i > 0}  # the close-up shows only what lies inside its cube
        if body is not None:
            ax.plot(*body.T, color="0.55", lw=0.9, alpha=0.45, label="UAV body (CoM)", **clip)
        ax.plot(*ee.T, color="tab:blue", lw=1.6, label="EE actual", **clip)
        if ref is not None:   # on top: with mm errors the actual path would hide it
            ax.plot(*ref.T, color="tab:green", ls="--", lw=1.2, label="EE reference", **clip)
        # start and end often coincide (tower flies back): a hollow ring around a filled dot
        ax.scatter(*ee[0], facecolors="none", edgecolors="tab:green", marker="o", s=110, lw=1.6,
                   depthshade=False, label="start")
        ax.scatter(*ee[-1], color="tab:red", marker="o", s=18, depthshade=False, label="end")
        for (name, point), colour in zip(marks.items(), ("tab:orange", "tab:purple", "tab:brown")):
            ax.scatter(*point, color=colour, marker="*", s=160, depthshade=False, label=name)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        if i == 0:
            _set_equal_3d(ax, ee, ref, body)
            ax.legend(loc="upper left", fontsize=8)
            ax.set_title(_heading(title, "end-effector path (equal axes)"), fontsize=10)
        else:
            _cube(ax, target[1], 0.5 * CLOSE_UP_EDGE)
            ax.set_box_aspect((1.0, 1.0, 1.0))
            ax.set_title(f"close-up: {CLOSE_UP_EDGE:g} m around the {target[0]} (equal axes)",
                         fontsize=10)
    return fig


def _fig_ee_errors(c: _Columns, title: str, limits: dict, window=None, marks=None):
    pos = c.has(*(f"plant.ee.p.{k}" for k in XYZ), *(f"reference.ref.p.{k}" for k in XYZ))
    att = c.has(*(f"plant.ee.euler.{k}" for k in EULER),
                *(f"reference.ref.euler.{k}" for k in EULER))
    if not (pos or att):
        return None
    t = c.t
    n_rows = 2 * pos + att
    fig = _figure(9.0, 2.4 * n_rows + 0.8)
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    row = 0
    if pos:
        e_mm = 1e3 * (c.stack("plant.ee.p") - c.stack("reference.ref.p"))
        ax = axes[row]
        for k, col in zip(XYZ, ("tab:red", "tab:green", "tab:blue")):
            ax.plot(t, e_mm[:, XYZ.index(k)], color=col, lw=1.0, label=f"e_{k}")
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel("EE position error [mm]")
        ax = axes[row + 1]
        norm = np.linalg.norm(e_mm, axis=1)
        ax.plot(t, norm, color="k", lw=1.2, label="|e_p|" + _stats(t, norm, "mm", window))
        if c.has("controller.err.pos"):
            ax.plot(t, 1e3 * c.get("controller.err.pos"), color="tab:orange", ls="--", lw=1.0,
                    label="controller err.pos")
        ax.set_ylabel("|EE position error| [mm]")
        ax.set_ylim(bottom=0.0)
        row += 2
    if att:
        ang = np.degrees(attitude_error(c.stack("plant.ee.euler", EULER),
                                        c.stack("reference.ref.euler", EULER)))
        ax = axes[row]
        ax.plot(t, ang, color="k", lw=1.2, label="geodesic angle" + _stats(t, ang, "deg", window))
        if c.has("controller.err.att"):
            ax.plot(t, np.degrees(c.get("controller.err.att")), color="tab:orange", ls="--",
                    lw=1.0, label="controller err.att")
        ax.set_ylabel("EE attitude error [deg]")
        ax.set_ylim(bottom=0.0)
    for ax in axes:
        _shade_outside(ax, t, window)
    _finish_time_axes(axes, t)
    shaded = " (grey: outside the measurement window)" if window is not None else ""
    fig.suptitle(_heading(title, "end-effector tracking errors, actual - reference" + shaded))
    fig.tight_layout()
    return fig


def _fig_uav_attitude(c: _Columns, title: str, limits: dict, window=None, marks=None):
    present = [k for k in EULER if c.has(f"plant.euler.{k}")]
    if not present:
        return None
    t = c.t
    fig = _figure(9.0, 2.0 * len(present) + 0.8)
    axes = fig.subplots(len(present), 1, sharex=True, squeeze=False)[:, 0]
    label = {"phi": "roll phi", "theta": "pitch theta", "psi": "yaw psi"}
    for ax, k in zip(axes, present):
        y = c.get(f"plant.euler.{k}")
        if k == "psi":   # yaw is reported in (-pi, pi]; unwrap so a full turn reads as one
            y = np.unwrap(y)
        ax.plot(t, np.degrees(y), color="tab:blue", lw=1.1, label=f"UAV {label[k]}")
        ref = f"reference.ref.euler.{k}"
        if k == "psi" and c.has(ref):
            ax.plot(t, np.degrees(np.unwrap(c.get(ref))), color="tab:green", ls="--", lw=1.0,
                    label="EE reference yaw")
        ax.set_ylabel(f"{label[k]} [deg]")
    _finish_time_axes(axes, t)
    fig.suptitle(_heading(title, "UAV attitude (ZYX Euler)"))
    fig.tight_layout()
    return fig


def _fig_joints(c: _Columns, title: str, limits: dict, window=None, marks=None):
    angles = [n for n in ("q1", "q2") if c.has(f"plant.{n}")]
    rates = [n for n in ("dq1", "dq2") if c.has(f"plant.{n}")]
    if not (angles or rates):
        return None
    t = c.t
    rows = [r for r in (angles, rates) if r]
    fig = _figure(9.0, 2.6 * len(rows) + 0.8)
    axes = fig.subplots(len(rows), 1, sharex=True, squeeze=False)[:, 0]
    names = {"q1": "q1 (roll)", "q2": "q2 (tilt)", "dq1": "dq1", "dq2": "dq2"}
    for ax, row in zip(axes, rows):
        for n, col in zip(row, ("tab:purple", "tab:orange")):
            ax.plot(t, np.degrees(c.get(f"plant.{n}")), color=col, lw=1.1, label=names[n])
        ax.set_ylabel("joint angle [deg]" if row is angles else "joint rate [deg/s]")
    _finish_time_axes(axes, t)
    fig.suptitle(_heading(title, "arm joints"))
    fig.tight_layout()
    return fig


def _fig_inputs(c: _Columns, title: str, limits: dict, window=None, marks=None):
    rotors = [f"plant.rotor.f{i}" for i in range(1, 5)]
    panels = []
    if c.has("controller.u.f"):
        panels.append("thrust")
    if c.any(*(f"controller.u.tau_{k}" for k in XYZ)):
        panels.append("body")
    if c.any("controller.u.tau_q1", "controller.u.tau_q2"):
        panels.append("joint")
    if c.any(*rotors):
        panels.append("rotor")
    if not panels:
        return None
    t = c.t
    fig = _figure(9.0, 2.3 * len(panels) + 0.8)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    lim_style = dict(color="tab:red", ls="--", lw=0.9)
    for ax, panel in zip(axes, panels):
        if panel == "thrust":
            ax.plot(t, c.get("controller.u.f"), color="k", lw=1.1, label="u.f (commanded)")
            if c.has(*rotors):
                total = sum(c.get(r) for r in rotors)
                ax.plot(t, total, color="tab:orange", ls="--", lw=1.0,
                        label="sum of rotor thrusts (applied)")
            ax.set_ylabel("total thrust [N]")
        elif panel == "body":
            for k, col in zip(XYZ, ("tab:red", "tab:green", "tab:blue")):
                name = f"controller.u.tau_{k}"
                if c.has(name):
                    ax.plot(t, c.get(name), color=col, lw=1.0, label=f"tau_{k}")
            ax.set_ylabel("body torque [N.m]")
        elif panel == "joint":
            for k, col in zip(("q1", "q2"), ("tab:purple", "tab:orange")):
                name = f"controller.u.tau_{k}"
                if c.has(name):
                    ax.plot(t, c.get(name), color=col, lw=1.0, label=f"tau_{k}")
            tm = limits["tau_max"]
            ax.axhline(tm, label=f"±tau_max = {tm:g} N.m", **lim_style)
            ax.axhline(-tm, **lim_style)
            ax.set_ylabel("joint torque [N.m]")
        else:
            for i, (name, col) in enumerate(zip(rotors, ("C0", "C1", "C2", "C3")), start=1):
                if c.has(name):
                    ax.plot(t, c.get(name), color=col, lw=1.0, label=f"f{i}")
            fm = limits["f_max"]
            ax.axhline(fm, label=f"[0, f_max = {fm:g} N]", **lim_style)
            ax.axhline(0.0, **lim_style)
            ax.set_ylabel("rotor thrust [N]")
    _finish_time_axes(axes, t)
    fig.suptitle(_heading(title, "inputs"))
    fig.tight_layout()
    return fig


def _fig_lyapunov(c: _Columns, title: str, limits: dict, window=None, marks=None):
    if not c.has("controller.lyapunov.V"):
        return None
    t = c.t
    V = c.get("controller.lyapunov.V")
    positive = np.isfinite(V) & (V > 0.0)
    fig = _figure(9.0, 3.6)
    ax = fig.add_subplot()
    peak = float(np.max(V[positive])) if positive.any() else 0.0
    if peak > V_FLOOR:
        # A log axis cannot show V <= 0 (the paper's V is a sum of squares, so those are
        # exact zeros or a diagnostic's sign error): leave gaps and say how many.
        floor = max(peak * 10.0 ** -V_DECADES, V_FLOOR)
        ax.semilogy(t, np.where(positive, V, np.nan), color="k", lw=1.1, label="V = V1 + V2 + V3")
        ax.set_ylim(floor, peak * 3.0)
        notes = []
        dropped = int(np.count_nonzero(~positive))
        if dropped:
            notes.append(f"{dropped} sample(s) with V <= 0 or non-finite not shown")
        below = int(np.count_nonzero(positive & (V < floor)))
        if below:
            notes.append(f"{below} sample(s) below the axis floor {floor:.0e}")
        if notes:
            ax.text(0.01, 0.04, "; ".join(notes), transform=ax.transAxes, fontsize=8, color="tab:red")
        ax.set_ylabel("V (eq. 43, mixed units), log scale")
    elif positive.any():
        ax.plot(t, V, color="k", lw=1.1, label="V = V1 + V2 + V3")
        ax.set_ylabel(f"V (eq. 43, mixed units): below {V_FLOOR:g} throughout")
    else:
        ax.plot(t, V, color="k", lw=1.1, label="V = V1 + V2 + V3")
        ax.set_ylabel("V (eq. 43, mixed units): no positive values")
    _finish_time_axes([ax], t)
    ax.grid(True, which="minor", alpha=0.15)
    fig.suptitle(_heading(title, "Lyapunov function V = V1 + V2 + V3 (eq. 43)"))
    fig.tight_layout()
    return fig


_FIGURES = dict(zip(FILES, (_fig_ee_path, _fig_ee_errors, _fig_uav_attitude, _fig_joints,
                            _fig_inputs, _fig_lyapunov)))


def plot_run(result, out_dir, *, title: str = "", limits: dict | None = None, window="default",
             marks: dict | None = None) -> list[Path]:
    """Write the standard figures of one run as PNG files.

    Parameters
    ----------
    result : numpy structured array or mapping of 1-D arrays
        ``time`` and ``<instance>.<variable>`` columns (docs/model.md, "FMU interfaces").
    out_dir : str or Path
        Created if missing.
    title : str
        Names the scenario and mode; prefixes every figure title.
    limits : dict, optional
        ``f_max`` [N] (one rotor) and ``tau_max`` [N.m] (joints), also accepted under the plant
        names ``rotor.f_max`` and ``arm.tau_max``; defaults of docs/model.md, "Parameters".
    window : (float, float), None or "default", [s]
        The measurement window the error statistics cover and outside which the error plot
        is shaded: give the run's (``ScenarioRun.window``, as ``uavarm run`` does) so that
        plot and summary quote the same numbers. None: the whole run; "default": from
        :data:`T_SETTLE` after the start.
    marks : dict, optional
        ``{label: [x, y, z]}`` points [m] in W marked on the EE path (e.g. the tower's
        ``"bulb"``); when the path is large, the first one also gets a close-up panel.

    Returns
    -------
    list of Path
        The files written, in the order of :data:`FILES`; figures whose columns are absent
        are skipped (a file of that name left by an earlier run is not removed).
    """
    c = _Columns(result)
    lim = _merge_options(limits, DEFAULT_LIMITS, _LIMIT_ALIASES, "limits")
    if isinstance(window, str):
        if window != "default":
            raise PlotOptionError(f"window = {window!r}: give (t_from, t_to), None or 'default'")
        window = _default_window(c.t)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in _FIGURES.items():
        fig = make(c, title, lim, window=window, marks=marks)
        if fig is None:
            continue
        path = out / name
        fig.savefig(path, dpi=DPI)
        written.append(path)
    return written


# --------------------------------------------------------------------------------------------
# Animation
# --------------------------------------------------------------------------------------------

def _frame_plan(t0: float, t1: float, fps: float, duration: float | None):
    """Frame times and the GIF frame interval.

    GIF delays are whole centiseconds, so the interval is rounded up to 10 ms; it grows
    further if the run would need more than :data:`MAX_FRAMES` frames.
    """
    if fps <= 0:
        raise PlotOptionError(f"fps = {fps!r}: must be positive")
    span = max(t1 - t0, 0.0)
    play = span if duration is None else float(duration)
    if play < 0 or not math.isfinite(play):
        raise PlotOptionError(f"duration = {duration!r}: must be a non-negative playback time in s")
    interval_ms = 10 * math.ceil(100.0 / fps)
    interval_ms = max(interval_ms, 10 * math.ceil(100.0 * play / MAX_FRAMES))
    n = int(math.floor(1000.0 * play / interval_ms + 1e-9)) + 1
    n = max(2 if span > 0 else 1, min(n, MAX_FRAMES))
    return np.linspace(t0, t1, n), interval_ms


def _nearest(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t, times), 1, max(len(t) - 1, 1))
    if len(t) == 1:
        return np.zeros(len(times), dtype=int)
    left_closer = (times - t[i - 1]) <= (t[i] - times)
    return np.where(left_closer, i - 1, i)


def _disc_template(n: int = 20) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])


# Animation colours; the GIF palette is built from exactly these (and their blends with white),
# so thin lines keep their hue instead of being merged by an adaptive quantiser.
_ANIM_COLOURS = {
    "ref": (0.17, 0.63, 0.17),       # tab:green
    "ee": (0.12, 0.47, 0.71),        # tab:blue
    "arm": (1.00, 0.50, 0.05),       # tab:orange
    "nose": (0.84, 0.15, 0.16),      # tab:red
    "frame": (0.15, 0.15, 0.15),
    "strut": (0.40, 0.40, 0.40),
    "disc_face": (0.30, 0.50, 0.90),
    "disc_edge": (0.10, 0.20, 0.50),
    "shadow": (0.72, 0.72, 0.72),
}
_DISC_ALPHA = 0.35


def _gif_palette():
    """A 'P' image whose palette holds greys and white-blends of the animation colours."""
    from PIL import Image

    entries = [np.full(3, g) for g in np.linspace(0.0, 1.0, 32)]
    for rgb in _ANIM_COLOURS.values():
        rgb = np.asarray(rgb)
        entries += [rgb + (1.0 - rgb) * w for w in np.linspace(0.0, 0.9, 12)]
    face = np.asarray(_ANIM_COLOURS["disc_face"])
    flat = (1.0 - _DISC_ALPHA) + _DISC_ALPHA * face                      # disc over white
    entries += [flat * (1.0 - w) + np.asarray(c) * w for c in _ANIM_COLOURS.values()
                for w in (0.35, 0.7)]                                    # lines behind discs
    pal = np.clip(np.round(255.0 * np.array(entries)), 0, 255).astype(np.uint8)[:256]
    img = Image.new("P", (1, 1))
    img.putpalette(pal.reshape(-1).tolist() + [255] * (768 - pal.size))
    return img


def _cube(ax, centre: np.ndarray, half: float) -> None:
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)


def animate_run(result, path, *, fps: float = 25, duration: float | None = None,
                chain_geometry: dict | None = None, window: float | str | None = "auto",
                size_px: int = ANIMATION_SIZE_PX, title: str = "") -> Path:
    """Write an animated GIF of the flying arm in 3D.

    Parameters
    ----------
    result : numpy structured array or mapping of 1-D arrays
        Needs ``time``, ``plant.p.*``, ``plant.quat.w|x|y|z``, ``plant.q1``, ``plant.q2``;
        ``plant.ee.p.*`` and ``reference.ref.p.*`` add the EE trails when present.
    path : str or Path
        The ``.gif`` file.
    fps : float
        Requested frame rate [1/s]; lowered so that the GIF keeps at most
        :data:`MAX_FRAMES` frames (a 30 s run plays at 10 fps).
    duration : float, optional
        Playback time [s]; default the run's own length (real time). A shorter one makes
        a time-lapse.
    chain_geometry : dict, optional
        ``d0``, ``l1``, ``l2``, ``L`` [m] (also ``arm.d0`` ... ``rotor.L``) overriding
        :data:`DEFAULT_CHAIN_GEOMETRY`.
    window : "auto", float or None
        Edge [m] of a view cube that follows the UAV; None shows the whole scene from a still
        camera; "auto" (default) is still if the scene fits in :data:`AUTO_STILL_EXTENT`,
        else follows with :data:`FOLLOW_WINDOW`.
    size_px : int
        Width and height of the GIF [px].
    title : str
        Scenario and mode, shown above the time stamp.

    Returns
    -------
    Path
        ``path``.
    """
    from PIL import Image

    c = _Columns(result)
    req = [*(f"plant.p.{k}" for k in XYZ), *(f"plant.quat.{k}" for k in QUAT), "plant.q1", "plant.q2"]
    c.require(*req, what="animate_run")
    geo = _merge_options(chain_geometry, DEFAULT_CHAIN_GEOMETRY, _GEOMETRY_ALIASES, "chain_geometry")
    t = c.t
    times, interval_ms = _frame_plan(float(t[0]), float(t[-1]), fps, duration)
    n = len(times)
    # The trails are sampled four times finer than the frames so that fast moves stay smooth.
    trail_times = np.linspace(t[0], t[-1], 4 * (n - 1) + 1)
    idx, tidx = _nearest(t, times), _nearest(t, trail_times)

    p = c.stack("plant.p")[idx]
    R = quat_to_rot(c.stack("plant.quat", QUAT)[idx])
    chain = arm_points(p, R, c.get("plant.q1")[idx], c.get("plant.q2")[idx], geo)
    hubs = rotor_points(p, R, geo["L"])
    discs = hubs[:, :, None, :] + ROTOR_DISC_RATIO * geo["L"] * np.einsum(
        "nij,kj->nki", R, _disc_template())[:, None, :, :]
    nose = p + (0.6 * geo["L"]) * R[:, :, 0]

    if c.has(*(f"plant.ee.p.{k}" for k in XYZ)):
        ee_trail = c.stack("plant.ee.p")[tidx]
    else:
        pt = c.stack("plant.p")[tidx]
        Rt = quat_to_rot(c.stack("plant.quat", QUAT)[tidx])
        ee_trail = arm_points(pt, Rt, c.get("plant.q1")[tidx], c.get("plant.q2")[tidx], geo)[:, 3]
    have_ref = c.has(*(f"reference.ref.p.{k}" for k in XYZ))
    ref_trail = c.stack("reference.ref.p")[tidx] if have_ref else None

    scene = [chain, hubs, ee_trail] + ([ref_trail] if have_ref else [])
    if window == "auto":
        pts = np.concatenate([a.reshape(-1, 3) for a in scene])
        extent = float(np.max(np.nanmax(pts, axis=0) - np.nanmin(pts, axis=0)))
        window = None if extent <= AUTO_STILL_EXTENT else FOLLOW_WINDOW
    elif window is not None and not (isinstance(window, (int, float)) and window > 0):
        raise PlotOptionError(f"window = {window!r}: give 'auto', None or a cube edge in m > 0")
    still = window is None

    inch = size_px / 100.0
    fig = Figure(figsize=(inch, inch), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((-0.02, -0.03, 1.04, 0.98), projection="3d")
    ax.view_init(elev=22.0, azim=-58.0)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_pane_color((0.97, 0.97, 0.97, 1.0))
        axis.set_major_locator(MaxNLocator(4))
    ax.set_xlabel("x [m]", fontsize=8, labelpad=-4)
    ax.set_ylabel("y [m]", fontsize=8, labelpad=-4)
    ax.set_zlabel("z [m]", fontsize=8, labelpad=-4)
    ax.tick_params(labelsize=7, pad=-2)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    if still:
        _set_equal_3d(ax, *scene, margin=0.05)
    else:
        # A moving grid changes most pixels of every frame (almost 3x the GIF size); the shadow
        # on the floor of the view and the moving tick labels carry the sense of motion.
        ax.grid(False)
    clip = not still   # trails outside a following window must not spill over it

    col = _ANIM_COLOURS
    anim = []            # drawn every frame, in this order (back to front)

    def line(**kw):
        (ln,) = ax.plot([], [], [], axlim_clip=clip, **kw)
        anim.append(ln)
        return ln

    if have_ref:   # the whole reference path, faintly, so the goal is visible from the start
        ax.plot(*ref_trail.T, color=col["ref"], ls=":", lw=0.8, alpha=0.45, axlim_clip=clip)
    shadow_frame = line(color=col["shadow"], lw=1.6)
    shadow_arm = line(color=col["shadow"], lw=1.6)
    ref_line = line(color=col["ref"], ls="--", lw=1.0) if have_ref else None
    ee_line = line(color=col["ee"], lw=1.2)
    rotors = Poly3DCollection(list(discs[0]), facecolor=(*col["disc_face"], _DISC_ALPHA),
                              edgecolor=col["disc_edge"], linewidth=0.8)
    ax.add_collection3d(rotors)
    anim.append(rotors)
    frame_a = line(color=col["frame"], lw=2.2)
    frame_b = line(color=col["frame"], lw=2.2)
    nose_line = line(color=col["nose"], lw=2.0)
    strut = line(color=col["strut"], lw=1.5)
    arm_line = line(color=col["arm"], lw=3.0, marker="o", ms=4, mfc=col["frame"],
                    mec=col["frame"], markevery=[0, 1])
    tool_pt = line(color=col["ee"], marker="o", ms=5, ls="")
    ref_pt = line(color=col["ref"], marker="*", ms=11, ls="") if have_ref else None
    stamp = fig.text(0.02, 0.975, "", fontsize=9, va="top")
    anim.append(stamp)

    # The legend is drawn from proxies once: it is the costliest artist of a frame.
    proxies = [Line2D([], [], color=col["ee"], lw=1.2, label="EE actual"),
               Line2D([], [], color=col["nose"], lw=2.0, label="body x (front)"),
               Line2D([], [], color=col["arm"], lw=3.0, label="arm")]
    if have_ref:
        proxies[0:0] = [Line2D([], [], color=col["ref"], ls=":", lw=0.8, alpha=0.6,
                               label="reference path (whole run)"),
                        Line2D([], [], color=col["ref"], ls="--", marker="*", ms=7,
                               label="EE reference so far")]
    legend = fig.legend(handles=proxies, loc="upper right", fontsize=7, framealpha=0.85,
                        bbox_to_anchor=(0.995, 0.995))
    head = f"{title}\n" if title else ""
    half = None if still else 0.5 * float(window)

    for a in anim:
        a.set_animated(True)
    canvas.draw()          # the static scene, once: also sets the 3D projection used below
    legend_box = legend.get_window_extent().padded(1)
    H = canvas.get_width_height()[1]
    lx0, lx1 = int(legend_box.x0), int(np.ceil(legend_box.x1))
    ly0, ly1 = int(H - np.ceil(legend_box.y1)), int(H - legend_box.y0)
    legend_px = np.asarray(canvas.buffer_rgba())[ly0:ly1, lx0:lx1, :3].copy()
    legend.set_visible(False)

    # A following camera moves only when the UAV leaves a dead band around the view centre:
    # while it hovers, the background is reused (fast) and unchanged pixels cost nothing in
    # the GIF.
    if still:
        centres = np.repeat(np.array([[np.nan, np.nan, np.nan]]), n, axis=0)
    else:
        target = 0.5 * (chain[:, 0] + chain[:, 3])
        dead = FOLLOW_DEAD_BAND * float(window)
        centres = np.empty_like(target)
        centres[0] = target[0]
        for k in range(1, n):
            d = target[k] - centres[k - 1]
            dist = float(np.linalg.norm(d))
            centres[k] = centres[k - 1] + (max(dist - dead, 0.0) / dist if dist > 0 else 0.0) * d
    floor_z, floor_span = ax.get_zlim()[0], float(np.diff(ax.get_zlim())[0])
    if not still:
        floor_span = float(window)
    cache = {"centre": None, "background": canvas.copy_from_bbox(fig.bbox) if still else None}

    def draw(k: int) -> np.ndarray:
        if not still and not np.array_equal(centres[k], cache["centre"]):
            _cube(ax, centres[k], half)
            canvas.draw()              # axes, panes and ticks moved
            cache["centre"], cache["background"] = centres[k], canvas.copy_from_bbox(fig.bbox)
        else:
            canvas.restore_region(cache["background"])
        h = hubs[k]
        z_floor = (floor_z if still else centres[k][2] - half) + 1e-3 * floor_span
        hs = h[[0, 2, 1, 3]].copy()
        hs[:, 2] = z_floor
        # NaN breaks the line between the two frame diagonals
        shadow_frame.set_data_3d(*np.insert(hs, 2, np.nan, axis=0).T)
        cs = chain[k].copy()
        cs[:, 2] = z_floor
        shadow_arm.set_data_3d(*cs.T)
        frame_a.set_data_3d(*h[[0, 2]].T)
        frame_b.set_data_3d(*h[[1, 3]].T)
        nose_line.set_data_3d(*np.stack([p[k], nose[k]]).T)
        strut.set_data_3d(*chain[k, 0:2].T)
        arm_line.set_data_3d(*chain[k, 1:4].T)
        tool_pt.set_data_3d(*chain[k, 3:4].T)
        rotors.set_verts(list(discs[k]))
        upto = 4 * k + 1
        ee_line.set_data_3d(*ee_trail[:upto].T)
        if have_ref:
            ref_line.set_data_3d(*ref_trail[:upto].T)
            ref_pt.set_data_3d(*ref_trail[upto - 1:upto].T)
        stamp.set_text(f"{head}t = {times[k] - t[0]:.2f} s")
        renderer = canvas.get_renderer()
        for a in anim:
            if a is rotors:
                a.do_3d_projection()
            a.draw(renderer)
        frame = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
        frame[ly0:ly1, lx0:lx1] = legend_px
        return frame

    palette = _gif_palette()
    images = [Image.fromarray(draw(k)).quantize(palette=palette, dither=Image.Dither.NONE)
              for k in range(n)]

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=interval_ms,
                   loop=0, disposal=1, optimize=True)
    return path
