"""Obstacles in the figures (matplotlib, imported lazily): 3-D shapes and the clearance over time.

:func:`draw_obstacles` draws keep-out / keep-in shapes into a 3-D axes: spheres and capsules as
translucent surfaces with a wireframe, keep-out boxes as translucent faces, half-spaces and the
faces of keep-in boxes as translucent planes clipped to the view box (they are unbounded or larger
than the scene). Moving shapes are drawn where they start (and, fainter, where they are at the
end, with the dotted path of their centre). :func:`set_view` gives the axes equal aspect on a cube
around the path and the bounded shapes. :func:`plot_clearance` draws the signed clearance of the
plan to each shape (:func:`cdmp.app.obstacle_tables.signed_distances`) against time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..model.trajectory import Trajectory
from ..online.obstacles import Box, Capsule, HalfSpace, Shape, Sphere
from .obstacle_tables import OBSTACLE_TOLERANCE, signed_distances

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["draw_obstacles", "set_view", "scene_bounds", "plot_clearance", "OBSTACLE_COLORS"]

#: Keep-out shapes (cycled) and keep-in / half-space planes (cycled).
OBSTACLE_COLORS = ("tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
PLANE_COLORS = ("tab:gray", "tab:cyan", "darkslategray")
_N = 24            # surface resolution


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to ``axis`` and to each other."""
    a = axis / np.linalg.norm(axis)
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = np.cross(a, e)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def _sphere_mesh(c: np.ndarray, r: float, axis=None, theta=(0.0, np.pi)) -> tuple[np.ndarray, ...]:
    a = np.array([0.0, 0.0, 1.0]) if axis is None else axis / np.linalg.norm(axis)
    e1, e2 = _frame(a)
    th, ph = np.meshgrid(np.linspace(*theta, _N // 2 + 1), np.linspace(0.0, 2 * np.pi, _N + 1))
    P = (np.cos(ph)[..., None] * np.sin(th)[..., None] * e1 + np.sin(ph)[..., None] * np.sin(th)[..., None] * e2
         + np.cos(th)[..., None] * a)
    P = c + r * P
    return P[..., 0], P[..., 1], P[..., 2]


def _capsule_meshes(a: np.ndarray, b: np.ndarray, r: float) -> list[tuple[np.ndarray, ...]]:
    ax = b - a
    L = float(np.linalg.norm(ax))
    if L < 1e-12:
        return [_sphere_mesh(a, r)]
    e1, e2 = _frame(ax)
    ph, s = np.meshgrid(np.linspace(0.0, 2 * np.pi, _N + 1), np.linspace(0.0, 1.0, 2))
    P = a + s[..., None] * ax + r * (np.cos(ph)[..., None] * e1 + np.sin(ph)[..., None] * e2)
    return [(P[..., 0], P[..., 1], P[..., 2]), _sphere_mesh(b, r, ax, (0.0, np.pi / 2)),
            _sphere_mesh(a, r, ax, (np.pi / 2, np.pi))]


def _box_faces(lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    c = np.array([[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]], [lo[0], hi[1], lo[2]],
                  [lo[0], lo[1], hi[2]], [hi[0], lo[1], hi[2]], [hi[0], hi[1], hi[2]], [lo[0], hi[1], hi[2]]])
    idx = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 3, 7, 4)]
    return [c[list(f)] for f in idx]


def plane_polygon(normal: np.ndarray, offset: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """The polygon (k, 3) where the plane ``normal . p = offset`` cuts the box ``[lo, hi]``, or None."""
    n = np.asarray(normal, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    f = corners @ n - offset
    pts = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) != 1:
                continue                                   # not an edge of the box
            if f[i] == 0.0:
                pts.append(corners[i])
            elif f[i] * f[j] < 0.0:
                pts.append(corners[i] + f[i] / (f[i] - f[j]) * (corners[j] - corners[i]))
    if len(pts) < 3:
        return None
    P = np.unique(np.round(np.array(pts), 12), axis=0)
    if len(P) < 3:
        return None
    c = P.mean(axis=0)
    e1, e2 = _frame(n)
    ang = np.arctan2((P - c) @ e2, (P - c) @ e1)
    return P[np.argsort(ang)]


def _bounded_extent(s: Shape) -> tuple[np.ndarray, np.ndarray] | None:
    if isinstance(s, Sphere):
        return s.center - s.radius, s.center + s.radius
    if isinstance(s, Capsule):
        return np.minimum(s.a, s.b) - s.radius, np.maximum(s.a, s.b) + s.radius
    if isinstance(s, Box) and s.keep == "out":
        return s.lower, s.upper
    return None                                            # half-spaces, workspaces: unbounded here


def scene_bounds(points: Sequence[np.ndarray], shapes: Sequence[Shape] = (), t_end: float = 0.0,
                 pad: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """A cube (lower, upper corner) around ``points`` (arrays (N, 3)) and the bounded shapes at
    t = 0 and ``t_end``, padded by ``pad`` of its side."""
    P = [np.asarray(p, float).reshape(-1, 3) for p in points if p is not None and len(p)]
    for s in shapes:
        for t in (0.0, t_end):
            e = _bounded_extent(s.moved(t) if t else s)
            if e is not None:
                P.append(np.array(e))
    P = np.concatenate(P)
    lo, hi = P.min(axis=0), P.max(axis=0)
    half = 0.5 * max(float((hi - lo).max()), 1e-3) * (1.0 + 2 * pad)
    c = 0.5 * (lo + hi)
    return c - half, c + half


def set_view(ax: Axes, lo: np.ndarray, hi: np.ndarray) -> None:
    """Equal aspect: the axes limits to the box ``[lo, hi]`` (a cube from :func:`scene_bounds`)."""
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))


