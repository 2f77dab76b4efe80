""":func:`certify`: the driver that checks the inputs, runs the parts and assembles the certificate.

The parts, in order: limits not rolled out (not applicable, or enforced by the planner's
filter), the exact-vertex part (:mod:`cdmp.verification.exact`), the searched or sampled part
(:mod:`cdmp.verification.search`), then the verdict. The mathematics is in the docstring of
:mod:`cdmp.verification.certify`.
"""

from __future__ import annotations

import time

from ..limits import Envelope, Limits
from ..model.primitive import CompositeDMP
from ..progress import say
from .certificate import VERDICTS_THAT_HOLD, Certificate
from .context import Context, Findings, Options
from .exact import exact_names, exact_vertex_part, require_exact, uses_exact
from .search import search_part
from .statements import filter_statement

__all__ = ["certify", "INTER_SAMPLE_BOUND"]

#: The inter-sample bound, as the certificate's assumptions state it.
INTER_SAMPLE_BOUND = (
    "velocity: max(|v_k|,|v_k+1|) + min(dt/2 (A + dt/2 J), dt^2/8 J), A = max(|a_k|,|a_k+1|), "
    "J = max(|j_k|,|j_k+1|); acceleration: max(|a_k|,|a_k+1|) + dt/2 J; neglects O(dt^3) "
    "(velocity) / O(dt^2) (acceleration) and the RK4 local error")


def certify(model: CompositeDMP, limits: Limits, envelope: Envelope | None = None, method: str = "auto",
            dt: float | None = None, filter: str | None = None, samples: int = 64, seed: int = 0,
            *, search_starts: int = 3, search_evals: int = 120, search_dt: float | None = None,
            recheck: int = 8, horizon: float = 1.5,
            goal_motion_duration: float | None = None, vertex_mode: str = "displacement",
            nominal: dict | None = None, effort: float = 1.0, client=None) -> Certificate:
    """Certify that the model's generated motion stays within ``limits`` over ``envelope``.

    Parameters
    ----------
    model : CompositeDMP
    limits : Limits (velocity and, optionally, acceleration bounds; SI units)
    envelope : Envelope (None: the nominal task only)
    method : ``"auto"`` (exact where the dynamics are linear, search elsewhere),
        ``"exact-vertex"`` (raise if a part is not linear), ``"search"`` or ``"sampling"``
        (:data:`cdmp.choices.CERTIFY_METHODS`)
    dt : s, the RK4 step certified (default 0.001 s, the planner's default)
    filter : None/``"none"`` (certify the DMP itself), ``"qp"`` or ``"temporal"`` (the planner's
        filter enforces all four bounds on the executed twist: verdict ``"by construction"``, the
        statements give the feasibility argument; nothing is rolled out, margin 0 and peak = limit
        are the guaranteed values)
    samples : seeded uniform random scenarios of the sampled/searched parts (shared by their limits)
    seed : seed of ``numpy.random.default_rng``
    search_starts : per limit, the starts the best-first compass search keeps (the highest
        distinct scenarios so far; a converged start is replaced by the next)
    search_evals : rollouts per limit spent by the compass search (besides the shared samples and
        the structured starts on the goal-rotation/goal-velocity spheres)
    search_dt : s, RK4 step of the sampling and the search (default ``max(dt, 0.005)``); when
        coarser than ``dt``, the ``recheck`` highest bounds (and the 2 highest samples) per limit
        are rolled out again at ``dt`` and only the rollouts at ``dt`` decide the verdict and the peak
    recheck : scenarios per limit re-rolled at ``dt`` after a coarse search (>= 1)
    horizon : each scenario is rolled out over ``[0, horizon * tau]`` (+ the goal's motion)
    goal_motion_duration : s the goal moves (envelopes with ``goal_speed``); default ``kappa tau_d``
    vertex_mode : ``"displacement"`` (the 8 vertex pairs whose displacements are the corners of
        ``goal_box - start_box``; exact, see the module docstring) or ``"all"`` (all 64)
    nominal : the nominal task: ``start_position``, ``goal_position`` (used where a box is None),
        ``start_orientation`` and ``goal_orientation`` (centre of the goal-rotation cone); missing
        keys: the demonstration's
    effort : > 0 (at most 1000), scales the budget of the sampled and searched parts:
        ``samples``, ``search_evals``, ``search_starts`` and ``recheck`` each become
        ``ceil(value * effort)`` (``recheck`` at least 1). The certificate's assumptions state
        ``effort`` and the scaled values; ``assumptions["details"][limit]["budget"]`` the rollouts
        each limit used.
    client : a ``dask.distributed.Client`` (None: serial). The rollouts of every step of the
        certification (vertices, samples, each round of the search) are split into chunks over its
        workers; each scenario's rollout does not depend on the others, so the certificate is the
        serial one (same verdicts, peaks, worst cases, counts). The model is sent once per call;
        each worker builds its compiled rollout once.

    Returns
    -------
    Certificate

    Raises
    ------
    InvalidParameterError : a malformed argument, or ``method="exact-vertex"`` on a part that
        is not linear.
    SolverError : a rollout failed to evaluate.
    """
    t_start = time.perf_counter()
    opts = Options.checked(method=method, dt=dt, filter=filter, samples=samples, seed=seed,
                           search_starts=search_starts, search_evals=search_evals, search_dt=search_dt,
                           recheck=recheck, horizon=horizon, goal_motion_duration=goal_motion_duration,
                           vertex_mode=vertex_mode, effort=effort)
    ctx = Context.of(model, limits, envelope, nominal, opts)
    ctx.client = client
    found = Findings()
    todo = _not_rolled_out(ctx, found)
    if opts.method == "exact-vertex":
        require_exact(ctx, todo)
    tau_lb = None
    search_names = list(todo)
    if uses_exact(ctx, todo):
        exact = exact_names(todo)
        search_names = [n for n in todo if n not in exact]
        say(f"certify: exact vertices for {', '.join(exact)}")
        left, tau_lb = exact_vertex_part(ctx, exact, found)
        search_names += left
    if search_names:
        names = [n for n in ctx.names if n in search_names]
        say(f"certify: sampling and search for {', '.join(names)} ({opts.samples} samples, "
            f"{opts.search_evals} search evaluations per limit)")
        search_part(ctx, names, found)
    if todo:
        say(f"certify: rollouts done in {time.perf_counter() - t_start:.2f} s")
    return _certificate(ctx, found, tau_lb, t_start)


