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
    tau' = -gamma (tau - tau_a) + tau_a',  tau_a = kappa tau_d |W e| / |W e_d|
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
def _stack(layout, parts: dict):
    """``vertcat`` of named parts in the layout's order (every entry, nothing else)."""
    if set(parts) != set(layout):
        raise InvalidParameterError(f"parts {sorted(parts)} do not match the layout {list(layout)}")
    return ca.vertcat(*(parts[k] for k in layout))


def _norm_smooth(v, eps=1e-12):
    return ca.sqrt(ca.dot(v, v) + eps)


def _basis_parts(x, c, h, kind):
    """``phi = psi * scale``: RBF activations (N,) and one common factor."""
    a = h * (x - c) ** 2
    if kind == "plain":          # the paper's eqs. 23-24
        return ca.exp(-a), 1.0
    # Normalised: shifting every exponent by the smallest one cancels in the ratio, so
    # this is the same function; the largest term is exactly 1, so nothing underflows
    # late in the phase (x below the last centre) and the compiled code may drop terms
    # below exp(-40) relative to it (see cdmp.compiled) without changing the result.
    psi = ca.exp(ca.mmin(a) - a)
    return psi, x / ca.sum1(psi)


def _basis(x, c, h, kind):
    psi, scale = _basis_parts(x, c, h, kind)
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
    layout: ParamLayout
    basis: ca.Function          # (x, P) -> phi (N,)
    scaling: ca.Function        # (u, P) -> S_p (3x3), S_o (3x3)      [at run time]
    scaling_demo: ca.Function   # (P) -> S_pd, S_od                    [at fit time]
    deriv: ca.Function          # (s, u, P) -> ds
    output: ca.Function         # (s, u, P) -> y
    step: ca.Function           # (s, u, dt, P) -> (s_next, y(s))
    init_state: ca.Function     # (pose, twist, u, P) -> s0       pose = [p, q], twist = [v, w]
    sync_state: ca.Function     # (s, pose, twist, u, P) -> s     keeps x and tau, sets e, z
    tau_a: ca.Function          # (u, P) -> (tau_a, tau_a_dot)
    goal_at: ca.Function        # (u, h) -> u extrapolated h s ahead at its stated velocity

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


