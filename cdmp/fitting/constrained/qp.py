"""The position part as a convex QP: exact norm bounds by cutting planes, OSQP and active sets.

The bounded position quantities are affine in ``w_p`` (``v_k = c_k + G_k w_p``). Euclidean
bounds ``|v_k| <= b`` are imposed by outer-approximation cuts ``d^T v_k <= b`` (Kelley's
cutting planes) with ``d`` the current direction of ``v_k``, added at the local maxima in time
of ``|v_k|`` near or above the bound. The first cut QP is solved by OSQP in whitened
variables and made exact by active-set steps on the KKT system of OSQP's active cuts; the cut
QPs of later rounds are solved exactly as least-distance programs (Lawson & Hanson: one
NNLS), with OSQP again when that fails numerically. The loop ends when no sample violates its
bound by more than ``tol`` relative: the optimum of the norm-constrained problem, not of a
polyhedral approximation. Per-axis (``box``) bounds are the same with axis cuts.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import solve_triangular
from scipy.optimize import nnls

from ...errors import SolverError
from .rollout import AffineRollout
from .scenarios import LIMIT_OUTPUTS

__all__ = ["CUT_NEAR", "PositionQP", "QPInfeasible", "position_blocks", "osqp_solve", "local_maxima",
           "kkt_polish", "ldp_solve", "solve_position_qp"]

#: Cuts are added at the local maxima (in time) of a bounded quantity above ``(1 - CUT_NEAR)``
#: times its bound (violating or nearly active samples).
CUT_NEAR = 1e-3


class QPInfeasible(SolverError):
    """OSQP reports the cut QP primal infeasible (``status``): no weights meet the bounds."""


@dataclass
class PositionQP:
    """The position problem ``min w^T H w + 2 q^T w + c`` s.t. the bounds on ``blocks``.

    ``blocks``: {limit name: [(c (K, 3), G (K, 3, 3N)) per scenario]}, ``v = c + G w``
    (:func:`position_blocks`); ``names``: the position limits that are set.
    """

    H: np.ndarray
    q: np.ndarray
    c: float
    blocks: dict
    names: list

    def objective(self, w: ca.MX) -> ca.MX:
        """The objective as a CasADi expression of ``w``."""
        return ca.bilin(ca.DM(self.H), w, w) + 2 * ca.dot(ca.DM(self.q), w) + self.c


def position_blocks(ars: list[AffineRollout], name: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(c (K, 3), G (K, 3, 3N))`` per scenario with ``y = c + G w_p`` the quantity ``name`` bounds."""
    key = LIMIT_OUTPUTS[name]
    out = []
    for ar in ars:
        G = ar.Gp[:, ar.gp[key]]
        c = ar.Y0[ar.structure.output[key]].T - G @ ar.w0[ar.weights["w_p"]]
        out.append((c, np.ascontiguousarray(G)))
    return out


def osqp_solve(Hq: np.ndarray, q: np.ndarray, rows: list, ubs: list, w_start: np.ndarray,
               eps: float) -> tuple[np.ndarray | None, object]:
    """OSQP on ``min w^T Hq w + 2 q^T w, rows w <= ubs`` in whitened variables ``z = L^T w``
    (``Hq = L L^T``), where the objective is isotropic and OSQP converges fast and accurately.

    Returns ``(w or None, OSQP result)``; raises :class:`~cdmp.SolverError` when OSQP rejects
    the problem.
    """
    n = Hq.shape[0]
    sc = 1.0 / max(float(np.max(np.diag(Hq))), 1e-300)     # objective scaling (same minimiser)
    L = _cholesky(sc * Hq)
    Linv_T = np.linalg.solve(L.T, np.eye(n))                # w = Linv_T z
    Pm = sp.csc_matrix(2.0 * sp.eye(n))
    qq = 2.0 * sc * (Linv_T.T @ q)
    if rows:
        Am = sp.csc_matrix(np.vstack(rows) @ Linv_T)
        u = np.asarray(ubs, float)
    else:
        Am = sp.csc_matrix((0, n))
        u = np.zeros(0)
    l = np.full(u.shape, -np.inf)
    solver = osqp.OSQP()
    try:
        solver.setup(Pm, qq, Am, l, u, verbose=False, eps_abs=eps, eps_rel=eps, max_iter=4000,
                     polishing=True, polish_refine_iter=10, warm_starting=True, adaptive_rho=True)
        solver.warm_start(x=L.T @ w_start)
        res = solver.solve(raise_error=False)
    except (ValueError, RuntimeError) as e:
        raise SolverError(f"OSQP failed on the position QP: {e}; try solver='ipopt'", status="exception") from e
    w = None if res.x is None else Linv_T @ np.asarray(res.x, float)
    return w, res


