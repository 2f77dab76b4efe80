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

Their small input and output vectors have named layouts too (:data:`INTAKE_INFO`,
:data:`POST_CONSTANTS`, :data:`POST_INFO`).
"""

from __future__ import annotations

import copy
from functools import lru_cache

import casadi as ca

from .. import quaternion as Q
from ..model.layout import Layout, Structure
from ..model.symbolic import build
from .filter import braking_end, safe_twist_sx, two_ball_projection_sx

__all__ = ["intake_function", "post_function", "rescaled_twist_function",
           "rk4_decay", "INTAKE_INFO", "POST_CONSTANTS", "POST_INFO", "TEMPORAL_MARGIN", "TRUST_REL"]

#: temporal mode aims this fraction inside each bound (the secant model's error stays inside it,
#: so that the exact filter behind it rarely has to act)
TEMPORAL_MARGIN = 1e-3
#: temporal mode: scales tried (geometric, from the nominal one down to ``sigma_max``) ...
TEMPORAL_GRID = 8
#: ... and bisection steps between the largest feasible one and the next
TEMPORAL_BISECTIONS = 16
#: temporal mode: the DMP's own acceleration is kept within this share of the acceleration bound
TEMPORAL_ACCEL_SHARE = 0.5

#: ``info`` output of :func:`intake_function`: the goal was finite, its quaternion's norm, and
#: how far (m, or quaternion components) it is from the previous goal extrapolated to now.
INTAKE_INFO = Layout([("valid", 1), ("qnorm", 1), ("jump", 1), ("trusted", 1)])
#: ``c`` input of :func:`post_function` (the velocity bounds and ``*_dt`` radii: see
#: :mod:`cdmp.online.filter`; ``NO_BOUND`` for an absent bound).
POST_CONSTANTS = Layout([(n, 1) for n in (
    "sigma", "use_measured", "alpha_ps", "rho", "v_max", "a_max_dt", "j_max_dt2", "w_max", "alpha_max_dt",
    "wj_max_dt2", "temporal", "filter_on", "dt", "sigma_max", "gamma", "look_ahead", "sigma_min",
    "sigma_floor")])
#: ``info`` output of :func:`post_function`.
POST_INFO = Layout([(n, 1) for n in (
    "sigma_new", "sigma_ps", "lag", "angular_lag", "tracking_error", "active", "feasible", "finite")])


def _angle(qa, qb):
    """Rotation angle between two unit quaternions (sign-insensitive), rad."""
    r = Q.multiply(qa, Q.conjugate(qb))
    return 2.0 * ca.atan2(ca.sqrt(ca.sumsqr(r[1:4])), ca.fabs(r[0]))


def _suffix(st: Structure) -> str:
    return "" if st.orientation else "_p"


# --------------------------------------------------------------------------- goal intake
#: A stated goal velocity is trusted when the goal then moved as it said, to within this fraction
#: of the stated displacement (plus :data:`TRUST_ABS`); otherwise it is replaced by zero.
TRUST_REL = 0.25
#: m (and quaternion components): absolute part of the trust test (sensor noise).
TRUST_ABS = 1e-9


@lru_cache(maxsize=8)
def intake_function(st: Structure) -> ca.Function:
    """``(u_raw, u_last, u_ext, u_chk, k) -> (u, u_ext_next, u_chk_next, info)``, ``k = [dt, first]``.

    ``u`` is ``u_raw`` with its quaternion normalised, or, when any entry of ``u_raw`` is not
    finite, ``u_last`` held still (velocities zero). The goal's stated velocities are kept only
    when the goal is where the previous step's statement put it (``u_chk``, the previous goal
    extrapolated at its stated velocities; :data:`TRUST_REL`): a velocity that contradicts the
    goal's observed motion is not trusted and is replaced by zero (the first step is trusted).
    ``u_ext_next`` is ``u`` extrapolated ``dt`` ahead by the model's ``goal_at`` (what the model
    uses), ``u_chk_next`` the same with the stated velocities. ``info`` (:data:`INTAKE_INFO`)
    compares ``u`` with ``u_ext``, the previous goal extrapolated to now.
    """
    G = st.goal
    ur, ul, ue, uc = (ca.SX.sym(n, G.size) for n in ("u_raw", "u_last", "u_ext", "u_chk"))
    kk = ca.SX.sym("k", 2)
    dt, first = kk[0], kk[1]
    valid = 1
    for i in range(G.size):
        valid = valid * (ca.fabs(ur[i]) < 1e300)          # false for NaN and inf
    raw, last, chk = G.split(ur), G.split(ul), G.split(uc)
    good = dict(raw)
    held = {"position": last["position"], "velocity": ca.SX.zeros(3)}
    dpos = ca.norm_2(raw["position"] - chk["position"])
    trusted = dpos <= TRUST_REL * dt * ca.norm_2(chk["velocity"]) + TRUST_ABS
    if st.orientation:
        qn = ca.sqrt(ca.sumsqr(raw["orientation"]))
        good["orientation"] = raw["orientation"] / ca.fmax(qn, 1e-300)
        held.update(orientation=last["orientation"], angular_velocity=ca.SX.zeros(3))
        qg, qc = good["orientation"], chk["orientation"]
        dq = ca.fmin(ca.norm_2(qg - qc), ca.norm_2(qg + qc))
        trusted = ca.logic_and(trusted, dq <= TRUST_REL * dt * ca.norm_2(chk["angular_velocity"]) / 2 + TRUST_ABS)
    else:
        qn = ca.SX(1.0)
    trusted = ca.logic_or(trusted, first)
    stated = ca.vertcat(*(good[k] for k in G))
    untrusted = dict(good, velocity=ca.SX.zeros(3))
    if st.orientation:
        untrusted["angular_velocity"] = ca.SX.zeros(3)
    used = ca.if_else(trusted, stated, ca.vertcat(*(untrusted[k] for k in G)))
    u = ca.if_else(valid, used, ca.vertcat(*(held[k] for k in G)))
    pos = G["position"]
    jump = ca.mmax(ca.fabs(u[pos] - ue[pos]))
    if st.orientation:
        qs = G["orientation"]
        dq = ca.fmin(ca.mmax(ca.fabs(u[qs] - ue[qs])), ca.mmax(ca.fabs(u[qs] + ue[qs])))
        jump = ca.fmax(jump, dq)
    m = build(st)
    ext = m.goal_at(u, dt)
    chk_next = m.goal_at(ca.if_else(valid, stated, u), dt)
    return ca.Function("cdmp_plan_intake" + _suffix(st), [ur, ul, ue, uc, kk],
                       [u, ext, chk_next, ca.vertcat(valid, qn, jump, valid * trusted)])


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


def _scaled(vel, fixed, mu):
    """One part of the twist with every ``1/τ`` term multiplied by ``mu``."""
    return fixed + mu * (vel - fixed)


def _rescale(v, w, fixed_v, fixed_w, mu):
    """The twist with every ``1/τ`` term multiplied by ``mu`` (``w`` None: position only)."""
    return _scaled(v, fixed_v, mu), (ca.SX.zeros(3) if w is None else _scaled(w, fixed_w, mu))


def _twist_parts(st: Structure, y, u):
    """``(v, w, v_fixed, w_fixed)``: the twist in ``y`` and its parts that τ does not scale: the goal
    input's velocities. Exact without a goal filter. With one, the filtered goal's velocity is
    ``gd_f`` (a state), and ``gd_f - g'`` (nonzero while the filter settles) is treated here as part
    of the scaled term, an approximation of the twist at the new
    time scale (the planner tests pass with it; the exact variant was not measured). The bounds do
    not depend on it (the exact projection follows)."""
    Y, U = st.output.split(y), st.goal.split(u)
    if not st.orientation:
        return Y["velocity"], None, U["velocity"], None
    E = Q.multiply(Y["orientation"], Q.conjugate(U["orientation"]))    # q = E * q_g
    return Y["velocity"], Y["angular_velocity"], U["velocity"], Q.rotate(E, U["angular_velocity"])


class _Part:
    """One part (linear or angular) of the twist: its secant, bounds and the filter's pieces."""

    def __init__(self, sec, gap, vel, acc, fixed, bound, r2, r3, prev, dprev, sig_ps, jerk):
        self.sec, self.gap, self.vel, self.acc, self.fixed = sec, gap, vel, acc, fixed
        self.bound, self.r2, self.r3, self.prev, self.dprev, self.jerk = bound, r2, r3, prev, dprev, jerk
        # the braking step (jerk bound): always feasible, so the bound may never drop below it
        nd = ca.norm_2(dprev)
        self.vb = prev + dprev * ca.fmax(0.0, 1.0 - r3 / ca.fmax(nd, 1e-300)) if jerk else prev
        # phase stopping lowers the bound, never faster than the acceleration (jerk) bound allows
        floor = ca.fmax(ca.norm_2(prev) - r2, ca.norm_2(self.vb)) if jerk else ca.norm_2(prev) - r2
        self.cap = ca.fmin(bound, ca.fmax(bound / sig_ps, floor))

    def model(self, mu, dt, gamma):
        """The secant at the velocity scale ``mu`` (relative to this step's): Taylor terms of the
        DMP's pose after the step, the cubic remainder matched to the true secant at ``mu = 1``.

        At τ/mu the DMP's velocity is ``fixed + mu (v - fixed)`` and its acceleration
        ``mu² a + gamma mu (1 - mu) (v - fixed)`` (the τ law's ``-gamma (τ - τ_a)`` acts on the
        raised τ: ``gamma`` is 0 without τ adaptation)."""
        w = self.vel - self.fixed
        rem = self.sec - (self.gap + self.vel + 0.5 * dt * self.acc)
        acc = mu * mu * self.acc + gamma * mu * (1.0 - mu) * w
        return self.gap + _scaled(self.vel, self.fixed, mu) + 0.5 * dt * acc + mu ** 3 * rem

    def feasible(self, v, shrink):
        """Whether ``v`` meets every bound of this part, each radius times ``shrink``."""
        ok = ca.logic_and(ca.norm_2(v) <= self.cap * shrink, ca.norm_2(v - self.prev) <= self.r2 * shrink)
        if self.jerk:
            ok = ca.logic_and(ok, ca.norm_2(v - self.prev - self.dprev) <= self.r3 * shrink)
            ok = ca.logic_and(ok, ca.norm_2(braking_end(v, v - self.prev, self.r3)) <= self.bound * shrink)
        return ok

    def interval(self, shrink):
        """``(lo, hi)``: the scales at which the secant, linearised between ``mu = 0`` and 1,
        lies in this part's velocity, acceleration (and jerk) balls (``lo > hi``: none)."""
        w = self.sec - self.fixed - self.gap
        balls = [(ca.SX.zeros(3), self.cap), (self.prev, self.r2)]
        if self.jerk:
            balls.append((self.prev + self.dprev, self.r3))
        lo, hi = ca.SX(-1e300), ca.SX(1e300)
        a = ca.fmax(ca.sumsqr(w), 1e-300)
        for centre, r in balls:
            d = self.fixed + self.gap - centre
            b = ca.dot(w, d)
            disc = b * b - a * (ca.sumsqr(d) - (r * shrink) ** 2)
            root = ca.sqrt(ca.fmax(disc, 0.0))
            lo = ca.if_else(disc >= 0, ca.fmax(lo, (-b - root) / a), 1e300)
            hi = ca.if_else(disc >= 0, ca.fmin(hi, (-b + root) / a), -1e300)
        return lo, hi

    def filtered(self):
        """The executed part: the secant through the exact filter; ``(v, feasible)``."""
        if self.jerk:
            return safe_twist_sx(self.sec, self.cap, self.prev, self.r2, self.dprev, self.r3, self.bound)
        return two_ball_projection_sx(self.sec, self.cap, self.prev, self.r2)


