"""The paragraphs a certificate gives per limit: why its verdict holds (filter, exact, search)."""

from __future__ import annotations

from .context import Context

__all__ = ["filter_statement", "exact_statement", "search_reasons", "search_statement"]

_QP_HEAD = ("The planner emits poses integrated from the twists it reports (p_k+1 = p_k + dt v_k, "
            "q_k+1 = exp(dt w_k / 2) q_k), so every bound is a bound on the poses' differences. Its QP "
            "filter emits the twist closest to the DMP's secant inside B(0, v_max) ∩ B(v_prev, a_max dt) "
            "(per linear/angular part; the acceleration ball only when an acceleration bound is set), "
            "solved exactly as a projection onto two balls and scaled so that the bound holds to one "
            "rounding; with a jerk bound, the point nearest that projection on the segment toward the "
            "braking step that stays in B(v_prev + (v_prev - v_prev2), j_max dt²) and in the braking-safe "
            "set: the bound holds by construction whenever the QP is feasible. ")
_TEMPORAL_HEAD = ("The planner emits poses integrated from the twists it reports (p_k+1 = p_k + dt v_k, "
                  "q_k+1 = exp(dt w_k / 2) q_k). The temporal filter raises tau so that the DMP's own "
                  "secant respects the bounds (the path is kept where such a tau exists), with the QP "
                  "projection as a backstop: the bound holds by construction whenever the QP is feasible. ")
_FEASIBLE = ("Feasibility: with velocity-only limits the zero twist satisfies every constraint, so the "
             "QP is always feasible. With acceleration limits the previously executed twist v_prev lies "
             "in B(0, v_max) (by induction from a start at rest) and in B(v_prev, a_max dt) (zero "
             "acceleration), so the intersection is never empty; it can only be empty if the start "
             "twist exceeds v_max + a_max dt, and then the velocity bound wins and the acceleration "
             "bound is violated for that step (the planner reports it). With a jerk bound, the braking "
             "step v_prev + (v_prev - v_prev2) max(0, 1 - j_max dt² / |v_prev - v_prev2|) lies in all three "
             "balls, and the set of twists from which braking the acceleration at the jerk bound ends "
             "inside B(0, v_max) is invariant under it, so the feasible set is never empty, by induction "
             "from a start at rest.")
_BETWEEN_SAMPLES = ("Between samples: max(|y_k|, |y_k+1|) + min(dt/2 (A + dt/2 J), dt^2/8 J) on the interval, "
                    "A and J the larger end values of |y'| and |y''| (velocity; + dt/2 J for accelerations), "
                    "neglecting O(dt^3) (velocity) / O(dt^2) (acceleration); proof for the RK4-discretised "
                    "system.")


def filter_statement(name: str, filt: str) -> str:
    """Why the planner's filter (``"qp"`` or ``"temporal"``) enforces limit ``name``."""
    head = _TEMPORAL_HEAD if filt == "temporal" else _QP_HEAD
    feas = _FEASIBLE
    if name.endswith("acceleration"):
        feas += " This limit holds for the backward difference (v_k - v_(k-1))/dt of the executed twists."
    elif name.endswith("jerk"):
        feas += (" This limit holds for the second backward difference (v_k - 2 v_(k-1) + v_(k-2))/dt^2 "
                 "of the executed twists.")
    return head + feas


def exact_statement(ctx: Context, name: str, n_vertex: int, tau_lb: float) -> str:
    """Why the exact-vertex bound of limit ``name`` holds (before its verdict is known)."""
    model, env, o = ctx.model, ctx.env, ctx.opts
    velocity = name.endswith("velocity")
    scale = "1/tau" if velocity else "1/tau^2"
    primes = "'" * (1 if velocity else 2)
    if model.params.spatial_scaling == "rotation":
        why = (f"(rotation spatial scaling) is, at every RK4 sample, the run toward the demonstrated goal mapped "
               f"by s R with s = |d|/|d_d|, d = g - p0 (a linear system started at rest, input and state mapped "
               f"alike), so |p{primes}| is s times a function of tau alone, convex in d")
    else:
        why = (f"({model.params.spatial_scaling} spatial scaling) is affine in d = g - p0 at every RK4 sample, "
               f"so |p{primes}| is convex in d")
    base = (f"Exact-vertex: for a fixed tau and a static goal the position DMP {why}, and its maximum over "
            f"goal_box - start_box is at one of its corners; "
            f"{n_vertex} vertex scenario(s) rolled out at dt={o.dt:g} s with tau={tau_lb:.6g} s. ")
    if not ctx.static_goal:
        moves = ctx.k0 * model.tau_d if o.goal_motion_duration is None else o.goal_motion_duration
        base = base.replace("and a static goal", "and a goal moving at constant velocity")
        base = base.replace("affine in d = g - p0", "affine in (d = g - p0, goal velocity)")
        base += (f"The goal velocities (ball of radius {env.goal_speed:g} m/s) are enclosed in a "
                 f"cube whose 8 corners are rolled out with each displacement corner "
                 f"(conservative); the goal moves for {moves:g} s and kappa = {ctx.k0:g} is fixed. ")
    elif ctx.adaptive:
        base += (f"Adaptive tau: tau >= {tau_lb:.6g} s over the envelope (closed-form lower bound), "
                 f"and peaks scale like {scale}, so this bound is conservative. ")
    else:
        base += (f"tau = kappa tau_d with kappa >= {ctx.k0:g}; peaks scale like {scale} (exact time "
                 "scaling of the flow), so kappa_min is the worst case. ")
    return base + _BETWEEN_SAMPLES


