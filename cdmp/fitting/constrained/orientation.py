"""The orientation part of the constrained fit as an NLP with lifted states and screening.

``omega`` is a nonlinear function of the orientation state (``omega = omega(e_o, e_o',
omega_g)``), the state itself is affine in ``w_o``; IPOPT (via ``casadi.nlpsol``),
warm-started from lstsq, solves it on the screened grid samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from ...model.compiled import compile_function
from ...model.layout import Layout
from ...model.primitive import CHUNK, CompositeDMP
from .ipopt import ipopt, min_peak, position_exprs
from .qp import solve_position_qp
from .rollout import AffineRollout
from .scenarios import LIMIT_OUTPUTS
from .structure import ORIENTATION_STATE, complement, rows

__all__ = ["OrientationNLP"]


def _scatter(n: int, pieces) -> ca.SX:
    """The (n,) vector whose entries at the indices ``idx`` are those of ``v``, for each
    ``(idx, v)`` of ``pieces`` (which together cover every index once)."""
    elems = [None] * n
    for idx, v in pieces:
        for j, i in enumerate(range(n)[idx] if isinstance(idx, slice) else idx):
            elems[i] = v[j]
    return ca.vertcat(*elems)


class OrientationNLP:
    """The orientation part as an NLP with lifted states and constraint screening.

    Decision variables: ``w_o`` (3N) and, for the screened samples ``k`` of each scenario,
    the orientation states ``y_k = [e_o; z_o]`` (6), tied to the weights by the exact affine
    rollout ``y_k = y_k(W0) + A_k (w_o - w_o0)`` (linear equality constraints). The bounded
    outputs are the model's symbolic ``output`` function of ``y_k`` (mapped), so the Lagrangian
    Hessian is block-sparse and cheap. Screening: the samples whose bounded quantities exceed
    ``screen`` times the bound at the current weights, plus every sample violating the bound
    after a solve (re-solved, warm-started, until no grid sample violates).

    Parameters
    ----------
    model : CompositeDMP with orientation; ars : the scenarios' :class:`AffineRollout`
    names : the orientation limits that are set (``angular_velocity``, ``angular_acceleration``)
    w_sym : MX (3N,) symbol of ``w_o``; J : MX objective in ``w_sym`` (both may be None when
        only :meth:`values` is used)
    norm : ``"euclidean"`` or ``"box"``
    """

    #: lift the orientation states as variables (block-sparse Hessian; ~3x faster than
    #: substituting the affine map, measured on the pouring task)
    lifted = True
    #: ``(Hq, q, c)``: the objective as a quadratic form (set by the problem; :meth:`scp`)
    quad: tuple | None = None

    def __init__(self, model: CompositeDMP, ars: list[AffineRollout], names: Sequence[str], w_sym: ca.MX | None,
                 J: ca.MX | None, norm: str):
        self.model, self.ars, self.names, self.w, self.J, self.norm = model, ars, list(names), w_sym, J, norm
        st = model.structure
        S, O, L = st.state, st.output, st.params
        self.wo = L["w_o"]                              # w_o in P
        self.p_rest = complement(L, ("w_o",))           # everything else in P
        self.s_o = rows(S, ORIENTATION_STATE)           # the lifted states
        self.s_rest = complement(S, ORIENTATION_STATE)
        self.n = L.length("w_o")
        self.output = model.symbolic.output
        self.O = O
        #: rows of the bounded outputs in the output of :attr:`fo`
        self.bounded = Layout([(nm, O.length(LIMIT_OUTPUTS[nm])) for nm in self.names])
        self.n_o = n_o = sum(S.length(k) for k in ORIENTATION_STATE)     # lifted states per sample
        yo_s = ca.SX.sym("y6", n_o)
        rest_s = ca.SX.sym("s8", S.size - n_o)
        u = ca.SX.sym("u", st.n_goal)
        wv = ca.SX.sym("w", self.n)
        Pr = ca.SX.sym("Pr", L.size - self.n)
        P = _scatter(L.size, [(self.wo, wv), (self.p_rest, Pr)])
        y = self.output(_scatter(S.size, [(self.s_rest, rest_s), (self.s_o, yo_s)]), u, P)
        yo = ca.vertcat(*(y[O[LIMIT_OUTPUTS[nm]]] for nm in self.names))
        self.uses_w = bool(ca.depends_on(yo, wv))
        # bounded orientation outputs from (y6, s8, u, w_o, P without w_o): small Hessian blocks
        self.fo = ca.Function("cdmp_ori_out", [yo_s, rest_s, u, wv, Pr], [yo])
        jac = ca.Function("cdmp_ori_out_jac", [yo_s, rest_s, u, wv, Pr],
                          [yo, ca.densify(ca.jacobian(yo, yo_s)), ca.densify(ca.jacobian(yo, wv))])
        #: the bounded outputs and their Jacobians at :data:`CHUNK` samples per call, compiled
        self.fo_jac = compile_function(jac.map("cdmp_ori_out_jac_map", "serial", CHUNK, [3, 4], []))
        self._memo: dict = {}

    def _P(self, ar: AffineRollout, w) -> np.ndarray:
        P = ar.P.copy()
        P[self.wo] = w
        return P

    def _states(self, ar: AffineRollout, w) -> np.ndarray:
        """(n_state, K) grid states of ``ar`` at orientation weights ``w``."""
        S = ar.S0.copy()
        S[self.s_o] += (ar.Ao @ (w - ar.w0[ar.weights["w_o"]])).T
        return S

    def _outputs(self, ar: AffineRollout, w: np.ndarray, jac: bool):
        """The bounded outputs (K, nb) at the grid samples of ``ar`` at ``w``, and (``jac``)
        their Jacobians (K, nb, 6) and (K, nb, 3N) in the lifted states and ``w``.

        The compiled function returns the Jacobians with the outputs, so both are kept for the
        last ``w`` of each scenario (sequential convex programming asks for the values at a new
        ``w``, then linearises at it)."""
        w = np.asarray(w, float)
        key = w.tobytes()
        memo = self._memo.get(id(ar))
        if memo is not None and memo[0] == key and memo[1] is ar:
            return memo[2]
        out = self._evaluate(ar, w)
        self._memo[id(ar)] = (key, ar, out)
        return out

    def _evaluate(self, ar: AffineRollout, w: np.ndarray):
        S = self._states(ar, w)
        K, nb, n, CH = ar.K, self.bounded.size, self.n, CHUNK
        y, Jy, Jw = np.empty((K, nb)), np.empty((K, nb, self.n_o)), np.empty((K, nb, n))
        Pr = np.ascontiguousarray(ar.P[self.p_rest])
        for a in range(0, K, CH):
            m = min(CH, K - a)
            cols = np.minimum(np.arange(a, a + CH), K - 1)          # the last chunk padded
            yo, jy, jw = self.fo_jac(*(np.asfortranarray(A[:, cols]) for A in (S[self.s_o], S[self.s_rest], ar.U)),
                                     w, Pr)
            y[a:a + m] = np.asarray(yo).T[:m]
            Jy[a:a + m] = np.asarray(jy).reshape(nb, CH, self.n_o).transpose(1, 0, 2)[:m]
            Jw[a:a + m] = np.asarray(jw).reshape(nb, CH, n).transpose(1, 0, 2)[:m]
        return y, Jy, Jw

    def values(self, w: np.ndarray) -> list[dict]:
        """Per scenario: {limit name: (K,) norms (or per-axis max abs)} at weights ``w`` (3N,)."""
        out = []
        for ar in self.ars:
            y, _, _ = self._outputs(ar, w, False)
            d = {}
            for nm in self.names:
                v = y[:, slice(*self.bounded.span(nm))]
                d[nm] = np.linalg.norm(v, axis=1) if self.norm == "euclidean" else np.abs(v).max(axis=1)
            out.append(d)
        return out

    def linearised(self, w: np.ndarray) -> dict:
        """The bounded outputs linearised at ``w``: ``{limit name: [(c (K, 3), G (K, 3, 3N))
        per scenario]}`` with ``y ~ c + G w`` (exact at ``w``), the form the cutting-plane QP of
        the position part takes (:func:`~cdmp.fitting.constrained.qp.solve_position_qp`)."""
        out = {nm: [] for nm in self.names}
        for ar in self.ars:
            y, Jy, Jw = self._outputs(ar, w, True)
            G = Jy @ ar.Ao
            if self.uses_w:
                G += Jw
            c = y - G @ w
            for nm in self.names:
                r = slice(*self.bounded.span(nm))
                out[nm].append((np.ascontiguousarray(c[:, r]), np.ascontiguousarray(G[:, r])))
        return out

    def peak_ratio(self, w: np.ndarray, bounds: dict) -> float:
        """The largest grid value over its bound, of every limit and scenario, at ``w``."""
        return max(float(v[nm].max()) / bounds[nm] for v in self.values(w) for nm in self.names)

    def scp(self, w_start: np.ndarray, bounds: dict, tol: float, max_iter: int = 25) -> tuple[np.ndarray, dict]:
        """Sequential convex programming on every grid sample: linearise the bounded outputs
        at ``w`` (:meth:`linearised`), solve the convex cutting-plane QP of the quadratic
        objective :attr:`quad` with them (:func:`~cdmp.fitting.constrained.qp.solve_position_qp`),
        repeat from its solution until no sample exceeds its bound by more than ``tol``
        relative and the objective changed by less than 1e-9 relative (or the step by less than
        1e-7: near degenerate optima the cut QP's solution wanders along flat directions).

        Returns ``(w, info)`` (``info["success"]``: converged). Raises
        :class:`~cdmp.fitting.constrained.qp.QPInfeasible` when a linearised QP is infeasible.
        """
        H, q, c = self.quad
        J = lambda v: float(v @ H @ v + 2 * q @ v + c)
        w = np.asarray(w_start, float).copy()
        qp_rounds = 0
        ratio, j_old = self.peak_ratio(w, bounds), J(w)
        for it in range(max_iter):
            w_new, inf = solve_position_qp(H, q, self.linearised(w), bounds, w, self.norm, tol)
            qp_rounds += int(inf["rounds"])
            step = float(np.linalg.norm(w_new - w)) / max(float(np.linalg.norm(w_new)), 1e-300)
            w, j_new = w_new, J(w_new)
            ratio = self.peak_ratio(w, bounds)
            flat = abs(j_new - j_old) <= 1e-9 * max(abs(j_new), 1e-12)
            j_old = j_new
            if ratio <= 1 + tol and (step < 1e-7 or flat):
                return w, {"success": True, "status": "Solve_Succeeded", "iterations": it + 1, "qp_rounds": qp_rounds,
                           "peak_ratio": ratio}
        return w, {"success": False, "status": "not_converged", "iterations": max_iter, "qp_rounds": qp_rounds,
                   "peak_ratio": ratio}

    def scp_min_peak(self, name: str, w_start: np.ndarray, b_ref: float, max_iter: int = 8
                     ) -> tuple[float, dict]:
        """The smallest grid peak of limit ``name`` found by sequential convex programming:
        minimise the peak of the outputs linearised at ``w`` (:func:`~cdmp.fitting.constrained.ipopt.min_peak`,
        convex), re-linearise at the result, keep the weights whose true peak is smallest; stop
        when it improves by less than 1e-4 relative. Returns ``(peak, stats)`` with
        ``stats["weights"]`` and ``stats["success"]``."""
        def true_peak(w):
            return max(float(v[name].max()) for v in self.values(w))
        w = np.asarray(w_start, float).copy()
        pk = true_peak(w)
        best_pk, best_w = pk, w.copy()
        status = "Solve_Succeeded"
        for _ in range(max_iter):
            ex = position_exprs(self.w, {name: self.linearised(w)[name]})[name]
            _, st = min_peak(self.w, w, self.J, ex, b_ref, pk, self.norm)
            if not st["success"]:
                status = st["return_status"]
                break
            w = np.asarray(st["weights"], float)
            pk = true_peak(w)
            if pk >= best_pk * (1 - 1e-4):     # no longer improving
                if pk < best_pk:
                    best_pk, best_w = pk, w.copy()
                break
            best_pk, best_w = pk, w.copy()
        return best_pk, {"success": True, "return_status": status, "weights": best_w}

    def screen(self, w: np.ndarray, bounds: dict, frac: float) -> tuple[list, list]:
        """Per scenario the samples where a bounded quantity exceeds ``frac`` times its bound,
        and :meth:`values` at ``w``."""
        vals = self.values(w)
        return [np.nonzero(np.any([v[nm] > frac * bounds[nm] for nm in self.names], axis=0))[0]
                for v in vals], vals

    def _lifted(self, ar, idx, w_start, xs, x0, geq):
        """The orientation states at the samples ``idx`` (6, m): lifted variables tied to ``w``
        by the affine rollout (appended to ``xs``, ``x0``, ``geq``), or the affine map itself."""
        m = idx.size
        w0_o = ar.w0[ar.weights["w_o"]]
        A = ar.Ao[idx].reshape(m * self.n_o, self.n)
        c = (ar.S0[self.s_o][:, idx] - (ar.Ao[idx] @ w0_o).T).T.ravel()      # rows j*n_o + r
        if not self.lifted:
            return ca.reshape(ca.DM(c) + ca.mtimes(ca.DM(A), self.w), self.n_o, m)
        Ys = ca.MX.sym("y", self.n_o, m)
        geq.append(ca.vec(Ys) - ca.DM(c) - ca.mtimes(ca.DM(A), self.w))
        xs.append(ca.vec(Ys))
        x0.append(self._states(ar, w_start)[self.s_o][:, idx].T.ravel())
        return Ys

    def _bounds_of(self, Y, m, bounds, peak_of, s, gin, ub, lb):
        """Constraints ``|y|²/b² <= 1`` (or ``<= s`` for the peak search; box: per axis)."""
        for nm in self.names:
            if peak_of and nm != peak_of:
                continue
            e = Y[self.bounded[nm], :] / bounds[nm]
            sv = s if peak_of else 1.0
            if self.norm == "euclidean":
                gin.append(ca.sum1(e * e).T - sv)
                ub.append(np.zeros(m))
                lb.append(-np.inf * np.ones(m))
            else:
                gin.append(ca.vertcat(ca.vec(e) - sv, -ca.vec(e) - sv))
                ub.append(np.zeros(2 * e.numel()))
                lb.append(-np.inf * np.ones(2 * e.numel()))

    def solve(self, w_start: np.ndarray, bounds: dict, sel: list, peak_of: str | None = None, max_iter: int = 500,
              extra: dict | None = None) -> tuple[np.ndarray, float | None, dict]:
        """IPOPT on the screened samples ``sel`` (per scenario). ``peak_of``: minimise the peak
        of that limit instead (extra variable ``s``, constraints ``|y|² <= s bound²``).
        Returns ``(w, s, stats)`` (``s``: squared ratio for the euclidean norm, else None)."""
        xs, x0, geq, gin, ub, lb = [self.w], [w_start], [], [], [], []
        s = ca.MX.sym("s") if peak_of else None
        for ar, idx in zip(self.ars, sel):
            m = idx.size
            if m == 0:
                continue
            Ys = self._lifted(ar, idx, w_start, xs, x0, geq)
            Pr = ar.P[self.p_rest]
            Y = self.fo.map(m)(Ys, ca.DM(ar.S0[self.s_rest][:, idx]), ca.DM(ar.U[:, idx]),
                               self.w if self.uses_w else ca.DM(w_start), ca.DM(Pr))
            self._bounds_of(Y, m, bounds, peak_of, s, gin, ub, lb)
        f = self.J
        if peak_of:
            s0 = max(float(v[peak_of].max()) for v in self.values(w_start)) / bounds[peak_of]
            xs.append(s)
            x0.append([s0 * s0 if self.norm == "euclidean" else s0])
            f = s + 1e-8 * self.J
        ne = sum(int(g.shape[0]) for g in geq)
        xsol, st = ipopt(ca.vertcat(*xs), f, ca.vertcat(*geq, *gin), np.concatenate([np.zeros(ne)] + ub),
                         np.concatenate([np.ravel(v) for v in x0]), lbg=np.concatenate([np.zeros(ne)] + lb),
                         max_iter=max_iter, extra=extra)
        return xsol[:self.n], (float(xsol[-1]) if peak_of else None), st

    def run(self, w_start: np.ndarray, bounds: dict, tol: float, max_iter: int = 500, extra: dict | None = None,
            screen: float = 0.9, max_rounds: int = 8, peak_of: str | None = None
            ) -> tuple[np.ndarray, float | None, dict, int, int]:
        """Screened solve, re-solved with every violating sample until none violates.

        Returns ``(w, s, stats, IPOPT iterations, rounds)`` (``s`` as :meth:`solve`).
        """
        sel, _ = self.screen(w_start, bounds, screen)
        w = w_start
        iters = 0
        for rnd in range(max_rounds):
            w_new, s, st = self.solve(w, bounds, sel, peak_of=peak_of, max_iter=max_iter, extra=extra)
            iters += int(st["iter_count"])
            if not st["success"]:
                return w_new, s, st, iters, rnd + 1
            w = w_new
            sr = (math.sqrt(max(s, 0.0)) if self.norm == "euclidean" else s) if peak_of else 1.0
            sel, add = self._grow(sel, self.values(w), {nm: bounds[nm] * sr for nm in self.names}, tol, peak_of)
            if not add:
                return w, s, st, iters, rnd + 1
        return w, s, {**st, "success": False, "return_status": "screening_not_converged"}, iters, max_rounds

    def _grow(self, sel, vals, lim, tol, peak_of):
        """The screened samples plus every violating and nearly active one; and whether a
        violating sample was not screened yet."""
        names = [nm for nm in self.names if not peak_of or nm == peak_of]
        add = False
        new_sel = []
        for idx, v in zip(sel, vals):
            viol = np.nonzero(np.any([v[nm] > lim[nm] * (1 + tol) for nm in names], axis=0))[0]
            near = np.nonzero(np.any([v[nm] > lim[nm] * (1 - 0.05) for nm in names], axis=0))[0]
            if viol.size and not np.isin(viol, idx).all():
                add = True
            new_sel.append(np.union1d(idx, np.union1d(viol, near)).astype(int))
        return new_sel, add