@lru_cache(maxsize=32)
def build(st: Structure) -> SymbolicModel:
    """Build (once per structure) the symbolic model and its functions."""
    L = st.params
    P = ca.SX.sym("P", L.size)
    p = L.split(P)
    N = st.n_basis
    ori = st.orientation
    az, bz, ax, gam, rho = p["alpha_z"], p["beta_z"], p["alpha_x"], p["gamma"], p["rho"]
    tau_d, kappa, tmin, adapt = p["tau_d"], p["kappa"], p["tau_min_ratio"], p["adapt"]
    Wp = ca.reshape(p["w_p"], N, 3).T                  # (3, N), axis-major storage
    Wo = ca.reshape(p["w_o"], N, 3).T if ori else None

    s = ca.SX.sym("s", st.n_state)
    u = ca.SX.sym("u", st.n_goal)
    xs = ca.SX.sym("x")

    SL, GL, OL = st.state, st.goal, st.output
    SHORT_S = {"x": "x", "tau": "tau", "e_p": "ep", "z_p": "zp", "e_o": "eo", "z_o": "zo"}
    SHORT_U = {"position": "g", "velocity": "gd", "orientation": "qg", "angular_velocity": "wg"}

    def unpack_s(s):
        return {SHORT_S[k]: v for k, v in SL.split(s).items()}

    def unpack_u(u):
        return {SHORT_U[k]: v for k, v in GL.split(u).items()}

    phi = _basis(xs, p["centers"], p["widths"], st.basis)
    f_basis = ca.Function("cdmp_basis", [xs, P], [phi])

    # ---- spatial scaling ------------------------------------------------------
    def S_rotation(d, disp):
        """``|disp|/|d| R(d -> disp)``: the demonstrated displacement ``d`` rotated and scaled
        onto the new one (identity when ``d`` is ~0, zero when ``disp`` is)."""
        nd2 = ca.dot(d, d)
        nn2 = ca.dot(disp, disp)
        degenerate_d = nd2 < 1e-12
        small_n = nn2 < 1e-24
        scale = ca.sqrt(nn2) / ca.sqrt(ca.if_else(degenerate_d, 1.0, nd2))
        R = _minimal_rotation(ca.if_else(degenerate_d, ca.vertcat(1, 0, 0), d),
                              ca.if_else(small_n, ca.vertcat(1, 0, 0), disp))
        return ca.if_else(degenerate_d, ca.SX.eye(3), ca.if_else(small_n, ca.SX.zeros(3, 3), scale * R))

    def S_position(disp, demo: bool):
        if st.spatial_scaling == "none":
            return ca.SX.eye(3)
        if st.spatial_scaling == "diagonal":
            m = p["mask_p"]
            return ca.diag(m * disp + (1 - m))
        # rotation: identity at fit time
        return ca.SX.eye(3) if demo else S_rotation(p["dp_d"], disp)

    def S_orientation(e0, demo: bool):
        """The same three modes on the rotation vectors ``2 log(q_g * conj(q_0))``."""
        if st.spatial_scaling == "none":
            return ca.SX.eye(3)
        if st.spatial_scaling == "diagonal":       # Koutras: diag(2 log(q_g * conj(q_0)))
            m = p["mask_o"]
            return ca.diag(m * e0 + (1 - m))
        return ca.SX.eye(3) if demo else S_rotation(p["do_d"], e0)

    def goal_terms(uu):
        """Run-time displacements of the goal from the start: position and rotation vector."""
        U = unpack_u(uu)
        dp = U["g"] - p["p0"]
        if not ori:
            return U, dp, None
        do = Q.log_error(U["qg"], p["q0"])
        return U, dp, do

    def scaling_of(uu):
        U, dp, do = goal_terms(uu)
        Sp = S_position(dp, demo=False)
        So = S_orientation(do, demo=False) if ori else ca.SX.zeros(3, 3)
        return Sp, So

    Sp_u, So_u = scaling_of(u)
    f_scaling = ca.Function("cdmp_scaling", [u, P], [Sp_u, So_u])
    Spd = S_position(p["dp_d"], demo=True)
    Sod = S_orientation(p["do_d"], demo=True) if ori else ca.SX.zeros(3, 3)
    f_scaling_demo = ca.Function("cdmp_scaling_demo", [P], [Spd, Sod])

    # ---- temporal scaling law (paper eqs. 20-22) --------------------------------
    def tau_law(uu):
        U, dp, do = goal_terms(uu)
        w6 = ca.vertcat(1, 1, 1, rho, rho, rho) if ori else ca.SX.ones(3)
        e = ca.vertcat(dp, do) if ori else dp
        ed = ca.vertcat(p["dp_d"], p["do_d"]) if ori else p["dp_d"]
        if ori:
            Qe = Q.multiply(U["qg"], Q.conjugate(p["q0"]))
            Qdot = 0.5 * Q.multiply(ca.vertcat(0, U["wg"]), Qe)
            edot = ca.vertcat(U["gd"], ca.jtimes(do, U["qg"], Q.multiply(Qdot, p["q0"])))
        else:
            edot = U["gd"]
        We, Wed = w6 * e, w6 * ed
        n = _norm_smooth(We)
        nd2 = ca.dot(Wed, Wed)
        nd_ok = nd2 > 1e-12
        nd = ca.sqrt(ca.if_else(nd_ok, nd2, 1.0))
        ratio = ca.if_else(nd_ok, n / nd, 1.0)
        dratio = ca.if_else(nd_ok, ca.dot(We, w6 * edot) / (n * nd), 0.0)
        ta = kappa * tau_d * ratio
        dta = kappa * tau_d * dratio
        floor = tmin * kappa * tau_d
        clipped = ta < floor
        return ca.if_else(clipped, floor, ta), ca.if_else(clipped, 0.0, dta)

    ta_u, dta_u = tau_law(u)
    f_tau_a = ca.Function("cdmp_tau_a", [u, P], [ta_u, dta_u])

    # ---- dynamics ---------------------------------------------------------------
    def deriv(ss, uu):
        S = unpack_s(ss)
        x, tau = S["x"], S["tau"]
        psi, scale = _basis_parts(x, p["centers"], p["widths"], st.basis)
        Sp, So = scaling_of(uu)
        dx = -ax * x / tau
        dep = S["zp"] / tau
        # W phi = (W psi) * scale: the common factor applied to 3 sums, not to N terms
        dzp = (-az * (bz * S["ep"] + S["zp"]) - Sp @ ((Wp @ psi) * scale)) / tau
        ta, dta = tau_law(uu)
        dtau = adapt * (-gam * (tau - ta) + dta)
        parts = {"x": dx, "tau": dtau, "e_p": dep, "z_p": dzp}
        if ori:
            parts["e_o"] = S["zo"] / tau
            parts["z_o"] = (-az * (bz * S["eo"] + S["zo"]) - So @ ((Wo @ psi) * scale)) / tau
        return _stack(SL, parts)

    ds = deriv(s, u)
    f_deriv = ca.Function("cdmp_deriv", [s, u, P], [ds])

    # angular velocity as a function of (e_o, e_o', omega_g): chain rule through exp
    eo_s, deo_s, wg_s = ca.SX.sym("eo", 3), ca.SX.sym("deo", 3), ca.SX.sym("wg", 3)
    E = Q.exp(-eo_s / 2)
    Edot = ca.jtimes(E, eo_s, deo_s)
    omega_expr = 2 * Q.multiply(Edot, Q.conjugate(E))[1:4] + Q.rotate(E, wg_s)
    f_omega = ca.Function("omega", [eo_s, deo_s, wg_s], [omega_expr])
    # its time derivative (omega_g constant over a step): the directional derivative along
    # [e_o'; e_o''], forward mode (a third of the full 3 x 6 Jacobian's cost)
    dd_s = ca.SX.sym("ddeo", 3)
    f_omega_dot = ca.Function("omega_dot", [eo_s, deo_s, dd_s, wg_s],
                              [ca.jtimes(omega_expr, ca.vertcat(eo_s, deo_s), ca.vertcat(deo_s, dd_s))])

    def outputs(ss, uu):
        S, U = unpack_s(ss), unpack_u(uu)
        d = deriv(ss, uu)
        tau, dtau = S["tau"], d[SL.index("tau")]
        pos = U["g"] - S["ep"]
        vel = U["gd"] - S["zp"] / tau
        acc = -d[SL["z_p"]] / tau + S["zp"] * dtau / tau**2
        parts = {"position": pos, "velocity": vel, "acceleration": acc, "tau": tau, "phase": S["x"]}
        if ori:
            deo = S["zo"] / tau
            ddeo = d[SL["z_o"]] / tau - S["zo"] * dtau / tau**2
            q = Q.multiply(Q.exp(-S["eo"] / 2), U["qg"])
            w = f_omega(S["eo"], deo, U["wg"])
            # omega_g is constant over a step, so d(omega)/dt = J [e_o'; e_o'']
            wd = f_omega_dot(S["eo"], deo, ddeo, U["wg"])
            parts.update(orientation=q, angular_velocity=w, angular_acceleration=wd)
        return _stack(OL, parts)

    y = outputs(s, u)
    f_output = ca.Function("cdmp_output", [s, u, P], [y])

    # ---- RK4 step with the goal extrapolated at its velocity --------------------
    dt = ca.SX.sym("dt")

    def goal_at(uu, h):
        U = unpack_u(uu)
        parts = {"position": U["g"] + h * U["gd"], "velocity": U["gd"]}
        if ori:
            parts.update(orientation=Q.multiply(Q.exp(h * U["wg"] / 2), U["qg"]), angular_velocity=U["wg"])
        return _stack(GL, parts)

    f_goal_at = ca.Function("cdmp_goal_at", [u, dt], [goal_at(u, dt)])
    u_half, u_full = goal_at(u, dt / 2), goal_at(u, dt)
    k1 = f_deriv(s, u, P)
    k2 = f_deriv(s + dt / 2 * k1, u_half, P)
    k3 = f_deriv(s + dt / 2 * k2, u_half, P)
    k4 = f_deriv(s + dt * k3, u_full, P)
    s_next = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    f_step = ca.Function("cdmp_step", [s, u, dt, P], ca.cse([s_next, f_output(s, u, P)]),
                         ["s", "u", "dt", "P"], ["s_next", "y"])

    # ---- state from kinematics ----------------------------------------------------
    pose = ca.SX.sym("pose", st.pose.size)
    twist = ca.SX.sym("twist", st.twist.size)
    x_in, tau_in = ca.SX.sym("x_in"), ca.SX.sym("tau_in")
    U = unpack_u(u)
    ep0 = U["g"] - pose[st.pose["position"]]
    zp0 = tau_in * (U["gd"] - twist[st.twist["linear"]])
    parts = {"x": x_in, "tau": tau_in, "e_p": ep0, "z_p": zp0}
    if ori:
        qn = pose[st.pose["orientation"]] / ca.norm_2(pose[st.pose["orientation"]])
        eo0 = Q.log_error(U["qg"], qn)
        zero3 = ca.SX.zeros(3)
        A = ca.jacobian(f_omega(eo0, deo_s, U["wg"]), deo_s)     # omega is affine in e_o'
        b = f_omega(eo0, zero3, U["wg"])
        deo0 = ca.solve(A, twist[st.twist["angular"]] - b)
        parts.update(e_o=eo0, z_o=tau_in * deo0)
    s_sync = _stack(SL, parts)
    f_sync = ca.Function("cdmp_sync_state", [ca.vertcat(x_in, tau_in), pose, twist, u, P], [s_sync])
    tau0 = adapt * ta_u + (1 - adapt) * kappa * tau_d
    s_init = ca.substitute(s_sync, ca.vertcat(x_in, tau_in), ca.vertcat(1.0, tau0))
    f_init = ca.Function("cdmp_init_state", [pose, twist, u, P], [s_init])

    return SymbolicModel(st, L, f_basis, f_scaling, f_scaling_demo, f_deriv, f_output, f_step,
                         f_init, f_sync, f_tau_a, f_goal_at)