def _cholesky(H):
    try:
        return np.linalg.cholesky(H)
    except np.linalg.LinAlgError as e:
        raise SolverError("the position objective is not positive definite (too few distinct samples "
                          "for the basis?); use ridge > 0", status="not_positive_definite") from e


def local_maxima(y: np.ndarray, above: float) -> np.ndarray:
    """Indices of the local maxima of ``y`` (K,) that exceed ``above`` (plateaus: every sample)."""
    yp = np.concatenate([[-np.inf], y, [-np.inf]])
    m = (y >= yp[:-2]) & (y >= yp[2:]) & (y > above)
    return np.nonzero(m)[0]


def kkt_polish(Hq: np.ndarray, q: np.ndarray, A: np.ndarray, u: np.ndarray, w: np.ndarray,
               y: np.ndarray | None, max_iter: int = 50,
               act0: list[int] | None = None) -> tuple[np.ndarray, bool, list[int]]:
    """Exact minimiser on the active cuts (primal active-set steps from OSQP's active set).

    ``min w^T Hq w + 2 q^T w  s.t.  A w <= u``. Accepted only when it is a KKT point of the cut
    QP (multipliers >= 0, all cuts satisfied); otherwise OSQP's ``w`` is kept.
    ``act0``: initial active set (default: from OSQP's slacks and multipliers ``y``).
    Returns ``(w, accepted, active set)``.
    """
    n = w.size
    rs = np.maximum(np.linalg.norm(A, axis=1), 1e-300)
    if act0 is not None:
        act = set(act0)
    else:
        slack = (u - A @ w) / rs
        act = set(np.nonzero(slack <= 1e-6 * max(1e-300, float(np.abs(slack).max())))[0].tolist())
        if y is not None:
            act |= set(np.nonzero(y > 1e-7 * max(1e-300, float(np.abs(y).max())))[0].tolist())
    for _ in range(max_iter):
        idx = np.array(sorted(act), dtype=int)
        m = idx.size
        KKT = np.zeros((n + m, n + m))
        KKT[:n, :n] = 2.0 * Hq
        KKT[:n, n:] = A[idx].T
        KKT[n:, :n] = A[idx]
        try:
            sol = np.linalg.solve(KKT, np.concatenate([-2.0 * q, u[idx]]))
        except np.linalg.LinAlgError:
            return w, False, []
        wk, lam = sol[:n], sol[n:]
        viol = (A @ wk - u) / rs
        if m and lam.min() < 0:
            act.discard(int(idx[np.argmin(lam)]))
            continue
        if viol.max() > 1e-12 * max(1.0, float(np.abs(u / rs).max())):
            act.add(int(np.argmax(viol)))
            continue
        return wk, True, [int(i) for i in idx]
    return w, False, []