def _label(s: Shape, i: int) -> str:
    extra = (" moving" if np.any(s.velocity != 0) else "") + (f", margin {s.margin * 1e3:g} mm" if s.margin else "")
    if isinstance(s, (Sphere, Capsule)):
        return f"obstacles[{i}]: {s.kind} r = {s.radius * 1e3:g} mm{extra}"
    if isinstance(s, Box):
        return f"obstacles[{i}]: {'box' if s.keep == 'out' else 'workspace box (keep in)'}{extra}"
    return f"obstacles[{i}]: half-space{extra}"


def _draw_shape(ax: Axes, s: Shape, color: str, lo: np.ndarray, hi: np.ndarray, alpha: float) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    if isinstance(s, (Sphere, Capsule)):
        meshes = [_sphere_mesh(s.center, s.radius)] if isinstance(s, Sphere) else _capsule_meshes(s.a, s.b, s.radius)
        for X, Y, Z in meshes:
            ax.plot_surface(X, Y, Z, color=color, alpha=alpha, linewidth=0, shade=True)
            ax.plot_wireframe(X, Y, Z, color=color, alpha=min(1.0, 2 * alpha), linewidth=0.4,
                              rstride=3, cstride=3)
    elif isinstance(s, Box) and s.keep == "out":
        ax.add_collection3d(Poly3DCollection(_box_faces(s.lower, s.upper), facecolor=color, alpha=alpha,
                                             edgecolor=color, linewidth=0.8))
    else:
        planes = ([(s.normal, s.offset)] if isinstance(s, HalfSpace) else
                  [(np.eye(3)[k], s.upper[k]) for k in range(3)] + [(-np.eye(3)[k], -s.lower[k]) for k in range(3)])
        polys = [poly for n, off in planes if (poly := plane_polygon(n, off, lo, hi)) is not None]
        if polys:
            ax.add_collection3d(Poly3DCollection(polys, facecolor=color, alpha=0.6 * alpha,
                                                 edgecolor="dimgray", linewidth=0.8, linestyle="--"))


def draw_obstacles(ax: Axes, shapes: Sequence[Shape], lo: np.ndarray, hi: np.ndarray, t_end: float = 0.0,
                   alpha: float = 0.25) -> list:
    """Draw ``shapes`` into the 3-D axes ``ax`` (view box ``[lo, hi]`` for the planes); returns
    legend handles (one per shape)."""
    from matplotlib.patches import Patch
    handles = []
    for i, (s, color) in enumerate(zip(shapes, _colors(shapes))):
        _draw_shape(ax, s, color, lo, hi, alpha)
        if np.any(s.velocity != 0) and t_end > 0:
            _draw_shape(ax, s.moved(t_end), color, lo, hi, 0.35 * alpha)
            c0 = _center(s)
            if c0 is not None:
                c1 = c0 + t_end * s.velocity
                ax.plot(*np.array([c0, c1]).T, ":", color=color, lw=1.5)
        handles.append(Patch(facecolor=color, alpha=min(1.0, 2 * alpha), edgecolor=color, label=_label(s, i)))
    return handles


def _colors(shapes: Sequence[Shape]) -> list[str]:
    """One colour per shape: keep-out shapes from :data:`OBSTACLE_COLORS`, planes from :data:`PLANE_COLORS`."""
    out, k, j = [], 0, 0
    for s in shapes:
        if isinstance(s, HalfSpace) or (isinstance(s, Box) and s.keep == "in"):
            out.append(PLANE_COLORS[j % len(PLANE_COLORS)])
            j += 1
        else:
            out.append(OBSTACLE_COLORS[k % len(OBSTACLE_COLORS)])
            k += 1
    return out


def _center(s: Shape) -> np.ndarray | None:
    if isinstance(s, Sphere):
        return s.center
    if isinstance(s, Capsule):
        return 0.5 * (s.a + s.b)
    if isinstance(s, Box) and s.keep == "out":
        return 0.5 * (s.lower + s.upper)
    return None


def plot_clearance(traj: Trajectory, shapes: Sequence[Shape], blocked: np.ndarray | None = None,
                   ax: Axes | None = None, title: str = "Clearance to the obstacles",
                   label: str = "plan", style: str = "-") -> Figure:
    """Signed clearance (mm) of the plan's positions to each shape against time; below 0 is inside.
    ``blocked`` (T,) bools shades the steps the planner reported blocked."""
    if ax is None:
        from .plot import new_figure
        fig, (ax,) = new_figure(1, figsize=(7.0, 3.2))
    t = traj.t - traj.t[0]
    d = signed_distances(shapes, traj.position, t)
    for i, (s, color) in enumerate(zip(shapes, _colors(shapes))):
        kind = "workspace box" if isinstance(s, Box) and s.keep == "in" else s.kind
        ax.plot(t, d[:, i] * 1e3, style, color=color, lw=1.6,
                label=f"obstacles[{i}] ({kind}, {label}): min {d[:, i].min() * 1e3:.3g} mm")
    inside = d.min(axis=1) < -OBSTACLE_TOLERANCE
    if inside.any():
        ax.fill_between(t, 0, 1, where=inside, color="tab:red", alpha=0.12, transform=ax.get_xaxis_transform(),
                        label=f"inside an obstacle ({label})")
    if blocked is not None and np.any(blocked):
        ax.fill_between(t, 0, 1, where=np.asarray(blocked, bool), color="tab:orange", alpha=0.2,
                        transform=ax.get_xaxis_transform(), label="blocked")
    ax.axhline(0.0, color="k", lw=1.0, ls="--")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("clearance [mm]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax.figure
