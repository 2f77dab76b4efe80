"""Figures of demonstrations and planned trajectories (matplotlib, imported lazily).

Every ``plot_*`` function draws into the axes it is given (``ax=None`` / ``axes=None``: a new
figure, made without :mod:`matplotlib.pyplot`, so no display is needed) and returns the figure.
Units: m, m/s, rad, rad/s, s. :func:`save_figure` writes a PNG atomically;
:func:`save_report_figures` draws the standard set of ``cdmp solve``:

``path.png``, ``position.png``, ``velocity.png``, ``orientation.png``, ``tau.png`` (and
``clearance.png``), composed in :mod:`cdmp.app.plot_report`.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import quaternion as Q
from ..demonstration import Demonstration
from ..io import atomic_write_bytes
from ..limits import Limits
from ..model.trajectory import Trajectory

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn, not with this module
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..online.execution import ExecutionReport

#: ``axes=`` of the plot functions: None (a new figure), one Axes or a sequence of them.
AxesArg = Any

__all__ = ["plot_path", "plot_positions", "plot_velocities", "plot_speeds", "plot_orientation",
           "plot_angular_velocity", "plot_orientation_error", "plot_tau", "save_figure",
           "save_report_figures", "new_figure", "plot_execution", "MAX_PLOT_POINTS"]

#: Trajectories are thinned to at most this many points per curve (the figures look the same).
MAX_PLOT_POINTS = 4000
#: m: a goal that moves further than this in one sample starts a new line in the robot figure.
GOAL_JUMP = 0.01
AXES = ("x", "y", "z")
COLORS = ("tab:red", "tab:green", "tab:blue", "tab:purple")


def new_figure(rows: int = 1, cols: int = 1, *, figsize: tuple[float, float] | None = None,
               projection: str | None = None, sharex: bool = True) -> tuple[Figure, list[Axes]]:
    """A matplotlib ``Figure`` (not registered with pyplot) and its axes (flat list)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize or (7.0, 2.2 * rows + 0.8), layout="constrained")
    if projection is not None:
        return fig, [fig.add_subplot(rows, cols, i + 1, projection=projection)
                     for i in range(rows * cols)]
    axs = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, list(axs.ravel())


def _idx(n):
    step = max(1, int(np.ceil(n / MAX_PLOT_POINTS)))
    i = np.arange(0, n, step)
    if i[-1] != n - 1:
        i = np.append(i, n - 1)
    return i


def _axes(axes, rows, **kw):
    if axes is None:
        return new_figure(rows, **kw)
    axes = list(np.ravel(axes)) if not hasattr(axes, "plot") else [axes]
    return axes[0].figure, axes


def _flat_ylim(ax, half):
    """Give a (numerically) constant curve a readable y-range instead of round-off noise."""
    ys = [np.asarray(l.get_ydata(), float) for l in ax.get_lines()]
    ys = np.concatenate([y for y in ys if y.size]) if ys else np.zeros(0)
    if ys.size and np.ptp(ys) < 1e-6:
        c = float(np.mean(ys))
        ax.set_ylim(c - half, c + half)


def _goal_velocity(traj):
    return np.gradient(traj.goal_position, traj.t, axis=0) if len(traj.t) > 1 else \
        np.zeros_like(traj.goal_position)


def plot_path(traj: Trajectory, demo: Demonstration | None = None, ax: Axes | None = None,
              title: str = "3-D path", label: str = "plan", obstacles: Sequence | None = None) -> Figure:
    """3-D path of the plan (and the demonstration), with the goal's path and the end points; with
    ``obstacles`` (cdmp shapes) also the shapes (:mod:`cdmp.app.plot_obstacles`), at equal aspect."""
    if ax is None:
        fig, (ax,) = new_figure(1, figsize=(6.4, 5.6), projection="3d")
    fig = ax.figure
    i = _idx(len(traj.t))
    p = traj.position[i]
    if demo is not None:
        d = demo.position[_idx(demo.n_samples)]
        ax.plot(d[:, 0], d[:, 1], d[:, 2], "k--", lw=1.2, label="demonstration")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=2.0, label=label)
    g = traj.goal_position[i]
    moved = np.ptp(g, axis=0).max() > 1e-9
    if moved:
        ax.plot(g[:, 0], g[:, 1], g[:, 2], color="tab:orange", lw=2.5, label="goal path")
    ax.scatter(*p[0], color="tab:green", s=40, label="A: start", depthshade=False)
    ax.scatter(*g[0], color="tab:orange", marker="x", s=50, label="B: goal at t = 0" if moved else "B: goal",
               depthshade=False)
    if moved:
        ax.scatter(*g[-1], color="tab:red", marker="*", s=90, label="C: final goal", depthshade=False)
    handles = []
    if obstacles:
        from .plot_obstacles import draw_obstacles, scene_bounds, set_view
        lo, hi = scene_bounds([p, g, None if demo is None else d], obstacles, float(traj.t[-1] - traj.t[0]))
        handles = draw_obstacles(ax, obstacles, lo, hi, float(traj.t[-1] - traj.t[0]))
        set_view(ax, lo, hi)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(handles=ax.get_legend_handles_labels()[0] + handles, loc="upper left", fontsize="small")
    return fig


