""":func:`fit_constrained`: validate, build the problem, solve both parts, verify densely, report."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ...demonstration import Demonstration
from ...errors import SolverError
from ...limits import Envelope, Limits
from ...model.primitive import CompositeDMP
from ...progress import say
from ..targets import reproduction_rmse, rmse
from .infeasible import raise_infeasible
from .ipopt import ipopt, norm_constraints, position_exprs
from .probe import probe_envelope
from .problem import Problem, build_problem, check_options
from .qp import QPInfeasible, solve_position_qp
from .scenarios import describe
from .verify import VERIFY_RTOL, dense_peaks, with_weights

__all__ = ["fit_constrained"]


def fit_constrained(model: CompositeDMP, demo: Demonstration, limits: Limits | dict | None = None,
                    time_scale: float = 1.0, envelope: Envelope | None = None, *, dt: float = 0.01,
                    horizon: float = 1.5, trajectory_weight: float = 0.0, ridge: float | None = None,
                    norm: str = "euclidean", solver: str = "auto", verify_dt: float | None = None,
                    tol: float = 1e-9, max_refinements: int = 4, max_iter: int = 500,
                    ipopt_options: dict | None = None, margins: dict | None = None, verify_samples: int = 32,
                    verify_evals: int = 120, seed: int = 0, exchange_rounds: int = 10,
                    check_dt: float | None = None, **unknown: object) -> CompositeDMP:
    """Constrained weights for a model fitted by lstsq (``cdmp.fit(..., method="nlp")``).

    Parameters
    ----------
    model : CompositeDMP with lstsq weights (the warm start)
    demo : the Demonstration it was fitted to
    limits : cdmp.Limits (or dict), at least one bound set; angular bounds need orientation
    time_scale : kappa of the nominal task (0.5: twice as fast)
    envelope : cdmp.Envelope or None; its vertices and samples are constraint scenarios
    dt : s, constraint grid and integration step of the constrained rollouts (<= 0.05 s)
    horizon : constrained time per scenario, in units of that scenario's tau (>= 1)
    trajectory_weight : mu >= 0, weight of the trajectory error (relative units, see
        :mod:`~cdmp.fitting.constrained.objective`)
    ridge : relative ridge (default the model's ``params.ridge``, i.e. lstsq's)
    norm : ``"euclidean"`` (``|v| <= v_max``) or ``"box"`` (``|v_i| <= v_max`` per axis)
    solver : ``"auto"`` (QP for the affine position part, IPOPT for orientation) or ``"ipopt"``
    verify_dt : s, spacing of the dense verification rollouts (default ``dt / 10``)
    tol : relative constraint tolerance of the cutting-plane QP
    max_refinements : re-solves with a tightened bound when the dense verification fails
    max_iter : IPOPT iteration limit
    ipopt_options : dict of extra IPOPT options (e.g. ``{"ipopt.tol": 1e-12}``)
    margins : {limit name: margin} in the limit's unit, replacing the estimated grid-to-
        continuous margin of those limits (default: estimated,
        :func:`~cdmp.fitting.constrained.verify.grid_margins`). A margin that is too small is
        caught by the dense verification, which tightens the bound and re-solves, or raises:
        weights that violate a limit are never returned.
    verify_samples, verify_evals : with an envelope, the seeded points of the whole envelope
        the result is checked on, and the rollouts of the compass search per limit from the worst
        of them (:func:`~cdmp.fitting.constrained.probe.probe_envelope`); ``verify_samples=0``
        switches the check off (only the vertices, samples and derived scenarios are constrained)
    seed : seed of that check
    exchange_rounds : how often a task the check finds over a limit joins the constraint
        scenarios and the problem is solved again; then :class:`~cdmp.SolverError` names it
    check_dt : s, spacing of the check's rollouts that rank its points (default ``2 dt``, an
        integer multiple of ``dt``); its rechecks at ``verify_dt`` decide

    Returns
    -------
    CompositeDMP with constrained weights; ``fit_info`` records solver status, iterations,
    seconds, peaks (nominal, envelope; lstsq and nlp), margins and the RMSE growth.

    Raises
    ------
    InvalidParameterError : bad options or limits
    InfeasibleLimitsError : no weights meet a limit (message: the smallest feasible bound and
        the time scale at which the requested one becomes feasible)
    SolverError : the solver failed, or a bound still fails the dense verification
    """
    t_start = time.perf_counter()
    lim, time_scale, opts = check_options(
        model, demo, limits, time_scale, envelope, unknown, dt=dt, horizon=horizon, trajectory_weight=trajectory_weight,
        ridge=ridge, norm=norm, solver=solver, verify_dt=verify_dt, tol=tol, max_refinements=max_refinements,
        max_iter=max_iter, ipopt_options=ipopt_options, margins=margins, verify_samples=verify_samples,
        verify_evals=verify_evals, seed=seed, exchange_rounds=exchange_rounds, check_dt=check_dt)
    say("nlp fit: building the constraint tasks (vertices, samples; their affine rollouts)")
    prob = build_problem(model, demo, lim, time_scale, envelope, opts)
    say(f"nlp fit: {len(prob.scenarios)} constraint task(s) built in {time.perf_counter() - t_start:.2f} s")
    new, peaks, refinements, info_solver, t_solve, probes = _solve_exchanged(prob)
    new.fit_info = _report(prob, new, peaks, refinements, info_solver, t_solve, t_start)
    new.fit_info["envelope_check"] = probes
    return new


def _solve_exchanged(prob: Problem):
    """Solve; check the whole envelope (:func:`probe_envelope`) and constrain the tasks found
    over a limit too, re-solving until none is found (at most ``exchange_rounds`` times); then
    verify every constraint scenario densely (:func:`_solve_verified`) and check the envelope
    once more with three times the budget.

    Returns what :func:`_solve_verified` does plus the record of the envelope checks.
    """
    opts, lim = prob.opts, prob.limits
    if prob.envelope is None:
        return (*_solve_verified(prob), None)
    w = new = info_solver = pr = None
    t_solve, rounds = 0.0, []
    final = False
    for rnd in range(opts.exchange_rounds + 2):
        say(f"nlp fit: {'dense verification' if final else f'round {rnd + 1}'}, "
            f"{len(prob.scenarios)} constraint task(s)")
        record = None
        if final:
            # the problem is the one the passing check's weights solve: verify those densely (a
            # re-solve only when the verification tightens a bound), and when they stand, the
            # final check continues that check's record of the same weights
            new, peaks, refinements, info_solver, ts = _solve_verified(prob, w, solved=(new, info_solver))
            record = pr.record if refinements == 0 else None
        else:
            new, info_solver, ts = _solve_once(prob, w)
        t_solve += ts
        tp = time.perf_counter()
        effort = 3 if final else 1
        say(f"nlp fit: solved in {ts:.2f} s; checking the envelope ({effort * opts.verify_samples} samples)")
        pr = probe_envelope(new, prob.envelope, lim, opts.norm, opts.horizon, opts.check_dt, opts.verify_dt,
                            effort * opts.verify_samples, effort * opts.verify_evals, opts.seed + rnd, record,
                            early=not final, dense_cache=prob.dense)
        bad = [(r, sc) for r, sc in zip(pr.ratios, pr.scenarios) if r > 1 + VERIFY_RTOL]
        rounds.append({"worst_ratio": pr.worst, "violating": len(bad), "sampled": pr.n_sampled,
                       "searched": pr.n_searched, "rechecked": pr.n_dense, "final": final,
                       "seconds": time.perf_counter() - tp})
        w = (new.weights_position.ravel().copy(),
             new.weights_orientation.ravel().copy() if new.has_orientation else None)
        say(f"nlp fit: envelope checked, worst peak / limit {pr.worst:.4f}"
            + (f", {len(bad)} task(s) over a limit: adding them" if bad else ""))
        if not bad:
            if final:
                return new, peaks, refinements, info_solver, t_solve, {
                    "rounds": rounds, "added_scenarios": len(prob.scenarios) - prob.n_initial,
                    "worst_ratio": pr.worst, "worst_scenario": pr.scenarios[0] if pr.scenarios else None}
            final = True
            continue
        if rnd >= opts.exchange_rounds:
            r, sc = bad[0]
            raise SolverError(
                f"the constrained weights exceed a limit by {100 * (r - 1):.3g} % on a task inside the envelope "
                f"after {opts.exchange_rounds} rounds of adding such tasks to the constraints ({describe(sc)}); "
                "raise exchange_rounds, use a finer dt, or narrow the envelope", status="envelope_check_failed")
        add = _distinct(bad, pr)
        for i, sc in enumerate(add[:6]):
            sc["name"] = f"probe{rnd}.{i}"
        prob.add_scenarios(add[:6])
        _tighten(prob, pr)
        final = False
    raise AssertionError("unreachable")


def _same_but_stop(a: dict, b: dict) -> bool:
    """The scenarios ``a`` and ``b`` are the same task but for when the goal stops."""
    keys = (set(a) | set(b)) - {"name", "goal_motion_duration"}
    return all(k in a and k in b and np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in keys)


def _distinct(bad: list, pr) -> list[dict]:
    """The violating scenarios of the check ``pr`` without the repeats: a task that differs from
    one already taken only in when the goal stops, with the same dense peaks (to 1e-12 relative:
    the peak comes before either stop, where the two rollouts are the same), is the same
    constraint where it binds."""
    peaks = {id(sc): pk for sc, pk in zip(pr.scenarios, pr.peaks)}
    kept: list[dict] = []
    for _, sc in bad:
        pk = peaks[id(sc)]
        if not any(_same_but_stop(sc, k) and all(abs(pk[n] - peaks[id(k)][n]) <= 1e-12 * abs(pk[n]) for n in pk)
                   for k in kept):
            kept.append(sc)
    return kept


#: An envelope check that finds a limit exceeded by less than this (relative) also tightens
#: its imposed bound by 1.5 times the excess (the exchange's slow tail: the tasks next to the
#: ones added are over by a little).
SMALL_EXCESS = 0.02


def _tighten(prob: Problem, pr) -> None:
    """Tighten the imposed bounds of the limits the check found exceeded by a little."""
    for k, b in prob.limits.items():
        v = max(p.get(k, 0.0) for p in pr.peaks)
        if b * (1 + VERIFY_RTOL) < v < b * (1 + SMALL_EXCESS):
            prob.bounds[k] -= 1.5 * (v - b)


def _solve_once(prob: Problem, w_start: tuple | None):
    """Both parts solved once on the grid (no dense verification): ``(model, info, seconds)``."""
    model, opts = prob.model, prob.opts
    N = model.params.n_basis
    w_p = model.weights_position.ravel().copy() if w_start is None else w_start[0]
    w_o = (model.weights_orientation.ravel().copy() if model.has_orientation else None) if w_start is None \
        else w_start[1]
    info = {}
    ts = time.perf_counter()
    if prob.position.names or opts.mu > 0:
        w_p, info["position"] = _solve_position(prob, w_p)
    if prob.orientation is not None:
        w_o, info["orientation"] = _solve_orientation(prob, w_o)
    new = with_weights(model, w_p.reshape(3, N), None if w_o is None else w_o.reshape(3, N))
    return new, info, time.perf_counter() - ts


def _solve_verified(prob: Problem, w_start: tuple | None = None, solved: tuple | None = None):
    """Solve (from ``w_start = (w_p, w_o)``, default the lstsq weights; ``solved = (model,
    solver info)``: already solved on the current problem), verify on dense rollouts, tighten
    the violated bounds and re-solve.

    Returns ``(model, dense peaks per scenario, refinements, solver info, solve seconds)``.
    """
    opts, names, lim = prob.opts, prob.names, prob.limits
    w = w_start
    t_solve = 0.0
    for refinements in range(opts.max_refinements + 1):
        if refinements == 0 and solved is not None:
            (new, info_solver), ts = solved, 0.0
        else:
            say(f"nlp fit: solving, {len(prob.scenarios)} constraint task(s)"
                + (f", refinement {refinements} (bounds tightened)" if refinements else ""))
            new, info_solver, ts = _solve_once(prob, w)
        t_solve += ts
        w = (new.weights_position.ravel().copy(),
             new.weights_orientation.ravel().copy() if new.has_orientation else None)
        # the tasks the envelope check added last first: the check's dense rechecks of the same
        # weights are the most recent rollouts kept (prob.dense), often of the same tasks
        peaks = [dense_peaks(new, ar.scenario, ar.t[-1], opts.verify_dt, names, opts.norm, bounded=True,
                             cache=prob.dense)[0] for ar in prob.ars[::-1]][::-1]
        worst = {k: max(p[k] for p in peaks) for k in names}
        bad = {k: v for k, v in worst.items() if v > lim[k] * (1 + VERIFY_RTOL)}
        if not bad:
            return new, peaks, refinements, info_solver, t_solve
        for k, v in bad.items():
            prob.bounds[k] -= 1.5 * (v - lim[k])
            if prob.bounds[k] <= 0:
                raise SolverError(f"{k}: the dense verification keeps failing (peak {v:.6g} > {lim[k]:g}); "
                                  "use a finer dt", status="verification_failed")
    raise SolverError(f"bounds still violated on the dense verification after {opts.max_refinements} "
                      f"refinements: {bad}; use a finer dt", status="verification_failed")


def _solve_position(prob: Problem, w_p):
    """The position part: cutting-plane QP (IPOPT with ``solver="ipopt"`` or as the fallback
    of a QP that does not converge). Returns ``(w_p, solver info)``."""
    tp = time.perf_counter()
    pq, opts = prob.position, prob.opts
    use_ipopt = opts.solver == "ipopt"
    fallback = None
    if not use_ipopt:
        try:
            w_p, inf = solve_position_qp(pq.H, pq.q, pq.blocks, prob.bounds, w_p, opts.norm, opts.tol)
            info = {"solver": "osqp (cutting planes)", **inf}
        except QPInfeasible as e:
            raise_infeasible(prob, "position", w_p, e.status)
        except SolverError as e:          # Kelley's tail on a degenerate problem: IPOPT
            use_ipopt, fallback = True, f"{e} ({e.status})"
    if use_ipopt:
        w = ca.MX.sym("w_p", w_p.size)
        g, ub, lb = norm_constraints(position_exprs(w, pq.blocks), prob.bounds, opts.norm)
        w_new, st = ipopt(w, pq.objective(w), g, ub, w_p, lbg=lb, max_iter=opts.max_iter, extra=opts.ipopt_options)
        status = st["return_status"]
        if not st["success"]:
            raise_infeasible(prob, "position", w_p, status)
        w_p = w_new
        info = {"solver": "ipopt", "status": status, "iterations": st["iter_count"]}
        if fallback:
            info["qp_fallback_reason"] = fallback
    info["seconds"] = time.perf_counter() - tp
    return w_p, info


def _solve_orientation(prob: Problem, w_o):
    """The orientation part: sequential convex programming on every grid sample
    (:meth:`OrientationNLP.scp`; ``solver="auto"``), or IPOPT on the screened samples
    (``solver="ipopt"``, and the fallback of an SCP that does not converge). Returns
    ``(w_o, solver info)``."""
    to = time.perf_counter()
    opts = prob.opts
    fallback = None
    if opts.solver != "ipopt":
        try:
            w_new, inf = prob.orientation.scp(w_o, prob.bounds, opts.tol)
        except QPInfeasible as e:
            raise_infeasible(prob, "orientation", w_o, e.status)
        except SolverError as e:
            inf, fallback = {"success": False}, f"{e} ({e.status})"
        if inf["success"]:
            return w_new, {"solver": "osqp (sequential convex, cutting planes)", **inf,
                           "seconds": time.perf_counter() - to}
        fallback = fallback or f"not converged in {inf['iterations']} iterations"
    w_new, _, st, it, rnds = prob.orientation.run(w_o, prob.bounds, opts.tol, max_iter=opts.max_iter,
                                                  extra=opts.ipopt_options)
    status = st["return_status"]
    if not st["success"]:
        raise_infeasible(prob, "orientation", w_o, status)
    info = {"solver": "ipopt", "status": status, "iterations": it, "screening_rounds": rnds,
            "seconds": time.perf_counter() - to}
    if fallback:
        info["scp_fallback_reason"] = fallback
    return w_new, info


def _report(prob: Problem, new: CompositeDMP, peaks, refinements, info_solver, t_solve, t_start) -> dict:
    """``fit_info`` of the constrained model (see docs/constrained.md)."""
    model, demo, opts, names, env = prob.model, prob.demo, prob.opts, prob.names, prob.envelope
    info = dict(model.fit_info)
    rp_ls, ro_ls = reproduction_rmse(model, demo, prob.time_scale)
    rp, ro = reproduction_rmse(new, demo, prob.time_scale)
    x, F_p, F_o = prob.targets
    Phi = model.basis_matrix(x)
    info.update({
        "method": "nlp", "limits": dict(prob.limits), "time_scale": float(prob.time_scale), "norm": opts.norm,
        "envelope": None if env is None else env.to_dict(),
        "grid_dt": opts.dt, "horizon": opts.horizon, "verify_dt": opts.verify_dt, "trajectory_weight": opts.mu,
        "check_dt": opts.check_dt if env is not None else None,
        "n_scenarios": len(prob.scenarios), "scenario_names": [s["name"] for s in prob.scenarios],
        "solver": info_solver, "refinements": refinements,
        "margins": prob.margins, "imposed_bounds": prob.bounds, "structure": dict(prob.affine),
        "seconds_build": prob.t_build, "seconds_solve": t_solve,
        "seconds_constrained": time.perf_counter() - t_start,
        "peak_nominal": peaks[0], "peak_nominal_lstsq": prob.peaks_ls[0],
        "peak_envelope": {k: max(p[k] for p in peaks) for k in names} if env is not None else None,
        "peak_envelope_lstsq": ({k: max(p[k] for p in prob.peaks_ls) for k in names}
                                if env is not None else None),
        "rmse_position": rp, "rmse_position_lstsq": rp_ls, "rmse_growth_position": rp - rp_ls,
        "rmse_orientation": ro, "rmse_orientation_lstsq": ro_ls,
        "rmse_growth_orientation": None if ro is None else ro - ro_ls,
        "forcing_rmse_position": rmse(F_p - Phi @ new.weights_position.T),
        "forcing_rmse_orientation": None if F_o is None else rmse(F_o - Phi @ new.weights_orientation.T),
        "forcing_rmse_position_lstsq": model.fit_info.get("forcing_rmse_position"),
        "forcing_rmse_orientation_lstsq": model.fit_info.get("forcing_rmse_orientation"),
    })
    return info