def _without_jerk(part: _Part) -> _Part:
    """The part with its jerk bound left out (the temporal search's view of it)."""
    q = copy.copy(part)
    q.jerk = False
    return q


def _temporal_mu(parts, mu_ps, mu_lo, dt, gamma):
    """Largest velocity scale ``mu`` in ``[mu_lo, mu_ps]`` found at which every part's (modelled)
    secant meets every bound with the margin :data:`TEMPORAL_MARGIN`.

    The feasible scales form (to the model's accuracy) an interval, which can be narrow (about
    ``a_max dt / |v|`` wide). Its ends are estimated from the secant linearised in ``mu``
    (:meth:`_Part.interval`, intersected over the parts); candidates are ``mu_ps``, points of
    that estimate, and a geometric grid of :data:`TEMPORAL_GRID` scales down to ``mu_lo``, each
    checked on the model; from the largest feasible one, bisection toward ``mu_ps``
    (:data:`TEMPORAL_BISECTIONS`). Without any feasible candidate: the middle of the estimate
    (clipped), and the exact filter then keeps the bounds, leaving the path as little as the
    step allows."""
    shrink = 1.0 - TEMPORAL_MARGIN
    clip = lambda m: ca.fmin(mu_ps, ca.fmax(mu_lo, m))  # noqa: E731

    def ok(mu):
        r = 1
        for p in parts:
            r = ca.logic_and(r, p.feasible(p.model(mu, dt, gamma), shrink))
        return r
    lo, hi = parts[0].interval(shrink)
    for p in parts[1:]:
        l2, h2 = p.interval(shrink)
        lo, hi = ca.fmax(lo, l2), ca.fmin(hi, h2)
    lo, hi = clip(lo), clip(hi)
    est = [lo + f * (hi - lo) for f in (0.5, 0.9, 0.99, 0.999)]
    ratio = (mu_lo / mu_ps) ** (1.0 / (TEMPORAL_GRID - 1))
    cands = [mu_ps] + est + [mu_ps * ratio ** i for i in range(1, TEMPORAL_GRID)]
    best, found = mu_lo, ca.SX(0)
    for m in cands:
        f = ok(m)
        best = ca.if_else(ca.logic_and(f, ca.logic_or(m > best, 1 - found)), m, best)
        found = ca.logic_or(found, f)
    a, b = best, mu_ps
    for _ in range(TEMPORAL_BISECTIONS):
        mid = 0.5 * (a + b)
        s = ok(mid)
        a, b = ca.if_else(s, mid, a), ca.if_else(s, b, mid)
    return ca.if_else(found, a, est[0])


