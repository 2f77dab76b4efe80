"""The composite DMP as one symbolic CasADi model (DESIGN §1), and everything derived from it.

The dynamics are written once here, as CasADi ``SX`` expressions of

- the state ``s``, the goal input ``u`` and the outputs ``y``, whose named layouts
  :mod:`cdmp.model.layout` owns (every other module indexes through them),
- the parameter vector ``P`` (weights, basis, gains, start pose, demonstration
  displacements: see :class:`~cdmp.model.layout.ParamLayout`), so that compiled code does
  not depend on a particular model's numbers, only on its :class:`~cdmp.model.layout.Structure`.

From them :func:`build` derives CasADi functions for the fitting basis, the
continuous dynamics, the outputs, one RK4 step (goal extrapolated at its given
velocity inside the step), the initial state from a pose and twist, and the
rollout chunk (K explicit steps). The rollout, the online planner, fitting and
certification all use these functions: there is no second copy of the maths.

Equations (DESIGN §1; paper eqs. 11, 16, 20–22, 27–28 with its sign errors fixed)::

    tau xdot   = -alpha_x x
    tau e_p'   = z_p,   tau z_p' = -alpha_z (beta_z e_p + z_p) - S_p f_p(x)
    tau e_o'   = z_o,   tau z_o' = -alpha_z (beta_z e_o + z_o) - S_o f_o(x)
    p = g - e_p,        p'  = g' - z_p / tau,   p'' = -z_p'/tau + z_p tau'/tau²
    q = exp(-e_o/2) * q_g,   omega = 2 vec(q' * conj(q))
    tau' = -gamma (tau - tau_a) + tau_a',  tau_a = kappa tau_d |W e| / n_ref
    n_ref = |W e_d| (the paper), or max(|W e_d|, |W e(0)|) (DMPParams.tau_reference="initial")
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from .. import quaternion as Q
from ..errors import InvalidParameterError
from .layout import ParamLayout, Structure

__all__ = ["SymbolicModel", "build"]

# --------------------------------------------------------------------------- pieces
#: m, the smallest radius within which the goal filter is linear (see ``goal_filter_deriv``).
GOAL_FILTER_MIN_RADIUS = 0.1


def _clip(v, r):
    """``v`` scaled onto the ball of radius ``r`` when outside it (continuous, 1-Lipschitz)."""
    return v * ca.fmin(1.0, r / ca.sqrt(ca.dot(v, v) + 1e-300))


def _stack(layout, parts: dict):
    """``vertcat`` of named parts in the layout's order (every entry, nothing else)."""
    if set(parts) != set(layout):
        raise InvalidParameterError(f"parts {sorted(parts)} do not match the layout {list(layout)}")
    return ca.vertcat(*(parts[k] for k in layout))


def _norm_smooth(v, eps=1e-12):
    return ca.sqrt(ca.dot(v, v) + eps)


def _basis_parts(x, c, h, kind, x_end):
    """``phi = psi * scale``: RBF activations (N,) and one common factor. The normalised basis is
    gated by ``(x - x_end)/(1 - x_end)`` clipped at 0 (``x_end = 0``: the phase itself, the paper;
    ``x_end = exp(-alpha_x)``: no forcing once ``t >= tau``)."""
    a = h * (x - c) ** 2
    if kind == "plain":          # the paper's eqs. 23-24
        return ca.exp(-a), 1.0
    # Normalised: shifting every exponent by the smallest one cancels in the ratio, so
    # this is the same function; the largest term is exactly 1, so nothing underflows
    # late in the phase (x below the last centre) and the compiled code may drop terms
    # below exp(-40) relative to it (see cdmp.model.compiled) without changing the result.
    psi = ca.exp(ca.mmin(a) - a)
    return psi, ca.fmax(x - x_end, 0.0) / ((1.0 - x_end) * ca.sum1(psi))