def _not_rolled_out(ctx: Context, found: Findings) -> list[str]:
    """Decide the limits that need no rollout; returns the others."""
    todo = []
    for nm in ctx.names:
        if nm.startswith("angular") and not ctx.model.has_orientation:
            found.decide(nm, "none", "not applicable")
            found.statements[nm] = "Position-only model: no orientation, no angular motion."
        elif ctx.opts.filter is not None:
            found.decide(nm, "filter", "by construction", ctx.lims[nm], ctx.lims[nm])
            found.statements[nm] = filter_statement(nm, ctx.opts.filter)
        else:
            todo.append(nm)
    return todo


def _certificate(ctx: Context, found: Findings, tau_lb: float | None, t_start: float) -> Certificate:
    """Margins, ``holds`` and the stated assumptions."""
    o, names, lims = ctx.opts, ctx.names, ctx.lims
    margin = {nm: (1.0 - found.peak[nm] / lims[nm]) for nm in names if nm in found.peak}
    holds = all(found.verdict[nm] in VERDICTS_THAT_HOLD for nm in names)
    found.seconds["total"] = time.perf_counter() - t_start
    assumptions = {
        "dt": o.dt, "integrator": "RK4", "envelope": ctx.env.to_dict(), "horizon_tau": o.horizon,
        "goal_motion_duration": o.goal_motion_duration, "filter": o.filter, "method_requested": o.method,
        "vertex_mode": o.vertex_mode, "seed": o.seed, "nominal": ctx.nom.to_dict(), "samples": o.samples,
        "effort": o.effort, "search_budget": {"samples": o.samples, "search_evals": o.search_evals,
                                              "search_starts": o.search_starts, "recheck": o.recheck},
        "tau_lower_bound": tau_lb, "tau_adaptation": ctx.model.params.tau_adaptation,
        "spatial_scaling": ctx.model.params.spatial_scaling,
        "start": "at rest", "inter_sample_bound": INTER_SAMPLE_BOUND, "details": found.details,
    }
    return Certificate(holds=bool(holds), method=found.method, verdict=found.verdict, peak=found.peak,
                       sampled_peak=found.sampled_peak, margin=margin, worst_case=found.worst,
                       n_scenarios=int(sum(r.count for r in ctx.rollers)), assumptions=assumptions,
                       statements=found.statements, seconds=found.seconds, limits=ctx.limits.to_dict())
