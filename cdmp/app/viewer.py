"""``DIR/view.html``: a self-contained interactive 3-D page of a solved problem (issue #20).

Plotly (offline: ``plotly.js`` is embedded, no network is needed to open the page) draws the
demonstration, the plan, the goal's path, orientation frames along the plan (body x, y, z in red,
green, blue), the obstacles (spheres and capsules as surfaces, boxes and half-spaces as translucent
faces clipped to the scene) and, when a robot executed the plan, the arm as the polyline of its
joint origins. A play button and a time slider animate the current pose (and the arm).

Why plotly: one pip package with no system dependency, a standalone HTML export that embeds its
JavaScript, WebGL 3-D with rotate/zoom and hover out of the box, and built-in animation frames;
meshcat's static export needs its own viewer bundle and draws no 2-D legend or slider.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from .. import quaternion as Q
from ..demonstration import Demonstration
from ..io import atomic_write_bytes
from ..model.trajectory import Trajectory
from ..online.obstacles import Box, Capsule, HalfSpace, Shape, Sphere
from .plot_obstacles import _box_faces, _capsule_meshes, _sphere_mesh, plane_polygon, scene_bounds
from .plot_report import frame_indices

__all__ = ["view_figure", "write_view", "arm_points", "ANIMATION_FRAMES", "PATH_FRAMES"]

#: Time instants of the animation; orientation frames drawn along the path.
ANIMATION_FRAMES = 60
PATH_FRAMES = 12
_AXIS_COLORS = ("red", "green", "blue")


def _go():
    try:
        import plotly.graph_objects as go
    except ImportError as e:  # pragma: no cover - a declared dependency
        from ..errors import CdmpError
        raise CdmpError("view.html needs plotly: pip install plotly") from e
    return go


def arm_points(robot, q: np.ndarray) -> np.ndarray:
    """``(T, n_joints + 1, 3)`` m: the origins of the arm's joints and its end-effector frame for
    each configuration in ``q`` (T, n) (Pinocchio forward kinematics)."""
    from ..online.robot import pinocchio
    pin = pinocchio()
    m, d = robot.model, robot.data
    out = np.empty((len(q), m.njoints, 3))
    for k, qk in enumerate(np.asarray(q, float)):
        pin.forwardKinematics(m, d, qk)
        pin.updateFramePlacement(m, d, robot.frame_id)
        for j in range(1, m.njoints):
            out[k, j - 1] = d.oMi[j].translation
        out[k, -1] = d.oMf[robot.frame_id].translation
    return out


def _triads(P: np.ndarray, q: np.ndarray, L: float) -> list[tuple[np.ndarray, ...]]:
    """Per body axis, the x, y, z coordinates of segments from each point (None-separated)."""
    out = []
    R = Q.to_matrix(q)
    for a in range(3):
        seg = np.full((len(P) * 3, 3), np.nan)
        seg[0::3], seg[1::3] = P, P + L * R[:, :, a]
        out.append((seg[:, 0], seg[:, 1], seg[:, 2]))
    return out


def _line(go, P, name, color, width=4, dash=None, **kw):
    return go.Scatter3d(x=P[:, 0], y=P[:, 1], z=P[:, 2], mode="lines", name=name,
                        line=dict(color=color, width=width, dash=dash), **kw)


def _shape_traces(go, s: Shape, i: int, lo, hi) -> list:
    color = ("crimson", "purple", "saddlebrown", "deeppink", "olive")[i % 5]
    name = f"{type(s).__name__.lower()} {i + 1}"
    if isinstance(s, (Sphere, Capsule)):
        meshes = [_sphere_mesh(s.center, s.radius + s.margin)] if isinstance(s, Sphere) else \
            _capsule_meshes(s.a, s.b, s.radius + s.margin)
        return [go.Surface(x=X, y=Y, z=Z, opacity=0.35, showscale=False, name=name, showlegend=j == 0,
                           colorscale=[[0, color], [1, color]], hoverinfo="name")
                for j, (X, Y, Z) in enumerate(meshes)]
    polys = []
    if isinstance(s, Box) and s.keep == "out":
        polys = _box_faces(s.lower - s.margin, s.upper + s.margin)
    elif isinstance(s, Box):
        for ax in range(3):
            for sign, off in ((1.0, s.upper[ax] - s.margin), (-1.0, -(s.lower[ax] + s.margin))):
                n = np.zeros(3)
                n[ax] = sign
                polys.append(plane_polygon(n, off, lo, hi))
    elif isinstance(s, HalfSpace):
        polys = [plane_polygon(s.normal, s.offset - s.margin, lo, hi)]
    out = []
    for j, poly in enumerate(p for p in polys if p is not None):
        n = len(poly)
        out.append(go.Mesh3d(x=poly[:, 0], y=poly[:, 1], z=poly[:, 2], i=[0] * (n - 2),
                             j=list(range(1, n - 1)), k=list(range(2, n)), color=color, opacity=0.25,
                             name=name, showlegend=j == 0, hoverinfo="name"))
    return out


def view_figure(traj: Trajectory, demo: Demonstration | None = None, obstacles: Sequence[Shape] | None = None,
                arm: np.ndarray | None = None, title: str = ""):
    """The plotly ``Figure`` of :func:`write_view` (``arm``: :func:`arm_points` of the executed q)."""
    go = _go()
    P, g = traj.position, traj.goal_position
    shapes = list(obstacles or [])
    t_end = float(traj.t[-1] - traj.t[0])
    lo, hi = scene_bounds([P, g, None if demo is None else demo.position], shapes, t_end)
    if arm is not None:
        lo, hi = np.minimum(lo, arm.reshape(-1, 3).min(0)), np.maximum(hi, arm.reshape(-1, 3).max(0))
    L = 0.06 * float((hi - lo).max())
    data = []
    if demo is not None:
        data.append(_line(go, demo.position, "demonstration", "black", 3, "dash"))
    data.append(_line(go, P, "plan", "royalblue", 6, hovertext=[f"t = {t:.3f} s" for t in traj.t]))
    if float(np.ptp(g, axis=0).max()) > 1e-9:
        data.append(_line(go, g, "goal path", "darkorange", 8))
    for name, q, sym, color in (("A: start", P[0], "circle", "green"), ("B: goal at t = 0", g[0], "x", "darkorange"),
                                ("C: final goal", g[-1], "diamond", "red")):
        data.append(go.Scatter3d(x=[q[0]], y=[q[1]], z=[q[2]], mode="markers+text", text=[name[0]],
                                 marker=dict(size=5, color=color, symbol=sym), name=name))
    ori = traj.orientation is not None
    if ori:
        idx = frame_indices(P, PATH_FRAMES)
        for a, (x, y, z) in enumerate(_triads(P[idx], traj.orientation[idx], L)):
            data.append(go.Scatter3d(x=x, y=y, z=z, mode="lines", line=dict(color=_AXIS_COLORS[a], width=4),
                                     name=f"frames: body {'xyz'[a]}", legendgroup="frames", showlegend=a == 0,
                                     hoverinfo="skip"))
    for i, sh in enumerate(shapes):
        data += _shape_traces(go, sh, i, lo, hi)
    # the animated traces: the current point (+ its frame) and the arm
    ks = np.unique(np.linspace(0, len(P) - 1, ANIMATION_FRAMES).astype(int))
    n_static = len(data)

    def moving(k):
        tr = [go.Scatter3d(x=[P[k, 0]], y=[P[k, 1]], z=[P[k, 2]], mode="markers", name="now",
                           marker=dict(size=6, color="royalblue"))]
        if ori:
            for a, (x, y, z) in enumerate(_triads(P[k:k + 1], traj.orientation[k:k + 1], 1.6 * L)):
                tr.append(go.Scatter3d(x=x, y=y, z=z, mode="lines", line=dict(color=_AXIS_COLORS[a], width=8),
                                       showlegend=False, hoverinfo="skip"))
        if arm is not None:
            j = min(int(round(k * (len(arm) - 1) / max(len(P) - 1, 1))), len(arm) - 1)
            A = arm[j]
            tr.append(go.Scatter3d(x=A[:, 0], y=A[:, 1], z=A[:, 2], mode="lines+markers", name="arm",
                                   line=dict(color="dimgray", width=10), marker=dict(size=4, color="black")))
        return tr

    data += moving(int(ks[0]))
    dyn = list(range(n_static, len(data)))
    frames = [go.Frame(data=moving(int(k)), traces=dyn, name=f"{traj.t[k]:.3f}") for k in ks]
    c, r = (lo + hi) / 2, float((hi - lo).max()) / 2 * 1.05
    rng = [dict(range=[c[a] - r, c[a] + r], title=f"{'xyz'[a]} [m]") for a in range(3)]
    fig = go.Figure(data=data, frames=frames)
    fig.update_layout(
        title=title, scene=dict(xaxis=rng[0], yaxis=rng[1], zaxis=rng[2], aspectmode="cube"),
        legend=dict(x=0.0, y=1.0), margin=dict(l=0, r=0, t=40, b=0),
        updatemenus=[dict(type="buttons", x=0.05, y=0.02, xanchor="left", yanchor="bottom", buttons=[
            dict(label="play", method="animate",
                 args=[None, dict(frame=dict(duration=60, redraw=True), fromcurrent=True)]),
            dict(label="pause", method="animate", args=[[None], dict(mode="immediate")])])],
        sliders=[dict(x=0.2, len=0.78, y=0.02, currentvalue=dict(prefix="t = ", suffix=" s"),
                      steps=[dict(method="animate", label=f.name,
                                  args=[[f.name], dict(mode="immediate", frame=dict(duration=0, redraw=True))])
                             for f in frames])])
    return fig


def write_view(path: str | os.PathLike, traj: Trajectory, demo: Demonstration | None = None,
               obstacles: Sequence[Shape] | None = None, arm: np.ndarray | None = None, title: str = "") -> str:
    """Write the self-contained page (``plotly.js`` embedded) atomically; returns ``path``."""
    fig = view_figure(traj, demo, obstacles, arm, title)
    html = fig.to_html(include_plotlyjs=True, full_html=True, auto_play=False,
                       config={"displaylogo": False, "responsive": True})
    atomic_write_bytes(path, html.encode("utf-8"))
    return str(path)
