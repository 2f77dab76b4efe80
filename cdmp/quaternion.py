"""Unit quaternions, scalar first ``[w, x, y, z]``, for NumPy arrays and CasADi symbols.

One implementation serves both back-ends: every function takes either a NumPy
array whose last axis holds the components (vectorised over all leading axes,
e.g. ``(T, 4)`` over time) or a CasADi ``SX``/``MX`` column (``(4, 1)``), and
returns the same kind. Tests prove the two agree to 1e-12.

Conventions
-----------
- ``exp(v)`` is the exponential of the *pure* quaternion ``(0, v)``:
  ``(cos|v|, sin|v| v/|v|)``, i.e. the rotation by the rotation vector ``2 v``.
- ``log(q)`` is its inverse on the hemisphere ``w >= 0`` (``q`` and ``-q`` are
  the same rotation), so ``|log q| <= pi/2`` and ``2 log q`` is the rotation
  vector with norm ``<= pi``.
- ``log_error(qa, qb) = 2 log(qa * conj(qb))``: the rotation vector (world
  frame) that takes ``qb`` onto ``qa``; this is the ``e_o`` of DESIGN §1.

Near zero angle the ``sin(t)/t`` and ``atan(s/w)/s`` factors are replaced by
their Taylor series, so values *and* derivatives (CasADi AD) are smooth there:
no ``0/0``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "identity",
    "multiply",
    "conjugate",
    "normalize",
    "exp",
    "log",
    "from_rotation_vector",
    "to_rotation_vector",
    "log_error",
    "rotate",
    "to_matrix",
    "from_matrix",
    "make_continuous",
    "slerp",
    "to_xyzw",
    "from_xyzw",
    "angle_between",
    "mean",
]

#: Below this squared angle the series expansions are used (their truncation
#: error is below 1e-19 there).
SMALL_ANGLE_SQ = 1e-6

#: A quaternion argument or result of the two-back-end functions: NumPy array (..., 4) or
#: CasADi expression (4, 1) (``SX``/``MX``; a list or tuple is taken as a NumPy array).
QuatLike = Any
#: A 3-vector argument or result of the same functions (rotation vectors, ``log``, ``rotate``):
#: NumPy array (..., 3) or CasADi expression (3, 1).
Vec3Like = Any


def _is_casadi(q) -> bool:
    return not isinstance(q, (np.ndarray, list, tuple, float, int))


class _NumpyOps:
    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    atan2 = staticmethod(np.arctan2)

    @staticmethod
    def where(c, a, b):
        return np.where(c, a, b)

    @staticmethod
    def comps(q):
        q = np.asarray(q, dtype=float)
        return [q[..., i] for i in range(q.shape[-1])]

    @staticmethod
    def stack(parts):
        return np.stack(np.broadcast_arrays(*parts), axis=-1)


class _CasadiOps:
    import casadi as _ca

    sqrt = staticmethod(_ca.sqrt)
    sin = staticmethod(_ca.sin)
    cos = staticmethod(_ca.cos)
    atan2 = staticmethod(_ca.atan2)

    @staticmethod
    def where(c, a, b):
        return _CasadiOps._ca.if_else(c, a, b)

    @staticmethod
    def comps(q):
        return [q[i] for i in range(q.shape[0])]

    @staticmethod
    def stack(parts):
        return _CasadiOps._ca.vertcat(*parts)


def _ops(q):
    return _CasadiOps if _is_casadi(q) else _NumpyOps


def identity() -> np.ndarray:
    """The identity rotation ``[1, 0, 0, 0]``."""
    return np.array([1.0, 0.0, 0.0, 0.0])


def multiply(a: QuatLike, b: QuatLike) -> QuatLike:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    o = _ops(a if _is_casadi(a) else b)
    aw, ax, ay, az = o.comps(a)
    bw, bx, by, bz = o.comps(b)
    return o.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def conjugate(q: QuatLike) -> QuatLike:
    """``[w, -x, -y, -z]``: the inverse of a unit quaternion."""
    o = _ops(q)
    w, x, y, z = o.comps(q)
    return o.stack([w, -x, -y, -z])


def normalize(q: QuatLike) -> QuatLike:
    """``q / |q|``."""
    o = _ops(q)
    c = o.comps(q)
    n = o.sqrt(sum(ci * ci for ci in c))
    return o.stack([ci / n for ci in c])


def exp(v: Vec3Like) -> QuatLike:
    """Exponential of the pure quaternion ``(0, v)``: ``(cos|v|, sin|v| v/|v|)``.

    Parameters
    ----------
    v : array (..., 3) or CasADi (3, 1)

    Returns
    -------
    Unit quaternion (..., 4) or (4, 1): the rotation by the rotation vector ``2 v``.
    """
    o = _ops(v)
    x, y, z = o.comps(v)
    t2 = x * x + y * y + z * z
    small = t2 < SMALL_ANGLE_SQ
    t2s = o.where(small, 1.0, t2)  # keeps the unused branch finite (and its derivative)
    t = o.sqrt(t2s)
    sinc = o.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, o.sin(t) / t)
    cos = o.where(small, 1.0 - t2 / 2.0 + t2 * t2 / 24.0, o.cos(t))
    return o.stack([cos, sinc * x, sinc * y, sinc * z])


def log(q: QuatLike) -> Vec3Like:
    """Logarithm of a unit quaternion on the hemisphere ``w >= 0``.

    Returns ``v`` (..., 3) with ``exp(v) = q`` up to sign and ``|v| <= pi/2``.
    Smooth at zero angle (series of ``atan(s/w)/s``); exact up to ``|2v| = pi``.
    """
    o = _ops(q)
    w, x, y, z = o.comps(q)
    sgn = o.where(w < 0, -1.0, 1.0)
    w, x, y, z = sgn * w, sgn * x, sgn * y, sgn * z
    s2 = x * x + y * y + z * z
    small = s2 < SMALL_ANGLE_SQ
    s2s = o.where(small, 1.0, s2)
    s = o.sqrt(s2s)
    ws = o.where(small, w, 1.0)
    r2 = s2 / (ws * ws)
    series = (1.0 - r2 / 3.0 + r2 * r2 / 5.0 - r2 * r2 * r2 / 7.0) / ws
    k = o.where(small, series, o.atan2(s, w) / s)
    return o.stack([k * x, k * y, k * z])


def from_rotation_vector(r: Vec3Like) -> QuatLike:
    """Quaternion of the rotation vector ``r`` (axis times angle, rad): ``exp(r/2)``."""
    o = _ops(r)
    return exp(o.stack([c / 2.0 for c in o.comps(r)]))


def to_rotation_vector(q: QuatLike) -> Vec3Like:
    """Rotation vector ``2 log(q)``, norm ``<= pi``."""
    o = _ops(q)
    return o.stack([2.0 * c for c in o.comps(log(q))])


def log_error(qa: QuatLike, qb: QuatLike) -> Vec3Like:
    """``2 log(qa * conj(qb))``: rotation vector from ``qb`` to ``qa`` (world frame)."""
    return to_rotation_vector(multiply(qa, conjugate(qb)))


def rotate(q: QuatLike, v: Vec3Like) -> Vec3Like:
    """Rotate the vector(s) ``v`` (..., 3) by the unit quaternion(s) ``q``."""
    o = _ops(q if _is_casadi(q) else v)
    vx, vy, vz = o.comps(v)
    pure = o.stack([0.0 * vx, vx, vy, vz])
    r = multiply(multiply(q, pure), conjugate(q))
    return o.stack(o.comps(r)[1:])


def to_matrix(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternion(s) (NumPy only)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def from_matrix(R: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion (w >= 0) of rotation matrix (..., 3, 3) (NumPy only, Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for k, m in enumerate(flat):
        tr = np.trace(m)
        cands = [tr, m[0, 0], m[1, 1], m[2, 2]]
        i = int(np.argmax(cands))
        if i == 0:
            s = np.sqrt(1.0 + tr) * 2
            q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif i == 1:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif i == 2:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        q = np.asarray(q)
        out[k] = q if q[0] >= 0 else -q
    return normalize(out).reshape(R.shape[:-2] + (4,))


def make_continuous(q: npt.ArrayLike) -> tuple[np.ndarray, int]:
    """Flip signs along a sequence (T, 4) so consecutive quaternions lie in one hemisphere.

    Returns
    -------
    q_fixed : (T, 4)
    n_flips : int
        How many sign changes (``q -> -q`` between consecutive samples) were undone.
    """
    q = np.array(q, dtype=float, copy=True)
    if q.shape[0] < 2:
        return q, 0
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips = dots < 0
    sign = np.cumprod(np.where(flips, -1.0, 1.0))
    q[1:] *= sign[:, None]
    return q, int(np.count_nonzero(flips))


def slerp(q0: npt.ArrayLike, q1: npt.ArrayLike, s: npt.ArrayLike) -> np.ndarray:
    """Spherical linear interpolation from ``q0`` (s=0) to ``q1`` (s=1) along the short arc.

    ``s`` may be an array (S,); returns (S, 4) then.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    if np.dot(q0, q1) < 0:
        q1 = -q1
    r = log(multiply(q1, conjugate(q0)))
    s = np.asarray(s, dtype=float)
    return multiply(exp(s[..., None] * r), q0)