def ldp_solve(L: np.ndarray, Hq: np.ndarray, q: np.ndarray, A: np.ndarray,
              u: np.ndarray) -> tuple[np.ndarray | None, bool]:
    """Exact solution of ``min w^T Hq w + 2 q^T w  s.t.  A w <= u`` (Lawson & Hanson's LDP).

    With ``Hq / c = L L^T`` (c = max diag), ``z = L^T w``, ``z0 = -L^-1 q / c`` the problem is
    ``min |z - z0|^2  s.t.  (A L^-T) z <= u``, i.e. the least-distance program
    ``min |x|^2  s.t.  G x >= h`` with ``x = z - z0``, ``G = -A L^-T``, ``h = A L^-T z0 - u``,
    solved by one NNLS: ``min |E mu - f|, mu >= 0``, ``E = [G^T; h^T]``, ``f = e_{n+1}``;
    ``x = -r[:n] / r[n]`` with ``r = E mu - f`` (``r = 0``: infeasible). Returns ``(w, ok)``.
    """
    n = L.shape[0]
    c = max(float(np.max(np.diag(Hq))), 1e-300)
    z0 = -solve_triangular(L, q / c, lower=True)
    B = solve_triangular(L, A.T, lower=True).T              # A L^-T
    rs = np.maximum(np.linalg.norm(B, axis=1), 1e-300)
    G = -B / rs[:, None]
    h = (B @ z0 - u) / rs
    E = np.vstack([G.T, h[None, :]])
    f = np.zeros(n + 1)
    f[-1] = 1.0
    try:
        mu, _ = nnls(E, f, maxiter=50 * (n + A.shape[0]))
    except RuntimeError:                                    # NNLS iteration limit: not solved here
        return None, False
    r = E @ mu - f
    if abs(r[-1]) < 1e-12:
        return None, False                                  # infeasible (or degenerate)
    x = -r[:n] / r[-1]
    w = solve_triangular(L.T, x + z0, lower=False)
    viol = (A @ w - u) / np.maximum(np.linalg.norm(A, axis=1), 1e-300)
    ok = bool(np.isfinite(w).all() and viol.max() <= 1e-10 * max(1.0, float(np.abs(w).max())))
    return w, ok


class CutSet:
    """The cuts collected so far: rows ``a`` and bounds ``u`` of ``a w <= u``, scaled by the
    limit's bound, and which samples (and directions) already have one."""

    def __init__(self):
        self.rows, self.ubs, self.seen = [], [], {}

    def add(self, blocks: dict, bounds: dict, w: np.ndarray, norm: str, tol: float) -> tuple[float, int]:
        """Cuts at the weights ``w``; returns (worst relative violation, number of new cuts)."""
        worst, n_new = 0.0, 0
        for name, blist in blocks.items():
            bnd = bounds[name]
            for si, (c, G) in enumerate(blist):
                v = c + G @ w                                   # (K, 3)
                add = self._euclidean if norm == "euclidean" else self._box
                wst, k = add((name, si), c, G, v, bnd, tol)
                worst, n_new = max(worst, wst), n_new + k
        return worst, n_new

    def _cut(self, a, ub):
        self.rows.append(a)
        self.ubs.append(ub)

    def _euclidean(self, key0, c, G, v, bnd, tol):
        spd = np.linalg.norm(v, axis=1)
        n_new = 0
        for k in local_maxima(spd, bnd * (1.0 - CUT_NEAR)):
            key = (*key0, int(k))
            if key in self.seen and spd[k] <= bnd * (1 + tol):
                continue                                        # cut there already, and it holds
            d = v[k] / spd[k]
            self.seen.setdefault(key, []).append(d)
            self._cut(d @ G[k] / bnd, (bnd - d @ c[k]) / bnd)
            n_new += 1
        return float(spd.max() / bnd - 1.0), n_new

    def _box(self, key0, c, G, v, bnd, tol):
        n_new = 0
        hits = [(k, j) for j in range(3) for k in local_maxima(np.abs(v[:, j]), bnd * (1.0 - CUT_NEAR))]
        for k, j in hits:
            sgn = 1.0 if v[k, j] > 0 else -1.0
            key = (*key0, int(k), int(j), sgn)
            if key in self.seen:
                continue
            self.seen[key] = True
            self._cut(sgn * G[k, j] / bnd, (bnd - sgn * c[k, j]) / bnd)
            n_new += 1
        return float(np.abs(v).max() / bnd - 1.0), n_new