def _basis(x, c, h, kind, x_end):
    psi, scale = _basis_parts(x, c, h, kind, x_end)
    return psi * scale


def _minimal_rotation(a, b):
    """Matrix of the smallest rotation taking direction ``a`` onto direction ``b`` (both nonzero)."""
    a = a / _norm_smooth(a)
    b = b / _norm_smooth(b)
    v = ca.cross(a, b)
    c = ca.dot(a, b)
    K = ca.skew(v)
    near_anti = c < -1.0 + 1e-9
    Rg = ca.SX.eye(3) + K + K @ K / ca.if_else(near_anti, 1.0, 1.0 + c)
    # antiparallel: rotate by pi about an axis perpendicular to a
    e = ca.if_else(ca.fabs(a[0]) < 0.9, ca.vertcat(1, 0, 0), ca.vertcat(0, 1, 0))
    n = ca.cross(a, e)
    n = n / _norm_smooth(n)
    Rpi = 2.0 * (n @ n.T) - ca.SX.eye(3)
    return ca.if_else(near_anti, Rpi, Rg)


@dataclass
class SymbolicModel:
    """CasADi functions derived from the one model (see module docstring)."""

    structure: Structure
    basis: ca.Function          # (x, P) -> phi (N,)
    scaling: ca.Function        # (u, P) -> S_p (3x3), S_o (3x3)      [at run time]
    scaling_demo: ca.Function   # (P) -> S_pd, S_od                    [at fit time]
    deriv: ca.Function          # (s, u, P) -> ds
    output: ca.Function         # (s, u, P) -> y
    step: ca.Function           # (s, u, dt, P) -> (s_next, y(s))
    init_state: ca.Function     # (pose, twist, u, P) -> s0       pose = [p, q], twist = [v, w]
    sync_state: ca.Function     # (s, pose, twist, u, P) -> s     keeps x, tau, n_ref, goal filter; sets e, z
    tau_a: ca.Function          # (u, P) -> (tau_a, tau_a_dot) of a run starting toward u
    goal_at: ca.Function        # (u, h) -> u extrapolated h s ahead at its stated velocity

    @property
    def layout(self) -> ParamLayout:
        """The parameter layout (``structure.params``)."""
        return self.structure.params

    def basis_chunk(self, K: int) -> ca.Function:
        """``basis`` mapped over ``K`` phases: (x (1 x K), P) -> Phi (N x K)."""
        x = ca.MX.sym("x", 1, K)
        P = ca.MX.sym("P", self.layout.size)
        # P is not mapped (reduce_in): one copy, not K
        return ca.Function(f"cdmp_basis{K}", [x, P], [self.basis.map(K, [False, True], [False])(x, P)])

    def rollout_chunk(self, K: int) -> ca.Function:
        """``step`` accumulated over ``K`` steps: (s0, U (n_goal x K), dt, P) -> (S, Y).

        ``S[:, k]`` is the state after step k, ``Y[:, k]`` the outputs at the state before it.
        """
        st = self.structure
        s0 = ca.MX.sym("s0", st.n_state)
        U = ca.MX.sym("U", st.n_goal, K)
        dt = ca.MX.sym("dt")
        P = ca.MX.sym("P", self.layout.size)
        # K explicit calls sharing one P and dt: `mapaccum` would map them too, i.e. copy the
        # whole parameter vector K times per call (~0.9 MB at N = 50, K = 256)
        s, S, Y = s0, [], []
        for k in range(K):
            s, y = self.step(s, U[:, k], dt, P)
            S.append(s)
            Y.append(y)
        return ca.Function(f"cdmp_roll{K}", [s0, U, dt, P], [ca.horzcat(*S), ca.horzcat(*Y)])


_SHORT_S = {"x": "x", "tau": "tau", "e_p": "ep", "z_p": "zp", "e_o": "eo", "z_o": "zo"}
_SHORT_U = {"position": "g", "velocity": "gd", "orientation": "qg", "angular_velocity": "wg"}


