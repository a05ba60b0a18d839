"""The standard figures of one run (:func:`plot_run`): the EE path in 3D, the EE tracking
errors, the UAV attitude, the arm joints, the inputs and the Lyapunov function, one PNG each."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from uavarm.core.windows import in_window

from .common import (_LIMIT_ALIASES, DEFAULT_LIMITS, DPI, EULER, XYZ, PlotOptionError, _Columns, _cube, _figure,
                     _merge_options, _set_equal_3d)
from .geometry import attitude_error

# Without a measurement window, errors are quoted after the start transient.
T_SETTLE = 5.0
# The Lyapunov plot's log axis spans at most this many decades below the peak of V, and never
# goes below V_FLOOR: an exact start on the reference gives V ~ 1e-32, which would squash the
# range where the run actually lives.
V_DECADES = 9
V_FLOOR = 1e-12
# Close-up of the reach: a cube of this edge [m] around the marked target.
CLOSE_UP_EDGE = 0.8

FILES = ("ee_path_3d.png", "ee_errors.png", "uav_attitude.png", "joints.png", "inputs.png",
         "lyapunov.png")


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


def _stats(t: np.ndarray, y: np.ndarray, unit: str, window) -> str:
    """RMS and max of |y| over the measurement window (the whole run without one)."""
    m = np.isfinite(y) & (in_window(t, window) if window is not None else True)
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
