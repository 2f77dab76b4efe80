"""Infeasible limits: the smallest peak any weights reach, and the time scale that makes a bound feasible.

When the solver of a part reports failure, the smallest achievable peak of each of its limits
is computed (minimise ``s`` subject to ``|y_k| <= s`` over the same rollouts) and
:class:`~cdmp.InfeasibleLimitsError` says it, plus the time scale at which the requested
bound becomes feasible: velocities of a static-goal DMP scale exactly as
``1/tau ∝ 1/time_scale`` (accelerations as ``1/time_scale²``).
"""

from __future__ import annotations

import math
from typing import NoReturn

import casadi as ca
import numpy as np

from ...errors import InfeasibleLimitsError, SolverError
from .ipopt import min_peak, position_exprs
from .problem import Problem
from .scenarios import ORDER, UNITS

__all__ = ["smallest_peak", "infeasible_message", "raise_infeasible"]


def smallest_peak(prob: Problem, part: str, name: str, w_start: np.ndarray) -> tuple[float, dict]:
    """The smallest peak of limit ``name`` any weights of ``part`` (``"position"`` or
    ``"orientation"``) reach over the scenarios; ``stats["weights"]`` reach it."""
    lim, norm = prob.limits, prob.opts.norm
    peak0 = max(p[name] for p in prob.peaks_ls)
    if part == "position":
        w = ca.MX.sym("w", w_start.size)
        ex = position_exprs(w, {name: prob.position.blocks[name]})[name]
        return min_peak(w, w_start, prob.position.objective(w), ex, lim[name], peak0, norm)
    onlp = prob.orientation
    if prob.opts.solver != "ipopt":
        return onlp.scp_min_peak(name, w_start, lim[name])
    b1 = {k: lim[k] for k in onlp.names}
    wb, sc, st, _, _ = onlp.run(w_start, b1, 1e-6, max_iter=300, peak_of=name)
    return (math.sqrt(max(sc, 0.0)) if norm == "euclidean" else sc) * lim[name], dict(st, weights=wb)


def infeasible_message(name: str, requested: float, bound_eff: float, peak: float, scen_ks: list,
                       time_scale: float) -> tuple[str, dict, float]:
    """Message, ``{name: smallest peak}`` and the feasible time scale of an infeasible limit."""
    c = peak / bound_eff
    fac = c ** (1.0 / ORDER[name])
    ts = time_scale * fac
    u = UNITS[name]
    msg = (f"{name} = {requested:g} {u} cannot be met: the smallest peak any weights reach over the "
           f"{'nominal task' if len(scen_ks) == 1 else f'{len(scen_ks)} constraint scenarios'} is "
           f"{peak:.4g} {u} (at time_scale {min(scen_ks):g}"
           f"{'' if len(scen_ks) == 1 else f'..{max(scen_ks):g}'}). "
           f"Raise {name} to at least {peak * (1 + 1e-3) + (requested - bound_eff):.4g} {u}, or slow the "
           f"motion down: velocities scale as 1/time_scale{'²' if ORDER[name] == 2 else ''}, so "
           f"{requested:g} {u} becomes feasible at time_scale >= {ts:.4g}"
           + ("" if len(scen_ks) == 1 else f" (every envelope time scale multiplied by {fac:.4g})") + ".")
    return msg, {name: peak}, ts


def raise_infeasible(prob: Problem, part: str, w_start: np.ndarray, status: str) -> NoReturn:
    """After the solver of ``part`` failed with ``status``: compute the smallest feasible
    peaks of its limits and raise.

    Raises
    ------
    InfeasibleLimitsError : a limit is below its smallest feasible peak (the worst one is
        reported; ``err.limit`` names it, ``err.weights`` (3N,) reach the smallest peak)
    SolverError : the search failed too, or every limit alone is feasible
    """
    names = prob.position.names if part == "position" else prob.orientation_names
    worst = None
    for name in names:
        peak0 = max(p[name] for p in prob.peaks_ls)
        peak, st = smallest_peak(prob, part, name, w_start)
        if not st["success"] or not np.isfinite(peak) or peak > peak0 * (1 + 1e-6):
            # the smallest peak cannot exceed the warm start's: the search failed
            raise SolverError(f"the constrained fit failed (solver status {status!r}) and the search for "
                              f"the smallest feasible {name} failed too (status {st['return_status']!r}); "
                              "try a finer dt or fewer scenarios", status=status)
        bound = prob.bounds[name]
        if peak > bound * (1 + 1e-6):
            msg, small, ts = infeasible_message(name, prob.limits[name], bound, peak, prob.time_scales,
                                                prob.time_scale)
            if worst is None or peak / bound > worst[0]:
                worst = (peak / bound, msg, small, ts, name, st["weights"])
    if worst is not None:
        err = InfeasibleLimitsError(worst[1] + f" (solver status: {status})", smallest_feasible=worst[2],
                                    feasible_time_scale=worst[3])
        err.limit = worst[4]                   # which limit
        err.weights = np.asarray(worst[5])     # weights (3N,) that reach the smallest peak (that part)
        raise err
    raise SolverError(f"the constrained fit failed with solver status {status!r}, although each limit "
                      "alone is feasible; try a coarser dt, fewer scenarios or looser limits", status=status)