def _scaling_rotation(d, disp):
    """``|disp|/|d| R(d -> disp)``: the demonstrated displacement ``d`` rotated and scaled onto
    the new one (identity when ``d`` is ~0, zero when ``disp`` is)."""
    nd2 = ca.dot(d, d)
    nn2 = ca.dot(disp, disp)
    degenerate_d = nd2 < 1e-12
    small_n = nn2 < 1e-24
    scale = ca.sqrt(nn2) / ca.sqrt(ca.if_else(degenerate_d, 1.0, nd2))
    R = _minimal_rotation(ca.if_else(degenerate_d, ca.vertcat(1, 0, 0), d),
                          ca.if_else(small_n, ca.vertcat(1, 0, 0), disp))
    return ca.if_else(degenerate_d, ca.SX.eye(3), ca.if_else(small_n, ca.SX.zeros(3, 3), scale * R))


def _omega_functions() -> tuple[ca.Function, ca.Function]:
    """``omega(e_o, e_o', omega_g)`` (the chain rule through ``exp``) and its time derivative
    along ``[e_o'; e_o'']`` with ``omega_g`` constant over a step (forward mode: a third of the
    full 3 x 6 Jacobian's cost)."""
    eo, deo, wg, ddeo = (ca.SX.sym(n, 3) for n in ("eo", "deo", "wg", "ddeo"))
    E = Q.exp(-eo / 2)
    Edot = ca.jtimes(E, eo, deo)
    omega = 2 * Q.multiply(Edot, Q.conjugate(E))[1:4] + Q.rotate(E, wg)
    f_omega = ca.Function("omega", [eo, deo, wg], [omega])
    f_omega_dot = ca.Function("omega_dot", [eo, deo, ddeo, wg],
                              [ca.jtimes(omega, ca.vertcat(eo, deo), ca.vertcat(deo, ddeo))])
    return f_omega, f_omega_dot


