"""The compiled helpers of :class:`~cdmp.online.planner.Planner`, as CasADi functions.

Each is built once per :class:`~cdmp.model.layout.Structure` and indexes every vector of the
model (goal, state, outputs, pose, twist) through the structure's layouts. Whatever they need
from the dynamics comes from the model (:func:`cdmp.model.symbolic.build`): the goal
extrapolation is the model's ``goal_at``, the pose after a step the model's ``output``. The
one piece kept in closed form, the twist's dependence on ``1/τ`` (:func:`rescaled_twist`), and
the RK4 decay of τ (:func:`rk4_decay`) are tied to the model by parity tests
(tests/test_planner.py).

- :func:`intake_function`: goal validation, holding, normalisation, jump detection;
- :func:`post_function`: time scaling (phase stopping, temporal), the safety filter, the lags;
- :func:`advance_function`: the executed pose after one step at the executed twist.

Their small input and output vectors have named layouts too (:data:`INTAKE_INFO`,
:data:`POST_CONSTANTS`, :data:`POST_INFO`).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from .. import quaternion as Q
from ..model.layout import Layout, Structure
from ..model.symbolic import build
from .filter import NO_BOUND, two_ball_projection_sx

__all__ = ["intake_function", "post_function", "advance_function", "rescaled_twist_function",
           "rk4_decay", "INTAKE_INFO", "POST_CONSTANTS", "POST_INFO", "TEMPORAL_MARGIN"]

#: temporal mode aims this fraction inside the bound (so that rounding never needs the backstop)
TEMPORAL_MARGIN = 1e-9

#: ``info`` output of :func:`intake_function`: the goal was finite, its quaternion's norm, and
#: how far (m, or quaternion components) it is from the previous goal extrapolated to now.
INTAKE_INFO = Layout([("valid", 1), ("qnorm", 1), ("jump", 1)])
#: ``c`` input of :func:`post_function` (the velocity bounds and ``*_dt`` radii: see
#: :mod:`cdmp.online.filter`; ``NO_BOUND`` for an absent bound).
POST_CONSTANTS = Layout([(n, 1) for n in (
    "sigma", "use_measured", "alpha_ps", "rho", "v_max", "a_max_dt", "w_max", "alpha_max_dt",
    "temporal", "filter_on", "dt")])
#: ``info`` output of :func:`post_function`.
POST_INFO = Layout([(n, 1) for n in (
    "sigma_new", "sigma_ps", "lag", "angular_lag", "tracking_error", "active", "feasible", "finite",
    "cap_w")])


def _angle(qa, qb):
    """Rotation angle between two unit quaternions (sign-insensitive), rad."""
    r = Q.multiply(qa, Q.conjugate(qb))
    return 2.0 * ca.atan2(ca.sqrt(ca.sumsqr(r[1:4])), ca.fabs(r[0]))


def _suffix(st: Structure) -> str:
    return "" if st.orientation else "_p"


# --------------------------------------------------------------------------- goal intake
@lru_cache(maxsize=8)
def intake_function(st: Structure) -> ca.Function:
    """``(u_raw, u_last, u_ext, dt) -> (u, u_ext_next, info)``.

    ``u`` is ``u_raw`` with its quaternion normalised, or, when any entry of ``u_raw`` is not
    finite, ``u_last`` held still (velocities zero). ``u_ext_next`` is ``u`` extrapolated
    ``dt`` ahead by the model's ``goal_at``; ``info`` (:data:`INTAKE_INFO`) compares ``u`` with
    ``u_ext``, the previous goal extrapolated to now.
    """
    G = st.goal
    ur, ul, ue = (ca.SX.sym(n, G.size) for n in ("u_raw", "u_last", "u_ext"))
    dt = ca.SX.sym("dt")
    valid = 1
    for i in range(G.size):
        valid = valid * (ca.fabs(ur[i]) < 1e300)          # false for NaN and inf
    raw, last = G.split(ur), G.split(ul)
    good = dict(raw)
    held = {"position": last["position"], "velocity": ca.SX.zeros(3)}
    if st.orientation:
        qn = ca.sqrt(ca.sumsqr(raw["orientation"]))
        good["orientation"] = raw["orientation"] / ca.fmax(qn, 1e-300)
        held.update(orientation=last["orientation"], angular_velocity=ca.SX.zeros(3))
    else:
        qn = ca.SX(1.0)
    u = ca.if_else(valid, ca.vertcat(*(good[k] for k in G)), ca.vertcat(*(held[k] for k in G)))
    pos = G["position"]
    jump = ca.mmax(ca.fabs(u[pos] - ue[pos]))
    if st.orientation:
        qs = G["orientation"]
        dq = ca.fmin(ca.mmax(ca.fabs(u[qs] - ue[qs])), ca.mmax(ca.fabs(u[qs] + ue[qs])))
        jump = ca.fmax(jump, dq)
    ext = build(st).goal_at(u, dt)
    return ca.Function("cdmp_plan_intake" + _suffix(st), [ur, ul, ue, dt],
                       [u, ext, ca.vertcat(valid, qn, jump)])


# --------------------------------------------------------------------------- time scaling + filter
@lru_cache(maxsize=8)
def rescaled_twist_function(st: Structure) -> ca.Function:
    """``(y, u, mu) -> (v, w)``: the DMP's twist with τ divided by ``mu``, from the outputs ``y``.

    The twist is affine in ``1/τ`` (``v = g' - z_p/τ``, ``w = R(E) w_g + J(e_o) z_o/τ`` with
    ``q = E q_g``), so ``v(mu) = g' + mu (v - g')``, ``w(mu) = R(E) w_g + mu (w - R(E) w_g)``
    follow from ``y`` exactly, without another step. Position-only: ``w`` is zero.
    """
    O, G = st.output, st.goal
    y, u, mu = ca.SX.sym("y", O.size), ca.SX.sym("u", G.size), ca.SX.sym("mu")
    v_s, w_s = _rescale(*_twist_parts(st, y, u), mu)
    return ca.Function("cdmp_plan_twist" + _suffix(st), [y, u, mu], [v_s, w_s])


def _rescale(v, w, fixed_v, fixed_w, mu):
    """The twist with every ``1/τ`` term multiplied by ``mu`` (``w`` None: position only)."""
    return fixed_v + mu * (v - fixed_v), (ca.SX.zeros(3) if w is None else fixed_w + mu * (w - fixed_w))


def _twist_parts(st: Structure, y, u):
    """``(v, w, v_fixed, w_fixed)``: the twist in ``y`` and its parts that τ does not scale."""
    Y, U = st.output.split(y), st.goal.split(u)
    if not st.orientation:
        return Y["velocity"], None, U["velocity"], None
    E = Q.multiply(Y["orientation"], Q.conjugate(U["orientation"]))    # q = E * q_g
    return Y["velocity"], Y["angular_velocity"], U["velocity"], Q.rotate(E, U["angular_velocity"])


def _temporal_mu(vel, fixed, bound, acc, mu_ps, dt):
    """Largest ``mu <= mu_ps`` with ``|fixed + mu (vel - fixed)| <= bound (1 - margin) - |acc| dt/2``.

    The DMP's own pose increment over the step then stays within ``bound dt`` as well, so the
    backstop need not act (``acc`` scales with ``mu²`` at most; ``mu_ps²`` is conservative).
    """
    wv = vel - fixed
    a = ca.sumsqr(wv)
    b = ca.dot(fixed, wv)
    cb = ca.fmax(bound * (1.0 - TEMPORAL_MARGIN) - 0.5 * dt * ca.norm_2(acc) * mu_ps ** 2, 0.5 * bound)
    cc = ca.sumsqr(fixed) - cb * cb
    ok = ca.norm_2(fixed + mu_ps * wv) <= cb
    disc = ca.fmax(b * b - a * cc, 0.0)
    root = (-b + ca.sqrt(disc)) / ca.fmax(a, 1e-300)
    return ca.if_else(ok, mu_ps, ca.if_else(cc >= 0, mu_ps, ca.fmin(mu_ps, root)))


def _cap(bound, dtb, pv, sig_ps):
    """Phase stopping lowers the bound, but never faster than the acceleration bound allows."""
    return ca.fmin(bound, ca.fmax(bound / sig_ps, ca.norm_2(pv) - dtb))


def _project(st: Structure, twist, caps, prev, c):
    """The exact projection of the rescaled twist onto the bounds: ``(outs, changed, feasible)``."""
    T, C = st.twist, POST_CONSTANTS
    filter_on = c[C.index("filter_on")]
    radii = {"linear": c[C.index("a_max_dt")], "angular": c[C.index("alpha_max_dt")]}
    outs, changed, feasible = [], 0, 1.0
    for name in T:
        e, f = two_ball_projection_sx(twist[name], caps[name], prev[T[name]], radii[name])
        e = ca.if_else(filter_on, e, twist[name])
        changed = changed + ca.sum1(ca.fabs(e - twist[name]))
        feasible = feasible * ca.if_else(filter_on, f, 1.0)
        outs.append(e)
    if not st.orientation:
        outs.append(ca.SX.zeros(3))
    return outs, changed, feasible


def _step_overshoots(st: Structure, s_next, u_next, y, caps, dt):
    """Whether the DMP's own pose after the step (the model's ``output`` at ``s_next``) moves
    further than the bounds allow (a sample inside the bound can accelerate past it)."""
    P = ca.SX.sym("P", st.params.size)        # the pose entries do not depend on the parameters
    nxt, Y = st.output.split(build(st).output(s_next, u_next, P)), st.output.split(y)
    over = ca.norm_2(nxt["position"] - Y["position"]) > caps["linear"] * dt
    if st.orientation:
        over = ca.logic_or(over, _angle(nxt["orientation"], Y["orientation"]) > caps["angular"] * dt)
    return over


@lru_cache(maxsize=8)
def post_function(st: Structure) -> ca.Function:
    """Time scaling (phase stopping, temporal), the safety filter and the lags, in one call.

    Inputs: ``y`` (the step's outputs, computed with τ = τ_nom sigma), the goal ``u``, the
    measured pose ``meas`` (``st.pose``), the previous executed twist ``prev`` (``st.twist``),
    the state after the step ``s_next`` and the goal extrapolated to then ``u_next``, and the
    constants ``c`` (:data:`POST_CONSTANTS`).

    Outputs: the executed twist ``v``, ``w`` (3 each; ``w`` zero without orientation) and
    ``info`` (:data:`POST_INFO`).
    """
    O, G, C, T = st.output, st.goal, POST_CONSTANTS, st.twist
    y, u = ca.SX.sym("y", O.size), ca.SX.sym("u", G.size)
    meas, prev = ca.SX.sym("meas", st.pose.size), ca.SX.sym("prev", T.size)
    s_next, u_next = ca.SX.sym("s_next", st.state.size), ca.SX.sym("u_next", G.size)
    c = ca.SX.sym("c", C.size)
    k = {n: c[C.index(n)] for n in C}
    Y, U, M = O.split(y), G.split(u), st.pose.split(meas)
    lag = ca.norm_2(U["position"] - Y["position"])
    d2 = ca.sumsqr(M["position"] - Y["position"])
    alag = ca.SX(0.0)
    if st.orientation:
        alag = _angle(U["orientation"], Y["orientation"])
        d2 = d2 + (k["rho"] * _angle(M["orientation"], Y["orientation"])) ** 2
    d2 = k["use_measured"] * d2
    sig_ps = 1.0 + k["alpha_ps"] * d2                      # Ijspeert et al. 2013 phase stopping
    mu_ps = k["sigma"] / sig_ps          # velocity scale factor relative to the outputs y
    v, w, fixed_v, fixed_w = _twist_parts(st, y, u)
    caps = {"linear": _cap(k["v_max"], k["a_max_dt"], prev[T["linear"]], sig_ps)}
    mu = _temporal_mu(v, fixed_v, caps["linear"], Y["acceleration"], mu_ps, k["dt"])
    if st.orientation:
        caps["angular"] = _cap(k["w_max"], k["alpha_max_dt"], prev[T["angular"]], sig_ps)
        mu = ca.fmin(mu, _temporal_mu(w, fixed_w, caps["angular"], Y["angular_acceleration"], mu_ps, k["dt"]))
    mu = ca.if_else(k["temporal"], ca.fmax(mu, 1e-6 * mu_ps), mu_ps)
    sig_new = k["sigma"] / mu
    # the twist at sigma_new, then the exact projection onto the bounds
    v_s, w_s = _rescale(v, w, fixed_v, fixed_w, mu)      # = rescaled_twist_function(st)
    twist = {"linear": v_s, "angular": w_s}
    outs, changed, feasible = _project(st, twist, caps, prev, c)
    over = _step_overshoots(st, s_next, u_next, y, caps, k["dt"])
    active = ca.logic_or(changed > 0, k["filter_on"] * over)
    finite = ca.fabs(ca.sum1(ca.vertcat(*outs)) + lag + alag + sig_new + ca.sum1(s_next)) < 1e300
    parts = {"sigma_new": sig_new, "sigma_ps": sig_ps, "lag": lag, "angular_lag": alag,
             "tracking_error": ca.sqrt(d2), "active": active, "feasible": feasible, "finite": finite,
             "cap_w": caps.get("angular", ca.SX(NO_BOUND))}
    return ca.Function("cdmp_plan_post" + _suffix(st), [y, u, meas, prev, s_next, u_next, c],
                       outs + [ca.vertcat(*(parts[n] for n in POST_INFO))])


# --------------------------------------------------------------------------- advancing
@lru_cache(maxsize=8)
def advance_function(st: Structure) -> ca.Function:
    """``(pose, twist, acc, dt) -> (pose after dt at the twist, twist + acc dt)``."""
    Pz, T = st.pose, st.twist
    pose, tw, acc = ca.SX.sym("pose", Pz.size), ca.SX.sym("twist", T.size), ca.SX.sym("acc", T.size)
    dt = ca.SX.sym("dt")
    parts = [pose[Pz["position"]] + dt * tw[T["linear"]]]
    if st.orientation:
        qn = Q.multiply(Q.exp(dt * tw[T["angular"]] / 2), pose[Pz["orientation"]])
        parts.append(qn / ca.sqrt(ca.sumsqr(qn)))
    return ca.Function("cdmp_plan_advance" + _suffix(st), [pose, tw, acc, dt],
                       [ca.vertcat(*parts), tw + dt * acc])


def rk4_decay(h: float) -> float:
    """Factor by which one RK4 step of ``d' = -k d`` scales ``d`` (``h = k dt``).

    τ obeys ``τ' = -γ (τ - τ_a) + τ_a'`` with ``τ_a`` a function of the goal only, so one RK4
    step of the model is affine in τ with this slope at ``h = γ dt`` (parity test against the
    model's ``step`` in tests/test_planner.py).
    """
    return 1.0 - h + h * h / 2.0 - h ** 3 / 6.0 + h ** 4 / 24.0