def plot_positions(traj: Trajectory, demo: Demonstration | None = None, axes: AxesArg = None,
                   title: str = "Position", goal: bool = True) -> Figure:
    """Per-axis position against time, with the goal's (dashed) and the demonstration's (dotted)."""
    fig, axs = _axes(axes, 3)
    i = _idx(len(traj.t))
    for k, ax in enumerate(axs[:3]):
        ax.plot(traj.t[i], traj.position[i, k], color=COLORS[k], lw=1.8, label=f"{AXES[k]} (plan)")
        if goal:
            ax.plot(traj.t[i], traj.goal_position[i, k], "--", color="tab:orange", lw=1.4,
                    label=f"goal {AXES[k]}")
        if demo is not None:
            ax.plot(demo.t - demo.t[0], demo.position[:, k], ":", color="k", lw=1.2,
                    label="demonstration")
        ax.set_ylabel(f"{AXES[k]} [m]")
        _flat_ylim(ax, 0.01)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[0].set_title(title)
    axs[min(2, len(axs) - 1)].set_xlabel("time [s]")
    return fig


def plot_velocities(traj: Trajectory, axes: AxesArg = None, title: str = "Velocity", goal: bool = True) -> Figure:
    """Per-axis linear velocity against time, with the goal's velocity (dashed)."""
    fig, axs = _axes(axes, 3)
    i = _idx(len(traj.t))
    gv = _goal_velocity(traj) if goal else None
    for k, ax in enumerate(axs[:3]):
        ax.plot(traj.t[i], traj.velocity[i, k], color=COLORS[k], lw=1.8, label=f"v{AXES[k]} (plan)")
        if goal:
            ax.plot(traj.t[i], gv[i, k], "--", color="tab:orange", lw=1.4, label=f"goal v{AXES[k]}")
        ax.set_ylabel(f"v{AXES[k]} [m/s]")
        _flat_ylim(ax, 0.01)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[0].set_title(title)
    axs[2].set_xlabel("time [s]")
    return fig