class _Equations:
    """The equations of DESIGN §1 over one parameter symbol ``P``, a method per part; every
    method returns CasADi expressions of its (state, goal) arguments and ``P``."""

    def __init__(self, st: Structure):
        self.st, self.ori = st, st.orientation
        self.P = ca.SX.sym("P", st.params.size)
        self.p = p = st.params.split(self.P)
        N = st.n_basis
        self.Wp = ca.reshape(p["w_p"], N, 3).T                  # (3, N), axis-major storage
        self.Wo = ca.reshape(p["w_o"], N, 3).T if self.ori else None
        self.f_omega, self.f_omega_dot = _omega_functions()

    def unpack_s(self, s) -> dict:
        return {_SHORT_S.get(k, k): v for k, v in self.st.state.split(s).items()}

    def unpack_u(self, u) -> dict:
        return {_SHORT_U[k]: v for k, v in self.st.goal.split(u).items()}

    def goal_input(self, u) -> dict:
        """The goal as given (``g``, ``gd``, ``qg``, ``wg``; accelerations 0: the stated velocity
        is constant over a step)."""
        U = self.unpack_u(u)
        G = {"g": U["g"], "gd": U["gd"], "gdd": ca.SX.zeros(3)}
        if self.ori:
            G.update(qg=U["qg"], wg=U["wg"], wgd=ca.SX.zeros(3))
        return G

    def goal_view(self, s, u) -> dict:
        """The goal the DMP moves toward: the filtered goal of the state with the goal filter,
        else the goal input (the paper)."""
        if not self.st.goal_filter:
            return self.goal_input(u)
        S = self.unpack_s(s)
        G = {"g": S["g_f"], "gd": S["gd_f"], "gdd": S["gdd_f"]}
        if self.ori:
            G.update(qg=S["qg_f"] / ca.norm_2(S["qg_f"]), wg=S["wg_f"], wgd=S["wgd_f"])
        return G

    def goal_filter_deriv(self, s, u) -> dict:
        """Time derivatives of the goal filter's states: a critically damped third-order filter
        (poles at ``-a_g/tau``) of the goal, with its stated velocity fed forward, so a goal moving
        at constant velocity is followed without lag and only the third derivative of ``g_f``
        steps when the goal jumps, starts or stops. Orientation: the same in the tangent space,
        with the error ``2 log(q_g * conj(q_f))``."""
        S, U = self.unpack_s(s), self.unpack_u(u)
        # the DMP's own time constant: slowing the DMP (the planner's temporal mode raises tau)
        # slows its goal filter with it, so the filtered goal cannot outrun a slowed motion
        w = self.p["goal_filter"] / S["tau"]
        w2, w3 = w * w, w * w * w
        # errors clipped to a radius (position: the demonstrated displacement, at least 0.1 m; angle:
        # pi) and their velocities to w times it: a goal outlier or a far jump moves g_f at a bounded
        # rate instead of flinging the filter; inside the radius the filter is linear
        R = ca.fmax(ca.norm_2(self.p["dp_d"]), GOAL_FILTER_MIN_RADIUS)
        d = {"g_f": S["gd_f"], "gd_f": S["gdd_f"],
             "gdd_f": (w3 * _clip(U["g"] - S["g_f"], R) + 3 * w2 * _clip(U["gd"] - S["gd_f"], w * R)
                       - 3 * w * S["gdd_f"])}
        if self.ori:
            qf = S["qg_f"] / ca.norm_2(S["qg_f"])
            d["qg_f"] = 0.5 * Q.multiply(ca.vertcat(0, S["wg_f"]), S["qg_f"])
            d["wg_f"] = S["wgd_f"]
            d["wgd_f"] = (w3 * Q.log_error(U["qg"], qf) + 3 * w2 * _clip(U["wg"] - S["wg_f"], w * ca.pi)
                          - 3 * w * S["wgd_f"])
        return d

    def goal_filter_initial(self, u) -> dict:
        """The goal filter at rest on the goal input (its stated velocity, no acceleration)."""
        G = self.goal_input(u)
        d = {"g_f": G["g"], "gd_f": G["gd"], "gdd_f": G["gdd"]}
        if self.ori:
            d.update(qg_f=G["qg"] / ca.norm_2(G["qg"]), wg_f=G["wg"], wgd_f=G["wgd"])
        return d

    # ---- spatial scaling
    def S_position(self, disp, demo: bool):
        mode = self.st.spatial_scaling
        if mode == "none":
            return ca.SX.eye(3)
        if mode == "diagonal":
            m = self.p["mask_p"]
            return ca.diag(m * disp + (1 - m))
        # rotation: identity at fit time
        return ca.SX.eye(3) if demo else _scaling_rotation(self.p["dp_d"], disp)

    def S_orientation(self, e0, demo: bool):
        """The same three modes on the rotation vectors ``2 log(q_g * conj(q_0))``."""
        mode = self.st.spatial_scaling
        if mode == "none":
            return ca.SX.eye(3)
        if mode == "diagonal":       # Koutras: diag(2 log(q_g * conj(q_0)))
            m = self.p["mask_o"]
            return ca.diag(m * e0 + (1 - m))
        return ca.SX.eye(3) if demo else _scaling_rotation(self.p["do_d"], e0)

    def goal_terms(self, G):
        """Run-time displacements of the goal ``G`` (a goal view) from the start: position and
        rotation vector."""
        dp = G["g"] - self.p["p0"]
        if not self.ori:
            return G, dp, None
        return G, dp, Q.log_error(G["qg"], self.p["q0"])

    def scaling(self, G):
        _, dp, do = self.goal_terms(G)
        Sp = self.S_position(dp, demo=False)
        So = self.S_orientation(do, demo=False) if self.ori else ca.SX.zeros(3, 3)
        return Sp, So

    def scaling_demo(self):
        p = self.p
        Sod = self.S_orientation(p["do_d"], demo=True) if self.ori else ca.SX.zeros(3, 3)
        return self.S_position(p["dp_d"], demo=True), Sod

    # ---- temporal scaling law (paper eqs. 20-22)
    def _w(self):
        """The diagonal of ``W`` (paper eq. 21): 1 for metres, ``rho`` for radians."""
        rho = self.p["rho"]
        return ca.vertcat(1, 1, 1, rho, rho, rho) if self.ori else ca.SX.ones(3)

    def _task(self, G):
        """``(W e, W e')`` of the task toward the goal view ``G`` (paper eq. 21's ``e``)."""
        p, ori = self.p, self.ori
        U, dp, do = self.goal_terms(G)
        w6 = self._w()
        e = ca.vertcat(dp, do) if ori else dp
        if ori:
            # d/dt 2 log(q_g * conj(q_0)) along q_g' = (0, omega_g) * q_g / 2 (q_g may be an
            # expression, the filtered goal: differentiate through a fresh symbol)
            qs = ca.SX.sym("qs", 4)
            dlog = ca.jtimes(Q.log_error(qs, p["q0"]), qs, 0.5 * Q.multiply(ca.vertcat(0, U["wg"]), qs))
            edot = ca.vertcat(U["gd"], ca.substitute(dlog, qs, U["qg"]))
        else:
            edot = U["gd"]
        return w6 * e, w6 * edot

    def tau_reference(self, G):
        """``n_ref``, the norm the τ law divides by, for a run whose goal view at the start is
        ``G``: ``|W e_d|`` (``ref_initial = 0``, the paper's eq. 21) or ``max(|W e_d|, |W e(0)|)``
        (``ref_initial = 1``: a static goal never makes ``tau_a`` exceed ``kappa tau_d``; a goal
        that moves away from where it was at the start slows the motion as in the paper)."""
        p, ori = self.p, self.ori
        Wed = self._w() * (ca.vertcat(p["dp_d"], p["do_d"]) if ori else p["dp_d"])
        nd2 = ca.dot(Wed, Wed)
        ok = nd2 > 1e-12
        nd = ca.if_else(ok, ca.sqrt(ca.if_else(ok, nd2, 1.0)), 0.0)     # (no sqrt'(0) in derivatives)
        n0 = _norm_smooth(self._task(G)[0])
        return ca.if_else(p["ref_initial"] > 0.5, ca.fmax(nd, n0), nd)

    def tau_law(self, G, n_ref):
        """``(tau_a, tau_a')`` toward the goal view ``G`` with the reference norm ``n_ref``."""
        p = self.p
        kappa, tau_d = p["kappa"], p["tau_d"]
        We, dWe = self._task(G)
        n = _norm_smooth(We)
        nd_ok = n_ref > 1e-6
        nd = ca.if_else(nd_ok, n_ref, 1.0)
        ratio = ca.if_else(nd_ok, n / nd, 1.0)
        dratio = ca.if_else(nd_ok, ca.dot(We, dWe) / (n * nd), 0.0)
        ta = kappa * tau_d * ratio
        dta = kappa * tau_d * dratio
        floor = p["tau_min_ratio"] * kappa * tau_d
        ceil = p["tau_max_ratio"] * kappa * tau_d
        low, high = ta < floor, ta > ceil
        return (ca.if_else(low, floor, ca.if_else(high, ceil, ta)),
                ca.if_else(ca.logic_or(low, high), 0.0, dta))

    # ---- dynamics
    def deriv(self, s, u):
        p = self.p
        az, bz = p["alpha_z"], p["beta_z"]
        S = self.unpack_s(s)
        x, tau = S["x"], S["tau"]
        psi, scale = _basis_parts(x, p["centers"], p["widths"], self.st.basis, p["x_end"])
        G = self.goal_view(s, u)
        Sp, So = self.scaling(G)
        dx = -p["alpha_x"] * x / tau
        dep = S["zp"] / tau
        # W phi = (W psi) * scale: the common factor applied to 3 sums, not to N terms
        dzp = (-az * (bz * S["ep"] + S["zp"]) - Sp @ ((self.Wp @ psi) * scale)) / tau
        ta, dta = self.tau_law(G, S["n_ref"])
        dtau = p["adapt"] * (-p["gamma"] * (tau - ta) + dta)
        parts = {"x": dx, "tau": dtau, "n_ref": ca.SX(0.0), "e_p": dep, "z_p": dzp}
        if self.ori:
            parts["e_o"] = S["zo"] / tau
            parts["z_o"] = (-az * (bz * S["eo"] + S["zo"]) - So @ ((self.Wo @ psi) * scale)) / tau
        if self.st.goal_filter:
            parts.update(self.goal_filter_deriv(s, u))
        return _stack(self.st.state, parts)

    def outputs(self, s, u):
        SL = self.st.state
        S, U = self.unpack_s(s), self.goal_view(s, u)
        d = self.deriv(s, u)
        tau, dtau = S["tau"], d[SL.index("tau")]
        pos = U["g"] - S["ep"]
        vel = U["gd"] - S["zp"] / tau
        acc = U["gdd"] - d[SL["z_p"]] / tau + S["zp"] * dtau / tau**2
        parts = {"position": pos, "velocity": vel, "acceleration": acc, "tau": tau, "phase": S["x"]}
        if self.ori:
            deo = S["zo"] / tau
            ddeo = d[SL["z_o"]] / tau - S["zo"] * dtau / tau**2
            E = Q.exp(-S["eo"] / 2)
            q = Q.multiply(E, U["qg"])
            w = self.f_omega(S["eo"], deo, U["wg"])
            # d(omega)/dt = J [e_o'; e_o''] at constant omega_g, plus R(E) omega_g' (goal filter)
            wd = self.f_omega_dot(S["eo"], deo, ddeo, U["wg"])
            if self.st.goal_filter:
                wd = wd + Q.rotate(E, U["wgd"])
            parts.update(orientation=q, angular_velocity=w, angular_acceleration=wd)
        return _stack(self.st.output, parts)

    def goal_at(self, u, h):
        """The goal extrapolated ``h`` s ahead at its stated (constant) velocities."""
        U = self.unpack_u(u)
        parts = {"position": U["g"] + h * U["gd"], "velocity": U["gd"]}
        if self.ori:
            parts.update(orientation=Q.multiply(Q.exp(h * U["wg"] / 2), U["qg"]), angular_velocity=U["wg"])
        return _stack(self.st.goal, parts)

    def state_from_kinematics(self, keep, pose, twist, u):
        """The state whose outputs are ``pose`` and ``twist``, with every other entry (phase, τ,
        goal filter) taken from the state ``keep``."""
        st = self.st
        G = self.goal_view(keep, u)
        K = st.state.split(keep)
        tau = K["tau"]
        parts = dict(K)
        parts["e_p"] = G["g"] - pose[st.pose["position"]]
        parts["z_p"] = tau * (G["gd"] - twist[st.twist["linear"]])
        if self.ori:
            qn = pose[st.pose["orientation"]] / ca.norm_2(pose[st.pose["orientation"]])
            eo0 = Q.log_error(G["qg"], qn)
            deo = ca.SX.sym("deo", 3)
            A = ca.jacobian(self.f_omega(eo0, deo, G["wg"]), deo)     # omega is affine in e_o'
            b = self.f_omega(eo0, ca.SX.zeros(3), G["wg"])
            deo0 = ca.solve(A, twist[st.twist["angular"]] - b)
            parts.update(e_o=eo0, z_o=tau * deo0)
        return _stack(st.state, parts)


