"""Keep-out and keep-in shapes for the controlled point, and their barrier constraints.

Shapes (SI units, world frame; every shape takes ``margin`` (m, added to its keep-out size or
taken off its keep-in region) and ``velocity`` (m/s, constant over a control step, the shape
translates)):

- :class:`Sphere` ``(center, radius)`` and :class:`Capsule` ``(a, b, radius)`` -- keep out;
- :class:`Box` ``(lower, upper, keep="out" | "in")`` -- an axis-aligned box to stay out of, or a
  workspace to stay in;
- :class:`HalfSpace` ``(normal, offset)`` -- stay where ``normal . p <= offset`` (a floor, a wall).

:class:`ObstacleSet` packs a list of shapes into arrays (spheres are capsules with ``a == b``; a
keep-in box is six half-spaces) so that one control step evaluates every constraint with a few
vectorised NumPy operations.

The barrier constraint (see docs/obstacles.md). For each shape, ``h(p)`` is the clearance of the
point ``p``: the distance to the shape's core (centre, segment, box) minus the radius and margin
for keep-out shapes, ``offset - normal . p`` for half-spaces. Outside a convex keep-out shape
``h`` is convex and differentiable, with gradient ``n`` (unit, from the nearest core point to
``p``); a half-space's ``h`` is affine. Convexity gives, for the next emitted position
``p + dt v`` (the executed-reference contract) of a shape moving at ``u``,
``h(p + dt v) >= h(p) + dt n . (v - u)``. So the linear constraint on the executed velocity

    n . (v - u) >= -h(p) / H        (``H = dt + T``, the barrier horizon)

keeps ``h(p + dt v) >= h(p) (1 - dt / H) >= 0``: the next emitted pose is outside every keep-out
shape and inside every keep-in region whenever the constraint holds, with no linearisation error
(a discrete-time control barrier function with rate ``dt / H``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from functools import lru_cache

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ..errors import InvalidParameterError
from ..model.compiled import compile_function
from ..validate import choice, number, vector

__all__ = ["Sphere", "Capsule", "Box", "HalfSpace", "Shape", "ObstacleSet", "as_obstacles", "barrier_function",
           "SHAPES", "KEEPS", "CAPACITY_STEP"]

#: ``Box(keep=...)`` options.
KEEPS = ("out", "in")


def _vec(v, name, shape):
    return vector(v, 3, f"{shape}.{name}", error=InvalidParameterError)


def _velocity(v, shape):
    return np.zeros(3) if v is None else _vec(v, "velocity", shape)


def _margin(m, shape):
    return number(m, f"{shape}.margin", nonneg=True, unit="m", error=InvalidParameterError)


class Shape:
    """Base of the shapes: ``velocity`` (3,) m/s and ``margin`` m."""

    kind = "shape"
    __slots__ = ("velocity", "margin")

    def moved(self, t: float) -> Shape:
        """The shape after ``t`` s at its velocity (a new object)."""
        raise NotImplementedError

    def clearance(self, points: ArrayLike) -> np.ndarray:
        """Signed clearance (m) of ``points`` (N, 3) or (3,): positive outside a keep-out shape
        (distance minus radius and margin), inside a keep-in region (distance to its boundary
        minus the margin); negative means inside the obstacle."""
        return ObstacleSet([self]).clearance(points)

    def to_dict(self) -> dict:
        """The shape as plain data (the ``[[obstacles]]`` table of a problem file)."""
        raise NotImplementedError

    def _common(self) -> dict:
        out = {}
        if np.any(self.velocity != 0):
            out["velocity"] = self.velocity.tolist()
        if self.margin:
            out["margin"] = self.margin
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v}' for k, v in self.to_dict().items() if k != 'shape')})"


class Sphere(Shape):
    """Keep out of the ball ``|p - center| < radius + margin``.

    Parameters
    ----------
    center : (3,) m; radius : m (> 0); velocity : (3,) m/s or None (still); margin : m (>= 0)
    """

    kind = "sphere"
    __slots__ = ("center", "radius")

    def __init__(self, center: ArrayLike, radius: float, velocity: ArrayLike | None = None,
                 margin: float = 0.0) -> None:
        self.center = _vec(center, "center", "Sphere")
        self.radius = number(radius, "Sphere.radius", positive=True, unit="m", error=InvalidParameterError)
        self.velocity, self.margin = _velocity(velocity, "Sphere"), _margin(margin, "Sphere")

    def moved(self, t):
        return Sphere(self.center + t * self.velocity, self.radius, self.velocity, self.margin)

    def to_dict(self):
        return {"shape": "sphere", "center": self.center.tolist(), "radius": self.radius, **self._common()}


class Capsule(Shape):
    """Keep out of the points closer than ``radius + margin`` to the segment ``[a, b]``.

    Parameters
    ----------
    a, b : (3,) m, the segment's ends; radius : m (> 0); velocity : (3,) m/s or None; margin : m
    """

    kind = "capsule"
    __slots__ = ("a", "b", "radius")

    def __init__(self, a: ArrayLike, b: ArrayLike, radius: float, velocity: ArrayLike | None = None,
                 margin: float = 0.0) -> None:
        self.a, self.b = _vec(a, "a", "Capsule"), _vec(b, "b", "Capsule")
        self.radius = number(radius, "Capsule.radius", positive=True, unit="m", error=InvalidParameterError)
        self.velocity, self.margin = _velocity(velocity, "Capsule"), _margin(margin, "Capsule")

    def moved(self, t):
        d = t * self.velocity
        return Capsule(self.a + d, self.b + d, self.radius, self.velocity, self.margin)

    def to_dict(self):
        return {"shape": "capsule", "a": self.a.tolist(), "b": self.b.tolist(), "radius": self.radius,
                **self._common()}


class Box(Shape):
    """An axis-aligned box ``lower <= p <= upper``: ``keep="out"`` (an obstacle, inflated by
    ``margin``) or ``keep="in"`` (a workspace, shrunk by ``margin``).

    Parameters
    ----------
    lower, upper : (3,) m (``lower <= upper``; for ``keep="in"`` wider than ``2 margin``)
    keep : ``"out"`` or ``"in"``; velocity : (3,) m/s or None; margin : m
    """

    kind = "box"
    __slots__ = ("lower", "upper", "keep")

    def __init__(self, lower: ArrayLike, upper: ArrayLike, keep: str = "out", velocity: ArrayLike | None = None,
                 margin: float = 0.0) -> None:
        self.lower, self.upper = _vec(lower, "lower", "Box"), _vec(upper, "upper", "Box")
        self.keep = choice(keep, KEEPS, "Box.keep")
        self.velocity, self.margin = _velocity(velocity, "Box"), _margin(margin, "Box")
        if (self.upper < self.lower).any():
            raise InvalidParameterError(f"Box: lower {self.lower.tolist()} exceeds upper {self.upper.tolist()} "
                                        "on some axis; give lower <= upper on every axis")
        if self.keep == "in" and (self.upper - self.lower <= 2 * self.margin).any():
            raise InvalidParameterError(f"Box(keep='in'): the margin {self.margin:g} m leaves no room inside "
                                        f"{self.lower.tolist()}..{self.upper.tolist()}; use a smaller margin")

    def moved(self, t):
        d = t * self.velocity
        return Box(self.lower + d, self.upper + d, self.keep, self.velocity, self.margin)

    def to_dict(self):
        return {"shape": "box", "lower": self.lower.tolist(), "upper": self.upper.tolist(), "keep": self.keep,
                **self._common()}


class HalfSpace(Shape):
    """Stay in ``normal . p <= offset`` (minus ``margin``); ``normal`` is normalised.

    Parameters
    ----------
    normal : (3,) nonzero; offset : m (for the unit normal: the given offset divided by ``|normal|``)
    velocity : (3,) m/s or None (the plane translates); margin : m

    Examples
    --------
    A floor at z = 0: ``HalfSpace([0, 0, -1], 0.0)`` (``-z <= 0``).
    """

    kind = "halfspace"
    __slots__ = ("normal", "offset")

    def __init__(self, normal: ArrayLike, offset: float, velocity: ArrayLike | None = None,
                 margin: float = 0.0) -> None:
        n = _vec(normal, "normal", "HalfSpace")
        s = float(np.linalg.norm(n))
        if not s > 1e-12:
            raise InvalidParameterError(f"HalfSpace.normal must be a nonzero vector, got {n.tolist()}")
        self.normal = n / s
        self.offset = number(offset, "HalfSpace.offset", unit="m", error=InvalidParameterError) / s
        self.velocity, self.margin = _velocity(velocity, "HalfSpace"), _margin(margin, "HalfSpace")

    def moved(self, t):
        return HalfSpace(self.normal, self.offset + t * float(self.normal @ self.velocity), self.velocity,
                         self.margin)

    def to_dict(self):
        return {"shape": "halfspace", "normal": self.normal.tolist(), "offset": self.offset, **self._common()}


#: ``shape`` names of the ``[[obstacles]]`` tables -> class.
SHAPES = {"sphere": Sphere, "capsule": Capsule, "box": Box, "halfspace": HalfSpace}


def as_obstacles(obstacles: Iterable[Shape] | Shape | None) -> list[Shape]:
    """A list of shapes (None: none); anything else raises :class:`InvalidParameterError`."""
    if obstacles is None:
        return []
    if isinstance(obstacles, Shape):
        return [obstacles]
    try:
        out = list(obstacles)
    except TypeError as e:
        raise InvalidParameterError(f"obstacles must be a list of cdmp.Sphere, Capsule, Box or HalfSpace, "
                                    f"got {type(obstacles).__name__}") from e
    for i, o in enumerate(out):
        if not isinstance(o, Shape):
            raise InvalidParameterError(f"obstacles[{i}] is a {type(o).__name__}; use cdmp.Sphere, cdmp.Capsule, "
                                        "cdmp.Box or cdmp.HalfSpace")
    return out


#: capacities are rounded up to multiples of these (capsules, keep-out boxes, half-spaces), so that
#: a few compiled variants of :func:`barrier_function` serve any number of shapes
CAPACITY_STEP = (4, 2, 8)
#: columns of the packed data: capsule ``[a, b, r, u]``, box ``[lower, upper, margin, u]``,
#: half-space ``[normal, offset, u]``
_NCOL = (10, 10, 7)
#: a padding row is this far away (m): inactive
_FAR = 1e6


@lru_cache(maxsize=16)
def barrier_function(nc: int, nb: int, nh: int) -> ca.Function:
    """``(p, v0, data, inv_h) -> (Gt, h, clr, ok, clr_min)`` for ``nc`` capsules, ``nb`` keep-out boxes and
    ``nh`` half-spaces packed in ``data`` (rows of :data:`_NCOL` columns, in that order).

    ``Gt`` (3, m) is ``G`` transposed (so that its column-major buffer is ``G`` row-major),
    ``h = clr inv_h + G u`` the barrier rows ``G v <= h``, ``clr`` the clearances (m) and ``ok``
    whether ``G v0 <= h`` (the fast path), ``clr_min`` the smallest clearance. A point on a
    keep-out core gets the normal ``+z``.
    """
    p, v0 = ca.SX.sym("p", 3), ca.SX.sym("v0", 3)
    n_data = nc * _NCOL[0] + nb * _NCOL[1] + nh * _NCOL[2]
    data, inv_h = ca.SX.sym("data", n_data), ca.SX.sym("inv_h")
    G, h, clr = [], [], []
    o = 0

    def row(d, r, u):
        dist = ca.sqrt(ca.dot(d, d))
        n = ca.if_else(dist > 1e-300, d / ca.fmax(dist, 1e-300), ca.vertcat(0.0, 0.0, 1.0))
        c = dist - r
        G.append(-n.T)
        h.append(c * inv_h - ca.dot(n, u))
        clr.append(c)
    for _ in range(nc):
        a, b, r, u = data[o:o + 3], data[o + 3:o + 6], data[o + 6], data[o + 7:o + 10]
        ab = b - a
        t = ca.fmin(1.0, ca.fmax(0.0, ca.dot(p - a, ab) / ca.fmax(ca.dot(ab, ab), 1e-300)))
        row(p - (a + t * ab), r, u)
        o += _NCOL[0]
    for _ in range(nb):
        lo, hi, r, u = data[o:o + 3], data[o + 3:o + 6], data[o + 6], data[o + 7:o + 10]
        row(p - ca.fmin(ca.fmax(p, lo), hi), r, u)
        o += _NCOL[1]
    for _ in range(nh):
        nn, off, u = data[o:o + 3], data[o + 3], data[o + 4:o + 7]
        c = off - ca.dot(nn, p)
        G.append(nn.T)
        h.append(c * inv_h + ca.dot(nn, u))
        clr.append(c)
        o += _NCOL[2]
    G, h, clr = ca.vertcat(*G), ca.vertcat(*h), ca.vertcat(*clr)
    viol = G @ v0 - h
    ok = 1
    for i in range(viol.shape[0]):
        ok = ca.logic_and(ok, viol[i] <= 0)
    return ca.Function(f"cdmp_barrier_{nc}_{nb}_{nh}", [p, v0, data, inv_h], [G.T, h, clr, ok, ca.mmin(clr)],
                       ["p", "v0", "data", "inv_h"], ["Gt", "h", "clr", "ok", "clr_min"])


def _capacity(n: int, step: int) -> int:
    return 0 if n == 0 else -(-n // step) * step


class ObstacleSet:
    """Shapes packed into one data vector: capsules (spheres: ``a == b``), keep-out boxes and
    half-spaces (keep-in boxes: six of them), each group padded with far-away rows to a capacity
    (:data:`CAPACITY_STEP`). Row ``i`` of the constraints belongs to ``owner[i]`` (the index in
    ``shapes``; -1 for padding); ``keep_out[i]`` says whether it is a keep-out row.

    ``inflate`` (m) is added to every shape's margin (the packed data only; :attr:`shapes` and
    :meth:`current` are the shapes as given): the rows keep their normals, and ``h`` is the true
    shapes' ``h`` minus ``inflate / horizon``.

    :meth:`evaluate` runs the compiled :func:`barrier_function` into preallocated buffers;
    moving shapes are advanced in place by :meth:`advance` (the planner calls it once per step).
    """

    def __init__(self, shapes: Sequence[Shape], compile: bool | None = None, inflate: float = 0.0) -> None:
        self.shapes = list(shapes)
        self.inflate = d = float(inflate)          # m added to every margin (same normals: h + d / H)
        cap, box, hs = [], [], []
        for i, s in enumerate(self.shapes):
            if isinstance(s, Sphere):
                cap.append((i, [*s.center, *s.center, s.radius + s.margin + d, *s.velocity]))
            elif isinstance(s, Capsule):
                cap.append((i, [*s.a, *s.b, s.radius + s.margin + d, *s.velocity]))
            elif isinstance(s, Box) and s.keep == "out":
                box.append((i, [*s.lower, *s.upper, s.margin + d, *s.velocity]))
            elif isinstance(s, Box):
                for ax in range(3):
                    e = np.zeros(3)
                    e[ax] = 1.0
                    hs.append((i, [*e, s.upper[ax] - s.margin - d, *s.velocity]))
                    hs.append((i, [*(-e), -s.lower[ax] - s.margin - d, *s.velocity]))
            else:
                hs.append((i, [*s.normal, s.offset - s.margin - d, *s.velocity]))
        pads = ([_FAR] * 3 + [_FAR] * 3 + [0.0] * 4, [_FAR] * 3 + [_FAR] * 3 + [0.0] * 4,
                [0.0, 0.0, 1.0, _FAR, 0.0, 0.0, 0.0])
        owner, keep_out, blocks = [], [], []
        self.caps = tuple(_capacity(len(g), k) for g, k in zip((cap, box, hs), CAPACITY_STEP))
        for g, n, pad, out in zip((cap, box, hs), self.caps, pads, (True, True, False)):
            rows = [r for _, r in g] + [pad] * (n - len(g))
            owner += [i for i, _ in g] + [-1] * (n - len(g))
            keep_out += [out] * len(g) + [False] * (n - len(g))
            blocks.append(np.array(rows, float).reshape(n, len(pad)))
        self.owner, self.keep_out = np.array(owner, int), np.array(keep_out, bool)
        self.data = np.concatenate([b.ravel() for b in blocks]) if owner else np.zeros(0)
        # views of the data vector, for advance(): positions and velocities of each group
        o1, o2 = self.caps[0] * _NCOL[0], self.caps[0] * _NCOL[0] + self.caps[1] * _NCOL[1]
        self._cv = self.data[:o1].reshape(-1, _NCOL[0])
        self._bv = self.data[o1:o2].reshape(-1, _NCOL[1])
        self._hv = self.data[o2:].reshape(-1, _NCOL[2])
        self.size = len(owner)
        self.real = self.owner >= 0
        self.velocity = np.zeros((self.size, 3))
        self.moving = any(np.any(s.velocity != 0) for s in self.shapes)
        self.elapsed = 0.0
        # advance(): the entries of the data vector that move and their rates (m/s), one indexed update
        idx, rate = [], []
        for v, o in ((self._cv, 0), (self._bv, o1)):
            for r in range(v.shape[0]):
                b = o + r * v.shape[1]
                idx += list(range(b, b + 6))
                rate += [*v[r, 7:10], *v[r, 7:10]]
        for r in range(self._hv.shape[0]):
            idx.append(o2 + r * _NCOL[2] + 3)
            rate.append(float(self._hv[r, 0:3] @ self._hv[r, 4:7]))
        mv = np.array(rate, float) != 0.0
        self._adv_idx, self._adv_rate = np.array(idx, int)[mv], np.array(rate, float)[mv]
        m = self.size
        self._p, self._v0, self._ih = np.zeros(3), np.zeros(3), np.zeros(1)
        self._G = np.zeros(3 * m)
        self.G = self._G.reshape(m, 3)
        self.h, self.clr, self._ok, self._cmin = np.zeros(m), np.zeros(m), np.zeros(1), np.full(1, np.inf)
        if m:
            self._fn = compile_function(barrier_function(*self.caps), compile=compile)
            self._call = self._fn.bind([self._p, self._v0, self.data, self._ih],
                                       [self._G, self.h, self.clr, self._ok, self._cmin])
            # the same compiled call at another point, into buffers of its own (clearance_at)
            self._at_p, self._at_cmin = np.zeros(3), np.zeros(1)
            self._at_clr = np.zeros(m)
            self._call_at = self._fn.bind([self._at_p, np.zeros(3), self.data, np.ones(1)],
                                          [np.zeros(3 * m), np.zeros(m), self._at_clr, np.zeros(1), self._at_cmin])

    def __len__(self) -> int:
        return self.size

    @property
    def min_clearance(self) -> float:
        """The smallest of :attr:`clr` at the last :meth:`evaluate` (inf without shapes)."""
        return float(self._cmin[0])

    def evaluate(self, p: np.ndarray, v0: np.ndarray, horizon: float) -> bool:
        """Fill :attr:`G`, :attr:`h`, :attr:`clr` (and :attr:`min_clearance`) at ``p``; returns whether
        ``G v0 <= h``."""
        self._p[:] = p
        self._v0[:] = v0
        self._ih[0] = 1.0 / horizon
        self._call()
        return self._ok[0] != 0.0

    def constraints(self, p: np.ndarray, horizon: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(G, h, clearance)`` of the real rows at ``p`` (copies): ``G v <= h`` on the executed
        velocity, ``G = -n``, ``h = clearance / horizon + G u``."""
        if not self.size:
            z = np.zeros(0)
            return np.zeros((0, 3)), z, z
        self.evaluate(p, np.zeros(3), horizon)
        r = self.real
        return self.G[r].copy(), self.h[r].copy(), self.clr[r].copy()

    def clearance(self, points: ArrayLike) -> np.ndarray:
        """Clearance (m) of each point (N, 3) to its nearest shape (min over the rows); (3,) -> scalar."""
        P = np.asarray(points, float)
        one = P.ndim == 1
        P = P.reshape(-1, 3)
        if not self.size:
            out = np.full(P.shape[0], np.inf)
        else:
            out = np.array([self.clearance_at(p) for p in P])
        return float(out[0]) if one else out

    def clearance_at(self, p: np.ndarray, padded: bool = False) -> float:
        """Clearance (m) of the point ``p`` (3,) to its nearest shape, where the shapes are now
        (one compiled call; the step's buffers :attr:`G`, :attr:`h`, :attr:`clr` are left alone).
        ``padded``: the minimum over the padding rows too (1e6 m away: the same below that, and
        no masking)."""
        if not self.size:
            return np.inf
        self._at_p[:] = p
        self._call_at()
        return float(self._at_cmin[0]) if padded else float(self._at_clr[self.real].min())

    def follow(self, other: ObstacleSet) -> bool:
        """Take the motion of ``other`` -- a set of the same shape objects -- so far (its packed data
        and elapsed time, in place); False, and nothing changed, if its shapes are not these."""
        if len(other.shapes) != len(self.shapes) or other.inflate != self.inflate \
                or any(a is not b for a, b in zip(other.shapes, self.shapes)):
            return False
        self.data[:] = other.data
        self.elapsed = other.elapsed
        return True

    def advance(self, dt: float) -> None:
        """Move every moving shape by ``velocity dt`` (the packed data, in place)."""
        if not self.moving:
            return
        self.elapsed += dt
        self.data[self._adv_idx] += dt * self._adv_rate       # positions (+ u dt), offsets (+ n.u dt)

    def current(self) -> list[Shape]:
        """The shapes where they are now (moved by their velocity since this set was made)."""
        if not self.moving or self.elapsed == 0.0:
            return list(self.shapes)
        return [s.moved(self.elapsed) if np.any(s.velocity != 0) else s for s in self.shapes]

    def describe(self, row: int) -> str:
        """A short description of the shape of real row ``row``, for messages."""
        i = int(self.owner[self.real][row])
        return f"obstacles[{i}] ({self.current()[i]!r})"
