"""Constrained fitting: DMP weights whose generated velocities stay within bounds (``method="nlp"``).

Problem (DESIGN §1, "Weight fitting")::

    min_W   J_f(W) + mu J_traj(W)                      (paper eq. 29 + optional trajectory error)
    s.t.    |p'(t_k; W, s)|    <= v_max                for every grid sample t_k and scenario s
            |omega(t_k; W, s)| <= omega_max            (and the optional acceleration bounds)

with ``J_f = (|Phi W^T - F|^2 + lambda |W|^2) / |F|^2`` the ridge-regularised forcing-term error
relative to the lstsq targets ``F`` (:func:`cdmp.dmp.forcing_targets`, ``Phi`` =
:meth:`~cdmp.CompositeDMP.basis_matrix`), minimised exactly by the lstsq weights when no bound
is active. ``J_traj`` is the mean squared position error (m², relative to the demonstrated
squared displacement) and log-orientation error of the nominal rollout against the time-scaled
demonstration. The scenarios are the nominal task (demonstrated start and goal at
``time_scale``) plus every vertex and sample of the :class:`~cdmp.Envelope`.

How the rollout enters
----------------------
The constraints are the model's own symbolic RK4 ``step`` (:mod:`cdmp.model`) iterated over a
grid of spacing ``dt`` for ``horizon * tau`` seconds. :func:`affine_structure` proves from the
symbolic step (structural sparsity of its second derivatives) that phase and tau do not depend
on the weights or the DMP errors and that the state update is *affine* in ``[e, z, W]``. The
state at every grid sample is then exactly ``s_k(W) = s_k(W0) + A_k (W - W0)``, with the
sensitivities ``A_{k+1} = M_k A_k + B_k`` from the step Jacobians ``M_k = ds'/ds``,
``B_k = ds'/dW`` (one mapped CasADi evaluation and a NumPy recursion). So:

- the **position part is linear** in ``W_p`` (fixed or goal-driven tau alike): a convex QP with
  the Euclidean norm constraints imposed by outer-approximation cuts (Kelley's cutting planes:
  ``d^T v_k <= v_max`` with ``d`` the current direction of ``v_k``, added at the local maxima in
  time of ``|v_k|`` near or above the bound), each QP solved by OSQP in whitened variables and
  then made exact by active-set steps on the KKT system of OSQP's active cuts, until no sample
  violates its bound by more than ``tol`` relative: the solution is the optimum of the
  norm-constrained problem, not of a polyhedral approximation. (Near degenerate optima, e.g.
  a bound just above the smallest feasible peak, Kelley's method converges slowly: after 30
  rounds the position part falls back to IPOPT, recorded in ``fit_info``);
- the **orientation part** is nonlinear only through the output map
  ``omega = omega(e_o, e_o', omega_g)``: an NLP in ``W_o`` (IPOPT via ``casadi.nlpsol``,
  warm-started from lstsq) whose constraints evaluate the symbolic ``output`` function of the
  orientation states, which are lifted as variables tied to ``W_o`` by the affine rollout (so
  the Lagrangian Hessian is block-sparse), on the grid samples whose bounded quantity exceeds
  90 % of its bound (re-solved with every violating sample until none violates). Position and
  orientation weights are decoupled (also checked symbolically), so solving the two parts
  separately is solving the joint problem.

``solver="ipopt"`` solves the position part with IPOPT too (the QP-vs-NLP test).

Between grid samples
--------------------
For a C² velocity ``v(t)`` on ``[t_k, t_k + h]``, ``|v(t) - l(t)| <= h²/8 max|v''|`` with ``l``
the linear interpolant of the samples, and ``|l(t)| <= max(|v_k|, |v_{k+1}|)``, so
``|v(t)| <= max_k |v_k| + h²/8 max|v''|``. The bound imposed at the grid samples is
``v_max - margin`` with ``margin = 2 h²/8 max|v''| + 2 eps_rk4`` (``v'' = p'''`` estimated on a
dense rollout of the warm start, ``eps_rk4`` the measured grid-vs-dense integration
difference; factor 2 for the change of weights). After solving, every constraint scenario is
rolled out at ``verify_dt`` (default ``dt/10``); if a bound is exceeded anywhere (the margin
estimate was too small) the imposed bound is tightened by the excess and the problem solved
again; after ``max_refinements`` tries :class:`~cdmp.SolverError` is raised. Weights that
violate a bound are never returned.

Infeasible limits
-----------------
When the solver reports infeasibility, the smallest achievable peak of each limit is computed
(minimise ``s`` subject to ``|v_k| <= s`` over the same rollouts) and
:class:`~cdmp.InfeasibleLimitsError` says it, plus the time scale at which the requested bound
becomes feasible: velocities of a static-goal DMP scale exactly as ``1/tau ∝ 1/time_scale``
(accelerations as ``1/time_scale²``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .. import quaternion as Q
from ..errors import InfeasibleLimitsError, InvalidParameterError, SolverError
from ..limits import Envelope, Limits
from ..model.layout import OUTPUT_NAMES, Structure
from ..model.symbolic import build

__all__ = ["fit_constrained", "affine_structure", "AffineRollout", "affine_rollout", "scenarios",
           "dense_peaks", "LIMIT_OUTPUTS"]

#: Limit name -> trajectory output it bounds.
LIMIT_OUTPUTS = {"linear_velocity": "velocity", "angular_velocity": "angular_velocity",
                 "linear_acceleration": "acceleration", "angular_acceleration": "angular_acceleration"}
POSITION_LIMITS = ("linear_velocity", "linear_acceleration")
ORIENTATION_LIMITS = ("angular_velocity", "angular_acceleration")
UNITS = {"linear_velocity": "m/s", "angular_velocity": "rad/s", "linear_acceleration": "m/s²",
         "angular_acceleration": "rad/s²"}
#: Time-derivative order of each limit's quantity (velocity 1, acceleration 2): how it scales
#: with the time scale.
ORDER = {"linear_velocity": 1, "angular_velocity": 1, "linear_acceleration": 2, "angular_acceleration": 2}
#: Relative tolerance of the dense verification (a peak above ``bound * (1 + VERIFY_RTOL)`` fails).
VERIFY_RTOL = 1e-9
#: Cuts are added at the local maxima (in time) of a bounded quantity above ``(1 - CUT_NEAR)``
#: times its bound (violating or nearly active samples).
CUT_NEAR = 1e-3


# =========================================================================== structure
@lru_cache(maxsize=16)
def affine_structure(st: Structure) -> dict:
    """What the symbolic RK4 step proves about the dependence on the weights.

    Returns
    -------
    dict of bools: ``phase_tau_free`` (x and tau do not depend on ``e, z, W``),
    ``state_affine`` (the state update is affine in ``[e, z, W]``), ``decoupled`` (position
    states/outputs do not depend on orientation states/weights and vice versa),
    ``position_affine`` (position outputs affine: the position part is a QP),
    ``orientation_affine`` (orientation outputs affine; False: the orientation part is an NLP),
    ``init_free`` (the initial state does not depend on the weights).
    """
    sym = build(st)
    L = sym.layout
    N = st.n_basis
    s = ca.SX.sym("s", st.n_state)
    u = ca.SX.sym("u", st.n_goal)
    dt = ca.SX.sym("dt")
    P = ca.SX.sym("P", L.size)
    s_next, y = sym.step(s, u, dt, P)
    a, b = L.span("w_p")
    wp = P[a:b]
    zp = ca.vertcat(s[2:8], wp)
    names = OUTPUT_NAMES(st.orientation)
    prow = list(range(*names["position"])) + list(range(*names["velocity"])) + list(range(*names["acceleration"]))
    if st.orientation:
        ao, bo = L.span("w_o")
        wo = P[ao:bo]
        zo = ca.vertcat(s[8:14], wo)
        z = ca.vertcat(zp, zo)
        orow = [r for k in ("orientation", "angular_velocity", "angular_acceleration") for r in range(*names[k])]
    else:
        zo = None
        z = zp
        orow = []

    def affine(expr, var):
        return not ca.depends_on(ca.jacobian(expr, var), z)

    yp = ca.vertcat(*[y[r] for r in prow])
    info = {"phase_tau_free": not ca.depends_on(ca.vertcat(s_next[0:2], y[names["tau"][0]], y[names["phase"][0]]), z),
            "state_affine": affine(s_next[2:], z),
            "position_affine": affine(yp, z)}
    if st.orientation:
        yo = ca.vertcat(*[y[r] for r in orow])
        info["decoupled"] = (not ca.depends_on(ca.vertcat(s_next[2:8], yp), zo)
                             and not ca.depends_on(ca.vertcat(s_next[8:14], yo), zp))
        info["orientation_affine"] = affine(yo, z)
    else:
        info["decoupled"] = True
        info["orientation_affine"] = True
    pose = ca.SX.sym("pose", 7 if st.orientation else 3)
    twist = ca.SX.sym("twist", 6 if st.orientation else 3)
    w_all = P[a:(L.span("w_o")[1] if st.orientation else b)]
    info["init_free"] = not ca.depends_on(sym.init_state(pose, twist, u, P), w_all)
    return info


@lru_cache(maxsize=16)
def _step_jacobians(st: Structure) -> ca.Function:
    """(s, u, dt, P) -> (M = ds'/ds, B = ds'/dW, C = dy/ds, D = dy/dW), W = [w_p; w_o]."""
    sym = build(st)
    L = sym.layout
    s = ca.SX.sym("s", st.n_state)
    u = ca.SX.sym("u", st.n_goal)
    dt = ca.SX.sym("dt")
    P = ca.SX.sym("P", L.size)
    s_next, y = sym.step(s, u, dt, P)
    a = L.span("w_p")[0]
    b = L.span("w_o")[1] if st.orientation else L.span("w_p")[1]
    JP_s = ca.jacobian(s_next, P)[:, a:b]
    JP_y = ca.jacobian(y, P)[:, a:b]
    return ca.Function("cdmp_step_jac", [s, u, dt, P],
                       [ca.densify(ca.jacobian(s_next, s)), ca.densify(JP_s),
                        ca.densify(ca.jacobian(y, s)), ca.densify(JP_y)])


@lru_cache(maxsize=16)
def _step_jacobians_chunk(st: Structure):
    """:func:`_step_jacobians` mapped over a rollout chunk, compiled (cached on disk)."""
    from ..model.compiled import compile_function
    from ..model.primitive import CHUNK
    return compile_function(_step_jacobians(st).map("cdmp_step_jac_map", "serial", CHUNK, [2, 3], []))


# =========================================================================== scenarios
def scenarios(model, time_scale=1.0, envelope: Envelope | None = None) -> list[dict]:
    """Constraint scenarios: the nominal task first, then the envelope's vertices and samples.

    Each is a dict with ``start_position``, ``goal_position`` (3,) m, ``time_scale`` and
    optionally ``start_orientation``, ``goal_orientation`` (4,) wxyz, and ``name``.
    """
    out = [{"name": "nominal", "start_position": model.start_position, "goal_position": model.goal_position,
            "time_scale": float(time_scale)}]
    if envelope is not None:
        for i, v in enumerate(envelope.vertices(model.start_position, model.goal_position)):
            out.append({**v, "name": f"vertex{i}"})
        for i, v in enumerate(envelope.samples):
            d = {"start_position": model.start_position, "goal_position": model.goal_position,
                 "time_scale": float(time_scale), **v, "name": f"sample{i}"}
            out.append(d)
    for d in out:
        k = float(d["time_scale"])
        if not np.isfinite(k) or k <= 0:
            raise InvalidParameterError(f"scenario {d['name']}: time_scale must be > 0, got {k}")
        if d.get("goal_velocity") is not None and np.any(np.asarray(d["goal_velocity"]) != 0):
            raise InvalidParameterError(
                f"scenario {d['name']}: moving goals are not supported by constrained fitting; "
                "use the safety filter (cdmp.Planner) for moving goals")
    return out


def _scenario_inputs(model, scen):
    ori = model.has_orientation
    p0 = np.asarray(scen.get("start_position", model.start_position), float).reshape(3)
    g = np.asarray(scen.get("goal_position", model.goal_position), float).reshape(3)
    q0 = qg = None
    if ori:
        q0 = np.asarray(scen.get("start_orientation", model.start_orientation), float).reshape(4)
        qg = np.asarray(scen.get("goal_orientation", model.goal_orientation), float).reshape(4)
        q0, qg = q0 / np.linalg.norm(q0), qg / np.linalg.norm(qg)
    return p0, g, q0, qg, float(scen["time_scale"])


def _rollout_kwargs(model, scen):
    p0, g, q0, qg, k = _scenario_inputs(model, scen)
    kw = dict(start_position=p0, goal_position=g, time_scale=k)
    if model.has_orientation:
        kw.update(start_orientation=q0, goal_orientation=qg)
    return kw


# =========================================================================== affine rollout
@dataclass
class AffineRollout:
    """The grid rollout of one scenario as an exact affine function of the weights.

    Attributes
    ----------
    scenario : dict; t : (K,) s, grid times; dt : s
    U : (n_goal, K) goal inputs; P : (n_P,) parameter vector at the base weights ``W0``
    w0 : (6N,) or (3N,) base weights ``[w_p; w_o]`` (axis-major)
    S0, Y0 : (n_state, K), (n_out, K) states and outputs at ``W0``
    Gp : (K, 9, 3N) d[position; velocity; acceleration]/dw_p at every sample
    Ao : (K, 6, 3N) d[e_o; z_o]/dw_o at every sample (None without orientation)
    """

    scenario: dict
    t: np.ndarray
    dt: float
    U: np.ndarray
    P: np.ndarray
    w0: np.ndarray
    S0: np.ndarray
    Y0: np.ndarray
    Gp: np.ndarray
    Ao: np.ndarray | None

    @property
    def K(self) -> int:
        return self.t.size

    def position_outputs(self, w_p) -> np.ndarray:
        """(K, 9) ``[p, p', p'']`` at weights ``w_p`` (3N,)."""
        n = self.Gp.shape[2]
        base = np.vstack([self.Y0[0:9]]).T
        return base + self.Gp @ (np.asarray(w_p, float) - self.w0[:n])


def _grid_states(model, P, s0, U, dt):
    """States s_0..s_{K-1} and outputs at them, with the compiled rollout chunk."""
    Y, _, S = model.roll(s0, U, dt, P, states=True)
    return S, Y


def affine_rollout(model, scen: dict, dt: float, horizon: float) -> AffineRollout:
    """Grid rollout of ``scen`` over ``horizon * tau`` seconds as an affine map of the weights.

    Uses the symbolic step: the states at ``W0`` from the compiled rollout, the step
    Jacobians from one mapped CasADi call, the sensitivities by ``A_{k+1} = M_k A_k + B_k``.
    """
    st = model.structure
    ori = st.orientation
    N = st.n_basis
    p0, g, q0, qg, k = _scenario_inputs(model, scen)
    P = model.param_vector(p0, q0, k)
    pose0 = p0 if not ori else np.concatenate([p0, q0])
    twist0 = np.zeros(6 if ori else 3)
    z3 = np.zeros(3)
    U1 = model.goal_sequence(np.zeros(1), g, qg, z3, z3 if ori else None, None, dt)
    (s0,) = model.compiled("init_state")(pose0, twist0, U1[:, 0], P)
    tau0 = float(np.ravel(s0)[1])
    K = int(math.ceil(horizon * tau0 / dt)) + 1
    t = np.arange(K) * dt
    U = model.goal_sequence(t, g, qg, z3, z3 if ori else None, None, dt)
    S, Y = _grid_states(model, P, s0, U, dt)
    jac = _step_jacobians_chunk(st)
    from ..model.primitive import CHUNK
    parts = [[], [], [], []]
    for a in range(0, K, CHUNK):
        b = min(a + CHUNK, K)
        Sc, Uc = S[:, a:b], U[:, a:b]
        if b - a < CHUNK:
            pad = CHUNK - (b - a)
            Sc = np.concatenate([Sc, np.repeat(Sc[:, -1:], pad, axis=1)], axis=1)
            Uc = np.concatenate([Uc, np.repeat(Uc[:, -1:], pad, axis=1)], axis=1)
        for lst, v in zip(parts, jac(Sc, Uc, dt, P)):
            w_ = v.shape[1] // CHUNK
            lst.append(v[:, : (b - a) * w_])
    M, B, C, D = (np.hstack(p) for p in parts)
    ns, ny, nw = st.n_state, st.n_out, B.shape[1] // K
    M = M.reshape(ns, K, ns).transpose(1, 0, 2)
    B = B.reshape(ns, K, nw).transpose(1, 0, 2)
    C = C.reshape(ny, K, ns).transpose(1, 0, 2)
    D = D.reshape(ny, K, nw).transpose(1, 0, 2)
    n = 3 * N
    Gp = np.empty((K, 9, n))
    Ao = np.empty((K, 6, n)) if ori else None
    A = np.zeros((ns, nw))
    for i in range(K):
        Gp[i] = C[i, 0:9] @ A[:, :n] + D[i, 0:9, :n]
        if ori:
            Ao[i] = A[8:14, n:]
        A = M[i] @ A + B[i]
    w0 = np.concatenate([model.weights_position.ravel()]
                        + ([model.weights_orientation.ravel()] if ori else []))
    return AffineRollout(dict(scen), t, float(dt), U, P, w0, S, Y, Gp, Ao)


# =========================================================================== verification
def dense_peaks(model, scen: dict, duration: float, dt: float, names=None, norm="euclidean"):
    """Peaks of the bounded quantities on a rollout of ``scen`` at spacing ``dt``.

    ``norm``: ``"euclidean"`` (peak of ``|y|``) or ``"box"`` (peak of ``max_i |y_i|``).
    Returns ``({limit name: peak}, trajectory)``.
    """
    tr = model.rollout(duration=duration, dt=dt, **_rollout_kwargs(model, scen))
    out = {}
    for name in (names or LIMIT_OUTPUTS):
        v = getattr(tr, LIMIT_OUTPUTS[name])
        if v is not None:
            out[name] = float(np.linalg.norm(v, axis=1).max() if norm == "euclidean" else np.abs(v).max())
    return out, tr


def _margins(ar: AffineRollout, tr, names, factor=10):
    """Grid-to-continuous margin per limit: 2 (h²/8 max|y''| + eps_rk4)."""
    sl = OUTPUT_NAMES(ar.Ao is not None)
    out = {}
    h = ar.dt
    for name in names:
        key = LIMIT_OUTPUTS[name]
        y = getattr(tr, key)
        dtv = tr.t[1] - tr.t[0]
        ypp = np.gradient(np.gradient(y, dtv, axis=0), dtv, axis=0)
        a, b = sl[key]
        yg = ar.Y0[a:b].T
        m = min(yg.shape[0], (y.shape[0] - 1) // factor + 1)
        eps = np.linalg.norm(yg[:m] - y[::factor][:m], axis=1).max()
        out[name] = 2.0 * (h * h / 8.0 * float(np.linalg.norm(ypp, axis=1).max()) + float(eps))
    return out


# =========================================================================== objective
def _forcing_objective(model, demo, ridge):
    """Quadratic forcing-term objective per part: (H (N,N), PhiTF (N,3), FtF, scale)."""
    from .targets import forcing_targets
    x, F_p, F_o = forcing_targets(model, demo)
    Phi = model.basis_matrix(x)
    A = Phi.T @ Phi
    lam = ridge * np.trace(A) / A.shape[0]
    H = A + lam * np.eye(A.shape[0])
    parts = {"position": F_p}
    if F_o is not None:
        parts["orientation"] = F_o
    out = {}
    for k, F in parts.items():
        scale = max(float(np.sum(F * F)), 1e-300)
        out[k] = (H, Phi.T @ F, float(np.sum(F * F)), scale)
    return out


def _quad_forcing(obj):
    """J(w) = (sum_i w_i^T H w_i - 2 w_i^T b_i + F^TF)/scale as (Hq (3N,3N), q (3N,), c)."""
    H, PtF, FtF, scale = obj
    Hq = np.kron(np.eye(3), H) / scale
    q = -PtF.T.ravel() / scale
    return Hq, q, FtF / scale      # J = w^T Hq w + 2 q^T w + c


def _demo_at(demo, t):
    """Demonstrated positions (and log-errors to the goal) at demo times ``t`` (clamped)."""
    td = demo.t - demo.t[0]
    tt = np.clip(t, 0, td[-1])
    p = np.stack([np.interp(tt, td, demo.position[:, i]) for i in range(3)], axis=1)
    eo = None
    if demo.has_orientation:
        e, _, _ = demo.orientation_error()
        eo = np.stack([np.interp(tt, td, e[:, i]) for i in range(3)], axis=1)
    return p, eo


# =========================================================================== position: QP
def _position_blocks(ars, name, n):
    rows = slice(3, 6) if name == "linear_velocity" else slice(6, 9)
    out = []
    for ar in ars:
        c = ar.Y0[rows].T - ar.Gp[:, rows] @ ar.w0[:n]         # v = c + G w
        out.append((c, np.ascontiguousarray(ar.Gp[:, rows])))
    return out


def _osqp_solve(Hq, q, rows, ubs, w_start, eps):
    """OSQP on ``min w^T Hq w + 2 q^T w, rows w <= ubs`` in whitened variables ``z = L^T w``
    (``Hq = L L^T``), where the objective is isotropic and OSQP converges fast and accurately.
    Returns (w, result)."""
    import osqp
    n = Hq.shape[0]
    sc = 1.0 / max(float(np.max(np.diag(Hq))), 1e-300)     # objective scaling (same minimiser)
    L = np.linalg.cholesky(sc * Hq)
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
    solver.setup(Pm, qq, Am, l, u, verbose=False, eps_abs=eps, eps_rel=eps, max_iter=4000,
                 polishing=True, polish_refine_iter=10, warm_starting=True, adaptive_rho=True)
    solver.warm_start(x=L.T @ w_start)
    res = solver.solve(raise_error=False)
    w = None if res.x is None else Linv_T @ np.asarray(res.x, float)
    return w, res


def _local_maxima(y, above):
    """Indices of the local maxima of ``y`` (K,) that exceed ``above`` (plateaus: every sample)."""
    yp = np.concatenate([[-np.inf], y, [-np.inf]])
    m = (y >= yp[:-2]) & (y >= yp[2:]) & (y > above)
    return np.nonzero(m)[0]


def _kkt_polish(Hq, q, A, u, w, y, max_iter=50, act0=None):
    """Exact minimiser on the active cuts (primal active-set steps from OSQP's active set).

    ``min w^T Hq w + 2 q^T w  s.t.  A w <= u``. Accepted only when it is a KKT point of the cut
    QP (multipliers >= 0, all cuts satisfied); otherwise OSQP's ``w`` is kept.
    ``act0``: initial active set (default: from OSQP's slacks and multipliers).
    Returns (w, accepted, active set).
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


def _ldp_solve(L, Hq, q, A, u):
    """Exact solution of ``min w^T Hq w + 2 q^T w  s.t.  A w <= u`` (Lawson & Hanson's LDP).

    With ``Hq / c = L L^T`` (c = max diag), ``z = L^T w``, ``z0 = -L^-1 q / c`` the problem is
    ``min |z - z0|^2  s.t.  (A L^-T) z <= u``, i.e. the least-distance program
    ``min |x|^2  s.t.  G x >= h`` with ``x = z - z0``, ``G = -A L^-T``, ``h = A L^-T z0 - u``,
    solved by one NNLS: ``min |E mu - f|, mu >= 0``, ``E = [G^T; h^T]``, ``f = e_{n+1}``;
    ``x = -r[:n] / r[n]`` with ``r = E mu - f`` (``r = 0``: infeasible). Returns (w, ok).
    """
    from scipy.optimize import nnls
    from scipy.linalg import solve_triangular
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
    except RuntimeError:
        return None, False
    r = E @ mu - f
    if abs(r[-1]) < 1e-12:
        return None, False                                  # infeasible (or degenerate)
    x = -r[:n] / r[-1]
    w = solve_triangular(L.T, x + z0, lower=False)
    viol = (A @ w - u) / np.maximum(np.linalg.norm(A, axis=1), 1e-300)
    ok = bool(np.isfinite(w).all() and viol.max() <= 1e-10 * max(1.0, float(np.abs(w).max())))
    return w, ok


def _solve_position_qp(Hq, q, blocks, bounds, w0, norm, tol, max_rounds=30, eps=1e-6):
    """Cutting-plane QP: exact Euclidean (or per-axis) bounds on the affine rollouts.

    Returns (w, info dict). Raises _Infeasible on primal infeasibility.
    """
    rows, ubs = [], []
    seen = {}
    w = np.array(w0, float)
    iters = 0
    status = "solved"
    polish = None
    exact = False
    last_active, warm, n_osqp = [], 0, 0
    Lw = np.linalg.cholesky(Hq / max(float(np.max(np.diag(Hq))), 1e-300))
    for rnd in range(max_rounds):
        worst = 0.0
        n_new = 0
        for name, blist in blocks.items():
            bnd = bounds[name]
            for si, (c, G) in enumerate(blist):
                v = c + G @ w                                   # (K, 3)
                if norm == "euclidean":
                    spd = np.linalg.norm(v, axis=1)
                    worst = max(worst, float(spd.max() / bnd - 1.0))
                    for k in _local_maxima(spd, bnd * (1.0 - CUT_NEAR)):
                        d = v[k] / spd[k]
                        key = (name, si, int(k))
                        prev = seen.get(key)
                        if prev is not None and min(float(d @ pd) for pd in prev) > 1.0 - 1e-14 \
                                and spd[k] <= bnd * (1 + tol):
                            continue
                        if prev is not None and spd[k] <= bnd * (1 + tol):
                            continue
                        seen.setdefault(key, []).append(d)
                        rows.append(d @ G[k] / bnd)
                        ubs.append((bnd - d @ c[k]) / bnd)
                        n_new += 1
                else:
                    worst = max(worst, float(np.abs(v).max() / bnd - 1.0))
                    for k, j in [(k, j) for j in range(3)
                                 for k in _local_maxima(np.abs(v[:, j]), bnd * (1.0 - CUT_NEAR))]:
                        sgn = 1.0 if v[k, j] > 0 else -1.0
                        key = (name, si, int(k), int(j), sgn)
                        if key in seen:
                            continue
                        seen[key] = True
                        rows.append(sgn * G[k, j] / bnd)
                        ubs.append((bnd - sgn * c[k, j]) / bnd)
                        n_new += 1
        if worst <= tol and (rnd > 0 or not rows):
            if not rows:        # no bound active: the unconstrained optimum (exact)
                status, exact = "no active bound", True
            return w, {"status": status, "iterations": iters, "rounds": rnd, "cuts": len(rows),
                       "osqp_solves": n_osqp, "exact_updates": warm, "polish": polish,
                       "exact": exact}
        if n_new == 0 and worst > tol:
            raise SolverError(f"cutting-plane QP stalled with a relative violation of {worst:.3g}",
                              status="stalled")
        if rnd > 0:
            # later rounds: the cut QP exactly, as a least-distance problem by Lawson-Hanson NNLS
            # (a finite active-set method); OSQP again only if that fails numerically
            w_try, ok = _ldp_solve(Lw, Hq, q, np.vstack(rows), np.asarray(ubs))
            if ok:
                w, warm, exact = w_try, warm + 1, True
                continue
        w_new, res = _osqp_solve(Hq, q, rows, ubs, w, eps=eps)
        n_osqp += 1
        status = res.info.status
        iters += int(res.info.iter)
        polish = int(res.info.status_polish)
        if "infeasible" in status.lower():
            raise _Infeasible(status)
        if (status not in ("solved", "solved inaccurate", "maximum iterations reached")
                or w_new is None or not np.isfinite(w_new).all()):
            raise SolverError(f"OSQP failed on the position QP: status {status!r}", status=status)
        w, exact, last_active = _kkt_polish(Hq, q, np.vstack(rows), np.asarray(ubs), w_new,
                                            None if res.y is None else np.asarray(res.y, float))
        if not exact:
            w_try, ok = _ldp_solve(Lw, Hq, q, np.vstack(rows), np.asarray(ubs))
            if ok:
                w, exact = w_try, True
    if worst <= 1e-5:       # Kelley's slow tail near degenerate optima: the dense verification decides
        return w, {"status": f"cut tolerance {worst:.2g}", "iterations": iters, "rounds": max_rounds,
                   "cuts": len(rows), "osqp_solves": n_osqp, "exact_updates": warm, "polish": polish,
                   "exact": exact}
    raise SolverError(f"cutting-plane QP did not converge in {max_rounds} rounds "
                      f"(relative violation {worst:.3g})", status="max_rounds")


class _Infeasible(Exception):
    def __init__(self, status):
        super().__init__(status)
        self.status = status


# =========================================================================== NLP (IPOPT)
def _ipopt(x, f, g, ubg, x0, lbg=None, max_iter=500, tol=1e-12, extra=None):
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.max_iter": int(max_iter), "ipopt.tol": tol, "ipopt.constr_viol_tol": 1e-10,
            "ipopt.acceptable_tol": 1e-8, "ipopt.mu_strategy": "adaptive"}
    opts.update(extra or {})
    solver = ca.nlpsol("cdmp_fit", "ipopt", {"x": x, "f": f, "g": g}, opts)
    lbg = -np.inf * np.ones(np.shape(ubg)) if lbg is None else lbg
    try:
        r = solver(x0=x0, lbg=lbg, ubg=ubg)
    except RuntimeError as e:
        raise SolverError(f"IPOPT raised: {e}", status="exception") from e
    st = solver.stats()
    return np.asarray(r["x"]).ravel(), st


def _position_exprs(w, blocks):
    """MX (3, K) per block from the affine data: v = c + G w."""
    out = {}
    for name, blist in blocks.items():
        out[name] = [ca.DM(c.T) + ca.reshape(ca.mtimes(ca.DM(G.reshape(-1, G.shape[2])), w), 3, c.shape[0])
                     for c, G in blist]
    return out


class _OrientationNLP:
    """The orientation part as an NLP with lifted states and constraint screening.

    Decision variables: ``w_o`` (3N) and, for the screened samples ``k`` of each scenario,
    the orientation states ``y_k = [e_o; z_o]`` (6), tied to the weights by the exact affine
    rollout ``y_k = y_k(W0) + A_k (w_o - w_o0)`` (linear equality constraints). The bounded
    outputs are the model's symbolic ``output`` function of ``y_k`` (mapped), so the Lagrangian
    Hessian is block-sparse and cheap. Screening: the samples whose bounded quantities exceed
    ``screen`` times the bound at the current weights, plus every sample violating the bound
    after a solve (re-solved, warm-started, until no grid sample violates).
    """

    #: lift the orientation states as variables (block-sparse Hessian; ~3x faster than
    #: substituting the affine map, measured on the pouring task)
    lifted = True

    def __init__(self, model, ars, names, w_sym, J, norm):
        self.model, self.ars, self.names, self.w, self.J, self.norm = model, ars, names, w_sym, J, norm
        sym = model.symbolic
        L = sym.layout
        self.ao, self.bo = L.span("w_o")
        self.n = self.bo - self.ao
        self.sl = OUTPUT_NAMES(True)
        self.output = sym.output
        st = model.structure
        y6, s8 = ca.SX.sym("y6", 6), ca.SX.sym("s8", 8)
        u = ca.SX.sym("u", st.n_goal)
        wv = ca.SX.sym("w", self.n)
        Pr = ca.SX.sym("Pr", L.size - self.n)
        P = ca.vertcat(Pr[:self.ao], wv, Pr[self.ao:])
        y = sym.output(ca.vertcat(s8, y6), u, P)
        rows, self.rows = [], {}
        for nm in names:
            a, b = self.sl[LIMIT_OUTPUTS[nm]]
            self.rows[nm] = (len(rows), len(rows) + b - a)
            rows += list(range(a, b))
        yo = ca.vertcat(*[y[r] for r in rows])
        self.uses_w = bool(ca.depends_on(yo, wv))
        # bounded orientation outputs from (y6, s8, u, w_o, P without w_o): small Hessian blocks
        self.fo = ca.Function("cdmp_ori_out", [y6, s8, u, wv, Pr], [yo])

    def _P(self, ar, w):
        return (ca.vertcat(ca.DM(ar.P[:self.ao]), w, ca.DM(ar.P[self.bo:])) if isinstance(w, ca.MX)
                else np.concatenate([ar.P[:self.ao], w, ar.P[self.bo:]]))

    def values(self, w) -> list:
        """Per scenario: {limit name: (K,) norms (or per-axis max abs)} at weights ``w``."""
        out = []
        for ar in self.ars:
            S = ar.S0.copy()
            S[8:14] += (ar.Ao @ (w - ar.w0[self.n:])).T
            Y = np.asarray(self.output.map(ar.K)(S, ar.U, self._P(ar, w)))
            d = {}
            for nm in self.names:
                a, b = self.sl[LIMIT_OUTPUTS[nm]]
                d[nm] = (np.linalg.norm(Y[a:b], axis=0) if self.norm == "euclidean"
                         else np.abs(Y[a:b]).max(axis=0))
            out.append(d)
        return out

    def screen(self, w, bounds, frac):
        vals = self.values(w)
        return [np.nonzero(np.any([v[nm] > frac * bounds[nm] for nm in self.names], axis=0))[0]
                for v in vals], vals

    def solve(self, w_start, bounds, sel, peak_of=None, max_iter=500, extra=None):
        """IPOPT on the screened samples. ``peak_of``: minimise the peak of that limit instead
        (extra variable ``s``, constraints ``|y| <= s * bound``). Returns (w, s, stats)."""
        w = self.w
        xs, x0, geq, gin, ub, lb = [w], [w_start], [], [], [], []
        s = ca.MX.sym("s") if peak_of else None
        for ar, idx in zip(self.ars, sel):
            m = idx.size
            if m == 0:
                continue
            A = ar.Ao[idx].reshape(m * 6, self.n)
            c = (ar.S0[8:14, idx] - (ar.Ao[idx] @ ar.w0[self.n:]).T).T.ravel()    # rows j*6 + r
            if self.lifted:
                Ys = ca.MX.sym("y", 6, m)
                geq.append(ca.vec(Ys) - ca.DM(c) - ca.mtimes(ca.DM(A), w))
                xs.append(ca.vec(Ys))
                S0 = ar.S0.copy()
                S0[8:14] += (ar.Ao @ (w_start - ar.w0[self.n:])).T
                x0.append(S0[8:14, idx].T.ravel())
            else:
                Ys = ca.reshape(ca.DM(c) + ca.mtimes(ca.DM(A), w), 6, m)
            Pr = np.concatenate([ar.P[:self.ao], ar.P[self.bo:]])
            Y = self.fo.map(m)(Ys, ca.DM(ar.S0[0:8, idx]), ca.DM(ar.U[:, idx]),
                               w if self.uses_w else ca.DM(w_start), ca.DM(Pr))
            for nm in self.names:
                if peak_of and nm != peak_of:
                    continue
                a, b = self.rows[nm]
                e = Y[a:b, :] / bounds[nm]
                if self.norm == "euclidean":
                    gi = ca.sum1(e * e).T - (s if peak_of else 1.0)
                    gin.append(gi)
                    ub.append(np.zeros(m))
                    lb.append(-np.inf * np.ones(m))
                else:
                    sv = s if peak_of else 1.0
                    gin.append(ca.vertcat(ca.vec(e) - sv, -ca.vec(e) - sv))
                    ub.append(np.zeros(6 * m))
                    lb.append(-np.inf * np.ones(6 * m))
        if peak_of:
            vals = self.values(w_start)
            s0 = max(float(v[peak_of].max()) for v in vals) / bounds[peak_of]
            s0 = s0 * s0 if self.norm == "euclidean" else s0
            xs.append(s)
            x0.append([s0])
            f = s + 1e-8 * self.J
        else:
            f = self.J
        ne = sum(int(g.shape[0]) for g in geq)
        g = ca.vertcat(*geq, *gin)
        ubg = np.concatenate([np.zeros(ne)] + ub)
        lbg = np.concatenate([np.zeros(ne)] + lb)
        x = ca.vertcat(*xs)
        xsol, st = _ipopt(x, f, g, ubg, np.concatenate([np.ravel(v) for v in x0]), lbg=lbg,
                          max_iter=max_iter, extra=extra)
        return xsol[:self.n], (float(xsol[-1]) if peak_of else None), st      # s: squared ratio (euclidean)

    def run(self, w_start, bounds, tol, max_iter=500, extra=None, screen=0.9, max_rounds=8, peak_of=None):
        """Screened solve, re-solved with every violating sample until none violates."""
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
            lim = {nm: bounds[nm] * sr for nm in self.names}
            vals = self.values(w)
            add = False
            new_sel = []
            for idx, v in zip(sel, vals):
                viol = np.nonzero(np.any([v[nm] > lim[nm] * (1 + tol) for nm in self.names
                                          if not peak_of or nm == peak_of], axis=0))[0]
                near = np.nonzero(np.any([v[nm] > lim[nm] * (1 - 0.05) for nm in self.names
                                          if not peak_of or nm == peak_of], axis=0))[0]
                if viol.size and not np.isin(viol, idx).all():
                    add = True
                new_sel.append(np.union1d(idx, np.union1d(viol, near)).astype(int))
            if not add:
                return w, s, st, iters, rnd + 1
            sel = new_sel
        return w, s, {**st, "success": False, "return_status": "screening_not_converged"}, iters, max_rounds


def _norm_constraints(exprs, bounds, norm):
    """Constraint vector and upper bounds (scaled to 1)."""
    g, ub, lb = [], [], []
    for name, lst in exprs.items():
        b = bounds[name]
        for e in lst:
            if norm == "euclidean":
                gi = ca.sum1(e * e).T / (b * b)
                g.append(gi)
                ub.append(np.ones(gi.shape[0]))
                lb.append(-np.inf * np.ones(gi.shape[0]))
            else:
                gi = ca.vec(e) / b
                g.append(gi)
                ub.append(np.ones(gi.shape[0]))
                lb.append(-np.ones(gi.shape[0]))
    return ca.vertcat(*g), np.concatenate(ub), np.concatenate(lb)


def _min_peak(w, w_start, J, exprs_one, b_ref, peak0, norm, max_iter=300):
    """Smallest peak of one bounded quantity any weights reach (over the same rollouts)."""
    s = ca.MX.sym("s")
    g, ub, lb = [], [], []
    for e in exprs_one:
        if norm == "euclidean":
            g.append(ca.sum1(e * e).T / (b_ref * b_ref) - s)
            ub.append(np.zeros(e.shape[1]))
            lb.append(-np.inf * np.ones(e.shape[1]))
        else:
            g.append(ca.vertcat(ca.vec(e) / b_ref - s, -ca.vec(e) / b_ref - s))
            ub.append(np.zeros(2 * e.numel()))
            lb.append(-np.inf * np.ones(2 * e.numel()))
    x = ca.vertcat(w, s)
    f = s + 1e-8 * J
    s0 = (peak0 / b_ref) ** 2 if norm == "euclidean" else peak0 / b_ref
    xs, st = _ipopt(x, f, ca.vertcat(*g), np.concatenate(ub),
                    np.concatenate([w_start, [s0]]), lbg=np.concatenate(lb), max_iter=max_iter,
                    tol=1e-8)
    sv = float(xs[-1])
    st = dict(st, weights=xs[:-1])
    return (math.sqrt(max(sv, 0.0)) if norm == "euclidean" else sv) * b_ref, st


# =========================================================================== driver
def _with_weights(model, Wp, Wo, info):
    from ..model.primitive import CompositeDMP
    return CompositeDMP(model.params, Wp, Wo, model.centers, model.widths, model.tau_d,
                        model.start_position, model.goal_position, model.start_orientation,
                        model.goal_orientation, model.mask_position, model.mask_orientation, info)


def _rmse(model, demo, time_scale):
    """Position RMSE (m) and orientation RMSE (rad) against the time-scaled demonstration."""
    td = demo.t - demo.t[0]
    tr = model.rollout(time_scale=time_scale, duration=time_scale * td[-1], dt=min(1e-3, time_scale * td[-1] / 2000))
    tq = time_scale * td
    p = np.stack([np.interp(tq, tr.t, tr.position[:, i]) for i in range(3)], axis=1)
    rp = float(np.sqrt(np.mean(np.sum((p - demo.position) ** 2, axis=1))))
    ro = None
    if model.has_orientation:
        idx = np.clip(np.round(tq / (tr.t[1] - tr.t[0])).astype(int), 0, tr.t.size - 1)
        ang = Q.angle_between(tr.orientation[idx], demo.orientation)
        ro = float(np.sqrt(np.mean(np.asarray(ang) ** 2)))
    return rp, ro


def _infeasible_error(name, requested, bound_eff, peak, scen_ks, time_scale):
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


def fit_constrained(model, demo, limits=None, time_scale=1.0, envelope=None, *, dt=0.01, horizon=1.5,
                    trajectory_weight=0.0, ridge=None, norm="euclidean", solver="auto", verify_dt=None,
                    tol=1e-9, max_refinements=4, max_iter=500, ipopt_options=None, **unknown):
    """Constrained weights for a model fitted by lstsq (``cdmp.fit(..., method="nlp")``).

    Parameters
    ----------
    model : CompositeDMP with lstsq weights (the warm start)
    demo : the Demonstration it was fitted to
    limits : cdmp.Limits (or dict), at least one bound set; angular bounds need orientation
    time_scale : kappa of the nominal task (0.5: twice as fast)
    envelope : cdmp.Envelope or None; its vertices and samples are constraint scenarios
    dt : s, constraint grid and integration step of the constrained rollouts
    horizon : constrained time per scenario, in units of that scenario's tau
    trajectory_weight : mu >= 0, weight of the trajectory error (relative units, see module doc)
    ridge : relative ridge (default the model's ``params.ridge``, i.e. lstsq's)
    norm : ``"euclidean"`` (``|v| <= v_max``) or ``"box"`` (``|v_i| <= v_max`` per axis)
    solver : ``"auto"`` (QP for the affine position part, IPOPT for orientation) or ``"ipopt"``
    verify_dt : s, spacing of the dense verification rollouts (default ``dt / 10``)
    tol : relative constraint tolerance of the cutting-plane QP
    max_refinements : re-solves with a tightened bound when the dense verification fails
    max_iter : IPOPT iteration limit
    ipopt_options : dict of extra IPOPT options (e.g. ``{"ipopt.tol": 1e-12}``)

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
    if unknown:
        raise InvalidParameterError(
            f"unknown constrained-fit option(s) {sorted(unknown)}; valid: dt, horizon, trajectory_weight, "
            "ridge, norm, solver, verify_dt, tol, max_refinements, max_iter, ipopt_options")
    if isinstance(limits, dict):
        limits = Limits.from_dict(limits)
    if limits is None or not isinstance(limits, Limits) or not limits.items():
        raise InvalidParameterError("method='nlp' needs limits, e.g. limits=cdmp.Limits(linear_velocity=0.25)")
    if envelope is not None and not isinstance(envelope, Envelope):
        raise InvalidParameterError(f"envelope must be a cdmp.Envelope, got {type(envelope).__name__}")
    ori = model.has_orientation
    lim = dict(limits.items())
    if not ori and any(k in lim for k in ORIENTATION_LIMITS):
        raise InvalidParameterError("angular limits given, but the demonstration has no orientation")
    for nm, v, lo in (("dt", dt, 0.0), ("horizon", horizon, 1.0), ("trajectory_weight", trajectory_weight, None)):
        try:
            v = float(v)
        except (TypeError, ValueError) as e:
            raise InvalidParameterError(f"{nm} must be a number, got {v!r}") from e
        if not np.isfinite(v) or (lo is None and v < 0) or (lo is not None and v <= lo and nm == "dt") \
                or (nm == "horizon" and v < lo):
            raise InvalidParameterError(f"{nm} out of range: {v}")
    dt, horizon, mu = float(dt), float(horizon), float(trajectory_weight)
    if dt > 0.05:
        raise InvalidParameterError(f"dt = {dt} s is too coarse for the constraint grid; use <= 0.05 s")
    if norm not in ("euclidean", "box"):
        raise InvalidParameterError(f"norm must be 'euclidean' or 'box', got {norm!r}")
    if solver not in ("auto", "ipopt"):
        raise InvalidParameterError(f"solver must be 'auto' or 'ipopt', got {solver!r}")
    ridge = model.params.ridge if ridge is None else float(ridge)
    if not np.isfinite(ridge) or ridge < 0:
        raise InvalidParameterError(f"ridge must be >= 0, got {ridge}")
    verify_dt = dt / 10 if verify_dt is None else float(verify_dt)
    if not np.isfinite(verify_dt) or verify_dt <= 0 or verify_dt > dt:
        raise InvalidParameterError(f"verify_dt must be in (0, dt = {dt}] s, got {verify_dt}")
    factor = max(1, int(round(dt / verify_dt)))
    verify_dt = dt / factor

    aff = affine_structure(model.structure)
    if not (aff["phase_tau_free"] and aff["state_affine"] and aff["decoupled"] and aff["init_free"]):
        raise SolverError(f"the model's step is not affine in the weights ({aff}); constrained fitting "
                          "needs phase and tau independent of the weights", status="structure")
    N = model.params.n_basis
    n = 3 * N
    scen = scenarios(model, time_scale, envelope)
    ks = [s["time_scale"] for s in scen]

    t0 = time.perf_counter()
    ars = [affine_rollout(model, s, dt, horizon) for s in scen]
    t_build = time.perf_counter() - t0

    # dense rollouts of the warm start: lstsq peaks and grid margins
    names = list(lim)
    peaks_ls, margins = [], {k: 0.0 for k in names}
    for ar in ars:
        pk, tr = dense_peaks(model, ar.scenario, ar.t[-1], verify_dt, names, norm)
        peaks_ls.append(pk)
        for k, m in _margins(ar, tr, names, factor).items():
            margins[k] = max(margins[k], m)
    bounds = {k: lim[k] - margins[k] for k in names}
    for k in names:
        if bounds[k] <= 0:
            raise InvalidParameterError(f"{k} = {lim[k]} is below the grid margin {margins[k]:.3g}; "
                                        "use a finer dt")

    objs = _forcing_objective(model, demo, ridge)
    Hp, qp, cp = _quad_forcing(objs["position"])
    pos_names = [k for k in names if k in POSITION_LIMITS]
    ori_names = [k for k in names if k in ORIENTATION_LIMITS]
    pd, eod = _demo_at(demo, ars[0].t / ars[0].scenario["time_scale"])
    if mu > 0:
        G = ars[0].Gp[:, 0:3]                                   # (K, 3, n)
        c = ars[0].Y0[0:3].T - G @ ars[0].w0[:n] - pd
        sc = max(float(np.mean(np.sum((demo.position - demo.position[-1]) ** 2, axis=1))), 1e-12)
        Kn = G.shape[0]
        Gf = G.reshape(-1, n)
        Hp = Hp + mu / (Kn * sc) * Gf.T @ Gf
        qp = qp + mu / (Kn * sc) * Gf.T @ c.ravel()
        cp = cp + mu / (Kn * sc) * float(c.ravel() @ c.ravel())
    blocks = {k: _position_blocks(ars, k, n) for k in pos_names}

    w_p = model.weights_position.ravel().copy()
    w_o = model.weights_orientation.ravel().copy() if ori else None
    info_solver = {}
    t_solve = 0.0
    refinements = 0
    if ori and ori_names:
        Ho, qo, co = _quad_forcing(objs["orientation"])
        wsym_o = ca.MX.sym("w_o", n)
        Jo = ca.bilin(ca.DM(Ho), wsym_o, wsym_o) + 2 * ca.dot(ca.DM(qo), wsym_o) + co
        if mu > 0:
            ar = ars[0]
            A = ar.Ao[:, 0:3].reshape(-1, n)
            e0 = ar.S0[8:11].T - eod
            err = ca.DM(e0.ravel()) + ca.mtimes(ca.DM(A), wsym_o - ca.DM(ar.w0[n:]))
            sco = max(float(np.mean(np.sum(eod ** 2, axis=1))), 1e-12)
            Jo = Jo + mu / (ar.K * sco) * ca.sumsqr(err)
        onlp = _OrientationNLP(model, ars, ori_names, wsym_o, Jo, norm)

    for refinements in range(max_refinements + 1):
        ts = time.perf_counter()
        # ---- position part (linear: QP)
        if pos_names or mu > 0:
            tp = time.perf_counter()
            use_ipopt = solver == "ipopt"
            fallback = None
            if not use_ipopt:
                try:
                    w_p, inf = _solve_position_qp(Hp, qp, blocks, bounds, w_p, norm, tol)
                    info_solver["position"] = {"solver": "osqp (cutting planes)", **inf}
                except _Infeasible as e:
                    _raise_infeasible(pos_names, lim, bounds, blocks, None, w_p, Hp, qp, cp, norm, ks,
                                      time_scale, peaks_ls, e.status, model)
                except SolverError as e:          # Kelley's tail on a degenerate problem: IPOPT
                    use_ipopt, fallback = True, f"{e} ({e.status})"
            if use_ipopt:
                wsym = ca.MX.sym("w_p", n)
                Jp = ca.bilin(ca.DM(Hp), wsym, wsym) + 2 * ca.dot(ca.DM(qp), wsym) + cp
                g, ub, lb = _norm_constraints(_position_exprs(wsym, blocks), bounds, norm)
                w_new, st = _ipopt(wsym, Jp, g, ub, w_p, lbg=lb, max_iter=max_iter, extra=ipopt_options)
                status = st["return_status"]
                if not st["success"]:
                    _raise_infeasible(pos_names, lim, bounds, blocks, None, w_p, Hp, qp, cp, norm, ks,
                                      time_scale, peaks_ls, status, model)
                w_p = w_new
                info_solver["position"] = {"solver": "ipopt", "status": status, "iterations": st["iter_count"]}
                if fallback:
                    info_solver["position"]["qp_fallback_reason"] = fallback
            info_solver["position"]["seconds"] = time.perf_counter() - tp
        # ---- orientation part (NLP)
        if ori and ori_names:
            to = time.perf_counter()
            w_new, _, st, it, rnds = onlp.run(w_o, bounds, tol, max_iter=max_iter, extra=ipopt_options)
            status = st["return_status"]
            if not st["success"]:
                _raise_infeasible(ori_names, lim, bounds, None, onlp, w_o, None, None, None,
                                  norm, ks, time_scale, peaks_ls, status, model)
            w_o = w_new
            info_solver["orientation"] = {"solver": "ipopt", "status": status, "iterations": it,
                                          "screening_rounds": rnds, "seconds": time.perf_counter() - to}
        t_solve += time.perf_counter() - ts
        new = _with_weights(model, w_p.reshape(3, N), None if not ori else w_o.reshape(3, N), {})
        peaks = [dense_peaks(new, ar.scenario, ar.t[-1], verify_dt, names, norm)[0] for ar in ars]
        worst = {k: max(p[k] for p in peaks) for k in names}
        bad = {k: v for k, v in worst.items() if v > lim[k] * (1 + VERIFY_RTOL)}
        if not bad:
            break
        for k, v in bad.items():
            bounds[k] -= 1.5 * (v - lim[k])
            if bounds[k] <= 0:
                raise SolverError(f"{k}: the dense verification keeps failing (peak {v:.6g} > {lim[k]:g}); "
                                  "use a finer dt", status="verification_failed")
    else:
        raise SolverError(f"bounds still violated on the dense verification after {max_refinements} "
                          f"refinements: {bad}; use a finer dt", status="verification_failed")

    # ---- report
    info = dict(model.fit_info)
    rp_ls, ro_ls = _rmse(model, demo, time_scale)
    rp, ro = _rmse(new, demo, time_scale)
    from .targets import forcing_targets
    x, F_p, F_o = forcing_targets(model, demo)
    Phi = model.basis_matrix(x)
    info.update({
        "method": "nlp", "limits": dict(lim), "time_scale": float(time_scale), "norm": norm,
        "envelope": None if envelope is None else envelope.to_dict(),
        "grid_dt": dt, "horizon": horizon, "verify_dt": verify_dt, "trajectory_weight": mu,
        "n_scenarios": len(scen), "solver": info_solver, "refinements": refinements,
        "margins": margins, "imposed_bounds": bounds, "structure": dict(aff),
        "seconds_build": t_build, "seconds_solve": t_solve,
        "seconds_constrained": time.perf_counter() - t_start,
        "peak_nominal": peaks[0], "peak_nominal_lstsq": peaks_ls[0],
        "peak_envelope": {k: max(p[k] for p in peaks) for k in names} if envelope is not None else None,
        "peak_envelope_lstsq": ({k: max(p[k] for p in peaks_ls) for k in names}
                                if envelope is not None else None),
        "rmse_position": rp, "rmse_position_lstsq": rp_ls, "rmse_growth_position": rp - rp_ls,
        "rmse_orientation": ro, "rmse_orientation_lstsq": ro_ls,
        "rmse_growth_orientation": None if ro is None else ro - ro_ls,
        "forcing_rmse_position": float(np.sqrt(np.mean((F_p - Phi @ new.weights_position.T) ** 2))),
        "forcing_rmse_orientation": (None if not ori else
                                     float(np.sqrt(np.mean((F_o - Phi @ new.weights_orientation.T) ** 2)))),
        "forcing_rmse_position_lstsq": model.fit_info.get("forcing_rmse_position"),
        "forcing_rmse_orientation_lstsq": model.fit_info.get("forcing_rmse_orientation"),
    })
    new.fit_info = info
    return new


def _raise_infeasible(names, lim, bounds, blocks, ori_data, w_start, Hp, qp, cp, norm, ks, time_scale,
                      peaks_ls, status, model):
    """Compute the smallest feasible peaks; raise InfeasibleLimitsError or SolverError."""
    n = w_start.size
    worst = None
    for name in names:
        peak0 = max(p[name] for p in peaks_ls)
        if blocks is not None:
            w = ca.MX.sym("w", n)
            J = ca.bilin(ca.DM(Hp), w, w) + 2 * ca.dot(ca.DM(qp), w) + cp
            ex = _position_exprs(w, {name: blocks[name]})[name]
            peak, st = _min_peak(w, w_start, J, ex, lim[name], peak0, norm)
        else:
            b1 = {k: lim[k] for k in ori_data.names}
            wb, sc, st, _, _ = ori_data.run(w_start, b1, 1e-6, max_iter=300, peak_of=name)
            st = dict(st, weights=wb)
            peak = (math.sqrt(max(sc, 0.0)) if norm == "euclidean" else sc) * lim[name]
        if not st["success"] or not np.isfinite(peak) or peak > peak0 * (1 + 1e-6):
            # the smallest peak cannot exceed the warm start's: the search failed
            raise SolverError(f"the constrained fit failed (solver status {status!r}) and the search for "
                              f"the smallest feasible {name} failed too (status {st['return_status']!r})",
                              status=status)
        if peak > bounds[name] * (1 + 1e-6):
            msg, small, ts = _infeasible_error(name, lim[name], bounds[name], peak, ks, time_scale)
            if worst is None or peak / bounds[name] > worst[0]:
                worst = (peak / bounds[name], msg, small, ts, name, st["weights"])
    if worst is not None:
        err = InfeasibleLimitsError(worst[1] + f" (solver status: {status})", smallest_feasible=worst[2],
                                    feasible_time_scale=worst[3])
        err.limit = worst[4]                   # which limit
        err.weights = np.asarray(worst[5])     # weights (3N,) that reach the smallest peak (that part)
        raise err
    raise SolverError(f"the constrained fit failed with solver status {status!r}, although each limit "
                      "alone is feasible; try a coarser dt, fewer scenarios or looser limits", status=status)
