"""The figures of ``cdmp solve`` (issue #20): what the paper's Figs. 4, 6 and 7 carry.

:func:`report_figures` draws (returning ``{file name: Figure}``):

``path.png``         the path at **equal aspect** -- 3-D with orientation frames along it (body x, y, z
                     in red, green, blue), or 2-D for planar data (LASA) -- with the demonstration, the
                     goal's path and the points **A** (start), **B** (goal at t = 0), **C** (final goal)
``position.png``     per-axis position of the plan, the goal and the demonstration (no z for 2-D data)
``velocity.png``     ``|v|`` and ``|ω|`` against their limits; per-axis ``v`` and ``ω`` of the plan, of
                     the goal and of the demonstration **time-scaled** (its time stretched by the task's
                     time scale κ, its velocities divided by κ: Fig. 6's "halved, same shape")
``orientation.png``  quaternion components with the goal's and the demonstration's; angle to the goal (log)
``tau.png``          τ, dτ/dt (a flat line shown as "0 to rounding", not as round-off noise), phase x
``clearance.png``    with obstacles: the clearance to each shape

Time plots mark the instant the goal stops (a dotted vertical line, "goal stops") when it moved.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np

from .. import quaternion as Q
from ..demonstration import Demonstration
from ..limits import Limits
from ..model.trajectory import Trajectory
from .plot import (
    AXES,
    COLORS,
    _flat_ylim,
    _goal_velocity,
    _idx,
    new_figure,
    plot_orientation,
    plot_orientation_error,
    plot_path,
    plot_positions,
    plot_speeds,
    plot_tau,
)

__all__ = ["report_figures", "is_planar", "goal_stop_time", "goal_angular_velocity", "frame_indices", "FRAMES"]

#: Orientation frames drawn along a 3-D path.
FRAMES = 7
#: Below this extent (m) an axis carries no motion (planar data).
FLAT = 1e-9


def is_planar(traj: Trajectory, demo: Demonstration | None) -> bool:
    """True when the plan, the goal and the demonstration keep z constant (2-D data such as LASA)."""
    zs = [traj.position[:, 2], traj.goal_position[:, 2]]
    if demo is not None:
        zs.append(demo.position[:, 2])
    z = np.concatenate(zs)
    return traj.orientation is None and float(np.ptp(z)) < FLAT


def goal_stop_time(traj: Trajectory) -> float | None:
    """The time after which the goal stands still, when it moved before (else None)."""
    g = traj.goal_position
    moved = np.linalg.norm(np.diff(g, axis=0), axis=1) > 1e-12
    if traj.goal_orientation is not None:
        moved |= Q.angle_between(traj.goal_orientation[1:], traj.goal_orientation[:-1]) > 1e-12
    if not moved.any() or moved[-1]:
        return None
    return float(traj.t[np.flatnonzero(moved)[-1] + 1])


def goal_angular_velocity(traj: Trajectory) -> np.ndarray:
    """The goal's angular velocity (world frame, rad/s) from its orientations, backward differences."""
    q = traj.goal_orientation
    w = np.zeros((len(traj.t), 3))
    if len(traj.t) > 1:
        dt = np.diff(traj.t)[:, None]
        w[1:] = Q.log_error(q[1:], q[:-1]) / dt
        w[0] = w[1]
    return w


def _mark_stop(axs, t_stop):
    """A dotted vertical line where the goal stops, labelled on the first axes."""
    if t_stop is None:
        return
    for ax in axs:
        ax.axvline(t_stop, color="0.4", ls=":", lw=1.2)
    axs[0].annotate("goal stops", (t_stop, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12),
                    textcoords="offset points", fontsize="x-small", color="0.3")


