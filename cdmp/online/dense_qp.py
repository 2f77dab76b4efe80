"""Small dense QPs of the joint-space filter: the exact box-constrained QP and the polytope directions.

- :func:`box_qp`: ``min 1/2 x^T H x - g^T x`` s.t. ``lb <= x <= ub`` solved exactly by block
  principal pivoting (the joint filter's usual constrained case: a binding joint limit);
- :func:`sphere_directions`: the 13 directions whose slabs ``|d_k . v| <= r`` give the outer
  polyhedral approximation of a ball that the joint filter hands to OSQP.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidParameterError

__all__ = ["box_qp", "sphere_directions", "perpendicular_reach"]


def sphere_directions() -> np.ndarray:
    """13 unit directions (3 axes, 6 face diagonals, 4 body diagonals), one of each +/- pair.

    ``{v : |d_k . v| <= r}`` is a polytope that contains the ball of radius ``r`` (an outer
    approximation: its farthest point is at ``r / cos(alpha)``, ``alpha`` the covering angle).
    """
    d = []
    for v in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T:
        if not v.any():
            continue
        first = v[np.nonzero(v)[0][0]]
        if first > 0:
            d.append(v / np.linalg.norm(v))
    return np.array(d)


def box_qp(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray,
           max_iter: int | None = None) -> np.ndarray | None:
    """Exact solution of ``min 1/2 x^T H x - g^T x`` s.t. ``lb <= x <= ub`` (H positive definite,
    small and dense) by block principal pivoting on the active set.

    Each iteration fixes the variables of the current active set at their bounds, solves for the
    free ones, then moves primal-infeasible free variables to their violated bound and releases
    bound variables whose multiplier has the wrong sign. It stops when the KKT conditions hold
    (returns x) or after ``max_iter`` iterations (returns None: the caller uses OSQP).

    Parameters
    ----------
    H : (n, n) positive definite; g : (n,); lb, ub : (n,) with lb <= ub

    Returns
    -------
    x (n,) or None

    Raises
    ------
    InvalidParameterError : ``H`` is singular
    """
    n = g.shape[0]
    max_iter = 3 * n if max_iter is None else max_iter
    at_lo = np.zeros(n, dtype=bool)
    at_hi = np.zeros(n, dtype=bool)
    try:
        x = np.linalg.solve(H, g)
    except np.linalg.LinAlgError as e:
        raise InvalidParameterError(f"box_qp needs a positive definite H (n = {n}): {e}; "
                                    "add a small multiple of the identity (damping)") from e
    tol = 1e-12 * (1.0 + np.abs(g).max())
    for _ in range(max_iter):
        at_lo |= x < lb
        at_hi |= x > ub
        at_lo &= ~at_hi
        fixed = at_lo | at_hi
        x = np.where(at_lo, lb, np.where(at_hi, ub, x))
        free = ~fixed
        if free.any():
            rhs = g[free] - H[np.ix_(free, fixed)] @ x[fixed]
            x[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        grad = H @ x - g                      # KKT: grad_i >= 0 at lower, <= 0 at upper bounds
        bad_lo = at_lo & (grad < -tol)
        bad_hi = at_hi & (grad > tol)
        viol = free & ((x < lb - tol) | (x > ub + tol))
        if not (bad_lo.any() or bad_hi.any() or viol.any()):
            return np.minimum(np.maximum(x, lb), ub)
        at_lo &= ~bad_lo
        at_hi &= ~bad_hi
    return None


def perpendicular_reach(Jp: np.ndarray, rp: np.ndarray, d: np.ndarray, dJ: np.ndarray, lb: np.ndarray,
                        ub: np.ndarray) -> float:
    """Largest ``|P (Jp y + rp)|`` over the box ``lb <= y <= ub``, ``P = I - d dᵀ``, ``dJ = dᵀ Jp``
    (an upper bound: the centre's value plus each joint's half-width times its column's norm)."""
    c, h = 0.5 * (lb + ub), 0.5 * (ub - lb)
    PJ = Jp - np.outer(d, dJ)
    u0 = PJ @ c + rp - d * (d @ rp)
    return float(np.sqrt(u0 @ u0) + np.sqrt((PJ * PJ).sum(axis=0)) @ h)
