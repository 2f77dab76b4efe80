"""Small dense QPs for the obstacle stage (:mod:`cdmp.online.obstacle_filter`): :class:`QPBackend`,
DAQP's C interface called directly, or any ``qpsolvers`` backend."""

from __future__ import annotations

import ctypes

import numpy as np

from ..errors import InvalidParameterError, SolverError

__all__ = ["QPBackend", "DAQP_PRIMAL_TOL"]

_BIG = 1e30
#: DAQP's primal feasibility tolerance (its default 1e-6 lets constraints be violated by that much)
DAQP_PRIMAL_TOL = 1e-12


class QPBackend:
    """``min 1/2 x' diag(P) x + q' x  s.t.  A x <= b`` for small dense problems.

    After a DAQP solve, :attr:`lam` holds the multipliers of the rows (None with other backends).

    ``"daqp"`` calls DAQP's C interface directly (the default: 5 µs against 14 µs through
    ``qpsolvers.solve_qp`` for the planner's problems, docs/obstacles.md); any other name is a
    ``qpsolvers`` backend (``"proxqp"``, ``"osqp"``, ...), imported on first use.
    """

    def __init__(self, name: str = "daqp") -> None:
        self.name = str(name)
        self.lam = None          # the multipliers of the last solve (DAQP only)
        if self.name == "daqp":
            try:
                import daqp
            except ImportError as e:  # pragma: no cover - a declared dependency
                raise InvalidParameterError("qp_solver='daqp' needs the daqp package: pip install daqp") from e
            self._daqp = daqp
            self._lo, self._sense = np.zeros(0), np.zeros(0, dtype=ctypes.c_int)
            self._pkey, self._H = None, None
        else:
            import qpsolvers
            if self.name not in qpsolvers.available_solvers:
                raise InvalidParameterError(f"qp_solver {self.name!r} is not installed; available: "
                                            f"{', '.join(qpsolvers.available_solvers)}")
            self._qps = qpsolvers

    def solve(self, P: np.ndarray, q: np.ndarray, A: np.ndarray, b: np.ndarray,
              x0: np.ndarray | None = None) -> np.ndarray | None:
        """The minimiser, or None when the solver reports no solution (infeasible, failure)."""
        if self.name == "daqp":
            m = b.shape[0]
            if m > self._lo.shape[0]:
                self._lo, self._sense = np.full(2 * m, -_BIG), np.zeros(2 * m, dtype=ctypes.c_int)
            key = P.tobytes()
            if key != self._pkey:
                self._pkey, self._H = key, np.diag(P)
            x, _, flag, info = self._daqp.solve(self._H, q, A, b, self._lo[:m], self._sense[:m], primal_start=x0,
                                                primal_tol=DAQP_PRIMAL_TOL)
            self.lam = info["lam"]
            return x if flag > 0 else None
        kw = {}
        if self.name in ("proxqp", "osqp"):
            kw = {"eps_abs": 1e-14 if self.name == "proxqp" else 1e-10, "eps_rel": 0.0}
        if self.name == "proxqp":
            kw["max_iter"] = 10000
        if self.name == "osqp":
            kw.update(max_iter=100000, polish=True)
        try:
            x = self._qps.solve_qp(np.diag(P), q, A, b, solver=self.name, initvals=x0, **kw)
        except Exception as e:  # noqa: BLE001 - any backend failure is a SolverError
            raise SolverError(f"qpsolvers backend {self.name!r} failed: {e}") from e
        return None if x is None else np.asarray(x, float)