def frame_indices(P: np.ndarray, n: int) -> np.ndarray:
    """Indices of (at most) ``n`` samples of the path ``P`` (T, 3) equally spaced in arc length."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    return np.unique(np.searchsorted(s, np.linspace(0.0, s[-1], n)).clip(0, len(P) - 1))


def _demo_scaled(demo: Demonstration | None, time_scale: float):
    """The demonstration as drawn against the plan: its time (from 0) stretched by κ, its
    velocities divided by κ (None without one); ``label`` says so."""
    if demo is None:
        return None
    k = float(time_scale)
    return SimpleNamespace(t=(demo.t - demo.t[0]) * k, position=demo.position, orientation=demo.orientation,
                           velocity=demo.velocity / k,
                           angular_velocity=None if demo.angular_velocity is None else demo.angular_velocity / k,
                           label="demonstration" + (f" (time ×{k:g})" if k != 1.0 else ""))


def _per_axis(axs, t, y, goal, ds, demo_y, name, unit):
    i = _idx(len(t))
    for k, ax in enumerate(axs):
        ax.plot(t[i], y[i, k], color=COLORS[k], lw=1.8, label=f"{name}{AXES[k]} (plan)")
        ax.plot(t[i], goal[i, k], "--", color="tab:orange", lw=1.3, label=f"goal {name}{AXES[k]}")
        if demo_y is not None:
            j = _idx(len(ds.t))
            ax.plot(ds.t[j], demo_y[j, k], ":", color="k", lw=1.2, label=ds.label)
        ax.set_ylabel(f"{name}{AXES[k]} [{unit}]")
        _flat_ylim(ax, 0.01)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="x-small")


def velocity_figure(traj, ds, limits, pre, planar=False):
    """|v|, |ω| against the limits; per-axis v and ω with the goal's and the demonstration's."""
    ori = traj.orientation is not None
    nv = 2 if planar else 3
    rows = (2 if ori else 1) + nv + (3 if ori else 0)
    fig, axs = new_figure(rows, figsize=(7.4, 1.9 * rows + 0.8))
    ns = 2 if ori else 1
    plot_speeds(traj, limits, axes=axs[:ns], title=f"{pre}speed against the limits")
    if ds is not None:                       # the demonstration's speeds, time-scaled, on the same axes
        for ax, y in zip(axs[:ns], (ds.velocity, ds.angular_velocity)):
            if y is not None:
                ax.plot(ds.t, np.linalg.norm(y, axis=1), ":", color="k", lw=1.2, label=ds.label)
                ax.legend(loc="best", fontsize="x-small")
    _per_axis(axs[ns:ns + nv], traj.t, traj.velocity, _goal_velocity(traj), ds,
              None if ds is None else ds.velocity, "v", "m/s")
    axs[ns].set_title("velocity: plan, goal, demonstration")
    if ori:
        _per_axis(axs[ns + nv:], traj.t, traj.angular_velocity, goal_angular_velocity(traj), ds,
                  None if ds is None else ds.angular_velocity, "ω", "rad/s")
        axs[ns + nv].set_title("angular velocity (world frame): plan, goal, demonstration")
    _mark_stop(axs, goal_stop_time(traj))
    axs[-1].set_xlabel("time [s]")
    return fig


def _equal_aspect_3d(ax, pts):
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3) * 1.08
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    return r


def _labels_abc(ax, p0, g0, g1, moved, planar):
    pts = [("A", p0), ("B", g0)] + ([("C", g1)] if moved else [])
    for name, q in pts:
        if planar:
            ax.annotate(name, q[:2], textcoords="offset points", xytext=(6, 6), fontsize=11, weight="bold")
        else:
            ax.text(*q, f"  {name}", fontsize=11, weight="bold")


def path_figure(traj, demo, pre, obstacles=None, planar=False):
    """The path at equal aspect: 2-D for planar data, else 3-D with orientation frames; A, B, C."""
    g = traj.goal_position
    moved = float(np.ptp(g, axis=0).max()) > FLAT
    if planar:
        fig, (ax,) = new_figure(1, figsize=(6.4, 5.6))
        i = _idx(len(traj.t))
        if demo is not None:
            ax.plot(demo.position[:, 0], demo.position[:, 1], "k--", lw=1.2, label="demonstration")
        ax.plot(traj.position[i, 0], traj.position[i, 1], color="tab:blue", lw=2.0, label="plan")
        if moved:
            ax.plot(g[i, 0], g[i, 1], color="tab:orange", lw=2.5, label="goal path")
        ax.scatter(*traj.position[0, :2], color="tab:green", s=40, label="A: start", zorder=3)
        ax.scatter(*g[0, :2], color="tab:orange", marker="x", s=50, label="B: goal at t = 0" if moved else "B: goal",
                   zorder=3)
        if moved:
            ax.scatter(*g[-1, :2], color="tab:red", marker="*", s=90, label="C: final goal", zorder=3)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{pre}path (planar data: z = {traj.position[0, 2]:g} m)")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        _labels_abc(ax, traj.position[0], g[0], g[-1], moved, True)
        return fig
    fig = plot_path(traj, demo, title=f"{pre}3-D path", obstacles=obstacles)
    ax = fig.axes[0]
    if not obstacles:              # plot_obstacles.set_view already sets an equal-aspect view
        pts = [traj.position, g] + ([demo.position] if demo is not None else [])
        r = _equal_aspect_3d(ax, np.concatenate(pts))
    else:
        r = float(np.ptp(traj.position, axis=0).max()) / 2 + 1e-3
    if traj.orientation is not None:
        L = 0.18 * r
        for k in frame_indices(traj.position, FRAMES):
            R = Q.to_matrix(traj.orientation[k])
            for a in range(3):
                ax.quiver(*traj.position[k], *(L * R[:, a]), color=COLORS[a], lw=1.2, arrow_length_ratio=0.15)
        ax.plot([], [], color="0.3", lw=1.2, label="frames (x red, y green, z blue)")
        ax.legend(loc="upper left", fontsize="small")
    _labels_abc(ax, traj.position[0], g[0], g[-1], moved, False)
    return fig


def report_figures(traj: Trajectory, demo: Demonstration | None, limits: Limits | None, title: str = "",
                   obstacles: Sequence | None = None, time_scale: float = 1.0) -> dict:
    """The figures of the module docstring, ``{file name: Figure}``."""
    pre = f"{title}: " if title else ""
    planar = is_planar(traj, demo)
    t_stop = goal_stop_time(traj)
    figs = {"path.png": path_figure(traj, demo, pre, obstacles, planar)}
    ds = _demo_scaled(demo, time_scale)      # every time plot draws the demonstration time-scaled by kappa
    kappa_note = f" (demonstration time ×{time_scale:g})" if demo is not None and time_scale != 1.0 else ""
    fig, axs = new_figure(2 if planar else 3)
    plot_positions(traj, ds, axes=axs, title=f"{pre}position and goal{kappa_note}")   # planar: x and y
    _mark_stop(axs, t_stop)
    figs["position.png"] = fig
    figs["velocity.png"] = velocity_figure(traj, ds, limits, pre, planar)
    if traj.orientation is not None:
        fig, axs = new_figure(5)
        plot_orientation(traj, ds, axes=axs[:4], title=f"{pre}orientation and goal{kappa_note}")
        plot_orientation_error(traj, ax=axs[4])
        _mark_stop(axs, t_stop)
        figs["orientation.png"] = fig
    fig = plot_tau(traj, title=f"{pre}temporal scaling and phase")
    _mark_stop(fig.axes, t_stop)
    figs["tau.png"] = fig
    if obstacles:
        from .plot_obstacles import plot_clearance
        figs["clearance.png"] = plot_clearance(traj, obstacles, getattr(traj, "blocked", None),
                                               title=f"{pre}clearance to the obstacles")
    return figs

