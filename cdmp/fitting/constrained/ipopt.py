"""IPOPT (``casadi.nlpsol``) for the constrained fit: the wrapper, norm constraints, min-peak NLP.

Used for the position part with ``solver="ipopt"`` (the QP-vs-NLP check), as the fallback of
the cutting-plane QP, for the orientation NLP (:mod:`~cdmp.fitting.constrained.orientation`)
and for the smallest feasible peak when limits are infeasible.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ...errors import InvalidParameterError, SolverError

__all__ = ["ipopt", "position_exprs", "norm_constraints", "min_peak"]


def ipopt(x: ca.MX, f: ca.MX, g: ca.MX, ubg: ArrayLike, x0: ArrayLike, lbg: ArrayLike | None = None,
          max_iter: int = 500, tol: float = 1e-12, extra: dict | None = None) -> tuple[np.ndarray, dict]:
    """``min f(x) s.t. lbg <= g(x) <= ubg`` by IPOPT from ``x0``.

    ``extra``: further IPOPT options (e.g. ``{"ipopt.tol": 1e-12}``). Returns
    ``(x (n,), solver stats)``; ``stats["success"]`` and ``stats["return_status"]`` say
    whether it converged.

    Raises
    ------
    InvalidParameterError : IPOPT rejects an option of ``extra``
    SolverError : IPOPT could not be set up or raised while solving
    """
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.max_iter": int(max_iter), "ipopt.tol": tol, "ipopt.constr_viol_tol": 1e-10,
            "ipopt.acceptable_tol": 1e-8, "ipopt.mu_strategy": "adaptive"}
    opts.update(extra or {})
    try:
        solver = ca.nlpsol("cdmp_fit", "ipopt", {"x": x, "f": f, "g": g}, opts)
    except RuntimeError as e:
        if extra:
            raise InvalidParameterError(f"IPOPT rejected the options {sorted(extra)}: {e}; "
                                        "check ipopt_options (names like 'ipopt.tol')") from e
        raise SolverError(f"IPOPT could not be set up: {e}", status="setup") from e
    lbg = -np.inf * np.ones(np.shape(ubg)) if lbg is None else lbg
    try:
        r = solver(x0=x0, lbg=lbg, ubg=ubg)
    except RuntimeError as e:
        raise SolverError(f"IPOPT raised: {e}", status="exception") from e
    st = solver.stats()
    return np.asarray(r["x"]).ravel(), st


def position_exprs(w: ca.MX, blocks: dict) -> dict:
    """``{limit name: [MX (3, K) per scenario]}`` from the affine data: ``v = c + G w``."""
    out = {}
    for name, blist in blocks.items():
        out[name] = [ca.DM(c.T) + ca.reshape(ca.mtimes(ca.DM(G.reshape(-1, G.shape[2])), w), 3, c.shape[0])
                     for c, G in blist]
    return out


def norm_constraints(exprs: dict, bounds: dict, norm: str) -> tuple[ca.MX, np.ndarray, np.ndarray]:
    """Constraint vector and its bounds, scaled to 1: ``|y|²/b² <= 1`` (euclidean) or
    ``-1 <= y_i / b <= 1`` (box). Returns ``(g, ubg, lbg)``."""
    g, ub, lb = [], [], []
    for name, lst in exprs.items():
        b = bounds[name]
        for e in lst:
            if norm == "euclidean":
                gi = ca.sum1(e * e).T / (b * b)
                g.append(gi)
                ub.append(np.ones(gi.shape[0]))
                lb.append(-np.inf * np.ones(gi.shape[0]))
            else:
                gi = ca.vec(e) / b
                g.append(gi)
                ub.append(np.ones(gi.shape[0]))
                lb.append(-np.ones(gi.shape[0]))
    return ca.vertcat(*g), np.concatenate(ub), np.concatenate(lb)


def min_peak(w: ca.MX, w_start: np.ndarray, J: ca.MX, exprs_one: list, b_ref: float, peak0: float, norm: str,
             max_iter: int = 300) -> tuple[float, dict]:
    """Smallest peak of one bounded quantity any weights reach (over the same rollouts).

    ``min s + 1e-8 J(w)  s.t.  |y_k|² <= s b_ref²`` (euclidean; box: ``|y_ki| <= s b_ref``),
    from ``w_start`` whose peak is ``peak0``. Returns ``(peak, stats)``; ``stats["weights"]``
    holds the weights that reach it.
    """
    s = ca.MX.sym("s")
    g, ub, lb = [], [], []
    for e in exprs_one:
        if norm == "euclidean":
            g.append(ca.sum1(e * e).T / (b_ref * b_ref) - s)
            ub.append(np.zeros(e.shape[1]))
            lb.append(-np.inf * np.ones(e.shape[1]))
        else:
            g.append(ca.vertcat(ca.vec(e) / b_ref - s, -ca.vec(e) / b_ref - s))
            ub.append(np.zeros(2 * e.numel()))
            lb.append(-np.inf * np.ones(2 * e.numel()))
    x = ca.vertcat(w, s)
    f = s + 1e-8 * J
    s0 = (peak0 / b_ref) ** 2 if norm == "euclidean" else peak0 / b_ref
    xs, st = ipopt(x, f, ca.vertcat(*g), np.concatenate(ub), np.concatenate([w_start, [s0]]),
                   lbg=np.concatenate(lb), max_iter=max_iter, tol=1e-8)
    sv = float(xs[-1])
    st = dict(st, weights=xs[:-1])
    return (math.sqrt(max(sv, 0.0)) if norm == "euclidean" else sv) * b_ref, st