def to_xyzw(q: npt.ArrayLike) -> np.ndarray:
    """``[w, x, y, z]`` -> Pinocchio / Eigen / SciPy order ``[x, y, z, w]``."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def from_xyzw(q: npt.ArrayLike) -> np.ndarray:
    """Pinocchio / Eigen / SciPy order ``[x, y, z, w]`` -> ``[w, x, y, z]``."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def angle_between(qa: npt.ArrayLike, qb: npt.ArrayLike) -> np.ndarray:
    """Geodesic angle (rad, in [0, pi]) between rotations, vectorised (NumPy)."""
    return np.linalg.norm(log_error(qa, qb), axis=-1)


def mean(q: npt.ArrayLike) -> np.ndarray:
    """Average rotation of quaternions (n, ..., 4) over the first axis (NumPy only; Markley
    et al. 2007).

    The unit eigenvector of the largest eigenvalue of ``sum_i q_i q_i^T``: it minimises the
    sum of squared chordal distances, is blind to the signs of the ``q_i`` (hemispheres), and
    equals the normalised sum when they lie in one hemisphere and close together. The result
    is put on the hemisphere of ``q[0]``. Returns (..., 4).
    """
    q = np.asarray(q, dtype=float)
    M = np.einsum("n...i,n...j->...ij", q, q)
    _, V = np.linalg.eigh(M)
    m = V[..., :, -1]
    sign = np.where(np.einsum("...i,...i->...", m, q[0]) >= 0, 1.0, -1.0)
    return m * sign[..., None]