def search_reasons(ctx: Context, name: str) -> list[str]:
    """Why limit ``name`` is searched rather than proved (as :func:`cdmp.certify` decides it)."""
    o = ctx.opts
    if o.method in ("search", "sampling"):
        return [f"method={o.method!r} requested"]
    if name.startswith("angular"):
        return ["orientation is not linear (exp map)"]
    if not ctx.linear_ok:
        return [f"spatial_scaling={ctx.model.params.spatial_scaling!r} is not linear in a moving goal"]
    k0, k1 = ctx.env.time_scale
    if not ctx.static_goal and (ctx.adaptive or k1 > k0):
        return ["moving goal with " + ("adaptive tau" if ctx.adaptive else "a time-scale range")]
    return ["the exact part's conservative bound exceeds the limit"]


def _verdict_sentence(verdict: str, name: str, lim: float, peak: float, sampled: float) -> str:
    if verdict == "violated":
        return (f"Violated: the scenario in worst_case reaches {sampled:.6g} > {lim:g} at a sample "
                "(a counterexample).")
    if verdict == "not proved":
        return (f"Not proved: every sample stays below {lim:g} but the inter-sample bound reaches "
                f"{peak:.6g}; certify at a smaller dt.")
    return f"Not a proof: no violation found (largest bound {peak:.6g} <= {lim:g})."


def search_statement(ctx: Context, name: str, details: dict, searched: bool, coarse_dt: float | None,
                     verdict: str, peak: float, sampled: float) -> str:
    """What the search (``searched``) or the sampling of limit ``name`` did, with its rollout
    budget (``details``: :func:`cdmp.verification.search.search_part`'s ``details[name]``), and
    its verdict; a search or sampling is never a proof.

    ``coarse_dt``: the ``search_dt`` when it is coarser than ``dt`` (the decisive rollouts are
    then the re-rolls at ``dt``).
    """
    o, b, smp = ctx.opts, details["budget"], details["sampling"]
    extra = f", {smp['extra']} explicit" if smp["extra"] else ""
    txt = (f"{'Search' if searched else 'Sampling'}: {b['sampling']} sampled rollouts (seed {o.seed}; the "
           f"neutral task, {smp['corners']} box corners, {smp['uniform']} uniform{extra}; distinct only)")
    if searched:
        txt += (f", {b['boundary']} structured starts on the goal-rotation/goal-velocity spheres, and "
                f"{b['search']} search rollouts for this limit (block combinations of the best corners "
                f"and sphere points, then a best-first compass search from {details['n_search_starts']} "
                f"start(s))")
    if b["shared_by"] > 1:
        txt += f"; all rollouts serve the {b['shared_by']} limits decided together"
    if coarse_dt is not None:
        txt += (f"; {b['considered']} rollouts at dt={coarse_dt:g} s, then {b['recheck']} more of this "
                f"limit's highest re-rolled at dt={o.dt:g} s, and only the {b['decided_by']} rollouts at "
                f"dt={o.dt:g} s decide")
    else:
        txt += f"; the peak is the largest over all {b['decided_by']} rollouts at dt={o.dt:g} s"
    return (txt + f" (why not exact: {'; '.join(search_reasons(ctx, name))}); inter-sample bound as for the "
            f"exact part. " + _verdict_sentence(verdict, name, ctx.lims[name], peak, sampled))