def plot_speeds(traj: Trajectory, limits: Limits | None = None, axes: AxesArg = None,
                title: str = "Speed against the limits") -> Figure:
    """``|v|`` (and ``|omega|``) against time with the limits of ``limits`` (a :class:`cdmp.Limits`)."""
    ori = traj.angular_velocity is not None
    fig, axs = _axes(axes, 2 if ori else 1)
    i = _idx(len(traj.t))
    ax = axs[0]
    ax.plot(traj.t[i], traj.speed[i], color="tab:blue", lw=1.8, label="|v| (plan)")
    if limits is not None and limits.linear_velocity is not None:
        ax.axhline(limits.linear_velocity, color="tab:red", ls="--", lw=1.4,
                   label=f"limit {limits.linear_velocity:g} m/s")
    ax.set_ylabel("|v| [m/s]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if ori:
        ax = axs[1]
        ax.plot(traj.t[i], traj.angular_speed[i], color="tab:purple", lw=1.8, label="|ω| (plan)")
        if limits is not None and limits.angular_velocity is not None:
            ax.axhline(limits.angular_velocity, color="tab:red", ls="--", lw=1.4,
                       label=f"limit {limits.angular_velocity:g} rad/s")
        ax.set_ylabel("|ω| [rad/s]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[-1].set_xlabel("time [s]")
    return fig


def plot_orientation(traj: Trajectory, demo: Demonstration | None = None, axes: AxesArg = None,
                     title: str = "Orientation (unit quaternion)", goal: bool = True, label: str = "plan",
                     style: str = "-") -> Figure:
    """Quaternion components ``w, x, y, z`` against time, with the goal's (dashed)."""
    fig, axs = _axes(axes, 4)
    i = _idx(len(traj.t))
    names = ("w", "x", "y", "z")
    for k, ax in enumerate(axs[:4]):
        ax.plot(traj.t[i], traj.orientation[i, k], style, color=COLORS[k], lw=1.8,
                label=f"q{names[k]} ({label})")
        if goal and traj.goal_orientation is not None:
            ax.plot(traj.t[i], traj.goal_orientation[i, k], "--", color="tab:orange", lw=1.2,
                    label=f"goal q{names[k]}")
        if demo is not None and demo.orientation is not None:
            ax.plot(demo.t - demo.t[0], demo.orientation[:, k], ":", color="k", lw=1.2,
                    label="demonstration")
        ax.set_ylabel(f"q{names[k]} [-]")
        _flat_ylim(ax, 0.05)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[0].set_title(title)
    axs[-1].set_xlabel("time [s]")
    return fig


def plot_angular_velocity(traj: Trajectory, axes: AxesArg = None, title: str = "Angular velocity",
                          label: str = "plan", style: str = "-", t: np.ndarray | None = None,
                          omega: np.ndarray | None = None) -> Figure:
    """Per-axis angular velocity ``omega`` (world frame) against time (or given ``t``, ``omega``)."""
    fig, axs = _axes(axes, 3)
    t = traj.t if t is None else t
    w = traj.angular_velocity if omega is None else omega
    i = _idx(len(t))
    for k, ax in enumerate(axs[:3]):
        ax.plot(t[i], w[i, k], style, color=COLORS[k], lw=1.6, label=f"ω{AXES[k]} ({label})")
        ax.set_ylabel(f"ω{AXES[k]} [rad/s]")
        _flat_ylim(ax, 0.05)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[0].set_title(title)
    axs[-1].set_xlabel("time [s]")
    return fig


def plot_orientation_error(traj: Trajectory, ax: Axes | None = None, title: str = "Orientation error to the goal",
                           tolerance: float | None = 1e-3) -> Figure:
    """Geodesic angle between the plan's and the goal's orientation (log scale), rad."""
    if ax is None:
        fig, (ax,) = new_figure(1, figsize=(7.0, 3.0))
    i = _idx(len(traj.t))
    e = Q.angle_between(traj.orientation[i], traj.goal_orientation[i])
    ax.semilogy(traj.t[i], np.maximum(e, 1e-12), color="tab:purple", lw=1.8, label="∠(q, q_g)")
    if tolerance:
        ax.axhline(tolerance, color="tab:red", ls="--", lw=1.2, label=f"{tolerance:g} rad")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle to goal [rad]")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize="small")
    return ax.figure


def plot_tau(traj: Trajectory, axes: AxesArg = None, title: str = "Temporal scaling", phase: bool = True,
             rate: bool = True) -> Figure:
    """``tau`` (s) and, optionally, its rate ``tau'`` and the phase ``x`` against time."""
    rows = 1 + int(rate) + int(phase)
    fig, axs = _axes(axes, rows)
    i = _idx(len(traj.t))
    axs[0].plot(traj.t[i], traj.tau[i], color="tab:blue", lw=1.8, label="τ")
    axs[0].set_ylabel("τ [s]")
    axs[0].set_title(title)
    r = 1
    if rate:
        td = np.gradient(traj.tau, traj.t) if len(traj.t) > 1 else np.zeros(1)
        if float(np.ptp(td)) < 1e-9 * max(1.0, float(np.abs(traj.tau).max())):    # a constant tau:
            axs[r].axhline(0.0, color="tab:cyan", lw=1.6, label="dτ/dt = 0 (to rounding)")  # not noise
            axs[r].set_ylim(-0.1, 0.1)
        else:
            axs[r].plot(traj.t[i], td[i], color="tab:cyan", lw=1.6, label="dτ/dt")
        axs[r].set_ylabel("dτ/dt [-]")
        r += 1
    if phase:
        axs[r].plot(traj.t[i], traj.phase[i], color="tab:green", lw=1.6, label="phase x")
        axs[r].set_ylabel("x [-]")
    for ax in axs[:rows]:
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[rows - 1].set_xlabel("time [s]")
    return fig


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 110) -> str | os.PathLike:
    """Write ``fig`` as PNG to ``path`` atomically; returns ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    atomic_write_bytes(path, buf.getvalue())
    return path


def save_report_figures(traj: Trajectory, demo: Demonstration | None, limits: Limits | None,
                        out_dir: str | os.PathLike, title: str = "", obstacles: Sequence | None = None,
                        time_scale: float = 1.0) -> list[str]:
    """Draw the standard figures of a solved problem into ``out_dir``
    (:func:`cdmp.app.plot_report.report_figures`); returns their file names. ``time_scale`` (κ)
    stretches the demonstration drawn against the plan's velocities."""
    from .plot_report import report_figures
    os.makedirs(out_dir, exist_ok=True)
    names = []
    for name, fig in report_figures(traj, demo, limits, title, obstacles, time_scale).items():
        save_figure(fig, os.path.join(out_dir, name))
        names.append(name)
    return names


def _joint_velocity_panel(ax: Axes, r: ExecutionReport) -> None:
    ratio = r.qdot / r.velocity_limits
    for i in range(ratio.shape[1]):
        ax.plot(r.t, ratio[:, i], lw=1, label=f"joint {i + 1} ({r.velocity_limits[i]:.3g} rad/s)")
    ax.axhline(1, color="k", ls="--", lw=1)
    ax.axhline(-1, color="k", ls="--", lw=1)
    ax.set(xlabel="t [s]", ylabel="q'_i / q'_max,i", title="joint velocities / their limits")
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    _shade(ax, r)


def _cartesian_path_panel(ax: Axes, r: ExecutionReport, goal_position: np.ndarray | None) -> None:
    P, Pr = r.position, r.reference_position
    ax.plot(*Pr.T, "k--", lw=1.5, label="DMP reference")
    ax.plot(*P.T, color="C0", lw=1, label=f"{r.robot_name} (FK of executed q)")
    if goal_position is not None:        # one line per stretch the goal moves along (a sequence's
        G = np.asarray(goal_position)    # next goal, or a goal jump, starts a new one)
        cut = np.flatnonzero(np.linalg.norm(np.diff(G, axis=0), axis=1) > GOAL_JUMP) + 1
        for k, piece in enumerate(np.split(G, cut)):
            ax.plot(*piece.T, color="C3", lw=3, alpha=0.6, label="goal" if k == 0 else None)
    ax.scatter(*P[0], color="g", s=30, label="start")
    ax.scatter(*P[-1], color="C3", s=30, marker="x", label="end")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="Cartesian path vs reference")
    ax.legend(fontsize=7, loc="upper left")