@lru_cache(maxsize=16)
def post_function(st: Structure, jerk: bool = False, temporal: bool = False) -> ca.Function:
    """Time scaling (phase stopping, temporal), the safety filter and the lags, in one call.

    Inputs: ``y`` (the step's outputs, computed with τ = τ_nom sigma), the goal ``u``, the
    measured pose ``meas`` and the executed pose ``pose`` (``st.pose``), the previous executed
    twist ``prev`` and its change over the step before ``dprev`` (``st.twist``), the state after
    the step ``s_next`` and the goal extrapolated to then ``u_next``, and the constants ``c``
    (:data:`POST_CONSTANTS`). ``jerk``: build the jerk-bounded filter; ``temporal``: the time
    scaling of ``filter="temporal"`` (otherwise the constant ``temporal`` is ignored).

    The DMP's *desired* twist is the secant from the executed pose to the DMP's pose after the
    step (``(p_next - p) / dt``, and the rotation vector of ``q_next q⁻¹`` over ``dt``), so
    that, when nothing is filtered, the executed pose after the step is the DMP's to rounding.

    Outputs: the executed twist ``v``, ``w`` (3 each; ``w`` zero without orientation),
    ``info`` (:data:`POST_INFO`), the executed pose after the step (``st.pose``) and the
    reported acceleration ``(twist - prev) / dt`` (``st.twist``).
    """
    O, G, C, T, Pz = st.output, st.goal, POST_CONSTANTS, st.twist, st.pose
    y, u = ca.SX.sym("y", O.size), ca.SX.sym("u", G.size)
    meas, pose = ca.SX.sym("meas", Pz.size), ca.SX.sym("pose", Pz.size)
    prev, dprev = ca.SX.sym("prev", T.size), ca.SX.sym("dprev", T.size)
    s_next, u_next = ca.SX.sym("s_next", st.state.size), ca.SX.sym("u_next", G.size)
    c = ca.SX.sym("c", C.size)
    k = {n: c[C.index(n)] for n in C}
    dt = k["dt"]
    Y, U, M, X = O.split(y), G.split(u), Pz.split(meas), Pz.split(pose)
    P = ca.SX.sym("P", st.params.size)        # the pose entries do not depend on the parameters
    nxt = O.split(build(st).output(s_next, u_next, P))
    lag = ca.norm_2(U["position"] - X["position"])
    d2 = ca.sumsqr(M["position"] - X["position"])
    alag = ca.SX(0.0)
    if st.orientation:
        alag = _angle(U["orientation"], X["orientation"])
        d2 = d2 + (k["rho"] * _angle(M["orientation"], X["orientation"])) ** 2
    d2 = k["use_measured"] * d2
    sig_ps = 1.0 + k["alpha_ps"] * d2                      # Ijspeert et al. 2013 phase stopping
    mu_ps = k["sigma"] / sig_ps          # velocity scale factor relative to the outputs y
    v, w, fixed_v, fixed_w = _twist_parts(st, y, u)
    sec_v = (nxt["position"] - X["position"]) / dt
    gap_v = (Y["position"] - X["position"]) / dt        # the DMP's pose now minus the executed one
    parts = [_Part(sec_v, gap_v, v, Y["acceleration"], fixed_v, k["v_max"], k["a_max_dt"], k["j_max_dt2"],
                   prev[T["linear"]], dprev[T["linear"]], sig_ps, jerk)]
    if st.orientation:
        dq = Q.multiply(nxt["orientation"], Q.conjugate(X["orientation"]))
        sec_w = Q.to_rotation_vector(dq) / dt
        gap_q = Q.to_rotation_vector(Q.multiply(Y["orientation"], Q.conjugate(X["orientation"])))
        parts.append(_Part(sec_w, gap_q / dt, w, Y["angular_acceleration"], fixed_w, k["w_max"], k["alpha_max_dt"],
                           k["wj_max_dt2"], prev[T["angular"]], dprev[T["angular"]], sig_ps, jerk))
    if temporal:
        mu_lo = ca.fmin(mu_ps, k["sigma"] / k["sigma_max"])       # sigma_new <= sigma_max
        # anticipation, without a plan (a moving goal): keep the DMP's own acceleration at the
        # new scale (about mu² |a|) within a fraction of the bound, so that braking toward the
        # goal and curves stay feasible later
        mu_h = mu_ps
        for p in parts:
            mu_h = ca.fmin(mu_h, ca.sqrt(TEMPORAL_ACCEL_SHARE * p.r2 / dt / ca.fmax(ca.norm_2(p.acc), 1e-300)))
        # with a plan of the path ahead (a still goal, :mod:`cdmp.online.look_ahead`): sigma no
        # lower than the plan's sigma_min at this phase, nor than sigma_floor (1 / speed_up) times
        # phase stopping's sigma; below 1 (faster than the time scale) only with speed_up > 1
        mu_p = k["sigma"] / ca.fmax(k["sigma_min"], k["sigma_floor"] * sig_ps)
        mu_a = ca.fmax(ca.if_else(k["look_ahead"], mu_p, mu_h), mu_lo)
        # the search leaves a jerk bound to the exact filter behind it (a greedy per-step choice
        # of the scale under a jerk bound can drive itself into a corner; see docs/planner.md)
        mu_t = _temporal_mu([_without_jerk(p) for p in parts], mu_a, mu_lo, dt, k["gamma"])
        mu = ca.if_else(k["temporal"], mu_t, mu_ps)
    else:
        mu = mu_ps
    sig_new = k["sigma"] / mu
    outs, changed, feasible = [], 0, 1.0
    for p in parts:
        e, f = p.filtered()
        e = ca.if_else(k["filter_on"], e, p.sec)
        changed = changed + ca.sum1(ca.fabs(e - p.sec))
        feasible = feasible * ca.if_else(k["filter_on"], f, 1.0)
        outs.append(e)
    if not st.orientation:
        outs.append(ca.SX.zeros(3))
    active = changed > 0
    finite = ca.fabs(ca.sum1(ca.vertcat(*outs)) + lag + alag + sig_new + ca.sum1(s_next)) < 1e300
    info = {"sigma_new": sig_new, "sigma_ps": sig_ps, "lag": lag, "angular_lag": alag,
            "tracking_error": ca.sqrt(d2), "active": active, "feasible": feasible, "finite": finite}
    # the reported acceleration, the backward difference of the executed twist
    acc = ca.vertcat(*[(o - prev[T[n]]) / dt for o, n in zip(outs, ("linear", "angular")) if n in T])
    return ca.Function("cdmp_plan_post" + _suffix(st) + ("_j" if jerk else "") + ("_t" if temporal else ""),
                       [y, u, meas, pose, prev, dprev, s_next, u_next, c],
                       outs + [ca.vertcat(*(info[n] for n in POST_INFO)), _advanced(st, X, outs, dt), acc])


def _advanced(st: Structure, X: dict, outs: list, dt):
    """The executed pose after the step at the executed twist ``outs``: ``p + dt v`` and
    ``exp(dt w / 2) q`` (normalised), the executed-reference contract of
    :class:`~cdmp.online.planner.Planner`."""
    parts = [X["position"] + dt * outs[0]]
    if st.orientation:
        qn = Q.multiply(Q.exp(dt * outs[1] / 2), X["orientation"])
        parts.append(qn / ca.sqrt(ca.sumsqr(qn)))
    return ca.vertcat(*parts)


def rk4_decay(h: float) -> float:
    """Factor by which one RK4 step of ``d' = -k d`` scales ``d`` (``h = k dt``).

    τ obeys ``τ' = -γ (τ - τ_a) + τ_a'`` with ``τ_a`` a function of the goal only, so one RK4
    step of the model is affine in τ with this slope at ``h = γ dt`` (parity test against the
    model's ``step`` in tests/test_planner.py).
    """
    return 1.0 - h + h * h / 2.0 - h ** 3 / 6.0 + h ** 4 / 24.0