def _rk4_step(eq: _Equations, f_deriv: ca.Function, f_output: ca.Function) -> ca.Function:
    """One classical RK4 step with the goal extrapolated at its velocity inside the step."""
    st, P = eq.st, eq.P
    s, u, dt = ca.SX.sym("s", st.n_state), ca.SX.sym("u", st.n_goal), ca.SX.sym("dt")
    u_half, u_full = eq.goal_at(u, dt / 2), eq.goal_at(u, dt)
    k1 = f_deriv(s, u, P)
    k2 = f_deriv(s + dt / 2 * k1, u_half, P)
    k3 = f_deriv(s + dt / 2 * k2, u_half, P)
    k4 = f_deriv(s + dt * k3, u_full, P)
    s_next = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("cdmp_step", [s, u, dt, P], ca.cse([s_next, f_output(s, u, P)]),
                       ["s", "u", "dt", "P"], ["s_next", "y"])


def _kinematic_state_functions(eq: _Equations) -> tuple[ca.Function, ca.Function]:
    """``sync_state`` (keeps phase, τ, its reference and the goal filter of a state, sets e, z from a pose and
    twist) and ``init_state`` (x = 1, the τ law's τ_a or κ τ_d without adaptation, the goal
    filter at rest on the goal)."""
    st, P, p = eq.st, eq.P, eq.p
    pose, twist = ca.SX.sym("pose", st.pose.size), ca.SX.sym("twist", st.twist.size)
    u, keep = ca.SX.sym("u", st.n_goal), ca.SX.sym("s", st.n_state)
    f_sync = ca.Function("cdmp_sync_state", [keep, pose, twist, u, P],
                         [eq.state_from_kinematics(keep, pose, twist, u)])
    G0 = eq.goal_input(u)
    n_ref = eq.tau_reference(G0)
    ta_u, _ = eq.tau_law(G0, n_ref)
    tau0 = p["adapt"] * ta_u + (1 - p["adapt"]) * p["kappa"] * p["tau_d"]
    parts = {k: ca.SX.zeros(st.state.length(k)) for k in st.state}
    parts.update(x=ca.SX(1.0), tau=tau0, n_ref=n_ref)
    if st.goal_filter:
        parts.update(eq.goal_filter_initial(u))
    s_init = eq.state_from_kinematics(_stack(st.state, parts), pose, twist, u)
    return f_sync, ca.Function("cdmp_init_state", [pose, twist, u, P], [s_init])


