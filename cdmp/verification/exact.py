"""The exact-vertex part of a certificate: the position DMP's peaks over the envelope's corners.

See :mod:`cdmp.verification.certify` ("Why vertices", "Time scale") for why rolling out the
corners of the displacement box at the smallest tau bounds every task of the envelope.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from .. import quaternion as Q
from ..errors import InvalidParameterError
from .context import Context, Findings
from .scenarios import box_or_point, distance_to_box, extra_scenario, scenario_json
from .statements import exact_statement

__all__ = ["exact_names", "uses_exact", "require_exact", "tau_lower_bound", "vertex_scenarios",
           "exact_vertex_part"]


def exact_names(todo: list[str]) -> list[str]:
    """The limits the exact part can speak about: the linear ones."""
    return [n for n in todo if n.startswith("linear")]


def _moving_exact(ctx: Context) -> bool:
    """A moving goal keeps the position DMP affine in (d, goal velocity) only with a fixed tau."""
    k0, k1 = ctx.env.time_scale
    return (not ctx.static_goal) and (not ctx.adaptive) and k0 == k1


def require_exact(ctx: Context, todo: list[str]) -> None:
    """For ``method="exact-vertex"``: raise unless every limit in ``todo`` can be proved exactly.

    Raises
    ------
    InvalidParameterError : naming the part that is not linear.
    """
    bad = [n for n in todo if n.startswith("angular")]
    why = None
    if bad:
        why = f"{bad} (orientation is not linear)"
    elif not ctx.linear_ok:
        why = f"spatial_scaling={ctx.model.params.spatial_scaling!r} with a moving goal (not linear in the goal)"
    elif not ctx.static_goal and not _moving_exact(ctx):
        why = "a moving goal (goal_speed > 0) with adaptive tau or a time-scale range"
    if why:
        raise InvalidParameterError(f"method='exact-vertex' cannot certify {why}; use method='auto'")


def uses_exact(ctx: Context, todo: list[str]) -> bool:
    """Whether the exact part runs for (the linear limits of) ``todo``."""
    return bool(ctx.opts.method in ("auto", "exact-vertex") and ctx.linear_ok
                and (ctx.static_goal or _moving_exact(ctx)) and exact_names(todo))


def tau_lower_bound(ctx: Context) -> float:
    """s, the smallest tau over the envelope: ``kappa_min tau_d``, times the adaptive ratio bound.

    With adaptation ``tau = kappa tau_d clip(r, r_min, r_max)`` with ``r = |W e| / |W e_d|``
    (``tau_reference="demonstration"``) or ``r = |W e| / max(|W e_d|, |W e|) = min(1, |W e| /
    |W e_d|)`` (``"initial"``: for a static goal ``e(0) = e``); the ratio is bounded below in
    closed form by the distance of the displacement box to the origin and the smallest goal
    rotation.
    """
    model, env, nom = ctx.model, ctx.env, ctx.nom
    tau_k = ctx.k0 * model.tau_d
    if not ctx.adaptive:
        return tau_k
    pr, ori = model.params, model.has_orientation
    p_lo, p_hi = box_or_point(env.start_box, nom.start_position)
    g_lo, g_hi = box_or_point(env.goal_box, nom.goal_position)
    dmin = distance_to_box(g_lo - p_hi, g_hi - p_lo)
    dp_d, do_d = model.demo_displacement()
    rho = pr.rho
    ed2 = float(dp_d @ dp_d) + (rho ** 2 * float(do_d @ do_d) if ori else 0.0)
    if ed2 <= 1e-12:
        return tau_k * min(max(pr.tau_min_ratio, 1.0), pr.tau_max_ratio)
    rot = 0.0
    if ori:     # |2 log(q_g q0^-1)| >= |2 log(q_g,nom q0^-1)| - goal_rotation
        do_n = Q.log_error(nom.goal_orientation, nom.start_orientation)
        rot = max(0.0, float(np.linalg.norm(do_n)) - env.goal_rotation)
    r_lb = math.sqrt(dmin ** 2 + rho ** 2 * rot ** 2) / math.sqrt(ed2)
    if pr.tau_reference == "initial":
        r_lb = min(1.0, r_lb)
    return tau_k * min(max(pr.tau_min_ratio, r_lb), pr.tau_max_ratio)


def vertex_scenarios(ctx: Context, tau_lb: float) -> list[dict]:
    """The distinct vertex scenarios at ``tau_lb`` (with the goal-velocity cube for a moving goal)."""
    env, nom, k0 = ctx.env, ctx.nom, ctx.k0
    p_lo, p_hi = box_or_point(env.start_box, nom.start_position)
    g_lo, g_hi = box_or_point(env.goal_box, nom.goal_position)
    pick = lambda b, lo, hi: np.where(np.array(b), hi, lo)
    if ctx.opts.vertex_mode == "displacement":     # g_hi with p_lo per axis, or g_lo with p_hi
        pairs = [(pick(b, p_hi, p_lo), pick(b, g_lo, g_hi)) for b in itertools.product((False, True), repeat=3)]
    else:
        pairs = [(pick(bp, p_lo, p_hi), pick(bg, g_lo, g_hi))
                 for bp in itertools.product((False, True), repeat=3)
                 for bg in itertools.product((False, True), repeat=3)]
    scen = [{"start_position": p, "goal_position": g, "time_scale": k0, "tau": tau_lb} for p, g in pairs]
    if not ctx.static_goal:     # corners of the cube enclosing the ball of goal velocities
        cube = [env.goal_speed * np.array(b, float) for b in itertools.product((-1, 1), repeat=3)]
        scen = [dict(sc, goal_velocity=v) for sc in scen for v in cube]
    uniq, seen = [], set()
    for s in scen:
        key = tuple(np.round(np.concatenate([s["start_position"], s["goal_position"],
                                             s.get("goal_velocity", np.zeros(3))]), 15))
        if key not in seen:
            seen.add(key)
            uniq.append(s)
    return uniq


def exact_vertex_part(ctx: Context, names: list[str], found: Findings) -> tuple[list[str], float]:
    """Roll out the vertices (and the envelope's extra samples) and decide ``names``.

    Returns
    -------
    left : the limits whose conservative bound failed: a search decides them
    tau_lb : s, the tau the vertices were rolled out at (:func:`tau_lower_bound`)
    """
    t0 = time.perf_counter()
    tau_lb = tau_lower_bound(ctx)
    uniq = vertex_scenarios(ctx, tau_lb)
    n_vertex = len(uniq)
    for extra in ctx.env.samples:      # explicit extra tasks of the envelope: real scenarios
        uniq.append(extra_scenario(ctx.model, extra, ctx.k0, ctx.nom))
    smp, bnd, when = ctx.roller(names).run(uniq)
    found.seconds["exact"] = time.perf_counter() - t0
    left = []
    for j, nm in enumerate(names):
        found.details[nm] = {"exact_bound": float(bnd[:, j].max()), "exact_sampled": float(smp[:, j].max()),
                             "tau_lb": tau_lb, "n_vertices": n_vertex, "n_extra_samples": len(uniq) - n_vertex,
                             "budget": {"exact": len(uniq)}}
        if not _decide(ctx, nm, uniq, smp[:, j], bnd[:, j], when[:, j],
                       exact_statement(ctx, nm, n_vertex, tau_lb), found):
            left.append(nm)
    return left, tau_lb


def _decide(ctx: Context, nm: str, uniq: list[dict], smp: np.ndarray, bnd: np.ndarray, when: np.ndarray,
            base: str, found: Findings) -> bool:
    """The exact verdict of limit ``nm``; False when only a search can decide (conservative bound)."""
    lim = ctx.lims[nm]
    conservative = ctx.adaptive or not ctx.static_goal
    i = int(np.argmax(bnd))
    pk, spk = float(bnd[i]), float(smp.max())
    sc = dict(uniq[i])
    if not ctx.adaptive:
        sc.pop("tau", None)         # tau = kappa tau_d: a real task of the envelope
    if pk <= lim:
        found.decide(nm, "exact-vertex", "proved", pk, spk)
        found.statements[nm] = base
    elif not conservative and spk > lim:
        i = int(np.argmax(smp))
        sc = dict(uniq[i])
        sc.pop("tau", None)
        found.decide(nm, "exact-vertex", "violated", pk, spk)
        found.statements[nm] = base + f" The vertex scenario in worst_case reaches {spk:.6g} > {lim:g}."
    elif not conservative:
        found.decide(nm, "exact-vertex", "not proved", pk, spk)
        found.statements[nm] = base + (f" Samples stay below {lim:g} but the inter-sample bound "
                                       f"({pk:.6g}) does not: certify at a smaller dt.")
    else:
        found.statements[nm] = base + " The conservative bound exceeds the limit; a search decides."
        return False
    found.worst[nm] = {"scenario": scenario_json(sc), "time": float(when[i])}
    return True