def _cartesian_speed_panel(ax: Axes, r: ExecutionReport) -> None:
    ax.plot(r.t, r.linear_speed, color="C0", label="|v| = |J_v q'|")
    if r.linear_velocity_limit is not None:
        ax.axhline(r.linear_velocity_limit, color="C0", ls="--", lw=1, label="v_max")
    ax.set(xlabel="t [s]", ylabel="|v| [m/s]", title="Cartesian speeds of the commanded twist")
    ax.tick_params(axis="y", colors="C0")
    aw = ax.twinx()                          # rad/s on its own axis, not on the m/s one
    aw.plot(r.t, r.angular_speed, color="C1", label="|ω| = |J_ω q'|")
    if r.angular_velocity_limit is not None:
        aw.axhline(r.angular_velocity_limit, color="C1", ls="--", lw=1, label="ω_max")
    aw.set_ylabel("|ω| [rad/s]")
    aw.tick_params(axis="y", colors="C1")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = aw.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7)
    _shade(ax, r)


def _tracking_panel(ax: Axes, r: ExecutionReport) -> None:
    ax.semilogy(r.t, np.maximum(r.tracking_error_position, 1e-9) * 1e3, label="position [mm]")
    ax.semilogy(r.t, np.maximum(r.tracking_error_orientation, 1e-9) * 1e3, label="orientation [mrad]")
    ax.axhline(1.0, color="k", ls=":", lw=1, label="1 mm")
    ax.axhline(10.0, color="gray", ls=":", lw=1, label="10 mrad")
    ax.set(xlabel="t [s]", title="tracking error (reference vs FK)")
    ax.legend(fontsize=7)
    _shade(ax, r)


def plot_execution(report: ExecutionReport, goal_position: np.ndarray | None = None,
                   path: str | os.PathLike | None = None, title: str | None = None) -> Figure:
    """Figure of an execution: joint velocities against their limits, the Cartesian path against
    the reference, Cartesian speeds against their bounds, tracking errors.

    Parameters
    ----------
    report : ExecutionReport
    goal_position : (T, 3) m, the (moving) goal to draw, e.g. ``reference.goal_position``
    path : write a PNG there (and close the figure) when given
    title : figure title

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib
    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    r = report
    fig = plt.figure(figsize=(13, 9))
    _joint_velocity_panel(fig.add_subplot(2, 2, 1), r)
    _cartesian_path_panel(fig.add_subplot(2, 2, 2, projection="3d"), r, goal_position)
    _cartesian_speed_panel(fig.add_subplot(2, 2, 3), r)
    _tracking_panel(fig.add_subplot(2, 2, 4), r)
    fig.suptitle(title or f"{r.robot_name}: {r.joint_velocity_violations} joint-velocity, "
                 f"{r.joint_position_violations} joint-position, {r.cartesian_violations} Cartesian "
                 "violations (grey: a limit active)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _shade(ax: Axes, r: ExecutionReport) -> None:
    a = r.limit_active
    if not a.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], a.astype(int), [0]])))
    for s, e in zip(edges[::2], edges[1::2]):
        ax.axvspan(r.t[s], r.t[min(e, len(r.t) - 1)], color="0.85", zorder=0)