@lru_cache(maxsize=32)
def build(st: Structure) -> SymbolicModel:
    """Build (once per structure) the symbolic model and its functions."""
    eq = _Equations(st)
    P, p = eq.P, eq.p
    s, u, xs, h = ca.SX.sym("s", st.n_state), ca.SX.sym("u", st.n_goal), ca.SX.sym("x"), ca.SX.sym("dt")
    f_basis = ca.Function("cdmp_basis", [xs, P], [_basis(xs, p["centers"], p["widths"], st.basis, p["x_end"])])
    f_scaling = ca.Function("cdmp_scaling", [u, P], list(eq.scaling(eq.goal_input(u))))
    f_scaling_demo = ca.Function("cdmp_scaling_demo", [P], list(eq.scaling_demo()))
    G0 = eq.goal_input(u)
    f_tau_a = ca.Function("cdmp_tau_a", [u, P], list(eq.tau_law(G0, eq.tau_reference(G0))))
    f_deriv = ca.Function("cdmp_deriv", [s, u, P], [eq.deriv(s, u)])
    f_output = ca.Function("cdmp_output", [s, u, P], [eq.outputs(s, u)])
    f_goal_at = ca.Function("cdmp_goal_at", [u, h], [eq.goal_at(u, h)])
    f_step = _rk4_step(eq, f_deriv, f_output)
    f_sync, f_init = _kinematic_state_functions(eq)
    return SymbolicModel(st, f_basis, f_scaling, f_scaling_demo, f_deriv, f_output, f_step,
                         f_init, f_sync, f_tau_a, f_goal_at)