def solve_position_qp(Hq: np.ndarray, q: np.ndarray, blocks: dict, bounds: dict, w0: np.ndarray, norm: str,
                      tol: float, max_rounds: int = 30, eps: float = 1e-6) -> tuple[np.ndarray, dict]:
    """Cutting-plane QP: exact Euclidean (or per-axis) bounds on the affine rollouts.

    Parameters
    ----------
    Hq, q : objective ``w^T Hq w + 2 q^T w``; blocks : :func:`position_blocks` per limit name
    bounds : {limit name: imposed bound}; w0 : (3N,) warm start; norm : "euclidean" or "box"
    tol : relative violation accepted at the grid samples

    Returns
    -------
    ``(w, info)``: info holds status, OSQP iterations, rounds, cuts, OSQP solves, exact
    updates, polish status and ``exact`` (the result is the exact optimum on its cuts).

    Raises
    ------
    QPInfeasible : OSQP finds the cut QP infeasible
    SolverError : OSQP fails, the cuts stall, or no convergence in ``max_rounds`` (``status``)
    """
    cuts = CutSet()
    w = np.array(w0, float)
    stats = {"status": "solved", "iterations": 0, "osqp_solves": 0, "exact_updates": 0, "polish": None,
             "exact": False}
    Lw = _cholesky(Hq / max(float(np.max(np.diag(Hq))), 1e-300))
    for rnd in range(max_rounds):
        worst, n_new = cuts.add(blocks, bounds, w, norm, tol)
        if worst <= tol and (rnd > 0 or not cuts.rows):
            if not cuts.rows:        # no bound active: the unconstrained optimum (exact)
                stats.update(status="no active bound", exact=True)
            return w, _info(stats, rnd, cuts)
        if n_new == 0 and worst > tol:
            raise SolverError(f"cutting-plane QP stalled with a relative violation of {worst:.3g}; "
                              "try solver='ipopt'", status="stalled")
        w = _cut_round(Hq, q, Lw, cuts, w, rnd, eps, stats)
    if worst <= 1e-5:       # Kelley's slow tail near degenerate optima: the dense verification decides
        return w, _info(dict(stats, status=f"cut tolerance {worst:.2g}"), max_rounds, cuts)
    raise SolverError(f"cutting-plane QP did not converge in {max_rounds} rounds "
                      f"(relative violation {worst:.3g}); try solver='ipopt'", status="max_rounds")


def _info(stats, rounds, cuts):
    return {"status": stats["status"], "iterations": stats["iterations"], "rounds": rounds, "cuts": len(cuts.rows),
            "osqp_solves": stats["osqp_solves"], "exact_updates": stats["exact_updates"],
            "polish": stats["polish"], "exact": stats["exact"]}


def _cut_round(Hq, q, Lw, cuts, w, rnd, eps, stats):
    """The cut QP of one round: exact by least distance after the first round, else OSQP + KKT."""
    A, u = np.vstack(cuts.rows), np.asarray(cuts.ubs)
    if rnd > 0:
        # later rounds: the cut QP exactly, as a least-distance problem by Lawson-Hanson NNLS
        # (a finite active-set method); OSQP again only if that fails numerically
        w_try, ok = ldp_solve(Lw, Hq, q, A, u)
        if ok:
            stats["exact_updates"] += 1
            stats["exact"] = True
            return w_try
    w_new, res = osqp_solve(Hq, q, cuts.rows, cuts.ubs, w, eps=eps)
    status = res.info.status
    stats["osqp_solves"] += 1
    stats["status"] = status
    stats["iterations"] += int(res.info.iter)
    stats["polish"] = int(res.info.status_polish)
    if "infeasible" in status.lower():
        raise QPInfeasible(f"the position QP is infeasible (OSQP: {status})", status=status)
    if (status not in ("solved", "solved inaccurate", "maximum iterations reached")
            or w_new is None or not np.isfinite(w_new).all()):
        raise SolverError(f"OSQP failed on the position QP: status {status!r}; try solver='ipopt'", status=status)
    w, exact, _ = kkt_polish(Hq, q, A, u, w_new, None if res.y is None else np.asarray(res.y, float))
    if not exact:
        w_try, ok = ldp_solve(Lw, Hq, q, A, u)
        if ok:
            w, exact = w_try, True
    stats["exact"] = exact
    return w
